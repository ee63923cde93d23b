"""The calibrated depths (uwrange.calib.volume): the boards' depth range a calibration
records, its file key, and the flag ``length``, ``points`` and ``measure`` give a
measurement outside it."""

import json

import numpy as np
import pytest
from click.testing import CliRunner
from conftest import exact_views, require
from test_calibration_io import make_calibration

from uwrange.calib.board import BoardSpec
from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.volume import (
    FARTHER,
    INSIDE,
    NEARER,
    board_depth_line,
    board_depth_range_m,
    depth_position,
)
from uwrange.calib.zhang import calibrate_views
from uwrange.cli import main
from uwrange.errors import CalibrationFileError, InputError

BOARD = BoardSpec(10, 7, 0.022)


def _truth_range_m(truth: dict) -> tuple[float, float]:
    """The corners' depths from the rendered set's true board poses."""
    obj = BOARD.object_points()
    z = np.concatenate([(obj @ np.array(v["pose"]["R"]).T + np.array(v["pose"]["t"]))[:, 2]
                        for v in truth["views"]])
    return float(z.min()), float(z.max())


def test_a_zhang_calibration_records_the_boards_true_depths(calib_data):
    truth = json.loads(require(calib_data.parent / "water" / "truth.json").read_text())
    near, far = _truth_range_m(truth)
    # The true poses put the 23 water views' corners at 0.591-1.084 m.
    assert 0.55 < near < 0.65 and 1.0 < far < 1.15
    calib = calibrate_views(exact_views(BOARD, truth), medium="water",
                            water_index=1.34).calibration
    # From the exact corners the in-water pinhole's poses are the true ones to 0.2 % (the
    # pinhole's misfit of the port at these depths: 0.0011 / 0.0013 m measured).
    assert calib.board_depth_m == pytest.approx((near, far), rel=0.004)
    assert "boards at 0.59-1.08 m" in board_depth_line(calib)


def test_the_range_is_the_extreme_corner_depths():
    obj = [np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]])] * 2
    rvecs = [np.zeros(3), np.array([0.0, np.pi / 2, 0.0])]   # the second board turned edge-on
    tvecs = [np.array([0.0, 0.0, 0.5]), np.array([0.0, 0.0, 0.9])]
    # Turned 90 degrees about y, the board's x axis points along -z: 0.9 - 0.1 = 0.8 m.
    assert board_depth_range_m(obj, rvecs, tvecs) == pytest.approx((0.5, 0.9))


@pytest.mark.parametrize("obj, rvecs, tvecs, message", [
    ([], [], [], "at least one view"),
    ([np.zeros((4, 3))], [np.zeros(3)] * 2, [np.ones(3)], "one pose per view"),
    ([np.zeros((4, 3))], [np.zeros(3)], [np.array([0.0, 0.0, -1.0])], "in front of the camera"),
])
def test_the_range_refuses_what_has_none(obj, rvecs, tvecs, message):
    with pytest.raises(InputError, match=message):
        board_depth_range_m(obj, rvecs, tvecs)


def test_where_a_depth_lies():
    assert depth_position(0.4, (0.5, 1.0)) == NEARER
    assert depth_position(0.5, (0.5, 1.0)) == INSIDE
    assert depth_position(1.0, (0.5, 1.0)) == INSIDE
    assert depth_position(2.0, (0.5, 1.0)) == FARTHER
    assert depth_position(2.0, None) is None
    assert depth_position(float("nan"), (0.5, 1.0)) is None
    assert depth_position(None, (0.5, 1.0)) is None


def test_the_file_keeps_the_range_and_reads_files_without_it(tmp_path):
    calib = make_calibration().replace(board_depth_m=(0.45, 1.25))
    back = read_calibration(write_calibration(calib, tmp_path / "c.yaml"))
    assert back.board_depth_m == pytest.approx((0.45, 1.25), rel=1e-12)
    old = read_calibration(write_calibration(make_calibration(), tmp_path / "old.yaml"))
    assert old.board_depth_m is None


def test_a_range_that_is_not_one_is_refused(tmp_path):
    with pytest.raises(InputError, match="0 < near <= far"):
        make_calibration().replace(board_depth_m=(1.2, 0.5))
    path = write_calibration(make_calibration().replace(board_depth_m=(0.5, 1.2)),
                             tmp_path / "c.yaml")
    text = path.read_text()
    start = text.index("board_depth_m")
    bad = text[:start] + text[start:].replace("data: [ 0.5, 1.2 ]", "data: [ -0.5, 1.2 ]", 1)
    assert bad != text
    path.write_text(bad)
    with pytest.raises(CalibrationFileError, match="board depths"):
        read_calibration(path)


@pytest.fixture(scope="module")
def case():
    import points_cases as pc

    c = pc.panel_case()
    uv = pc.interior_pixels(c["ids"] == 1, 2, seed=1)
    return {**c, "uv": uv, "pair": [str(c["dir"] / "left.png"), str(c["dir"] / "right.png")]}


def _length(case, calib_path, *extra):
    ends = [f"{p[0]:.2f},{p[1]:.2f}" for p in case["uv"]]
    return CliRunner().invoke(main, ["length", *case["pair"], "--calib", str(calib_path),
                                     "--min-distance", "0.3", "--max-distance", "3",
                                     "--from", ends[0], "--to", ends[1], *extra])


@pytest.mark.parametrize("depths, expected", [((0.3, 0.45), FARTHER), ((0.45, 0.9), INSIDE),
                                              ((0.9, 1.5), NEARER), (None, None)])
def test_length_says_where_its_ends_lie_and_warns_outside(case, tmp_path, depths, expected):
    calib = read_calibration(case["calib"]).replace(board_depth_m=depths)
    path = write_calibration(calib, tmp_path / "c.yaml")
    res = _length(case, path, "--json")
    assert res.exit_code == 0, res.output
    (m,) = json.loads(res.stdout)["lengths"]
    # The panel's ends lie at 0.52-0.68 m (0.6 m at its centre, turned 30 degrees).
    assert [e["calibrated_depths"] for e in m["ends"]] == [expected, expected]
    warned = "outside the depths of the calibration's boards" in res.stderr
    assert warned == (expected in (NEARER, FARTHER))
    # Informational only: the rules and the interval are the same either way.
    assert m["checks"]["accepted"]


def test_measure_says_where_its_target_lies(tmp_path_factory):
    from conftest import water_scene

    s = water_scene(tmp_path_factory.mktemp("volume"))
    calib = read_calibration(s["calib"]).replace(board_depth_m=(0.3, 0.5))
    path = write_calibration(calib, s["root"] / "boards.yaml")
    args = ["measure", str(s["left"]), str(s["right"]), "--calib", str(path), "--mask",
            str(s["mask"]), "--quiet"]
    res = CliRunner().invoke(main, [*args, "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["calibration"]["board_depth_m"] == pytest.approx([0.3, 0.5])
    # The pipe lies at 0.7 m, beyond boards at 0.3-0.5 m.
    assert [t["calibrated_depths"] for t in doc["targets"]] == [FARTHER]
    out = s["root"] / "out"
    text = CliRunner().invoke(main, [*args, "--out", str(out)])
    assert text.exit_code == 0, text.output
    assert ("note: target 1 lies farther than the calibration's boards (0.30-0.50 m)"
            in text.stdout)
    page = (out / "report.html").read_text(encoding="utf-8")
    assert "boards&#x27; depths (m)" in page or "boards' depths (m)" in page
    assert "0.30-0.50" in page and "farther" in page
