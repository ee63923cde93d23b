"""Scene builders: the paper-style pipe targets of ``calib_data/scenes`` and random training scenes.

A *target* is placed on the ray through a chosen pixel of the left camera (through the port),
so its image position is controlled exactly whatever the refraction; its front surface is at
the nominal distance along the optical axis.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.synth.geometry import Box, Cylinder, Plane, SceneObject, Sphere
from uwrange.synth.render import Scene
from uwrange.synth.rig import StereoRig

__all__ = ["PipeSceneSpec", "pipe_scene", "random_target_scene", "sequence_specs", "TARGET_ID"]

#: Object id of the target in every builder's scene.
TARGET_ID = 1


@dataclass(frozen=True)
class PipeSceneSpec:
    """A pipe / pile-leg target scene.

    Parameters
    ----------
    distance_m : float
        Nominal distance: depth Z of the pipe's front surface on its axis point.
    water : str
        ``air`` or a water type (``clear``, ``coastal``, ``turbid``).
    aim_px : tuple of float, optional
        Left-image pixel (fraction of width, height) the pipe centre is aimed at.
    radius_m, length_m : float
        Pipe size (a 100 mm pile leg by default).
    tilt_deg : float
        Lean of the pipe axis from vertical, in the image plane.
    seed : int
        Seed of the distractor placement.
    background_distance_m : float, optional
        The distance the seabed, wall and distractors are placed for (default
        ``distance_m``): a sequence holds it fixed while the pipe moves.
    """

    distance_m: float
    water: str = "clear"
    aim_px: tuple[float, float] = (0.5, 0.5)
    radius_m: float = 0.05
    length_m: float = 1.6
    tilt_deg: float = 6.0
    seed: int = 0
    background_distance_m: float | None = None

    def __post_init__(self) -> None:
        for d in (self.distance_m, self.background_m):
            if not 0.15 <= d <= 20.0:
                raise InputError(f"expected a target distance in 0.15-20 m, got {d!r}")
        if self.radius_m <= 0 or self.length_m <= 0:
            raise InputError(f"expected a pipe radius and length > 0, got {self.radius_m!r}, {self.length_m!r}")
        if not all(0.0 <= a <= 1.0 for a in self.aim_px):
            raise InputError(f"expected aim_px fractions in [0, 1], got {self.aim_px!r}")

    @property
    def background_m(self) -> float:
        """The distance the background is placed for."""
        return self.distance_m if self.background_distance_m is None else self.background_distance_m


def _aim_point(rig: StereoRig, frac_uv: tuple[float, float], depth_m: float) -> np.ndarray:
    w, h = rig.left.image_size
    o, d, _ = rig.world_rays("left", np.array([[frac_uv[0] * (w - 1), frac_uv[1] * (h - 1)]]))
    return o[0] + d[0] * ((depth_m - o[0, 2]) / d[0, 2])


def pipe_scene(rig: StereoRig, spec: PipeSceneSpec) -> Scene:
    """The pipe target in front of a seabed (water) or a lab floor and wall (air).

    Returns
    -------
    Scene
        The pipe has id :data:`TARGET_ID` and ``is_target=True``.

    Raises
    ------
    InputError
        If the rig's medium does not match ``spec.water``.
    """
    in_air = spec.water == "air"
    if in_air == rig.in_water:
        raise InputError(f"expected a rig in {'air' if in_air else 'water'} for water={spec.water!r}")
    rng = np.random.default_rng(spec.seed)
    axis_centre = _aim_point(rig, spec.aim_px, spec.distance_m + spec.radius_m)
    tilt = np.deg2rad(spec.tilt_deg)
    axis = np.array([np.sin(tilt), np.cos(tilt), 0.12])
    objects: list[SceneObject] = [
        Cylinder(TARGET_ID, "metal" if in_air else "rust", centre=axis_centre, axis=axis,
                 radius=spec.radius_m, length=spec.length_m, is_target=True, name="pipe"),
    ]
    floor_y = 0.55 + 0.1 * spec.background_m
    objects.append(Plane(2, "concrete" if in_air else "sand", point=np.array([0.0, floor_y, 0.0]),
                         normal=np.array([0.0, -1.0, 0.0]), u_axis=np.array([0.8, 0.0, 0.6]),
                         name="floor" if in_air else "seabed"))
    back_z = spec.background_m + 1.2 + 0.3 * spec.background_m
    if in_air:
        objects.append(Plane(3, "wall", point=np.array([0.0, 0.0, back_z]),
                             normal=np.array([0.0, 0.0, -1.0]), u_axis=np.array([1.0, 0.0, 0.0]),
                             name="wall"))
    # Distractors behind the target: rocks and a subsea box, placed reproducibly.
    for k in range(3):
        x = rng.uniform(-0.6, 0.6) * back_z * 0.5
        r = rng.uniform(0.08, 0.2) * (0.5 + 0.3 * spec.background_m)
        objects.append(Sphere(4 + k, "rock", centre=np.array([x, floor_y - 0.4 * r, back_z * rng.uniform(0.8, 1.1)]),
                              radius=r, name=f"rock{k}"))
    box_rot = cv2.Rodrigues(np.array([0.0, rng.uniform(-0.6, 0.6), 0.0]))[0]
    objects.append(Box(8, "yellow" if not in_air else "wall",
                       centre=np.array([rng.choice([-1, 1]) * 0.35 * back_z, floor_y - 0.15, back_z * 0.95]),
                       rotation=box_rot, half_sizes=np.array([0.25, 0.15, 0.2]), name="box"))
    described = {"distance_m": spec.distance_m, "water": spec.water,
                 "aim_px": list(spec.aim_px), "radius_m": spec.radius_m,
                 "length_m": spec.length_m, "tilt_deg": spec.tilt_deg, "seed": spec.seed}
    if spec.background_distance_m is not None:
        described["background_distance_m"] = spec.background_distance_m
    return Scene(objects, water=spec.water, lamp=0.0, meta={"spec": described})


def sequence_specs(start: PipeSceneSpec, *, frames: int, to_distance_m: float,
                   to_aim_px: tuple[float, float]) -> list[PipeSceneSpec]:
    """The frames of a pipe moving in a straight line before a fixed background.

    Frame ``k`` of ``n`` has the distance and aim ``start + (end - start) k / (n - 1)``; every
    frame keeps ``start``'s pipe, water, seed and a background placed for the mean distance.

    Raises
    ------
    InputError
        ``frames < 2``, or an end distance or aim out of range (as :class:`PipeSceneSpec`).
    """
    if frames < 2:
        raise InputError(f"expected at least 2 frames in a sequence, got {frames}")
    background = 0.5 * (start.distance_m + to_distance_m)
    specs = []
    for k in range(frames):
        a = k / (frames - 1)
        aim = tuple(float(p + (q - p) * a) for p, q in zip(start.aim_px, to_aim_px))
        specs.append(replace(start, distance_m=start.distance_m + (to_distance_m - start.distance_m) * a,
                             aim_px=aim, background_distance_m=background))
    return specs


def random_target_scene(rig: StereoRig, seed: int) -> Scene:
    """A random scene for segmentation training: one target, background clutter.

    The target (id :data:`TARGET_ID`) is a pipe / pile leg / cylinder (most often), a box or a
    sphere, at 0.3-4 m, anywhere in the image (sometimes cut by the border), with random
    material; background is open water, seabed, rocks and boxes; water type and light vary.
    The rig's medium decides air or water (water types are drawn for water rigs).
    """
    rng = np.random.default_rng(seed)
    in_air = not rig.in_water
    water = "air" if in_air else str(rng.choice(["clear", "clear", "coastal", "turbid"]))
    dist = float(np.exp(rng.uniform(np.log(0.3), np.log(4.0))))
    aim = (float(rng.uniform(-0.05, 1.05)), float(rng.uniform(-0.05, 1.05)))
    aim = (min(max(aim[0], 0.0), 1.0), min(max(aim[1], 0.0), 1.0))
    material = str(rng.choice(["rust", "metal", "yellow", "concrete", "rust"]))
    kind = rng.choice(["pipe", "pipe", "pipe", "box", "sphere"])
    size = float(rng.uniform(0.03, 0.15))
    if kind == "pipe":
        tilt = rng.uniform(-np.pi / 2, np.pi / 2)
        axis = np.array([np.sin(tilt), np.cos(tilt), rng.uniform(-0.4, 0.4)])
        centre = _aim_point(rig, aim, dist + size)
        target: SceneObject = Cylinder(TARGET_ID, material, centre=centre, axis=axis, radius=size,
                                       length=float(rng.uniform(0.4, 3.0)), is_target=True, name="pipe")
    elif kind == "box":
        half = rng.uniform(0.05, 0.3, size=3)
        centre = _aim_point(rig, aim, dist + half[2])
        rot = cv2.Rodrigues(rng.uniform(-0.7, 0.7, size=3))[0]
        target = Box(TARGET_ID, material, centre=centre, rotation=rot, half_sizes=half,
                     is_target=True, name="box")
    else:
        r = float(rng.uniform(0.05, 0.3))
        target = Sphere(TARGET_ID, material, centre=_aim_point(rig, aim, dist + r), radius=r,
                        is_target=True, name="sphere")
    objects: list[SceneObject] = [target]
    next_id = 2
    if rng.random() < 0.8:
        floor_y = float(rng.uniform(0.3, 1.5))
        objects.append(Plane(next_id, "concrete" if in_air else str(rng.choice(["sand", "rock"])),
                             point=np.array([0.0, floor_y, 0.0]),
                             normal=np.array([rng.uniform(-0.2, 0.2), -1.0, rng.uniform(-0.3, 0.1)]),
                             name="floor"))
        next_id += 1
    else:
        floor_y = 1.0
    if in_air or rng.random() < 0.3:
        objects.append(Plane(next_id, "wall" if in_air else "rock",
                             point=np.array([0.0, 0.0, dist + rng.uniform(0.8, 4.0)]),
                             normal=np.array([rng.uniform(-0.3, 0.3), 0.0, -1.0]), name="back"))
        next_id += 1
    for _ in range(int(rng.integers(0, 5))):
        z = dist + rng.uniform(-0.2, 3.0)
        x = rng.uniform(-0.8, 0.8) * z * 0.6
        r = float(rng.uniform(0.05, 0.4))
        if rng.random() < 0.7:
            objects.append(Sphere(next_id, "rock", centre=np.array([x, floor_y - 0.3 * r, z]), radius=r))
        else:
            objects.append(Box(next_id, str(rng.choice(["yellow", "concrete", "metal"])),
                               centre=np.array([x, floor_y - r, z]),
                               rotation=cv2.Rodrigues(rng.uniform(-0.5, 0.5, size=3))[0],
                               half_sizes=rng.uniform(0.05, 0.4, size=3)))
        next_id += 1
    light = (float(rng.uniform(-0.6, 0.6)), -1.0, float(rng.uniform(-0.8, 0.2)))
    return Scene(objects, water=water, light_dir=light, ambient=float(rng.uniform(0.3, 0.7)),
                 lamp=float(rng.choice([0.0, 0.0, 0.05])), exposure=float(rng.uniform(0.7, 1.4)),
                 meta={"seed": seed, "target_kind": str(kind)})
