"""Where a disparity can be a measurement: the matching block must have texture.

SGBM gives textureless pixels (open water, a blank wall) a disparity from its smoothness term
alone, often the nearest foreground's: on the bundled ``water_0.80`` scene 62 % of the open
water has a "valid" coarse disparity at the pipe's. A pixel whose block has no grey-level
gradient to match is no measurement, whatever SGBM wrote there.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["MIN_TEXTURE", "textured"]

#: Threshold of :func:`textured` on the 1/4-size rectified images, grey levels per px: the
#: open water of the bundled scenes spreads 0.04-0.23, the rusted pipe 1.1-7.8, the sand
#: 0.11-2.0 (1st-95th percentiles of the coarse pixels of ``water_0.80``).
MIN_TEXTURE = 0.375


def textured(gray: np.ndarray, block_px: int, min_texture: float = MIN_TEXTURE) -> np.ndarray:
    """Pixels whose ``block_px`` x ``block_px`` block has a horizontal-gradient standard
    deviation above ``min_texture`` (grey levels per px; Sobel 3x3 divided by 8).

    Parameters
    ----------
    gray : numpy.ndarray
        ``(H, W)`` grey image.
    block_px : int
        Side of the block (the matcher's block size).
    min_texture : float, optional
        Threshold, grey levels per px.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.
    """
    g = cv2.Sobel(np.asarray(gray, np.float32), cv2.CV_32F, 1, 0, ksize=3) / 8.0
    k = (int(block_px), int(block_px))
    mean = cv2.blur(g, k)
    var = cv2.blur(g * g, k) - mean * mean
    return np.sqrt(np.maximum(var, 0)) > min_texture
