"""A target's range that the coarse pass set too narrow is widened after matching.

Ground truth: a rendered water scene (pipe at 0.7 m, 480 x 360) measured on its truth mask.
The coarse pass's range is replaced by one that stops inside the target's disparities (as a
coarse pass that missed part of the target would): the target must be matched again with the
range widened, and read the depth of the normal range; a range that holds it is not matched
again.
"""

import numpy as np
import pytest

import uwrange.pipeline.run as run_module
from uwrange.io.images import read_image
from uwrange.pipeline.carry import EDGE_SHARE, edge_share
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import RANGE_WIDEN_PX, Pipeline

from conftest import water_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return water_scene(tmp_path_factory.mktemp("widen"), size=(480, 360))


@pytest.fixture(scope="module")
def setup(scene):
    p = Pipeline(scene["calib"], RunConfig(min_distance_m=0.4, max_distance_m=3.0))
    request = MeasureRequest(source=TargetSource("mask", mask_path=scene["mask"]))
    pair = read_image(scene["left"]), read_image(scene["right"])
    return p, request, pair


def test_a_range_that_holds_the_target_is_matched_once(setup):
    p, request, pair = setup
    got = p.measure_pair(*pair, request)
    assert len(got.windows) == 1  # no second window: nothing was at the range's ends
    d = got.disparity_px[got.target_masks[0]]
    assert edge_share(d, got.window_ranges[0]) <= EDGE_SHARE


def test_a_range_too_narrow_is_widened_and_reads_the_right_depth(scene, setup, monkeypatch):
    p, request, pair = setup
    normal = p.measure_pair(*pair, request)
    d = normal.disparity_px[normal.target_masks[0]]
    low, high = np.nanpercentile(d, [2, 98])
    # A range of 16 px that ends at the target's median disparity: half of it is cut off.
    first = int(np.floor(np.nanmedian(d))) - 15
    monkeypatch.setattr(run_module, "estimate_disparity_range_reduced",
                        lambda *a, **k: (first, 16))
    got = p.measure_pair(*pair, request)
    assert len(got.windows) == 2  # the narrow window and the widened one
    assert got.window_ranges[0] == (first, 16)
    wide_first, wide_count = got.window_ranges[1]
    assert wide_first <= first - RANGE_WIDEN_PX + 1 and wide_count >= 16 + 2 * RANGE_WIDEN_PX
    assert wide_first <= low and wide_first + wide_count - 1 >= high  # it now holds them
    # The widened match reads what the normal one does (the same SGBM over a wider range:
    # a few values move by a 1/16 px step), and the truth within the scene's 1 %.
    assert got.targets[0].depth_m == pytest.approx(normal.targets[0].depth_m, rel=5e-4)
    assert abs(got.targets[0].depth_m - scene["truth_m"]) / scene["truth_m"] < 0.01


def test_a_target_at_the_working_ranges_end_is_left_as_it_is(scene, monkeypatch):
    # The working range ends at 0.7 m, in the pipe's depths: its disparities reach the end,
    # and a range of the whole working range cannot be widened: no second match.
    p = Pipeline(scene["calib"], RunConfig(min_distance_m=0.4, max_distance_m=0.7))
    request = MeasureRequest(source=TargetSource("mask", mask_path=scene["mask"]))
    whole = (p.matcher.min_disparity, p.matcher.num_disparities)
    monkeypatch.setattr(run_module, "estimate_disparity_range_reduced", lambda *a, **k: whole)
    got = p.measure_pair(read_image(scene["left"]), read_image(scene["right"]), request)
    assert edge_share(got.disparity_px[got.target_masks[0]], whole) > EDGE_SHARE
    assert len(got.windows) == 1 and got.window_ranges[0] == whole
