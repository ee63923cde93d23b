"""The 95 % interval of points and lengths (uwrange.points.precision): seeded Monte Carlo on the
rendered panel (tests/points_cases.py) with the rig's true calibration, and the propagation's
formula on known numbers."""

import numpy as np
import points_cases as pc
import pytest

from uwrange.points import measure_length, measure_points
from uwrange.points.precision import PointPrecision, half_width_m, length_sigma_m


@pytest.fixture(scope="module")
def panel():
    c = pc.panel_case()
    uv = pc.interior_pixels(c["ids"] == 1, 40, seed=0)
    xyz, right = pc.truth_points(uv, c["depth"])
    return {**c, "uv": uv, "xyz": xyz, "right_uv": right, "prep": pc.prepared("radial")}


PAIRS = ((0, 1), (2, 3))


def test_clicked_in_both_images_the_interval_holds_the_truth_95_percent(panel):
    """EventMeasure style: both ends clicked in both images with 0.5 px of Gaussian noise per
    coordinate (seeded), 2 lengths of 18 cm at 0.6 m x 200 draws. Measured: the truth lies
    inside the 95 % interval in 94.5 % of the draws (0.96 and 0.93), and the spread of the
    lengths is 0.91 and 0.97 of the predicted sigma (the interval is 4-7 % of the length:
    two independent clicks make a 0.7 px disparity error). A binomial 95 % band for 400 draws at
    p = 0.95 is 0.93-0.97; the bounds leave room for the nonlinearity of 1/d."""
    rng = np.random.default_rng(7)
    inside, ratio = [], []
    for i, j in PAIRS:
        truth = np.linalg.norm(panel["xyz"][i] - panel["xyz"][j])
        values, sigmas = [], []
        for _ in range(200):
            n = rng.normal(0.0, 0.5, (4, 2))
            m = measure_length(panel["left"], panel["right"], panel["prep"].calibration,
                               panel["uv"][i] + n[0], panel["uv"][j] + n[1],
                               from_right_uv=panel["right_uv"][i] + n[2],
                               to_right_uv=panel["right_uv"][j] + n[3], click_noise_px=0.5,
                               prepared=panel["prep"])
            values.append(m.length_m)
            sigmas.append(m.length_uncertainty_m / 1.959964)
            inside.append(abs(m.length_m - truth) <= m.length_uncertainty_m)
            assert m.uncertainty_confidence == 0.95
        ratio.append(np.std(values) / np.mean(sigmas))
    assert 0.90 <= np.mean(inside) <= 0.99
    assert all(0.8 <= r <= 1.2 for r in ratio)


@pytest.mark.slow  # 80 draws with the right points found: 5-10 s on 2 shared cores
def test_found_right_points_the_interval_holds_the_truth(panel):
    """Left clicks with 0.5 px of noise, right points found: 2 lengths x 40 draws. Measured:
    coverage 0.95 and 0.93, spread 0.95 and 0.92 of the predicted sigma; the interval is
    0.8-1.0 % of the length (the same clicks, but the right point follows the left one)."""
    rng = np.random.default_rng(11)
    inside, ratio = [], []
    for i, j in PAIRS:
        truth = np.linalg.norm(panel["xyz"][i] - panel["xyz"][j])
        values, sigmas = [], []
        for _ in range(40):
            n = rng.normal(0.0, 0.5, (2, 2))
            m = measure_length(panel["left"], panel["right"], panel["prep"].calibration,
                               panel["uv"][i] + n[0], panel["uv"][j] + n[1], click_noise_px=0.5,
                               min_distance_m=0.3, max_distance_m=3.0, prepared=panel["prep"])
            assert m.ends[0].right_found and m.ends[1].right_found
            values.append(m.length_m)
            sigmas.append(m.length_uncertainty_m / 1.959964)
            inside.append(abs(m.length_m - truth) <= m.length_uncertainty_m)
        ratio.append(np.std(values) / np.mean(sigmas))
    assert np.mean(inside) >= 0.8
    assert all(0.6 <= r <= 1.5 for r in ratio)


def test_a_points_covariance_is_the_spread_of_its_clicks(panel):
    """One point clicked in both images, 300 seeded draws of 0.5 px: the sample covariance's
    depth variance is within 20 % of the propagated one (measured 0.94 of it), and its largest axis
    (along the line of sight) is the reported 95 % half-width's."""
    rng = np.random.default_rng(5)
    uv, right = panel["uv"][4], panel["right_uv"][4]
    n = rng.normal(0.0, 0.5, (300, 4))
    res = measure_points(panel["left"], panel["right"], panel["prep"].calibration,
                         uv + n[:, :2], right_uv=right + n[:, 2:], prepared=panel["prep"])
    xyz = np.array([p.xyz_m for p in res])
    predicted = np.array(res[0].xyz_cov_m2)
    sample = np.cov(xyz.T)
    assert 0.8 <= sample[2, 2] / predicted[2, 2] <= 1.2
    w = np.linalg.eigvalsh(predicted)
    assert res[0].uncertainty_m == pytest.approx(half_width_m(np.sqrt(w[-1])))


def test_length_sigma_adds_the_terms_as_documented():
    """Two ends 0.3 m apart along x: localisation (their xx variances), the common disparity
    bias through g^T (j1 - j2), the scale s L, and the calibration's J Sigma J^T; an offset
    common to both ends cancels."""
    z3 = np.zeros((3, 3))
    a = PointPrecision(np.diag([4e-6, 1, 1]), np.diag([4e-6, 1, 1]), np.array([2e-3, 0, 5]),
                       np.array([[1e-3, 0.0], [0.0, 0.0], [0.0, 0.0]]), 0.001, 0.01)
    b = PointPrecision(z3, np.diag([5e-6, 1, 1]), np.array([0.0, 0, 5]),
                       np.zeros((3, 2)), 0.001, 0.01)
    cov_theta = np.diag([4.0, 1.0])
    sigma = length_sigma_m(a, b, np.array([0.3, 0.0, 1.0]), np.array([0.0, 0.0, 1.0]), cov_theta)
    expected = np.sqrt(4e-6 + 5e-6 + (2e-3) ** 2 + (0.001 * 0.3) ** 2 + 4.0 * 1e-6)
    assert sigma == pytest.approx(expected, rel=1e-12)
    assert np.isnan(length_sigma_m(a, b, np.ones(3), np.ones(3), cov_theta))


def test_a_calibration_without_covariance_carries_its_scale_and_offset(panel):
    """The radial model's error terms (error_model_for: scale 0.1 %, offset 0.5 mm) are in
    the covariance of a point clicked with no noise: its depth sigma is at least
    sqrt((0.001 Z)^2 + 0.0005^2)."""
    (p,) = measure_points(panel["left"], panel["right"], panel["prep"].calibration,
                          panel["uv"][:1], right_uv=panel["right_uv"][:1], click_noise_px=0.0,
                          prepared=panel["prep"])
    z = p.depth_m
    assert np.sqrt(p.xyz_cov_m2[2][2]) >= np.sqrt((0.001 * z) ** 2 + 0.0005 ** 2) * 0.999
