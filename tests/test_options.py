"""Values checked where they enter (cli/options.py types, exclusive options), the cross-checks
between inputs, and the generated table of options in docs/errors.md."""

import json
import re
import shutil

import click
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, ROOT, require

from uwrange.calib.file import write_calibration
from uwrange.calib.foreign import prerectified_calibration
from uwrange.calib.water_models import require_air_calibration
from uwrange.calib.zhang import (
    SAME_RIG_BASELINE_CHANGE,
    check_calibration_options,
    compare_air_water,
    find_image_pairs,
)
from uwrange.cli import main
from uwrange.cli.options import (
    GLASS_THICKNESS,
    PORT_DISTANCE,
    Count,
    Length,
    NameList,
    Quantity,
    option_table,
)
from uwrange.errors import InputError
from uwrange.io.sources import open_source, refuse_same_pairs, same_file_contents
from uwrange.synth.rig import default_rig, rig_from_dict
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

DOC = ROOT / "docs" / "errors.md"
START, END = "<!-- option-table:start -->", "<!-- option-table:end -->"


def _cli(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def _refused(res, pattern, code=2):
    assert res.exit_code == code, (res.exit_code, res.output)
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")]
    assert len(lines) == 1 and pattern in lines[0], res.stderr
    assert "Traceback" not in res.output


# --- the types -----------------------------------------------------------------------------

def test_quantity_refuses_nan_infinity_text_and_out_of_range():
    q = Quantity("a prune factor", "", 1.0, None, lo_open=True)
    assert q.convert("2.5", None, None) == 2.5
    for bad, msg in (("nan", "finite number > 1"), ("inf", "finite number"),
                     ("x", "as a number > 1"), ("1", "expected a prune factor > 1, got 1"),
                     (float("nan"), "finite")):
        with pytest.raises(click.BadParameter, match=re.escape(msg)):
            q.convert(bad, None, None)


def test_count_refuses_fractions_and_bounds():
    c = Count("a number of workers", lo=1, hi=4)
    assert c.convert("3", None, None) == 3 and c.convert(2, None, None) == 2
    with pytest.raises(click.BadParameter, match="whole number"):
        c.convert("2.5", None, None)
    with pytest.raises(click.BadParameter, match=re.escape("in [1, 4], got 0")):
        c.convert("0", None, None)


def test_length_takes_units_and_catches_unit_slips():
    assert PORT_DISTANCE.convert("10mm", None, None) == pytest.approx(0.010)
    assert GLASS_THICKNESS.convert("8 mm", None, None) == pytest.approx(0.008)
    with pytest.raises(click.BadParameter, match=r"above 0 mm to 500 mm, got 10m; a unit slip"):
        PORT_DISTANCE.convert("10m", None, None)
    with pytest.raises(click.BadParameter, match="above 0 mm to 50 mm, got 8cm"):
        GLASS_THICKNESS.convert("8cm", None, None)
    with pytest.raises(click.BadParameter, match="length unit"):
        GLASS_THICKNESS.convert("8", None, None)
    assert Length("x", 0.0, 1.0).range_text() == "above 0 mm to 1000 mm"


def test_name_list_refuses_unknown_and_empty():
    t = NameList(("sgbm", "bm"), "matcher modes")
    assert t.convert("sgbm, bm", None, None) == ("sgbm", "bm")
    with pytest.raises(click.BadParameter, match="'foo'"):
        t.convert("sgbm,foo", None, None)
    with pytest.raises(click.BadParameter, match="got none"):
        t.convert(",", None, None)


# --- the classes of the issue, through the command line ----------------------------------

@pytest.fixture(scope="module")
def calibs(tmp_path_factory):
    root = tmp_path_factory.mktemp("opts")
    rig = default_rig((320, 240))
    air = write_calibration(truth_air_calibration(rig), root / "air.yaml")
    water = write_calibration(truth_water_calibration(rig.in_medium(1.34)), root / "water.yaml")
    return {"root": root, "air": air, "water": water, "rig": rig}


@pytest.mark.parametrize("args, pattern", [
    (("--port-distance", "10m", "--glass-thickness", "8mm"), "a unit slip"),
    (("--port-distance", "10mm", "--glass-thickness", "80mm"), "above 0 mm to 50 mm"),
    (("--glass-index", "nan"), "finite number"),
])
def test_refract_refuses_unit_slips_and_nan(calibs, tmp_path, args, pattern):
    out = tmp_path / "w.yaml"
    _refused(_cli("refract", calibs["air"], "-o", out, "--water", "sea", *args), pattern)
    assert not out.exists()


def test_refract_refuses_two_sources_of_the_water_index(calibs, tmp_path):
    res = _cli("refract", calibs["air"], "-o", tmp_path / "w.yaml", "--water-index", "1.34",
               "--wavelength", "500")
    _refused(res, "--water-index and --wavelength, got both: each sets the water index")
    res = _cli("refract", calibs["air"], "-o", tmp_path / "w.yaml", "--water", "sea",
               "--salinity", "30", "--temperature", "10")
    _refused(res, "got both")
    assert _cli("refract", calibs["air"], "-o", tmp_path / "w.yaml", "--salinity", "30",
                "--temperature", "10", "--wavelength", "500").exit_code == 0  # one group


@pytest.mark.parametrize("opt, value, pattern", [
    ("--prune-k", "nan", "finite number > 1"), ("--prune-k", "1", "> 1, got 1"),
    ("--min-views", "2", "Zhang's method needs 3 views"), ("--jobs", "0", "in [1, 256]")])
def test_calibrate_bounds_come_before_corner_detection(tmp_path, opt, value, pattern):
    """Checked by the option's type: the run ends before the first image is read."""
    views = tmp_path / "v"
    views.mkdir()
    (views / "left_01.png").write_bytes(b"not an image")  # detection would fail on it
    (views / "right_01.png").write_bytes(b"not an image either")
    _refused(_cli("calibrate", views, "--corners", "10x7", "--square", "22mm", opt, value,
                  "-o", tmp_path / "c.yaml"), pattern)


def test_library_checks_calibration_options_first():
    with pytest.raises(InputError, match="prune k > 1"):
        check_calibration_options(distortion_model="standard", medium="air",
                                  prune_k=float("nan"), min_views=5)
    for kw, msg in (({"distortion_model": "fisheye"}, "distortion model"),
                    ({"medium": "oil"}, "medium"), ({"min_views": 2}, "min_views >= 3")):
        args = {"distortion_model": "standard", "medium": "air", "prune_k": 3.0,
                "min_views": 5, **kw}
        with pytest.raises(InputError, match=msg):
            check_calibration_options(**args)


def test_calibrate_library_refuses_nan_before_detection(tmp_path):
    from uwrange.calib.board import BoardSpec
    from uwrange.calib.run import run_calibration

    with pytest.raises(InputError, match="prune k"):  # the folder does not even exist
        run_calibration(tmp_path / "none", BoardSpec(), output=tmp_path / "c.yaml",
                        prune_k=float("nan"))


def test_bench_refuses_an_unknown_matcher_mode():
    _refused(_cli("bench", "--modes", "sgbm3way,sgbn"), "'sgbn'")


@pytest.mark.parametrize("args, pattern", [
    (("measure", "a.png", "b.png", "--jobs", "0"), "in [1, 256]"),
    (("measure", "a.png", "b.png", "--min-distance", "nan"), "positive distance"),
    (("measure", "a.png", "b.png", "--every", "0"), ">= 1"),
    (("synth", "scene", "x", "--distance", "nan"), "finite number"),
    (("synth", "scene", "x", "--distance", "0.8", "--water-index", "nan"), "finite number"),
    (("segment", "a.png", "--min-area", "-1"), ">= 0"),
    (("train", "i", "m", "-o", "m.onnx", "--lr", "0"), "in (0, 1]"),
])
def test_numbers_refused_where_they_enter(args, pattern):
    _refused(_cli(*args), pattern)


# --- the same images as left and right ---------------------------------------------------

def test_calibrate_refuses_the_same_files_as_left_and_right(tmp_path):
    scene = require(CALIB_DATA / "air")
    views = tmp_path / "v"
    views.mkdir()
    for k in (1, 2, 3):
        shutil.copy(scene / f"left_{k:02d}.jpg", views / f"left_{k:02d}.jpg")
    res = _cli("calibrate", views, "--corners", "10x7", "--square", "22mm", "--left-glob",
               "left*", "--right-glob", "left*", "-o", tmp_path / "c.yaml")
    _refused(res, "got the same file")
    assert not (tmp_path / "c.yaml").exists()
    for k in (1, 2, 3):  # copies: the same images under other names
        shutil.copy(views / f"left_{k:02d}.jpg", views / f"right_{k:02d}.jpg")
    with pytest.raises(InputError, match="identical images"):
        find_image_pairs(views)


def test_same_pairs_helpers(tmp_path):
    a, b, c = tmp_path / "a.png", tmp_path / "b.png", tmp_path / "c.png"
    a.write_bytes(b"1234")
    b.write_bytes(b"1234")
    c.write_bytes(b"5678")
    assert same_file_contents(a, a) and same_file_contents(a, b)
    assert not same_file_contents(a, b, contents=False) and not same_file_contents(a, c)
    assert not same_file_contents(a, tmp_path / "missing.png")
    refuse_same_pairs([(a, c), (a, None)])
    with pytest.raises(InputError, match="identical images.*; fix it"):
        refuse_same_pairs([(a, b)], hint="fix it")


def test_sequence_refuses_one_folder_as_left_and_right(tmp_path):
    import cv2

    d = tmp_path / "frames"
    d.mkdir()
    for i in range(2):
        cv2.imwrite(str(d / f"f{i}.png"), np.full((8, 8), i * 50, np.uint8))
    with pytest.raises(InputError, match="the same file"):
        open_source(d, d)


# --- calib-compare -------------------------------------------------------------------------

def test_calib_compare_accepts_air_then_water(calibs):
    res = _cli("calib-compare", calibs["air"], calibs["water"], "--json")
    assert res.exit_code == 0, res.output
    assert json.loads(res.stdout)["focal_ratio_left"] == pytest.approx(1.34, rel=0.01)


def test_calib_compare_cross_checks(calibs, tmp_path):
    air, water = calibs["air"], calibs["water"]
    _refused(_cli("calib-compare", air, air), "the same file twice")
    copy = tmp_path / "copy.yaml"
    shutil.copy(air, copy)
    _refused(_cli("calib-compare", air, copy), "the same file twice")
    _refused(_cli("calib-compare", water, air), "got them swapped")
    rig = calibs["rig"]
    near = rig_from_dict({**rig.to_dict(), "T": (np.asarray(rig.T) * 1.01).tolist()})
    other_air = write_calibration(truth_air_calibration(near), tmp_path / "air2.yaml")
    _refused(_cli("calib-compare", air, other_air), "one medium given twice")
    wide = rig_from_dict({**rig.to_dict(), "T": (np.asarray(rig.T) * 2).tolist()})
    wide_water = write_calibration(truth_water_calibration(wide.in_medium(1.34)),
                                   tmp_path / "wide.yaml")
    _refused(_cli("calib-compare", air, wide_water), "two different rigs")
    mb = prerectified_calibration(np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]]),
                                  np.array([[400.0, 0, 160], [0, 400, 120], [0, 0, 1]]), 0.06,
                                  (320, 240))
    pre = write_calibration(mb, tmp_path / "pre.yaml")
    _refused(_cli("calib-compare", pre, water), "pre-rectified")
    assert SAME_RIG_BASELINE_CHANGE == 0.25


def test_compare_air_water_library_raises(calibs):
    from uwrange.calib.file import read_calibration

    air, water = read_calibration(calibs["air"]), read_calibration(calibs["water"])
    with pytest.raises(InputError, match="one image size"):
        compare_air_water(air, water.replace(image_size=(640, 480)))


def test_refract_names_a_prerectified_input_as_such(calibs, tmp_path):
    mb = prerectified_calibration(np.eye(3) * [400, 400, 1], np.eye(3) * [400, 400, 1], 0.06,
                                  (320, 240))
    with pytest.raises(InputError, match="got a pre-rectified one"):
        require_air_calibration(mb)
    from uwrange.calib.file import read_calibration

    with pytest.raises(InputError, match="with model .radial."):
        require_air_calibration(read_calibration(calibs["water"]))


# --- a zero baseline in a bench truth file -------------------------------------------------

def test_rig_refuses_zero_baseline_and_bad_shapes():
    d = default_rig((96, 72)).to_dict()
    with pytest.raises(InputError, match="baseline"):
        rig_from_dict({**d, "T": [0.0, 0.0, 0.0]})
    with pytest.raises(InputError, match="finite 3x3 R"):
        rig_from_dict({**d, "R": [[1.0, 0.0], [0.0, 1.0]]})
    with pytest.raises(InputError, match="finite 3x3 R"):
        rig_from_dict({**d, "T": [float("nan"), 0.0, 0.0]})


def test_bench_truth_with_zero_baseline_is_one_line(tmp_path):
    assert _cli("synth", "scene", tmp_path / "s", "--distance", "0.8", "--width", "96",
                "--height", "72").exit_code == 0
    truth_path = tmp_path / "s" / "truth.json"
    truth = json.loads(truth_path.read_text())
    truth["rig"]["T"] = [0.0, 0.0, 0.0]
    truth_path.write_text(json.dumps(truth))
    res = _cli("bench", tmp_path, "--section", "datasets")
    _refused(res, "baseline |T| of at least 0.1 mm")


# --- the generated table -------------------------------------------------------------------

def test_errors_doc_holds_the_generated_option_table():
    text = DOC.read_text()
    assert START in text and END in text
    body = text.split(START, 1)[1].split(END, 1)[0].strip("\n")
    expected = option_table().strip("\n")
    assert body == expected, ("docs/errors.md's option table is out of date; paste between "
                              "the markers the output of: python -c 'from uwrange.cli.options "
                              "import option_table; print(option_table())'")


def test_option_table_lists_every_numeric_option_with_its_range():
    table = option_table()
    assert "| refract | `--port-distance` | length | above 0 mm to 500 mm |" in table
    assert "| bench | `--modes` | names |" in table
    # no plain float or int option is left without a type with a range
    assert not re.search(r"\| (float|integer) \|  \|", table.replace("`--seed` | integer", ""))


def _typed_params():
    import importlib

    from uwrange.cli import COMMANDS

    for name, (module, attr, _) in COMMANDS.items():
        command = getattr(importlib.import_module(module), attr)
        leaves = command.commands.values() if isinstance(command, click.Group) else [command]
        for leaf in leaves:
            for p in leaf.params:
                if isinstance(p.type, Quantity):
                    yield name, p


def test_every_numeric_option_refuses_nan_and_infinity():
    typed = list(_typed_params())
    assert len(typed) >= 25  # every number of every command
    for name, p in typed:
        for bad in ("nan", "inf", "-inf"):
            with pytest.raises(click.BadParameter):
                p.type.convert(bad, p, None)
        if isinstance(p.default, (int, float, str)):  # the default is inside its own range
            p.type.convert(p.default, p, None)
