"""The accuracy rule beside the speed: the fast path against the truth, judged by the full frame.

The windowed path (``measure``) may match at reduced resolution where it costs nothing
against the truth. Per scene and calibration, both routes range the scene's truth target
mask: the windowed path as ``measure`` runs it, and full-resolution full-frame matching
(``--full-frame``) with the same calibration. The rule (docs/benchmarks.md, "Speed against
the truth"): the windowed path's absolute depth error may exceed the full frame's by at most
:data:`RULE_MARGIN_POINTS` percentage points, and it must meet the accuracy target of the
distance (:func:`accuracy_target_pct`) wherever the full frame meets it.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.truth import TRUTH_FILE, read_truth
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline

__all__ = ["RULE_MARGIN_POINTS", "ACCURACY_TARGETS", "accuracy_target_pct", "error_pct",
           "judge", "accuracy_of"]

#: How much larger (percentage points) the windowed path's |depth error| may be than the
#: full frame's with the same calibration.
RULE_MARGIN_POINTS = 0.05

#: ``(up to distance m, |error| target %)``: the project's accuracy targets.
ACCURACY_TARGETS = ((1.0, 0.25), (3.0, 0.5))


def accuracy_target_pct(truth_m: float) -> float:
    """The |depth error| target (%) at a true distance; NaN beyond the last target's range.

    Parameters
    ----------
    truth_m : float
        True distance, m.

    Returns
    -------
    float
        0.25 up to 1 m, 0.5 up to 3 m (:data:`ACCURACY_TARGETS`), else NaN (no target).
    """
    return next((pct for up_to, pct in ACCURACY_TARGETS if truth_m <= up_to), math.nan)


def error_pct(depth_m: float, truth_m: float) -> float:
    """Absolute relative depth error, %: ``100 |depth / truth - 1|``; NaN without a depth."""
    return 100 * abs(depth_m / truth_m - 1) if math.isfinite(depth_m) else math.nan


def judge(fast_error_pct: float, full_error_pct: float, truth_m: float) -> dict[str, Any]:
    """The rule on one scene and calibration.

    Parameters
    ----------
    fast_error_pct, full_error_pct : float
        Absolute relative depth errors (%) of the windowed path and of the full frame.
    truth_m : float
        True distance, m.

    Returns
    -------
    dict
        ``fast_error_pct``, ``full_error_pct``, ``difference_points`` (fast - full),
        ``target_pct`` (NaN: none), ``passed``: the difference within
        :data:`RULE_MARGIN_POINTS` and, where the full frame meets the target, the windowed
        path meets it too. A NaN error (no depth) fails.
    """
    target = accuracy_target_pct(truth_m)
    diff = fast_error_pct - full_error_pct
    meets = not (full_error_pct <= target) or fast_error_pct <= target
    passed = bool(math.isfinite(fast_error_pct) and (not math.isfinite(full_error_pct)
                                                     or (diff <= RULE_MARGIN_POINTS and meets)))
    return {"truth_m": truth_m, "fast_error_pct": fast_error_pct,
            "full_error_pct": full_error_pct, "difference_points": diff, "target_pct": target,
            "passed": passed}


def accuracy_of(p: Pipeline, left: np.ndarray, right: np.ndarray, folder: Path
                ) -> dict[str, Any] | None:
    """:func:`judge` of a rendered scene folder with pipeline ``p``; None without its truth.

    The folder needs its ``truth.json`` (``target.median_depth_m``: the median true depth Z
    over the truth mask, physical left camera, as the paper tables use it) and its
    ``target_mask.png``; both routes range the largest target of that mask, in the physical
    left camera frame.
    """
    mask_path = folder / "target_mask.png"
    if not ((folder / TRUTH_FILE).is_file() and mask_path.is_file()):
        return None
    truth_m = float(read_truth(folder, require=("target.median_depth_m",))["target"]["median_depth_m"])
    source = TargetSource("mask", mask_path=mask_path)
    errors = []
    for full_frame in (False, True):
        res = p.measure_pair(left, right, MeasureRequest(source=source, full_frame=full_frame))
        errors.append(error_pct(res.targets[0].depth_m if res.targets else math.nan, truth_m))
    return judge(errors[0], errors[1], truth_m)
