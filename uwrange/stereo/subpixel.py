"""Sub-pixel refinement of a disparity at a target's pixels: an unbiased re-fit at full resolution.

SGBM's sub-pixel step fits a parabola through the costs at the best integer disparity and its
two neighbours. The fit "pixel-locks": its estimate is pulled towards integers
(docs/measure.md, "Sub-pixel refinement": -0.04 to +0.11 px by true fraction on the bundled
scenes), and the pull does not average out over a target whose disparities span only a few
pixels. :func:`refine_disparity` replaces that step, at the
pixels of one target only, by a 1-D Lucas-Kanade fit of the image warp (Lucas & Kanade 1981;
Baker & Matthews 2004, "Lucas-Kanade 20 years on"):

.. math::

    \\hat d(p) = \\arg\\min_{d} \\sum_{q \\in B(p)} w(q)\\,\\bigl(I_R(q - d(q)\\,e_x) - I_L(q)\\bigr)^2

over a square block :math:`B(p)`, with the right image sampled at fractional positions by
bicubic interpolation (``cv2.remap``; bilinear interpolation biases the fit by 0.04 px at a
quarter pixel, measured) and :math:`w` the target's valid pixels. Gauss-Newton from the
initial disparity, with the block sums as box filters (``cv2.boxFilter``), is given in
:func:`refine_disparity`'s Notes. A pixel keeps its initial disparity where the block's
texture :math:`\\sum_B w g^2` is too low for a well-conditioned step, and the total change is
clamped to ``max_update_px``.

The initial disparity may come from a match at reduced resolution (:func:`upsample_disparity`:
a half-resolution SGBM, values doubled): the refinement works at full resolution either way.
Everything runs inside the bounding window of the target (plus the block), never the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

import uwrange.order_stats as order_stats
from uwrange.errors import InputError

__all__ = ["DEFAULT_BLOCK_SIZE_PX", "DEFAULT_ITERATIONS", "MIN_TEXTURE", "RefinedDisparity",
           "median_band", "refine_disparity", "refine_target", "upsample_disparity"]

#: Block of the least-squares fit, px (odd).
DEFAULT_BLOCK_SIZE_PX = 7

#: Gauss-Newton iterations.
DEFAULT_ITERATIONS = 3

#: Smallest mean squared gradient in the block, (DN / px)^2, for a step: below it the fit is
#: ill-conditioned. 0.25: measured on the bundled truth, 4 left most of the near (magnified,
#: smooth) pipe unrefined (mean g^2 1.9 there), 0.25 refines 98 % of it with a better median.
MIN_TEXTURE = 0.25

#: A pixel has converged when its last step was below this, px.
_CONVERGED_STEP_PX = 0.05




@dataclass(frozen=True)
class RefinedDisparity:
    """Result of :func:`refine_disparity`.

    Attributes
    ----------
    disparity_px : ndarray, shape (H, W), float32
        The input map with the target's refined pixels replaced (NaN where it was NaN).
    converged : ndarray, shape (H, W), bool
        Pixels of the target that were refined and whose last step was below 0.05 px; the
        others keep their initial disparity, except pixels that were refined without
        converging (clamped or still moving), which keep the last iterate.
    window : tuple of int
        ``(x0, y0, x1, y1)``: the window the refinement worked in (rectified left pixels).
    initial_px : int
        Target pixels with a finite initial disparity (those the fit was tried on).
    """

    disparity_px: np.ndarray
    converged: np.ndarray
    window: tuple[int, int, int, int]
    initial_px: int = 0

    @property
    def converged_fraction(self) -> float:
        """Converged pixels / target pixels with an initial disparity (0 when none)."""
        return float(np.count_nonzero(self.converged)) / max(1, self.initial_px)


def upsample_disparity(disparity_px: np.ndarray, scale: int, shape_hw: tuple[int, int]
                       ) -> np.ndarray:
    """A disparity matched at ``1/scale`` size as a full-resolution initial map.

    Parameters
    ----------
    disparity_px : ndarray, shape (h, w)
        Disparity of the reduced pair, px of the reduced image, NaN invalid.
    scale : int
        Reduction factor (2 for a half-resolution match).
    shape_hw : tuple of int
        ``(H, W)`` of the full-resolution map; rows and columns past ``scale * (h, w)`` are NaN.

    Returns
    -------
    ndarray, shape (H, W), float32
        ``scale * d`` at the reduced pixel each full pixel lies in (nearest: no NaN spreads
        into valid pixels).

    Raises
    ------
    InputError
        A map that is not 2-D, a scale below 1, or a full shape smaller than ``scale * (h, w)``.
    """
    d = np.asarray(disparity_px, np.float32)
    if d.ndim != 2:
        raise InputError(f"expected an (h, w) disparity map, got shape {d.shape}")
    if not (isinstance(scale, (int, np.integer)) and scale >= 1):
        raise InputError(f"expected an integer scale >= 1, got {scale!r}")
    h, w = shape_hw
    if h < d.shape[0] * scale or w < d.shape[1] * scale:
        raise InputError(f"expected a full shape of at least {scale} x {d.shape}, got {shape_hw}")
    out = np.full((h, w), np.nan, np.float32)
    up = np.repeat(np.repeat(d * np.float32(scale), scale, axis=0), scale, axis=1)
    out[: up.shape[0], : up.shape[1]] = up
    return out


def _gradient_x(image: np.ndarray) -> np.ndarray:
    """Central difference along x, (I(x+1) - I(x-1)) / 2, float32 (borders replicated)."""
    return cv2.Sobel(image, cv2.CV_32F, 1, 0, ksize=1, scale=0.5, borderType=cv2.BORDER_REPLICATE)


def _check(gl, gr, d0, target, support, block_size_px, iterations, max_update_px, min_texture):
    shapes = {gl.shape, gr.shape, d0.shape, target.shape, support.shape}
    if gl.ndim != 2 or len(shapes) != 1:
        raise InputError(f"expected (H, W) grey images, disparity and masks of one shape, got "
                         f"{gl.shape}, {gr.shape}, {d0.shape}, {target.shape}, {support.shape}")
    if not (isinstance(block_size_px, (int, np.integer)) and 3 <= block_size_px <= 31
            and block_size_px % 2 == 1):
        raise InputError(f"expected an odd block_size_px in 3-31, got {block_size_px!r}")
    if not (isinstance(iterations, (int, np.integer)) and 1 <= iterations <= 10):
        raise InputError(f"expected iterations in 1-10, got {iterations!r}")
    if not (0 < max_update_px <= 4 and math.isfinite(max_update_px)):
        raise InputError(f"expected max_update_px in (0, 4], got {max_update_px}")
    if not (min_texture >= 0 and math.isfinite(min_texture)):
        raise InputError(f"expected min_texture >= 0, got {min_texture}")


def refine_disparity(gray_l: np.ndarray, gray_r: np.ndarray, disparity_px: np.ndarray,
                     mask: np.ndarray, *, support: np.ndarray | None = None,
                     block_size_px: int = DEFAULT_BLOCK_SIZE_PX,
                     iterations: int = DEFAULT_ITERATIONS, max_update_px: float = 1.0,
                     min_texture: float = MIN_TEXTURE, in_place: bool = False
                     ) -> RefinedDisparity:
    """Refine the disparity of a target's pixels by a 1-D Lucas-Kanade fit (see the module).

    Parameters
    ----------
    gray_l, gray_r : ndarray, shape (H, W)
        Rectified grey images (uint8 or float), full resolution. Only the blocks around the
        refined pixels and the right columns they map to are read.
    disparity_px : ndarray, shape (H, W)
        Initial disparity ``u_left - u_right``, px, NaN invalid: SGBM at full resolution, or
        a reduced match brought up by :func:`upsample_disparity`.
    mask : ndarray, shape (H, W), bool
        The pixels to refine; only those with a finite initial disparity are.
    support : ndarray, shape (H, W), bool, optional
        The pixels whose images and disparities enter the blocks (the whole target when
        ``mask`` is a part of it); ``mask`` by default. Blocks never reach outside it, so a
        target's edge does not pull its border pixels towards the background.
    block_size_px : int, optional
        Side of the square block of the fit, odd, 3-31.
    iterations : int, optional
        Gauss-Newton iterations, 1-10.
    max_update_px : float, optional
        Largest total change from the initial disparity, px (the fit's linearisation holds
        for about one pixel; a larger change is a wrong initial match, left as it was).
    min_texture : float, optional
        Smallest mean squared x-gradient in the block, (DN/px)^2.
    in_place : bool, optional
        Write the refined values into ``disparity_px`` (a float32 array) instead of a copy:
        saves a full-frame copy when the caller keeps only the refined map.

    Returns
    -------
    RefinedDisparity

    Raises
    ------
    InputError
        Shapes differ or are not 2-D, an option is out of range, or ``in_place`` with a
        disparity that is not a float32 array.

    Notes
    -----
    Each block is fitted with one disparity :math:`D(p)`, linearised about every block
    pixel's current disparity :math:`d(q)` (the warp uses each pixel's own):
    :math:`I_R(q - D) \\approx I_R(q - d(q)) - (D - d(q))\\,g(q)`, with :math:`g = \\partial_x I_L`
    (the warped right gradient at convergence). The least-squares :math:`D` is

    .. math::

        D(p) = \\frac{\\sum_{B(p)} w\\,(g\\,e + g^2 d)}{\\sum_{B(p)} w\\,g^2},
        \\qquad e = I_R(q - d(q)) - I_L(q),

    a box filter of one product per iteration (the denominator is fixed). Pixels of
    ``support`` outside ``mask`` keep their disparity but enter every block they lie in with
    their own residual, so a part of a target is refined as it would be inside the whole.
    The work runs in row tiles of 128 rows, each over the columns of its refined pixels only.
    Cost per tile and iteration: one bicubic ``cv2.remap`` and one ``cv2.boxFilter``.
    """
    gl, gr = np.asarray(gray_l), np.asarray(gray_r)
    d0 = np.asarray(disparity_px, np.float32)
    target = np.asarray(mask, bool)
    support = target if support is None else np.asarray(support, bool)
    _check(gl, gr, d0, target, support, block_size_px, iterations, max_update_px, min_texture)
    if in_place and not (isinstance(disparity_px, np.ndarray) and disparity_px.dtype == np.float32):
        raise InputError(f"expected a float32 array to refine in place, got "
                         f"{getattr(disparity_px, 'dtype', type(disparity_px).__name__)}")
    height, width = gl.shape
    out = d0 if in_place else d0.copy()
    converged = np.zeros((height, width), bool)
    # Everything below inside the mask's box (plus the block): never a full-frame pass.
    x, y, bw, bh = cv2.boundingRect(target.view(np.uint8))
    if bw == 0:
        return RefinedDisparity(out, converged, (0, 0, 0, 0))
    r = block_size_px // 2
    window = (max(0, x - r), max(0, y - r), min(width, x + bw + r), min(height, y + bh + r))
    wx0, wy0, wx1, wy1 = window
    box_slices = (slice(wy0, wy1), slice(wx0, wx1))
    finite = np.isfinite(d0[box_slices])
    valid = target[box_slices] & finite
    used = (support[box_slices] | target[box_slices]) & finite
    n_valid = int(np.count_nonzero(valid))
    if n_valid == 0:
        return RefinedDisparity(out, converged, window)
    # The initial values of the box, kept apart from the output (tiles share border rows).
    initial = d0[box_slices].copy() if in_place else d0[box_slices]
    sub = (gl[box_slices], gr, initial, valid, used, out[box_slices],
           converged[box_slices], wx0)
    for ty0 in range(y - wy0, y - wy0 + bh, _TILE_ROWS):
        ty1 = min(y - wy0 + bh, ty0 + _TILE_ROWS)
        cols = np.flatnonzero(valid[ty0:ty1].any(axis=0))
        if cols.size:
            _refine_tile(*sub, (wy0, ty0, ty1, int(cols[0]), int(cols[-1]) + 1), r, iterations,
                         max_update_px, min_texture)
    return RefinedDisparity(out, converged, window, n_valid)


#: Rows per tile of :func:`refine_disparity`.
_TILE_ROWS = 128


def _refine_tile(left_box, gray_r, d_box, valid, used, out_box, conv_box, wx0, tile, r,
                 iterations, max_update_px, min_texture) -> None:
    """Refine ``valid`` pixels of rows ``tile[1]:tile[2]`` (box coordinates) in place.

    ``*_box`` arrays are the mask's box (origin ``(wx0, tile[0])`` in the image); the right
    image is read whole (only the columns the tile maps to).
    """
    height, width = left_box.shape
    wy0, ty0, ty1, cx0, cx1 = tile
    y0, y1 = max(0, ty0 - r), min(height, ty1 + r)
    x0, x1 = max(0, cx0 - r), min(width, cx1 + r)
    win = (slice(y0, y1), slice(x0, x1))
    # Float masks and arithmetic blends, not boolean indexing: on small tiles numpy's masked
    # selection costs 10-20x an elementwise product (measured: 0.5-1 ms vs 46 us, 9k px).
    w = used[win].astype(np.float32)
    d_init = np.nan_to_num(d_box[win], nan=0.0) * w
    refine = np.zeros(w.shape, bool)
    refine[ty0 - y0:ty1 - y0] = valid[ty0:ty1, x0:x1]
    # Right columns the tile reaches: x - d, +- the clamp and the cubic's 2-px support.
    d_max = float(np.max(d_init - 1e9 * (1.0 - w)))
    d_min = float(np.min(d_init + 1e9 * (1.0 - w)))
    ax0, ax1 = wx0 + x0, wx0 + x1
    rx0 = max(0, math.floor(ax0 - d_max - max_update_px) - 3)
    rx1 = min(gray_r.shape[1], math.ceil(ax1 - d_min + max_update_px) + 3)
    if rx1 - rx0 < 4:
        return
    left = left_box[win].astype(np.float32)
    right = gray_r[wy0 + y0:wy0 + y1, rx0:rx1].astype(np.float32)
    g = _gradient_x(left)
    wg = w * g
    box_args = {"ddepth": -1, "ksize": (2 * r + 1, 2 * r + 1), "normalize": True,
                "borderType": cv2.BORDER_CONSTANT}
    a = cv2.boxFilter(wg * g, **box_args)
    # Blocks at the support's edge hold fewer pixels: compare the mean over those present.
    textured = refine & (a > min_texture * cv2.boxFilter(w, **box_args))
    if not textured.any():
        return
    fit = textured.astype(np.float32)
    inv_a = fit / np.maximum(a, np.float32(1e-12))
    col = np.arange(ax0 - rx0, ax1 - rx0, dtype=np.float32)[None, :]
    map_y = np.broadcast_to(np.arange(y1 - y0, dtype=np.float32)[:, None], w.shape).copy()
    lo, hi = d_init - np.float32(max_update_px), d_init + np.float32(max_update_px)
    d = d_init
    moved = np.zeros_like(d)
    for _ in range(iterations):
        warped = cv2.remap(right, col - d, map_y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        new = np.minimum(np.maximum(cv2.boxFilter(wg * (warped - left + g * d), **box_args)
                                    * inv_a, lo), hi)
        moved = fit * (new - d)
        d = d + moved
    out_rows = slice(y0, y1)
    sub_out = out_box[out_rows, x0:x1]
    sub_out[textured] = d[textured]
    conv_box[out_rows, x0:x1] |= textured & (np.abs(moved) < _CONVERGED_STEP_PX)


def median_band(disparity_px: np.ndarray, mask: np.ndarray, *, max_update_px: float = 1.0,
                frame_spread: float = 0.012) -> np.ndarray:
    """The target's pixels whose refinement can move its median: those near the median disparity.

    Parameters
    ----------
    disparity_px : ndarray, shape (H, W)
        Disparity, px, NaN invalid.
    mask : ndarray, shape (H, W), bool
        The target.
    max_update_px : float, optional
        The refinement's clamp (:func:`refine_disparity`).
    frame_spread : float, optional
        Largest relative difference between ordering the pixels by disparity and by the
        reported depth Z (the rectification rotation moves Z by up to 0.6 % at the image
        corners, ``uwrange.stereo.ranging``: 0.012 covers twice that).

    Returns
    -------
    ndarray, shape (H, W), bool
        ``mask & |d - median(d)| <= 2 max_update_px + frame_spread |median(d)| + 0.5``.

    Raises
    ------
    InputError
        Shapes differ.

    Notes
    -----
    Each pixel moves by at most ``max_update_px`` and so does the median; a pixel farther
    from the median than twice that (plus the frame's reordering) stays on its side whatever
    the refinement does, so refining the band alone gives the median of refining every
    pixel. A near target spans tens of disparities (the pipe at 0.3 m: 250-290 px), so the
    band is a fraction of it; a far one is all band, and small.
    """
    d = np.asarray(disparity_px)
    target = np.asarray(mask, bool)
    if d.shape != target.shape or d.ndim != 2:
        raise InputError(f"expected an (H, W) disparity and a mask of one shape, got {d.shape} "
                         f"and {target.shape}")
    x, y, bw, bh = cv2.boundingRect(target.view(np.uint8))
    out = np.zeros(target.shape, bool)
    if bw == 0:
        return out
    box = (slice(y, y + bh), slice(x, x + bw))
    values = d[box][target[box]]
    values = values[np.isfinite(values)]
    if values.size == 0:
        return out
    centre = float(order_stats.median(values))
    half = 2.0 * max_update_px + frame_spread * abs(centre) + 0.5
    with np.errstate(invalid="ignore"):
        out[box] = target[box] & (np.abs(d[box] - centre) <= half)
    return out


def refine_target(gray_l: np.ndarray, gray_r: np.ndarray, disparity_px: np.ndarray,
                  mask: np.ndarray, **options) -> RefinedDisparity:
    """:func:`refine_disparity` of the pixels that set the target's median depth, in place.

    The band of :func:`median_band` is refined, with the whole target as the blocks'
    support, into ``disparity_px`` itself (a float32 map the caller owns): what ``measure``
    runs per target. Options as :func:`refine_disparity` (not ``support``/``in_place``).
    """
    band = median_band(disparity_px, mask, max_update_px=options.get("max_update_px", 1.0))
    return refine_disparity(gray_l, gray_r, disparity_px, band, support=mask, in_place=True,
                            **options)
