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
    with_fixed_lens_covariance,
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


def test_a_fixed_lens_covariance_is_carried_block_diagonally():
    air = calibrate_views(synthetic_views(0.2, seed=1, n_views=8), prune_k=None).calibration
    own = ("n_w", "d_left")
    refr = dataclasses.replace(air, parameter_names=own, parameter_covariance=np.diag([1e-8, 4e-8]))
    out = with_fixed_lens_covariance(refr, air)
    assert out.parameter_names == own + LENS_PARAMETER_NAMES
    cov = out.parameter_covariance
    np.testing.assert_array_equal(cov[:2, :2], refr.parameter_covariance)
    assert not cov[:2, 2:].any()
    k = [STEREO_PARAMETER_NAMES.index(n) for n in LENS_PARAMETER_NAMES]
    np.testing.assert_array_equal(cov[2:, 2:], air.parameter_covariance[np.ix_(k, k)])
    # An air file without a covariance: the lenses stay exact, as before.
    bare = dataclasses.replace(air, parameter_names=(), parameter_covariance=np.zeros((0, 0)))
    assert with_fixed_lens_covariance(refr, bare) is refr
