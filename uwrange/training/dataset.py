"""Training data: random underwater scenes rendered with :mod:`uwrange.synth`, with masks.

Each sample is one rendered left image (BGR ``uint8``, ``(H, W, 3)``) at the model's input
size and its label map ``(H, W)`` (0 = background, 1 = target). Scenes are drawn from a
seeded generator, so a split is defined by its seed: the validation split uses seeds that the
training split never uses.

What varies (:func:`random_scene`): target shape (horizontal / oblique pipes, vertical pile
legs: the ``target`` class is cylinders only), size (radius 2-30 cm), distance (0.4-3.5 m;
less in turbid water), pose, material (rust, metal, yellow, concrete, paint), partial views
(centres up to the image border and beyond), distractors that are *never* targets (rocks,
buoys, boxes / subsea modules, as in ``calib_data/scenes``), background (open water, seabed at
varying height and tilt, rock wall; in air a lab floor and wall), medium (25 % air, else
clear, coastal or turbid water), light direction, ambient level, camera lamp, exposure and
sensor noise.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwrange.errors import DatasetError, InputError
from uwrange.synth.geometry import Box, Cylinder, Plane, Sphere
from uwrange.synth.render import Scene, render_stereo
from uwrange.synth.rig import default_rig
from uwrange.water import water_index_from_preset

__all__ = ["CLASSES", "Sample", "random_scene", "render_sample", "render_split", "save_split", "load_split"]

CLASSES = ("background", "target")
_TARGET_MATERIALS = ("rust", "metal", "yellow", "concrete", "paint")
_WATERS = ("clear", "coastal", "turbid")
# Farthest target per water type: beyond it the target fades into the water colour and its
# label would be noise (measured on renders: turbid targets vanish at about 2 m).
_MAX_DISTANCE_M = {"air": 3.5, "clear": 3.5, "coastal": 3.0, "turbid": 1.8}
#: Fraction of lab scenes in air (``calib_data`` also has in-air target scenes).
AIR_FRACTION = 0.25
#: Version of the scene generator (part of cache names: a change must not reuse old renders).
DATASET_VERSION = 2
# Seeds of the validation split start here; training seeds are 0..n-1 (n < this).
VALIDATION_SEED_OFFSET = 1_000_000


@dataclass(frozen=True)
class Sample:
    """One training sample: ``image`` (H, W, 3) uint8 BGR and ``labels`` (H, W) uint8."""

    image: np.ndarray
    labels: np.ndarray
    seed: int


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _target(rng: np.random.Generator, object_id: int, max_distance_m: float) -> Cylinder:
    """A random pipe / pile leg / cylinder somewhere in the (about 70 x 55 deg) field of view."""
    z = float(np.exp(rng.uniform(np.log(0.4), np.log(max_distance_m))))
    # Image-plane position in normalised coordinates; beyond +-0.6 gives partial views.
    x = rng.uniform(-0.75, 0.75) * z
    y = rng.uniform(-0.55, 0.55) * z
    centre = np.array([x, y, z])
    material = str(rng.choice(_TARGET_MATERIALS))
    kind = rng.choice(["pipe", "pile", "oblique"], p=[0.4, 0.35, 0.25])
    radius = float(np.exp(rng.uniform(np.log(0.02), np.log(0.3))))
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


def random_scene(seed: int) -> Scene:
    """A random scene with one or two targets (see the module docstring).

    Parameters
    ----------
    seed : int
        Seed; the same seed gives the same scene.

    Returns
    -------
    Scene
        Objects with ``is_target`` set on the targets (pipes / pile legs / cylinders only;
        boxes and spheres are always background, as in ``calib_data/scenes``); world frame =
        left camera frame; ``water == "air"`` for the lab scenes.
    """
    rng = np.random.default_rng(seed)
    water = "air" if rng.random() < AIR_FRACTION else str(rng.choice(_WATERS))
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
                 meta={"seed": int(seed), "background": background})


def render_sample(seed: int, image_size_wh: tuple[int, int]) -> Sample:
    """Render the left image and target labels of :func:`random_scene` ``(seed)``.

    Parameters
    ----------
    seed : int
        Scene seed (also seeds the sensor noise).
    image_size_wh : tuple of int
        Image ``(width, height)``: the model input size.

    Returns
    -------
    Sample
    """
    scene = random_scene(seed)
    index = 1.0 if scene.water == "air" else water_index_from_preset("sea")
    rig = default_rig(tuple(image_size_wh), medium_index=index)
    noise = float(np.random.default_rng(seed + 17).uniform(0.5, 3.0))
    out = render_stereo(rig, scene, supersample=1, noise_sigma=noise, seed=seed)
    return Sample(image=out.left, labels=out.target_mask.astype(np.uint8), seed=seed)


def render_split(seeds: range | list[int], image_size_wh: tuple[int, int]) -> Iterator[Sample]:
    """Render the samples of the given seeds, in order."""
    for seed in seeds:
        yield render_sample(int(seed), image_size_wh)


def save_split(samples: list[Sample], path: str | Path) -> Path:
    """Save samples to one ``.npz`` (images, labels, seeds), atomically."""
    if not samples:
        raise InputError("expected at least one sample to save, got none")
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, images=np.stack([s.image for s in samples]),
                        labels=np.stack([s.labels for s in samples]),
                        seeds=np.array([s.seed for s in samples], dtype=np.int64))
    tmp.replace(path)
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
