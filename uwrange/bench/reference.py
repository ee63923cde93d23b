"""A reference matcher made of plain OpenCV calls only.

:func:`direct_opencv_sgbm` is what a user of plain OpenCV computes, so a test (and
:func:`uwrange.bench.evaluate.harness_check`) can show that the bench adds no error to it, and
the speed bench can time the glue against it.
"""

from __future__ import annotations


import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.images import to_gray

__all__ = ["direct_opencv_sgbm"]

_CV_SGBM_MODES = {"sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
                  "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}


def direct_opencv_sgbm(
    left: np.ndarray,
    right: np.ndarray,
    *,
    num_disparities: int,
    min_disparity: int = 0,
    block_size: int = 5,
    mode: str = "sgbm3way",
    p1: int | None = None,
    p2: int | None = None,
    uniqueness_ratio: int = 10,
    speckle_window_size: int = 100,
    speckle_range: int = 2,
    disp12_max_diff: int = 1,
    pre_filter_cap: int = 63,
) -> np.ndarray:
    """Reference disparity from plain OpenCV calls only (the harness check).

    Parameters
    ----------
    left, right : ndarray, shape (H, W) or (H, W, 3), uint8
        Rectified pair; colour is converted to grey with ``cv2.cvtColor``
        (:func:`uwrange.io.images.to_gray`).
    num_disparities, min_disparity, block_size : int
        ``cv2.StereoSGBM`` parameters.
    mode : str, optional
        ``sgbm3way``, ``sgbm``, ``hh`` or ``hh4``.
    p1, p2 : int, optional
        Penalties; default ``8 b^2`` and ``32 b^2`` (grey, OpenCV's recommendation).
    uniqueness_ratio, speckle_window_size, speckle_range, disp12_max_diff, pre_filter_cap : int
        ``cv2.StereoSGBM`` parameters.

    Returns
    -------
    ndarray of float32, shape (H, W)
        ``compute() / 16``, NaN where OpenCV marks the pixel invalid
        (``raw < 16 min_disparity``).

    Raises
    ------
    InputError
        If the mode is unknown, ``num_disparities`` is not a positive multiple of 16, or the
        images are not uint8 arrays of one shape.

    Notes
    -----
    Deliberately independent of :mod:`uwrange.stereo.matching` (it repeats the x16 conversion that
    :func:`uwrange.stereo.matching.fixed_point_to_px` owns), so that comparing the two shows the
    bench adds nothing to what OpenCV computes.
    """
    if mode not in _CV_SGBM_MODES:
        raise InputError(f"expected mode one of {sorted(_CV_SGBM_MODES)}, got {mode!r}")
    if num_disparities <= 0 or num_disparities % 16:
        raise InputError(f"expected num_disparities a positive multiple of 16, got "
                         f"{num_disparities}")
    images = []
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise InputError(f"expected the {name} image as a uint8 array, got "
                             f"{getattr(image, 'dtype', type(image).__name__)}")
        images.append(to_gray(image))
    if images[0].shape != images[1].shape:
        raise InputError(f"expected left and right of one shape, got {images[0].shape} and "
                         f"{images[1].shape}")
    sgbm = cv2.StereoSGBM.create(
        minDisparity=min_disparity, numDisparities=num_disparities, blockSize=block_size,
        P1=8 * block_size**2 if p1 is None else p1, P2=32 * block_size**2 if p2 is None else p2,
        disp12MaxDiff=disp12_max_diff, preFilterCap=pre_filter_cap,
        uniquenessRatio=uniqueness_ratio, speckleWindowSize=speckle_window_size,
        speckleRange=speckle_range, mode=_CV_SGBM_MODES[mode])
    raw = sgbm.compute(images[0], images[1])
    out = raw.astype(np.float32) / np.float32(16.0)
    out[raw < 16 * min_disparity] = np.nan
    return out
