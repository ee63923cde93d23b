"""``uwrange length`` and ``uwrange points`` end to end (uwrange.cli.points) on the rendered
panel of tests/points_cases.py with the rig's true calibration: the JSON schema of issue 24,
the output folder, points files over a pair and a folder sequence, and every exit status."""

import json
import shutil

import cv2
import numpy as np
import points_cases as pc
import pytest
from click.testing import CliRunner

from uwrange.cli import main

#: The keys issue 24 names for a length and for each of its ends.
LENGTH_KEYS = {"length_m", "length_uncertainty_m", "uncertainty_confidence", "direction_deg",
               "checks", "ends"}
END_KEYS = {"left_uv", "right_uv", "xyz_m", "range_m", "match_score", "miss_m"}


@pytest.fixture(scope="module")
def case():
    c = pc.panel_case()
    uv = pc.interior_pixels(c["ids"] == 1, 6, seed=1)
    xyz, right = pc.truth_points(uv, c["depth"])
    return {**c, "uv": uv, "xyz": xyz, "right_uv": right,
            "pair": [str(c["dir"] / "left.png"), str(c["dir"] / "right.png")]}


def _run(case, command, *args):
    return CliRunner().invoke(main, [command, *case["pair"], "--calib", str(case["calib"]),
                                     "--min-distance", "0.3", "--max-distance", "3",
                                     *map(str, args)])


def _uv(p):
    return f"{p[0]:.2f},{p[1]:.2f}"


def test_length_json_has_the_issues_schema_and_the_true_length(case):
    res = _run(case, "length", "--from", _uv(case["uv"][0]), "--to", _uv(case["uv"][1]), "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    (m,) = doc["lengths"]
    assert LENGTH_KEYS <= set(m) and set(m["checks"]) == {"accepted", "reasons"}
    assert len(m["ends"]) == 2 and all(END_KEYS <= set(e) for e in m["ends"])
    truth = np.linalg.norm(case["xyz"][0] - case["xyz"][1])
    # Measured -0.21 % (0.3 mm of 140 mm): the found right points are 0.05 and 0.03 px off,
    # 0.45 and 0.26 mm of depth at 0.6 m on this 640x480 rig; the interval is 1.0 %.
    assert abs(m["length_m"] - truth) < 0.005 * truth and m["checks"]["accepted"]
    assert m["uncertainty_confidence"] == 0.95 and 0 < m["length_uncertainty_m"] < 0.02 * truth
    assert all(e["right_found"] and e["match_score"] > 0.9 for e in m["ends"])
    # The rig's true calibration carries no covariance: the error model's terms, said so.
    assert m["uncertainty_basis"] == "error model (no covariance in the calibration file)"
    assert all(0 < e["match_sigma_px"] < 0.25 for e in m["ends"])


def test_length_out_folder_keeps_other_files(case, tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine")
    res = _run(case, "length", "--from", _uv(case["uv"][0]), "--to", _uv(case["uv"][1]),
               "--out", out)
    assert res.exit_code == 0, res.output
    assert "accepted" in res.stdout and "length" in res.stdout
    assert sorted(p.name for p in out.iterdir()) == ["lengths.csv", "lengths.jsonl", "notes.txt",
                                                     "overlay.png", "result.json"]
    assert (out / "notes.txt").read_text() == "mine"
    doc = json.loads((out / "result.json").read_text())
    assert doc["lengths"][0]["length_m"] > 0
    overlay = cv2.imread(str(out / "overlay.png"))
    assert overlay.shape == case["left"].shape and not np.array_equal(overlay, case["left"])
    assert len((out / "lengths.csv").read_text().splitlines()) == 2


def test_given_right_points_and_points_command(case):
    args = ["--from", _uv(case["uv"][2]), "--to", _uv(case["uv"][3]),
            "--from-right", _uv(case["right_uv"][2]), "--to-right", _uv(case["right_uv"][3]),
            "--json"]
    res = _run(case, "length", *args)
    assert res.exit_code == 0, res.output
    ends = json.loads(res.stdout)["lengths"][0]["ends"]
    assert not ends[0]["right_found"] and abs(ends[0]["epipolar_residual_px"]) < 0.05
    res = _run(case, "points", "--point", _uv(case["uv"][4]), "--point", _uv(case["uv"][5]),
               "--json")
    assert res.exit_code == 0, res.output
    pts = json.loads(res.stdout)["points"]
    assert len(pts) == 2 and all(END_KEYS <= set(p) for p in pts)
    err = np.linalg.norm(np.array([p["xyz_m"] for p in pts]) - case["xyz"][4:6], axis=1)
    assert err.max() < 0.002


def test_points_file_bad_rows_are_reported_and_the_rest_measured(case, tmp_path):
    f = tmp_path / "lengths.csv"
    a, b, c, d = (_uv(p).split(",") for p in case["uv"][:4])
    f.write_text("frame,label,from_u,from_v,to_u,to_v\n"
                 f"0,one,{a[0]},{a[1]},{b[0]},{b[1]}\n"
                 "0,typo,12,zz,40,50\n"
                 f"0,two,{c[0]},{c[1]},{d[0]},{d[1]}\n"
                 "0,outside,10,10,900,50\n"
                 f"5,missing frame,{a[0]},{a[1]},{b[0]},{b[1]}\n")
    res = _run(case, "length", "--points", f, "--json", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert [m["label"] for m in doc["lengths"]] == ["one", "two"]
    assert len(doc["errors"]) == 3 and "line 3:" in doc["errors"][0]
    warnings = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange: warning:")]
    assert len(warnings) == 3 and "inside the 640x480 image" in res.stderr
    assert "expected frame 5 in the sequence" in res.stderr
    assert len((tmp_path / "o" / "lengths.csv").read_text().splitlines()) == 3


def test_a_folder_sequence_and_a_viame_file(case, tmp_path):
    for side in ("left", "right"):
        (tmp_path / side).mkdir()
        for k in range(2):
            shutil.copy(case["dir"] / f"{side}.png", tmp_path / side / f"{k:04d}.png")
    u = case["uv"]
    f = tmp_path / "dive.csv"
    f.write_text("# 1: Detection or Track-id,2: Video or Image Identifier,3: Unique Frame\n"
                 f"0,0000.png,0,0,0,10,10,1,-1,panel,1,(kp) head {u[0][0]} {u[0][1]},"
                 f"(kp) tail {u[1][0]} {u[1][1]}\n"
                 f"1,0001.png,1,0,0,10,10,1,-1,panel,1,(kp) head {u[2][0]} {u[2][1]},"
                 f"(kp) tail {u[3][0]} {u[3][1]}\n")
    res = CliRunner().invoke(main, ["length", str(tmp_path / "left"), str(tmp_path / "right"),
                                    "--calib", str(case["calib"]), "--points", str(f),
                                    "--min-distance", "0.3", "--max-distance", "3", "--json",
                                    "--out", str(tmp_path / "o")])
    assert res.exit_code == 0, res.output
    lengths = json.loads(res.stdout)["lengths"]
    assert [(m["frame"], m["label"]) for m in lengths] == [(0, "0:panel"), (1, "1:panel")]
    truth = np.linalg.norm(case["xyz"][2] - case["xyz"][3])
    assert abs(lengths[1]["length_m"] - truth) < 0.005 * truth      # measured +0.06 %
    assert {p.name for p in (tmp_path / "o").iterdir()} >= {"overlay_000000.png",
                                                           "overlay_000001.png"}


def _dive_line(track, name, frame, head, tail):
    return (f"{track},{name},{frame},0,0,10,10,1,-1,panel,1,(kp) head {head[0]} {head[1]},"
            f"(kp) tail {tail[0]} {tail[1]}\n")


def test_a_viame_file_with_the_right_cameras_file(case, tmp_path):
    """Track 0 has its right ends in the right camera's file (the truth, exact), track 1 has
    none (found), track 5 is in the right file only (an error)."""
    u, r = case["uv"], case["right_uv"]
    left, right = tmp_path / "left.csv", tmp_path / "right.csv"
    left.write_text(_dive_line(0, "l.png", 0, u[0], u[1]) + _dive_line(1, "l.png", 0, u[2], u[3]))
    right.write_text(_dive_line(0, "r.png", 0, r[0], r[1]) + _dive_line(5, "r.png", 0, r[4], r[5]))
    res = _run(case, "length", "--points", left, "--points-right", right, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    given, found = doc["lengths"]
    assert [e["right_found"] for e in given["ends"]] == [False, False]
    assert np.allclose([e["right_uv"] for e in given["ends"]], r[:2], atol=1e-9)
    assert [e["right_found"] for e in found["ends"]] == [True, True]
    for m, (a, b) in ((given, (0, 1)), (found, (2, 3))):
        truth = np.linalg.norm(case["xyz"][a] - case["xyz"][b])
        # Exact right points: the rig's own calibration reads the truth within 0.1 % (the
        # left points are exact too); found ones within 0.5 % (the test above).
        assert abs(m["length_m"] - truth) < (0.001 if m is given else 0.005) * truth
    assert len(doc["errors"]) == 1 and doc["errors"][0].startswith("right line 2: ")
    assert "to have track 5 on frame 0" in doc["errors"][0]


def test_points_right_needs_a_viame_points_file(case, tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("frame,label,from_u,from_v,to_u,to_v\n0,a,300,200,320,220\n")
    res = _run(case, "length", "--points", f, "--points-right", f)
    _refused = res.exit_code == 2 and "VIAME/DIVE --points file (its detections are paired" \
        in res.stderr
    assert _refused, res.output
    res = _run(case, "length", "--from", "300,200", "--to", "320,220", "--points-right", f)
    assert res.exit_code == 2 and "give the right ends with --from-right/--to-right" \
        in res.stderr, res.output


def test_a_labelme_file(case, tmp_path):
    u = case["uv"]
    f = tmp_path / "left.json"
    f.write_text(json.dumps({"shapes": [
        {"label": "span", "points": [list(u[0]), list(u[1])], "shape_type": "line"},
        {"label": "mark", "points": [list(u[2])], "shape_type": "point"}]}))
    res = _run(case, "length", "--points", f, "--json")
    assert res.exit_code == 0, res.output
    (m,) = json.loads(res.stdout)["lengths"]
    assert m["label"] == "span" and m["checks"]["accepted"]
    res = _run(case, "points", "--points", f, "--json")
    assert res.exit_code == 0 and json.loads(res.stdout)["points"][0]["label"] == "mark"


def test_points_file_for_points(case, tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("frame,label,u,v\n" + "".join(f"0,p{i},{p[0]},{p[1]}\n"
                                               for i, p in enumerate(case["uv"][:3])))
    res = _run(case, "points", "--points", f, "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    assert res.stdout.count("accepted") == 3
    assert {p.name for p in (tmp_path / "o").iterdir()} == {"points.csv", "points.jsonl",
                                                           "overlay.png", "result.json"}


@pytest.mark.parametrize("command, args, message", [
    ("length", ["--from", "700,10", "--to", "10,10"], "inside the 640x480 image"),
    ("length", ["--from", "nan,10", "--to", "10,10"], "finite numbers"),
    ("length", ["--from", "10,10"], "neither (or one end only)"),
    ("length", ["--from", "10,10", "--to", "20,20", "--points", "x.csv"], "got both"),
    ("length", ["--points", "nowhere.csv"], "a points file at nowhere.csv"),
    ("length", ["--from", "10,10", "--to", "20,20", "--min-distance", "2", "--max-distance",
                "1"], "--max-distance > --min-distance"),
    ("length", ["--from", "10,10", "--to", "20,20", "--max-range", "-1"], "max_range_m"),
    ("length", ["--from", "10,10", "--to", "20,20", "--frame", "3"], "--frame 3 in the sequence"),
    ("points", [], "--point U,V (repeatable) or --points FILE, got neither"),
    ("points", ["--point", "10,10", "--right", "1,1", "--right", "2,2"], "one --right per --point"),
    ("points", ["--point", "10,x"], "--point as 2 comma-separated numbers"),
    ("points", ["--point", "10,10", "--frame", "2"], "--frame 2 in the sequence"),
])
def test_bad_input_is_one_line_and_exit_2(case, command, args, message):
    res = _run(case, command, *args)
    assert res.exit_code == 2, res.output
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("uwrange:")]
    assert len(lines) == 1 and message in lines[0], res.stderr


def test_a_right_point_off_the_epipolar_line_is_exit_2(case, tmp_path):
    moved = case["right_uv"][2] + [0.0, 4.0]
    for command, args in (("length", ["--from", _uv(case["uv"][2]), "--to", _uv(case["uv"][3]),
                                      "--from-right", _uv(moved)]),
                          ("points", ["--point", _uv(case["uv"][2]), "--right", _uv(moved)])):
        res = _run(case, command, *args, "--out", tmp_path / command)
        assert res.exit_code == 2 and "off" not in res.stdout
        assert "px of the epipolar line" in res.stderr and "got +3.9" in res.stderr
        assert not (tmp_path / command).exists()          # nothing half-written


def test_side_by_side_needs_one_source(case):
    res = _run(case, "length", "--from", "10,10", "--to", "20,20", "--side-by-side")
    assert res.exit_code == 2 and "got both" in res.stderr


def test_nothing_measurable_is_exit_1(case, tmp_path):
    """Both ends on open water (textureless): no length; exit 1, no output folder."""
    res = _run(case, "length", "--from", "600,20", "--to", "620,30", "--out", tmp_path / "o")
    assert res.exit_code == 1
    assert "at least one measurable length" in res.stderr and "textureless" in res.stderr
    assert not (tmp_path / "o").exists()
    res = _run(case, "points", "--point", "600,20")
    assert res.exit_code == 1 and "measurable point" in res.stderr


def test_help_ends_with_examples():
    for command in ("length", "points"):
        res = CliRunner().invoke(main, [command, "--help"])
        assert res.exit_code == 0 and "Examples:" in res.stdout
        assert res.stdout.index("Examples:") > res.stdout.index("--help")


def test_a_coco_keypoints_file(case, tmp_path):
    u = case["uv"]
    f = tmp_path / "person_keypoints.json"
    f.write_text(json.dumps({
        "images": [{"id": 1, "file_name": "left.png", "width": 640, "height": 480}],
        "categories": [{"id": 1, "name": "panel", "keypoints": ["a", "b"], "skeleton": [[1, 2]]}],
        "annotations": [
            {"id": 5, "image_id": 1, "category_id": 1, "num_keypoints": 2,
             "keypoints": [*u[2], 2, *u[3], 2]},
            {"id": 6, "image_id": 1, "category_id": 1, "num_keypoints": 1,
             "keypoints": [*u[0], 2, *u[1], 1]}]}))
    res = _run(case, "length", "--points", f, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    (m,) = doc["lengths"]
    truth = np.linalg.norm(case["xyz"][2] - case["xyz"][3])
    assert m["label"] == "5:panel:a-b" and abs(m["length_m"] - truth) < 0.005 * truth
    assert len(doc["errors"]) == 1 and "annotation 2:" in doc["errors"][0]
    res = _run(case, "points", "--points", f, "--json")
    assert res.exit_code == 0, res.output
    assert [p["label"] for p in json.loads(res.stdout)["points"]] == ["5:panel:a", "5:panel:b",
                                                                     "6:panel:a"]
