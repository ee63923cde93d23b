"""``calibrate --medium air --through-port``: the bare lenses from views taken through the ports."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, exact_views, require, truth_mask_depth

from uwrange.calib.board import BoardSpec
from uwrange.calib.through_port import remove_port_plate
from uwrange.calib.zhang import calibrate_views
from uwrange.cli import main
from uwrange.errors import InputError

BOARD = BoardSpec(10, 7, 0.022)


def _exact_air_result():
    """Plain Zhang on the exact corners of calib_data/air (rendered through 8 mm ports)."""
    truth = json.loads(require(CALIB_DATA / "air" / "truth.json").read_text())
    views = exact_views(BOARD, truth)
    return truth["rig"], calibrate_views(views, medium="air", prune_k=None, min_views=3)


def test_the_plate_model_returns_the_renderers_bare_lenses_from_exact_corners():
    """Exact corners through the ports: plain Zhang absorbs the plate (fx 913.62 for 914.0,
    RMS 0.003 px); with the plate modelled the adjustment returns the renderer's lenses and
    extrinsics (to 1e-6) with a residual at round-off, so the model is the renderer's."""
    rig, result = _exact_air_result()
    assert abs(result.calibration.K_left[0, 0] - rig["left"]["K"][0][0]) > 0.2
    calib, est = remove_port_plate(result, glass_thickness_m=0.008)
    for side, K, D in (("left", calib.K_left, calib.dist_left),
                       ("right", calib.K_right, calib.dist_right)):
        np.testing.assert_allclose(K, rig[side]["K"], atol=1e-6)
        np.testing.assert_allclose(D[:5], rig[side]["dist"][:5], atol=1e-7)
    np.testing.assert_allclose(calib.T, rig["T"], atol=1e-8)
    assert calib.rms_px["stereo"] < 1e-6
    assert calib.refraction_model == "none" and calib.calibrated_in == "air"
    assert est["fx_left"][1] is not None and "plate removed" in calib.source


def test_remove_port_plate_refuses_a_water_calibration_and_a_bad_thickness():
    _, result = _exact_air_result()
    with pytest.raises(InputError, match="glass thickness"):
        remove_port_plate(result, glass_thickness_m=0.0)
    water = result.calibration.replace(calibrated_in="water", medium="water",
                                       refraction_model="watercal", water_index=1.34)
    with pytest.raises(InputError, match="expected an air calibration"):
        remove_port_plate(dataclasses.replace(result, calibration=water), glass_thickness_m=0.008)


@pytest.mark.parametrize("extra, needle", [
    (["--medium", "water", "--glass-thickness", "8mm"], "--medium air"),
    ([], "--glass-thickness with --through-port"),
    (["--glass-thickness", "8mm", "--distortion", "rational"], "--distortion standard"),
    (["--glass-thickness", "8mm", "--refractive"], "--medium air"),
])
def test_cli_through_port_refusals_are_one_line_before_any_detection(tmp_path, extra, needle):
    out = tmp_path / "c.yaml"
    result = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--corners", "10x7",
                                       "--square", "22mm", "--through-port", "-o", str(out),
                                       *extra])
    assert result.exit_code == 2, result.output
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], result.output
    assert not out.exists()


@pytest.mark.slow  # ~40 s: calibrates calib_data/air, derives the water model, measures one scene
def test_route_b_from_the_through_port_air_set_at_the_image_corner(tmp_path):
    """The bundled air set was shot through the ports. Taken out of its lens models, route (b)
    (``refract --model radial`` with the port known) reads +0.25 % at the corner scene instead
    of +0.39 % with the plain air calibration (docs/benchmarks.md). Tolerance 0.30 %: between
    the two, so the plain calibration would fail it. The rest of that set's error is its own
    focal length (+0.2 % in fx), which the plate model cannot know about."""
    scene = require(CALIB_DATA / "scenes" / "water_corner_0.80")
    run = CliRunner()
    air, water = tmp_path / "air.yaml", tmp_path / "water.yaml"
    for args in (["calibrate", str(CALIB_DATA / "air"), "--corners", "10x7", "--square", "22mm",
                  "--through-port", "--glass-thickness", "8mm", "-o", str(air)],
                 ["refract", str(air), "-o", str(water), "--model", "radial", "--water-index",
                  "1.34", "--port-distance", "5mm", "--glass-thickness", "8mm"],
                 ):
        res = run.invoke(main, args)
        assert res.exit_code == 0, res.output
    depth_m, truth_m = truth_mask_depth(scene, water)
    assert abs(depth_m / truth_m - 1) < 0.003, (depth_m, truth_m)
