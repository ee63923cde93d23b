"""The object under one pixel (``measure --target-at u,v``): a model's blob, or the region of
continuous disparity around the pixel.

For targets no model knows, the coarse 1/4-size disparity that ``measure`` computes anyway
separates an object from what lies behind it: at its outline the disparity jumps (a pipe at
0.8 m has ~26 coarse px, the floor behind it 6-10). :func:`disparity_region` grows a region
from the seed pixel over that disparity, all at coarse size:

1. **Measurable pixels only.** A coarse pixel takes part when its disparity is valid and its
   matching block is textured: the standard deviation of the horizontal grey gradient
   (3x3 Sobel / 8) over the matcher's block exceeds ``min_texture`` grey levels per px.
   Textureless water gets disparities from SGBM's smoothness term alone - on ``water_0.80``
   62 % of the open water has a "valid" disparity, at the pipe's 25 px - which would let the
   region run into the whole background; there the spread is 0.04-0.23 grey levels per px
   (1st-95th percentile of the coarse pixels), on the rusted pipe 1.1-7.8, on the sand
   0.11-2.0; the threshold is 0.375.
2. **Continuity.** A flood fill with a floating range: a pixel joins when its disparity is
   within ``step_px`` of a 4-neighbour already in the region.
3. **One smooth surface.** The flood fill alone crosses the contact line of an object with the
   floor it stands on (the disparity is continuous there); so the region is restricted to
   the pixels within ``band_px`` of a quadratic surface
   ``d = c0 + c1 u + c2 v + c3 u^2 + c4 u v + c5 v^2`` fitted to it (least squares, the
   coordinates centred on the seed), and refitted, up to ``iterations`` times, starting from
   the flood fill's pixels within 6 coarse px of the seed. A quadratic holds a plane and a
   near pipe's bulge (its centre is up to its radius nearer than its outline); a crease
   between two planes it cannot follow far.
4. **Outline.** Gaps of one coarse pixel are closed (3x3 closing) and holes filled; then the
   region is eroded by ``trim_px`` columns each side: SGBM carries a foreground's disparity
   about half a block plus a pixel beyond its outline (the "foreground fattening"); measured
   on the pipe of ``water_0.80``, 3-5 coarse px each side (IoU with the true mask 0.855
   before the trim, 0.969 after it).

What this cannot do: separate an object from a surface it touches where both have the same
disparity and orientation there (a rock lying on the seabed, a box's bottom edge on the floor
at 3 m): the region then includes a strip of floor. The depth (the median over the region)
suffers little - the leaked pixels are by construction at the target's disparity - but the
size does; use ``--roi`` or ``--mask`` there.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.errors import InputError, NoTargetError
from uwrange.stereo.texture import textured

__all__ = ["SeedRegion", "blob_at", "disparity_region"]

#: A model blob counts as "under the seed" when it is at most this many coarse px away
#: (2 coarse px = 8 px at full size: a click just beside a thin target's edge).
BLOB_RADIUS_PX = 2


@dataclass(frozen=True)
class SeedRegion:
    """The region of continuous disparity grown from a seed (all at coarse size).

    Attributes
    ----------
    mask : numpy.ndarray
        ``(h, w)`` bool region.
    seed_px : tuple of int
        The coarse pixel ``(u, v)`` it grew from (the seed, or the nearest measurable pixel
        within ``radius_px`` of it).
    disparity_px : float
        Median coarse disparity over the region.
    iterations : int
        Surface fits made.
    """

    mask: np.ndarray
    seed_px: tuple[int, int]
    disparity_px: float
    iterations: int


def blob_at(masks: Sequence[np.ndarray], seed_px: tuple[int, int],
            radius_px: int = BLOB_RADIUS_PX) -> int | None:
    """Index of the mask containing ``seed_px`` ``(u, v)``, else of the nearest one within
    ``radius_px`` (Euclidean, coarse px), else None."""
    u, v = seed_px
    best, best_dist = None, np.inf
    for k, m in enumerate(masks):
        h, w = m.shape
        y0, y1 = max(0, v - radius_px), min(h, v + radius_px + 1)
        x0, x1 = max(0, u - radius_px), min(w, u + radius_px + 1)
        ys, xs = np.nonzero(m[y0:y1, x0:x1])
        if not len(ys):
            continue
        dist = float(np.min(np.hypot(xs + x0 - u, ys + y0 - v)))
        if dist <= radius_px and dist < best_dist:
            best, best_dist = k, dist
    return best


def _flood(disparity: np.ndarray, allowed: np.ndarray, seed_px: tuple[int, int],
           step_px: float) -> np.ndarray:
    """Floating-range 4-connected flood fill from ``seed_px`` over ``allowed`` pixels."""
    h, w = disparity.shape
    img = np.where(allowed, disparity, 0).astype(np.float32)
    barrier = np.ones((h + 2, w + 2), np.uint8)
    barrier[1:-1, 1:-1] = ~allowed
    cv2.floodFill(img, barrier, seed_px, 0, step_px, step_px,
                  4 | cv2.FLOODFILL_MASK_ONLY | (2 << 8))
    return barrier[1:-1, 1:-1] == 2


def _quadratic(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.column_stack([np.ones_like(u), u, v, u * u, u * v, v * v])


def disparity_region(disparity: np.ndarray, gray: np.ndarray, seed_px: tuple[int, int], *,
                     block_px: int = 5, min_texture: float = 0.375, step_px: float = 0.25,
                     band_px: float = 0.5, iterations: int = 6, trim_px: int = 3,
                     radius_px: int = BLOB_RADIUS_PX, min_px: int = 20,
                     max_fraction: float = 0.5) -> SeedRegion:
    """Grow the region of continuous disparity around ``seed_px`` (module docstring).

    Parameters
    ----------
    disparity : numpy.ndarray
        ``(h, w)`` coarse disparity, px at that size; NaN (any non-finite value) = invalid.
    gray : numpy.ndarray
        ``(h, w)`` grey coarse left image the disparity belongs to (for the texture test).
    seed_px : tuple of int
        The seed ``(u, v)``, coarse pixels.
    block_px : int, optional
        The coarse matcher's block size (the texture test's window).
    min_texture : float, optional
        Least horizontal-gradient standard deviation of a block, grey levels per px (above
        open water's 95th percentile, 0.23, below the pipe's 1st, 1.1: module docstring).
    step_px : float, optional
        Largest disparity step between 4-neighbours inside the region, coarse px (0.25 = 1 px
        at full size; with 0.5 the flood fill alone ran from the pipe of ``air_0.87`` into the
        floor and wall, IoU 0.84 -> 0.25, and changed nothing on ``water_0.80``).
    band_px : float, optional
        Largest distance of a region pixel from the fitted surface, coarse px.
    iterations : int, optional
        Most surface fits.
    trim_px : int, optional
        Columns taken off each side of the region (foreground fattening), coarse px.
    radius_px : int, optional
        A seed without a measurable disparity moves to the nearest measurable pixel this near.
    min_px : int, optional
        Fewer region pixels than this is no object.
    max_fraction : float, optional
        A region over this share of the image is not one object.

    Returns
    -------
    SeedRegion

    Raises
    ------
    InputError
        Arrays of different or non-2-D shape, a seed outside them, or options out of range.
    NoTargetError
        No measurable disparity within ``radius_px`` of the seed (textureless water, an
        occlusion, outside the working range), or a region under ``min_px`` pixels or over
        ``max_fraction`` of the image.
    """
    d = np.asarray(disparity, np.float64)
    gray = np.asarray(gray)
    if d.ndim != 2 or gray.shape[:2] != d.shape or d.size == 0:
        raise InputError(f"expected a 2-D disparity and a grey image of its size, got shapes "
                         f"{d.shape} and {gray.shape}")
    h, w = d.shape
    u0, v0 = int(seed_px[0]), int(seed_px[1])
    if not (0 <= u0 < w and 0 <= v0 < h):
        raise InputError(f"expected the seed inside the {w}x{h} coarse image, got ({u0}, {v0})")
    if not (step_px > 0 and band_px > 0 and 0 < max_fraction <= 1 and min_px >= 1
            and trim_px >= 0 and radius_px >= 0 and iterations >= 1 and block_px >= 1):
        raise InputError(f"expected step_px, band_px > 0, 0 < max_fraction <= 1, min_px, "
                         f"iterations, block_px >= 1 and trim_px, radius_px >= 0, got "
                         f"{step_px}, {band_px}, {max_fraction}, {min_px}, {iterations}, "
                         f"{block_px}, {trim_px}, {radius_px}")
    ok = np.isfinite(d) & textured(gray, block_px, min_texture)
    if not ok[v0, u0]:
        ys, xs = np.nonzero(ok[max(0, v0 - radius_px): v0 + radius_px + 1,
                               max(0, u0 - radius_px): u0 + radius_px + 1])
        dist = np.hypot(xs + max(0, u0 - radius_px) - u0, ys + max(0, v0 - radius_px) - v0)
        if not len(ys) or dist.min() > radius_px:
            raise NoTargetError(
                f"no measurable disparity at the --target-at pixel (coarse ({u0}, {v0}) and "
                f"{radius_px} px around it): textureless (open water), occluded in the right "
                "image or outside the working range; choose a pixel on the object's texture, "
                "check --min-distance/--max-distance, or give --roi x,y,w,h")
        k = int(np.argmin(dist))
        u0, v0 = int(xs[k] + max(0, u0 - radius_px)), int(ys[k] + max(0, v0 - radius_px))
    d0 = np.where(ok, d, 0.0)
    region = _flood(d0, ok, (u0, v0), step_px)
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    # Coordinates in units of 50 coarse px about the seed keep the normal equations tame.
    su, sv = (uu - u0) / 50.0, (vv - v0) / 50.0
    region &= su * su + sv * sv <= (6 / 50.0) ** 2
    rng = np.random.default_rng(0)
    n_fit = 0
    for n_fit in range(1, iterations + 1):
        idx = np.flatnonzero(region)
        if len(idx) > 4000:  # a subsample fixes six coefficients as well as all pixels
            idx = rng.choice(idx, 4000, replace=False)
        A = _quadratic(su.ravel()[idx], sv.ravel()[idx])
        coef = np.linalg.lstsq(A, d.ravel()[idx], rcond=None)[0]
        surface = (_quadratic(su.ravel(), sv.ravel()) @ coef).reshape(h, w)
        new = _flood(d0, ok & (np.abs(d0 - surface) < band_px), (u0, v0), step_px) \
            if abs(d[v0, u0] - surface[v0, u0]) < band_px else region
        if np.array_equal(new, region):
            break
        region = new
    m = cv2.morphologyEx(region.astype(np.uint8), cv2.MORPH_CLOSE, np.ones((3, 3), np.uint8))
    # Fill holes: what the border cannot reach outside the region is inside it.
    outside = np.zeros((h + 2, w + 2), np.uint8)
    outside[1:-1, 1:-1] = m
    cv2.floodFill(outside, None, (0, 0), 2)
    m = (outside[1:-1, 1:-1] != 2).astype(np.uint8)
    if trim_px:
        m = cv2.erode(m, np.ones((1, 2 * trim_px + 1), np.uint8))
    mask = m.astype(bool)
    n = int(mask.sum())
    if n < min_px:
        raise NoTargetError(
            f"expected an object of at least {min_px} coarse px at the --target-at pixel, got "
            f"{n}: its continuous disparity covers too little; choose a pixel nearer the "
            "object's centre or give --roi x,y,w,h")
    if n > max_fraction * h * w:
        raise NoTargetError(
            f"expected one object at the --target-at pixel, got a region of continuous "
            f"disparity over {100 * n / (h * w):.0f} % of the image (more than "
            f"{100 * max_fraction:.0f} %): nothing separates it from its surroundings in depth; "
            "give --roi x,y,w,h or --mask")
    return SeedRegion(mask=mask, seed_px=(u0, v0), disparity_px=float(np.nanmedian(d[mask & ok]))
                      if (mask & ok).any() else float("nan"), iterations=n_fit)
