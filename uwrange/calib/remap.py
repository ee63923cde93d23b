"""Rectifying only what is needed: a reduced copy of the whole image and full-resolution regions.

The ROI path of ``measure`` never rectifies a full frame at full resolution: the segmenter and
the coarse disparity pass see a ``1/s``-size rectified image, and SGBM sees only the crop
windows, remapped at full resolution from the same tables as a full-frame remap (so the
pixels inside a window are bit-identical to those of the full rectified image).
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["reduced_maps", "rectify_reduced", "rectify_region", "remap"]


def remap(image: np.ndarray, map_x: np.ndarray, map_y: np.ndarray,
          interpolation: int = cv2.INTER_LINEAR) -> np.ndarray:
    """``cv2.remap`` (constant border), with a 3-channel image remapped as 4 channels.

    OpenCV's remap has vectorised paths for 1- and 4-channel images but not for 3-channel ones,
    and remaps each channel alike, so the result is identical channel by channel and faster
    (measured in docs/costs.md §5).
    """
    if image.ndim == 3 and image.shape[2] == 3:
        out = cv2.remap(cv2.cvtColor(image, cv2.COLOR_BGR2BGRA), map_x, map_y, interpolation)
        return cv2.cvtColor(out, cv2.COLOR_BGRA2BGR)
    return cv2.remap(image, map_x, map_y, interpolation)


def reduced_maps(maps: tuple[np.ndarray, np.ndarray] | None, image_size_wh: tuple[int, int],
                 scale: int) -> tuple[np.ndarray, np.ndarray] | None:
    """Remap tables for a ``1/scale``-size rectified image read from a ``1/scale``-size raw one.

    Parameters
    ----------
    maps : tuple of ndarray or None
        Full-resolution ``(map_x, map_y)`` float32 ``(H, W)`` tables (rectified pixel -> raw
        pixel); None for prerectified input (then None is returned).
    image_size_wh : tuple of int
        ``(W, H)`` of raw and rectified images.
    scale : int
        Reduction factor ``s`` >= 1.

    Returns
    -------
    tuple of ndarray or None
        ``(map_x, map_y)`` of shape ``(H // s, W // s)``.

    Raises
    ------
    InputError
        ``scale`` < 1 or tables of another size.

    Notes
    -----
    Reduced pixel :math:`u'` covers full pixels :math:`[s u', s u' + s)`; its centre is the
    mean of their table entries (``cv2.INTER_AREA``; the tables are smooth, so the mean is
    the table at the block centre to second order). A raw full-resolution coordinate
    :math:`x` lies at :math:`(x + 1/2)/s - 1/2` in the raw image reduced by ``INTER_AREA``.
    """
    if not (isinstance(scale, (int, np.integer)) and scale >= 1):
        raise InputError(f"expected an integer scale >= 1, got {scale!r}")
    if maps is None:
        return None
    width, height = image_size_wh
    if maps[0].shape != (height, width) or maps[1].shape != (height, width):
        raise InputError(f"expected remap tables of {width}x{height}, got {maps[0].shape[::-1]}")
    small = (width // scale, height // scale)
    cropped = [m[: small[1] * scale, : small[0] * scale] for m in maps]
    return tuple(((cv2.resize(m, small, interpolation=cv2.INTER_AREA) + 0.5) / scale - 0.5)
                 .astype(np.float32) for m in cropped)


def rectify_reduced(image: np.ndarray, maps_half: tuple[np.ndarray, np.ndarray] | None,
                    scale: int) -> np.ndarray:
    """The ``1/scale``-size rectified image of a raw image (``(H, W)`` or ``(H, W, C)``).

    Parameters
    ----------
    image : numpy.ndarray
        Raw image at the calibrated size.
    maps_half : tuple of ndarray or None
        :func:`reduced_maps` tables for ``scale=2`` (None: prerectified input).
    scale : int
        Final reduction, an even number >= 2.

    Returns
    -------
    numpy.ndarray
        ``(H // scale, W // scale[, C])`` rectified image.

    Raises
    ------
    InputError
        ``scale`` is not an even number >= 2.

    Notes
    -----
    The raw image is halved with ``cv2.INTER_AREA`` (every raw pixel contributes: no
    aliasing of fine texture), remapped at half size, then reduced by ``scale / 2`` with
    ``cv2.INTER_AREA``. On the bundled pair this is within 0.4 grey levels (mean) of
    reducing the full-resolution rectified image, against 0.8 for one remap at 1/4 size, at
    a third of the cost of a full-resolution remap.
    """
    if not (isinstance(scale, (int, np.integer)) and scale >= 2 and scale % 2 == 0):
        raise InputError(f"expected an even integer scale >= 2, got {scale!r}")
    height, width = image.shape[:2]
    half_size = (width // 2, height // 2)
    half = cv2.resize(image[: half_size[1] * 2, : half_size[0] * 2], half_size,
                      interpolation=cv2.INTER_AREA)
    if maps_half is not None:
        half = remap(half, maps_half[0], maps_half[1])
    if scale == 2:
        return half
    k = scale // 2
    small = (half_size[0] // k, half_size[1] // k)
    return cv2.resize(half[: small[1] * k, : small[0] * k], small, interpolation=cv2.INTER_AREA)


def rectify_region(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray] | None,
                   rows: slice, cols: slice, *, out: np.ndarray | None = None) -> np.ndarray:
    """Rectify the region ``[rows, cols]`` of the rectified image only (full resolution).

    Parameters
    ----------
    image : numpy.ndarray
        Raw image ``(H, W)`` or ``(H, W, C)``.
    maps : tuple of ndarray or None
        Full-resolution remap tables (None: prerectified input, the region is copied).
    rows, cols : slice
        The region, in rectified pixels (steps of 1).
    out : numpy.ndarray, optional
        A rectified-size array to write the region into (returned); else a new zero array.

    Returns
    -------
    numpy.ndarray
        Rectified-size array, equal to ``cv2.remap(image, *maps, INTER_LINEAR)`` inside the
        region (the same tables give the same pixels) and untouched elsewhere.
    """
    if out is None:
        out = np.zeros_like(image)
    if maps is None:
        out[rows, cols] = image[rows, cols]
    else:
        out[rows, cols] = remap(image, maps[0][rows, cols], maps[1][rows, cols])
    return out
