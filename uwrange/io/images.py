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
from uwrange.io import guard

__all__ = ['read_image', 'to_gray', 'image_header_size', 'IMAGE_MODES', 'MAX_IMAGE_SIDE_PX',
           'MAX_IMAGE_PIXELS']

#: ``mode`` of :func:`read_image` -> OpenCV decode flag. EXIF orientation is ignored: the
#: calibration describes the sensor's pixels, and a rotated image would no longer fit it
#: (``IMREAD_UNCHANGED`` ignores it already).
IMAGE_MODES: dict[str, int] = {
    "color": cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION,
    "gray": cv2.IMREAD_GRAYSCALE | cv2.IMREAD_IGNORE_ORIENTATION,
    "unchanged": cv2.IMREAD_UNCHANGED,
}

#: Largest image side accepted, px (the largest camera sensors are ~14000 px wide).
MAX_IMAGE_SIDE_PX = 20000
#: Largest image accepted, pixels: 2**27 = 134 Mpx (a 100 Mpx frame fits; decoded as BGR it
#: is 400 MB). Checked on the PNG/JPEG/BMP header *before* decoding, so a small file that
#: claims a huge size costs nothing; other formats are bounded by OpenCV's own check
#: (``OPENCV_IO_MAX_IMAGE_PIXELS``, default 2**30), which uwrange leaves to the user's
#: environment rather than setting it for the whole process at import.
MAX_IMAGE_PIXELS = 2 ** 27

_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
#: JPEG start-of-frame markers that carry the size (C4 DHT, C8 JPG, CC DAC are not frames).
_JPEG_SOF = frozenset(range(0xC0, 0xD0)) - {0xC4, 0xC8, 0xCC}


def _jpeg_header(data: bytes) -> tuple[tuple[int, int] | None, int | None]:
    """``((width, height) or None, offset of the first SOS or None)`` of JPEG bytes."""
    pos, size, n = 2, None, len(data)
    while pos + 4 <= n:
        if data[pos] != 0xFF:
            return size, None
        marker = data[pos + 1]
        if marker == 0xFF:  # fill byte
            pos += 1
            continue
        if marker in (0x01, 0xD8) or 0xD0 <= marker <= 0xD7:
            pos += 2
            continue
        if marker == 0xDA:
            return size, pos
        if marker == 0xD9:
            return size, None
        length = int.from_bytes(data[pos + 2:pos + 4], "big")
        if marker in _JPEG_SOF and pos + 9 <= n:
            size = (int.from_bytes(data[pos + 7:pos + 9], "big"),
                    int.from_bytes(data[pos + 5:pos + 7], "big"))
        pos += 2 + length
    return size, None


def image_header_size(data: bytes) -> tuple[int, int] | None:
    """``(width, height)`` that a PNG, JPEG or BMP file's header declares, without decoding.

    Parameters
    ----------
    data : bytes
        The file's bytes (the first few kB are enough for PNG and BMP).

    Returns
    -------
    tuple of int or None
        The declared size, or None for another format or an unreadable header (OpenCV
        then decides).

    Notes
    -----
    PNG: the IHDR chunk, bytes 16-24 (big-endian width, height; ISO/IEC 15948 §11.2.2).
    JPEG: the first start-of-frame segment (SOFn: precision, height, width; ITU-T T.81
    §B.2.2), found by walking the marker segments. BMP: BITMAPINFOHEADER width and height
    at bytes 18-26 (little-endian, height negative for top-down).
    """
    if data[:8] == _PNG_MAGIC and data[12:16] == b"IHDR" and len(data) >= 24:
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    if data[:2] == b"\xff\xd8":
        return _jpeg_header(data)[0]
    if data[:2] == b"BM" and len(data) >= 26:
        return (abs(int.from_bytes(data[18:22], "little", signed=True)),
                abs(int.from_bytes(data[22:26], "little", signed=True)))
    return None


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
    applies the same flags. EXIF orientation is ignored (the calibration describes sensor
    pixels). The size a PNG, JPEG or BMP header declares is checked against
    :data:`MAX_IMAGE_SIDE_PX` and :data:`MAX_IMAGE_PIXELS` before anything is decoded. A
    JPEG without its end-of-image marker (truncated: libjpeg would only warn and return grey
    rows) is refused.
    """
    if mode not in IMAGE_MODES:
        raise InputError(f"expected an image mode in {sorted(IMAGE_MODES)}, got {mode!r}")
    p = Path(path)
    if p.is_dir():
        raise error(f"expected {what} at {p}, got a folder (it is a folder, expected an image "
                    "file); name an image file inside it instead")
    try:
        data = p.read_bytes()
        guard.note_input(p)
    except FileNotFoundError:
        raise error(f"expected {what} at {p}, got no such file (the path does not exist); "
                    "could not read it, check the name") from None
    except OSError as exc:
        raise error(f"expected {what} at {p}, got {exc.strerror}; could not read it, check its "
                    "permissions") from exc
    _check_header(data, p, what, error)
    image = cv2.imdecode(np.frombuffer(data, np.uint8), IMAGE_MODES[mode]) if data else None
    if image is None:
        raise error(f"expected {what} at {p} readable by OpenCV, got {len(data)} bytes it "
                    "cannot decode: not a readable image (empty, truncated or another format); "
                    "could not read it, re-save it as PNG or JPEG")
    return image


def _check_header(data: bytes, p: Path, what: str, error: type[UwrangeError]) -> None:
    """Refuse, before decoding, an image too large to decode or a truncated JPEG."""
    size = image_header_size(data)
    if size is not None:
        w, h = size
        if w <= 0 or h <= 0 or max(w, h) > MAX_IMAGE_SIDE_PX or w * h > MAX_IMAGE_PIXELS:
            raise error(f"expected {what} at {p} of at most {MAX_IMAGE_SIDE_PX} px a side and "
                        f"{MAX_IMAGE_PIXELS / 1e6:.0f} Mpx, got a header declaring {w}x{h} px; "
                        "not decoded: downscale the image, or check that it is not corrupt")
    if data[:2] == b"\xff\xd8":
        _, sos = _jpeg_header(data)
        # Inside entropy-coded data 0xFF is always followed by 0x00 or a restart marker, so
        # FF D9 after the first scan is the real end of image (trailers after it are fine).
        if sos is not None and data.find(b"\xff\xd9", sos) < 0:
            raise error(f"expected {what} at {p} as a complete JPEG, got {len(data)} bytes "
                        "without an end-of-image marker (truncated: copied or downloaded only "
                        "in part); copy it again")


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
