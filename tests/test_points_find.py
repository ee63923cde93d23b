"""Finding the right-image point and triangulating it (uwrange.points.finder, .triangulate, .api):
known answers on rendered scenes (tests/points_cases.py: a textured panel at 0.6 m turned 30
degrees, a fronto-parallel checkerboard at 0.8 m; the rig's true calibrations)."""

import numpy as np
import points_cases as pc
import pytest

from uwrange.errors import InputError
from uwrange.points import measure_points
from uwrange.points.finder import find_right_point
from uwrange.points.triangulate import PointTriangulator


@pytest.fixture(scope="module")
def panel():
    c = pc.panel_case()
    uv = pc.interior_pixels(c["ids"] == 1, 40, seed=0)
    xyz, right = pc.truth_points(uv, c["depth"])
    return {**c, "uv": uv, "xyz": xyz, "right_uv": right}


def _found(case, model="radial", **kw):
    prep = pc.prepared(model)
    return measure_points(case["left"], case["right"], prep.calibration, case["uv"],
                          min_distance_m=0.3, max_distance_m=3.0, prepared=prep, **kw)


def test_found_right_points_are_sub_pixel_on_a_textured_panel(panel):
    """Measured: median 0.04 px, 95th percentile 0.10 px from the exact projection (sensor
    noise 1.5 DN, no JPEG, one sample a pixel); all 40 accepted."""
    res = _found(panel)
    assert all(p.checks.accepted and p.right_found for p in res)
    err = np.linalg.norm(np.array([p.right_uv for p in res]) - panel["right_uv"], axis=1)
    assert np.median(err) < 0.12 and np.percentile(err, 95) < 0.3
    assert all(p.match_score > 0.9 and p.ambiguity < 0.9 and p.lr_error_px < 0.5 for p in res)


@pytest.mark.parametrize("model", ["radial", "raytrace"])
def test_triangulated_points_match_the_truth(panel, model):
    """With the true calibration what is left is the match: the median 3D error is 0.03 % of
    the depth (0.2 mm at 0.6 m), the worst 0.10 %; and the 95 % interval holds each point.
    ``raytrace`` traces the same aligned ports: the same numbers."""
    res = _found(panel, model)
    xyz = np.array([p.xyz_m for p in res])
    rel = np.linalg.norm(xyz - panel["xyz"], axis=1) / panel["xyz"][:, 2]
    assert np.median(rel) < 0.0015 and rel.max() < 0.005
    assert np.mean(np.linalg.norm(xyz - panel["xyz"], axis=1)
                   <= np.array([p.uncertainty_m for p in res])) >= 0.9
    # The rays of a found match nearly meet: the miss is the match's vertical error only
    # (measured at most 0.13 mm: 0.1-0.2 px at 0.6 m).
    assert max(p.miss_m for p in res) < 3e-4


@pytest.mark.parametrize("model", ["radial", "raytrace"])
def test_exact_pixel_pairs_triangulate_exactly(panel, model):
    """The exact projections of known points through the true calibration: 3D error below a
    micrometre, miss at round-off: the triangulation itself adds nothing."""
    tri = PointTriangulator(pc.prepared(model).calibration)
    xyz, miss = tri.from_raw(panel["uv"], panel["right_uv"])
    # depth.png-free truth: the points themselves, reprojected into both images.
    assert np.abs(xyz - panel["xyz"]).max() < 1e-6 and miss.max() < 1e-6


def test_pinhole_triangulation_is_exact_in_air():
    """An air rig without ports (model none): projected points come back to 1e-9 m."""
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_air_calibration

    rig = default_rig((640, 480), with_ports=False)
    tri = PointTriangulator(truth_air_calibration(rig))
    x = _random_points()
    xyz, miss = tri.from_raw(rig.project("left", x), rig.project("right", x))
    assert np.abs(xyz - x).max() < 1e-9 and miss.max() < 1e-9


@pytest.mark.slow  # the board renders in 5-18 s on 2 shared cores (2x2 supersampling)
def _random_points(n=20, seed=3):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-0.3, 0.3, n), rng.uniform(-0.2, 0.2, n),
                            rng.uniform(0.4, 3.0, n)])


def test_paraxial_triangulation_is_exact_for_its_own_camera_model():
    """The paraxial model is a pinhole of focal n_w f with the in-air distortion: points
    projected through exactly that model (each camera, the stereo pose) come back to 1e-9 m
    through its rectification and pinhole rays."""
    from uwrange.calib.rectification import paraxial_camera_matrix
    from uwrange.calib.water_models import derive_water_calibration
    from uwrange.optics.camera import normalised_to_pixels
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_air_calibration

    calib = derive_water_calibration(truth_air_calibration(default_rig((640, 480))),
                                     model="paraxial", water_index=1.34)
    x = _random_points()
    xr = x @ calib.R.T + calib.T
    uv = [normalised_to_pixels(p[:, :2] / p[:, 2:], paraxial_camera_matrix(K, 1.34), D)
          for p, K, D in ((x, calib.K_left, calib.dist_left),
                          (xr, calib.K_right, calib.dist_right))]
    xyz, miss = PointTriangulator(calib).from_raw(*uv)
    assert np.abs(xyz - x).max() < 1e-9 and miss.max() < 1e-9


def test_prerectified_triangulation_is_exact_with_doffs():
    """A Middlebury-style pair (no remap, principal points 12 px apart): Z = f B / (d + doffs)
    and the closest point of the rays agree to 1e-9 m."""
    from uwrange.calib.foreign import prerectified_calibration

    K_l = np.array([[800.0, 0, 320], [0, 800, 240], [0, 0, 1]])
    K_r = np.array([[800.0, 0, 332], [0, 800, 240], [0, 0, 1]])
    calib = prerectified_calibration(K_l, K_r, 0.1, (640, 480))
    x = _random_points()
    ul = x @ K_l.T
    ur = (x - [0.1, 0.0, 0.0]) @ K_r.T
    xyz, miss = PointTriangulator(calib).from_raw(ul[:, :2] / ul[:, 2:], ur[:, :2] / ur[:, 2:])
    assert np.abs(xyz - x).max() < 1e-9 and miss.max() < 1e-9
    d = ul[:, 0] / ul[:, 2] - ur[:, 0] / ur[:, 2]
    assert np.allclose(800.0 * 0.1 / (d + calib.doffs_px), x[:, 2], atol=1e-9)


def test_periodic_texture_is_flagged_ambiguous():
    """A checkerboard along the rows: over 0.3-3 m (disparities 11-154 px, periods of 61 px)
    the runner-up reaches 0.98 of the peak (median) and 80 % of the corners are flagged
    (the others: no second full period inside the range, at the board's ends);
    over 0.7-0.9 m (one period) none is, and the match is right to 0.23 px (median; corners
    of a rendered board at 640x480)."""
    b = pc.board_case()
    prep = pc.prepared("radial")
    left_uv, right_uv = b["corners_left"][::3], b["corners_right"][::3]
    wide = measure_points(b["left"], b["right"], prep.calibration, left_uv,
                          min_distance_m=0.3, max_distance_m=3.0, prepared=prep)
    flagged = [any("ambiguous match" in r for r in p.checks.reasons) for p in wide]
    assert np.mean(flagged) >= 0.7 and np.median([p.ambiguity for p in wide]) > 0.95
    narrow = measure_points(b["left"], b["right"], prep.calibration, left_uv,
                            min_distance_m=0.7, max_distance_m=0.9, prepared=prep)
    assert not any(any("ambiguous" in r for r in p.checks.reasons) for p in narrow)
    err = np.linalg.norm(np.array([p.right_uv for p in narrow]) - right_uv, axis=1)
    assert np.median(err) < 0.35 and np.percentile(err, 95) < 0.7


def test_textureless_water_gives_no_match_with_the_reason(panel):
    prep = pc.prepared("radial")
    (p,) = measure_points(panel["left"], panel["right"], prep.calibration, [(600.0, 30.0)],
                          prepared=prep)
    assert not p.measured and not p.checks.accepted
    assert "textureless" in p.checks.reasons[0] and np.isnan(p.right_uv[0])


def test_a_point_beyond_the_working_range_is_not_matched(panel):
    """The panel is at 0.5-0.7 m; searched over 1.5-3 m its match lies past the range end."""
    prep = pc.prepared("radial")
    (p,) = measure_points(panel["left"], panel["right"], prep.calibration, panel["uv"][:1],
                          min_distance_m=1.5, max_distance_m=3.0, prepared=prep)
    assert not p.measured and "end of the searched range" in p.checks.reasons[0]


def test_a_point_at_the_image_edge_has_no_patch(panel):
    prep = pc.prepared("radial")
    (p,) = measure_points(panel["left"], panel["right"], prep.calibration, [(2.0, 240.0)],
                          prepared=prep)
    assert not p.measured and "leaves the rectified image" in p.checks.reasons[0]


def test_given_right_points_report_their_epipolar_residual(panel):
    """Exact right pixels: residual at most 0.02 px (the radial model's single-viewpoint
    approximation), accepted; moved 3 px down: residual 3 px,
    rejected with the reason, and the rays miss by about 3 px worth of ray (~2 mm)."""
    prep = pc.prepared("radial")
    uv, right = panel["uv"][:5], panel["right_uv"][:5]
    good = measure_points(panel["left"], panel["right"], prep.calibration, uv, right_uv=right,
                          prepared=prep)
    assert all(abs(p.epipolar_residual_px) < 0.05 and p.checks.accepted for p in good)
    assert all(p.match_score is None and not p.right_found for p in good)
    off = measure_points(panel["left"], panel["right"], prep.calibration, uv,
                         right_uv=right + [0.0, 3.0], prepared=prep)
    assert all(abs(p.epipolar_residual_px - 3.0) < 0.1 for p in off)
    assert all(any("off the epipolar line" in r for r in p.checks.reasons) for p in off)
    assert all(0.001 < p.miss_m < 0.004 for p in off)
    # A NaN row of right_uv is found instead.
    mixed = measure_points(panel["left"], panel["right"], prep.calibration, uv[:2],
                           right_uv=[right[0], [np.nan, np.nan]], prepared=prep)
    assert not mixed[0].right_found and mixed[1].right_found


@pytest.mark.parametrize("left_uv, right_uv, message", [
    ([(700.0, 10.0)], None, "inside the 640x480 image"),
    ([(10.0, -3.0)], None, "inside the 640x480 image"),
    ([(np.nan, 10.0)], None, "finite pixel coordinates"),
    ([(10.0, np.inf)], None, "finite pixel coordinates"),
    ([(10.0, 10.0, 3.0)], None, "of shape \\(N, 2\\)"),
    ([(100.0, 100.0)], [(100.0, 100.0), (1.0, 1.0)], "as many right points"),
    ([(100.0, 100.0)], [(100.0, 900.0)], "right_uv inside"),
    ("ab", None, "as numbers"),
])
def test_bad_pixels_raise(panel, left_uv, right_uv, message):
    prep = pc.prepared("radial")
    with pytest.raises(InputError, match=message):
        measure_points(panel["left"], panel["right"], prep.calibration, left_uv,
                       right_uv=right_uv, prepared=prep)


def test_bad_images_parameters_and_preparation_raise(panel):
    prep = pc.prepared("radial")
    cal = prep.calibration
    with pytest.raises(InputError, match="left image as 640x480 uint8"):
        measure_points(panel["left"][:100], panel["right"], cal, [(1, 1)], prepared=prep)
    with pytest.raises(InputError, match="right image as 640x480 uint8"):
        measure_points(panel["left"], panel["right"].astype(np.float32), cal, [(1, 1)],
                       prepared=prep)
    with pytest.raises(InputError, match="click_noise_px finite"):
        measure_points(panel["left"], panel["right"], cal, [(1, 1)], click_noise_px=-1,
                       prepared=prep)
    with pytest.raises(InputError, match="same calibration"):
        measure_points(panel["left"], panel["right"], pc.raytrace_calibration(), [(1, 1)],
                       prepared=prep)
    with pytest.raises(InputError, match="max_depth_m > min_depth_m"):
        measure_points(panel["left"], panel["right"], cal, [(1, 1)], min_distance_m=2,
                       max_distance_m=1, prepared=prep)
    from uwrange.points import StereoPoints

    with pytest.raises(InputError, match="expected a StereoCalibration"):
        StereoPoints("calib.yaml")


def test_finder_raises_on_bad_patch_range_and_size(panel):
    rect = pc.prepared("radial").rectification
    with pytest.raises(InputError, match="odd patch_px"):
        find_right_point(panel["left"], panel["right"], rect, (300, 200), (10, 100), patch_px=8)
    with pytest.raises(InputError, match="disparity range of at least"):
        find_right_point(panel["left"], panel["right"], rect, (300, 200), (10, 12))
    with pytest.raises(InputError, match="right image of 640x480"):
        find_right_point(panel["left"], panel["right"][:50], rect, (300, 200), (10, 100))


def test_triangulator_raises_on_bad_shapes():
    tri = PointTriangulator(pc.radial_calibration())
    with pytest.raises(InputError, match="two \\(N, 2\\) arrays"):
        tri.from_rectified(np.zeros((3, 2)), np.zeros((2, 2)))


def test_correlated_residuals_widen_the_match_covariance():
    """White residuals (independent pixels) leave the fit's covariance as it is (the lag-one
    correlation of 15x15 normal draws is 0 +- 0.07, so the factor stays within 1.4); a smooth
    residual pattern (what a curved, foreshortened patch leaves) widens it many times."""
    from uwrange.points.finder import _correlation_inflation

    rng = np.random.default_rng(0)
    white = [_correlation_inflation(rng.normal(size=(15, 15))) for _ in range(50)]
    assert min(white) >= 1.0 and np.median(white) < 1.2 and max(white) < 1.4
    y, x = np.mgrid[0:15, 0:15]
    smooth = np.sin(x / 4.0) + np.cos(y / 5.0) + 0.05 * rng.normal(size=(15, 15))
    assert _correlation_inflation(smooth) > 10
    assert _correlation_inflation(smooth) == pytest.approx((1.9 / 0.1) ** 2)   # rho at 0.9


@pytest.mark.slow
def test_matches_at_a_depth_edge_stay_sub_pixel_and_state_their_error():
    """Points 3-4 px inside a panel's outline, the wall 0.4 m behind: a quarter of each
    patch sees the wall at another disparity. The found right points stay within 0.6 px of
    their exact projection (median under 0.2 px; measured 0.12 and 0.43 px on 72 points) and
    at least 80 % of them lie within their own 1.96 sigma (measured 99 %, with the 0.07 px
    floor). About 10 s: the render."""
    case = pc.edge_case()
    prep = pc.prepared("radial")
    inside = case["ids"] == 1
    rows = np.nonzero(inside.any(axis=1))[0]
    uv = []
    for v in range(rows.min() + 12, rows.max() - 12, 10):
        cols = np.nonzero(inside[v])[0]
        uv += [(cols.min() + inset, v) for inset in (3, 4)]
        uv += [(cols.max() - inset, v) for inset in (3, 4)]
    uv = np.array(uv, np.float64)
    _, right = pc.truth_points(uv, case["depth"])
    found = measure_points(case["left"], case["right"], prep.calibration, uv,
                           min_distance_m=0.3, max_distance_m=3, click_noise_px=0.0,
                           prepared=prep)
    err = np.array([p.right_uv[0] for p in found]) - right[:, 0]
    sigma = np.array([p.match_sigma_px for p in found])
    assert np.all(np.isfinite(err)) and len(err) >= 60
    assert np.median(np.abs(err)) < 0.2 and np.max(np.abs(err)) < 0.6
    assert np.mean(np.abs(err) <= 1.96 * sigma) >= 0.8


def test_a_found_match_carries_the_floor_its_fit_cannot_see(panel):
    """Each axis of a found match's covariance holds at least MATCH_FLOOR_PX squared (what
    interpolation and the images' sampling add beyond the fit's own residual)."""
    from uwrange.points.finder import MATCH_FLOOR_PX

    prep = pc.prepared("radial")
    rect = prep.rectification
    uv = prep.triangulator.rectify(panel["uv"][:3], "left")
    lo, hi = prep.disparity_range_px(0.3, 3.0)
    for u, v in uv:
        m = find_right_point(panel["left"], panel["right"], rect, (u, v), (lo, hi))
        assert m.found
        assert m.cov_px2[0][0] >= MATCH_FLOOR_PX ** 2 and m.cov_px2[1][1] >= MATCH_FLOOR_PX ** 2
