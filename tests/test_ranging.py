"""Tests for uwrange.stereo.ranging: depth and 3D formulas against hand values and OpenCV, per-target
statistics, uncertainty, the unreliable flag and every raise."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from uwrange.calib.rectification import RectifiedGeometry
from uwrange.errors import InputError, NoTargetError
from uwrange.stereo.ranging import (
    depth_from_disparity,
    depth_uncertainty_m,
    measure_target,
    points_from_disparity,
    range_point,
)

GEOMETRY = RectifiedGeometry(focal_px=800.0, cx=160.0, cy=120.0, baseline_m=0.1)


def test_depth_hand_values():
    # Z = f B / (d + doffs) - Delta with f B = 1000 * 0.1 = 100 px m.
    d = np.array([50.0, 25.0, np.nan, 0.0, -5.0])
    np.testing.assert_allclose(depth_from_disparity(d, focal_px=1000, baseline_m=0.1),
                               [2.0, 4.0, np.nan, np.nan, np.nan])
    assert depth_from_disparity(40.0, focal_px=1000, baseline_m=0.1, doffs_px=10.0) == 2.0
    assert depth_from_disparity(50.0, focal_px=1000, baseline_m=0.1,
                                centre_shift_m=0.002) == pytest.approx(1.998, abs=1e-12)


def test_uncertainty_hand_values():
    # docs/costs.md §8: f = 1200 px, T = 60 mm, 0.25 px -> 0.35 % at 1 m and 1 % at 3 m.
    sigma = depth_uncertainty_m(np.array([1.0, 3.0]), focal_px=1200, baseline_m=0.06,
                                disparity_noise_px=0.25)
    np.testing.assert_allclose(sigma, [0.25 / 72, 9 * 0.25 / 72])
    # With Delta the derivative uses the depth from the virtual centre, Z + Delta.
    assert depth_uncertainty_m(0.998, focal_px=1200, baseline_m=0.06, disparity_noise_px=0.25,
                               centre_shift_m=0.002) == pytest.approx(0.25 / 72)


def test_points_match_opencv_reproject():
    rng = np.random.default_rng(0)
    geometry = RectifiedGeometry(focal_px=700.0, cx=150.5, cy=110.25, baseline_m=0.12,
                                 doffs_px=3.0)
    disp = rng.uniform(10, 60, (240, 320)).astype(np.float32)
    disp[5, 7] = np.nan
    ours = points_from_disparity(disp, geometry)
    theirs = cv2.reprojectImageTo3D(disp, geometry.to_q())
    finite = np.isfinite(disp)
    # OpenCV works in float32: agreement to about 1e-6 relative.
    np.testing.assert_allclose(ours[finite], theirs[finite], rtol=1e-5, atol=1e-6)
    assert np.isnan(ours[5, 7]).all()


def test_points_with_centre_shift_hand_values():
    geometry = RectifiedGeometry(focal_px=100.0, cx=0.0, cy=0.0, baseline_m=1.0,
                                 centre_shift_m=0.5)
    disp = np.full((3, 3), 50.0)
    x, y, z = points_from_disparity(disp, geometry)[2, 1]
    # Z_v = 100 / 50 = 2 m; X = 1 * 2 / 100, Y = 2 * 2 / 100; Z = 2 - 0.5.
    assert (x, y, z) == pytest.approx((0.02, 0.04, 1.5))
    with pytest.raises(InputError, match="disparity map"):
        points_from_disparity(np.zeros(4), geometry)


def test_points_rotated_into_the_physical_camera_frame():
    """x_cam = R1^T x_rect with R1 a 1 deg rotation about y: hand values, same ranges."""
    yaw = math.radians(1.0)
    r1 = cv2.Rodrigues(np.array([0.0, yaw, 0.0]))[0]
    rotated = RectifiedGeometry(focal_px=100.0, cx=0.0, cy=0.0, baseline_m=1.0,
                                rectified_to_camera=tuple(r1.T.ravel()))
    plain = RectifiedGeometry(focal_px=100.0, cx=0.0, cy=0.0, baseline_m=1.0)
    disp = np.full((1, 61), 50.0)  # Z_rect = 2 m; u = 60 px -> X_rect = 1.2 m
    rect, cam = points_from_disparity(disp, plain), points_from_disparity(disp, rotated)
    # R1 = [[c, 0, s], [0, 1, 0], [-s, 0, c]], so Z_cam = (R1^T x)_z = s X_rect + c Z_rect.
    x, z = rect[0, 60, 0], rect[0, 60, 2]
    assert cam[0, 60, 2] == pytest.approx(x * math.sin(yaw) + z * math.cos(yaw), abs=1e-12)
    assert cam[0, 60, 2] / z - 1 == pytest.approx(0.0103, abs=2e-4)  # +1.0 % at X/Z = 0.6
    np.testing.assert_allclose(np.linalg.norm(cam, axis=-1), np.linalg.norm(rect, axis=-1))
    # measure_target reports in the same frame.
    m = measure_target(disp, np.ones_like(disp, bool), rotated, disparity_noise_px=0.1)
    assert m.depth_m == pytest.approx(np.median(cam[0, :, 2]))
    with pytest.raises(InputError, match="3x3 rotation"):
        RectifiedGeometry(focal_px=100.0, cx=0.0, cy=0.0, baseline_m=1.0,
                          rectified_to_camera=(2.0,) * 9)


def test_geometry_from_stereo_rectify_q():
    k = np.array([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]])
    r1, r2, p1, p2, q, _, _ = cv2.stereoRectify(
        k, np.zeros(5), k, np.zeros(5), (640, 480), np.eye(3), np.array([[-0.06], [0.0], [0.0]]),
        flags=0, alpha=0)
    geometry = RectifiedGeometry.from_q(q)
    assert geometry.baseline_m == pytest.approx(0.06, rel=1e-9)
    assert geometry.focal_px == pytest.approx(p1[0, 0])
    assert geometry.cx == pytest.approx(p1[0, 2]) and geometry.cy == pytest.approx(p1[1, 2])
    assert geometry.doffs_px == pytest.approx(p2[0, 2] - p1[0, 2], abs=1e-9)
    np.testing.assert_allclose(RectifiedGeometry.from_q(geometry.to_q()).to_q(), geometry.to_q())


@pytest.mark.parametrize(
    "kwargs",
    [dict(focal_px=0.0), dict(baseline_m=-0.1), dict(cx=math.nan), dict(doffs_px="1")],
)
def test_geometry_rejects_bad_values(kwargs):
    values = dict(focal_px=800.0, cx=160.0, cy=120.0, baseline_m=0.1) | kwargs
    with pytest.raises(InputError, match="expected"):
        RectifiedGeometry(**values)


def test_geometry_from_q_rejects_bad_matrix():
    with pytest.raises(InputError, match="4x4"):
        RectifiedGeometry.from_q(np.eye(3))
    with pytest.raises(InputError, match="4x4"):
        RectifiedGeometry.from_q(np.zeros((4, 4)))


def _plane(disparity_px=40.0):
    """Constant disparity; target = columns 100..199, rows 60..139 (100 x 80 px)."""
    disp = np.full((240, 320), disparity_px)
    mask = np.zeros((240, 320), bool)
    mask[60:140, 100:200] = True
    return disp, mask


def test_measure_target_on_plane_hand_values():
    disp, mask = _plane()
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2)
    z = 800 * 0.1 / 40  # 2 m
    assert m.depth_m == pytest.approx(z)
    # Median pixel (149.5, 99.5) -> X = (149.5 - 160) z / f, Y = (99.5 - 120) z / f.
    x, y = (149.5 - 160) * z / 800, (99.5 - 120) * z / 800
    assert m.centroid_m == pytest.approx((x, y, z))
    assert m.range_m == pytest.approx(math.sqrt(x * x + y * y + z * z))
    # Percentiles of the 8000 samples (linear interpolation at index p/100 * 7999): columns
    # (80 samples each) 1.98 .. 97.02 -> 95.04 px; rows (100 samples each) 1 .. 78 -> 77 px.
    assert m.size_m == pytest.approx((95.04 * z / 800, 77 * z / 800))
    assert z < m.nearest_m < m.range_m
    assert m.bbox == (100, 60, 100, 80)
    assert (m.valid_px, m.target_px, m.valid_fraction) == (8000, 8000, 1.0)
    # MAD = 0: the uncertainty is the disparity-noise term alone, z^2 sigma_d / (f B).
    assert m.uncertainty_m == pytest.approx(z * z * 0.2 / 80)
    assert m.reliable and m.reason == ""
    as_dict = m.to_dict()
    assert as_dict["centroid_m"] == list(m.centroid_m) and as_dict["bbox"] == [100, 60, 100, 80]


def test_measure_target_with_the_callers_box_is_the_same_measurement():
    # A pipeline passes each target's box (cv2.boundingRect of its mask) to skip a pass over
    # the whole mask: every statistic must be the one computed without it.
    disp, mask = _plane()
    rng = np.random.default_rng(3)
    disp = disp + rng.normal(0, 0.05, disp.shape).astype(disp.dtype)
    box = tuple(int(v) for v in cv2.boundingRect(mask.astype(np.uint8)))
    plain = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2, depth_gate_m=(1, 3))
    boxed = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2, depth_gate_m=(1, 3),
                           bbox=box)
    assert boxed.to_dict() == plain.to_dict() and boxed.bbox == (100, 60, 100, 80)


def test_measure_target_median_and_gate_reject_background():
    disp, mask = _plane()
    disp[60:68, 100:200] = 4.0  # 10 % of the mask sees the background at 20 m
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2)
    assert m.depth_m == pytest.approx(2.0)  # median is robust
    gated = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2, depth_gate_m=(0.5, 5))
    assert gated.valid_fraction == pytest.approx(0.9) and gated.depth_m == pytest.approx(2.0)
    # The far pixels stretch the ungated extent (their X, Y are 10x larger); gated, the
    # size is that of the remaining 100 x 72 px at 2 m. MAD is 0 in both cases (> 50 % of
    # the depths are exactly 2 m), so both uncertainties are the noise term alone.
    assert m.size_m[1] > gated.size_m[1]
    assert gated.uncertainty_m == pytest.approx(m.uncertainty_m)


def test_measure_target_uncertainty_combines_sampling_error():
    disp, mask = _plane()
    rng = np.random.default_rng(1)
    depth = 2.0 + rng.normal(0, 0.01, disp.shape)  # 10 mm spread of true depths
    disp = 80.0 / depth
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2)
    z = np.asarray(80.0 / disp[mask])
    mad = np.median(np.abs(z - np.median(z)))
    sampling = math.sqrt(math.pi / 2) * 1.4826 * mad / math.sqrt(mask.sum())
    noise = m.depth_m**2 * 0.2 / 80
    # float32 depths (1e-7 relative) inside measure_target: the formula holds to 1e-6
    assert m.uncertainty_m == pytest.approx(math.hypot(noise, sampling), rel=1e-6)
    # 1.4826 MAD estimates the 10 mm spread to a few % with 8000 samples.
    assert 1.4826 * mad == pytest.approx(0.01, rel=0.05)


def test_measure_target_unreliable_cases():
    disp, mask = _plane()
    sparse = disp.copy()
    sparse[60:130, 100:200] = np.nan  # 12.5 % valid (1000 px)
    m = measure_target(sparse, mask, GEOMETRY, disparity_noise_px=0.2)
    assert not m.reliable and "valid disparity" in m.reason and m.valid_px == 1000
    assert math.isfinite(m.depth_m)  # still measured, just flagged
    few = measure_target(sparse, mask, GEOMETRY, disparity_noise_px=0.2, min_valid_px=2000,
                         min_valid_fraction=0.0)
    assert not few.reliable and "only 1000 valid" in few.reason
    unknown = measure_target(disp, mask, GEOMETRY, disparity_noise_px=math.nan)
    assert not unknown.reliable and "noise" in unknown.reason and math.isnan(unknown.uncertainty_m)
    empty = measure_target(np.full_like(disp, np.nan), mask, GEOMETRY, disparity_noise_px=0.2)
    assert not empty.reliable and empty.valid_px == 0 and math.isnan(empty.depth_m)
    assert empty.bbox == (100, 60, 100, 80)


def test_measure_target_errors():
    disp, mask = _plane()
    with pytest.raises(InputError, match="same shape"):
        measure_target(disp, mask[:, :10], GEOMETRY, disparity_noise_px=0.2)
    with pytest.raises(InputError, match="non-empty"):
        measure_target(disp, np.zeros_like(mask), GEOMETRY, disparity_noise_px=0.2)
    with pytest.raises(InputError, match="disparity_noise_px"):
        measure_target(disp, mask, GEOMETRY, disparity_noise_px=-1.0)
    with pytest.raises(InputError, match="depth_gate_m"):
        measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.2, depth_gate_m=(3.0, 1.0))


def test_range_point_neighbourhood_median():
    disp, _ = _plane()
    disp[100, 150] = 10.0  # one outlier in the 5x5 neighbourhood
    disp[99, 150] = np.nan
    p = range_point(disp, 150, 100, GEOMETRY, disparity_noise_px=0.2)
    assert p.disparity_px == 40.0 and p.valid_px == 24
    z = 2.0
    assert p.point_m == pytest.approx(((150 - 160) * z / 800, (100 - 120) * z / 800, z))
    assert p.range_m == pytest.approx(np.linalg.norm(p.point_m))
    assert p.uncertainty_m == pytest.approx(z * z * 0.2 / 80)
    edge = range_point(disp, 0, 0, GEOMETRY)  # clipped neighbourhood at the corner
    assert edge.valid_px == 9 and math.isnan(edge.uncertainty_m)


def test_range_point_errors():
    disp, _ = _plane()
    with pytest.raises(InputError, match="inside"):
        range_point(disp, 320, 10, GEOMETRY)
    with pytest.raises(InputError, match="inside"):
        range_point(disp, 10, -1, GEOMETRY)
    with pytest.raises(InputError, match="radius_px"):
        range_point(disp, 10, 10, GEOMETRY, radius_px=-1)
    with pytest.raises(InputError, match="disparity map"):
        range_point(disp[0], 10, 0, GEOMETRY)
    disp[:20, :20] = np.nan
    with pytest.raises(NoTargetError, match="valid disparity"):
        range_point(disp, 5, 5, GEOMETRY)


def test_target_points_are_the_full_map_at_the_mask():
    from uwrange.stereo.ranging import target_points_m

    g = RectifiedGeometry(800.0, 160.0, 120.0, 0.06, centre_shift_m=0.002,
                          rectified_to_camera=(0.9998, 0.0, 0.02, 0.0, 1.0, 0.0, -0.02, 0.0, 0.9998))
    rng = np.random.default_rng(3)
    disp = rng.uniform(20, 60, (240, 320)).astype(np.float32)
    disp[5, 7] = np.nan
    mask = rng.random((240, 320)) < 0.1
    mask[5, 7] = True
    pts, (rows, cols) = target_points_m(disp, mask, g)
    full = points_from_disparity(disp, g)
    np.testing.assert_array_equal(pts, full[mask])
    np.testing.assert_array_equal(mask[rows, cols], True)
    with pytest.raises(InputError, match="same shape"):
        target_points_m(disp, mask[:-1], g)


def _raytrace_scene(tilt_deg: float = 0.0):
    """A slanted plane seen by the bundled rig through its ports: exact rectified disparities.

    Every rectified left pixel of a box is cut with the plane Z = 0.30 + 0.25 (u - 640) / 640
    (0.05-0.55 m over the box) along its exact water ray, the point is projected into the raw
    right image through the right port (Newton on the flat-port equation) and rectified:
    the disparity a perfect row-wise matcher would report. Returns the calibration
    (``raytrace``), the disparity map, the mask and the true depths.
    """
    import dataclasses

    from uwrange.calib.rectification import rectify_points, stereo_rectify
    from uwrange.optics.refraction import FlatPort, virtual_centre_shift_m
    from uwrange.stereo.triangulate import RaytraceTriangulator
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_air_calibration

    rig = default_rig(medium_index=1.34)
    if tilt_deg:
        rig = dataclasses.replace(rig, port_right=FlatPort.tilted(
            0.005, 0.008, tilt_y_rad=np.radians(tilt_deg)))
    air = truth_air_calibration(rig)
    delta = virtual_centre_shift_m(rig.port_left, rig.medium_index)
    R1, R2, P1, P2, Q = stereo_rectify(air.K_left, air.dist_left, air.K_right, air.dist_right,
                                       air.R, air.T, air.image_size, refraction_model="raytrace",
                                       water_index=rig.medium_index, centre_shift_m=delta)
    calib = air.replace(medium="water", calibrated_in="water", refraction_model="raytrace",
                        water_index=rig.medium_index, port_left=rig.port_left,
                        port_right=rig.port_right, centre_shift_m=delta, R1=R1, R2=R2, P1=P1,
                        P2=P2, Q=Q)
    tri = RaytraceTriangulator(calib)
    v, u = np.mgrid[300:660:2, 400:880:2].astype(np.float64)
    (ox, oy, oz), (dx, dy, dz) = tri._rays(u.ravel(), v.ravel(), "left")
    # Plane z = a + b x in the physical left frame, cut along o + s w.
    a_m, b = 0.45, 0.6
    s = (a_m + b * ox - oz) / (dz - b * dx)
    X = np.column_stack([ox + s * dx, oy + s * dy, oz + s * dz])
    right_raw = rig.project("right", X)
    rr = rectify_points(right_raw, calib, "right")
    disp = np.full((960, 1280), np.nan)
    mask = np.zeros((960, 1280), bool)
    rows, cols = v.ravel().astype(int), u.ravel().astype(int)
    disp[rows, cols] = u.ravel() - rr[:, 0]
    mask[rows, cols] = True
    return calib, tri, disp, mask, X[:, 2]


@pytest.mark.parametrize("tilt_deg", [0.0, 1.0])
def test_measure_target_with_raytrace_is_the_median_of_tracing_every_pixel(tilt_deg):
    """The band trick (RAYTRACE_BAND) gives exactly the median of tracing all pixels, and the
    exact model's median depth is within 0.02 % of the plane's true median (measured
    +0.0001 %: the rows of a row-wise matcher leave a small vertical gap), better than
    Z = f B / d - Delta of the same disparities (+0.013 % aligned, +0.040 % with the right
    port tilted by 1 deg: the rectification follows the tilt, the single viewpoint not)."""
    from uwrange.calib.rectification import build_rectification

    calib, tri, disp, mask, true_z = _raytrace_scene(tilt_deg)
    geometry = build_rectification(calib).geometry
    m = measure_target(disp, mask, geometry, disparity_noise_px=0.1, triangulator=tri)
    rows, cols = np.nonzero(mask)
    every = tri.points(cols.astype(float), rows.astype(float), disp[rows, cols])[:, 2]
    assert m.depth_m == pytest.approx(float(np.median(every)), rel=1e-12)
    truth = float(np.median(true_z))
    assert abs(m.depth_m / truth - 1) < 2e-4
    svp = measure_target(disp, mask, geometry, disparity_noise_px=0.1)
    assert abs(svp.depth_m / truth - 1) > 2 * abs(m.depth_m / truth - 1)
    # Position and size from the traced sample: the plane's centre and its 2-98 % width.
    assert m.centroid_m[2] == m.depth_m and m.reliable


def test_narrow_band_is_taken_and_gives_the_median_of_tracing_every_pixel(monkeypatch):
    """With the right port tilted by 1 deg the exact / single-viewpoint ratio still varies
    smoothly: the narrow band decides the median, which is that of tracing every pixel."""
    import uwrange.stereo.ranging as ranging
    from uwrange.calib.rectification import build_rectification

    calib, tri, disp, mask, _ = _raytrace_scene(1.0)
    found = []
    real = ranging._narrow_band_median
    monkeypatch.setattr(ranging, "_narrow_band_median",
                        lambda *a, **k: found.append(real(*a, **k)) or found[-1])
    m = measure_target(disp, mask, build_rectification(calib).geometry, disparity_noise_px=0.1,
                       triangulator=tri)
    rows, cols = np.nonzero(mask)
    every = tri.points(cols.astype(float), rows.astype(float), disp[rows, cols])[:, 2]
    assert found and found[0] is not None
    assert m.depth_m == float(np.median(every))


def test_narrow_band_gives_up_where_the_traced_band_disagrees_with_the_prediction():
    """A band whose traced depths are 1 % off the fitted prediction cannot decide the median:
    None (the wide band of RAYTRACE_BAND is traced instead)."""
    from uwrange.stereo.ranging import _narrow_band_median

    rng = np.random.default_rng(5)
    n = 40_000
    rows, cols = rng.integers(0, 960, n), rng.integers(0, 1280, n)
    z = rng.uniform(0.9, 1.1, n)
    picked = np.arange(0, n, 10)
    sample_z = z[picked] * 1.003   # a ratio the model fits exactly
    good = lambda idx: (None, z[idx] * 1.003)  # noqa: E731
    off = lambda idx: (None, z[idx] * 1.003 * 1.01)  # noqa: E731
    median = _narrow_band_median(good, z, picked, sample_z, rows, cols)
    assert median == pytest.approx(float(np.median(z * 1.003)), rel=1e-12)
    assert _narrow_band_median(off, z, picked, sample_z, rows, cols) is None

