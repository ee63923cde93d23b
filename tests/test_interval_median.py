"""interval_median: the median of quantised values, and measure_target's depth with SGBM's step."""

import numpy as np
import pytest

from uwrange.calib.rectification import RectifiedGeometry
from uwrange.stereo.ranging import interval_median, measure_target


def _const(h):
    return lambda x: np.full(np.shape(x), h)


def test_hand_values():
    # one level: the uniform around it is symmetric, the median is the level
    assert interval_median(np.full(101, 2.0), _const(0.5)) == pytest.approx(2.0, abs=1e-6)
    # 60 % at 0 and 40 % at 1, half-width 0.5: 0.6 (m + 0.5) = 0.5 -> m = 1/3
    x = np.r_[np.zeros(60), np.ones(40)]
    assert np.median(x) == 0.0
    assert interval_median(x, _const(0.5)) == pytest.approx(1 / 3, abs=1e-6)
    # zero width: the ordinary median
    assert interval_median(x, _const(0.0)) == 0.0


def _brute_force(x, h):
    """The mixture median over every value, by dense bisection (the reference)."""
    lo, hi = float(np.min(x - h)), float(np.max(x + h))
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if np.sum(np.clip((mid - (x - h)) / (2 * h), 0, 1)) < 0.5 * x.size:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_depth_like_half_widths_match_the_reference_over_every_value():
    # depths quantised in disparity: h grows with Z^2, as for SGBM's step
    rng = np.random.default_rng(3)
    fb = 80.0
    for _ in range(20):
        d = np.round(rng.normal(rng.uniform(20, 60), rng.uniform(0.05, 3), 3000) * 16) / 16
        z = fb / d

        def half(zs):
            return (1 / 32) * np.asarray(zs) ** 2 / fb

        assert interval_median(z, half) == pytest.approx(_brute_force(z, half(z)), abs=1e-9)


def test_closer_to_the_continuous_median_than_the_plain_one():
    rng = np.random.default_rng(0)
    plain, interval = [], []
    for _ in range(200):
        true = rng.normal(rng.uniform(0, 1), 0.7, 4000)
        q = np.round(true * 16) / 16  # SGBM's 1/16 steps
        target = np.median(true)
        plain.append(abs(np.median(q) - target))
        interval.append(abs(interval_median(q, _const(1 / 32)) - target))
    # plain: up to half a step off (mean ~ 1/64); interval: only the sampling noise
    assert np.mean(interval) < 0.35 * np.mean(plain)


def test_measure_target_depth_moves_continuously_with_the_step():
    g = RectifiedGeometry(focal_px=800.0, cx=40.0, cy=30.0, baseline_m=0.1)
    disp = np.full((60, 80), 40.0, np.float32)
    disp[:, 44:] = 40.0 + 1 / 16  # 45 % of the target one step further
    mask = np.zeros_like(disp, bool)
    mask[10:50, 20:60] = True
    plain = measure_target(disp, mask, g, disparity_noise_px=0.1)
    stepped = measure_target(disp, mask, g, disparity_noise_px=0.1, disparity_step_px=1 / 16)
    assert plain.depth_m == pytest.approx(800 * 0.1 / 40.0, rel=1e-6)  # on the level
    # 40 % (16 of 40 columns) one step nearer: their intervals lie wholly below the far
    # level's, h = (1/32) Z^2 / (f B); 0.4 + 0.6 (m - (z0 - h0)) / (2 h0) = 0.5
    z0, z1 = 2.0, 80.0 / (40 + 1 / 16)
    h0 = (1 / 32) * z0 ** 2 / 80.0
    assert z1 < stepped.depth_m < z0
    assert stepped.depth_m == pytest.approx(z0 - h0 + (0.1 / 0.6) * 2 * h0, abs=1e-7)
