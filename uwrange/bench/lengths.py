"""``bench --section lengths``: rendered known lengths measured by uwrange and by the OpenCV glue.

On the scenes of ``uwrange synth lengths`` (scale bars with marked ends, fish-like bodies at
0.5-5 m and 0-60 degrees to the image plane, exact end points in ``truth.json``) every length
whose two ends both cameras see is measured

- by uwrange with the end points given in the **left image only** (the right ones found by
  :func:`uwrange.points.measure_length`),
- by uwrange with both images' points given (the exact right projections),
- by the plain OpenCV glue (:func:`glue_points`): the calibration file's K, D, R, T as
  ``cv2.stereoCalibrate`` gives them, ``cv2.undistortPoints`` and ``cv2.triangulatePoints``
  on the same two points, **both images' points given** (the exact right projections); only
  with a calibration OpenCV can use (:data:`GLUE_MODELS`),

with each calibration (the in-water Zhang calibration, and the refractive one where it can be
made). Reported: median and worst |error| % against distance and angle, the share of lengths
whose 95 % interval holds the truth and the interval's half-width over the median error, the
found right points' error in pixels.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange.bench.options import Progress
from uwrange.bench.truth import TRUTH_FILE, read_truth
from uwrange.calib.model import StereoCalibration
from uwrange.calib.uncertainty import CONFIDENCE_95_Z
from uwrange.errors import DatasetError, UwrangeError
from uwrange.io.images import read_image

__all__ = ["glue_points", "glue_length_m", "length_rows", "summarise_lengths",
           "lengths_calibrations", "lengths_scenes", "lengths_section", "BENCH_LENGTHS_SEED", "format_lengths", "lengths_charts", "METHODS",
           "exact_interval_ratio",
           "LENGTHS_MIN_DISTANCE_M", "LENGTHS_MAX_DISTANCE_M"]

#: Row names of the three ways to measure, in the report's order.
METHODS = ("uwrange, left only", "uwrange, both given", "OpenCV glue, both given")
#: Working range of the finder on the rendered set (its nearest and farthest ends).
LENGTHS_MIN_DISTANCE_M = 0.3
LENGTHS_MAX_DISTANCE_M = 7.0
#: Calibrations plain OpenCV can use as they are (pinhole + distortion): a refractive
#: (``raytrace``) file's K, D are the lenses in air, meaningless without its ports.
GLUE_MODELS = ("none", "watercal")
#: The end points given are the exact projections: no click noise enters the intervals.
CLICK_NOISE_PX = 0.0
#: The issue's targets hold over 0-45 degrees to the image plane; 60 degrees is reported apart.
_TARGET_ANGLE_DEG = 45.0
#: Seed of the rendered set the bench measures when the data folder has no ``lengths/``.
BENCH_LENGTHS_SEED = 0


def glue_points(calib: StereoCalibration, left_px: np.ndarray, right_px: np.ndarray
                ) -> np.ndarray:
    """3D points from both images' raw pixels, the way a user writes it with OpenCV alone.

    Parameters
    ----------
    calib : StereoCalibration
        Only K, dist, R, T are used (what ``cv2.stereoCalibrate`` returns); any refraction
        model or port is ignored, as plain OpenCV cannot use it.
    left_px, right_px : ndarray, shape (N, 2)
        Raw (distorted) pixels of the same points.

    Returns
    -------
    ndarray, shape (N, 3)
        Points in the left camera frame (m).

    Notes
    -----
    ``cv2.undistortPoints`` (default criteria) gives normalised coordinates; with the
    projection matrices ``P1 = [I | 0]`` and ``P2 = [R | T]`` ``cv2.triangulatePoints``
    solves the linear (DLT) triangulation, ``X = x[:3] / x[3]`` (Hartley & Zisserman,
    Multiple View Geometry, 2nd ed., §12.2).
    """
    xl = cv2.undistortPoints(np.asarray(left_px, np.float64).reshape(-1, 1, 2),
                             calib.K_left, calib.dist_left).reshape(-1, 2)
    xr = cv2.undistortPoints(np.asarray(right_px, np.float64).reshape(-1, 1, 2),
                             calib.K_right, calib.dist_right).reshape(-1, 2)
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([calib.R, calib.T.reshape(3, 1)])
    X = cv2.triangulatePoints(P1, P2, xl.T, xr.T)
    return (X[:3] / X[3]).T


def glue_length_m(calib: StereoCalibration, left_px: np.ndarray, right_px: np.ndarray) -> float:
    """The glue's length between two points given in both images (rows: from, to)."""
    X = glue_points(calib, left_px, right_px)
    return float(np.linalg.norm(X[1] - X[0]))


def _scene_folders(root: Path) -> list[Path]:
    folders = sorted(p for p in root.iterdir()
                     if (p / TRUTH_FILE).is_file() and (p / "left.jpg").is_file())
    if not folders:
        raise DatasetError(f"expected length scene folders (uwrange synth lengths) in {root}, "
                           "got none")
    return folders


def _uwrange_row(left, right, prepared, ends, right_given: bool) -> dict[str, Any]:
    from uwrange.points import measure_length

    kwargs = {}
    if right_given:
        kwargs = {"from_right_uv": tuple(ends[0]["right_px"]), "to_right_uv": tuple(ends[1]["right_px"])}
    m = measure_length(left, right, prepared.calibration, tuple(ends[0]["left_px"]),
                       tuple(ends[1]["left_px"]), min_distance_m=LENGTHS_MIN_DISTANCE_M,
                       max_distance_m=LENGTHS_MAX_DISTANCE_M, click_noise_px=CLICK_NOISE_PX,
                       prepared=prepared, **kwargs)
    found_err = [float(np.hypot(*(np.subtract(e.right_uv, t["right_px"])))) for e, t in zip(m.ends, ends)]
    return {"measured_m": float(m.length_m), "uncertainty_m": float(m.length_uncertainty_m),
            "accepted": bool(m.checks.accepted), "reasons": list(m.checks.reasons),
            "direction_deg": float(m.direction_deg),
            "right_error_px": found_err if not right_given else None,
            "ambiguity": [e.ambiguity for e in m.ends]}


def length_rows(root: str | Path, calibs: dict[str, StereoCalibration], *,
                progress: Progress | None = None) -> list[dict[str, Any]]:
    """One row per length, calibration and method on the length scenes under ``root``.

    Returns
    -------
    list of dict
        ``scene``, ``label``, ``kind``, ``distance_m`` (nominal), ``depth_m`` (mean of the ends),
        ``angle_deg``, ``truth_m``, ``calibration``, ``method``, ``measured_m``, ``error_pct``,
        ``uncertainty_m`` (95 % half-width; None for the glue), ``covered``, ``accepted``,
        ``reasons``, ``right_error_px`` (found right points against the truth), or ``failed``
        with the error message when uwrange refused the length.

    Raises
    ------
    DatasetError
        No scene folders, or a truth file without ``lengths``.
    """
    from uwrange.points import StereoPoints

    prepared = {name: StereoPoints(c) for name, c in calibs.items()}
    rows = []
    for folder in _scene_folders(Path(root)):
        truth = read_truth(folder, require=("lengths", "distance_m"))
        left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
        if progress:
            progress(f"lengths: {folder.name}")
        for record in truth["lengths"]:
            ends = record["ends"]
            if not all(e["visible"] for e in ends):
                continue
            base = {"scene": folder.name, "label": record["label"], "kind": record["kind"],
                    "distance_m": float(truth["distance_m"]),
                    "depth_m": float(np.mean([e["depth_m"] for e in ends])),
                    "angle_deg": float(record["angle_deg"]), "truth_m": float(record["length_m"])}
            for cal_name, calib in calibs.items():
                for method in METHODS:
                    if method.startswith("OpenCV") and calib.refraction_model not in GLUE_MODELS:
                        continue
                    row = {**base, "calibration": cal_name, "method": method}
                    try:
                        if method.startswith("OpenCV"):
                            row |= {"measured_m": glue_length_m(
                                calib, np.array([e["left_px"] for e in ends]),
                                np.array([e["right_px"] for e in ends])),
                                "uncertainty_m": None, "accepted": True, "reasons": [],
                                "right_error_px": None}
                        else:
                            row |= _uwrange_row(left, right, prepared[cal_name], ends,
                                                right_given=method.endswith("both given"))
                    except UwrangeError as exc:
                        row |= {"failed": str(exc), "measured_m": math.nan, "uncertainty_m": None,
                                "accepted": False, "reasons": [str(exc)], "right_error_px": None}
                    err = row["measured_m"] - row["truth_m"]
                    row["error_pct"] = 100.0 * err / row["truth_m"]
                    row["covered"] = (None if row["uncertainty_m"] is None or not math.isfinite(err)
                                      else bool(abs(err) <= row["uncertainty_m"]))
                    rows.append(row)
    return rows


def _stats(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Errors over the accepted lengths (what a field user keeps), the refused counted apart."""
    kept = [r for r in rows if r["accepted"] and math.isfinite(r["error_pct"])]
    err = np.array([abs(r["error_pct"]) for r in kept])
    everything = np.array([abs(r["error_pct"]) for r in rows if math.isfinite(r["error_pct"])])
    out: dict[str, Any] = {
        "n": len(rows), "accepted": len(kept),
        "median_abs_error_pct": float(np.median(err)) if err.size else math.nan,
        "worst_abs_error_pct": float(np.max(err)) if err.size else math.nan,
        "worst_abs_error_pct_incl_refused": float(np.max(everything)) if everything.size else math.nan}
    cov = [r for r in kept if r.get("covered") is not None]
    if cov:
        unc_pct = np.array([100.0 * r["uncertainty_m"] / r["truth_m"] for r in cov])
        out["coverage"] = float(np.mean([r["covered"] for r in cov]))
        out["median_halfwidth_pct"] = float(np.median(unc_pct))
        med = out["median_abs_error_pct"]
        out["halfwidth_over_median_error"] = float(np.median(unc_pct) / med) if med > 0 else math.nan
        err_cov = np.array([abs(r["error_pct"]) for r in cov])
        with np.errstate(divide="ignore", invalid="ignore"):
            out["median_abs_z"] = float(np.median(CONFIDENCE_95_Z * err_cov / unc_pct))
        out["exact_interval_ratio"] = exact_interval_ratio(unc_pct)
    found = [e for r in rows if r.get("right_error_px") for e in r["right_error_px"]
             if e is not None and math.isfinite(e)]
    if found:
        out["right_error_px"] = {"median": float(np.median(found)),
                                 "p95": float(np.percentile(found, 95)), "n": len(found)}
    return out


#: Draws and seed of :func:`exact_interval_ratio` (fixed: the bench's numbers repeat).
EXACT_INTERVAL_DRAWS, EXACT_INTERVAL_SEED = 2000, 0


def exact_interval_ratio(half_widths, *, draws: int = EXACT_INTERVAL_DRAWS,
                         seed: int = EXACT_INTERVAL_SEED) -> dict[str, float]:
    """The half-width / median error an exact 95 % interval would show on these lengths.

    A width target of the form "median half-width <= k x median |error|" compares two
    medians over lengths at 0.5-5 m, whose half-widths differ several-fold. If each error were exactly normal
    with its own interval's sigma, :math:`e_i = \\sigma_i z_i`, :math:`\\sigma_i = h_i / 1.96`,
    :math:`z_i \\sim N(0, 1)`, the ratio would be

    .. math::

        r = \\frac{\\operatorname{median}_i h_i}{\\operatorname{median}_i |\\sigma_i z_i|},

    which is 1.96 / 0.674 = 2.91 only when every :math:`\\sigma_i` is equal; a spread of
    :math:`\\sigma_i` raises it (the median of products is not the product of medians), and a
    median over about 30 lengths scatters it. Drawn ``draws`` times with a fixed seed.

    Parameters
    ----------
    half_widths : array-like
        The lengths' 95 % half-widths (any one unit, e.g. % of the length).
    draws, seed : int, optional

    Returns
    -------
    dict
        ``median``, ``p05``, ``p95`` of :math:`r` over the draws, and ``share_at_most_3``: the
        share of draws with :math:`r \\le 3` (how often an exact interval meets a 3x target).
    """
    h = np.asarray(half_widths, np.float64)
    z = np.random.default_rng(seed).standard_normal((draws, h.size))
    r = np.median(h) / np.median(np.abs(z * (h / CONFIDENCE_95_Z)), axis=1)
    return {"median": float(np.median(r)), "p05": float(np.percentile(r, 5)),
            "p95": float(np.percentile(r, 95)), "share_at_most_3": float(np.mean(r <= 3.0))}


def summarise_lengths(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per calibration, method and kind: overall (0-45 degrees), per distance, per angle."""
    out = []
    keys = dict.fromkeys((r["calibration"], r["method"], r["kind"]) for r in rows)
    for cal, method, kind in keys:
        sel = [r for r in rows if (r["calibration"], r["method"], r["kind"]) == (cal, method, kind)]
        upto45 = [r for r in sel if r["angle_deg"] <= _TARGET_ANGLE_DEG]
        out.append({
            "calibration": cal, "method": method, "kind": kind,
            "all": _stats(sel), "angles_0_45": _stats(upto45),
            "by_distance": {f"{d:g}": _stats([r for r in upto45 if r["distance_m"] == d])
                            for d in sorted({r["distance_m"] for r in sel})},
            "by_angle": {f"{a:g}": _stats([r for r in sel if r["angle_deg"] == a])
                         for a in sorted({r["angle_deg"] for r in sel})},
        })
    return out


def lengths_calibrations(root: Path, work_dir: Path, *, progress: Progress | None = None
                         ) -> dict[str, StereoCalibration]:
    """The in-water Zhang calibration of ``root/water`` and the refractive one (``raytrace``),
    as a user makes them.

    The refractive one holds the bare lenses of ``root/air``: that set is shot through the
    ports, so its plate is taken out first (``calibrate --through-port``,
    :func:`uwrange.calib.through_port.remove_port_plate`) and the glass is not counted twice
    (docs/calibration.md). Glass thickness and index from the set's truth. Calibration files
    already in ``work_dir`` (``water.yaml``, ``air_bare.yaml``) are reused.
    """
    from uwrange.calib.board import BoardSpec
    from uwrange.calib.file import read_calibration
    from uwrange.calib.refractive import run_refractive_calibration
    from uwrange.calib.run import run_calibration

    board = BoardSpec(10, 7, 0.022)
    truth = read_truth(root / "water", require=("water_index", "rig.port_left"))
    n_w = float(truth["water_index"])
    glass = truth["rig"]["port_left"]
    thickness_m, n_g = float(glass["thickness_m"]), float(glass["glass_index"])
    files = {"air": work_dir / "air_bare.yaml", "water": work_dir / "water.yaml"}
    for medium, path in files.items():
        if not path.is_file():
            if progress:
                progress(f"calibrating {root / medium}")
            run_calibration(root / medium, board, output=path, medium=medium,
                            water_index=n_w if medium == "water" else None, workers=2,
                            through_port_glass_m=thickness_m if medium == "air" else None,
                            glass_index=n_g)
    refractive = work_dir / "water_refractive.yaml"
    if progress:
        progress(f"refractive calibration of {root / 'water'}")
    # A port distance the views leave loose is reported (a warning), not refused: the bench
    # measures what the calibration ranges, on any calib_data-like folder.
    run_refractive_calibration(root / "water", board, output=refractive, air_calib=files["air"],
                               glass_thickness_m=thickness_m, glass_index=n_g, workers=2,
                               accept_loose_port=True)
    return {"in-water calibration": read_calibration(files["water"]),
            "refractive (raytrace)": read_calibration(refractive)}


def lengths_scenes(root: Path, work_dir: Path, *, progress: Progress | None = None) -> Path:
    """``root/lengths`` when the data folder has one, else the default set rendered into
    ``work_dir/lengths`` (seed :data:`BENCH_LENGTHS_SEED`, about 20 s a scene)."""
    if (root / "lengths").is_dir():
        return root / "lengths"
    from uwrange.synth.bundle import WATER_INDEX, write_length_set
    from uwrange.synth.rig import default_rig

    out = work_dir / "lengths"
    if not out.is_dir():
        write_length_set(out, default_rig().in_medium(WATER_INDEX), seed=BENCH_LENGTHS_SEED,
                         progress=(lambda msg: progress(f"rendering {msg}")) if progress else None)
    return out


def lengths_section(scenes_root: str | Path, calibs: dict[str, StereoCalibration], *,
                    progress: Progress | None = None) -> dict[str, Any]:
    """The ``lengths`` section of the bench report: rows and summary."""
    rows = length_rows(scenes_root, calibs, progress=progress)
    return {"scenes_root": str(scenes_root), "calibrations": list(calibs),
            "methods": list(METHODS),
            "working_range_m": [LENGTHS_MIN_DISTANCE_M, LENGTHS_MAX_DISTANCE_M],
            "rows": rows, "summary": summarise_lengths(rows)}


def _pct(v: float) -> str:
    return "   n/a" if v is None or not math.isfinite(v) else f"{v:6.3f}"


def format_lengths(section: dict[str, Any]) -> list[str]:
    """Text lines of the section (median / worst |error| % per distance, 0-45 degrees)."""
    summary = section["summary"]
    if not summary:
        return []
    distances = list(summary[0]["by_distance"])
    lines = [f"\nLengths on rendered known lengths ({section['scenes_root']}): median / worst "
             "|error| % per distance (m), angles 0-45 deg; 95 % interval coverage and "
             "half-width / median error"]
    lines.append(f"{'calibration':<26}{'method':<26}{'kind':<6}"
                 + "".join(f"{d + ' m':>16}" for d in distances)
                 + f"{'kept':>9}{'cover':>7}{'w/err':>7}{'exact':>7}{'|z|':>6}"
                 + f"{'right px med/p95':>18}")
    for s in summary:
        cells = [f"{_pct(b['median_abs_error_pct'])}/{_pct(b['worst_abs_error_pct'])}"
                 for b in s["by_distance"].values()]
        a = s["angles_0_45"]
        found = a.get("right_error_px")
        lines.append(f"{s['calibration'][:25]:<26}{s['method']:<26}{s['kind']:<6}"
                     + "".join(f"{c:>16}" for c in cells)
                     + f"{a['accepted']:>5}/{a['n']:<3}"
                     + (f"{100 * a['coverage']:6.0f}%{a['halfwidth_over_median_error']:7.2f}"
                        f"{a['exact_interval_ratio']['median']:7.2f}{a['median_abs_z']:6.2f}"
                        if "coverage" in a else f"{'':>27}")
                     + (f"{found['median']:9.3f}/{found['p95']:.3f}" if found else ""))
    lines.append("(errors over the lengths the acceptance rules keep; kept = kept / measured at "
                 "0-45 deg; cover = share of kept lengths whose 95 % interval holds the truth; "
                 "w/err = median half-width / median |error|; exact = the w/err an exact 95 % "
                 "interval would show on the same lengths (their half-widths differ with "
                 "distance; 2.91 only when all are equal); |z| = median |error| / sigma, 0.67 "
                 "for an exact interval, less when it is wider than it needs; right px = found "
                 "right points against their exact projection)")
    lines += _coverage_by_distance(summary, distances)
    failed = [r for r in section["rows"] if r.get("failed")]
    if failed:
        lines.append(f"({len(failed)} measurements raised an error, e.g. {failed[0]['failed']})")
    return lines


def _coverage_by_distance(summary: list[dict[str, Any]], distances: list[str]) -> list[str]:
    """The interval's coverage per distance: a pooled share can hide one distance where the
    interval is too narrow (an in-water pinhole nearer than its boards)."""
    rows = [s for s in summary if "coverage" in s["angles_0_45"]]
    if not rows:
        return []
    lines = ["95 % interval coverage per distance (m), kept lengths at 0-45 deg"]
    lines.append(f"{'calibration':<26}{'method':<26}{'kind':<6}"
                 + "".join(f"{d + ' m':>9}" for d in distances))
    for s in rows:
        cells = [f"{100 * b['coverage']:8.0f}%" if "coverage" in b else f"{'n/a':>9}"
                 for b in s["by_distance"].values()]
        lines.append(f"{s['calibration'][:25]:<26}{s['method']:<26}{s['kind']:<6}"
                     + "".join(cells))
    return lines


def lengths_charts(section: dict[str, Any]) -> dict[str, np.ndarray]:
    """Median |error| % against distance (0-45 deg) and against angle, per calibration and
    method (scale bars), as BGR images named ``lengths_vs_distance`` and ``lengths_vs_angle``."""
    from uwrange.viz.charts import line_chart

    charts = {}
    for key, xlabel, title in (("by_distance", "distance (m)", "against distance, 0-45 deg"),
                               ("by_angle", "angle to the image plane (deg)", "against angle")):
        series = {}
        for s in section["summary"]:
            if s["kind"] != "bar":
                continue
            xs = [float(x) for x in s[key]]
            ys = [b["median_abs_error_pct"] for b in s[key].values()]
            series[f"{s['method']} ({s['calibration']})"] = (xs, ys)
        charts[f"lengths_vs_{key.split('_')[1]}"] = line_chart(
            series, title=f"Scale bars: median |length error| {title}", xlabel=xlabel,
            ylabel="median |error| (%)", size_wh=(1100, 560))
    return charts
