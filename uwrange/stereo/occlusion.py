"""The target pixels only the left camera sees: a median that counts them where they lie.

A convex target seen from near (a pipe at 0.3 m) shows the left camera a strip of its left
flank that the right camera, a baseline to the right, cannot see: those pixels get no
disparity. They are the target's farthest pixels, so a median over the matched pixels alone is
too near (measured in docs/matching.md, "Half-occluded flanks": -0.37 % at 0.3 m on an
80 mm baseline with the true calibration). Their depths are unknown, but on which side of
the median they lie is known, and a median needs no more than that.
"""

from __future__ import annotations

import numpy as np

__all__ = ["INNER_PX", "half_occluded_px", "median_level"]

#: Matched pixels right of a strip whose depths say whether the surface recedes into it.
INNER_PX = 5


def half_occluded_px(in_target: np.ndarray, valid: np.ndarray, depth_m: np.ndarray,
                     median_depth_m: float, disparity_spread_px: float) -> int:
    """How many unmatched target pixels are a half-occluded strip of a receding left flank.

    Parameters
    ----------
    in_target : ndarray (H, W) bool
        The target's pixels (a box around them).
    valid : ndarray (H, W) bool
        Those with a depth (a subset of ``in_target``).
    depth_m : ndarray (H, W) float
        Depth of each valid pixel (anything elsewhere).
    median_depth_m : float
        Median depth of the valid pixels.
    disparity_spread_px : float
        The target's disparity spread, px (e.g. between its 2nd and 98th percentile depths).

    Returns
    -------
    int
        The number of pixels, over the rows, in strips that (1) start at the target's left
        edge in the row, (2) have no depth, (3) end at a matched pixel, (4) are no wider than
        ``disparity_spread_px`` + 1 px, and (5) are followed by
        :data:`INNER_PX` matched pixels in a row whose median depth is beyond ``median_depth_m``.

    Notes
    -----
    With the right camera a baseline B to the right (rectified: disparity
    :math:`d = x_l - x_r > 0`), a left-image point is hidden from the right camera by a nearer
    point to its right on the same row, and a hidden strip is as wide as the disparity jump
    across it, :math:`d_{occluder} - d_{hidden}` (the classic occlusion geometry: Belhumeur
    & Mumford, CVPR 1992; Egnal & Wildes, PAMI 2002). Within one target the jump is at most
    its disparity spread, hence (4); a flank receding into the strip, (5), makes its pixels
    farther than the matched ones beside it, hence farther than the median. Strips that fail
    a test (a textureless patch, a mask that spills over the outline) are not counted.
    """
    rows = np.flatnonzero(in_target.any(axis=1) & valid.any(axis=1))
    if rows.size == 0:
        return 0
    mask, ok = in_target[rows], valid[rows]
    first = np.argmax(mask, axis=1)
    first_valid = np.argmax(ok, axis=1)
    run = first_valid - first
    keep = (run > 0) & (run <= disparity_spread_px + 1.0)
    if not keep.any():
        return 0
    idx = np.flatnonzero(keep)
    mask, ok, first, first_valid, run = mask[idx], ok[idx], first[idx], first_valid[idx], run[idx]
    # No gap in the strip: the mask's pixels between its left edge and the first match.
    counts = np.cumsum(mask, axis=1, dtype=np.int32)
    inside = counts[np.arange(idx.size), first_valid - 1] - counts[np.arange(idx.size), first] + 1
    width = mask.shape[1]
    cols = np.minimum(first_valid[:, None] + np.arange(INNER_PX), width - 1)
    inner_ok = ok[np.arange(idx.size)[:, None], cols].all(axis=1)
    inner = np.median(depth_m[rows[idx][:, None], cols], axis=1)
    counted = (inside == run) & inner_ok & (inner > median_depth_m)
    return int(np.sum(run[counted]))


def median_level(valid_px: int, half_occluded: int) -> float:
    """The quantile level of the matched depths that is the median of all target pixels,
    with ``half_occluded`` unmatched ones known to lie beyond it: :math:`p = (N + C) / (2 N)`
    (N = ``valid_px`` >= 1), at most 1."""
    return min(1.0, 0.5 * (valid_px + half_occluded) / valid_px)
