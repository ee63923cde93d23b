"""Calibration covariance propagated to depth (calib/propagation.py): known answers.

The rig is the renderer's (calib_data/water/truth.json); its board corners are projected
exactly and perturbed with known noise, so the spread of a fixed match's depth over many
calibrations is the answer the propagated sigma must give.
"""

import dataclasses

import numpy as np
import pytest
from conftest import exact_views
from test_refractive import BOARD, _truth

from uwrange.calib.propagation import (
    calibration_depth_sigma_m,
    raw_depth_m,
    raw_depth_sigma_m,
    raw_pixels_of_rectified,
)
from uwrange.calib.refractive import calibrate_refractive
from uwrange.calib.uncertainty import calibration_budget_m, error_model_for
from uwrange.errors import InputError
from uwrange.stereo.triangulate import RaytraceTriangulator
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration


def _calibration(noise_px, seed):
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    return calibrate_refractive(exact_views(BOARD, truth, noise_px, seed=seed), air=air,
                                glass_thickness_m=0.008, accept_loose_port=True).calibration


def _match_at(calib, z_m, u=640.0, v=480.0):
    """The rectified disparity at (u, v) whose ray-traced depth is z_m (bisection)."""
    tri = RaytraceTriangulator(calib)
    lo, hi = 5.0, 500.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        z = tri.points(np.array([u]), np.array([v]), np.array([mid]))[0, 2]
        lo, hi = (mid, hi) if z > z_m else (lo, mid)
    return u, v, 0.5 * (lo + hi)


def test_raw_pixels_of_a_rectified_match_trace_to_the_same_depth():
    """Two independent routes: the rectified rays of the triangulator, and the raw pixels
    through lens and port (cv2 undistortion, trace_to_water): the same depth to 1e-9 m."""
    c = _calibration(0.1, 1)
    for z_m, (u, v) in ((0.4, (300.0, 200.0)), (1.0, (640.0, 480.0)), (2.5, (1100.0, 800.0))):
        u, v, d = _match_at(c, z_m, u, v)
        raw_l, raw_r = raw_pixels_of_rectified(c, u, v, d)
        assert abs(raw_depth_m(c, raw_l, raw_r) - z_m) < 1e-9


def test_propagated_sigma_matches_the_spread_over_repeated_calibrations():
    """0.3 px of corner noise, 8 seeded calibrations: the depth of one fixed raw match at
    1 m spreads by 0.85 mm (measured; 12 seeds gave 0.85 mm too), and the propagated sigma
    of each calibration is 1.0-1.1 mm. With 8 samples the sample std is itself uncertain by
    about 25 %, so the test asks for agreement within a factor 1.6."""
    first = _calibration(0.3, 0)
    raw_l, raw_r = raw_pixels_of_rectified(first, *_match_at(first, 1.0))
    depths, sigmas = [], []
    for seed in range(8):
        c = first if seed == 0 else _calibration(0.3, seed)
        depths.append(raw_depth_m(c, raw_l, raw_r))
        sigmas.append(raw_depth_sigma_m(c, raw_l, raw_r))
    spread, predicted = float(np.std(depths, ddof=1)), float(np.median(sigmas))
    assert 1e-4 < spread < 3e-3
    assert 1 / 1.6 < predicted / spread < 1.6, (predicted, spread)
    # And it scales with the corner noise: ten times less noise, ten times less sigma.
    quiet = _calibration(0.03, 0)
    ratio = raw_depth_sigma_m(quiet, raw_l, raw_r) / sigmas[0]
    assert 0.07 < ratio < 0.14


def test_error_model_routes_refractive_calibrations_to_the_covariance():
    c = _calibration(0.1, 2)
    e = error_model_for(c, subpixel=True)
    assert e.propagate_from is c and e.scale_rel == 0.0 and e.disparity_bias_px == 0.05
    u, v, d = _match_at(c, 1.0)
    assert e.calibration_sigma_m(u, v, d) == calibration_depth_sigma_m(c, u, v, d) > 0
    # The printed budget includes it: more at 3 m than at 0.5 m, and at least the sigma.
    budget = calibration_budget_m(c)
    assert budget[0] < budget[-1] and budget[1] > 1.96 * calibration_depth_sigma_m(c, u, v, d)
    # Without a covariance (a file from elsewhere) the rules of thumb stay.
    plain = dataclasses.replace(c, parameter_names=(), parameter_covariance=np.zeros((0, 0)))
    assert error_model_for(plain).propagate_from is None
    assert error_model_for(plain).calibration_sigma_m(u, v, d) == 0.0


def test_propagation_refuses_calibrations_without_a_covariance_or_with_unknown_parameters():
    c = _calibration(0.1, 3)
    plain = dataclasses.replace(c, parameter_names=(), parameter_covariance=np.zeros((0, 0)))
    with pytest.raises(InputError, match="raytrace calibration with its parameter covariance"):
        calibration_depth_sigma_m(plain, 640.0, 480.0, 100.0)
    renamed = dataclasses.replace(c, parameter_names=("focus",) + c.parameter_names[1:])
    with pytest.raises(InputError, match="unknown focus"):
        calibration_depth_sigma_m(renamed, 640.0, 480.0, 100.0)


def test_fixed_air_lenses_with_a_covariance_widen_the_depth_sigma_less_than_alone():
    """An air file with a lens covariance (0.5 px on f and c, as calib_data/air's): the
    refractive file names the lenses too, keeps their block, and the depth sigma of a 1 m
    match grows, but by less than the lens error alone would move it, because the port's
    distance absorbs part of a focal error (two_stage_covariance)."""
    from uwrange.calib.covariance import LENS_PARAMETER_NAMES

    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    lens_var = np.array([0.25, 0.25, 0.25, 0.25, 1e-6, 1e-6, 1e-8, 1e-8, 1e-6] * 2)
    air_cov = dataclasses.replace(air, parameter_names=LENS_PARAMETER_NAMES,
                                  parameter_covariance=np.diag(lens_var))
    views = exact_views(BOARD, truth, 0.1, seed=5)
    plain_result = calibrate_refractive(views, air=air, glass_thickness_m=0.008,
                                        accept_loose_port=True)
    carried_result = calibrate_refractive(views, air=air_cov, glass_thickness_m=0.008,
                                          accept_loose_port=True)
    plain, carried = plain_result.calibration, carried_result.calibration
    assert carried.parameter_names == plain.parameter_names + LENS_PARAMETER_NAMES
    # The summary states the sd the file carries: the held lenses' error included.
    for name in ("d_left", "d_right", "n_w"):
        i = carried.parameter_names.index(name)
        sd = carried_result.estimates[name][1]
        assert sd == pytest.approx(np.sqrt(carried.parameter_covariance[i, i]), rel=1e-9)
        assert sd > plain_result.estimates[name][1]
        assert plain_result.estimates[name][1] == pytest.approx(
            np.sqrt(plain.parameter_covariance[i, i]), rel=1e-9)
    k = len(plain.parameter_names)
    np.testing.assert_allclose(carried.parameter_covariance[k:, k:], np.diag(lens_var))
    raw_l, raw_r = raw_pixels_of_rectified(plain, *_match_at(plain, 1.0))
    s_plain = raw_depth_sigma_m(plain, raw_l, raw_r)
    s_carried = raw_depth_sigma_m(carried, raw_l, raw_r)
    # The lenses alone, the adjustment held where it is (no compensation).
    block = np.zeros_like(carried.parameter_covariance)
    block[:k, :k] = plain.parameter_covariance
    block[k:, k:] = np.diag(lens_var)
    s_block = raw_depth_sigma_m(dataclasses.replace(carried, parameter_covariance=block),
                                raw_l, raw_r)
    assert s_plain < s_carried < s_block


def test_the_batched_jacobian_is_each_parameter_s_own_central_difference():
    """Every parameter set traced at once (calib/propagation._points_of_sets) gives, for each
    parameter, the central difference of the one-set trace (_points) within 1e-9 m per
    unit; a set with a negative port distance has no rays: _points refuses it."""
    from uwrange.calib.propagation import _STEP_SIGMAS, _points, _values, raw_points_jacobian

    c = _calibration(0.1, 4)
    u, v, d = _match_at(c, 1.2, 500.0, 400.0)
    raw_l, raw_r = raw_pixels_of_rectified(c, u, v, d)
    raw_l, raw_r = np.array([raw_l, raw_l + 40.0]), np.array([raw_r, raw_r + 35.0])
    jac = raw_points_jacobian(c, raw_l, raw_r)
    base, std = _values(c), np.sqrt(np.diag(c.parameter_covariance))
    for i, name in enumerate(c.parameter_names):
        h = _STEP_SIGMAS * std[i]
        plus, minus = dict(base), dict(base)
        plus[name] += h
        minus[name] -= h
        expected = (_points(plus, c, raw_l, raw_r) - _points(minus, c, raw_l, raw_r)) / (2 * h)
        np.testing.assert_allclose(jac[:, :, i], expected, atol=1e-9, err_msg=name)
    with pytest.raises(InputError, match="expected rays through both ports"):
        _points({**base, "d_left": -0.001}, c, raw_l, raw_r)
