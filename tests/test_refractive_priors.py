"""Housing priors, the air lenses as a prior, the staged start and the refusals of the
refractive adjustment (calib/priors.py, calib/refractive.py), and rig description files
for the renderer (synth/rig.py, ``synth --rig``).

Known answers: calib_data/water's renderer geometry (d = 5 mm, t = 8 mm, n_g = 1.52,
n_w = 1.34) seen through exact corners plus stated noise.
"""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, exact_views, require

from uwrange.calib.board import BoardSpec, parse_length
from uwrange.calib.priors import DEFAULT_LENS_SD, HousingPriors, Prior, parse_prior
from uwrange.calib.refractive import (calibrate_refractive, format_refractive_summary,
                                     water_views_for_port_sd)
from uwrange.cli import main
from uwrange.cli.options import GLASS_INDEX, GLASS_THICKNESS, Toleranced
from uwrange.errors import CalibrationError, InputError
from uwrange.synth.rig import read_rig_spec, rig_from_dict, rig_from_spec
from uwrange.synth.truth import truth_air_calibration

BOARD = BoardSpec(10, 7, 0.022)


def _water(n_views=10, noise_px=0.0, seed=0):
    truth = json.loads(require(CALIB_DATA / "water" / "truth.json").read_text())
    truth = {**truth, "views": truth["views"][:n_views]}
    return truth, exact_views(BOARD, truth, noise_px, seed=seed)


# ---------------------------------------------------------------- parsing


def test_a_tolerance_makes_a_prior_and_a_plain_value_stays_fixed():
    assert parse_prior("10mm+-3mm", parse_length) == Prior(0.010, 0.003)
    assert parse_prior("8 mm ± 0.5mm", parse_length) == Prior(0.008, 0.0005)
    assert parse_prior("8mm", parse_length) == Prior(0.008) and Prior(0.008).fixed
    t = Toleranced(GLASS_THICKNESS)
    assert t.convert("8mm+/-0.5mm", None, None) == Prior(0.008, 0.0005)
    # The index's tolerance is far outside the index's own range, and allowed.
    assert Toleranced(GLASS_INDEX).convert("1.49+-0.01", None, None) == Prior(1.49, 0.01)


@pytest.mark.parametrize("text, words", [
    ("1.49+-0", "expected a positive finite tolerance"),
    ("1.49+-x", "as a number"),
    ("1.1+-0.01", "1.3"),                       # the value out of the index's range
])
def test_bad_tolerances_are_refused_in_one_line(text, words):
    result = CliRunner().invoke(main, ["calibrate", ".", "--corners", "10x7", "--square", "22mm",
                                       "--medium", "water", "--refractive", "--glass-index", text])
    assert result.exit_code == 2 and words in result.output, result.output


def test_parse_prior_refuses_a_non_positive_tolerance():
    with pytest.raises(InputError, match="positive tolerance"):
        parse_prior("1.5+--0.1", float)


def test_through_port_takes_no_tolerance(tmp_path):
    result = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--corners", "10x7",
                                       "--square", "22mm", "--medium", "air", "--through-port",
                                       "--glass-thickness", "8mm+-1mm"])
    assert result.exit_code == 2 and "plain --glass-thickness with --through-port" in \
        result.output, result.output


# ---------------------------------------------------------------- priors in the adjustment


@pytest.mark.slow  # two adjustments of 10 views (12 s on 2 loaded cores)
def test_a_prior_the_views_cannot_see_is_held_and_its_width_is_the_stated_sd():
    """The glass index is far below the noise of 0.1 px corners: given as 1.52 +- 0.01 it
    stays within its prior, its stated sd is the prior's (0.7-1.0 of it), and the notes say
    it was held. The thickness with a prior of 8 +- 0.5 mm: d's stated sd grows (the prior's
    width enters) and still holds the truth within 3 sd."""
    truth, views = _water(10, 0.1, seed=4)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    fixed = calibrate_refractive(views, air=air, glass_thickness_m=0.008)
    res = calibrate_refractive(views, air=air, housing=HousingPriors(
        glass_thickness=Prior(0.008, 0.0005), glass_index=Prior(1.52, 0.01)))
    est, msg = res.estimates, format_refractive_summary(res)
    n_g, sd = est["n_g"]
    assert abs(n_g - 1.52) < 0.02 and 0.007 < sd <= 0.0101, msg
    assert any(n.startswith("n_g ") and "held at its prior" in n for n in res.notes), msg
    for side in ("left", "right"):
        d, sd_d = est[f"d_{side}"]
        assert sd_d > fixed.estimates[f"d_{side}"][1], msg
        assert abs(d - 0.005) < 3 * sd_d, msg
        assert est[f"t_{side}"][1] <= 0.0005 * 1.01, msg
    assert "glass index fixed" not in " ".join(res.notes)


def test_a_fixed_port_distance_is_held_and_the_thickness_is_estimated():
    truth, views = _water(8)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    res = calibrate_refractive(views, air=air, housing=HousingPriors(port_distance=Prior(0.005)))
    msg = format_refractive_summary(res)
    for side in ("left", "right"):
        assert res.estimates[f"d_{side}"] == (0.005, None), msg
        assert abs(res.estimates[f"t_{side}"][0] - 0.008) < 1e-5, msg


@pytest.mark.slow  # two adjustments of 12 views, one with the lenses free (18 s, loaded)
def test_the_air_lenses_as_a_prior_absorb_an_air_calibrations_focal_error():
    """An air calibration 0.15 % long in f (what calib_data/air's through-port calibration
    holds, docs/refractive-calibration.md) held exact moves d by millimetres; re-fitted with
    the default tolerances as its prior, the water views pull the lens back and d is nearer
    the truth, within 2 of its (wider) stated sd."""
    truth, views = _water(12, 0.05, seed=2)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    K1, K2 = air.K_left.copy(), air.K_right.copy()
    for K in (K1, K2):
        K[:2, :2] *= 1.0015
    biased = air.replace(K_left=K1, K_right=K2)
    exact = calibrate_refractive(views, air=biased, glass_thickness_m=0.008, accept_loose_port=True)
    prior = calibrate_refractive(views, air=biased, glass_thickness_m=0.008,
                                 air_lens_sd=DEFAULT_LENS_SD, accept_loose_port=True)
    msg = format_refractive_summary(prior)
    err_exact = abs(exact.estimates["d_left"][0] - 0.005)
    d, sd = prior.estimates["d_left"]
    assert abs(d - 0.005) < err_exact and abs(d - 0.005) < 2 * sd, msg
    assert prior.estimates["fx_left"][1] is not None
    assert "re-fitted with it as a prior" in " ".join(prior.notes)


@pytest.mark.parametrize("option, expected", [([], None),
                                             (["--air-lenses", "exact"], None),
                                             (["--air-lenses", "prior"], DEFAULT_LENS_SD)])
def test_calibrate_holds_the_air_calib_lenses_unless_asked_for_a_prior(tmp_path, monkeypatch,
                                                                      option, expected):
    """`calibrate --refractive --air-calib` holds the file's lenses by default (with the
    saddle corners they put d within 0.2-0.8 mm on three rendered rigs against 0.7-2.6 mm as
    a prior, docs/refractive-calibration.md); --air-lenses prior re-fits them."""
    import uwrange.calib.refractive as refractive

    seen = {}

    def record(*args, **kwargs):
        seen.update(kwargs)
        raise InputError("recorded")

    monkeypatch.setattr(refractive, "run_refractive_calibration", record)
    air = tmp_path / "air.yaml"
    air.write_text("%YAML:1.0\n")
    result = CliRunner().invoke(main, ["calibrate", str(tmp_path), "--corners", "10x7",
                                       "--square", "22mm", "--medium", "water", "--refractive",
                                       "--air-calib", str(air), "--glass-thickness", "8mm",
                                       *option, "-o", str(tmp_path / "c.yaml")])
    assert result.exit_code == 2 and "recorded" in result.output, result.output
    assert seen["air_lens_sd"] == expected


def test_the_air_extrinsics_as_a_prior_hold_tz_where_the_water_views_alone_do_not():
    """With the extrinsics free in water, Tz trades with the right port's distance (a port
    moves the camera's virtual centre by about (n_w - 1) d; docs/refractive-calibration.md
    measures it on three rigs). Given the air calibration's extrinsics as a prior of 0.05 mm
    and 0.1 mrad, the stated Tz sd is at most the prior's and the truth is within 2 of it;
    without the prior the water views alone leave Tz at least twice as wide."""
    truth, views = _water(8, 0.1, seed=4)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    ext_sd = {"rx": 1e-4, "ry": 1e-4, "rz": 1e-4, "Tx": 5e-5, "Ty": 5e-5, "Tz": 5e-5}
    free = calibrate_refractive(views, air=air, glass_thickness_m=0.008,
                                air_lens_sd=DEFAULT_LENS_SD, accept_loose_port=True)
    held = calibrate_refractive(views, air=air, glass_thickness_m=0.008,
                                air_lens_sd=DEFAULT_LENS_SD, air_extrinsics_sd=ext_sd,
                                accept_loose_port=True)
    tz, sd = held.estimates["Tz"]
    assert sd <= 5e-5 and abs(tz - float(np.ravel(air.T)[2])) < 2 * sd, \
        format_refractive_summary(held)
    assert free.estimates["Tz"][1] > 2 * sd, format_refractive_summary(free)


def test_a_loose_port_distance_warning_names_holding_the_air_lenses_only_when_they_are_a_prior():
    """8 noisy water views leave d wider than PORT_SD_WARN_M: the warning names the inputs
    that narrow it, and --air-lenses exact only where the lenses were a prior (measured on
    four rendered rigs with the saddle corners: d within 0.2-1.2 mm held, 0.7-2.5 mm as a
    prior; docs/refractive-calibration.md)."""
    truth, views = _water(8, 0.1, seed=4)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    prior = calibrate_refractive(views, air=air, glass_thickness_m=0.008,
                                 air_lens_sd=DEFAULT_LENS_SD, accept_loose_port=True)
    loose = [w for w in prior.warnings if "port distance is determined only to" in w]
    assert loose and "--air-lenses exact" in loose[0], prior.warnings
    # How many water views like these would be needed at least, from the stated sd.
    d_sd = max(prior.estimates[f"d_{side}"][1] for side in ("left", "right"))
    need = water_views_for_port_sd(8, d_sd)
    assert need > 8 and f"at least {need} water views like these in all for +- 0.5 mm, " \
        "against the 8 here" in loose[0], loose[0]
    held = calibrate_refractive(views, air=air, glass_thickness_m=0.008, accept_loose_port=True)
    assert not any("--air-lenses exact" in w for w in held.warnings), held.warnings


def test_priors_refuse_a_thickness_given_twice_and_lens_tolerances_without_every_key():
    _, views = _water(3)
    with pytest.raises(InputError, match="glass thickness once"):
        calibrate_refractive(views, water_index=1.34, glass_thickness_m=0.008,
                             housing=HousingPriors(glass_thickness=Prior(0.008, 0.001)))
    with pytest.raises(InputError, match="lens tolerances for fx"):
        calibrate_refractive(views, water_index=1.34, air_lens_sd={"fx": 1.0})
    with pytest.raises(InputError, match="extrinsic tolerances for rx, ry, rz"):
        calibrate_refractive(views, water_index=1.34, air_extrinsics_sd={"Tz": 1e-4})


def test_a_refusal_names_the_inputs_that_would_make_it_work():
    """A wrong water index drives d negative; the message says what to give."""
    truth, views = _water(6)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    with pytest.raises(CalibrationError) as info:
        calibrate_refractive(views, air=air, water_index=1.30)
    text = str(info.value)
    for words in ("--water-index 1.3 may be wrong", "--glass-thickness 8mm",
                  "--port-distance 10mm+-3mm", "--air-views DIR --air-views-bare",
                  "near the image corners, some farther away (to 1.5 m)"):
        assert words in text, text


def test_a_loose_port_distance_is_refused_with_what_narrows_it_unless_accepted():
    """Six views with 0.1 px noise and the lenses as a prior leave d to about +-10 mm, over
    PORT_SD_REFUSE_M: refused, the message naming the bare-lens air views, the port prior,
    holding the lenses, the farther tilted corner views and --accept-loose-port; accepted, the
    calibration comes with a warning naming the same inputs (docs/refractive-calibration.md
    measures what they narrow)."""
    from uwrange.calib.refractive import PORT_SD_REFUSE_M

    truth, views = _water(6, 0.1, seed=3)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    hints = ("--air-views DIR --air-views-bare", "--port-distance", "--air-lenses exact",
             "tilted up to 45 degrees", "near the image corners, some farther away (to 1.5 m)")
    with pytest.raises(CalibrationError, match="expected the port distance determined to 1 mm") \
            as info:
        calibrate_refractive(views, air=air, glass_thickness_m=0.008, air_lens_sd=DEFAULT_LENS_SD)
    for words in (*hints, "--accept-loose-port"):
        assert words in str(info.value), str(info.value)
    res = calibrate_refractive(views, air=air, glass_thickness_m=0.008, air_lens_sd=DEFAULT_LENS_SD,
                               accept_loose_port=True)
    loose = [w for w in res.warnings if w.startswith("the port distance is determined only")]
    assert len(loose) == 1 and res.estimates["d_left"][1] > PORT_SD_REFUSE_M, res.warnings
    for words in hints:
        assert words in loose[0], loose[0]


def test_calibrate_refuses_a_loose_port_and_writes_nothing_unless_accepted(tmp_path, monkeypatch):
    """From the command line: the views of the refusal above (their detection stood in for)
    with the air file as a lens prior: exit 2, one line naming --accept-loose-port, no file;
    with --accept-loose-port the file is written and the summary warns."""
    import uwrange.calib.refractive as refractive
    from uwrange.calib.file import write_calibration

    truth, views = _water(6, 0.1, seed=3)
    air = write_calibration(truth_air_calibration(rig_from_dict(truth["rig"])),
                            tmp_path / "air.yaml")
    monkeypatch.setattr(refractive, "find_image_pairs", lambda *a, **k: [])
    monkeypatch.setattr(refractive, "detect_views", lambda *a, **k: views)
    out = tmp_path / "water.yaml"
    args = ["calibrate", str(tmp_path), "--corners", "10x7", "--square", "22mm", "--medium",
            "water", "--refractive", "--air-calib", str(air), "--air-lenses", "prior",
            "--glass-thickness", "8mm", "-o", str(out)]
    refused = CliRunner().invoke(main, args)
    assert refused.exit_code == 2 and "--accept-loose-port" in refused.output, refused.output
    assert len(refused.output.strip().splitlines()) == 1 and "Traceback" not in refused.output
    assert not out.exists()
    accepted = CliRunner().invoke(main, [*args, "--accept-loose-port"])
    assert accepted.exit_code == 0, accepted.output
    assert out.is_file() and "port distance is determined only to" in accepted.output


# ---------------------------------------------------------------- rig description files


SPEC = {"name": "spec-rig", "image_size": [320, 240], "focal_px": [230.0, 229.0],
        "distortion": {"k1": -0.2, "k2": 0.1, "k3": -0.02}, "baseline_m": 0.08,
        "port_distance_m": 0.012, "glass_thickness_m": 0.006, "glass_index": 1.49,
        "water_index": 1.337, "right": {"focal_px": 232.0}}


def test_a_rig_description_gives_its_lenses_baseline_and_ports():
    rig = rig_from_spec(SPEC)
    assert rig.left.K[0, 0] == 230.0 and rig.right.K[0, 0] == 232.0 and rig.right.K[1, 1] == 232.0
    np.testing.assert_allclose(rig.left.K[:2, 2], [159.5, 119.5])
    np.testing.assert_allclose(rig.left.dist, [-0.2, 0.1, 0.0, 0.0, -0.02])
    np.testing.assert_allclose(rig.right.dist, rig.left.dist)
    np.testing.assert_allclose(rig.camera_centre("right"), [0.08, 0.0, 0.0], atol=1e-15)
    assert rig.port_left.distance_m == 0.012 and rig.port_right.glass_index == 1.49
    assert rig.medium_index == 1.0


@pytest.mark.parametrize("change, words", [
    ({"colour": 1}, "expected rig keys from"),
    ({"focal_px": None}, "2 numbers for rig key 'focal_px'"),
    ({"focal_px": -5}, "positive focal_px"),
    ({"port_distance_m": 0.5}, "'port_distance_m' in [0, 0.2]"),
    ({"baseline_m": "wide"}, "a number for rig key 'baseline_m'"),
    ({"distortion": {"k4": 0.1}}, "distortion as a mapping"),
    ({"right": {"baseline_m": 1}}, "right as a mapping"),
    ({"image_size": [8, 8]}, "at least 16x16"),
    ({"principal_point": [1, float("nan")]}, "finite numbers"),
])
def test_bad_rig_descriptions_are_refused(change, words):
    with pytest.raises(InputError) as info:
        rig_from_spec({**SPEC, **change})
    assert words in str(info.value), str(info.value)


def test_rig_descriptions_must_be_mappings_with_a_focal_length(tmp_path):
    with pytest.raises(InputError, match="a mapping"):
        rig_from_spec([1, 2])
    with pytest.raises(InputError, match="focal_px in the rig description"):
        rig_from_spec({"baseline_m": 0.06})
    bad = tmp_path / "bad.yaml"
    bad.write_text("focal_px: [1, 2\n")
    with pytest.raises(InputError, match="does not parse"):
        read_rig_spec(bad)
    with pytest.raises(InputError, match="readable rig file"):
        read_rig_spec(tmp_path / "missing.yaml")


def test_synth_calib_renders_the_described_rig(tmp_path):
    import yaml

    spec = tmp_path / "rig.yaml"
    spec.write_text(yaml.safe_dump(SPEC))
    out = tmp_path / "set"
    result = CliRunner().invoke(main, ["synth", "calib", str(out), "--rig", str(spec), "--views",
                                       "1", "--width", "320", "--height", "240"])
    assert result.exit_code == 0, result.output
    truth = json.loads((out / "truth.json").read_text())
    rig = rig_from_dict(truth["rig"])
    assert truth["water_index"] == 1.337 and rig.port_left.thickness_m == 0.006
    assert rig.left.K[0, 0] == 230.0 and rig.name == "spec-rig"
    # The truth corners are the described rig's projections of the recorded pose.
    pose = truth["views"][0]["pose"]
    world = BOARD.object_points(np.float64) @ np.asarray(pose["R"]).T + pose["t"]
    np.testing.assert_allclose(truth["views"][0]["corners_left_px"],
                               rig_from_spec(SPEC).in_medium(1.337).project("left", world),
                               atol=1e-9)


@pytest.mark.slow  # one adjustment of 6 views and the pose fit of 3 (13 s, loaded)
def test_views_left_out_reproject_as_well_as_the_fit_on_exact_corners():
    truth, views = _water(9, 0.05, seed=1)
    air = truth_air_calibration(rig_from_dict(truth["rig"]))
    res = calibrate_refractive(views, air=air, glass_thickness_m=0.008, held_out_every=3)
    msg = format_refractive_summary(res)
    assert len(res.views.names) == 6, msg
    assert 0.05 < res.rms_px["held_out"] < 0.1, msg           # 0.05 px per axis = 0.071 px
    # No held-out warning (the port distance's width may warn: 6 views leave it at 0.8 mm).
    assert "held-out check: 3 water views" in msg, msg
    assert not [w for w in res.warnings if "views left out" in w], msg
    with pytest.raises(InputError, match="held-out step of at least 2"):
        calibrate_refractive(views, air=air, glass_thickness_m=0.008, held_out_every=5)


def test_water_views_for_a_port_sd_scale_as_one_over_the_root_of_the_views_at_least():
    # n (s / s*)^2, never fewer than the views there are: 28 views at 0.6 mm for 0.5 mm
    # need 28 * 1.44 = 40.32 -> 41; a sd already under the target needs no more.
    assert water_views_for_port_sd(28, 0.0006) == 41
    assert water_views_for_port_sd(28, 0.0003) == 28
    assert water_views_for_port_sd(10, 0.002, target_sd_m=0.001) == 40
