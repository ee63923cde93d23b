"""uwrange.io.images: the one image reader (modes, errors, odd file names) and to_gray."""

from __future__ import annotations

import os

import cv2
import numpy as np
import pytest

from uwrange.errors import DatasetError, ImageError, InputError
from uwrange.io.images import read_image, to_gray


def _png_bytes(image: np.ndarray) -> np.ndarray:
    ok, encoded = cv2.imencode(".png", image)
    assert ok
    return encoded


@pytest.fixture
def bgr() -> np.ndarray:
    """A 5 x 4 BGR uint8 image with distinct channels (pure blue, green, red columns)."""
    img = np.zeros((4, 5, 3), np.uint8)
    img[:, 0] = (255, 0, 0)
    img[:, 1] = (0, 255, 0)
    img[:, 2] = (0, 0, 255)
    img[:, 3] = (10, 20, 30)
    img[:, 4] = (200, 100, 50)
    return img


def test_modes_of_a_colour_png(tmp_path, bgr):
    path = tmp_path / "c.png"
    _png_bytes(bgr).tofile(path)
    colour = read_image(path)
    assert colour.dtype == np.uint8 and colour.shape == (4, 5, 3)
    assert np.array_equal(colour, bgr)  # PNG is lossless
    assert np.array_equal(read_image(path, mode="unchanged"), bgr)
    grey = read_image(path, mode="gray")
    assert grey.shape == (4, 5) and grey.dtype == np.uint8
    # BT.601 luma 0.114 B + 0.587 G + 0.299 R, rounded: 29, 150, 76, 22, 96 (+-1 for
    # OpenCV's fixed-point arithmetic).
    assert np.abs(grey[0].astype(int) - [29, 150, 76, 22, 96]).max() <= 1


def test_modes_of_a_16_bit_grey_png(tmp_path):
    depth = np.array([[0, 1, 1000], [40000, 65535, 7]], np.uint16)
    path = tmp_path / "d.png"
    _png_bytes(depth).tofile(path)
    raw = read_image(path, mode="unchanged")
    assert raw.dtype == np.uint16 and np.array_equal(raw, depth)
    colour = read_image(path)  # 8-bit BGR: 16-bit values scaled by 1/256 into every channel
    assert colour.shape == (2, 3, 3) and colour.dtype == np.uint8
    assert np.array_equal(colour[..., 0], colour[..., 2])
    assert np.abs(colour[..., 0].astype(int) - depth // 256).max() <= 1


def test_mode_must_be_known(tmp_path, bgr):
    with pytest.raises(InputError, match="image mode in"):
        read_image(tmp_path / "x.png", mode="rgb")


def test_missing_file(tmp_path):
    with pytest.raises(ImageError, match=r"expected a mask at .*nope\.png, got no such file"):
        read_image(tmp_path / "nope.png", what="a mask")


def test_folder_is_not_an_image(tmp_path):
    (tmp_path / "d.png").mkdir()
    with pytest.raises(ImageError, match=r"expected an image at .*d\.png, got a folder"):
        read_image(tmp_path / "d.png")


@pytest.mark.parametrize("content", [b"", b"not a png", b"\x89PNG\r\n\x1a\n" + b"\0" * 20])
def test_garbage_bytes(tmp_path, content):
    path = tmp_path / "bad.png"
    path.write_bytes(content)
    with pytest.raises(ImageError, match=rf"bad\.png readable by OpenCV, got {len(content)} bytes"):
        read_image(path)


def test_error_class_can_be_chosen(tmp_path):
    with pytest.raises(DatasetError, match="a depth PNG at .*none.png, got no such file"):
        read_image(tmp_path / "none.png", what="a depth PNG", error=DatasetError)


def test_name_with_non_utf8_bytes(tmp_path, bgr):
    # b"caf\xe9.png" is Latin-1 "café.png", not valid UTF-8: Python carries it as a lone
    # surrogate; cv2.imread on that str crashed the interpreter (opencv-python 4.x, Linux),
    # reading the bytes in Python and decoding them in memory does not.
    name = os.fsdecode(b"caf\xe9.png")
    path = tmp_path / name
    try:
        _png_bytes(bgr).tofile(path)
    except (OSError, UnicodeEncodeError):  # pragma: no cover - a file system that rejects it
        pytest.skip("this file system does not accept non-UTF-8 names")
    assert np.array_equal(read_image(path), bgr)
    assert read_image(path, mode="gray").shape == (4, 5)


def test_to_gray(bgr):
    grey = to_gray(bgr)
    assert grey.shape == (4, 5) and grey.dtype == np.uint8
    assert np.array_equal(grey, cv2.cvtColor(bgr, cv2.COLOR_BGR2GRAY))
    assert np.abs(grey[0].astype(int) - [29, 150, 76, 22, 96]).max() <= 1
    bgra = np.dstack([bgr, np.full((4, 5), 7, np.uint8)])
    assert np.array_equal(to_gray(bgra), grey)  # alpha ignored
    assert to_gray(grey) is grey  # already grey: no copy
    assert np.array_equal(to_gray(grey[:, :, None]), grey)
    deep = bgr.astype(np.uint16) * 257  # 16-bit: same luma, x257
    assert to_gray(deep).dtype == np.uint16
    assert np.abs(to_gray(deep).astype(int) - grey.astype(int) * 257).max() <= 257


def test_to_gray_rejects_bad_shape_and_dtype():
    with pytest.raises(InputError, match="gray or BGR image of shape"):
        to_gray(np.zeros((4, 4, 2), np.uint8))
    with pytest.raises(InputError, match="gray or BGR image of shape"):
        to_gray(np.zeros(4, np.uint8))
    with pytest.raises(InputError, match="dtype uint8 or uint16, got float32"):
        to_gray(np.zeros((4, 4, 3), np.float32))
