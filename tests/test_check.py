"""Does a calibration still hold (``uwrange check``), and how far apart are two
(``uwrange calib-diff``)? Known answers on the bundled rendered scenes.

``check``: the bundled rig's true calibration (from ``calib_data/scenes/*/truth.json``) holds on
its scenes, and copies with the right camera turned by 0.1-0.3 deg about x (pitch) or z (roll)
are flagged, with the turn recovered by the small-turn fit. The SIFT matches of a scene are
computed once per module (they do not depend on the calibration). ``calib-diff``: a
calibration against itself is zero everywhere; against a copy with the right camera turned
by a known yaw, the left map is zero, the right map is ``f tan(delta)`` and the depth
difference is the disparity change ``f delta`` over ``f B / Z``.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

from uwrange.calib.check import MAX_TURN_RMS_PX, judge_matches, match_frames
from uwrange.calib.diff import calibration_diff
from uwrange.calib.file import write_calibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.calib.water_models import derive_water_calibration
from uwrange.cli import main
from uwrange.errors import InputError, NoTargetError
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration


def _scene(name):
    d = require(CALIB_DATA / "scenes" / name)
    rig = rig_from_dict(json.loads((d / "truth.json").read_text())["rig"])
    return d, rig


def _truth(rig):
    return truth_water_calibration(rig) if rig.in_water else truth_air_calibration(rig)


def turned(rig, axis: int, degrees: float):
    """The rig's true calibration with the right camera turned about its ``axis`` (0 x, 1 y,
    2 z) by ``degrees``: a camera that moved in its housing after calibration."""
    air = truth_air_calibration(rig)
    w = np.zeros(3)
    w[axis] = math.radians(degrees)
    t = air.replace(R=cv2.Rodrigues(w)[0] @ air.R)
    if rig.in_water:
        return derive_water_calibration(t, model="radial", water_index=rig.medium_index,
                                        port=rig.port_left)
    R1, R2, P1, P2, Q = stereo_rectify(t.K_left, t.dist_left, t.K_right, t.dist_right, t.R,
                                       t.T, t.image_size)
    return t.replace(R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)


@pytest.fixture(scope="module", params=["water_0.80", "air_0.87"])
def scene(request):
    d, rig = _scene(request.param)
    pair = (cv2.imread(str(d / "left.jpg")), cv2.imread(str(d / "right.jpg")))
    matches, n = match_frames(_truth(rig), [pair])
    return {"name": request.param, "dir": d, "rig": rig, "matches": matches, "n": n}


def test_the_true_calibration_holds(scene):
    r = judge_matches(_truth(scene["rig"]), scene["matches"], scene["n"])
    # measured: water_0.80 RMS 0.225 px, turn 0.014 px over 1128 matches; air_0.87 0.178 px,
    # 0.023 px over 612
    assert r.verdict == "holds" and r.matches > 500
    assert r.rms_px < 0.3 and r.turn_rms_px < 0.04 and abs(r.median_px) < 0.05


@pytest.mark.parametrize("axis,degrees", [(0, 0.1), (0, 0.3), (2, 0.1), (2, 0.3)])
def test_a_turned_right_camera_is_flagged(scene, axis, degrees):
    r = judge_matches(turned(scene["rig"], axis, degrees), scene["matches"], scene["n"])
    assert r.verdict == "recalibrate"
    assert r.turn_rms_px > 3 * MAX_TURN_RMS_PX   # measured >= 0.49 px (roll 0.1 deg, air)
    name = "pitch" if axis == 0 else "roll"
    # measured: pitch within 0.002 deg of the turn; roll within 0.001 deg in water, 0.03-0.09
    # deg low in air (fewer matches, mostly low in the image: part of the roll goes to yaw)
    tol = 0.01 if axis == 0 or scene["rig"].in_water else 0.35 * degrees
    assert r.turn_deg[name] == pytest.approx(degrees, abs=tol)


@pytest.mark.slow
def test_cli_flags_a_turned_copy_written_to_a_file(tmp_path):
    """The whole command on a scene: the true file holds (exit 0), a copy with the right
    camera turned 0.2 deg about x is flagged; the chart is written (two SIFT runs: 11 s on
    the 2 shared cores under a load of 24)."""
    d, rig = _scene("water_1.50")
    good = write_calibration(_truth(rig), tmp_path / "good.yaml")
    bad = write_calibration(turned(rig, 0, 0.2), tmp_path / "turned.yaml")
    args = [str(d / "left.jpg"), str(d / "right.jpg"), "--quiet"]
    res = CliRunner().invoke(main, ["check", str(good), *args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["verdict"] == "holds" and doc["frames_used"] == 1
    chart = tmp_path / "rows.png"
    res = CliRunner().invoke(main, ["check", str(bad), *args, "--chart", str(chart)])
    assert res.exit_code == 0, res.output
    assert "verdict: recalibrate" in res.output and "pitch +0.20" in res.output
    img = cv2.imread(str(chart))
    assert img is not None and img.shape == (520, 1200, 3)


def test_too_few_features_is_exit_1_and_a_wrong_size_exit_2(tmp_path):
    d, rig = _scene("water_turbid_0.80")
    calib = write_calibration(_truth(rig), tmp_path / "c.yaml")
    # turbid water: SIFT finds no matches that survive (measured 0)
    res = CliRunner().invoke(main, ["check", str(calib), str(d / "left.jpg"),
                                    str(d / "right.jpg"), "--quiet", "--chart",
                                    str(tmp_path / "x.png")])
    assert res.exit_code == 1, res.output
    assert "expected at least 50 matched features" in res.output
    assert len(res.output.strip().splitlines()) == 1 and not (tmp_path / "x.png").exists()
    small = tmp_path / "small"
    small.mkdir()
    for side in ("left", "right"):
        cv2.imwrite(str(small / f"{side}.png"), np.full((48, 64), 128, np.uint8))
    res = CliRunner().invoke(main, ["check", str(calib), str(small / "left.png"),
                                    str(small / "right.png"), "--quiet"])
    assert res.exit_code == 2 and "expected left images of 1280x960 px" in res.output
    with pytest.raises(NoTargetError):
        judge_matches(_truth(rig), [], 3)
    res = CliRunner().invoke(main, ["check", str(calib), str(small / "left.png"),
                                    str(small / "right.png"), "--max-rms", "-1"])
    assert res.exit_code == 2 and "expected a positive limit in px" in res.output


def test_limits_decide_the_verdict(scene):
    """The same matches and calibration: the verdict follows the limits given."""
    calib = turned(scene["rig"], 2, 0.1)     # explains 0.49-0.52 px
    assert judge_matches(calib, scene["matches"], 1).verdict == "recalibrate"
    assert judge_matches(calib, scene["matches"], 1, max_turn_rms_px=1.0,
                         max_rms_px=1.0).verdict == "holds"


# ------------------------------------------------------------------ calib-diff

def test_diff_of_a_calibration_with_itself_is_zero():
    _, rig = _scene("water_0.80")
    a = _truth(rig)
    s = calibration_diff(a, a).summary()
    for row in s["distances"]:
        assert row["left_max_px"] < 1e-9 and row["right_max_px"] < 1e-9
        assert row["depth_max_abs_percent"] < 1e-9


def test_diff_of_a_known_yaw_and_pitch():
    _, rig = _scene("air_0.87")
    a = truth_air_calibration(rig)
    delta = 0.2
    yaw = calibration_diff(a, turned(rig, 1, delta), distances_m=(0.5, 1.0, 2.0))
    f, b = a.P1[0, 0], a.baseline_m
    for k, z in enumerate(yaw.distances_m):
        assert np.nanmax(yaw.projection_px["left"][k]) < 1e-6      # the left camera: unchanged
        centre = yaw.projection_px["right"][k][15, 20]
        assert centre == pytest.approx(f * math.tan(math.radians(delta)), rel=0.05)
        # near the centre the right camera's yaw adds f delta to the disparity f B / Z:
        # Z_B / Z = 1 / (1 + delta Z / B) (off axis f delta (1 + x^2): the median is 11 % more)
        expected = 100 * (1 / (1 + math.radians(delta) * z / b) - 1)
        assert yaw.depth_rel[k][15, 20] * 100 == pytest.approx(expected, rel=0.03)
    pitch = calibration_diff(a, turned(rig, 0, delta), distances_m=(1.0,))
    # a pitch moves rows, not disparities: measured -0.36 % at 1 m (the rays' closest point
    # with 3 px of row mismatch) against -5.5 % for the same yaw
    assert abs(np.nanmedian(pitch.depth_rel[0])) < 0.1 * abs(np.nanmedian(yaw.depth_rel[1]))
    # with the rig's common rotation taken out, a turn of the right camera alone stays
    fit = calibration_diff(a, turned(rig, 0, delta), distances_m=(1.0,), fit="rotation")
    assert fit.rotation_deg < 1e-6


def test_diff_chart_of_two_bundled_calibrations(tmp_path):
    """The water rig's radial model against its paraxial approximation: equal at the
    principal point, apart towards the corners (the refraction's own distortion)."""
    _, rig = _scene("water_0.80")
    radial = write_calibration(truth_water_calibration(rig), tmp_path / "radial.yaml")
    paraxial = write_calibration(truth_water_calibration(rig, model="paraxial",
                                                         use_centre_shift=False),
                                 tmp_path / "paraxial.yaml")
    chart = tmp_path / "diff.png"
    res = CliRunner().invoke(main, ["calib-diff", str(radial), str(paraxial), "--chart",
                                    str(chart), "--json"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)["distances"]
    assert [r["distance_m"] for r in rows] == [0.5, 1.0, 2.0, 3.0]
    # measured: median 18.3-18.9 px, corners 102 px; depth -8.9 to -10.7 % (median)
    assert all(r["left_median_px"] > 10 and r["left_max_px"] > 80 for r in rows)
    centre = calibration_diff(truth_water_calibration(rig), truth_water_calibration(
        rig, model="paraxial", use_centre_shift=False)).projection_px["left"][:, 15, 20]
    assert np.all(centre < 0.05)   # 22 px from the principal point: (n^2 - 1) / 2 r^3 f
    img = cv2.imread(str(chart))
    assert img is not None and img.shape == (480, 1500, 3)


def test_diff_refuses_what_cannot_be_compared(tmp_path):
    _, rig = _scene("air_0.87")
    a = truth_air_calibration(rig)
    b = write_calibration(a, tmp_path / "a.yaml")
    with pytest.raises(InputError, match="one image size"):
        calibration_diff(a, a.replace(image_size=(1280, 961)))
    with pytest.raises(InputError, match="positive working distances"):
        calibration_diff(a, a, distances_m=(0.0,))
    with pytest.raises(InputError, match="expected fit"):
        calibration_diff(a, a, fit="affine")
    res = CliRunner().invoke(main, ["calib-diff", str(b), str(b), "--distances", "1,x"])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1


@pytest.mark.parametrize("model", ["none", "paraxial", "radial", "raytrace"])
def test_unrectify_points_inverts_rectify_points(model):
    """``calib-diff`` projects through ``unrectify_points``; it must undo ``rectify_points``
    for every model (tilted ports for raytrace)."""
    from uwrange.calib.rectification import rectify_points, unrectify_points
    from uwrange.optics.refraction import FlatPort, virtual_centre_shift_m

    _, rig = _scene("water_0.80")
    air = truth_air_calibration(rig)
    n = rig.medium_index
    if model == "none":
        c = air
    elif model in ("paraxial", "radial"):
        c = truth_water_calibration(rig, model=model)
    else:
        pl = FlatPort.tilted(0.005, 0.008, tilt_x_rad=np.radians(0.5))
        pr = FlatPort.tilted(0.005, 0.008, tilt_y_rad=np.radians(-0.4))
        delta = virtual_centre_shift_m(pl, n)
        R1, R2, P1, P2, Q = stereo_rectify(air.K_left, air.dist_left, air.K_right,
                                           air.dist_right, air.R, air.T, air.image_size,
                                           refraction_model="raytrace", water_index=n,
                                           centre_shift_m=delta)
        c = air.replace(medium="water", calibrated_in="water", refraction_model="raytrace",
                        water_index=n, port_left=pl, port_right=pr, centre_shift_m=delta,
                        R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)
    us, vs = np.meshgrid(np.linspace(40, 1240, 13), np.linspace(40, 920, 9))
    raw = np.stack([us.ravel(), vs.ravel()], axis=1)
    for side in ("left", "right"):
        back = unrectify_points(rectify_points(raw, c, side), c, side)
        assert np.max(np.abs(back - raw)) < 1e-6, (model, side)
    with pytest.raises(InputError, match="side 'left' or 'right'"):
        unrectify_points(raw, c, "middle")
