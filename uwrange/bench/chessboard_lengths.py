"""Known lengths on real images: OpenCV's stereo chessboard pairs, leave-one-out.

For each pair of the set, the rig is calibrated (:func:`uwrange.calib.zhang.calibrate_views`)
on all the *other* pairs, and known spans of the held-out pair's board are measured: every
row of corners end to end (``cols - 1`` squares), every column (``rows - 1`` squares) and
both diagonals. Three ways, on the detected corners: uwrange with the left corners only (the
right points found), uwrange with both images' corners given, and the plain OpenCV glue with
both given (:func:`uwrange.bench.lengths.glue_points`).

The square size of OpenCV's sample board is not published: calibration and lengths are in
squares, so the range, miss and precision rules (metres) are switched off; the finder's own
rules (ambiguity, score, left-right check) stay.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.lengths import glue_length_m
from uwrange.bench.options import Progress
from uwrange.calib.board import BoardSpec
from uwrange.calib.zhang import calibrate_views, detect_views, find_image_pairs
from uwrange.errors import UwrangeError
from uwrange.io.images import read_image

__all__ = ["board_spans", "chessboard_lengths", "CHESSBOARD_CORNERS", "SPAN_METHODS"]

#: Inner corners of OpenCV's stereo_calib sample board.
CHESSBOARD_CORNERS = (9, 6)
SPAN_METHODS = ("uwrange, left only", "uwrange, both given", "OpenCV glue, both given")
#: Working range in squares (the boards are some 10-40 squares from the cameras).
_RANGE_SQUARES = (3.0, 200.0)


def board_spans(cols: int, rows: int) -> list[tuple[int, int, float]]:
    """(from corner index, to corner index, length in squares) of the known spans.

    Corner ``(i, j)`` (column i, row j) has index ``j * cols + i`` (row-major, x fastest, as
    the detector orders them).
    """
    spans = [(j * cols, j * cols + cols - 1, float(cols - 1)) for j in range(rows)]
    spans += [(i, (rows - 1) * cols + i, float(rows - 1)) for i in range(cols)]
    diag = math.hypot(cols - 1, rows - 1)
    spans += [(0, rows * cols - 1, diag), (cols - 1, (rows - 1) * cols, diag)]
    return spans


def _stats(errors_pct: list[float]) -> dict[str, Any]:
    e = np.abs(np.array([v for v in errors_pct if math.isfinite(v)]))
    return {"n": len(errors_pct), "measured": int(e.size),
            "median_abs_error_pct": float(np.median(e)) if e.size else math.nan,
            "p95_abs_error_pct": float(np.percentile(e, 95)) if e.size else math.nan,
            "worst_abs_error_pct": float(np.max(e)) if e.size else math.nan}


def chessboard_lengths(folder: str | Path, *, held_out: int | None = None,
                       progress: Progress | None = None) -> dict[str, Any]:
    """Leave-one-out span errors on a folder of stereo chessboard pairs (``left*``/``right*``).

    Parameters
    ----------
    folder : str or path
        E.g. ``../shared/data/opencv-stereo-chessboard``.
    held_out : int, optional
        Hold out only the first ``held_out`` pairs in turn (default: every pair).
    progress : callable, optional
        Called with a message per held-out pair.

    Returns
    -------
    dict
        ``rows`` (pair, span, method, truth and measured squares, error %, accepted, found
        right points' distance from the detected corners in px) and ``summary`` per method:
        median, 95th percentile and worst |error| %, over all spans and over the accepted ones,
        the share refused and the share refused as ambiguous (a board is periodic texture).

    Raises
    ------
    InputError
        No pairs in the folder.
    CalibrationError
        Too few views left to calibrate.
    """
    from uwrange.points import AcceptanceRules, StereoPoints, measure_length

    cols, rows = CHESSBOARD_CORNERS
    board = BoardSpec(cols, rows, 1.0)
    pairs = find_image_pairs(folder)
    views = detect_views(pairs, board)
    rules = AcceptanceRules(max_range_m=1e9, max_miss_m=1e9, max_precision_ratio=1e9,
                            max_direction_deg=90.0)
    spans = board_spans(cols, rows)
    out_rows = []
    for k, name in enumerate(views.names[:held_out]):
        if progress:
            progress(f"chessboard: held-out {name}")
        others = [i for i in range(len(views.names)) if i != k]
        calib = calibrate_views(views.subset(others), medium="air").calibration
        prepared = StereoPoints(calib)
        pair = next(p for p in pairs if p.name == name)
        left, right = read_image(pair.left_path), read_image(pair.right_path)
        lc, rc = views.left_px[k], views.right_px[k]
        for a, b, truth in spans:
            for method in SPAN_METHODS:
                row = {"pair": name, "span": [a, b], "truth_squares": truth, "method": method}
                if method.startswith("OpenCV"):
                    row |= {"measured_squares": glue_length_m(calib, lc[[a, b]], rc[[a, b]]),
                            "accepted": True, "right_error_px": None}
                else:
                    given = method.endswith("both given")
                    try:
                        m = measure_length(
                            left, right, calib, tuple(lc[a]), tuple(lc[b]),
                            from_right_uv=tuple(rc[a]) if given else None,
                            to_right_uv=tuple(rc[b]) if given else None,
                            min_distance_m=_RANGE_SQUARES[0], max_distance_m=_RANGE_SQUARES[1],
                            click_noise_px=0.0, rules=rules, prepared=prepared)
                        row |= {"measured_squares": float(m.length_m),
                                "accepted": bool(m.checks.accepted),
                                "reasons": list(m.checks.reasons),
                                "right_error_px": None if given else [
                                    float(np.hypot(*np.subtract(e.right_uv, c)))
                                    for e, c in zip(m.ends, (rc[a], rc[b]))]}
                    except UwrangeError as exc:
                        row |= {"measured_squares": math.nan, "accepted": False,
                                "reasons": [str(exc)], "right_error_px": None}
                row["error_pct"] = 100.0 * (row["measured_squares"] - truth) / truth
                out_rows.append(row)
    summary = {}
    for method in SPAN_METHODS:
        sel = [r for r in out_rows if r["method"] == method]
        found = [e for r in sel if r["right_error_px"] for e in r["right_error_px"]
                 if math.isfinite(e)]
        summary[method] = {
            "all": _stats([r["error_pct"] for r in sel]),
            "accepted": _stats([r["error_pct"] for r in sel if r["accepted"]]),
            "refused_fraction": float(np.mean([not r["accepted"] for r in sel])),
            "ambiguous_fraction": float(np.mean([any("ambiguous" in x for x in r.get("reasons", ()))
                                                 for r in sel])),
            "right_error_px": ({"median": float(np.median(found)),
                                "p95": float(np.percentile(found, 95))} if found else None)}
    return {"folder": str(folder), "pairs": list(views.names), "board": [cols, rows],
            "spans_per_pair": len(spans), "rows": out_rows, "summary": summary}
