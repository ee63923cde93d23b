"""Tests of uwrange.bench.metrics against values computed by hand on tiny arrays.

Tolerances: the expected values are written as the arithmetic done by hand (so they are exact
up to float64 rounding); ``rel=1e-12`` allows only rounding differences in sums of a handful
of terms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from uwrange.bench.metrics import (
    bad_pixel_fraction,
    depth_metrics,
    disparity_metrics,
    valid_pixels,
)
from uwrange.errors import InputError

NAN = float("nan")
INF = float("inf")
REL = 1e-12  # only float64 rounding of a few-term sum separates us from the hand value


@pytest.fixture
def disparity_pair():
    """Truth and estimate, 2 x 4 pixels.

    Row 0 is valid everywhere: errors +1.5 (truth 10), -4 (truth 20), +4 (truth 100),
    +2.5 (truth 40). Row 1: truth 0 (unknown), truth NaN (unknown), estimate NaN (hole),
    estimate inf (hole). So 6 truth pixels, 4 valid.
    """
    truth = np.array([[10.0, 20.0, 100.0, 40.0], [0.0, NAN, 50.0, 30.0]])
    estimate = np.array([[11.5, 16.0, 104.0, 42.5], [5.0, 3.0, NAN, INF]], dtype=np.float32)
    return estimate, truth


def test_disparity_metrics_hand_computed(disparity_pair):
    estimate, truth = disparity_pair
    m = disparity_metrics(estimate, truth)
    assert m.n_valid == 4
    assert m.n_truth == 6
    assert m.density == pytest.approx(4 / 6, rel=REL)
    # |e| = 1.5, 4, 4, 2.5
    assert m.epe_px == pytest.approx((1.5 + 4 + 4 + 2.5) / 4, rel=REL)
    assert m.median_abs_error_px == pytest.approx((2.5 + 4) / 2, rel=REL)
    assert m.rmse_px == pytest.approx(math.sqrt((1.5**2 + 16 + 16 + 2.5**2) / 4), rel=REL)
    # D1: |e| > 3 AND |e| > 5 % of truth. -4 at 20 (5 % = 1): bad. +4 at 100 (5 % = 5): not bad.
    assert m.d1_all == pytest.approx(1 / 4, rel=REL)
    assert m.bad_1px == pytest.approx(4 / 4, rel=REL)  # 1.5, 2.5, 4, 4 all > 1
    assert m.bad_2px == pytest.approx(3 / 4, rel=REL)  # 2.5, 4, 4
    assert m.bad_3px == pytest.approx(2 / 4, rel=REL)  # 4, 4
    d = m.as_dict()
    assert d["d1_all"] == m.d1_all and d["n_valid"] == 4


def test_disparity_metrics_inside_mask(disparity_pair):
    estimate, truth = disparity_pair
    mask = np.array([[1, 0, 1, 1], [1, 0, 1, 1]], dtype=np.uint8)  # drop column 1
    m = disparity_metrics(estimate, truth, mask=mask)
    # valid: (0,0) 1.5, (0,2) 4 at truth 100, (0,3) 2.5; truth pixels: (0,0),(0,2),(0,3),(1,2),(1,3)
    assert (m.n_valid, m.n_truth) == (3, 5)
    assert m.density == pytest.approx(3 / 5, rel=REL)
    assert m.epe_px == pytest.approx((1.5 + 4 + 2.5) / 3, rel=REL)
    assert m.d1_all == 0.0  # the only |e| > 3 is 4 at truth 100, below 5 % of it
    assert m.bad_3px == pytest.approx(1 / 3, rel=REL)


def test_bad_pixel_fraction_any_threshold(disparity_pair):
    estimate, truth = disparity_pair
    assert bad_pixel_fraction(estimate, truth, 0.5) == pytest.approx(4 / 4, rel=REL)
    assert bad_pixel_fraction(estimate, truth, 2.5) == pytest.approx(2 / 4, rel=REL)  # strict >
    assert bad_pixel_fraction(estimate, truth, 4.0) == 0.0
    assert math.isnan(bad_pixel_fraction(estimate, truth, 1.0, mask=np.zeros((2, 4), bool)))


def test_disparity_metrics_no_valid_pixel_is_nan_not_error():
    truth = np.array([[5.0, 6.0]])
    estimate = np.array([[NAN, NAN]])
    m = disparity_metrics(estimate, truth)
    assert m.n_valid == 0 and m.n_truth == 2 and m.density == 0.0
    assert math.isnan(m.epe_px) and math.isnan(m.d1_all)


def test_perfect_estimate_scores_zero():
    rng = np.random.default_rng(0)
    truth = rng.uniform(1, 60, size=(8, 9))
    m = disparity_metrics(truth.copy(), truth)
    assert (m.epe_px, m.d1_all, m.bad_1px, m.n_valid) == (0.0, 0.0, 0.0, 72)


@pytest.fixture
def depth_pair():
    """Row 0 valid: truth 1, 2, 4 m, estimate 1.1, 1.8, 4 m.

    Row 1 invalid: estimate 0 (not positive), estimate -1 (not positive), truth NaN.
    """
    truth = np.array([[1.0, 2.0, 4.0], [3.0, 3.0, NAN]])
    estimate = np.array([[1.1, 1.8, 4.0], [0.0, -1.0, 2.0]])
    return estimate, truth


def test_depth_metrics_hand_computed(depth_pair):
    estimate, truth = depth_pair
    m = depth_metrics(estimate, truth)
    assert (m.n_valid, m.n_truth) == (3, 5)
    # errors +0.1, -0.2, 0 m
    assert m.mae_m == pytest.approx((0.1 + 0.2 + 0.0) / 3, rel=1e-9)  # 1.1 - 1 is not exact
    assert m.rmse_m == pytest.approx(math.sqrt((0.01 + 0.04) / 3), rel=1e-9)
    # inverse depth, 1/km: 1000/1.1 - 1000 = -90.909..., 1000/1.8 - 500 = +55.555..., 0
    inv = [1000 / 1.1 - 1000, 1000 / 1.8 - 500, 0.0]
    assert m.imae_per_km == pytest.approx((90.9090909090909 + 55.5555555555556) / 3, rel=1e-9)
    assert m.irmse_per_km == pytest.approx(math.sqrt(sum(v * v for v in inv) / 3), rel=REL)
    # SILog: g = ln 1.1 = 0.0953102, ln 0.9 = -0.1053605, 0
    #   mean g = -0.0033501, mean g^2 = 0.0067283, var = 0.0067171, 100 sqrt(var) = 8.19577
    g = [math.log(1.1), math.log(0.9), 0.0]
    var = sum(v * v for v in g) / 3 - (sum(g) / 3) ** 2
    assert m.silog == pytest.approx(100 * math.sqrt(var), rel=1e-9)
    assert m.silog == pytest.approx(8.19577, abs=5e-5)  # the 6-digit hand value above
    assert m.abs_rel == pytest.approx((0.1 / 1 + 0.2 / 2 + 0) / 3, rel=1e-9)


def test_silog_is_scale_invariant_and_mae_is_not():
    truth = np.array([[1.0, 2.0], [3.0, 5.0]])
    m = depth_metrics(2.0 * truth, truth)
    assert m.silog == pytest.approx(0.0, abs=1e-6)  # sqrt of a cancellation residue ~1e-17
    assert m.mae_m == pytest.approx((1 + 2 + 3 + 5) / 4, rel=REL)
    assert m.abs_rel == pytest.approx(1.0, rel=REL)


def test_depth_metrics_inside_mask(depth_pair):
    estimate, truth = depth_pair
    mask = np.array([[True, False, True], [True, True, True]])
    m = depth_metrics(estimate, truth, mask=mask)
    assert m.n_valid == 2
    assert m.mae_m == pytest.approx(0.1 / 2, rel=1e-9)


def test_valid_pixels_map(depth_pair):
    estimate, truth = depth_pair
    expected = np.array([[True, True, True], [True, True, False]])
    np.testing.assert_array_equal(valid_pixels(estimate, truth), expected)
    expected[1, :] = False
    np.testing.assert_array_equal(valid_pixels(estimate, truth, positive_estimate=True), expected)


@pytest.mark.parametrize(
    "estimate, truth, kwargs, match",
    [
        (np.zeros((2, 3)), np.zeros((3, 2)), {}, "estimate of the truth's shape"),
        (np.zeros((2, 3, 1)), np.zeros((2, 3)), {}, r"\(H, W\) array, got shape \(2, 3, 1\)"),
        (np.zeros((2, 3)), np.zeros((2, 3)), {"mask": np.ones((3, 3))}, "mask of the truth's"),
        (np.array([["a", "b"]]), np.zeros((1, 2)), {}, "real numeric dtype"),
    ],
)
def test_bad_input_raises(estimate, truth, kwargs, match):
    for fn in (disparity_metrics, depth_metrics):
        with pytest.raises(InputError, match=match):
            fn(estimate, truth, **kwargs)


def test_bad_threshold_raises(disparity_pair):
    estimate, truth = disparity_pair
    with pytest.raises(InputError, match="threshold_px >= 0, got -1"):
        bad_pixel_fraction(estimate, truth, -1)
