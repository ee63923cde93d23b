"""The one image reader of uwrange and the one grey conversion.

Every module that reads an image file calls :func:`read_image`; every module that turns a
colour image into the grey one that matching and corner detection use calls :func:`to_gray`.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import ImageError, InputError, UwrangeError

__all__ = ['read_image', 'to_gray', 'IMAGE_MODES']

#: ``mode`` of :func:`read_image` -> OpenCV decode flag.
IMAGE_MODES: dict[str, int] = {
    "color": cv2.IMREAD_COLOR,
    "gray": cv2.IMREAD_GRAYSCALE,
    "unchanged": cv2.IMREAD_UNCHANGED,
}


def read_image(path: str | os.PathLike, *, mode: str = "color", what: str = "an image",
               error: type[UwrangeError] = ImageError) -> np.ndarray:
    """Read an image file (PNG, JPEG, TIFF, ... whatever OpenCV decodes).

    Parameters
    ----------
    path : str or path-like
        The file. Any name the OS accepts, including bytes that are not UTF-8 (the file is
        read by Python and decoded in memory, so OpenCV never sees the name).
    mode : {"color", "gray", "unchanged"}, optional
        ``color``: BGR (H, W, 3) uint8, grey files expanded, 16-bit scaled to 8-bit;
        ``gray``: (H, W) uint8 (OpenCV's ``IMREAD_GRAYSCALE``, luma
        ``0.299 R + 0.587 G + 0.114 B``); ``unchanged``: as stored, (H, W) or (H, W, C),
        uint8 / uint16 / float32 (16-bit depth PNGs, float TIFF disparities).
    what : str, optional
        What the file should be, for messages: ``"expected {what} at {path}, got ..."``.
    error : UwrangeError subclass, optional
        The error class to raise (e.g. :class:`~uwrange.errors.DatasetError` for data sets).

    Returns
    -------
    ndarray
        The decoded image; its shape and dtype follow ``mode``.

    Raises
    ------
    InputError
        If ``mode`` is not one of :data:`IMAGE_MODES`.
    ImageError (or ``error``)
        If the file is missing, is a folder, cannot be read, or does not decode as an image.

    Notes
    -----
    ``cv2.imread`` would take the name as UTF-8 text and fail (return ``None``) on other
    names on some platforms; ``cv2.imdecode`` on the bytes behaves the same for every name and
    applies the same flags, EXIF orientation included.
    """
    if mode not in IMAGE_MODES:
        raise InputError(f"expected an image mode in {sorted(IMAGE_MODES)}, got {mode!r}")
    p = Path(path)
    if p.is_dir():
        raise error(f"expected {what} at {p}, got a folder; could not read it, name an image "
                    "file instead")
    try:
        data = p.read_bytes()
    except FileNotFoundError:
        raise error(f"expected {what} at {p}, got no such file (the path does not exist); "
                    "could not read it, check the name") from None
    except OSError as exc:
        raise error(f"expected {what} at {p}, got {exc.strerror}; could not read it, check its "
                    "permissions") from exc
    image = cv2.imdecode(np.frombuffer(data, np.uint8), IMAGE_MODES[mode]) if data else None
    if image is None:
        raise error(f"expected {what} at {p} readable by OpenCV, got {len(data)} bytes it "
                    "cannot decode: not a readable image (empty, truncated or another format); "
                    "could not read it, re-save it as PNG or JPEG")
    return image


def to_gray(image: np.ndarray) -> np.ndarray:
    """Grey (H, W) version of a BGR, BGRA or already grey image.

    Parameters
    ----------
    image : ndarray, shape (H, W), (H, W, 1), (H, W, 3) or (H, W, 4), uint8 or uint16
        Grey, or colour in OpenCV channel order (BGR / BGRA).

    Returns
    -------
    ndarray, shape (H, W), same dtype
        The image itself when already grey (no copy for (H, W)); otherwise
        ``cv2.cvtColor`` luma ``Y = 0.299 R + 0.587 G + 0.114 B`` (ITU-R BT.601), alpha ignored.

    Raises
    ------
    InputError
        If the shape or dtype is not one of the above.
    """
    img = np.asarray(image)
    if img.dtype not in (np.uint8, np.uint16):
        raise InputError(f"expected a gray or BGR image of dtype uint8 or uint16, got {img.dtype}")
    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    if img.ndim == 3 and img.shape[2] == 4:
        return cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
    raise InputError(f"expected a gray or BGR image of shape (H, W[, 1|3|4]), got {img.shape}")
