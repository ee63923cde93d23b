"""Calibration quality report: a text summary, matplotlib charts and one self-contained HTML page.

:func:`write_report` composes it from a :class:`~uwrange.calib.zhang.CalibrationResult` (and,
when given, the image pairs, for the pictures that need the images):

* ``per_view_errors.png`` - left, right and stereo RMS per view, pruned views hatched with the
  error that pruned them (MATLAB's Stereo Camera Calibrator shows the same bars);
* ``residuals.png`` - residual scatter and residual vector field per camera (as mrcal);
* ``coverage_left.png`` / ``coverage_right.png`` - all corners over the image, empty cells,
  and a warning when a quarter of the image along one side holds no corner;
* ``board_poses.png`` - board poses and both cameras in 3D (MATLAB's extrinsics view);
* ``corners_worst.png`` / ``corners_best.png`` - detected vs reprojected corners;
* ``rectified_pair.png`` - the best view rectified, with epipolar lines (needs the images);
* ``parameters.png`` - intrinsics and extrinsics with standard deviations;
* ``depth_error.png`` - depth uncertainty vs distance implied by the calibration;
* ``summary.txt`` and ``report.html`` (everything above on one page, images inline).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from uwrange.calib.covariance import stereo_covariance
from uwrange.calib.uncertainty import BUDGET_DISTANCES_M, calibration_budget_m
from uwrange.calib.volume import board_depth_line
from uwrange.errors import InputError
from uwrange.io.atomic import atomic_write

if TYPE_CHECKING:  # pragma: no cover
    from uwrange.calib.zhang import CalibrationResult, ImagePair

__all__ = ["COVERAGE_GAP_FRACTION", "format_summary", "coverage_gaps", "board_poses",
           "reprojection", "stereo_parameter_std", "depth_sigma_m", "draw_per_view_errors",
           "draw_coverage", "report_charts", "write_report"]

#: A band this wide (fraction of the image width or height) along one side without any corner
#: triggers a warning; see :func:`coverage_gaps`.
COVERAGE_GAP_FRACTION = 0.25


def _quality(epi_px: float) -> str:
    if not np.isfinite(epi_px):
        return "unknown"
    return "excellent" if epi_px < 0.1 else ("acceptable" if epi_px < 0.25 else "poor")


def coverage_gaps(corner_sets: Sequence[np.ndarray], image_size: tuple[int, int], *,
                  fraction: float = COVERAGE_GAP_FRACTION) -> list[str]:
    """Sides of the image whose outer band holds no corner at all.

    Parameters
    ----------
    corner_sets : sequence of ndarray, shape (N, 2)
        Corners of all views of one camera (px).
    image_size : tuple of int
        ``(width, height)``.
    fraction : float, optional
        Band width as a fraction of the image width (left/right) or height (top/bottom).

    Returns
    -------
    list of str
        One sentence per empty band, e.g. ``"no corner in the right 25 % of the image (u >
        480 px)"``.

    Notes
    -----
    Why a quarter: lens distortion is a polynomial in the radius r (k1 r^2 + k2 r^4 + k3 r^6).
    When no corner lies in the outer quarter of the width, the corners reach at most half the
    half-width from the centre on that side, so the model is extrapolated to twice the radius
    it was fitted on: the r^6 term grows 2^6 = 64-fold there, unconstrained by any data.
    Smaller gaps are reported by the coarser edge-cell coverage (``Coverage.edge_fraction``).
    """
    w, h = image_size
    if not 0.0 < fraction < 0.5:
        raise InputError(f"expected a band fraction in (0, 0.5), got {fraction}")
    pts = (np.concatenate([np.asarray(c, float).reshape(-1, 2) for c in corner_sets])
           if len(corner_sets) else np.zeros((0, 2)))
    pct = f"{100 * fraction:g} %"
    bands = (("left", pts[:, 0] < fraction * w, f"u < {fraction * w:.0f} px"),
             ("right", pts[:, 0] > (1 - fraction) * w, f"u > {(1 - fraction) * w:.0f} px"),
             ("top", pts[:, 1] < fraction * h, f"v < {fraction * h:.0f} px"),
             ("bottom", pts[:, 1] > (1 - fraction) * h, f"v > {(1 - fraction) * h:.0f} px"))
    return [f"no corner in the {side} {pct} of the image ({where}): distortion there is "
            f"extrapolated; add views with the board near that edge"
            for side, inside, where in bands if not inside.any()]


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
    budget = calibration_budget_m(c)
    lines.append("depth error from the calibration alone (95 %, no matching noise): " + ", ".join(
        f"{z:g} m +- {1000 * u:.1f} mm" for z, u in zip(BUDGET_DISTANCES_M, budget)))
    if c.board_depth_m is not None:
        lines.append(board_depth_line(c))
    for r in result.rejected:
        lines.append(f"rejected {r.name}: {r.reason}")
    for w in _all_warnings(result):
        lines.append(f"warning: {w}")
    return "\n".join(lines)


def _all_warnings(result: "CalibrationResult") -> list[str]:
    out = list(result.warnings)
    for side, corners in (("left", result.views.left_px), ("right", result.views.right_px)):
        out += [f"{side} camera: {g}" for g in coverage_gaps(corners, result.views.image_size)]
    return out


# --------------------------------------------------------------------------- geometry

def board_poses(result: "CalibrationResult") -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Board pose ``(rvec, tvec)`` of every used view in the left camera frame.

    Those of the final ``cv2.stereoCalibrate`` when the result kept them, otherwise
    ``cv2.solvePnP`` on the left corners with the calibrated left lens (results built by
    hand, e.g. in tests).
    """
    if len(result.board_rvecs) == len(result.views.names):
        return ([np.asarray(r, float).reshape(3) for r in result.board_rvecs],
                [np.asarray(t, float).reshape(3) for t in result.board_tvecs])
    c = result.calibration
    rv, tv = [], []
    for k, pts in enumerate(result.views.left_px):
        obj = result.views.object_points(k, np.float64)
        ok, r, t = cv2.solvePnP(obj, np.asarray(pts, np.float64).reshape(-1, 1, 2), c.K_left,
                                c.dist_left)
        rv.append(r.reshape(3))
        tv.append(t.reshape(3))
    return rv, tv


def _project(obj, rvec, tvec, K, D) -> np.ndarray:
    return cv2.projectPoints(obj, np.asarray(rvec, float), np.asarray(tvec, float), K, D)[0].reshape(-1, 2)


def reprojection(result: "CalibrationResult") -> dict[str, list[np.ndarray]]:
    """Reprojected board corners of every used view in both cameras.

    Returns
    -------
    dict
        ``{"left": [(N, 2), ...], "right": [...]}``: ``K, dist`` projection of the board at
        its pose; for the right camera the pose is composed with ``R, T``
        (``x_right = R x_left + T``). Residuals are ``detected - reprojected``.
    """
    c = result.calibration
    rR = cv2.Rodrigues(c.R)[0]
    out: dict[str, list[np.ndarray]] = {"left": [], "right": []}
    for k, (rv, tv) in enumerate(zip(*board_poses(result))):
        obj = result.views.object_points(k, np.float64)
        out["left"].append(_project(obj, rv, tv, c.K_left, c.dist_left))
        r2, t2 = cv2.composeRT(rv.reshape(3, 1), tv.reshape(3, 1), rR, c.T.reshape(3, 1))[:2]
        out["right"].append(_project(obj, r2, t2, c.K_right, c.dist_right))
    return out


def stereo_parameter_std(result: "CalibrationResult") -> dict[str, np.ndarray | float]:
    """Standard deviations of the joint stereo solution from the Jacobian at the optimum.

    Returns
    -------
    dict
        ``left``, ``right``: std of ``fx, fy, cx, cy, dist...`` (px, unitless); ``rvec``: of
        the right-from-left rotation vector (rad); ``T``: of the translation (m);
        ``baseline_m``: of ``|T|``; ``sigma_px``: the residual standard deviation used.

    Notes
    -----
    The diagonal of :func:`uwrange.calib.covariance.stereo_covariance` (``C = s^2 (J^T J)^-1``
    over both lenses, the rig and the board poses). The baseline's variance is
    ``g^T C_T g`` with ``g = T / |T|``. Only valid near the optimum and for well-posed data;
    a singular ``J^T J`` gives NaN.
    """
    c = result.calibration
    objs = [result.views.object_points(k, np.float64) for k in range(len(result.views.names))]
    rv, tv = board_poses(result)
    cov, nl, s2 = stereo_covariance(c, objs, list(result.views.left_px),
                                    list(result.views.right_px), rv, tv)
    std = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    g = c.T / max(np.linalg.norm(c.T), 1e-300)
    cT = cov[2 * nl + 3:2 * nl + 6, 2 * nl + 3:2 * nl + 6]
    return {"left": std[:nl], "right": std[nl:2 * nl], "rvec": std[2 * nl:2 * nl + 3],
            "T": std[2 * nl + 3:2 * nl + 6], "baseline_m": float(np.sqrt(max(g @ cT @ g, 0.0))),
            "sigma_px": math.sqrt(s2)}


def depth_sigma_m(depth_m: np.ndarray, *, focal_px: float, baseline_m: float,
                  disparity_sigma_px: float) -> np.ndarray:
    """One-sigma depth error from disparity noise, ``sigma_Z = Z^2 / (f B) sigma_d``.

    From ``Z = f B / d``: ``dZ/dd = -f B / d^2 = -Z^2 / (f B)`` (first order, d >> sigma_d).
    """
    z = np.asarray(depth_m, float)
    return z ** 2 / (focal_px * baseline_m) * disparity_sigma_px


# ----------------------------------------------------------------------------- charts

def _view_rows(result: "CalibrationResult"):
    c = result.calibration
    names = list(c.view_names) + list(result.pruned)
    errs = np.vstack([np.asarray(c.per_view_rms_px, float).reshape(-1, 3),
                      np.asarray(list(result.pruned.values()), float).reshape(-1, 3)])
    return names, errs, [False] * len(c.view_names) + [True] * len(result.pruned)


def draw_per_view_errors(result: "CalibrationResult") -> np.ndarray:
    """Per-view RMS bars (left, right, stereo), pruned views with their error; BGR (H, W, 3)."""
    from uwrange.viz.charts import per_view_error_chart

    names, errs, pruned = _view_rows(result)
    used = np.asarray(result.calibration.per_view_rms_px, float).reshape(-1, 3)
    mean = float(used[:, 2].mean()) if used.size else float("nan")
    return per_view_error_chart(names, errs, pruned, mean_stereo_px=mean)


def draw_coverage(result: "CalibrationResult", side: str) -> np.ndarray:
    """Coverage of one camera's image by the corners of all used views; BGR (H, W, 3)."""
    from uwrange.viz.charts import coverage_chart

    if side not in ("left", "right"):
        raise InputError(f"expected side 'left' or 'right', got {side!r}")
    corners = result.views.left_px if side == "left" else result.views.right_px
    cov = result.coverage_left if side == "left" else result.coverage_right
    gaps = coverage_gaps(corners, result.views.image_size)
    if cov.edge_fraction < 0.5:
        gaps.insert(0, f"only {cov.edge_fraction:.0%} of the outer cells hold corners (< 50 %)")
    return coverage_chart(list(corners), cov.occupied, result.views.image_size,
                          title=f"{side} camera: {len(corners)} views, cells covered "
                                f"{cov.grid_fraction:.0%}, outer cells {cov.edge_fraction:.0%}",
                          warnings=gaps)


def _pair_images(pair: "ImagePair") -> tuple[np.ndarray, np.ndarray]:
    from uwrange.io.images import read_image

    if pair.side_by_side:
        frame = read_image(pair.left_path, mode="gray")
        half = frame.shape[1] // 2
        return frame[:, :half], frame[:, half:]
    return read_image(pair.left_path, mode="gray"), read_image(pair.right_path, mode="gray")


def _fmt_pm(value: float, std: float, digits: int = 3) -> str:
    if not math.isfinite(std):
        return f"{value:.{digits}f}"
    return f"{value:.{digits}f} ± {std:.{digits}f}"


def _parameter_rows(result: "CalibrationResult", std: dict) -> list[tuple[str, str, str]]:
    c = result.calibration
    names = ["fx (px)", "fy (px)", "cx (px)", "cy (px)"] + [
        f"{k}" for k in ("k1", "k2", "p1", "p2", "k3", "k4", "k5", "k6")[:c.dist_left.size]]
    rows = []
    for side, K, D, mono in (("left", c.K_left, c.dist_left, result.std_intrinsics_left),
                             ("right", c.K_right, c.dist_right, result.std_intrinsics_right)):
        vals = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], D])
        for k, name in enumerate(names):
            digits = 2 if k < 4 else 5
            mono_s = float(mono[k]) if mono is not None and k < len(mono) else float("nan")
            rows.append((f"{side} {name}", _fmt_pm(vals[k], float(std[side][k]), digits),
                         "-" if not math.isfinite(mono_s) else f"{mono_s:.{digits}f}"))
    rvec_deg = np.degrees(cv2.Rodrigues(c.R)[0].ravel())
    for k, axis in enumerate("xyz"):
        rows.append((f"rotation {axis} (deg)",
                     _fmt_pm(rvec_deg[k], math.degrees(float(std["rvec"][k])), 4), "-"))
    for k, axis in enumerate("xyz"):
        rows.append((f"T{axis} (mm)", _fmt_pm(1e3 * c.T[k], 1e3 * float(std["T"][k]), 3), "-"))
    rows.append(("baseline |T| (mm)", _fmt_pm(1e3 * c.baseline_m, 1e3 * std["baseline_m"], 3), "-"))
    return rows


def report_charts(result: "CalibrationResult", *, pairs: Sequence["ImagePair"] | None = None
                  ) -> tuple[dict[str, tuple[np.ndarray, str]], list[tuple[str, str, str]]]:
    """Every chart of the report, in memory.

    Returns
    -------
    charts : dict
        File name -> (BGR image (H, W, 3), caption).
    parameter_rows : list of tuple of str
        ``(parameter, value ± std of the joint fit, std of the per-camera fit)``.
    """
    from uwrange.calib.rectification import build_rectification, rectify_points
    from uwrange.viz.charts import (
        board_poses_chart,
        corners_chart,
        depth_error_chart,
        rectified_pair_chart,
        residual_chart,
        table_chart,
    )

    c, views = result.calibration, result.views
    size = views.image_size
    charts: dict[str, tuple[np.ndarray, str]] = {}
    charts["per_view_errors.png"] = (draw_per_view_errors(result), (
        "Per-view reprojection RMS. Used views: left and right camera from the final stereo "
        "fit, stereo = sqrt((left^2 + right^2) / 2). Pruned views (hatched, red names): the "
        "errors when they were dropped (left/right from the per-camera fit, stereo from the "
        "stereo fit with intrinsics fixed); values above the scale are written on the bar."))
    reproj = reprojection(result)
    res = {side: (np.concatenate(det), np.concatenate([d - r for d, r in zip(det, reproj[side])]))
           for side, det in (("left", views.left_px), ("right", views.right_px))}
    charts["residuals.png"] = (residual_chart(res, size), (
        "Residuals (detected - reprojected corner) of all used views: scatter with the RMS "
        "circle, and the same residuals as magnified arrows at their image position "
        "(a systematic pattern means the lens model does not fit)."))
    for side in ("left", "right"):
        charts[f"coverage_{side}.png"] = (draw_coverage(result, side), (
            f"{side} camera: corners of all used views; hatched cells hold no corner. A warning "
            "is shown when the outer quarter of the image along a side holds no corner."))
    rv, tv = board_poses(result)
    obj = views.board.object_points().astype(np.float64)
    boards = [(cv2.Rodrigues(r)[0] @ obj.T).T + t for r, t in zip(rv, tv)]
    cameras = {"left": (np.zeros(3), np.eye(3)), "right": (-c.R.T @ c.T, c.R.T)}
    charts["board_poses.png"] = (board_poses_chart(
        boards, (views.board.cols, views.board.rows), cameras,
        labels=[str(k + 1) for k in range(len(boards))]), (
        "Board poses (numbered in view order) and both cameras in the left camera frame "
        "(metres); frustums point along the optical axes."))
    per_view = np.asarray(c.per_view_rms_px, float).reshape(-1, 3)
    order = np.argsort(per_view[:, 2])
    best, worst = int(order[0]), int(order[-1])
    by_name = {p.name: p for p in (pairs or ())}
    images = {}
    for k in {best, worst}:
        pair = by_name.get(views.names[k])
        images[k] = _pair_images(pair) if pair is not None else (None, None)
    for tag, k in (("worst", worst), ("best", best)):
        charts[f"corners_{tag}.png"] = (corners_chart(
            {"left": images[k][0], "right": images[k][1]},
            {"left": (views.left_px[k], reproj["left"][k]),
             "right": (views.right_px[k], reproj["right"][k])}, size,
            title=f"{tag} view {views.names[k]}: stereo RMS {per_view[k, 2]:.3f} px"), (
            f"The {tag} used view: detected corners (green circles), reprojected corners (red "
            "crosses) and the error magnified 10x (yellow)."))
    if images[best][0] is not None:
        rect = build_rectification(c)
        lr, rr = rect.rectify_pair(*images[best])
        pl, pr = rectify_points(views.left_px[best], c, "left"), rectify_points(
            views.right_px[best], c, "right")
        dv = pl[:, 1] - pr[:, 1]
        charts["rectified_pair.png"] = (rectified_pair_chart(
            lr, rr, points_left=pl, points_right=pr,
            title=f"view {views.names[best]} rectified: corner rows differ by "
                  f"{np.sqrt(np.mean(dv ** 2)):.3f} px RMS, {np.max(np.abs(dv)):.3f} px max"), (
            "The best view rectified with this calibration: every scene point must lie on the "
            "same row in both images (lines every 1/17 of the height)."))
    std = stereo_parameter_std(result)
    rows = _parameter_rows(result, std)
    charts["parameters.png"] = (table_chart(
        ("parameter", "value ± std (joint stereo fit)", "std (per-camera fit)"), rows,
        title=f"Calibrated parameters (residual sigma {std['sigma_px']:.3f} px)"), (
        "Parameters with one-sigma standard deviations: of the joint stereo fit (Jacobian at "
        "the optimum, C = s^2 (J^T J)^-1) and of cv2.calibrateCameraExtended per camera."))
    z_board = np.array([t[2] for t in tv])
    f, B = c.rectified_focal_px, c.baseline_m
    z = np.linspace(max(0.5 * z_board.min(), 1e-3), 3.0 * z_board.max(), 200)
    sig_d = float(c.epipolar_error_px) if math.isfinite(c.epipolar_error_px) else 0.25
    rel_cal = math.hypot(float(std["left"][0]) / float(c.K_left[0, 0]), std["baseline_m"] / B)
    curves = {f"matching, sigma_d = {sig_d:.3f} px (epipolar RMS)":
              1e3 * depth_sigma_m(z, focal_px=f, baseline_m=B, disparity_sigma_px=sig_d)}
    for s in (0.25, 1.0):
        curves[f"matching, sigma_d = {s:g} px"] = 1e3 * depth_sigma_m(
            z, focal_px=f, baseline_m=B, disparity_sigma_px=s)
    if math.isfinite(rel_cal):
        curves[f"calibration (f, B): {100 * rel_cal:.3f} % of Z"] = 1e3 * z * rel_cal
    charts["depth_error.png"] = (depth_error_chart(
        z, curves, calibrated_range_m=(float(z_board.min()), float(z_board.max())),
        title=f"Depth error vs distance: sigma_Z = Z^2 / (f B) sigma_d, f = {f:.1f} px, "
              f"B = {1e3 * B:.2f} mm"), (
        "One-sigma depth error. Matching: sigma_Z = Z^2 / (f B) sigma_d (first order of "
        "Z = f B / d), with sigma_d the epipolar RMS of the board corners (the disparity noise "
        "of well-localised points; SGBM on real texture is usually worse, hence the 0.25 and "
        "1 px lines). Calibration: sigma_Z / Z = sqrt((sigma_f / f)^2 + (sigma_B / B)^2) from "
        "the joint fit. Shaded: distances of the calibration boards."))
    return charts, rows


def _html_page(result: "CalibrationResult", charts: dict, pngs: dict,
               parameter_rows: list) -> str:
    from uwrange.viz.html import Image, Section, Table, build_page

    c = result.calibration
    key = Table(("quantity", "value"), (
        ("views used / rejected", f"{len(result.views.names)} / {len(result.rejected)}"),
        ("RMS left (px)", f"{c.rms_px['left']:.3f}"),
        ("RMS right (px)", f"{c.rms_px['right']:.3f}"),
        ("RMS stereo (px)", f"{c.rms_px['stereo']:.3f}"),
        ("epipolar error RMS / max (px)",
         f"{c.epipolar_error_px:.3f} / {result.epipolar_max_px:.3f} ({_quality(c.epipolar_error_px)};"
         " ROS: < 0.25 acceptable, < 0.1 excellent)"),
        ("baseline (mm)", f"{1e3 * c.baseline_m:.3f}"),
        ("rectified focal length (px)", f"{c.rectified_focal_px:.2f}"),
        ("image size (px)", f"{c.image_size[0]} x {c.image_size[1]}"),
        ("medium / refraction model / distortion",
         f"{c.medium} / {c.refraction_model} / {result.distortion_model}"),
        ("board", f"{result.views.board.cols} x {result.views.board.rows} inner corners, "
                  f"{1e3 * result.views.board.square_m:g} mm squares"),
    ))
    names, errs, pruned = _view_rows(result)
    per_view = Table(("view", "left (px)", "right (px)", "stereo (px)", "status"), tuple(
        (n, f"{e[0]:.3f}", f"{e[1]:.3f}", f"{e[2]:.3f}", "pruned" if p else "used")
        for n, e, p in zip(names, errs, pruned)))
    rejected = Table(("view", "reason"), tuple((r.name, r.reason) for r in result.rejected))

    def img(name):
        return Image(pngs[name], charts[name][1]) if name in pngs else None

    def imgs(*names):
        return tuple(i for i in (img(n) for n in names) if i is not None)

    sections = [
        Section("Summary", tables=(key,), warnings=tuple(_all_warnings(result))),
        Section("Per-view errors", tables=(per_view,) + ((rejected,) if result.rejected else ()),
                images=imgs("per_view_errors.png")),
        Section("Residuals", images=imgs("residuals.png")),
        Section("Coverage", images=imgs("coverage_left.png", "coverage_right.png")),
        Section("Board poses", images=imgs("board_poses.png")),
        Section("Detected vs reprojected corners", images=imgs("corners_worst.png",
                                                               "corners_best.png")),
        Section("Rectified pair", images=imgs("rectified_pair.png"),
                paragraphs=() if "rectified_pair.png" in pngs else (
                    "Not drawn: the report was made without the image files.",)),
        Section("Parameters", paragraphs=(charts["parameters.png"][1],),
                tables=(Table(("parameter", "value ± std (joint stereo fit)",
                               "std (per-camera fit)"), tuple(parameter_rows)),)),
        Section("Depth error vs distance", images=imgs("depth_error.png")),
    ]
    return build_page(f"Stereo calibration report: {c.source or 'uwrange'}", sections,
                      subtitle=f"{len(result.views.names)} views, {c.image_size[0]}x"
                               f"{c.image_size[1]} px, {c.medium}")


def _png(image: np.ndarray, name: str) -> bytes:
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(image))
    if not ok:
        raise InputError(f"expected OpenCV to encode {name} as PNG, got a failure")
    return buf.tobytes()


def write_report(result: "CalibrationResult", report_dir: str | os.PathLike, *,
                 pairs: Sequence["ImagePair"] | None = None) -> list[Path]:
    """Write the report files into ``report_dir`` (created); returns the paths written.

    Parameters
    ----------
    result : CalibrationResult
    report_dir : str or path-like
    pairs : sequence of ImagePair, optional
        The image pairs (matched to views by name): the corner pictures are drawn over the
        images and the rectified pair is drawn only when they are given.

    Returns
    -------
    list of Path
        ``summary.txt``, ``per_view_errors.png``, ``coverage_left.png``, ``coverage_right.png``,
        then the other charts and ``report.html`` last.

    Raises
    ------
    InputError
        If a chart cannot be encoded or a file cannot be written (every write is checked; all
        files are written to temporaries and renamed only when all succeeded).
    """
    out = Path(report_dir)
    # Fail before minutes of drawing when the folder cannot be made.
    for folder in (out, *out.parents):
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"expected a report folder, got {out} below the file {folder}; "
                                 "choose another --report-dir")
            break
    charts, parameter_rows = report_charts(result, pairs=pairs)
    pngs = {name: _png(img, name) for name, (img, _) in charts.items()}
    page = _html_page(result, charts, pngs, parameter_rows)
    first = ["summary.txt", "per_view_errors.png", "coverage_left.png", "coverage_right.png"]
    names = first + [n for n in pngs if n not in first] + ["report.html"]
    payload = {"summary.txt": (format_summary(result) + "\n").encode("utf-8"),
               "report.html": page.encode("utf-8"), **pngs}
    with ExitStack() as stack:
        for name in names:
            stack.enter_context(atomic_write(out / name)).write(payload[name])
    return [out / n for n in names]
