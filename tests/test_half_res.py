"""Near targets matched at half resolution when their disparities are re-fitted anyway.

``stereo/window_groups.py``: a window group whose range starts at 128 px or more is matched on
the halved pair and re-fitted at full resolution (``matcher.subpixel``, on by default for a
calibration with its ports); the median must be that of the full-resolution match.
"""

import pytest

from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.io.images import read_image
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource
from uwrange.stereo.roi import Window
from uwrange.stereo.window_groups import half_fits, half_ranges, rows_per_group

from conftest import CALIB_DATA, require


def test_half_fits_only_where_the_half_crop_can_reach_left_by_its_wider_range():
    # Range (d0, n) = (160, 64): at half size (78, 48), 16 more columns than n / 2 = 32, which
    # SGBM leaves unmatched at the crop's left: the crop must reach 16 further left, and its
    # right crop then starts at x0 / 2 - 16 - 78.
    assert half_ranges([(160, 64)]) == [(78, 48)]
    assert half_fits([Window(300, 0, 600, 960)], [(160, 64)])        # 150 - 16 - 78 = 56
    assert not half_fits([Window(160, 0, 600, 960)], [(160, 64)])    # 80 - 16 - 78 < 0
    # A group is matched at half size only when every window of it fits.
    assert not half_fits([Window(300, 0, 600, 960), Window(160, 0, 400, 960)],
                              [(160, 64), (160, 64)])


def test_near_target_matched_at_half_resolution_keeps_the_full_resolution_median():
    """water_0.30 (disparities about 240 px) with the renderer's calibration (ports known, so
    the re-fit is on): the half-resolution path is taken, and the median depth is that of the
    full-resolution match within 0.05 % (measured +0.03 % with calibration (a) of
    docs/benchmarks.md, where matching dropped from 86 to 43 ms)."""
    d = require(CALIB_DATA / "scenes" / "water_0.30")
    p = Pipeline(truth_calibration(rig_from_truth(read_truth(d))), RunConfig())
    assert p.subpixel
    left, right = read_image(d / "left.jpg"), read_image(d / "right.jpg")
    request = MeasureRequest(source=TargetSource("mask", mask_path=d / "target_mask.png"))
    half_res = p.measure_pair(left, right, request)
    assert half_res.half_resolution_groups == 1, "the near target was not matched at half resolution"
    p.half_resolution_from_px = None  # every group at full resolution
    full_res = p.measure_pair(left, right, request)
    assert full_res.half_resolution_groups == 0
    half, full = half_res.targets[0], full_res.targets[0]
    assert abs(half.depth_m / full.depth_m - 1) < 5e-4
    assert half.valid_fraction == pytest.approx(full.valid_fraction, abs=0.01)


def test_rows_averaged_keep_the_truth():
    """water_0.30 (disparities from about 226 px) with the renderer's calibration without its
    port (Z = f B / d: no re-fit, so no half-resolution match): the group is matched with its
    rows averaged in fours, and the median depth stays within 0.05 % of the every-row match
    and within 0.25 % of the truth (measured with the bench's in-water calibration, truth
    mask: 0.090 -> 0.044 % off the truth, full-frame matching 0.049 %; docs/matching.md
    "Fewer rows")."""
    from dataclasses import replace

    from uwrange.synth.truth import truth_water_calibration

    d = require(CALIB_DATA / "scenes" / "water_0.30")
    truth = read_truth(d)
    calib = replace(truth_water_calibration(rig_from_truth(truth)), port_distance_m=None)
    p = Pipeline(calib, RunConfig())
    assert not p.subpixel and p.row_group_px == 48
    left, right = read_image(d / "left.jpg"), read_image(d / "right.jpg")
    request = MeasureRequest(source=TargetSource("mask", mask_path=d / "target_mask.png"))
    averaged = p.measure_pair(left, right, request)
    assert averaged.averaged_rows_groups == 1 and averaged.half_resolution_groups == 0
    assert rows_per_group(min(d0 for d0, _ in averaged.window_ranges)) == 4
    p.row_group_px = None
    every_row = p.measure_pair(left, right, request)
    assert every_row.averaged_rows_groups == 0
    fewer, every = averaged.targets[0].depth_m, every_row.targets[0].depth_m
    assert abs(fewer / every - 1) < 5e-4
    assert abs(fewer / truth["target"]["median_depth_m"] - 1) < 2.5e-3
    assert averaged.targets[0].valid_fraction == pytest.approx(every_row.targets[0].valid_fraction,
                                                               abs=0.02)


def test_rows_per_group_grows_with_the_disparity_up_to_its_cap():
    # One row more per 48 px of range start: every row below 96 px, pairs from 96, threes
    # from 144, at most four (from 192 px on).
    assert [rows_per_group(d) for d in (0, 95, 96, 143, 144, 191, 192, 400)] == [1, 1, 2, 2, 3,
                                                                                 3, 4, 4]
    assert rows_per_group(250, None) == 1
    assert rows_per_group(250, 24, max_rows=8) == 8


@pytest.mark.parametrize("rows", [2, 3, 4])
def test_averaged_rows_match_fills_only_its_windows_and_every_row_of_a_group(rows):
    """A shifted texture: every window pixel gets the true shift, every row of a group alike,
    and nothing outside the windows."""
    import numpy as np

    from uwrange.stereo.matching import MatcherConfig
    from uwrange.stereo.window_groups import match_at_averaged_rows

    rng = np.random.default_rng(3)
    right = (rng.random((121, 240)) * 255).astype(np.uint8)
    right = cv2_blur(right)
    left = np.roll(right, 20, axis=1)   # disparity 20 px everywhere
    win = Window(100, 31, 200, 91)      # a top row off the groups' grid: the first group
    m = match_at_averaged_rows(left, right, MatcherConfig(block_size=5, min_disparity=0,
                                                          num_disparities=16),
                               [win], [(8, 32)], rows=rows)
    inside = m.disparity_px[win.slices]
    assert np.isnan(m.disparity_px[:31]).all() and np.isnan(m.disparity_px[91:]).all()
    assert np.isnan(m.disparity_px[:, :100]).all() and np.isnan(m.disparity_px[:, 200:]).all()
    core = inside[2 * rows:-2 * rows, 48:-4]   # past the crop's unmatched left N columns
    assert np.nanmedian(np.abs(core - 20)) < 0.1 and np.isfinite(core).mean() > 0.9
    # Rows y and y + 1 of one group (groups start at a multiple of ``rows``) are equal.
    first = -(-31 // rows) * rows
    for y in range(first, 90 - rows, rows):
        for j in range(1, rows):
            assert np.array_equal(m.disparity_px[y], m.disparity_px[y + j], equal_nan=True)


def cv2_blur(img):
    import cv2

    return cv2.GaussianBlur(img, (5, 5), 1.0)


@pytest.mark.parametrize("rows", [2, 3, 4])
def test_averaged_rows_reach_the_image_bottom(rows):
    """A window that ends at the bottom of an image whose height is not a multiple of the
    group (121 rows): the last, short group is matched too, so the last row gets the shift;
    a one-row window on the last row is matched without an error (SGBM finds nothing in so
    few rows at any resolution) and nothing outside it is written."""
    import numpy as np

    from uwrange.stereo.matching import MatcherConfig
    from uwrange.stereo.window_groups import match_at_averaged_rows

    rng = np.random.default_rng(5)
    right = cv2_blur((rng.random((121, 240)) * 255).astype(np.uint8))
    left = np.roll(right, 20, axis=1)
    config = MatcherConfig(block_size=5, min_disparity=0, num_disparities=16)
    m = match_at_averaged_rows(left, right, config, [Window(100, 81, 200, 121)], [(8, 32)],
                               rows=rows)
    last = m.disparity_px[120, 148:196]
    assert np.isfinite(last).mean() > 0.9 and np.nanmedian(np.abs(last - 20)) < 0.25
    one = match_at_averaged_rows(left, right, config, [Window(100, 120, 200, 121)], [(8, 32)],
                                 rows=rows)
    assert one.disparity_px.shape == (121, 240) and np.isnan(one.disparity_px[:120]).all()


@pytest.mark.slow
@pytest.mark.parametrize("distance_m, aim, seed", [(0.95, "0.5,0.4", 51), (1.3, "0.4,0.5", 63)])
def test_a_turbid_target_at_about_a_metre_keeps_every_row(tmp_path, distance_m, aim, seed):
    """Turbid water, 0.95 and 1.3 m (ranges from about 68 and 52 px), the renderer's
    calibration without its port: every row is matched there, and the windowed path stays
    within the accuracy rule's 0.05 points of full-frame matching. With pairs from 48 px (the
    rule until the ninth round) these two scenes read +0.075 and +0.116 points against the
    full frame (docs/matching.md, "Fewer rows"); with every row -0.002 and +0.027."""
    from dataclasses import replace

    from click.testing import CliRunner

    from uwrange.bench.speed_accuracy import accuracy_of
    from uwrange.cli import main
    from uwrange.synth.truth import truth_water_calibration

    d = tmp_path / "scene"
    r = CliRunner().invoke(main, ["synth", "scene", str(d), "--distance", str(distance_m),
                                  "--water", "turbid", "--aim", aim, "--seed", str(seed)])
    assert r.exit_code == 0, r.output
    truth = read_truth(d)
    calib = replace(truth_water_calibration(rig_from_truth(truth)), port_distance_m=None)
    p = Pipeline(calib, RunConfig())
    left, right = read_image(d / "left.jpg"), read_image(d / "right.jpg")
    request = MeasureRequest(source=TargetSource("mask", mask_path=d / "target_mask.png"))
    rule = accuracy_of(p, left, right, d)
    assert rule["difference_points"] <= 0.05, rule
    res = p.measure_pair(left, right, request)
    assert min(d0 for d0, _ in res.window_ranges) < 96 and res.averaged_rows_groups == 0
