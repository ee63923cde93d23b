"""Speed of ``measure`` against full-frame matching: medians over repeats, stage times, ROI-area sweep.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange.bench.reference import direct_opencv_sgbm
from uwrange.bench.options import BenchOptions, Progress
from uwrange.bench.paper import _segmenter_or_none, _source
from uwrange.bench.speed_accuracy import accuracy_of
from uwrange.calib.model import StereoCalibration
from uwrange.errors import DatasetError
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.stereo.matching import match_stereo
from uwrange.stereo.roi import area_fraction, crop_window, merge_windows
from uwrange.timing import (
    StageTimer,
    median_and_spread,
    repeat_timed,
    summarize_timings,
)

# ---------------------------------------------------------------------------- speed

def _stage_medians(runs: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    """``{stage: {median, iqr, min, max, n}}`` of repeated runs, ms; loading left out."""
    summary = summarize_timings(runs, exclude=("load",), missing_ms=0.0)
    return {stage: spread.as_dict(quartiles=False) for stage, spread in summary.items()}


def speed(root: Path, calib: StereoCalibration, config: RunConfig, options: BenchOptions, *,
          progress: Progress | None = None) -> dict[str, Any]:
    """ROI vs full-frame per-stage medians per matcher mode, and match time vs area fraction."""
    folder = root / "scenes" / options.speed_scene
    if not (folder / "left.jpg").is_file():
        raise DatasetError(f"expected the speed scene at {folder}, got no left.jpg")
    left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
    segmenter = _segmenter_or_none(config)
    out: dict[str, Any] = {"scene": options.speed_scene, "image_size": list(calib.image_size),
                           "repeats": options.repeats, "modes": {},
                           "roi_source": "model" if segmenter is not None else "truth mask"}
    for mode in options.modes:
        if progress:
            progress(f"speed: {mode}")
        cfg = replace(config, matcher=replace(config.matcher, mode=mode))
        p = Pipeline(calib, cfg, segmenter=segmenter)
        out["modes"][mode] = _speed_of(p, left, right, _source(folder, segmenter), options.repeats)
        # The same with the truth target mask: the pipeline's speed without the segmenter's
        # false positives (each extra blob adds a window).
        out.setdefault("modes_truth_mask", {})[mode] = _speed_of(
            p, left, right, TargetSource("mask", mask_path=folder / "target_mask.png"), options.repeats)
    out["area_sweep"] = area_sweep(left, right, calib, config, repeats=options.repeats)
    return out


def opencv_glue(left: np.ndarray, right: np.ndarray, p: Pipeline, masks: list[np.ndarray]
                ) -> tuple[list[float], dict[str, float]]:
    """What a user writes by hand: rectify both images, one full-frame SGBM, median Z = f B / d.

    Plain OpenCV and numpy calls only (``cv2.remap`` with the calibration's tables,
    ``cv2.cvtColor``, :func:`uwrange.bench.reference.direct_opencv_sgbm` with the pipeline's
    working range and block size, no mirrored pass), so the baseline owes nothing to the
    pipeline's own code paths.

    Returns
    -------
    depths_m : list of float
        Median depth of each mask, in the rectified frame (the glue does not rotate back).
    timing_ms : dict
        ``rectify``, ``match``, ``range`` and ``total``, ms.
    """
    rect, m, g = p.rectification, p.matcher, p.geometry
    timer = StageTimer()
    with timer.stage("rectify"):
        if rect.map_left is None:
            rl, rr = left, right
        else:
            rl = cv2.remap(left, *rect.map_left, cv2.INTER_LINEAR)
            rr = cv2.remap(right, *rect.map_right, cv2.INTER_LINEAR)
        gl = cv2.cvtColor(rl, cv2.COLOR_BGR2GRAY) if rl.ndim == 3 else rl
        gr = cv2.cvtColor(rr, cv2.COLOR_BGR2GRAY) if rr.ndim == 3 else rr
    with timer.stage("match"):
        disp = direct_opencv_sgbm(gl, gr, num_disparities=m.num_disparities,
                                  min_disparity=m.min_disparity, block_size=m.block_size,
                                  mode=m.mode if m.mode != "bm" else "sgbm3way")
    with timer.stage("range"):
        depths = []
        for mask in masks:
            d = disp[mask]
            d = d[np.isfinite(d) & (d + g.doffs_px > 0)]
            depths.append(float(np.median(g.focal_px * g.baseline_m / (d + g.doffs_px)
                                          - g.centre_shift_m)) if d.size else math.nan)
    return depths, dict(timer.timing_ms)


def paired_speedup(ours: list[dict[str, float]], glue: list[dict[str, float]]) -> float:
    """The median over the interleaved repeats of each repeat's glue / ours total time.

    The repeats run ours and the glue back to back, so a machine that slows down for a while
    slows both of a repeat alike; the ratio of a repeat cancels that, which the ratio of the
    two medians does not. Per scene both still move between runs (docs/benchmarks.md,
    "Paired ratios": the measured spreads).
    """
    return float(np.median([g["total"] / o["total"] for o, g in zip(ours, glue)]))


def _speed_of(p: Pipeline, left: np.ndarray, right: np.ndarray, source: TargetSource,
              repeats: int, folder: Path | None = None) -> dict[str, Any]:
    """Median compute times of the ROI pipeline, the OpenCV glue and our checked full frame.

    Compute = rectify + segment + match + range (loading and writing are the same work in
    every variant). The three are run interleaved, ``repeats`` times after a warm-up, so a
    busy machine slows them alike; the speed-ups are ratios of medians from one run. With a
    rendered scene ``folder`` (its truth and truth mask), the row's ``accuracy`` is the
    accuracy rule (:func:`uwrange.bench.speed_accuracy.accuracy_of`; None without a truth).
    """
    roi_runs, glue_runs, full_runs, fraction = [], [], [], math.nan
    for k in range(repeats + 1):  # the first run is the warm-up
        roi = p.measure_pair(left, right, MeasureRequest(source=source))
        glue_depths, glue_ms = opencv_glue(left, right, p, roi.target_masks)
        full = p.measure_full_frame(left, right, roi.target_masks, checked=True)
        fraction = roi.matched_area_fraction
        if k:
            roi_runs.append({**roi.timing_ms, "total": roi.compute_ms})
            glue_runs.append(glue_ms)
            full_runs.append(dict(full.timing_ms))
    roi_med, glue_med, full_med = (_stage_medians(r) for r in (roi_runs, glue_runs, full_runs))
    # The glue's depth is along the rectified axis; compare it with ours on the same axis.
    roi_rect = [float(np.nanmedian(roi.depth_m[m])) if m.any() else math.nan
                for m in roi.target_masks]
    return {"roi": roi_med, "glue": glue_med, "full_frame": full_med,
            "matched_area_fraction": fraction, "targets": len(roi.targets),
            "num_disparities": p.matcher.num_disparities,
            "speedup_total": glue_med["total"]["median"] / roi_med["total"]["median"],
            "speedup_paired": paired_speedup(roi_runs, glue_runs),
            "speedup_vs_checked": full_med["total"]["median"] / roi_med["total"]["median"],
            "speedup_match": glue_med["match"]["median"] / roi_med["match"]["median"],
            "depth_rel_diff_vs_glue": [(a - b) / b if b else math.nan
                                       for a, b in zip(roi_rect, glue_depths)],
            "accuracy": None if folder is None else accuracy_of(p, left, right, folder)}


def scene_speeds(root: Path, calibs: dict[str, StereoCalibration], config: RunConfig,
                 repeats: int, *, progress: Progress | None = None) -> list[dict[str, Any]]:
    """:func:`_speed_of` with the bundled model on every bundled scene (3-way SGBM).

    Air scenes use ``calibs["air"]``; water scenes ``calibs["water"]`` (the in-water
    pinhole calibration) and, when given, ``calibs["refractive"]`` too (one row each).
    """
    scenes = sorted(d for d in (root / "scenes").iterdir() if (d / "left.jpg").is_file())
    water_routes = [r for r in ("water", "refractive") if r in calibs]
    return _timed_scenes(scenes, lambda d: (["air"] if d.name.startswith("air") else water_routes),
                         calibs, config, repeats, progress)


def folder_speeds(root: Path, calib: StereoCalibration, config: RunConfig, repeats: int, *,
                  use_masks: bool = False, progress: Progress | None = None
                  ) -> list[dict[str, Any]]:
    """:func:`_speed_of` on every scene folder under ``root`` with one calibration.

    A scene folder holds ``left.jpg`` and ``right.jpg`` (or ``.png``) of the calibrated size.
    The targets are the bundled (or configured) model's; ``use_masks`` takes each folder's
    ``target_mask.png`` instead (raw left frame, non-zero = target; ``uwrange synth scene``
    writes one) for targets the model does not know. For timing one's own rig, or the
    rendered HD scene of docs/benchmarks.md, against the OpenCV glue.

    Raises
    ------
    DatasetError
        No scene folder under ``root``, or ``use_masks`` and a folder without its mask.
    """
    scenes = sorted(d for d in root.iterdir() if d.is_dir() and _pair(d) is not None) \
        if root.is_dir() else []
    if not scenes:
        raise DatasetError(f"expected scene folders with left.jpg and right.jpg (or .png) under "
                           f"{root}, found none: pass the folder that holds the scene folders")
    if use_masks:
        missing = [d.name for d in scenes if not (d / "target_mask.png").is_file()]
        if missing:
            raise DatasetError(f"expected target_mask.png in every scene folder, missing in "
                               f"{', '.join(missing[:3])}: add the masks or leave out --masks")
    return _timed_scenes(scenes, lambda d: ["calibration"], {"calibration": calib}, config,
                         repeats, progress, use_masks=use_masks)


def _pair(folder: Path) -> tuple[Path, Path] | None:
    """The scene's ``left``/``right`` images (JPEG or PNG), or None."""
    for ext in (".jpg", ".png"):
        left, right = folder / f"left{ext}", folder / f"right{ext}"
        if left.is_file() and right.is_file():
            return left, right
    return None


def _timed_scenes(scenes: list[Path], routes_of, calibs: dict[str, StereoCalibration],
                  config: RunConfig, repeats: int, progress: Progress | None, *,
                  use_masks: bool = False) -> list[dict[str, Any]]:
    """One :func:`_speed_of` row per scene folder and calibration ``calibs[r]``, ``r`` in
    ``routes_of(folder)`` (the row's ``medium``), with the accuracy rule where the folder
    has its truth."""
    segmenter = None if use_masks else _segmenter_or_none(config)
    pipelines: dict[str, Pipeline] = {}
    rows = []
    for k, folder in enumerate(scenes, start=1):
        left_path, right_path = _pair(folder)
        left, right = read_image(left_path), read_image(right_path)
        for medium in routes_of(folder):
            if progress:
                progress(f"speed: scene {folder.name}, {medium} ({k}/{len(scenes)})")
            if medium not in pipelines:
                pipelines[medium] = Pipeline(calibs[medium], config, segmenter=segmenter)
            row = _speed_of(pipelines[medium], left, right, _source(folder, segmenter), repeats,
                            folder=folder)
            rows.append({"scene": folder.name, "medium": medium,
                         "image_size": [int(left.shape[1]), int(left.shape[0])], **row})
    return rows


def area_sweep(left: np.ndarray, right: np.ndarray, calib: StereoCalibration, config: RunConfig, *,
               repeats: int, fractions=(0.02, 0.05, 0.1, 0.25, 0.5, 1.0)) -> list[dict[str, Any]]:
    """Match time of a centred target box of each area fraction (3-way SGBM), vs full frame."""
    p = Pipeline(calib, config)
    rl, rr = p.rectification.rectify_pair(left, right)
    gl, gr = to_gray(rl), to_gray(rr)
    w, h = calib.image_size
    rows = []
    for frac in fractions:
        bw, bh = max(8, int(w * math.sqrt(frac))), max(8, int(h * math.sqrt(frac)))
        box = ((w - bw) // 2, (h - bh) // 2, bw, bh)
        windows = None if frac >= 1.0 else merge_windows([crop_window(
            box, image_size_wh=(w, h), min_disparity=p.matcher.min_disparity,
            num_disparities=p.matcher.num_disparities, margin_px=config.matcher.margin_px)])
        times = repeat_timed(lambda: match_stereo(gl, gr, p.matcher, windows=windows),
                             repeats=repeats, warmup=1)
        rows.append({"target_area_fraction": frac,
                     "matched_area_fraction": 1.0 if windows is None else area_fraction(windows, (w, h)),
                     "match_ms": median_and_spread(times).as_dict(quartiles=False)})
    full = rows[-1]["match_ms"]["median"]
    for r in rows:
        r["speedup"] = full / r["match_ms"]["median"]
    return rows
