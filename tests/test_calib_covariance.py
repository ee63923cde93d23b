"""A Zhang calibration's parameter covariance (calib/covariance.py): stored in the file,
propagated to lengths (calib/propagation.py, points/precision.py), and a fixed lens's
covariance carried into a refractive file. Known answers: a synthetic rig whose corners are
exact projections plus seeded noise (tests/test_report.py's), so the spread of a length over
repeated calibrations is what the propagated sigma must give."""

import dataclasses

import cv2
import numpy as np
import pytest
from test_report import D_TRUE, K_TRUE, R_TRUE, T_TRUE, synthetic_views

from uwrange.calib.covariance import (
    LENS_PARAMETER_NAMES,
    STEREO_PARAMETER_NAMES,
    fixed_lens_covariance,
    two_stage_covariance,
)
from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.propagation import raw_points_jacobian
from uwrange.calib.report import stereo_parameter_std
from uwrange.calib.zhang import calibrate_views
from uwrange.points.precision import has_covariance
from uwrange.points.triangulate import PointTriangulator

#: Two scene points 0.45 m apart at about 0.5 m (left camera frame, m).
ENDS_M = np.array([[-0.2, -0.05, 0.45], [0.2, 0.08, 0.6]])


def _raw_pixels():
    rvec = cv2.Rodrigues(R_TRUE)[0]
    left = cv2.projectPoints(ENDS_M, np.zeros(3), np.zeros(3), K_TRUE, D_TRUE)[0].reshape(-1, 2)
    right = cv2.projectPoints(ENDS_M, rvec, T_TRUE, K_TRUE, D_TRUE)[0].reshape(-1, 2)
    return left, right


def _length_and_sigma(calib):
    left, right = _raw_pixels()
    xyz, _ = PointTriangulator(calib).from_raw(left, right)
    diff = xyz[1] - xyz[0]
    g = diff / np.linalg.norm(diff)
    jac = raw_points_jacobian(calib, left, right)
    jg = g @ (jac[1] - jac[0])
    return float(np.linalg.norm(diff)), float(np.sqrt(jg @ calib.parameter_covariance @ jg))


def test_a_zhang_calibration_carries_its_covariance_through_the_file(tmp_path):
    r = calibrate_views(synthetic_views(0.2, seed=0, n_views=8), prune_k=None)
    c = r.calibration
    assert c.parameter_names == STEREO_PARAMETER_NAMES and has_covariance(c)
    std = np.sqrt(np.diag(c.parameter_covariance))
    assert std[0] == pytest.approx(stereo_parameter_std(r)["left"][0], rel=1e-9)
    back = read_calibration(write_calibration(c, tmp_path / "c.yaml"))
    assert back.parameter_names == c.parameter_names
    np.testing.assert_allclose(back.parameter_covariance, c.parameter_covariance, rtol=1e-12)
    # A file without one (made before, or elsewhere) is read and measured as before.
    old = dataclasses.replace(c, parameter_names=(), parameter_covariance=np.zeros((0, 0)))
    assert not has_covariance(read_calibration(write_calibration(old, tmp_path / "old.yaml")))


def test_propagated_length_sigma_matches_the_spread_over_repeated_calibrations():
    """0.3 px of corner noise, 12 seeded calibrations of 8 views: the spread of one fixed
    raw pixel pair's length and the propagated sigma agree within the sampling error of 12
    draws (sample std / sigma in 0.49..1.56 with 99 % probability: chi with 11 dof); 10x less
    noise, 10x less sigma."""
    lengths, sigmas = [], []
    for seed in range(12):
        c = calibrate_views(synthetic_views(0.3, seed=200 + seed, n_views=8),
                            prune_k=None).calibration
        length, sigma = _length_and_sigma(c)
        lengths.append(length)
        sigmas.append(sigma)
    truth = float(np.linalg.norm(ENDS_M[1] - ENDS_M[0]))
    assert abs(np.mean(lengths) - truth) < 4 * np.mean(sigmas) / np.sqrt(12)
    assert 0.49 < np.std(lengths, ddof=1) / np.mean(sigmas) < 1.56
    quiet = calibrate_views(synthetic_views(0.03, seed=200, n_views=8), prune_k=None)
    assert 0.07 < _length_and_sigma(quiet.calibration)[1] / sigmas[0] < 0.14


def test_two_stage_covariance_is_the_spread_of_an_estimate_with_held_parameters():
    """A linear model y = A theta + B lambda + noise, fitted for theta with lambda held at a
    value drawn from its own covariance: over 4000 seeded draws the spread of the estimate
    and its covariance with the held value are the formula's (to the sampling error, 5 %)."""
    rng = np.random.default_rng(3)
    A, B = rng.normal(size=(40, 3)), rng.normal(size=(40, 2))
    theta, lam, sigma = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7]), 0.1
    cov_lam = np.array([[0.04, 0.01], [0.01, 0.02]])
    cov_free = sigma ** 2 * np.linalg.inv(A.T @ A)
    joint = two_stage_covariance(A, cov_free, B, cov_lam)
    draws = []
    for _ in range(4000):
        held = rng.multivariate_normal(lam, cov_lam)
        y = A @ theta + B @ lam + rng.normal(0, sigma, 40)
        est = np.linalg.lstsq(A, y - B @ held, rcond=None)[0]
        draws.append(np.concatenate([est, held]))
    sample = np.cov(np.array(draws).T)
    np.testing.assert_allclose(np.diag(sample), np.diag(joint), rtol=0.05)
    np.testing.assert_allclose(sample[:3, 3:], joint[:3, 3:], atol=0.05 * np.sqrt(
        np.outer(np.diag(joint)[:3], np.diag(joint)[3:])).max())
    # Held parameters the fit can absorb shrink nothing: their own block is theirs.
    np.testing.assert_array_equal(joint[3:, 3:], cov_lam)


def test_fixed_lens_covariance_is_the_air_files_block_or_none():
    air = calibrate_views(synthetic_views(0.2, seed=1, n_views=8), prune_k=None).calibration
    k = [STEREO_PARAMETER_NAMES.index(n) for n in LENS_PARAMETER_NAMES]
    np.testing.assert_array_equal(fixed_lens_covariance(air, LENS_PARAMETER_NAMES),
                                  air.parameter_covariance[np.ix_(k, k)])
    # An air file without a covariance: the lenses stay exact, as before.
    bare = dataclasses.replace(air, parameter_names=(), parameter_covariance=np.zeros((0, 0)))
    assert fixed_lens_covariance(bare, LENS_PARAMETER_NAMES) is None


def test_a_pinhole_files_covariance_replaces_the_scale_rule_and_keeps_its_residual():
    """With its covariance a Zhang file's points carry J Sigma J^T and no 0.1 % scale rule;
    the rectification residual (the refraction a pinhole cannot represent) stays as the
    common disparity bias. Without one (an old file) the rules of thumb are as before."""
    from uwrange.points.precision import point_precision

    c = calibrate_views(synthetic_views(0.2, seed=4, n_views=8), prune_k=None).calibration
    left, right = _raw_pixels()
    for calib, n_params, scale in ((c, len(STEREO_PARAMETER_NAMES), 0.0),
                                   (dataclasses.replace(c, parameter_names=(),
                                                        parameter_covariance=np.zeros((0, 0))),
                                    0, 0.001)):
        tri = PointTriangulator(calib)
        rl, rr = tri.rectify(left, "left"), tri.rectify(right, "right")
        xyz, _ = tri.from_rectified(rl, rr)
        precs = point_precision(tri, left, rl, right, rr, xyz, np.zeros(2, bool),
                                np.zeros((2, 2, 2)), 0.0)
        assert all(p.calib_jac.shape == (3, n_params) and p.scale_rel == scale for p in precs)
        assert all(np.linalg.norm(p.bias_dir_m) > 0 for p in precs)
        # The depth variance holds the propagated covariance where there is one.
        if n_params:
            cal = precs[0].calib_jac @ calib.parameter_covariance @ precs[0].calib_jac.T
            assert precs[0].cov_m2[2, 2] >= cal[2, 2] > 0


def test_an_in_water_pinhole_splits_its_residual_into_a_common_and_an_own_part():
    """A ``watercal`` file with its covariance: the stereo RMS r becomes a disparity error
    common to the ends (k_b r) and one of each end's own (k_e r), both along the line of
    sight j_d = -dX/dp_r,u; an air pinhole keeps the whole residual common and nothing own."""
    from uwrange.points.precision import (
        WATERCAL_COMMON_PER_RMS,
        WATERCAL_OWN_PER_RMS,
        length_sigma_m,
        point_precision,
    )

    air = calibrate_views(synthetic_views(0.2, seed=4, n_views=8), prune_k=None).calibration
    rms = float(air.rms_px["stereo"])
    assert rms > 0
    left, right = _raw_pixels()
    sizes = {}
    # Without the boards' depths: the part that grows at near range is the next test's.
    for calib in (air, dataclasses.replace(air, refraction_model="watercal", medium="water",
                                           board_depth_m=None)):
        tri = PointTriangulator(calib)
        rl, rr = tri.rectify(left, "left"), tri.rectify(right, "right")
        xyz, _ = tri.from_rectified(rl, rr)
        precs = point_precision(tri, left, rl, right, rr, xyz, np.zeros(2, bool),
                                np.zeros((2, 2, 2)), 0.0)
        sizes[calib.refraction_model] = [(np.linalg.norm(p.bias_dir_m),
                                          np.linalg.norm(p.own_dir_m)) for p in precs]
        if calib.refraction_model == "watercal":
            a, b = precs
            with_own = length_sigma_m(a, b, xyz[0], xyz[1], calib.parameter_covariance)
            no_own = length_sigma_m(dataclasses.replace(a, own_dir_m=np.zeros(3)),
                                    dataclasses.replace(b, own_dir_m=np.zeros(3)),
                                    xyz[0], xyz[1], calib.parameter_covariance)
            g = (xyz[0] - xyz[1]) / np.linalg.norm(xyz[0] - xyz[1])
            assert with_own ** 2 - no_own ** 2 == pytest.approx(
                float(g @ a.own_dir_m) ** 2 + float(g @ b.own_dir_m) ** 2, rel=1e-9)
    for (bias_air, own_air), (bias_w, own_w) in zip(sizes["none"], sizes["watercal"]):
        assert own_air == 0
        assert bias_w == pytest.approx(WATERCAL_COMMON_PER_RMS * bias_air, rel=1e-9)
        assert own_w == pytest.approx(WATERCAL_OWN_PER_RMS * bias_air, rel=1e-9)


def test_an_in_water_pinholes_own_part_grows_nearer_than_its_boards():
    """With the boards' depths in the file, a point nearer than their middle depth Z_b (the
    harmonic mean of the nearest and farthest) gets an own part Z_b / Z times larger; at or
    beyond Z_b, or without the depths, it is unchanged (precision.near_range_factor)."""
    from uwrange.points.precision import near_range_factor, point_precision

    air = calibrate_views(synthetic_views(0.2, seed=4, n_views=8), prune_k=None).calibration
    water = dataclasses.replace(air, refraction_model="watercal", medium="water")
    left, right = _raw_pixels()
    own = {}
    for name, depths in (("none", None), ("far boards", (3.0 * 2, 3.0 * 2)),
                         ("near boards", (0.01, 0.01))):
        calib = dataclasses.replace(water, board_depth_m=depths)
        tri = PointTriangulator(calib)
        rl, rr = tri.rectify(left, "left"), tri.rectify(right, "right")
        xyz, _ = tri.from_rectified(rl, rr)
        precs = point_precision(tri, left, rl, right, rr, xyz, np.zeros(2, bool),
                                np.zeros((2, 2, 2)), 0.0)
        own[name] = [float(np.linalg.norm(p.own_dir_m)) for p in precs]
        z = xyz[:, 2]
    assert own["near boards"] == pytest.approx(own["none"], rel=1e-12)   # the points lie beyond
    assert own["far boards"] == pytest.approx([o * 6.0 / zi for o, zi in zip(own["none"], z)],
                                              rel=1e-9)
    assert near_range_factor(0.5, (0.6, 1.2)) == pytest.approx(0.8 / 0.5)
    assert near_range_factor(1.0, (0.6, 1.2)) == 1.0
    assert near_range_factor(0.5, None) == 1.0 and near_range_factor(float("nan"), (0.6, 1.2)) == 1.0
