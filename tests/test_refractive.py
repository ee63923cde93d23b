"""Refractive calibration in water (calib/refractive.py) and its optics (optics/refraction.py).

Known answers: the renderer's rig (calib_data/water/truth.json: d = 5 mm, t = 8 mm,
n_g = 1.52, n_w = 1.34, aligned ports) and rigs with tilted ports rendered here.
"""

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, exact_views, require, truth_mask_depth

from uwrange.calib.board import BoardSpec
from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.rectification import build_rectification, rectify_points
from uwrange.calib.refractive import (
    calibrate_refractive,
    format_refractive_summary,
    view_noise_weights,
)
from uwrange.calib.zhang import StereoViews, detect_views, find_image_pairs
from uwrange.cli import main
from uwrange.errors import CalibrationError, CalibrationFileError, InputError
from uwrange.optics.camera import normalised_to_rays
from uwrange.optics.refraction import (
    FlatPort,
    air_from_water_dirs,
    project_through_port,
    project_to_air,
    tilt_from_port_normal,
    trace_to_water,
)
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration

BOARD = BoardSpec(10, 7, 0.022)


def _truth(kind="water"):
    return json.loads((require(CALIB_DATA / kind / "truth.json")).read_text())


# ---------------------------------------------------------------- optics additions


def test_project_through_port_equals_project_to_air_and_marks_housing_points():
    port = FlatPort.tilted(0.006, 0.008, 1.49, tilt_x_rad=0.01, tilt_y_rad=-0.02)
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.3, 0.3, 50),
                         rng.uniform(0.3, 2.0, 50)])
    a = project_to_air(X, port, 1.337)
    b = project_through_port(np.vstack([X, [[0, 0, 0.01]]]), 2.0 * port.normal_vec,
                             port.distance_m, port.thickness_m, port.glass_index, 1.337)
    np.testing.assert_allclose(b[:-1], a, atol=1e-14)
    assert np.all(np.isnan(b[-1]))          # 10 mm: inside the 14 mm housing


def test_air_from_water_dirs_inverts_trace_to_water_with_tilt():
    port = FlatPort.tilted(0.005, 0.008, 1.52, tilt_x_rad=0.02, tilt_y_rad=0.015)
    xy = np.random.default_rng(1).uniform(-0.7, 0.7, (200, 2))
    a = normalised_to_rays(xy)
    _, w = trace_to_water(a, port, 1.34)
    np.testing.assert_allclose(air_from_water_dirs(w, port.normal_vec, 1.34), a, atol=1e-13)
    # Beyond the critical angle about the normal no air ray exists: NaN, not an error.
    assert np.all(np.isnan(air_from_water_dirs(np.array([[0.8, 0.0, 0.6]]), port.normal_vec, 1.34)))


def test_tilt_from_port_normal_inverts_tilted():
    port = FlatPort.tilted(0.0, 0.0, tilt_x_rad=-0.03, tilt_y_rad=0.05)
    np.testing.assert_allclose(tilt_from_port_normal(port.normal_vec), (-0.03, 0.05), atol=1e-15)


# ---------------------------------------------------------------- the bundle adjustment


def test_exact_corners_give_the_renderers_port_and_water_exactly():
    """Noise-free projections of the renderer's geometry: the model is the renderer's."""
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    res = calibrate_refractive(exact_views(BOARD, truth), air=air, glass_thickness_m=0.008)
    est = res.estimates
    assert res.rms_px["stereo"] < 1e-4
    assert abs(est["n_w"][0] - 1.34) < 1e-6
    for side in ("left", "right"):
        assert abs(est[f"d_{side}"][0] - 0.005) < 1e-6
        assert abs(est[f"tilt_x_{side}"][0]) < 1e-6 and abs(est[f"tilt_y_{side}"][0]) < 1e-6
        assert est[f"t_{side}"] == (0.008, None)              # fixed: no std
    c = res.calibration
    assert c.refraction_model == "raytrace" and c.calibrated_in == "water"
    np.testing.assert_allclose(c.T, truth["rig"]["T"], atol=1e-7)
    assert "n_w" in c.parameter_names and c.parameter_covariance.shape == (
        len(c.parameter_names),) * 2
    assert "glass thickness fixed at 8.00 mm" in " ".join(res.notes)
    # The boards' depths (calib/volume.py) from the adjustment's poses: the true ones.
    obj = BOARD.object_points()
    z = np.concatenate([(obj @ np.array(v["pose"]["R"]).T + np.array(v["pose"]["t"]))[:, 2]
                        for v in truth["views"]])
    assert c.board_depth_m == pytest.approx((z.min(), z.max()), abs=1e-6)


def test_noisy_corners_std_matches_the_actual_error():
    """0.1 px of corner noise: the errors are within 3 of the reported standard deviations."""
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    res = calibrate_refractive(exact_views(BOARD, truth, 0.1, seed=5), air=air,
                               glass_thickness_m=0.008)
    est = res.estimates
    msg = format_refractive_summary(res)
    assert 0.13 < res.rms_px["stereo"] < 0.15, msg             # 0.1 px per axis = 0.141 px
    assert abs(est["n_w"][0] - 1.34) < 3 * est["n_w"][1], msg
    assert 1e-4 < est["n_w"][1] < 2e-3, msg
    for side in ("left", "right"):
        d, sd = est[f"d_{side}"]
        assert abs(d - 0.005) < 3 * sd and 2e-4 < sd < 1.5e-3, msg


def test_view_noise_weights_are_the_inverse_of_each_views_own_noise():
    """Residuals of known noise per camera and view: the weights are s / s_cv."""
    rng = np.random.default_rng(3)
    sd = np.array([[0.02, 0.2, 0.05], [0.04, 0.1, 0.008]])          # (camera, view) px
    res = rng.normal(size=(2, 3, 2000, 2)) * sd[:, :, None, None]
    w = view_noise_weights(res)
    s = np.sqrt(np.mean(res ** 2))
    np.testing.assert_allclose(w, s / sd, rtol=0.04)    # 4000 samples a block: 1.1 % sd
    np.testing.assert_allclose(np.sqrt(np.mean((res * w[:, :, None, None]) ** 2, axis=(2, 3))),
                               s, rtol=1e-12)        # every weighted block has the RMS s
    exact = np.zeros((2, 2, 10, 2))
    exact[0, 0] = 1e-9                                  # a view fitted exactly: floored
    assert np.all(np.isfinite(view_noise_weights(exact)))
    assert view_noise_weights(exact).max() <= 1.0


def test_views_weighed_by_their_own_noise_narrow_the_port_and_hold_the_truth():
    """Four of the views ten times noisier than the others (a far or blurred board): the
    weighted adjustment gives those views about a tenth of the others' weight, determines d
    and n_w more tightly, and its sd still holds the truth (within 3 sd)."""
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    clean, noisy = exact_views(BOARD, truth, 0.03, seed=11), exact_views(BOARD, truth, 0.3, seed=12)
    bad = {1, 4, 7, 10}
    pick = [noisy if i in bad else clean for i in range(len(clean.names))]
    views = dataclasses.replace(clean, left_px=tuple(p.left_px[i] for i, p in enumerate(pick)),
                                right_px=tuple(p.right_px[i] for i, p in enumerate(pick)))
    plain = calibrate_refractive(views, air=air, glass_thickness_m=0.008, view_weight_passes=0,
                                 accept_loose_port=True)
    weighed = calibrate_refractive(views, air=air, glass_thickness_m=0.008,
                                   accept_loose_port=True)
    msg = format_refractive_summary(weighed)
    for name, value in (("d_left", 0.005), ("d_right", 0.005), ("n_w", 1.34)):
        est, sd = weighed.estimates[name]
        assert sd < 0.6 * plain.estimates[name][1], msg
        assert abs(est - value) < 3 * sd, msg
    # The reported residuals are the corners' own, not the weighted ones.
    assert abs(weighed.rms_px["stereo"] - plain.rms_px["stereo"]) < 0.01, msg


def test_a_free_glass_thickness_the_views_do_not_determine_is_refused_and_the_fix_works():
    """0.1 px of corner noise, the glass thickness neither given nor a prior: the adjustment
    stays inside the physical range but with t +- 31-35 mm (1 sd, over THICKNESS_SD_REFUSE_M),
    so it is refused, naming the input; given it (the message's fix), the ports come out
    within 3 sd of the truth."""
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    views = exact_views(BOARD, truth, 0.1, seed=5)
    with pytest.raises(CalibrationError, match="expected the views to determine the glass "
                       "thickness, got t_left .* give the thickness from the housing's "
                       "datasheet \\(--glass-thickness 8mm"):
        calibrate_refractive(views, air=air)
    est = calibrate_refractive(views, air=air, glass_thickness_m=0.008).estimates
    for side in ("left", "right"):
        d, sd = est[f"d_{side}"]
        assert abs(d - 0.005) < 3 * sd


@pytest.mark.slow
def test_calib_data_water_detected_corners_recover_port_and_water_index():
    """The bundled in-water set, corners detected as `uwrange calibrate` does (about 2 min).

    The air lens is the renderer's: an air calibration of calib_data/air, made through the
    ports, carries the plate's +0.17 % focal bias and moves d by +1.0 / +1.6 mm
    (docs/refractive-calibration.md).
    """
    truth = _truth()
    views = detect_views(find_image_pairs(CALIB_DATA / "water"), BOARD, workers=2)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    res = calibrate_refractive(views, air=air, glass_thickness_m=0.008)
    est = res.estimates
    msg = format_refractive_summary(res)
    assert abs(est["n_w"][0] - 1.34) < 0.005, msg
    for side in ("left", "right"):
        assert abs(est[f"d_{side}"][0] - 0.005) < 0.001, msg
    assert res.rms_px["stereo"] < 0.2, msg


@pytest.mark.slow
def test_tilted_ports_rendered_by_synth_are_recovered(tmp_path):
    """12 rendered views at 640x480, left port tilted 0.6 deg about x, right 0.4 deg about y.

    Tolerance: 3 reported standard deviations, which must themselves be under 0.15 deg. This
    small set (12 views, 0.15-0.2 px corner RMS, extrinsics estimated as well) gives about
    0.1 deg (measured errors 1.9-2 sd); the bundled 23-view 1280x960 set gives 0.02 deg.
    The 0.6 deg tilt is 6 sd, so a fit that missed it fails.
    """
    from uwrange.synth.bundle import write_calibration_set
    from uwrange.synth.rig import default_rig

    base = default_rig((640, 480), medium_index=1.34)
    tilts = {"left": (np.radians(0.6), 0.0), "right": (0.0, np.radians(-0.4))}
    rig = dataclasses.replace(
        base, port_left=FlatPort.tilted(0.005, 0.008, 1.52, tilt_x_rad=tilts["left"][0],
                                        tilt_y_rad=tilts["left"][1]),
        port_right=FlatPort.tilted(0.005, 0.008, 1.52, tilt_x_rad=tilts["right"][0],
                                   tilt_y_rad=tilts["right"][1]))
    folder = write_calibration_set(tmp_path / "tilted", rig, board=BOARD, n_views=12, seed=7)
    views = detect_views(find_image_pairs(folder), BOARD, workers=2)
    res = calibrate_refractive(views, air=truth_air_calibration(rig), glass_thickness_m=0.008,
                               accept_loose_port=True)
    msg = format_refractive_summary(res)
    for side in ("left", "right"):
        for k, axis in enumerate(("x", "y")):
            value, std = res.estimates[f"tilt_{axis}_{side}"]
            assert abs(value - tilts[side][k]) < 3 * std, msg
            assert std < np.radians(0.15), msg
    # Not asserted: that ignoring the tilt raises the RMS. With the extrinsics free, R and T
    # absorb most of it (measured: 0.188 vs 0.182 px here; docs/optics.md §2g), so the RMS is
    # no diagnostic of a missing tilt once R is refined in water.


def test_water_index_is_required_without_air_lens_model():
    truth = _truth()
    with pytest.raises(InputError, match="water-index"):
        calibrate_refractive(exact_views(BOARD, truth))


def test_air_calibration_must_be_an_air_one():
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    with pytest.raises(InputError, match="in-air calibration"):
        calibrate_refractive(exact_views(BOARD, truth), air=air.replace(calibrated_in="water"))


def test_fixed_extrinsics_need_an_air_calibration():
    with pytest.raises(InputError, match="air-calib"):
        calibrate_refractive(exact_views(BOARD, _truth()), water_index=1.34, estimate_extrinsics=False)


def test_too_few_views_and_bad_values_are_refused():
    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    views = exact_views(BOARD, truth)
    with pytest.raises(Exception, match="at least 3"):
        calibrate_refractive(views.subset([0, 1]), air=air)
    with pytest.raises(InputError, match="water index in 1.30-1.40"):
        calibrate_refractive(views, air=air, water_index=1.5)
    with pytest.raises(InputError, match="glass thickness"):
        calibrate_refractive(views, air=air, glass_thickness_m=0.5)


# ---------------------------------------------------------------- file and rectification


def test_raytrace_file_round_trip_and_tilted_rectification(tmp_path):
    truth = _truth()
    rig = rig_from_dict(truth["rig"])
    res = calibrate_refractive(exact_views(BOARD, truth), air=truth_air_calibration(rig),
                               glass_thickness_m=0.008)
    calib = res.calibration.replace(port_left=FlatPort.tilted(0.005, 0.008, tilt_x_rad=0.01))
    path = write_calibration(calib, tmp_path / "rt.yaml")
    back = read_calibration(path)
    assert back.refraction_model == "raytrace"
    assert back.port_left == calib.port_left and back.port_right == calib.port_right
    assert back.parameter_names == calib.parameter_names
    np.testing.assert_allclose(back.parameter_covariance, calib.parameter_covariance, rtol=1e-12)
    # The remap tables follow the tilted normal: a rectified pixel maps to a raw pixel whose
    # forward rectification (rectify_points, vector Snell) lands on it again.
    rect = build_rectification(back)
    v, u = 300, 500
    raw = np.array([[rect.map_left[0][v, u], rect.map_left[1][v, u]]], np.float64)
    np.testing.assert_allclose(rectify_points(raw, back, "left"), [[u, v]], atol=2e-3)


def test_raytrace_without_ports_is_refused_in_memory_and_on_read(tmp_path):
    truth = _truth()
    rig = rig_from_dict(truth["rig"])
    calib = calibrate_refractive(exact_views(BOARD, truth), air=truth_air_calibration(rig),
                                 glass_thickness_m=0.008).calibration
    with pytest.raises(InputError, match="port for each camera"):
        calib.replace(port_right=None)
    path = write_calibration(calib, tmp_path / "rt.yaml")
    text = path.read_text()
    start = text.index("port_right:")
    end = text.index("parameter_names")
    # Drop the right port's block (and its comment line) from the file.
    comment = text.rfind("#", 0, start)
    path.write_text(text[:comment] + text[end:])
    with pytest.raises(CalibrationFileError, match="port for each camera"):
        read_calibration(path)


def test_old_files_without_port_keys_read_as_before(tmp_path):
    air = truth_air_calibration(rig_from_dict(_truth()["rig"]))
    back = read_calibration(write_calibration(air, tmp_path / "air.yaml"))
    assert back.port_left is None and back.parameter_names == ()
    assert "port_left" not in (tmp_path / "air.yaml").read_text()


@pytest.mark.parametrize("flag", [["--air-calib", "x.yaml"], ["--accept-loose-port"]])
def test_cli_refractive_flags_need_refractive_and_water(tmp_path, flag):
    result = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--corners", "10x7",
                                       "--square", "22mm", *flag])
    assert result.exit_code == 2
    assert "expected --refractive with --medium water" in result.output


@pytest.mark.parametrize("flag", ["--air-views-bare", "--keep-air-outliers"])
def test_cli_air_view_flags_need_air_views_before_any_detection(tmp_path, flag):
    out = tmp_path / "w.yaml"
    result = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--corners", "10x7",
                                       "--square", "22mm", "--medium", "water", "--refractive",
                                       flag, "-o", str(out)])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and f"--air-views with {flag}" in lines[0]
    assert not out.exists()


# ---------------------------------------------------------------- raytrace triangulation


def _raytrace_truth_calibration(rig):
    from uwrange.calib.rectification import stereo_rectify
    from uwrange.optics.refraction import virtual_centre_shift_m

    air = truth_air_calibration(rig)
    delta = virtual_centre_shift_m(rig.port_left, rig.medium_index)
    R1, R2, P1, P2, Q = stereo_rectify(air.K_left, air.dist_left, air.K_right, air.dist_right,
                                       air.R, air.T, air.image_size, refraction_model="raytrace",
                                       water_index=rig.medium_index, centre_shift_m=delta)
    return air.replace(medium="water", calibrated_in="water", refraction_model="raytrace",
                       water_index=rig.medium_index, port_left=rig.port_left,
                       port_right=rig.port_right, centre_shift_m=delta, R1=R1, R2=R2, P1=P1,
                       P2=P2, Q=Q)


def test_raytrace_triangulation_is_exact_for_tilted_ports_where_radial_is_not():
    from uwrange.stereo.ranging import points_from_disparity  # noqa: F401  (same frame)
    from uwrange.stereo.triangulate import RaytraceTriangulator
    from uwrange.synth.rig import default_rig

    base = default_rig(medium_index=1.34)
    rig = dataclasses.replace(
        base, port_left=FlatPort.tilted(0.010, 0.008, tilt_x_rad=np.radians(0.5)),
        port_right=FlatPort.tilted(0.012, 0.008, tilt_y_rad=np.radians(-0.3)))
    calib = _raytrace_truth_calibration(rig)
    rng = np.random.default_rng(2)
    uv = np.column_stack([rng.uniform(100, 1180, 200), rng.uniform(80, 880, 200)])
    depth = rng.uniform(0.3, 3.0, 200)
    o, w, _ = rig.world_rays("left", uv)
    X = o + w * ((depth - o[:, 2]) / w[:, 2])[:, None]
    right_raw = rig.project("right", X)
    keep = np.all(np.isfinite(right_raw), axis=1) & (right_raw[:, 0] > 0) & (right_raw[:, 0] < 1279)
    X, left_raw, right_raw = X[keep], uv[keep], right_raw[keep]
    rl = rectify_points(left_raw, calib, "left")
    rr = rectify_points(right_raw, calib, "right")
    tri = RaytraceTriangulator(calib)
    pts, gap = tri.points_and_gap(rl[:, 0], rl[:, 1], rl[:, 0] - rr[:, 0])
    # With the match's own right row the rays meet: the model is exact.
    exact, gap_exact = tri.points_and_gap(rl[:, 0], rl[:, 1], rl[:, 0] - rr[:, 0], rr[:, 1])
    np.testing.assert_allclose(exact, X, atol=1e-9)
    assert np.max(gap_exact) < 1e-9
    # A row-wise matcher gives the right ray the left row: the residual vertical disparity of
    # the rectification (tenths of a px at 0.3 m, docs/optics.md §1.6) shows as a gap.
    rel = (pts[:, 2] - X[:, 2]) / X[:, 2]
    assert np.median(np.abs(rel)) < 1e-4 and np.max(np.abs(rel)) < 1.5e-3, np.max(np.abs(rel))
    assert np.median(gap) < 2e-4
    # The single-viewpoint depth of the same disparities (Z = f B / d - Delta) is much worse
    # here: a 0.8 deg relative tilt is invisible to it.
    rect = build_rectification(calib)
    g = rect.geometry
    z_svp = g.focal_px * g.baseline_m / (rl[:, 0] - rr[:, 0]) - g.centre_shift_m
    assert np.median(np.abs(z_svp - X[:, 2]) / X[:, 2]) > 20 * np.median(np.abs(rel))


def test_raytrace_triangulator_refuses_other_models_and_marks_invalid_disparities():
    from uwrange.stereo.triangulate import RaytraceTriangulator

    air = truth_air_calibration(rig_from_dict(_truth()["rig"]))
    with pytest.raises(InputError, match="raytrace or radial"):
        RaytraceTriangulator(air)
    from uwrange.synth.rig import default_rig

    tri = RaytraceTriangulator(_raytrace_truth_calibration(default_rig(medium_index=1.34)))
    pts = tri.points(np.array([600.0, 600.0]), np.array([400.0, 400.0]), np.array([np.nan, -3.0]))
    assert np.all(np.isnan(pts))
    with pytest.raises(InputError, match="one length"):
        tri.points(np.zeros(2), np.zeros(3), np.zeros(2))


def test_air_views_and_air_calibration_of_another_size_or_board_are_refused():
    """Both checks run before any optimisation: the in-air data must describe the same
    camera (image size) and board as the in-water views."""
    truth = _truth()
    views = exact_views(BOARD, truth)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    other_size = dataclasses.replace(views, image_size=(640, 480))
    with pytest.raises(InputError, match="air views of the same board and image size"):
        calibrate_refractive(views, air_views=other_size)
    other_board = dataclasses.replace(views, board=BoardSpec(9, 6, 0.022))
    with pytest.raises(InputError, match="air views of the same board and image size"):
        calibrate_refractive(views, air_views=other_board)
    with pytest.raises(InputError, match="air calibration's image size"):
        calibrate_refractive(other_size, air=air)


@pytest.mark.parametrize("corrupt, words", [
    (lambda c: np.full_like(c, np.nan), "non-finite corners in the left image of view v03"),
    (lambda c: np.full_like(c, 100.0), "corners collapsed to one point in the left image of view v03"),
])
def test_corrupted_corners_are_refused_before_the_adjustment(corrupt, words):
    """Before this check a NaN corner ended in scipy's ValueError and a collapsed view in an
    OpenCV assertion (both tracebacks); now one CalibrationError naming the view."""
    from uwrange.errors import CalibrationError

    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    views = exact_views(BOARD, truth)
    left = list(views.left_px)
    left[3] = corrupt(left[3])
    with pytest.raises(CalibrationError, match=words):
        calibrate_refractive(dataclasses.replace(views, left_px=tuple(left)), air=air,
                             glass_thickness_m=0.008)


def test_a_wrong_given_water_index_ends_in_one_error_naming_the_values():
    """Exact corners of the n_w = 1.34 rig fitted with the index fixed at 1.30: the port
    distance must go negative to absorb it, which is refused with the values, not returned."""
    from uwrange.errors import CalibrationError

    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    with pytest.raises(CalibrationError, match=r"got d_left = -[0-9.]+ mm \(range 0\.0 mm to "
                                               r"200\.0 mm\).*--water-index .* may be wrong"):
        calibrate_refractive(exact_views(BOARD, truth), air=air, glass_thickness_m=0.008,
                             water_index=1.30)


def test_a_failed_board_pose_is_refused(monkeypatch):
    """solvePnP reporting failure (degenerate corners it cannot place) stops before the
    adjustment with the corner detection named, instead of fitting from a garbage pose."""
    from uwrange.calib import refractive
    from uwrange.errors import CalibrationError

    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    views = exact_views(BOARD, truth)

    def failing_pnp(obj, img, K, D, flags=None):
        return False, np.zeros((3, 1)), np.zeros((3, 1))

    # Only after the swap check (which uses the same PnP and would raise first).
    monkeypatch.setattr(refractive, "_check_views_left_is_left", lambda *a: None)
    monkeypatch.setattr(refractive.cv2, "solvePnP", failing_pnp)
    with pytest.raises(CalibrationError, match="failed PnP; check the corner detection"):
        calibrate_refractive(views, air=air, glass_thickness_m=0.008)


def test_non_finite_adjustment_residuals_are_refused(monkeypatch):
    """An optimiser that ends on non-finite residuals (a ray beyond the critical angle at the
    solution) is an error with what to check, not a calibration holding NaNs."""
    import types

    import scipy.optimize

    from uwrange.errors import CalibrationError

    truth = _truth()
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    real = scipy.optimize.least_squares

    def nan_ending(fun, x0, **kw):
        sol = real(fun, x0, **{**kw, "max_nfev": 1})
        return types.SimpleNamespace(**{**vars(sol), "fun": np.full_like(sol.fun, np.nan)})

    monkeypatch.setattr(scipy.optimize, "least_squares", nan_ending)
    with pytest.raises(CalibrationError, match="non-finite residuals; check the views"):
        calibrate_refractive(exact_views(BOARD, truth), air=air, glass_thickness_m=0.008)


@pytest.fixture(scope="module")
def bare_lens_set(tmp_path_factory):
    """23 bare-lens air views (``synth calib --bare``, seed 0; about 45 s to render) and their
    plain Zhang calibration, shared by the slow bare-lens tests."""
    work = tmp_path_factory.mktemp("bare_lens")
    for args in (["synth", "calib", str(work / "bare"), "--medium", "air", "--bare",
                  "--views", "23", "--seed", "0"],
                 ["calibrate", str(work / "bare"), "--corners", "10x7", "--square", "22mm",
                  "--medium", "air", "-o", str(work / "bare.yaml")]):
        res = CliRunner().invoke(main, args)
        assert res.exit_code == 0, res.output
    return work


@pytest.mark.slow  # the shared bare set, then one refract and one measure per scene
@pytest.mark.parametrize("scene", ["water_0.30", "water_corner_0.80", "water_2.00"])
def test_route_b_with_a_bare_lens_calibration_meets_the_issue_targets(bare_lens_set, scene):
    """Route (b): the lenses calibrated in air *without* their ports (``synth calib --bare``),
    then ``refract --model radial`` with the port known, then ``measure`` (ray triangulation
    and re-fit by default) on the truth mask.

    Tolerance: issue 15's targets, 0.25 % up to 1 m and 0.5 % to 3 m. Measured with this
    23-view set: -0.22 % at 0.3 m, +0.10 % at the corner, +0.28 % at 2 m; with the bundled
    through-port air calibration the corner reads +0.39 % (part of the plate counted twice,
    and that set's own focal error), so the corner case fails with that air calibration.
    """
    root = require(CALIB_DATA / "scenes" / scene)
    calib = bare_lens_set / "water_b.yaml"
    run = CliRunner()
    if not calib.is_file():
        res = run.invoke(main, ["refract", str(bare_lens_set / "bare.yaml"), "-o", str(calib),
                                "--model", "radial", "--water-index", "1.34",
                                "--port-distance", "5mm", "--glass-thickness", "8mm"])
        assert res.exit_code == 0, res.output
    depth_m, truth_m = truth_mask_depth(root, calib)
    limit = 0.0025 if truth_m <= 1.0 else 0.005
    assert abs(depth_m / truth_m - 1) <= limit, (depth_m, truth_m)


@pytest.mark.slow  # the shared bare set, then one joint adjustment (about 40 s)
def test_bare_lens_air_views_recover_calib_data_waters_port_within_a_millimetre(bare_lens_set):
    """Issue 15's target on real renders: calib_data/water + the bare-lens air views, adjusted
    jointly (``--air-views-bare``), give d within 1 mm of the renderer's 5 mm and n_w within
    0.005 of 1.34, each also within 3 of its own standard deviations. Measured: d 4.45 /
    4.63 +- 0.95 mm, n_w 1.34055 +- 0.00071. From water views alone d is 5.17 / 6.07 +-
    2.7 / 3.6 mm, and with the air views taken as through-port views 2.8 / 2.7 mm."""
    water = require(CALIB_DATA / "water")
    out = bare_lens_set / "joint.yaml"
    res = CliRunner().invoke(main, [
        "calibrate", str(water), "--corners", "10x7", "--square", "22mm", "--medium", "water",
        "--refractive", "--air-views", str(bare_lens_set / "bare"), "--air-views-bare",
        "--glass-thickness", "8mm", "--json", "-o", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout)
    got = {"n_w": summary["water_index"], "d_left": summary["ports"]["left"]["d"],
           "d_right": summary["ports"]["right"]["d"]}
    for key, truth, limit in (("n_w", 1.34, 0.005), ("d_left", 0.005, 0.001),
                              ("d_right", 0.005, 0.001)):
        error = abs(got[key]["value"] - truth)
        assert error <= limit and error <= 3 * got[key]["std"], got


def _bare_air_views(noise_px=0.0, seed=0) -> StereoViews:
    """Exact corners of calib_data/air's board poses seen by the bare lenses (ports off)."""
    air = _truth("air")
    rig = dataclasses.replace(rig_from_dict(air["rig"]), port_left=None, port_right=None)
    obj = BOARD.object_points(np.float64)
    rng = np.random.default_rng(seed)
    left, right = [], []
    for view in air["views"]:
        world = obj @ np.asarray(view["pose"]["R"]).T + np.asarray(view["pose"]["t"])
        for out, side in ((left, "left"), (right, "right")):
            c = rig.project(side, world)
            out.append(c + rng.normal(0.0, noise_px, c.shape))
    n = len(left)
    return StereoViews(tuple(f"a{i:02d}" for i in range(n)), tuple(left), tuple(right),
                       ("exact",) * n, tuple(air["rig"]["left"]["image_size"]), BOARD)


def test_bare_lens_air_views_fix_the_lenses_and_the_water_views_the_port():
    """Water views through the ports + air views of the bare lenses, all exact: the joint
    adjustment (lenses free) returns the renderer's port and water index. Taking the same bare
    views as if seen through the ports (the flag left off) puts a plate that is not there into
    the lens model, and d moves by millimetres: the flag is what makes the model right."""
    water, bare = exact_views(BOARD, _truth()), _bare_air_views()
    res = calibrate_refractive(water, air_views=bare, air_views_bare=True, glass_thickness_m=0.008)
    est = res.estimates
    msg = format_refractive_summary(res)
    assert res.rms_px["stereo"] < 1e-3 and res.rms_px["air_stereo"] < 1e-3, msg
    assert abs(est["n_w"][0] - 1.34) < 1e-5, msg
    for side in ("left", "right"):
        assert abs(est[f"d_{side}"][0] - 0.005) < 2e-5, msg
        assert est[f"fx_{side}"][1] is not None                      # the lenses were free
    assert "air views of the bare lenses" in " ".join(res.notes)
    wrong = calibrate_refractive(water, air_views=bare, glass_thickness_m=0.008)
    assert abs(wrong.estimates["d_left"][0] - 0.005) > 1e-3, format_refractive_summary(wrong)


def _air_views_one_with_wrong_corners():
    """Exact water views and bare-lens air views with 0.1 px noise, view a04 with three
    corners 6 px off (what the corner detector did on two small boards of a rendered rig)."""
    water, bare = exact_views(BOARD, _truth(), 0.1, seed=1), _bare_air_views(0.1, seed=2)
    left = list(bare.left_px)
    left[4] = left[4].copy()
    left[4][[0, 1, 2]] += [6.0, 0.0]
    return water, bare, dataclasses.replace(bare, left_px=tuple(left))


def test_an_air_view_with_wrong_corners_is_dropped_and_named():
    """By default the joint adjustment drops the view with wrong corners, and only it, names
    it with its RMS, and adjusts again without it: the air RMS is then that of the clean
    views' 0.1 px noise per axis (0.14 px per corner; measured 0.22 px with a04 kept)."""
    water, bare, shifted = _air_views_one_with_wrong_corners()
    n = len(bare.names)
    res = calibrate_refractive(water, air_views=shifted, air_views_bare=True,
                               glass_thickness_m=0.008, accept_loose_port=True)
    named = [w for w in res.warnings if w.startswith("dropped 1 air view(s)")]
    assert len(named) == 1 and "a04 (" in named[0] and "--keep-air-outliers" in named[0], \
        res.warnings
    assert not any(f"a{i:02d} (" in named[0] for i in range(n) if i != 4)
    assert f"jointly with {n - 1} air views" in " ".join(res.notes)
    assert res.rms_px["air_stereo"] < 0.16, res.rms_px


@pytest.mark.slow  # three joint adjustments (about 30 s on a quiet machine)
def test_dropping_an_air_view_equals_leaving_it_out_and_keeping_it_only_warns():
    """The drop reaches the minimum of the adjustment without that view (from the first fit:
    d within 1 um of leaving the view out by hand); with ``prune_air_outliers=False`` every
    view is kept and the warning says to remove it."""
    water, bare, shifted = _air_views_one_with_wrong_corners()
    n = len(bare.names)
    res = calibrate_refractive(water, air_views=shifted, air_views_bare=True,
                               glass_thickness_m=0.008, accept_loose_port=True)
    by_hand = calibrate_refractive(water, air_views=bare.subset([i for i in range(n) if i != 4]),
                                   air_views_bare=True, glass_thickness_m=0.008,
                                   accept_loose_port=True)
    for side in ("left", "right"):
        assert abs(res.estimates[f"d_{side}"][0] - by_hand.estimates[f"d_{side}"][0]) < 1e-6
    assert abs(res.rms_px["air_stereo"] - by_hand.rms_px["air_stereo"]) < 1e-4
    kept = calibrate_refractive(water, air_views=shifted, air_views_bare=True,
                                glass_thickness_m=0.008, prune_air_outliers=False,
                                accept_loose_port=True)
    named = [w for w in kept.warnings if w.startswith("air views reproject far worse")]
    assert len(named) == 1, kept.warnings
    assert "a04 (" in named[0] and "remove them from the --air-views folder" in named[0]
    assert f"jointly with {n} air views" in " ".join(kept.notes)
    assert kept.rms_px["air_stereo"] > 1.2 * res.rms_px["air_stereo"]


def test_bare_air_views_need_air_views():
    with pytest.raises(InputError, match="--air-views with --air-views-bare"):
        calibrate_refractive(exact_views(BOARD, _truth()), air_views_bare=True, water_index=1.34)
