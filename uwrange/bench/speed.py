"""Speed of ``measure`` against full-frame matching: medians over repeats, stage times, ROI-area sweep.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.options import BenchOptions, Progress
from uwrange.bench.paper import _segmenter_or_none, _source
from uwrange.calib.model import StereoCalibration
from uwrange.errors import DatasetError
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.run import Pipeline, RoiSource
from uwrange.stereo.matching import match_stereo
from uwrange.stereo.roi import area_fraction, crop_window, merge_windows
from uwrange.timing import median_and_spread, repeat_timed, summarize_timings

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
            p, left, right, RoiSource("mask", mask_path=folder / "target_mask.png"), options.repeats)
    out["area_sweep"] = area_sweep(left, right, calib, config, repeats=options.repeats)
    return out


def _speed_of(p: Pipeline, left: np.ndarray, right: np.ndarray, source: RoiSource,
              repeats: int) -> dict[str, Any]:
    """Median stage times of the ROI pipeline and of full-frame matching (same masks)."""
    roi_runs, full_runs, fraction = [], [], math.nan
    for k in range(repeats + 1):  # the first run is the warm-up
        roi = p.measure_pair(left, right, source=source)
        full = p.measure_full_frame(left, right, roi.target_masks)
        fraction = roi.matched_area_fraction
        if k:
            roi_runs.append(dict(roi.timing_ms))
            full_runs.append(dict(full.timing_ms))
    roi_med, full_med = _stage_medians(roi_runs), _stage_medians(full_runs)
    return {"roi": roi_med, "full_frame": full_med, "matched_area_fraction": fraction,
            "targets": len(roi.targets), "num_disparities": p.matcher.num_disparities,
            "speedup_total": full_med["total"]["median"] / roi_med["total"]["median"],
            "speedup_match": full_med["match"]["median"] / roi_med["match"]["median"]}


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
