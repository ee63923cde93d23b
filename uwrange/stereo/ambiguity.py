"""Periodic-texture ambiguity: does a target match equally well at a second disparity?

A repeated texture (a checkerboard, a grating, a row of bolts) matches at its true disparity
and again one period away. SGBM then picks one minimum of its aggregated cost, sometimes the
wrong one for the whole target (a board at 0.61 m measured at 2.69 m, *reliable*).
This check looks at the block-matching cost of a sample of the target's pixels over the whole
working range on the 1/4-size pair the coarse pass already has, and counts the pixels whose
second-best separated minimum is nearly as good as the best.
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["ambiguous_fraction"]

#: Rows of the band the samples are drawn from (1/4-size pixels).
_BAND_ROWS = 48


def ambiguous_fraction(left_gray: np.ndarray, right_gray: np.ndarray, mask: np.ndarray,
                       min_disparity: int, num_disparities: int, *, block_px: int = 5,
                       ratio: float = 0.8, min_separation_px: int = 3,
                       max_samples: int = 400) -> float:
    """Fraction of sampled target pixels with a second cost minimum as deep as the first.

    Parameters
    ----------
    left_gray, right_gray : numpy.ndarray
        Rectified pair ``(H, W)`` uint8 (the 1/4-size pair of ``measure``).
    mask : numpy.ndarray
        ``(H, W)`` bool, the target at that size.
    min_disparity, num_disparities : int
        The disparities to test, at that size.
    block_px : int, optional
        Side of the square block of the sum of absolute differences (odd).
    ratio : float, optional
        A pixel is ambiguous when its best cost is at least ``ratio`` times its best cost
        outside ``min_separation_px`` of the best disparity (a cost minimum "as deep").
    min_separation_px : int, optional
        Disparities closer than this to the best belong to the same minimum.
    max_samples : int, optional
        Pixels sampled evenly from the mask.

    Returns
    -------
    float
        In [0, 1]; NaN when no pixel can be tested (too close to the border, empty mask).

    Raises
    ------
    InputError
        Arrays of other shapes or types, an even block, ``ratio`` outside (0, 1], or fewer
        than ``2 min_separation_px + 2`` disparities.

    Notes
    -----
    For a sampled pixel :math:`(u, v)` and each disparity :math:`d`,
    :math:`C(d) = \\sum_{block} |L(u', v') - R(u' - d, v')|`. With
    :math:`C^* = \\min_d C(d)` at :math:`d^*` and :math:`C_2 = \\min_{|d - d^*| \\ge s} C(d)`,
    the pixel is ambiguous when :math:`C^* \\ge r\\, C_2`. On a random texture few pixels
    are (measured in ``tests/test_ambiguity.py``); on a texture of period :math:`p` inside
    the range nearly all are.
    """
    left = np.asarray(left_gray)
    right = np.asarray(right_gray)
    target = np.asarray(mask, dtype=bool)
    if left.ndim != 2 or left.dtype != np.uint8 or right.shape != left.shape or \
            target.shape != left.shape:
        raise InputError(f"expected (H, W) uint8 images and a mask of one shape, got {left.shape} "
                         f"{left.dtype}, {right.shape}, {target.shape}")
    if block_px < 3 or block_px % 2 == 0:
        raise InputError(f"expected an odd block_px >= 3, got {block_px}")
    if not 0 < ratio <= 1:
        raise InputError(f"expected ratio in (0, 1], got {ratio}")
    if num_disparities < 2 * min_separation_px + 2:
        raise InputError(f"expected at least {2 * min_separation_px + 2} disparities, got "
                         f"{num_disparities}")
    h, w = left.shape
    half = block_px // 2
    d_max = min_disparity + num_disparities - 1
    rows, cols = np.nonzero(target)
    # Pixels whose block and every tested right block lie inside the image.
    ok = (rows >= half) & (rows < h - half) & (cols - d_max >= half) & (cols + half < w) & \
        (cols - min_disparity + half < w)
    rows, cols = rows[ok], cols[ok]
    if rows.size == 0:
        return float("nan")
    # A band of at most _BAND_ROWS rows through the middle of the target keeps the cost images
    # small (their cost grows with the band's area times the number of disparities).
    middle = int(np.median(rows))
    band = np.abs(rows - middle) <= _BAND_ROWS // 2
    rows, cols = rows[band], cols[band]
    step = max(1, rows.size // max_samples)
    rows, cols = rows[::step], cols[::step]
    # One SAD image per disparity over the samples' box (OpenCV box filter), read at the
    # samples: D small image operations instead of a (samples x D x block) gather.
    y0, y1 = int(rows.min()) - half, int(rows.max()) + half + 1
    x0, x1 = int(cols.min()) - half, int(cols.max()) + half + 1
    lbox = left[y0:y1, x0:x1]
    r_rows, r_cols = rows - y0, cols - x0
    cost = np.empty((rows.size, num_disparities), np.float64)
    for j, d in enumerate(range(min_disparity, d_max + 1)):
        diff = cv2.absdiff(lbox, right[y0:y1, x0 - d:x1 - d])
        sad = cv2.boxFilter(diff, cv2.CV_32F, (block_px, block_px), normalize=False,
                            borderType=cv2.BORDER_REPLICATE)
        cost[:, j] = sad[r_rows, r_cols]
    best = np.argmin(cost, axis=1)
    best_cost = cost[np.arange(cost.shape[0]), best]
    far = np.abs(np.arange(cost.shape[1])[None, :] - best[:, None]) >= min_separation_px
    second = np.where(far, cost, np.inf).min(axis=1)
    testable = np.isfinite(second) & (second > 0)
    if not testable.any():
        return float("nan")
    return float(np.mean(best_cost[testable] >= ratio * second[testable]))
