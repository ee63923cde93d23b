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

#: Matched pixels right of a strip whose depths say whether the surface recedes into it (odd:
#: their median is then their middle order statistic).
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
        The number of pixels, over the rows, in strips that (1) are the row's first run of
        unmatched target pixels, starting at the target's left edge or after a lead of
        matched ones no wider than ``disparity_spread_px`` + 1 px whose depths all lie
        beyond ``median_depth_m``, (2) have no depth, (3) end at a matched pixel, (4) are no
        wider than ``disparity_spread_px`` + 1 px, and (5) are followed by
        :data:`INNER_PX` matched pixels in a row whose median depth is beyond ``median_depth_m``;
        the mask has no gap from the edge to the end of the strip.

    Notes
    -----
    With the right camera a baseline B to the right (rectified: disparity
    :math:`d = x_l - x_r > 0`), a left-image point is hidden from the right camera by a nearer
    point to its right on the same row, and a hidden strip is as wide as the disparity jump
    across it, :math:`d_{occluder} - d_{hidden}` (the classic occlusion geometry: Belhumeur
    & Mumford, CVPR 1992; Egnal & Wildes, PAMI 2002). Within one target the jump is at most
    its disparity spread, hence (4); a flank receding into the strip, (5), makes its pixels
    farther than the matched ones beside it, hence farther than the median. SGBM's cost
    aggregation often gives the outermost pixels of such a flank a value (its neighbours'),
    so the strip may follow a lead of matched pixels at the outline, (1): where those too lie
    beyond the median, the lead and the strip are one far flank (docs/matching.md,
    "Half-occluded flanks").
    Strips that fail a test (a textureless patch, a mask that spills over the outline) are not
    counted.
    """
    rows = np.flatnonzero(in_target.any(axis=1) & valid.any(axis=1))
    if rows.size == 0:
        return 0
    width = in_target.shape[1]
    first = np.argmax(in_target[rows], axis=1)
    # The strip is the row's first run of unmatched target pixels. It may follow a lead of
    # matched ones at the edge (SGBM's aggregation often fills the outermost pixels of a
    # flank with its neighbours' values): counted then only where the lead lies beyond the
    # median too, so that the lead and the strip are both the far flank. Lead and strip each
    # at most ``bound`` wide: only a window of the row from its left edge is looked at,
    # gathered by flat indices (cheaper than a 2-D fancy index).
    bound = disparity_spread_px + 1.0
    span = int(min(2 * bound + 1, width))
    row_start = (rows * width)[:, None]
    cols = first[:, None] + np.arange(span)
    inside_image = cols < width
    flat = row_start + np.minimum(cols, width - 1)
    valid_flat = valid.ravel()
    win_mask = in_target.ravel().take(flat) & inside_image
    win_ok = valid_flat.take(flat)
    unmatched = win_mask & ~win_ok
    start = np.argmax(unmatched, axis=1)
    matched_after = win_ok & win_mask & (np.arange(span) > start[:, None])
    end = np.argmax(matched_after, axis=1)
    lead, run = start, end - start               # the lead runs from the edge to the strip
    # No gap in the mask from the edge to the end of the strip.
    gapless = np.cumsum(win_mask, axis=1, dtype=np.int32)[np.arange(rows.size), end - 1] == end
    keep = unmatched.any(axis=1) & matched_after.any(axis=1) & (run <= bound) & \
        (lead <= bound) & gapless
    if not keep.any():
        return 0
    idx = np.flatnonzero(keep)
    first, lead, end, run, row_start = first[idx], lead[idx], end[idx], run[idx], row_start[idx]
    depth = depth_m.ravel()
    at_lead = np.arange(int(lead.max()))
    lead_depth = depth.take(row_start + np.minimum(first[:, None] + at_lead, width - 1))
    lead_far = np.where(at_lead < lead[:, None], lead_depth, np.inf).min(
        axis=1, initial=np.inf) > median_depth_m
    inner_flat = row_start + np.minimum((first + end)[:, None] + np.arange(INNER_PX), width - 1)
    inner_ok = valid_flat.take(inner_flat).all(axis=1)
    # The median of an odd number of values is its middle order statistic.
    inner = np.partition(depth.take(inner_flat), INNER_PX // 2, axis=1)[:, INNER_PX // 2]
    counted = inner_ok & (inner > median_depth_m) & lead_far
    return int(np.sum(run[counted]))


def median_level(valid_px: int, half_occluded: int) -> float:
    """The quantile level of the matched depths that is the median of all target pixels,
    with ``half_occluded`` unmatched ones known to lie beyond it: :math:`p = (N + C) / (2 N)`
    (N = ``valid_px`` >= 1), at most 1."""
    return min(1.0, 0.5 * (valid_px + half_occluded) / valid_px)
