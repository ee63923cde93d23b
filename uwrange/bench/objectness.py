"""The object test (:mod:`uwrange.stereo.objectness`) measured: true targets, distractors, real
footage without a target, the segmenter's blob confidence, and the test's cost.

::

    python -m uwrange.bench.objectness --shared ../shared/data --heldout build/heldout \\
        --cache build/objectness --json build/objectness/report.json

1. **Rendered scenes with a target** (``calib_data/scenes`` and ``--heldout`` folders, each
   with ``truth.json``): the truth mask and every blob of the bundled model, with the scene's
   true calibration. The true target must pass; the model's other blobs are listed.
2. **Distractors** (:func:`distractor_scenes`, rendered here): a pipe in front of a wall, a
   wall at the target's depth with a rock and a box standing out of it, rocks and a box on a
   slanted seabed, a checkerboard in front of a wall, in water and in air. Blobs: every
   object's silhouette (an object: it should pass), and patches cut out of a wall, a floor or
   the board (a surface: it should fail).
3. **Real stereo pairs without a target**: OpenCV's 13 chessboard pairs (calibrated here with
   :func:`uwrange.calib.run.run_calibration`, 9x6 corners, squares taken as 25 mm) and
   Middlebury 2006 Aloe, Baby, Bowling (a rectified pair; f = 3740 / 3 px and B = 160 mm,
   the dataset's full-size focal length and baseline at third size). Every blob of the model
   is a false positive; the table says how many are measured *reliable* before and after the
   object test and the confidence threshold.
4. **Confidence threshold**: the real negatives split by image (alternate files); the
   threshold is the fit half's highest blob confidence, tested on the other half and on the
   true targets.
5. **Cost**: the median over ``--repeats`` runs of :func:`~uwrange.stereo.objectness.coarse_disparity`
   (the whole 1/4-size frame) and of :func:`~uwrange.stereo.objectness.object_evidence` over a
   pair's blobs.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.board import BoardSpec
from uwrange.calib.file import read_calibration
from uwrange.calib.foreign import prerectified_calibration
from uwrange.calib.rectification import map_mask_to_rectified
from uwrange.calib.remap import rectify_reduced, reduced_maps
from uwrange.calib.run import run_calibration
from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.errors import DatasetError
from uwrange.io.atomic import atomic_write
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.run import COARSE_SCALE, Pipeline
from uwrange.stereo.objectness import ObjectEvidence, coarse_disparity, object_evidence
from uwrange.synth.geometry import Box, Cylinder, Plane, Sphere
from uwrange.synth.render import BoardTexture, Scene, render_stereo
from uwrange.synth.rig import default_rig
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

__all__ = ["Case", "CoarsePair", "coarse_pair", "coarse_mask", "distractor_scenes",
           "evaluate_pair", "choose_threshold", "report"]

SCALE = COARSE_SCALE


@dataclass(frozen=True)
class CoarsePair:
    """The 1/4-size rectified pair of a raw pair and its coarse disparity (as ``measure``)."""

    left_bgr: np.ndarray
    left_gray: np.ndarray
    disparity_px: np.ndarray
    coarse_ms: float


@dataclass(frozen=True)
class Case:
    """One blob tested: where it came from, what it is, the evidence."""

    set: str
    image: str
    blob: str
    truth: str  # "object" or "surface" (what the blob is), "negative" (a real false blob)
    evidence: ObjectEvidence
    confidence: float = math.nan
    reliable: bool | None = None
    depth_m: float = math.nan

    def to_dict(self) -> dict:
        return {"set": self.set, "image": self.image, "blob": self.blob, "truth": self.truth,
                "confidence": None if not math.isfinite(self.confidence) else round(self.confidence, 4),
                "reliable": self.reliable,
                "depth_m": None if not math.isfinite(self.depth_m) else round(self.depth_m, 5),
                "evidence": self.evidence.to_dict()}


def coarse_pair(pipe: Pipeline, left: np.ndarray, right: np.ndarray) -> CoarsePair:
    """The pipeline's 1/4-size rectified pair (:func:`~uwrange.calib.remap.rectify_reduced`)
    and the coarse disparity of the whole frame with the coarse pass's matcher (OpenCV's own
    left-right check only, as the per-target coarse pass of ``measure``)."""
    r = pipe.rectification
    maps = [reduced_maps(m, r.image_size, 2) for m in (r.map_left, r.map_right)]
    small_l, small_r = (rectify_reduced(im, m, SCALE) for im, m in zip((left, right), maps))
    gl, gr = to_gray(small_l), to_gray(small_r)
    t0 = time.perf_counter()
    d = coarse_disparity(gl, gr, replace(pipe.matcher, lr_check=False), SCALE)
    return CoarsePair(small_l, gl, d, 1000 * (time.perf_counter() - t0))


def coarse_mask(mask: np.ndarray, shape_hw: tuple[int, int]) -> np.ndarray:
    """A full-size rectified mask at the coarse size (area >= 1/2 of a coarse pixel, the rule
    ``measure`` uses for a user's mask)."""
    h, w = shape_hw
    m = np.asarray(mask, np.float32)[: h * SCALE, : w * SCALE]
    return cv2.resize(m, (w, h), interpolation=cv2.INTER_AREA) >= 0.5


def _evidence(mask: np.ndarray, pair: CoarsePair) -> tuple[ObjectEvidence, float]:
    t0 = time.perf_counter()
    ev = object_evidence(mask, pair.disparity_px, pair.left_gray)
    return ev, 1000 * (time.perf_counter() - t0)


def evaluate_pair(pipe: Pipeline, left: np.ndarray, right: np.ndarray, *, set_name: str,
                  image: str, truth_mask: np.ndarray | None = None,
                  blobs: list[tuple[str, str, np.ndarray]] | None = None
                  ) -> tuple[list[Case], dict]:
    """Test the model's blobs of one raw pair (and a truth mask or given coarse blobs).

    ``truth_mask`` (raw left frame): a true target; the model blob that overlaps it most
    (IoU >= 0.5 at coarse size) is the model's target, the others are "negative".
    ``blobs``: ``(name, truth, coarse mask)`` tested as they are, without the model.
    Returns the cases and the timings (ms) of the pair.
    """
    pair = coarse_pair(pipe, left, right)
    shape = pair.left_gray.shape
    cases: list[Case] = []
    ev_ms = 0.0
    if blobs is not None:
        for name, kind, m in blobs:
            ev, ms = _evidence(m, pair)
            ev_ms += ms
            cases.append(Case(set_name, image, name, kind, ev))
        return cases, {"coarse_ms": pair.coarse_ms, "evidence_ms": ev_ms}
    truth_small = None
    if truth_mask is not None:
        truth_small = coarse_mask(map_mask_to_rectified(truth_mask, pipe.rectification), shape)
        ev, ms = _evidence(truth_small, pair)
        ev_ms += ms
        cases.append(Case(set_name, image, "truth mask", "object", ev))
    result = pipe.measure_pair(left, right)
    seg = pipe.config.segmentation
    scores = pipe.segmenter.target_scores(pair.left_bgr, pipe.target_classes(),
                                          min_area_px=math.ceil(seg.min_area_px / SCALE**2))
    for k, (target, full) in enumerate(zip(result.targets, result.target_masks)):
        m = coarse_mask(full, shape)
        if not m.any():
            continue
        kind = "negative"
        if truth_small is not None:
            iou = (m & truth_small).sum() / max(1, (m | truth_small).sum())
            kind = "object" if iou >= 0.5 else "negative"
        ev, ms = _evidence(m, pair)
        ev_ms += ms
        cases.append(Case(set_name, image, f"model blob {k + 1}", kind, ev,
                          float(scores.probability[m].mean()), bool(target.reliable),
                          float(target.depth_m)))
    return cases, {"coarse_ms": pair.coarse_ms, "evidence_ms": ev_ms}


# ----------------------------------------------------------------------------- rendered sets


def scene_folders(*roots: Path) -> list[Path]:
    """Folders with a ``truth.json`` of kind ``scene`` under the given roots, sorted."""
    out = []
    for root in roots:
        if root.is_dir():
            out += sorted(p.parent for p in root.glob("*/truth.json"))
    return out


def _scene_pipeline(folder: Path, model: Path | None = None) -> Pipeline:
    calib = truth_calibration(rig_from_truth(read_truth(folder)))
    return Pipeline(calib, RunConfig(min_distance_m=0.25, max_distance_m=5.0, model=model))


def _patches(region: np.ndarray, rng: np.random.Generator, count: int) -> list[np.ndarray]:
    """Up to ``count`` blob-like patches (pipe-like strips and ellipses) inside ``region``
    (coarse size), each at least 2 px inside it."""
    inner = cv2.erode(region.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
    h, w = region.shape
    out: list[np.ndarray] = []
    for attempt in range(200):
        if len(out) >= count or not inner.any():
            break
        canvas = np.zeros((h, w), np.uint8)
        cx, cy = int(rng.integers(0, w)), int(rng.integers(0, h))
        if attempt % 2 == 0:  # a strip, as a pipe's blob
            half = (int(rng.integers(18, 40)), int(rng.integers(3, 6)))
        else:
            half = (int(rng.integers(8, 16)), int(rng.integers(6, 12)))
        cv2.ellipse(canvas, (cx, cy), half, float(rng.uniform(0, 180)), 0, 360, 1, -1)
        patch = canvas.astype(bool)
        if patch.sum() >= 60 and not (patch & ~inner).any() and \
                not any((patch & p).any() for p in out):
            out.append(patch)
    return out


def distractor_scenes() -> list[tuple[str, Scene, bool]]:
    """Scenes of distractors at a target's depth: ``(name, scene, in_water)``.

    Object ids: 1 pipe, 2 wall, 3 floor, 4-5 rocks, 6 box, 7 board.
    """
    wall = lambda z: Plane(2, "wall", point=np.array([0.0, 0.0, z]),  # noqa: E731
                           normal=np.array([0.0, 0.0, -1.0]), u_axis=np.array([1.0, 0.0, 0.0]),
                           name="wall")
    floor = lambda y, mat="sand": Plane(3, mat, point=np.array([0.0, y, 0.0]),  # noqa: E731
                                        normal=np.array([0.0, -1.0, 0.0]),
                                        u_axis=np.array([0.8, 0.0, 0.6]), name="floor")
    pipe = lambda z, x=0.0, mat="rust": Cylinder(1, mat, centre=np.array([x, 0.0, z]),  # noqa: E731
                                     axis=np.array([0.12, 1.0, 0.1]), radius=0.05, length=0.9,
                                     is_target=True, name="pipe")
    board_tex = BoardTexture(9, 6, 0.04, 0.02)
    scenes = [
        ("pipe before wall, 1.0 m", Scene([pipe(1.05), wall(1.35), floor(0.45)], water="clear"), True),
        ("pipe before wall, 2.5 m", Scene([pipe(2.55, 0.1), wall(2.85), floor(0.6)], water="coastal"), True),
        ("rock and box out of a wall at 1.0 m",
         Scene([wall(1.0), floor(0.5),
                Sphere(4, "rock", centre=np.array([-0.15, 0.0, 1.02]), radius=0.12, name="rock"),
                Box(6, "yellow", centre=np.array([0.2, 0.05, 0.98]), rotation=np.eye(3),
                    half_sizes=np.array([0.08, 0.12, 0.04]), name="box")], water="clear"), True),
        ("rocks and box on a seabed at 1.0 m",
         Scene([floor(0.25),
                Sphere(4, "rock", centre=np.array([-0.2, 0.2, 1.0]), radius=0.1, name="rock"),
                Sphere(5, "rock", centre=np.array([0.25, 0.19, 1.3]), radius=0.14, name="rock"),
                Box(6, "concrete", centre=np.array([0.0, 0.15, 1.6]), rotation=np.eye(3),
                    half_sizes=np.array([0.15, 0.1, 0.1]), name="box")], water="clear"), True),
        ("board before a wall, 0.8 m",
         Scene([wall(1.2), floor(0.5, "concrete"),
                Plane(7, "checker", point=np.array([0.0, 0.0, 0.8]),
                      normal=np.array([0.1, 0.0, -1.0]), u_axis=np.array([1.0, 0.0, 0.0]),
                      half_size=(0.2, 0.14), name="board")],
               water="clear", board=board_tex), True),
        ("pipe before wall in air, 0.9 m",
         Scene([pipe(0.95, 0.0, "metal"), wall(1.15), floor(0.4, "concrete")],
               water="air"), False),
    ]
    return scenes


def _render_cached(name: str, scene: Scene, in_water: bool, cache: Path | None):
    rig = default_rig((1280, 960), medium_index=1.34 if in_water else 1.0)
    key = None if cache is None else cache / ("scene_" + "".join(
        c if c.isalnum() else "_" for c in name) + ".npz")
    if key is not None and key.is_file():
        z = np.load(key)
        return rig, z["left"], z["right"], z["ids"]
    pair = render_stereo(rig, scene, supersample=2, seed=7)
    if key is not None:
        with atomic_write(key) as f:
            np.savez_compressed(f, left=pair.left, right=pair.right, ids=pair.ids)
    return rig, pair.left, pair.right, pair.ids


_SURFACES = {2: "wall", 3: "floor", 7: "board"}
_OBJECTS = {1: "pipe", 4: "rock", 5: "rock", 6: "box", 7: "board"}


def distractor_cases(cache: Path | None, *, patches: int = 4) -> tuple[list[Case], list[dict]]:
    """The object test on every object's silhouette and surface patch of
    :func:`distractor_scenes`."""
    cases, timings = [], []
    for k, (name, scene, in_water) in enumerate(distractor_scenes()):
        rig, left, right, ids = _render_cached(name, scene, in_water, cache)
        calib = truth_water_calibration(rig, model="radial") if in_water else truth_air_calibration(rig)
        pipe = Pipeline(calib, RunConfig(min_distance_m=0.25, max_distance_m=5.0))
        rect_ids = cv2.remap(ids, *pipe.rectification.map_left, cv2.INTER_NEAREST) \
            if pipe.rectification.map_left is not None else ids
        h, w = ids.shape[0] // SCALE, ids.shape[1] // SCALE
        small_ids = rect_ids[SCALE // 2: h * SCALE: SCALE, SCALE // 2: w * SCALE: SCALE]
        rng = np.random.default_rng(100 + k)
        present = {o.object_id for o in scene.objects}
        blobs = []
        for oid in sorted(present):
            region = small_ids == oid
            if oid in _OBJECTS and region.sum() >= 60:
                blobs.append((f"{_OBJECTS[oid]} (whole)", "object", region))
            if oid in _SURFACES:
                for j, p in enumerate(_patches(region, rng, patches)):
                    blobs.append((f"{_SURFACES[oid]} patch {j + 1}", "surface", p))
        got, t = evaluate_pair(pipe, left, right, set_name="distractors", image=name, blobs=blobs)
        cases += got
        timings.append(t)
    return cases, timings


# ----------------------------------------------------------------------------- real pairs


def chessboard_calibration(folder: Path, cache: Path) -> Path:
    """OpenCV's chessboard pairs calibrated by uwrange (9x6 corners, 25 mm squares assumed)."""
    out = cache / "opencv_chessboard_calib.yaml"
    if not out.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        run_calibration(folder, BoardSpec(cols=9, rows=6, square_m=0.025), output=out)
    return out


def real_pairs(shared: Path, cache: Path, model: Path | None = None
               ) -> list[tuple[str, str, Pipeline, Path, Path]]:
    """``(set, image, pipeline, left, right)`` of the 16 real pairs without a target
    (segmented by ``model``, the bundled one when None)."""
    out = []
    chess = shared / "opencv-stereo-chessboard"
    if chess.is_dir():
        pipe = Pipeline(read_calibration(chessboard_calibration(chess, cache)),
                        RunConfig(min_distance_m=0.15, max_distance_m=5.0, model=model))
        for left in sorted(chess.glob("left*.jpg")):
            out.append(("opencv-chessboard", left.name, pipe, left,
                        chess / left.name.replace("left", "right")))
    mb = shared / "middlebury2006"
    for scene in ("Aloe", "Baby", "Bowling"):
        folder = mb / scene
        if not (folder / "left.png").is_file():
            continue
        w, h = read_image(folder / "left.png").shape[1::-1]
        f = 3740.0 / 3
        K = np.array([[f, 0.0, (w - 1) / 2], [0.0, f, (h - 1) / 2], [0.0, 0.0, 1.0]])
        pipe = Pipeline(prerectified_calibration(K, K, 0.16, (w, h), source="Middlebury 2006"),
                        RunConfig(min_distance_m=1.2, max_distance_m=40.0, model=model))
        out.append(("middlebury2006", scene, pipe, folder / "left.png", folder / "right.png"))
    return out


# ----------------------------------------------------------------------------- summary


def choose_threshold(negatives: list[Case]) -> tuple[float, list[Case], list[Case]]:
    """The blob-confidence threshold fitted on half the real negatives (alternate images in
    name order) and the two halves: the fit half's highest confidence, rounded up to 0.01."""
    images = sorted({(c.set, c.image) for c in negatives})
    fit_images = set(images[0::2])
    fit = [c for c in negatives if (c.set, c.image) in fit_images]
    test = [c for c in negatives if (c.set, c.image) not in fit_images]
    top = max((c.confidence for c in fit), default=0.0)
    return math.ceil(top * 100 + 1e-9) / 100, fit, test


def _confusion(cases: list[Case]) -> list[dict]:
    rows = {}
    for c in cases:
        kind = c.blob.split(" ")[0] if c.truth != "negative" else "model blob"
        key = (c.truth, kind)
        r = rows.setdefault(key, {"truth": c.truth, "kind": kind, "blobs": 0, "object": 0,
                                  "surface": 0, "undecided": 0})
        r["blobs"] += 1
        r[c.evidence.verdict] += 1
    return sorted(rows.values(), key=lambda r: (r["truth"], r["kind"]))


def report(calib_scenes: Path, heldout: Path | None, shared: Path | None, cache: Path, *,
           repeats: int = 5, model: Path | None = None, distractors: bool = True) -> dict:
    """Every measurement of the module docstring, as one JSON-ready document (the model's
    blobs from ``model``, the bundled one when None; ``distractors=False`` skips 2.)."""
    cases: list[Case] = []
    timings: list[dict] = []
    for folder in scene_folders(calib_scenes, *( [heldout] if heldout else [])):
        pipe = _scene_pipeline(folder, model)
        left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
        truth = read_image(folder / "target_mask.png", mode="gray") > 0
        set_name = "bundled" if folder.parent == calib_scenes else "held-out"
        got, t = evaluate_pair(pipe, left, right, set_name=set_name, image=folder.name,
                               truth_mask=truth)
        cases += got
        timings.append(t)
    if distractors:
        got, t = distractor_cases(cache)
        cases += got
        timings += t
    if shared is not None:
        for set_name, image, pipe, lp, rp in real_pairs(shared, cache, model):
            got, t = evaluate_pair(pipe, read_image(lp), read_image(rp), set_name=set_name,
                                   image=image)
            cases += got
            timings.append(t)
    # Cost: repeats on one bundled scene and one real pair (the first of each).
    cost = {}
    for folder in scene_folders(calib_scenes)[:1]:
        pipe = _scene_pipeline(folder)
        left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
        truth = read_image(folder / "target_mask.png", mode="gray") > 0
        runs_c, runs_e = [], []
        for _ in range(repeats):
            pair = coarse_pair(pipe, left, right)
            m = coarse_mask(map_mask_to_rectified(truth, pipe.rectification), pair.left_gray.shape)
            runs_c.append(pair.coarse_ms)
            runs_e.append(_evidence(m, pair)[1])
        cost[folder.name] = {"coarse_disparity_ms": float(np.median(runs_c)),
                             "object_evidence_ms": float(np.median(runs_e)),
                             "coarse_size": list(pair.left_gray.shape[::-1]), "repeats": repeats}
    negatives = [c for c in cases if c.truth == "negative" and c.set in
                 ("opencv-chessboard", "middlebury2006")]
    threshold, fit, test = choose_threshold(negatives) if negatives else (math.nan, [], [])
    true_targets = [c for c in cases if c.truth == "object" and c.blob.startswith("model")]
    real_images = sorted({(c.set, c.image) for c in cases if c.set in
                          ("opencv-chessboard", "middlebury2006")})
    n_real = len(real_pairs(shared, cache)) if shared is not None else 0

    def real_summary(sub: list[Case]) -> dict:
        return {"blobs": len(sub),
                "reliable_before": sum(bool(c.reliable) for c in sub),
                "reliable_after_object_test": sum(bool(c.reliable) and c.evidence.is_object
                                                  for c in sub),
                "reliable_after_both": sum(bool(c.reliable) and c.evidence.is_object
                                           and c.confidence >= threshold for c in sub),
                "images_with_a_reliable_blob_before": len({c.image for c in sub if c.reliable}),
                "images_with_a_reliable_blob_after_both": len({
                    c.image for c in sub if c.reliable and c.evidence.is_object
                    and c.confidence >= threshold})}

    return {
        "cases": [c.to_dict() for c in cases],
        "confusion": _confusion([c for c in cases if c.set == "distractors"]),
        "targets": {"truth_masks": len([c for c in cases if c.blob == "truth mask"]),
                    "truth_masks_passed": sum(c.evidence.is_object for c in cases
                                              if c.blob == "truth mask"),
                    "model_targets": len(true_targets),
                    "model_targets_passed": sum(c.evidence.is_object for c in true_targets),
                    "model_targets_over_threshold": sum(c.confidence >= threshold
                                                        for c in true_targets),
                    "rendered_false_blobs": sum(c.truth == "negative" and c.set in
                                                ("bundled", "held-out") for c in cases)},
        "real": {"images": n_real, "images_with_blobs": len(real_images),
                 **real_summary(negatives)},
        "threshold": {"value": threshold, "fit_blobs": len(fit), "test_blobs": len(test),
                      "test_blobs_over": sum(c.confidence >= threshold for c in test),
                      "fit_images": sorted({c.image for c in fit}),
                      "true_targets_confidence_min": min((c.confidence for c in true_targets),
                                                         default=math.nan)},
        "cost": cost,
        "pair_timings_ms": {"coarse_median": float(np.median([t["coarse_ms"] for t in timings])),
                            "evidence_median": float(np.median([t["evidence_ms"] for t in timings]))},
    }


def _markdown(doc: dict) -> str:
    lines = ["| set | image | blob | truth | verdict | conf | reliable | front | open | "
             "back | proud px | band px | valid | reason |", "|" + "---|" * 14]
    for c in doc["cases"]:
        e = c["evidence"]
        lines.append(f"| {c['set']} | {c['image']} | {c['blob']} | {c['truth']} | "
                     f"{e['verdict']} | {c['confidence']} | {c['reliable']} | "
                     f"{e['front_share']} | {e['open_share']} | {e['back_share']} | "
                     f"{e['proud_px']} | {e['step_band_px']} | {e['valid_fraction']} | "
                     f"{e['reason']} |")
    lines += ["", "| truth | kind | blobs | object | surface | undecided |", "|---|---|---|---|---|---|"]
    lines += [f"| {r['truth']} | {r['kind']} | {r['blobs']} | {r['object']} | {r['surface']} | "
              f"{r['undecided']} |" for r in doc["confusion"]]
    lines += ["", "```", json.dumps({k: doc[k] for k in ("targets", "real", "threshold", "cost",
                                                        "pair_timings_ms")}, indent=1), "```"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    root = Path(__file__).resolve().parents[2]
    p.add_argument("--scenes", type=Path, default=root / "calib_data" / "scenes")
    p.add_argument("--heldout", type=Path, default=None)
    p.add_argument("--shared", type=Path, default=None, help="../shared/data")
    p.add_argument("--cache", type=Path, default=root / "build" / "objectness")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--model", type=Path, default=None,
                   help="segment with this ONNX model (card beside it) instead of the bundled one")
    p.add_argument("--no-distractors", action="store_true",
                   help="skip the rendered distractor scenes (they do not depend on the model)")
    a = p.parse_args(argv)
    if not a.scenes.is_dir():
        raise DatasetError(f"expected a folder of rendered scenes, got {a.scenes}")
    a.cache.mkdir(parents=True, exist_ok=True)
    doc = report(a.scenes, a.heldout, a.shared, a.cache, repeats=a.repeats, model=a.model,
                 distractors=not a.no_distractors)
    print(_markdown(doc))
    if a.json is not None:
        with atomic_write(a.json) as f:
            f.write(json.dumps(doc, indent=1).encode())
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
