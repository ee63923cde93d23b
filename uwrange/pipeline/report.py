"""Presenting a measurement: the stable JSON document, the text summary, and the output files.

Everything here is built from a :class:`~uwrange.pipeline.result.Measurement` alone.

The JSON schema (``format: uwrange-measure/1``) is documented in ``docs/measure.md``; scripts
depend on it, so keys are only ever added, never renamed.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.calib.volume import FARTHER, NEARER, depth_position
from uwrange.io.atomic import atomic_update
from uwrange.io.formats import (
    provenance,
    write_depth_npy,
    write_depth_png_mm,
    write_json,
    write_mask_png,
    write_ply,
)
from uwrange.pipeline.result import Measurement
from uwrange.pipeline.pair_result import PairResult
from uwrange.stereo.ranging import target_points_m
from uwrange.timing import format_timing_report
from uwrange.viz.colormap import write_depth_colormap, write_disparity_colormap
from uwrange.viz.html import measurement_page, write_page
from uwrange.viz.overlay import write_overlay

__all__ = ["MEASURE_FORMAT", "result_document", "format_summary", "write_measure_outputs"]

MEASURE_FORMAT = "uwrange-measure/1"


def _target_dict(index: int, t) -> dict[str, Any]:
    d = t.to_dict()
    d["id"] = index
    # The name users look for: the fraction of the target's pixels that were matched (valid
    # and within the working range); below 0.6 the target is marked unreliable (ranging.py).
    d["matched_fraction"] = d["valid_fraction"]
    return d


def result_document(m: Measurement) -> dict[str, Any]:
    """The JSON document of a measurement (see ``docs/measure.md`` for every key)."""
    result, calib, g, config = m.result, m.calibration, m.result.geometry, m.config
    doc: dict[str, Any] = {
        "format": MEASURE_FORMAT,
        "made_by": provenance(),
        "units": "metres, pixels of the rectified left image, milliseconds",
        "left": m.left, "right": m.right,
        "calibration": {
            "path": str(m.calibration_path) if m.calibration_path else None,
            "medium": calib.medium, "refraction_model": calib.refraction_model,
            "water_index": calib.water_index, "focal_px": g.focal_px,
            "baseline_m": g.baseline_m, "centre_shift_m": g.centre_shift_m,
            "doffs_px": g.doffs_px, "image_size": list(calib.image_size),
            "board_depth_m": None if calib.board_depth_m is None else list(calib.board_depth_m),
        },
        "model": ({"path": str(m.model_path), "classes": list(m.target_classes)}
                  if m.source.kind == "model" else None),
        "roi_source": m.source.kind.value,
        "matching": "full-frame" if m.full_frame else "roi",
        "variant": m.variant,
        "matcher": {"mode": result.matcher.mode, "block_size": result.matcher.block_size,
                    "min_disparity": result.matcher.min_disparity,
                    "num_disparities": result.matcher.num_disparities,
                    "margin_px": config.matcher.margin_px,
                    "adaptive_range": config.matcher.adaptive_range,
                    "lr_check": result.matcher.lr_check},
        "working_range_m": [config.min_distance_m, config.max_distance_m],
        "windows": [[w.x0, w.y0, w.x1, w.y1] for w in result.windows],
        "window_disparity_ranges": [list(r) for r in result.window_ranges],
        "matched_area_fraction": result.matched_area_fraction,
        "targets": [_target_dict(i + 1, t) for i, t in enumerate(result.targets)],
        "point": None if result.point is None else result.point.to_dict(),
        "timing_ms": m.timing_ms,
        "warnings": list(result.warnings),
        "output_dir": None if m.output_dir is None else str(m.output_dir),
        "setup_ms": m.setup_ms,
    }
    for d in doc["targets"]:  # inside the depths the calibration was fitted at? (calib/volume.py)
        d["calibrated_depths"] = depth_position(d["depth_m"], calib.board_depth_m)
    for d, fraction in zip(doc["targets"], result.ambiguous_fractions):  # the per-target plan
        d["ambiguous_fraction"] = fraction  # periodic texture (stereo/ambiguity.py)
    for d, evidence in zip(doc["targets"], result.object_evidence):  # the model's blobs
        d["object_evidence"] = evidence  # is it an object? (stereo/objectness.py)
    for d, confidence in zip(doc["targets"], result.confidences):  # the model's blobs
        d["confidence"] = round(confidence, 4)
    for d, length in zip(doc["targets"], result.target_lengths):  # stereo/target_length.py
        d["target_length"] = None if length is None else length.to_json()
    if result.vertical_residual is not None:  # the rectified rows line up? (stereo/epipolar.py)
        vr = result.vertical_residual
        doc["rectification_vertical_error_px"] = vr.offset_px
        doc["rectification_vertical_spread_px"] = vr.spread_px
        doc["rectification_vertical_matches"] = vr.matches
    if result.geometric_check is not None:  # only when the mask check by geometry ran
        doc["refinement"] = result.geometric_check
    if result.target_at is not None:  # --target-at: the seed and the route taken
        doc["target_at"] = result.target_at
    if result.full_frame is not None:
        ff = result.full_frame
        doc["full_frame"] = {"timing_ms": dict(ff.timing_ms),
                             "targets": [_target_dict(i + 1, t) for i, t in enumerate(ff.targets)]}
        # Compute only: loading and writing are the same work with or without ROI.
        doc["speedup"] = ff.timing_ms["total"] / result.compute_ms
        doc["agreement"] = _agreement(result, ff)
    if result.full_frame_checked is not None:
        fc = result.full_frame_checked
        doc["full_frame_checked"] = {
            "timing_ms": dict(fc.timing_ms),
            "targets": [_target_dict(i + 1, t) for i, t in enumerate(fc.targets)]}
        doc["speedup_vs_checked"] = fc.timing_ms["total"] / result.compute_ms
    return doc


def _agreement(roi: PairResult, full: PairResult) -> dict[str, Any]:
    """How far the ROI result is from the full-frame one inside the targets."""
    per_target = []
    for mask, a, b in zip(roi.target_masks, roi.targets, full.targets):
        da, db = roi.disparity_px[mask], full.disparity_px[mask]
        both = np.isfinite(da) & np.isfinite(db)
        same = both & (da == db)
        per_target.append({
            "depth_rel_diff": (a.depth_m - b.depth_m) / b.depth_m if b.depth_m else math.nan,
            "identical_fraction": float(same.sum() / max(both.sum(), 1)),
            "max_abs_diff_px": float(np.max(np.abs(da[both] - db[both]))) if both.any() else math.nan,
            "validity_changed_fraction": float(np.mean(np.isfinite(da) != np.isfinite(db)))
            if mask.any() else math.nan,
        })
    return {"targets": per_target}


def format_summary(doc: dict[str, Any]) -> str:
    """Human-readable summary (millimetres for people, as the conventions say)."""
    lines = []
    cal = doc["calibration"]
    lines.append(f"calibration: {cal['path'] or '(in memory)'} ({cal['medium']}, "
                 f"model {cal['refraction_model']}, f = {cal['focal_px']:.1f} px, "
                 f"B = {1000 * cal['baseline_m']:.2f} mm)")
    if doc["model"]:
        lines.append(f"segmentation: {doc['model']['path']} (classes {', '.join(doc['model']['classes'])})")
    else:
        lines.append(f"target from: --{doc['roi_source']}")
    m = doc["matcher"]
    lines.append(f"matching: {doc['matching']} ({m['mode']}, disparities {m['min_disparity']}.."
                 f"{m['min_disparity'] + m['num_disparities'] - 1} px for "
                 f"{doc['working_range_m'][0]:g}-{doc['working_range_m'][1]:g} m; "
                 f"{100 * doc['matched_area_fraction']:.1f} % of the image matched)")
    if "rectification_vertical_error_px" in doc:  # stereo/epipolar.py
        v, n = doc["rectification_vertical_error_px"], doc["rectification_vertical_matches"]
        lines.append(f"rectification check: right rows {v:+.2f} px from the left ones (median of "
                     f"{n} corners)" if v is not None else
                     f"rectification check: not measurable ({n} distinct corners matched)")
    for w, r in zip(doc["windows"], doc["window_disparity_ranges"]):
        lines.append(f"  window x {w[0]}..{w[2] - 1}, y {w[1]}..{w[3] - 1}: disparities "
                     f"{r[0]}..{r[0] + r[1] - 1} px")
    if not doc["targets"]:
        lines.append("no target")
    for t in doc["targets"]:
        flag = "" if t["reliable"] else f"  UNRELIABLE: {t['reason']}"
        lines.append(
            f"target {t['id']}: depth {1000 * t['depth_m']:.1f} +- {1000 * t['uncertainty_m']:.1f} mm "
            f"({100 * t['uncertainty_confidence']:.0f} %), "
            f"range {1000 * t['range_m']:.1f} mm, size {1000 * t['size_m'][0]:.0f} x "
            f"{1000 * t['size_m'][1]:.0f} mm, valid {100 * t['valid_fraction']:.0f} % "
            f"of {t['target_px']} px{flag}" if t["valid_px"] else
            f"target {t['id']}: no valid disparity ({t['reason']})")
    if doc.get("point"):
        p = doc["point"]
        lines.append(f"point ({p['u']:.1f}, {p['v']:.1f}): depth {1000 * p['depth_m']:.1f} mm, "
                     f"range {1000 * p['range_m']:.1f} mm")
    depths = cal.get("board_depth_m")
    for t in doc["targets"]:
        if t.get("calibrated_depths") in (NEARER, FARTHER):
            lines.append(f"note: target {t['id']} lies {t['calibrated_depths']} than the "
                         f"calibration's boards ({depths[0]:.2f}-{depths[1]:.2f} m): the "
                         "calibration is extrapolated there")
    for w in doc["warnings"]:
        lines.append(f"warning: {w}")
    ref = doc.get("full_frame", {}).get("timing_ms") if doc.get("full_frame") else None
    lines.append(format_timing_report(doc["timing_ms"], reference_ms=ref))
    if ref:
        lines.append(f"speed-up vs rectify + one full-frame SGBM (the glue's matching; same "
                     f"ranging): {doc['speedup']:.2f}x")
        if doc.get("speedup_vs_checked"):
            lines.append(f"speed-up vs full frame with the mirrored left-right pass: "
                         f"{doc['speedup_vs_checked']:.2f}x")
        for i, a in enumerate(doc["agreement"]["targets"], start=1):
            lines.append(f"  target {i}: depth differs by {100 * a['depth_rel_diff']:+.3f} %, "
                         f"{100 * a['identical_fraction']:.1f} % of disparities identical "
                         f"(max diff {a['max_abs_diff_px']:.3f} px)")
    return "\n".join(lines)


def write_measure_outputs(m: Measurement, out_dir: str | Path) -> Measurement:
    """Write overlay, colour maps, depth (16-bit mm PNG and .npy), PLY per target, mask and
    ``result.json`` (last: it records the writing time) into ``out_dir``, as one set.

    The files are written into a temporary sibling folder and join ``out_dir`` together
    (:func:`~uwrange.io.atomic.atomic_update`): an interrupted or failed run (Ctrl-C,
    SIGTERM, full disk) leaves ``out_dir`` as it was; other files already in it are kept;
    a second run writing into the same folder at the same time is refused (its lock).

    Returns
    -------
    Measurement
        ``m`` with its output folder and writing time recorded.

    Raises
    ------
    InputError
        ``out_dir`` is a file, or another run is writing into it.
    EnvironmentFault
        The disk is full or the folder not writable (nothing is left half-written).
    """
    t0 = time.perf_counter()
    out = Path(out_dir)
    with atomic_update(out, last=("result.json",)) as tmp:
        _write_measure_files(m, tmp)
        written = m.written(out, 1000 * (time.perf_counter() - t0))
        doc = result_document(written)
        # One self-contained page to look at (images inline), beside the files it shows.
        write_page(tmp / "report.html", measurement_page(doc, images={
            "overlay": tmp / "overlay.png", "depth (colour map)": tmp / "depth_color.png",
            "disparity (colour map)": tmp / "disparity.png"}))
        write_json(tmp / "result.json", doc)
    return written


#: The overlay's short word for why a target is not reliable, by the start of its reason (the
#: summary and the JSON carry the whole reason).
_SHORT_REASONS = (("not shown to be an object", "not an object"),
                  ("the model is not sure", "model unsure"),
                  ("periodic texture", "periodic texture"))


def _overlay_flag(reason: str | None) -> str:
    """`` (why)`` for an unreliable target's overlay label."""
    for start, word in _SHORT_REASONS:
        if reason and reason.startswith(start):
            return f" ({word})"
    return " (unreliable)"


def _length_text(length) -> str:
    """``, L 593+ mm`` (``+``: a lower bound, the target leaves the image) for a label."""
    if length is None:
        return ""
    return f", L {1000 * length.length_m:.0f}{'+' if length.lower_bound else ''} mm"


def _write_measure_files(m: Measurement, out: Path) -> None:
    """Every output file but ``result.json``, into the folder ``out``."""
    result = m.result
    depth = result.depth_m
    lengths = list(result.target_lengths) + [None] * (len(result.targets) - len(result.target_lengths))
    labels = [f"#{i + 1} {1000 * t.depth_m:.0f} mm" if math.isfinite(t.depth_m)
              else f"#{i + 1} no depth" for i, t in enumerate(result.targets)]
    suffixes = [_length_text(length) + ("" if t.reliable else _overlay_flag(t.reason))
                for t, length in zip(result.targets, lengths)]
    write_overlay(out / "overlay.png", result.rectified_left, result.target_masks, labels,
                  title="uwrange measure",
                  uncertainties_m=[t.uncertainty_m if math.isfinite(t.uncertainty_m) else None
                                   for t in result.targets],
                  sizes_m=[t.size_m if all(map(math.isfinite, t.size_m)) else None
                           for t in result.targets], suffixes=suffixes)
    write_disparity_colormap(out / "disparity.png", result.disparity_px)
    write_depth_colormap(out / "depth_color.png", depth, focus=result.target_union
                         if result.target_union.any() else None)
    write_depth_png_mm(out / "depth_mm.png", depth)
    write_depth_npy(out / "depth.npy", depth)
    write_mask_png(out / "mask.png", result.target_union)
    colours = result.rectified_left if result.rectified_left.ndim == 3 else None
    lo, hi = m.config.min_distance_m, m.config.max_distance_m
    for i, mask in enumerate(result.target_masks, start=1):
        # The target's pixels only: no full-frame point cloud is made.
        points, (rows, cols) = target_points_m(result.disparity_px, mask, result.geometry)
        with np.errstate(invalid="ignore"):
            sel = np.all(np.isfinite(points), axis=1) & (points[:, 2] >= lo) & (points[:, 2] <= hi)
        write_ply(out / f"target_{i}.ply", points[sel],
                  colors_bgr=None if colours is None else colours[rows[sel], cols[sel]],
                  comments=(f"target {i}", "frame: physical left camera (x_cam = R1^T x_rect), metres"))
