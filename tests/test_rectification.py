"""Rectification maps for every refraction model, checked against exact ray tracing."""

import cv2
import numpy as np
import pytest
from test_calibration_io import make_calibration

from uwrange.calib.foreign import read_middlebury_calib
from uwrange.calib.rectification import (
    build_rectification,
    check_valid_area,
    epipolar_error_px,
    fit_virtual_distortion,
    map_mask_to_rectified,
    paraxial_camera_matrix,
    rectify_points,
    stereo_rectify,
    valid_area_fraction,
)
from uwrange.calib.water_models import derive_water_calibration
from uwrange.errors import CalibrationError, InputError
from uwrange.optics.camera import normalised_to_pixels
from uwrange.optics.refraction import (
    FlatPort,
    project_to_air,
    radial_taylor_coefficients,
)

N_W = 1.34


def water_points(n=200, seed=0):
    """Points in water in the left camera frame, 0.3-3 m, spread over the shared field."""
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 3.0, n)
    x = rng.uniform(-0.25, 0.25, n) * z - 0.03
    y = rng.uniform(-0.2, 0.2, n) * z
    return np.stack([x, y, z], axis=1)


def raw_pixels(X_cam, K, dist, port):
    """Exact forward model: vector-Snell projection through the port, then the air lens."""
    a = project_to_air(X_cam, port, N_W)
    return normalised_to_pixels(a[:, :2] / a[:, 2:], K, dist)


def rectified_truth(X_left, calib):
    """Ideal pinhole projection of the rectified virtual cameras (no refraction)."""
    # OpenCV's P1 and P2 both act on points in the rectified left frame (R1 X).
    Xl = X_left @ calib.R1.T
    pl = Xl @ calib.P1[:, :3].T + calib.P1[:, 3]
    pr = Xl @ calib.P2[:, :3].T + calib.P2[:, 3]
    return pl[:, :2] / pl[:, 2:], pr[:, :2] / pr[:, 2:]


@pytest.fixture(scope="module")
def air():
    return make_calibration()


def test_radial_closed_form_matches_ray_tracing(air):
    # d = t = 0: the radial law is exact; the only error is the iterative undistortion
    # (converged to ~1e-12 px) and float64 rounding, so 1e-9 px is the acceptance bound
    # (docs/optics.md §6.4, test 1).
    port = FlatPort(0.0, 0.0)
    water = derive_water_calibration(air, model="radial", water_index=N_W, port=port)
    X = water_points()
    raw_l = raw_pixels(X, air.K_left, air.dist_left, port)
    raw_r = raw_pixels(X @ air.R.T + air.T, air.K_right, air.dist_right, port)
    true_l, true_r = rectified_truth(X, water)
    np.testing.assert_allclose(rectify_points(raw_l, water, "left"), true_l, atol=1e-9, rtol=0)
    np.testing.assert_allclose(rectify_points(raw_r, water, "right"), true_r, atol=1e-9, rtol=0)
    rms, mx = epipolar_error_px([raw_l], [raw_r], water)
    assert mx < 1e-9
    # Depth from the rectified disparity is exact: Z_rect = f B / d.
    rect = build_rectification(water)
    d = true_l[:, 0] - true_r[:, 0]
    z_rect = (X @ water.R1.T)[:, 2]
    np.testing.assert_allclose(rect.focal_px * rect.baseline_m / d, z_rect, rtol=1e-9)


def test_radial_remap_table_round_trip(air):
    # Each map entry is the raw pixel of a rectified pixel; mapping it forward must land back
    # on that pixel. Maps are float32 (about 3e-5 px resolution at 300 px), hence 1e-3 px.
    water = derive_water_calibration(air, model="radial", water_index=N_W)
    rect = build_rectification(water)
    mx, my = rect.map_left
    vs, us = np.mgrid[20:220:17, 20:300:23]
    raw = np.stack([mx[vs, us].ravel(), my[vs, us].ravel()], axis=1).astype(np.float64)
    back = rectify_points(raw, water, "left")
    np.testing.assert_allclose(back, np.stack([us.ravel(), vs.ravel()], axis=1), atol=1e-3)
    fl, fr = valid_area_fraction(rect)
    assert fl > 0.95 and fr > 0.95      # alpha = 0 keeps valid pixels only (border rounding)


def test_radial_with_centre_shift_depth(air):
    # d = 10 mm, t = 10 mm: radial + Delta leaves 0.00 % depth error at the centre at 1 m
    # (docs/optics.md §2c); 0.05 % allows for the rig's 1 degree yaw and the test's off-axis point.
    port = FlatPort(0.010, 0.010, 1.52)
    water = derive_water_calibration(air, model="radial", water_index=N_W, port=port)
    delta = (N_W - 1) * 0.010 + (N_W / 1.52 - 1) * 0.010
    assert water.centre_shift_m == pytest.approx(delta, rel=1e-12)
    X = np.array([[-0.03, 0.0, 1.0], [-0.03, 0.01, 2.0]])
    raw_l = raw_pixels(X, air.K_left, air.dist_left, port)
    raw_r = raw_pixels(X @ air.R.T + air.T, air.K_right, air.dist_right, port)
    pl, pr = rectify_points(raw_l, water, "left"), rectify_points(raw_r, water, "right")
    rect = build_rectification(water)
    z = rect.focal_px * rect.baseline_m / (pl[:, 0] - pr[:, 0]) - rect.centre_shift_m
    np.testing.assert_allclose(z, (X @ water.R1.T)[:, 2], rtol=5e-4)
    # Without the shift the same point is off by roughly +Delta/Z (docs/optics.md §2c: +0.21 %
    # at 1 m for d = 10 mm); a factor-2 band, since the right camera sees it off axis.
    plain = derive_water_calibration(air, model="radial", water_index=N_W)
    pl0, pr0 = rectify_points(raw_l, plain, "left"), rectify_points(raw_r, plain, "right")
    z0 = plain.P1[0, 0] * -plain.P2[0, 3] / plain.P2[0, 0] / (pl0[:, 0] - pr0[:, 0])
    assert 0.5 * delta < z0[0] / X[0, 2] - 1 < 1.5 * delta


def test_paraxial_and_none_maps_match_opencv(air):
    K_w = paraxial_camera_matrix(air.K_left, N_W)
    assert K_w[0, 0] == pytest.approx(N_W * air.K_left[0, 0])
    assert K_w[1, 1] == pytest.approx(N_W * air.K_left[1, 1])
    np.testing.assert_array_equal(K_w[:, 2], air.K_left[:, 2])
    par = derive_water_calibration(air, model="paraxial", water_index=N_W)
    for calib, K in ((air, air.K_left), (par, K_w)):
        rect = build_rectification(calib)
        ref = cv2.initUndistortRectifyMap(K, calib.dist_left, calib.R1, calib.P1,
                                          calib.image_size, cv2.CV_32FC1)
        np.testing.assert_array_equal(rect.map_left[0], ref[0])
        np.testing.assert_array_equal(rect.map_left[1], ref[1])
    # Paraxial water focal: about n_w times the in-air rectified focal (same alpha = 0 crop
    # logic, different distortion reach), within 5 %.
    assert par.P1[0, 0] / air.P1[0, 0] == pytest.approx(N_W, rel=0.05)


def test_fit_virtual_distortion_matches_taylor(air):
    # Ideal lens: the fitted k1 lands near the Taylor (n^2-1)/2 (docs/optics.md §2b: 0.3890 vs
    # 0.3884 at n = 1.333), and k1..k3 absorb the law to ~0.01 px on 800x600.
    K = air.K_left
    _, D_v, resid = fit_virtual_distortion(K, np.zeros(5), (320, 240), N_W)
    k1, _, _ = radial_taylor_coefficients(N_W)
    assert D_v[0] == pytest.approx(k1, rel=0.02)
    # No tangential terms for an aligned port (1e-6: least squares on a grid that is not
    # exactly symmetric about the principal point).
    assert abs(D_v[2]) < 1e-6 and abs(D_v[3]) < 1e-6
    assert resid < 0.02


def test_rectify_pair_and_errors(air):
    rect = build_rectification(air)
    rng = np.random.default_rng(1)
    left = rng.integers(0, 255, (240, 320), dtype=np.uint8)
    right = rng.integers(0, 255, (240, 320, 3), dtype=np.uint8)
    lr, rr = rect.rectify_pair(left, right)
    assert lr.shape == left.shape and rr.shape == right.shape
    with pytest.raises(InputError, match="320x240"):
        rect.rectify_pair(left[:100], right)
    assert check_valid_area(rect)[0] > 0.9
    # A wrong rectification (focal shrunk 4x) leaves most of the output black.
    bad = air.replace(P1=air.P1 * np.array([[0.25], [0.25], [1.0]]),
                      P2=air.P2 * np.array([[0.25], [0.25], [1.0]]))
    with pytest.raises(CalibrationError, match="keep at least"):
        check_valid_area(build_rectification(bad))
    with pytest.raises(InputError, match="side"):
        rectify_points(np.zeros((1, 2)), air, "middle")
    with pytest.raises(InputError, match="refraction model"):
        stereo_rectify(air.K_left, air.dist_left, air.K_right, air.dist_right, air.R, air.T,
                       air.image_size, refraction_model="dome", water_index=1.3)
    with pytest.raises(InputError, match="water index"):
        stereo_rectify(air.K_left, air.dist_left, air.K_right, air.dist_right, air.R, air.T,
                       air.image_size, refraction_model="radial")


def test_mask_to_rectified(air):
    rect = build_rectification(air)
    mask = np.zeros((240, 320), bool)
    mask[100:140, 150:190] = True
    out = map_mask_to_rectified(mask, rect)
    assert out.dtype == bool
    # The square moves by the rectification but keeps its area within 10 % (mild distortion).
    assert out.sum() == pytest.approx(mask.sum(), rel=0.1)
    ys, xs = np.nonzero(out)
    centre = rectify_points(np.array([[169.5, 119.5]]), air, "left")[0]
    assert abs(xs.mean() - centre[0]) < 1.0 and abs(ys.mean() - centre[1]) < 1.0
    labels = map_mask_to_rectified(mask.astype(np.uint8) * 7, rect)
    assert set(np.unique(labels)) == {0, 7}
    with pytest.raises(InputError, match="mask"):
        map_mask_to_rectified(mask[:10], rect)


def test_prerectified_passthrough(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text("cam0=[100 0 50; 0 100 40; 0 0 1]\ncam1=[100 0 55; 0 100 40; 0 0 1]\n"
                    "doffs=5\nbaseline=100\nwidth=100\nheight=80\n")
    calib = read_middlebury_calib(path)
    rect = build_rectification(calib)
    img = np.zeros((80, 100), np.uint8)
    lr, rr = rect.rectify_pair(img, img)
    assert lr is img and rr is img
    assert rect.doffs_px == 5 and rect.baseline_m == pytest.approx(0.1)
    assert valid_area_fraction(rect) == (1.0, 1.0)
    np.testing.assert_array_equal(rectify_points(np.array([[3.0, 4.0]]), calib, "left"), [[3, 4]])
