"""Scenes of objects of known length: scale bars with marked ends and fish-like bodies.

Ground truth for measuring lengths (``uwrange length``): every object has two end points whose
3D position (physical left camera frame) is exact, and whose raw pixel projections in the left
and right images come from the renderer's exact forward projection through the flat ports
(:meth:`~uwrange.synth.rig.StereoRig.project`); each end is checked visible in both cameras by
tracing the rays through those pixels.

Objects
-------
- **Scale bar**: a flat textured bar (``yellow``) with an X-shaped corner marker (a 2 x 2
  checker) at each end, 0.1 mm in front of the bar; the ends are the markers' centre corners.
- **Fish**: a laterally compressed ellipsoid body (``sand``) with a flat tail fin (``rock``);
  the snout end is a body surface point near the tip on the camera's side (where a user
  clicks a visible snout: the very tip is a silhouette point), the fork end a point on the fin
  just behind the body.

Each object's length direction makes a chosen angle with the left image plane (0 = parallel;
the near end alternates left and right), with a random roll in the image plane.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import numpy as np

from uwrange.errors import InputError
from uwrange.synth.geometry import Plane, SceneObject
from uwrange.synth.render import BoardTexture, Scene, trace_nearest
from uwrange.synth.rig import StereoRig

__all__ = ["Ellipsoid", "LengthObject", "LengthSceneSpec", "length_scene", "end_truth",
           "length_set_specs",
           "LENGTH_KINDS", "DEFAULT_ANGLES_DEG", "DEFAULT_DISTANCES_M", "LENGTHS_FORMAT"]

LENGTH_KINDS = ("bar", "fish")
#: Angles of the length to the image plane, one object per angle in a scene.
DEFAULT_ANGLES_DEG = (0.0, 10.0, 20.0, 30.0, 45.0, 60.0)
#: Nominal distances of the ``synth lengths`` set (depth of each object's centre).
DEFAULT_DISTANCES_M = (0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 5.0)
LENGTHS_FORMAT = "uwrange-synth-lengths/1"

#: Object length as a fraction of the distance: six objects fit the in-water field of view
#: (about 1.04 d wide, 0.78 d high) in a 2 x 3 grid at every angle up to 60 degrees.
_LENGTH_PER_M = 0.28
#: Marker square (one of the 2 x 2) as a fraction of the distance: about 15 px in water.
_MARKER_PER_M = 0.012
#: Grid of aims (fractions of width, height of the left image) for up to six objects; the
#: left column sits right of centre-left because the right image sees everything shifted left
#: by the disparity (about 12 % of the width at 0.5 m).
_SLOTS = ((0.34, 0.2), (0.7, 0.2), (0.34, 0.5), (0.7, 0.5), (0.34, 0.8), (0.7, 0.8))
#: An end is visible when the ray through its exact pixel hits it first (to 10 micrometres).
_VISIBLE_TOL_M = 1e-5


@dataclass
class Ellipsoid(SceneObject):
    """An ellipsoid: ``centre``, ``rotation`` (columns = its axes) and semi-axes (m).

    Texture uv is an oblique planar projection of the local coordinates (no seam).
    """

    centre: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    semi_axes: np.ndarray = field(default_factory=lambda: np.array([0.2, 0.05, 0.03]))

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64)
        self.rotation = np.asarray(self.rotation, dtype=np.float64)
        self.semi_axes = np.asarray(self.semi_axes, dtype=np.float64)
        if self.semi_axes.shape != (3,) or np.any(~np.isfinite(self.semi_axes)) or \
                np.any(self.semi_axes <= 0):
            raise InputError(f"expected three ellipsoid semi-axes > 0, got {self.semi_axes.tolist()}")

    def intersect(self, o, w):
        # In the frame where the ellipsoid is the unit sphere the ray stays a line (t unchanged).
        lo = ((o - self.centre) @ self.rotation) / self.semi_axes
        lw = (w @ self.rotation) / self.semi_axes
        a = np.sum(lw * lw, axis=1)
        b = np.sum(lo * lw, axis=1)
        c = np.sum(lo * lo, axis=1) - 1.0
        disc = b * b - a * c
        sq = np.sqrt(np.maximum(disc, 0.0))
        t1, t2 = (-b - sq) / a, (-b + sq) / a
        t = np.where(t1 > 1e-9, t1, np.where(t2 > 1e-9, t2, np.inf))
        return np.where(disc >= 0, t, np.inf)

    def bounding_sphere(self):
        return self.centre, float(np.max(self.semi_axes))

    def surface(self, p):
        q = (p - self.centre) @ self.rotation
        n_local = q / self.semi_axes**2
        normal = n_local @ self.rotation.T
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        uv = np.stack([q[:, 0] + 0.4 * q[:, 2], q[:, 1] - 0.3 * q[:, 2]], axis=1)
        return normal, uv


@dataclass(frozen=True)
class LengthObject:
    """One object of known length in a scene.

    Parameters
    ----------
    kind : {'bar', 'fish'}
    angle_deg : float
        Angle of the length (end to end) to the left image plane, 0-80 degrees.
    aim_px : tuple of float
        Left-image position of the object's centre, fractions of width and height.
    length_m : float
        Nominal length; the exact one (end to end) is in the truth.
    roll_deg : float
        Rotation of the length in the image plane (0 = horizontal).
    near_end_right : bool
        Which end is nearer the camera when the angle is not 0.
    """

    kind: str
    angle_deg: float
    aim_px: tuple[float, float]
    length_m: float
    roll_deg: float = 0.0
    near_end_right: bool = False

    def __post_init__(self) -> None:
        if self.kind not in LENGTH_KINDS:
            raise InputError(f"expected an object kind in {LENGTH_KINDS}, got {self.kind!r}")
        if not 0.0 <= self.angle_deg <= 80.0:
            raise InputError(f"expected an angle to the image plane in 0-80 degrees, got {self.angle_deg!r}")
        if not np.isfinite(self.length_m) or self.length_m <= 0:
            raise InputError(f"expected a length > 0 m, got {self.length_m!r}")


@dataclass(frozen=True)
class LengthSceneSpec:
    """A scene of up to six objects of one kind at one distance, one per angle.

    Parameters
    ----------
    distance_m : float
        Depth of each object's centre (m).
    kind : {'bar', 'fish'}
    angles_deg : tuple of float
        One object per angle (at most six).
    water : str
        Water type (``clear``, ``coastal``, ``turbid``).
    seed : int
        Seed of the lengths (0.85-1.15 x nominal), rolls (+-20 deg), aims (+-0.03) and near
        ends; a new seed is a new, held-out scene.
    """

    distance_m: float
    kind: str = "bar"
    angles_deg: tuple[float, ...] = DEFAULT_ANGLES_DEG
    water: str = "clear"
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.3 <= self.distance_m <= 10.0:
            raise InputError(f"expected a distance in 0.3-10 m, got {self.distance_m!r}")
        if self.kind not in LENGTH_KINDS:
            raise InputError(f"expected an object kind in {LENGTH_KINDS}, got {self.kind!r}")
        if not 1 <= len(self.angles_deg) <= len(_SLOTS):
            raise InputError(f"expected 1-{len(_SLOTS)} angles, got {len(self.angles_deg)}")
        if self.water == "air":
            raise InputError("expected a water type for a length scene, got 'air'")
        if not (isinstance(self.seed, (int, np.integer)) and self.seed >= 0):
            raise InputError(f"expected a seed >= 0, got {self.seed!r}")
        self.objects()  # every object checked (angles) before anything is rendered

    def objects(self) -> list[LengthObject]:
        """The scene's objects, drawn reproducibly from the seed."""
        rng = np.random.default_rng([self.seed, int(round(self.distance_m * 1000)),
                                     LENGTH_KINDS.index(self.kind)])
        out = []
        for k, angle in enumerate(self.angles_deg):
            aim = tuple(float(a + rng.uniform(-0.03, 0.03)) for a in _SLOTS[k])
            out.append(LengthObject(self.kind, float(angle), aim,
                                    _LENGTH_PER_M * self.distance_m * float(rng.uniform(0.85, 1.15)),
                                    roll_deg=float(rng.uniform(-20.0, 20.0)),
                                    near_end_right=bool(k % 2)))
        return out


def length_set_specs(distances_m=DEFAULT_DISTANCES_M, kinds=LENGTH_KINDS,
                     angles_deg=DEFAULT_ANGLES_DEG, water: str = "clear", seed: int = 0
                     ) -> list[LengthSceneSpec]:
    """One :class:`LengthSceneSpec` per distance and kind (checked: raises InputError)."""
    return [LengthSceneSpec(float(d), kind, tuple(float(a) for a in angles_deg), water, seed)
            for d in distances_m for kind in kinds]


def _centre_at(rig: StereoRig, frac_uv: tuple[float, float], depth_m: float) -> np.ndarray:
    w, h = rig.left.image_size
    o, d, _ = rig.world_rays("left", np.array([[frac_uv[0] * (w - 1), frac_uv[1] * (h - 1)]]))
    return o[0] + d[0] * ((depth_m - o[0, 2]) / d[0, 2])


def _frame(obj: LengthObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit length direction (from the 'from' end to the 'to' end), its in-plane perpendicular
    and the normal facing the camera."""
    th, ro = np.deg2rad(obj.angle_deg), np.deg2rad(obj.roll_deg)
    sign = 1.0 if obj.near_end_right else -1.0
    # Going from the 'from' end (left) to the 'to' end (right): z falls when the right end is near.
    u = np.array([np.cos(th) * np.cos(ro), np.cos(th) * np.sin(ro), -sign * np.sin(th)])
    towards_camera = np.array([0.0, 0.0, -1.0])
    n = towards_camera - (towards_camera @ u) * u
    n /= np.linalg.norm(n)
    return u, np.cross(n, u), n


def _bar(obj: LengthObject, centre: np.ndarray, marker_m: float, ids: list[int]
         ) -> tuple[list[SceneObject], np.ndarray]:
    u, _, n = _frame(obj)
    half = obj.length_m / 2
    ends = np.stack([centre - half * u, centre + half * u]) + 1e-4 * n
    width = max(0.08 * obj.length_m, 3.6 * marker_m)
    # The bar runs a little past its marked ends, as a real scale bar does.
    bar = Plane(ids[0], "yellow", point=centre, normal=n, u_axis=u,
                half_size=(half + 2.0 * marker_m, width / 2), is_target=True, name="scale bar")
    markers = [Plane(ids[1 + k], "checker", point=ends[k], normal=n, u_axis=u,
                     half_size=(1.6 * marker_m, 1.6 * marker_m), name=f"bar end {k}")
               for k in range(2)]
    return [bar, *markers], ends


def _fish(obj: LengthObject, centre: np.ndarray, ids: list[int]
          ) -> tuple[list[SceneObject], np.ndarray]:
    u, v, n = _frame(obj)
    length = obj.length_m
    # Body semi-axes: along the length, dorso-ventral (in the image plane), lateral (to camera).
    a, b, c = 0.42 * length, 0.11 * length, 0.055 * length
    rotation = np.stack([u, v, n], axis=1)
    body_centre = centre + 0.04 * length * u
    body = Ellipsoid(ids[0], "sand", centre=body_centre, rotation=rotation,
                     semi_axes=np.array([a, b, c]), is_target=True, name="fish body")
    fin_centre = body_centre - (a + 0.06 * length) * u
    fin = Plane(ids[1], "rock", point=fin_centre, normal=n, u_axis=u,
                half_size=(0.08 * length, 0.10 * length), is_target=True, name="tail fin")
    s = 0.95
    snout = body_centre + s * a * u + np.sqrt(1 - s * s) * c * n
    fork = body_centre - (a + 0.03 * length) * u
    # 'from' is the left end in the image for roll 0: the fish swims to the left.
    return [body, fin], np.stack([snout, fork])


def length_scene(rig: StereoRig, spec: LengthSceneSpec) -> tuple[Scene, list[dict]]:
    """The scene of ``spec`` and the truth of each length in it.

    Parameters
    ----------
    rig : StereoRig
        A rig in water (``rig.in_water``).
    spec : LengthSceneSpec

    Returns
    -------
    scene : Scene
        Objects, a sloping seabed behind them, the marker print (``scene.board``).
    lengths : list of dict
        Per object: ``label``, ``kind``, ``angle_deg``, ``object_ids`` (ids in ``ids.png``),
        ``length_m`` (exact, end to end) and ``ends``: two ``{"xyz_m"}`` records (physical left
        camera frame), completed by :func:`end_truth`.

    Raises
    ------
    InputError
        If the rig is not in water.
    """
    if not rig.in_water:
        raise InputError(f"expected a rig in water for a length scene, got medium index "
                         f"{rig.medium_index:g}")
    d = spec.distance_m
    marker = _MARKER_PER_M * d
    objects: list[SceneObject] = []
    lengths = []
    for k, obj in enumerate(spec.objects()):
        centre = _centre_at(rig, obj.aim_px, d)
        ids = [1 + 3 * k, 2 + 3 * k, 3 + 3 * k]
        if obj.kind == "bar":
            parts, ends = _bar(obj, centre, marker, ids)
        else:
            parts, ends = _fish(obj, centre, ids)
        objects += parts
        lengths.append({"label": f"{obj.kind}{k + 1}", "kind": obj.kind,
                        "angle_deg": obj.angle_deg, "roll_deg": obj.roll_deg,
                        "object_ids": [p.object_id for p in parts],
                        "length_m": float(np.linalg.norm(ends[1] - ends[0])),
                        "ends": [{"xyz_m": e.tolist()} for e in ends]})
    objects.append(Plane(250, "sand", point=np.array([0.0, 0.0, 1.7 * d]),
                         normal=np.array([0.0, -0.55, -1.0]), u_axis=np.array([1.0, 0.0, 0.0]),
                         name="seabed"))
    # A 2 x 2 checker: one inner corner at the marker centre, a white border around it.
    board = BoardTexture(1, 1, marker, 0.6 * marker)
    scene = Scene(objects, water=spec.water, board=board, lamp=0.0,
                  meta={"spec": {"distance_m": d, "kind": spec.kind,
                                 "angles_deg": list(spec.angles_deg), "water": spec.water,
                                 "seed": spec.seed}})
    return scene, lengths


def end_truth(rig: StereoRig, scene: Scene, xyz_m: np.ndarray) -> dict:
    """Exact raw pixels of an end point in both images and whether both cameras see it.

    Parameters
    ----------
    rig : StereoRig
    scene : Scene
    xyz_m : ndarray, shape (3,)
        The end point, physical left camera frame (m).

    Returns
    -------
    dict
        ``xyz_m``, ``left_px``, ``right_px`` (u, v; pixel centres at integers), ``visible``
        (the ray through each pixel hits this point first, inside both images), ``depth_m``.
    """
    xyz = np.asarray(xyz_m, dtype=np.float64).reshape(1, 3)
    out = {"xyz_m": xyz[0].tolist(), "depth_m": float(xyz[0, 2])}
    visible = True
    for side in ("left", "right"):
        uv = rig.project(side, xyz)
        out[f"{side}_px"] = uv[0].tolist()
        w, h = rig.camera(side)[0].image_size
        if not (np.all(np.isfinite(uv)) and 0 <= uv[0, 0] <= w - 1 and 0 <= uv[0, 1] <= h - 1):
            visible = False
            continue
        o, wd, _ = rig.world_rays(side, uv)
        t, _ = trace_nearest(scene.objects, o, wd)
        hit = o[0] + t[0] * wd[0] if np.isfinite(t[0]) else np.full(3, np.inf)
        visible &= bool(np.linalg.norm(hit - xyz[0]) < _VISIBLE_TOL_M)
    out["visible"] = bool(visible)
    return out
