"""Tests for uwrange.stereo.roi: window geometry, merging and area fraction (hand-computed values)."""

from __future__ import annotations

import pytest

from uwrange.errors import InputError
from uwrange.stereo.roi import (
    DEFAULT_MARGIN_PX,
    Window,
    area_fraction,
    crop_window,
    merge_ranged_windows,
    merge_windows,
    shifted_bounds,
)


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


# ---------------------------------------------------------------- shifted crops


def test_crop_window_shifted_hand_values():
    # Shifted: the left extension is N + m = 64 + 32 only, not d0 + N + m; no right
    # extension for d0 < 0 is needed either (minDisparity 0 in the crop).
    w = crop_window((300, 200, 100, 60), image_size_wh=(640, 480), min_disparity=16,
                    num_disparities=64, margin_px=32, shifted=True)
    assert w == Window(300 - 64 - 32, 200 - 32, 400 + 32, 260 + 32)
    # d0 < 0 is not shifted (shift max(d0, 0)): the unshifted window, left by d0 + N = 24,
    # right by -d0 = 8 (issue 16: a shift by d0 < 0 hid right columns at the left border).
    w = crop_window((100, 50, 20, 20), image_size_wh=(640, 480), min_disparity=-8,
                    num_disparities=32, margin_px=0, shifted=True)
    assert w == Window(76, 50, 128, 70)


def test_crop_window_shifted_clips_to_existing_right_crop():
    # d0 = 200: left columns < 200 have no right partner; the box reaches 150 + 100 = 250.
    w = crop_window((150, 0, 100, 10), image_size_wh=(640, 480), min_disparity=200,
                    num_disparities=32, margin_px=8, shifted=True)
    assert w == Window(200, 0, 258, 18)
    # d0 = -20 (not shifted): left by max(d0 + N, 0) + m = 8, right by -d0 + m, clipped at 640.
    w = crop_window((600, 0, 40, 10), image_size_wh=(640, 480), min_disparity=-20,
                    num_disparities=16, margin_px=8, shifted=True)
    assert w == Window(592, 0, 640, 18)
    with pytest.raises(InputError, match="no right pixel"):
        crop_window((10, 0, 50, 10), image_size_wh=(640, 480), min_disparity=100,
                    num_disparities=16, margin_px=0, shifted=True)


def test_shifted_bounds_hand_values():
    assert shifted_bounds(-40, 700, min_disparity=14, image_width=640) == (14, 640)
    assert shifted_bounds(5, 700, min_disparity=-10, image_width=640) == (5, 630)
    assert shifted_bounds(0, 10, min_disparity=20, image_width=640) == (20, 10)  # empty


def test_merge_ranged_windows_union_range_and_start():
    # Window a evaluates from x0 + N = 100 + 32 = 132, b from 150 + 16 = 166. The union range
    # [10, 70) has 60 -> 64 disparities, so the merged window starts at 132 - 64 = 68.
    a, b = Window(100, 0, 200, 50), Window(150, 20, 260, 80)
    merged = merge_ranged_windows([a, b], [(10, 32), (50, 16)], image_size_wh=(640, 480))
    assert merged == ((Window(68, 0, 260, 80), (10, 64)),)
    far = Window(400, 300, 450, 350)
    merged = merge_ranged_windows([far, a], [(20, 16), (10, 32)], image_size_wh=(640, 480))
    assert merged == ((a, (10, 32)), (far, (20, 16)))
    # A window entirely left of its min_disparity is dropped (nothing can be matched).
    assert merge_ranged_windows([Window(0, 0, 10, 10)], [(16, 16)],
                                image_size_wh=(640, 480)) == ()


@pytest.mark.parametrize(
    "windows, ranges, match",
    [
        ([Window(0, 0, 5, 5)], [], "one range per window"),
        ([(0, 0, 5, 5)], [(0, 16)], "expected Window"),
        ([Window(0, 0, 5, 5)], [(0, 24)], "multiple of 16"),
        ([Window(0, 0, 5, 5)], [(0.5, 16)], "integers"),
        ([Window(0, 0, 5, 5)], [16], "min_disparity, num_disparities"),
    ],
)
def test_merge_ranged_windows_errors(windows, ranges, match):
    with pytest.raises(InputError, match=match):
        merge_ranged_windows(windows, ranges, image_size_wh=(640, 480))
