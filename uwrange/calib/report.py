"""Calibration quality report: a text summary and PNG charts drawn with OpenCV.

* ``per_view_errors.png`` - per-view reprojection RMS bars for the left and right camera, as
  MATLAB's Stereo Camera Calibrator shows them, with the mean line; pruned views in red.
* ``coverage_left.png`` / ``coverage_right.png`` - all used corners over the image, with the
  occupancy grid (cells without corners shaded), so uncovered edges are visible.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from uwrange.calib.zhang import CalibrationResult

__all__ = ["format_summary", "draw_per_view_errors", "draw_coverage", "write_report"]

_BLUE, _ORANGE, _RED, _GREY, _BLACK = (200, 120, 30), (30, 140, 240), (40, 40, 220), (160, 160, 160), (0, 0, 0)


def _quality(epi_px: float) -> str:
    if not np.isfinite(epi_px):
        return "unknown"
    return "excellent" if epi_px < 0.1 else ("acceptable" if epi_px < 0.25 else "poor")


def format_summary(result: "CalibrationResult") -> str:
    """Human-readable summary (lengths in mm, as printed for people)."""
    c = result.calibration
    lines = [
        f"views used: {len(result.views.names)}   rejected: {len(result.rejected)}",
        f"RMS reprojection error: left {c.rms_px['left']:.3f} px, right {c.rms_px['right']:.3f} px, "
        f"stereo {c.rms_px['stereo']:.3f} px",
        f"epipolar error after rectification: {c.epipolar_error_px:.3f} px RMS, "
        f"{result.epipolar_max_px:.3f} px max ({_quality(c.epipolar_error_px)}; ROS: < 0.25 "
        "acceptable, < 0.1 excellent)",
        f"baseline: {c.baseline_m * 1e3:.2f} mm   medium: {c.medium}   model: {c.refraction_model}"
        f"   distortion: {result.distortion_model}",
    ]
    for side, K, D, cov in (("left", c.K_left, c.dist_left, result.coverage_left),
                            ("right", c.K_right, c.dist_right, result.coverage_right)):
        lines.append(f"{side:5s}: fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} cy {K[1, 2]:.2f}"
                     f"  dist [{', '.join(f'{v:+.4f}' for v in D)}]  coverage {cov.grid_fraction:.0%}"
                     f" (edges {cov.edge_fraction:.0%})")
    for r in result.rejected:
        lines.append(f"rejected {r.name}: {r.reason}")
    for w in result.warnings:
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def draw_per_view_errors(result: "CalibrationResult", *, width: int = 900,
                         height: int = 420) -> np.ndarray:
    """Bar chart (H, W, 3) BGR of per-view RMS, left and right bars per view, mean line."""
    c = result.calibration
    names = list(c.view_names) + list(result.pruned)
    errs = [tuple(e[:2]) for e in c.per_view_rms_px] + [v[:2] for v in result.pruned.values()]
    img = np.full((height, width, 3), 255, np.uint8)
    if not names:
        return img
    x0, y0, x1, y1 = 60, 30, width - 20, height - 70
    used = np.asarray(c.per_view_rms_px[:, :2]) if len(c.per_view_rms_px) else np.zeros((0, 2))
    mean = float(used.mean()) if used.size else 0.0
    # The scale follows the used views; pruned views (often far larger) are clipped at the top.
    top = max(float(np.max(used)) if used.size else max(max(e) for e in errs), mean, 1e-6) * 1.2
    cv2.line(img, (x0, y1), (x1, y1), _BLACK, 1)
    cv2.line(img, (x0, y0), (x0, y1), _BLACK, 1)
    for k in range(5):
        v = top * k / 4
        y = int(y1 - (y1 - y0) * k / 4)
        cv2.line(img, (x0 - 4, y), (x0, y), _BLACK, 1)
        cv2.putText(img, f"{v:.2f}", (5, y + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, _BLACK, 1)
    slot = (x1 - x0) / len(names)
    bar = max(1, int(slot * 0.35))
    for i, (name, (el, er)) in enumerate(zip(names, errs)):
        pruned = name in result.pruned
        xs = int(x0 + slot * i + slot * 0.1)
        for j, (e, col) in enumerate(((el, _BLUE), (er, _ORANGE))):
            h = int(min(e, top) / top * (y1 - y0))
            cv2.rectangle(img, (xs + j * bar, y1 - h), (xs + (j + 1) * bar - 1, y1),
                          _RED if pruned else col, -1)
        label = name[-6:] + (" x" if pruned else "")
        cv2.putText(img, label, (xs, y1 + 14 + 12 * (i % 3)), cv2.FONT_HERSHEY_SIMPLEX, 0.35,
                    _RED if pruned else _BLACK, 1)
    ym = int(y1 - mean / top * (y1 - y0))
    cv2.line(img, (x0, ym), (x1, ym), (0, 160, 0), 1)
    cv2.putText(img, f"mean {mean:.3f} px", (x1 - 140, max(ym - 5, 12)), cv2.FONT_HERSHEY_SIMPLEX,
                0.45, (0, 160, 0), 1)
    cv2.putText(img, "per-view RMS (px): left blue, right orange, pruned red", (x0, 18),
                cv2.FONT_HERSHEY_SIMPLEX, 0.5, _BLACK, 1)
    return img


def draw_coverage(result: "CalibrationResult", side: str) -> np.ndarray:
    """Image-sized (H, W, 3) BGR picture of all used corners of one camera and empty cells."""
    w, h = result.views.image_size
    corners = result.views.left_px if side == "left" else result.views.right_px
    cov = result.coverage_left if side == "left" else result.coverage_right
    img = np.full((h, w, 3), 255, np.uint8)
    gr, gc = cov.occupied.shape
    for r in range(gr):
        for c in range(gc):
            p0 = (int(c * w / gc), int(r * h / gr))
            p1 = (int((c + 1) * w / gc) - 1, int((r + 1) * h / gr) - 1)
            if not cov.occupied[r, c]:
                cv2.rectangle(img, p0, p1, (200, 200, 255), -1)
            cv2.rectangle(img, p0, p1, _GREY, 1)
    for k, pts in enumerate(corners):
        hue = int(180 * k / max(len(corners), 1))
        col = cv2.cvtColor(np.uint8([[[hue, 255, 200]]]), cv2.COLOR_HSV2BGR)[0, 0].tolist()
        for u, v in pts:
            cv2.circle(img, (int(round(u)), int(round(v))), 2, col, -1)
    cv2.putText(img, f"{side}: coverage {cov.grid_fraction:.0%}, edges {cov.edge_fraction:.0%}",
                (10, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, _BLACK, 2)
    return img


def write_report(result: "CalibrationResult", report_dir: str | os.PathLike) -> list[Path]:
    """Write ``summary.txt``, ``per_view_errors.png``, ``coverage_left.png`` and
    ``coverage_right.png`` into ``report_dir`` (created); returns the paths."""
    out = Path(report_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / "summary.txt", out / "per_view_errors.png", out / "coverage_left.png",
             out / "coverage_right.png"]
    paths[0].write_text(format_summary(result) + "\n", encoding="utf-8")
    cv2.imwrite(str(paths[1]), draw_per_view_errors(result))
    cv2.imwrite(str(paths[2]), draw_coverage(result, "left"))
    cv2.imwrite(str(paths[3]), draw_coverage(result, "right"))
    return paths
