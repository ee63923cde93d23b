"""The one image reader of uwrange (colour, 8-bit) and the one grey conversion.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import ImageError

__all__ = ['read_image']


def read_image(path: str | Path) -> np.ndarray:
    """Read an 8-bit image as BGR (H, W, 3) uint8 (grey files are expanded).

    Raises
    ------
    ImageError
        Missing or undecodable file.
    """
    p = Path(path)
    if not p.is_file():
        raise ImageError(f"expected an image file, {p} does not exist")
    img = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if img is None:
        raise ImageError(f"expected an image OpenCV can decode, could not read {p}")
    return img
