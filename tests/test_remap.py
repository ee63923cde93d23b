"""Rectifying only what is needed (uwrange.calib.remap): the same pixels as a plain
``cv2.remap`` of the whole image, for grey, colour and 4-channel images."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uwrange.calib.remap import reduced_maps, rectify_reduced, rectify_region, remap
from uwrange.errors import InputError


def _maps(w: int = 160, h: int = 120):
    """A smooth barrel-like table (rectified pixel -> raw pixel), float32 as OpenCV builds."""
    v, u = np.mgrid[0:h, 0:w].astype(np.float32)
    x, y = (u - w / 2) / w, (v - h / 2) / h
    r2 = x * x + y * y
    return ((u + 3.7 * r2 * x * w / 2 + 0.3).astype(np.float32),
            (v + 3.7 * r2 * y * h / 2 - 0.2).astype(np.float32))


@pytest.mark.parametrize("channels", [1, 3, 4])
def test_remap_equals_opencv_for_every_channel_count(channels):
    rng = np.random.default_rng(channels)
    shape = (120, 160) if channels == 1 else (120, 160, channels)
    image = rng.integers(0, 256, shape, dtype=np.uint8)
    mx, my = _maps()
    for interpolation in (cv2.INTER_LINEAR, cv2.INTER_NEAREST):
        expected = cv2.remap(image, mx, my, interpolation)
        got = remap(image, mx, my, interpolation)
        assert got.shape == expected.shape and np.array_equal(got, expected)


def test_reduced_and_region_rectification_of_a_colour_image():
    """The 1/4-size image is the half-size remap reduced by INTER_AREA; a region is the full
    remap's pixels inside it."""
    rng = np.random.default_rng(7)
    image = cv2.GaussianBlur(rng.integers(0, 256, (120, 160, 3), dtype=np.uint8), (5, 5), 1.5)
    mx, my = _maps()
    half_maps = reduced_maps((mx, my), (160, 120), 2)
    half = cv2.resize(image, (80, 60), interpolation=cv2.INTER_AREA)
    expected = cv2.resize(cv2.remap(half, *half_maps, cv2.INTER_LINEAR), (40, 30),
                          interpolation=cv2.INTER_AREA)
    assert np.array_equal(rectify_reduced(image, half_maps, 4), expected)
    region = rectify_region(image, (mx, my), slice(20, 90), slice(30, 140))
    full = cv2.remap(image, mx, my, cv2.INTER_LINEAR)
    assert np.array_equal(region[20:90, 30:140], full[20:90, 30:140])
    assert not region[:20].any()


def test_bad_scales_are_refused():
    mx, my = _maps()
    with pytest.raises(InputError, match="integer scale >= 1"):
        reduced_maps((mx, my), (160, 120), 0)
    with pytest.raises(InputError, match="remap tables of 160x120"):
        reduced_maps((mx[:50], my[:50]), (160, 120), 2)
    with pytest.raises(InputError, match="even integer scale >= 2"):
        rectify_reduced(np.zeros((120, 160), np.uint8), None, 3)
