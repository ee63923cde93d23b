"""Training data: random underwater scenes rendered with :mod:`uwrange.synth`, with masks.

Each sample is one rendered left image (BGR ``uint8``, ``(H, W, 3)``) at the model's input
size and its label map ``(H, W)`` (0 = background, 1 = target). Scenes are drawn from a
seeded generator, so a split is defined by its seed: the validation split uses seeds that the
training split never uses.

What varies (:func:`random_scene`): target shape (horizontal / oblique pipes, vertical pile
legs: the ``target`` class is cylinders only), size (radius 2-30 cm), distance (0.3-3.5 m;
less in coastal and turbid water), pose, material (rust, metal, yellow, concrete, paint),
partial views (15 % of targets centred near or beyond the image border), distractors that are
*never* targets (rocks, buoys, boxes / subsea modules, as in ``calib_data/scenes``), background
(open water, seabed at varying height and tilt, rock wall; in air a lab floor and wall),
medium (25 % air, else clear, coastal or turbid water), light direction, ambient level, camera
lamp, exposure and sensor noise.

The scenes are meant to be *answerable*: a label the camera cannot see teaches the model
noise. So (dataset version 3) a target is at least 1.2 % of the focal length across
(2 r / Z >= 0.012: 11 px at 1280x960, about 3 px at the 320-wide model input), no farther than the
water type lets it be seen, and a rendered sample whose target covers less than 0.2 % or more
than 60 % of the image is re-drawn (:func:`render_sample`).

A second family, :func:`lab_scene`, draws the structured set-up of a test tank or lab (and of
``calib_data/scenes``): one pipe before a floor and, in air, a textured wall, with boxes in the
target's colours beside it. :func:`random_scene` rarely draws it, and a model trained on
random scenes alone failed there (``docs/model-card.md``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import DatasetError, InputError
from uwrange.io.atomic import atomic_write
from uwrange.optics.water import water_index_from_preset
from uwrange.synth.geometry import Box, Cylinder, Plane, Sphere
from uwrange.synth.render import Scene, render_truth, render_view
from uwrange.synth.rig import default_rig

__all__ = ["CLASSES", "FAMILIES", "Sample", "random_scene", "lab_scene", "render_sample",
           "render_samples", "scene_tags", "save_split",
           "load_split"]

CLASSES = ("background", "target")
_TARGET_MATERIALS = ("rust", "metal", "yellow", "concrete", "paint")
_WATERS = ("clear", "coastal", "turbid")
# Farthest target per water type: beyond it the target fades into the water colour and its
# label would be noise (measured on renders: turbid targets vanish at about 2 m).
# Version 3 shortened coastal and turbid after looking at the worst validation renders of
# version 2: a rust pipe at 1.6 m in turbid water is the water's colour.
_MAX_DISTANCE_M = {"air": 3.5, "clear": 3.5, "coastal": 2.5, "turbid": 1.3}
# Smallest apparent diameter 2 r / Z (fraction of the focal length), see the module docstring.
_MIN_ANGULAR_DIAMETER = 0.012
# Target pixel fraction accepted by render_sample; outside it the scene is re-drawn.
_TARGET_FRACTION_RANGE = (0.002, 0.6)
_MAX_ATTEMPTS = 8
#: Fraction of lab scenes in air (``calib_data`` also has in-air target scenes).
AIR_FRACTION = 0.25
#: Version of the scene generator (part of cache names: a change must not reuse old renders).
DATASET_VERSION = 3
# Seeds of the validation split start here; training seeds are 0..n-1 (n < this).
VALIDATION_SEED_OFFSET = 1_000_000
#: Seeds of the held-out validation split of :func:`lab_scene` start here.
LAB_VALIDATION_SEED_OFFSET = 1_500_000
#: Fraction of in-air scenes among the lab scenes.
LAB_AIR_FRACTION = 0.5
# Random stream tag of lab_scene: its scenes never share a stream with random_scene's.
_LAB_STREAM = 4


@dataclass(frozen=True)
class Sample:
    """One training sample: ``image`` (H, W, 3) uint8 BGR and ``labels`` (H, W) uint8."""

    image: np.ndarray
    labels: np.ndarray
    seed: int
    #: Subsets the scene belongs to (:func:`scene_tags`), for held-out reports; not saved.
    tags: tuple[str, ...] = ()


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _target(rng: np.random.Generator, object_id: int, max_distance_m: float) -> Cylinder:
    """A random pipe / pile leg / cylinder in the (about 70 x 55 deg) field of view."""
    z = float(np.exp(rng.uniform(np.log(0.3), np.log(max_distance_m))))
    # Image-plane position in normalised coordinates (the image spans about +-0.7 x +-0.52):
    # mostly inside, 15 % near or beyond the border (partial views).
    reach = (0.85, 0.65) if rng.random() < 0.15 else (0.6, 0.45)
    x = rng.uniform(-reach[0], reach[0]) * z
    y = rng.uniform(-reach[1], reach[1]) * z
    centre = np.array([x, y, z])
    material = str(rng.choice(_TARGET_MATERIALS))
    kind = rng.choice(["pipe", "pile", "oblique"], p=[0.4, 0.35, 0.25])
    r_min = max(0.02, _MIN_ANGULAR_DIAMETER / 2 * z)
    r_max = max(r_min, min(0.3, 0.12 * z))
    radius = float(np.exp(rng.uniform(np.log(r_min), np.log(r_max))))
    length = float(rng.uniform(0.6, 5.0))
    if kind == "pipe":
        axis = np.array([1.0, rng.normal(0, 0.15), rng.normal(0, 0.6)])
    elif kind == "pile":
        axis = np.array([rng.normal(0, 0.15), 1.0, rng.normal(0, 0.15)])
    else:
        axis = rng.normal(size=3)
    return Cylinder(object_id, material, centre=centre, axis=_unit(axis), radius=radius,
                    length=length, is_target=True, name=str(kind))


def _bottom_y(obj: Cylinder) -> float:
    """Largest y (lowest point, y down) of a target cylinder."""
    return float(obj.centre[1] + abs(obj.axis[1]) * obj.length / 2 + obj.radius)


def random_scene(seed: int, attempt: int = 0, *, air_fraction: float = AIR_FRACTION) -> Scene:
    """A random scene with one or two targets (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed; the same seed gives the same scene.
    attempt : int, optional
        Re-draw number (:func:`render_sample` re-draws scenes whose target is too small or too
        large in the image); attempt 0 is the seed's first scene.
    air_fraction : float, optional
        Probability of an in-air lab scene (a fine-tuning mix may raise it).

    Returns
    -------
    Scene
        Objects with ``is_target`` set on the targets (pipes / pile legs / cylinders only;
        boxes and spheres are always background, as in ``calib_data/scenes``); world frame =
        left camera frame; ``water == "air"`` for the lab scenes.
    """
    rng = np.random.default_rng(seed if attempt == 0 else [seed, attempt])
    water = "air" if rng.random() < air_fraction else str(rng.choice(_WATERS))
    in_air = water == "air"
    objects: list = []
    next_id = 1
    for _ in range(1 if rng.random() < 0.75 else 2):
        objects.append(_target(rng, next_id, _MAX_DISTANCE_M[water]))
        next_id += 1
    if in_air:
        background = str(rng.choice(["floor+wall", "wall", "floor+wall"]))
    else:
        background = str(rng.choice(["open", "seabed", "wall", "seabed+wall"], p=[0.2, 0.45, 0.1, 0.25]))
    if "seabed" in background or "floor" in background:
        # Seabed / floor below the camera (y down) and below every target (targets lie on it
        # or float above it), tilted so that it rises with distance as seen by a forward
        # camera: y(x, z) = y0 + a x + b z.
        a_x, b_z = rng.normal(0, 0.1), rng.uniform(-0.6, 0.1)
        y0 = max(_bottom_y(t) - a_x * t.centre[0] - b_z * t.centre[2] for t in objects)
        y0 = max(y0 + rng.choice([0.0, rng.uniform(0.0, 0.6)]), 0.25)
        material = "concrete" if in_air else str(rng.choice(["sand", "rock"]))
        objects.append(Plane(next_id, material, point=np.array([0.0, y0, 0.0]),
                             normal=_unit(np.array([a_x, -1.0, b_z]))))
        next_id += 1
    if "wall" in background:
        far = max(t.centre[2] for t in objects if t.is_target) + rng.uniform(0.5, 3.0)
        normal = _unit(np.array([rng.normal(0, 0.3), rng.normal(0, 0.2), -1.0]))
        material = "wall" if in_air else str(rng.choice(["rock", "concrete", "wall"]))
        objects.append(Plane(next_id, material, point=np.array([0.0, 0.0, far]), normal=normal))
        next_id += 1
    for _ in range(int(rng.integers(0, 5))):  # distractors: rocks, buoys, boxes: never targets
        z = float(rng.uniform(0.5, 4.5))
        centre = np.array([rng.uniform(-0.8, 0.8) * z, rng.uniform(-0.6, 0.6) * z, z])
        if rng.random() < 0.55:
            objects.append(Sphere(next_id, str(rng.choice(["rock", "sand", "rock", "metal"])),
                                  centre=centre, radius=float(rng.uniform(0.05, 0.4)), name="distractor"))
        else:
            q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
            objects.append(Box(next_id, str(rng.choice(["yellow", "concrete", "metal", "rust", "wall"])),
                               centre=centre, rotation=q, half_sizes=rng.uniform(0.05, 0.4, size=3),
                               name="distractor"))
        next_id += 1
    light = np.array([rng.normal(0, 0.4), -1.0, rng.normal(-0.3, 0.3)])
    lamp = float(rng.choice([0.0, 0.0, rng.uniform(0.2, 1.5)]))
    return Scene(objects, water=water, light_dir=tuple(_unit(light)),
                 ambient=float(rng.uniform(0.25, 0.7)), lamp=lamp,
                 exposure=float(np.exp(rng.uniform(np.log(0.6), np.log(1.8)))),
                 meta={"seed": int(seed), "attempt": int(attempt), "background": background})


def lab_scene(seed: int, attempt: int = 0, *, air_fraction: float = LAB_AIR_FRACTION) -> Scene:
    """A structured test-rig scene: one pipe before a floor, a back wall, rocks and boxes.

    The layout of :func:`uwrange.synth.scenes.pipe_scene` (the ``calib_data/scenes`` pairs and
    a typical tank or harbour set-up) with every parameter drawn instead of fixed: a pipe / pile
    leg (mostly near-vertical, leaning up to 40 deg; 35 % horizontal) of any target material at
    0.25-3.5 m (visibility-limited as in :func:`random_scene`), anywhere in the image; a flat
    floor (concrete in air, sand or rock in water); in air a textured lab wall 0.6-3 m behind
    it (in water a rock wall in 20 % of the scenes, else open water); rocks and 0-2 boxes on the
    floor, half of them right beside the target (boxes in the target's colours are the
    distractors that fooled the version-3 model); the default light with little jitter and
    mostly no lamp. :func:`random_scene` rarely draws this combination (a grey pipe before a
    grey wall in flat light), and the in-air bundled scenes are exactly that.

    Parameters
    ----------
    seed, attempt : int
        As in :func:`random_scene` (its own random stream: a lab scene and a random scene of the
        same seed are unrelated).
    air_fraction : float, optional
        Probability of an in-air scene.

    Returns
    -------
    Scene
        The pipe has ``is_target`` set; ``meta["background"] == "lab"``.
    """
    rng = np.random.default_rng([seed, attempt, _LAB_STREAM])
    water = "air" if rng.random() < air_fraction else str(rng.choice(["clear", "clear", "coastal", "turbid"]))
    in_air = water == "air"
    z = float(np.exp(rng.uniform(np.log(0.25), np.log(_MAX_DISTANCE_M[water]))))
    r_min = max(0.015, _MIN_ANGULAR_DIAMETER / 2 * z)
    radius = float(np.exp(rng.uniform(np.log(r_min), np.log(max(r_min, min(0.15, 0.08 * z))))))
    reach = (0.8, 0.6) if rng.random() < 0.15 else (0.6, 0.42)
    centre = np.array([rng.uniform(-reach[0], reach[0]) * (z + radius),
                       rng.uniform(-reach[1], reach[1]) * (z + radius), z + radius])
    horizontal = rng.random() < 0.35
    if horizontal:
        axis = np.array([1.0, rng.uniform(-0.3, 0.3), rng.uniform(-0.8, 0.8)])
    else:
        tilt = np.deg2rad(rng.uniform(-40.0, 40.0))
        axis = np.array([np.sin(tilt), np.cos(tilt), rng.uniform(-0.2, 0.2)])
    materials = (["metal", "metal", "concrete", "paint", "rust", "yellow"] if in_air
                 else ["rust", "rust", "metal", "yellow", "concrete", "paint"])
    target = Cylinder(1, str(rng.choice(materials)), centre=centre, axis=_unit(axis), radius=radius,
                      length=float(rng.uniform(0.3, 3.0)), is_target=True,
                      name="pipe" if horizontal else "pile")
    objects: list = [target]
    # Floor below the camera; a horizontal pipe lies on it or above it, a pile leg stands in it.
    floor_y = float(rng.uniform(0.3, 0.9) + 0.1 * z)
    if horizontal:
        floor_y = max(floor_y, _bottom_y(target))
    u = rng.normal(size=2)
    objects.append(Plane(2, "concrete" if in_air else str(rng.choice(["sand", "sand", "rock"])),
                         point=np.array([0.0, floor_y, 0.0]),
                         normal=_unit(np.array([rng.normal(0, 0.05), -1.0, rng.normal(0, 0.05)])),
                         u_axis=_unit(np.array([u[0], 0.0, u[1]])), name="floor"))
    back_z = z + float(rng.uniform(0.6, 3.0))
    if in_air or rng.random() < 0.2:
        objects.append(Plane(3, str(rng.choice(["wall", "wall", "concrete"])) if in_air else "rock",
                             point=np.array([0.0, 0.0, back_z]),
                             normal=_unit(np.array([rng.normal(0, 0.15), rng.normal(0, 0.05), -1.0])),
                             u_axis=np.array([1.0, 0.0, 0.0]), name="wall"))
    next_id = 4
    for _ in range(int(rng.integers(0, 5))):  # rocks on the floor
        rz = float(rng.uniform(0.6 * z, back_z))
        r = float(rng.uniform(0.05, 0.25) * (0.5 + 0.3 * z))
        objects.append(Sphere(next_id, "rock", centre=np.array([rng.uniform(-0.5, 0.5) * rz, floor_y - 0.4 * r, rz]),
                              radius=r, name="distractor"))
        next_id += 1
    box_materials = (["wall", "concrete", "metal", "yellow"] if in_air
                     else ["yellow", "yellow", "concrete", "metal", "rust"])
    for _ in range(int(rng.integers(0, 3))):  # boxes on the floor, half of them beside the target
        half = rng.uniform(0.06, 0.3, size=3) * (0.6 + 0.2 * z)
        if rng.random() < 0.5:
            side = rng.choice([-1.0, 1.0])
            bx = centre[0] + side * (radius + half[0] + rng.uniform(0.02, 0.5))
            bz = float(max(0.3, z + rng.uniform(-0.2, 1.0)))
        else:
            bz = float(rng.uniform(0.6 * z, back_z))
            bx = rng.uniform(-0.6, 0.6) * bz
        rot = cv2.Rodrigues(np.array([0.0, rng.uniform(-0.8, 0.8), 0.0]))[0]
        objects.append(Box(next_id, str(rng.choice(box_materials)), centre=np.array([bx, floor_y - half[1], bz]),
                           rotation=rot, half_sizes=half, name="distractor"))
        next_id += 1
    light = np.array([-0.25, -1.0, -0.45]) + rng.normal(0, 0.2, size=3)
    lamp = 0.0 if rng.random() < 0.7 else float(rng.uniform(0.1, 0.8))
    return Scene(objects, water=water, light_dir=tuple(_unit(light)), ambient=float(rng.uniform(0.35, 0.6)),
                 lamp=lamp, exposure=float(np.exp(rng.uniform(np.log(0.75), np.log(1.35)))),
                 meta={"seed": int(seed), "attempt": int(attempt), "background": "lab"})


#: Scene families by name (``render_sample(family=...)``).
FAMILIES = {"random": random_scene, "lab": lab_scene}


def render_sample(seed: int, image_size_wh: tuple[int, int], air_fraction: float | None = None,
                  family: str = "random") -> Sample:
    """Render the left image and target labels of a scene family's scene ``(seed)``.

    A scene whose target covers less than 0.2 % or more than 60 % of the image (a far thin
    pipe behind a rock, the camera inside a pile leg) is re-drawn (``attempt`` 1, 2, ...; after
    8 attempts the last one is kept), so a seed still defines its sample.

    Parameters
    ----------
    seed : int
        Scene seed (also seeds the sensor noise).
    image_size_wh : tuple of int
        Image ``(width, height)``: the model input size.
    air_fraction : float, optional
        Probability of an in-air scene; default: the family's own (:data:`AIR_FRACTION`,
        :data:`LAB_AIR_FRACTION`).
    family : str, optional
        ``random`` (:func:`random_scene`) or ``lab`` (:func:`lab_scene`).

    Returns
    -------
    Sample

    Raises
    ------
    InputError
        Unknown ``family``.
    """
    if family not in FAMILIES:
        raise InputError(f"expected a scene family in {sorted(FAMILIES)}, got {family!r}")
    make_scene = FAMILIES[family]
    mix = {} if air_fraction is None else {"air_fraction": air_fraction}
    for attempt in range(_MAX_ATTEMPTS):
        scene = make_scene(seed, attempt, **mix)
        index = 1.0 if scene.water == "air" else water_index_from_preset("sea")
        rig = default_rig(tuple(image_size_wh), medium_index=index)
        # The id map (one unshaded ray per pixel) is cheap: check the target's size on it and
        # shade only the accepted scene, and only the left view (the model sees no right).
        _, ids = render_truth(rig, scene)
        target = np.isin(ids, [o.object_id for o in scene.objects if o.is_target])
        if _TARGET_FRACTION_RANGE[0] <= target.mean() <= _TARGET_FRACTION_RANGE[1]:
            break
    noise = float(np.random.default_rng(seed + 17).uniform(0.5, 3.0))
    image = render_view(rig, scene, "left", supersample=1, noise_sigma=noise,
                        rng=np.random.default_rng(seed))
    return Sample(image=image, labels=target.astype(np.uint8), seed=seed, tags=scene_tags(scene))


#: Targets at least this far (m) make a scene ``far`` (the issue's thin/far subset).
FAR_M = 2.5


def _image_angle_deg(target: Cylinder) -> float:
    """Angle (0-90 deg) between a cylinder's image and the image's x axis, at its centre."""
    a, c = np.asarray(target.axis, float), np.asarray(target.centre, float)
    dx, dy = a[0] - a[2] * c[0] / c[2], a[1] - a[2] * c[1] / c[2]
    return float(np.degrees(np.arctan2(abs(dy), abs(dx))))


def scene_tags(scene: Scene) -> tuple[str, ...]:
    """The held-out subsets a scene belongs to.

    ``air`` / ``turbid`` (its water), ``far`` (a target centre at ``z >= FAR_M``),
    ``horizontal`` (a target whose image is within 30 deg of the image's x axis: pipes
    across the view), ``lab`` (a lab scene). The image direction of an axis ``a`` at the
    centre ``c`` is the derivative of the projection, ``(a_x - a_z c_x / c_z, a_y - a_z c_y / c_z)``.
    """
    targets = [o for o in scene.objects if o.is_target]
    tags = []
    if scene.water in ("air", "turbid"):
        tags.append(scene.water)
    if any(float(t.centre[2]) >= FAR_M for t in targets):
        tags.append("far")
    if any(_image_angle_deg(t) <= 30.0 for t in targets):
        tags.append("horizontal")
    if scene.meta.get("background") == "lab":
        tags.append("lab")
    return tuple(tags)


def render_samples(args: Sequence[tuple], workers: int = 1) -> list[Sample]:
    """:func:`render_sample` of each argument tuple ``(seed, size, air_fraction, family)``,
    in ``workers`` spawned processes when more than one (spawn: no forked OpenCV state)."""
    if workers > 1:
        from multiprocessing import get_context

        with get_context("spawn").Pool(workers) as pool:
            return pool.starmap(render_sample, args, chunksize=8)
    return [render_sample(*a) for a in args]


def save_split(samples: list[Sample], path: str | Path) -> Path:
    """Save samples to one ``.npz`` (images, labels, seeds), atomically."""
    if not samples:
        raise InputError("expected at least one sample to save, got none")
    path = Path(path)
    # To a handle, np.savez writes exactly this file (to a name it would append ".npz").
    with atomic_write(path) as handle:
        np.savez_compressed(handle, images=np.stack([s.image for s in samples]),
                            labels=np.stack([s.labels for s in samples]),
                            seeds=np.array([s.seed for s in samples], dtype=np.int64))
    return path


def load_split(path: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Load a split saved by :func:`save_split`: images (N, H, W, 3), labels (N, H, W), seeds.

    Raises
    ------
    DatasetError
        The file is missing or lacks the arrays.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"expected a rendered split at {path}, got no file; render it first")
    try:
        with np.load(path) as data:
            return data["images"], data["labels"], data["seeds"]
    except (KeyError, OSError, ValueError) as exc:
        raise DatasetError(f"expected images/labels/seeds arrays in {path}, got {exc}".splitlines()[0]) from exc
