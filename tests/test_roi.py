"""Tests for uwrange.roi: window geometry, merging and area fraction (hand-computed values)."""

from __future__ import annotations

import pytest

from uwrange.errors import InputError
from uwrange.roi import DEFAULT_MARGIN_PX, Window, area_fraction, crop_window, merge_windows


def test_window_properties():
    w = Window(10, 20, 50, 80)
    assert (w.width, w.height, w.area_px) == (40, 60, 2400)
    assert w.slices == (slice(20, 80), slice(10, 50))
    assert w.fits((50, 80)) and not w.fits((49, 80))


@pytest.mark.parametrize(
    "coords",
    [(-1, 0, 5, 5), (0, -1, 5, 5), (5, 0, 5, 5), (0, 5, 5, 4), (0.5, 0, 5, 5), (True, 0, 5, 5)],
)
def test_window_rejects_bad_coordinates(coords):
    with pytest.raises(InputError, match="expected"):
        Window(*coords)


def test_overlap_and_union():
    a, b, c = Window(0, 0, 10, 10), Window(9, 9, 20, 20), Window(10, 0, 20, 10)
    assert a.overlaps(b) and b.overlaps(a)
    assert not a.overlaps(c)  # half-open: touching edges share no pixel
    assert a.union(b) == Window(0, 0, 20, 20)


def test_crop_window_hand_values():
    # box x 300..400, y 200..260; N = 64, d0 = 16 -> left extension 80 + margin 32.
    w = crop_window((300, 200, 100, 60), image_size_wh=(640, 480), min_disparity=16,
                    num_disparities=64, margin_px=32)
    assert w == Window(300 - 80 - 32, 200 - 32, 400 + 32, 260 + 32)


def test_crop_window_negative_min_disparity_extends_right():
    # d0 = -8: left extension max(-8 + 32, 0) = 24, right extension 8 (OpenCV drops the last
    # -d0 columns).
    w = crop_window((100, 50, 20, 20), image_size_wh=(640, 480), min_disparity=-8,
                    num_disparities=32, margin_px=0)
    assert w == Window(76, 50, 128, 70)


def test_crop_window_clips_to_image():
    w = crop_window((10, 5, 620, 470), image_size_wh=(640, 480), min_disparity=0,
                    num_disparities=64)
    assert w == Window(0, 0, 640, 480)
    assert DEFAULT_MARGIN_PX == 64


@pytest.mark.parametrize(
    "kwargs, box",
    [
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=64), (600, 0, 50, 10)),
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=64), (-1, 0, 5, 5)),
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=64), (0, 0, 0, 5)),
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=64), (0, 0, 5)),
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=60), (0, 0, 5, 5)),
        (dict(image_size_wh=(640, 480), min_disparity=0, num_disparities=64, margin_px=-1),
         (0, 0, 5, 5)),
        (dict(image_size_wh=(0, 480), min_disparity=0, num_disparities=64), (0, 0, 5, 5)),
        (dict(image_size_wh="640x480", min_disparity=0, num_disparities=64), (0, 0, 5, 5)),
    ],
)
def test_crop_window_errors(kwargs, box):
    with pytest.raises(InputError, match="expected"):
        crop_window(box, **kwargs)


def test_merge_windows_chains_and_keeps_disjoint():
    a, b, c = Window(0, 0, 10, 10), Window(8, 0, 20, 10), Window(18, 5, 30, 15)
    far = Window(100, 100, 110, 110)
    merged = merge_windows([far, a, c, b])
    # a-b overlap, (a u b)-c overlap: one window; far stays as it is.
    assert merged == (Window(0, 0, 30, 15), far)
    assert merge_windows([]) == ()


def test_merge_windows_rejects_other_types():
    with pytest.raises(InputError, match="expected Window"):
        merge_windows([(0, 0, 5, 5)])


def test_area_fraction_counts_overlap_once():
    # 10x10 + 10x10 overlapping in 5x10 -> 150 px of a 100x10 image.
    windows = [Window(0, 0, 10, 10), Window(5, 0, 15, 10)]
    assert area_fraction(windows, (100, 10)) == pytest.approx(0.15, abs=1e-12)


def test_area_fraction_errors():
    with pytest.raises(InputError, match="inside"):
        area_fraction([Window(0, 0, 200, 10)], (100, 10))
    with pytest.raises(InputError, match="expected Window"):
        area_fraction(["x"], (100, 10))
    with pytest.raises(InputError, match="positive"):
        area_fraction([], (100, -1))
