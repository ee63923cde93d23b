"""``uwrange calibrate`` / ``refract`` / ``calib-compare``: JSON schema and one-line errors."""

import contextlib
import json
import tempfile
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from test_board import render_board

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE, read_calibration
from uwrange.cli import main

OPENCV_SET = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opencv-stereo-chessboard"

JSON_KEYS = {"views_used", "views_rejected", "rms_px", "per_view_rms_px", "left", "right",
             "baseline_m", "epipolar_error_px", "medium", "water_index", "refraction_model",
             "output"}


def _pairs(folder: Path, n: int, *, size=(320, 240), board=(7, 5)):
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        img, _ = render_board(*board, size=size, angle_deg=5.0 * i)
        cv2.imwrite(str(folder / f"left{i:02d}.png"), img)
        cv2.imwrite(str(folder / f"right{i:02d}.png"), np.roll(img, -8, axis=1))
    return folder


def _run(args, cwd):
    """Invoke in a fresh working folder under ``cwd``; returns the result and its files."""
    work = Path(tempfile.mkdtemp(dir=cwd))
    with contextlib.chdir(work):
        result = CliRunner().invoke(main, args)
    return result, sorted(p.name for p in work.iterdir())


def _assert_clean_error(result, files, pattern):
    assert result.exit_code == 2, result.output
    lines = [ln for ln in result.stderr.splitlines() if ln.startswith("uwrange: error:")]
    assert len(lines) == 1 and pattern in lines[0], result.stderr
    assert "Traceback" not in result.output
    assert DEFAULT_CALIBRATION_FILE not in files         # nothing written


def test_empty_folder(tmp_path):
    (tmp_path / "empty").mkdir()
    r, files = _run(["calibrate", str(tmp_path / "empty"), "--corners", "7x5", "--square", "20mm"],
                    tmp_path)
    _assert_clean_error(r, files, "got none")


def test_unequal_counts(tmp_path):
    d = _pairs(tmp_path / "d", 3)
    (d / "right02.png").unlink()
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "as many left as right")


def test_unreadable_image(tmp_path):
    d = _pairs(tmp_path / "d", 3)
    (d / "left01.png").write_bytes(b"not a png")
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "readable image")


def test_mismatched_sizes(tmp_path):
    d = _pairs(tmp_path / "d", 3)
    img, _ = render_board(7, 5, size=(300, 240))
    cv2.imwrite(str(d / "right01.png"), img)
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "one size")
    img, _ = render_board(7, 5, size=(300, 240))
    cv2.imwrite(str(d / "right01.png"), np.roll(img, -8, axis=1))  # a real pair, not one image
    cv2.imwrite(str(d / "left01.png"), img)
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "expected all images of 320x240")


def test_board_never_found_suggests_size(tmp_path):
    d = _pairs(tmp_path / "d", 2)
    r, files = _run(["calibrate", str(d), "--corners", "8x6", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "did you mean --corners 7x5?")


def test_too_few_views(tmp_path):
    d = _pairs(tmp_path / "d", 3)
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "at least 6 views")


def test_unknown_unit(tmp_path):
    d = _pairs(tmp_path / "d", 1)
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20in"], tmp_path)
    _assert_clean_error(r, files, "unit")
    r, files = _run(["calibrate", str(d), "--corners", "7by5", "--square", "20mm"], tmp_path)
    _assert_clean_error(r, files, "COLSxROWS")


def test_side_by_side_odd_width(tmp_path):
    d = tmp_path / "sbs"
    d.mkdir()
    cv2.imwrite(str(d / "frame0.png"), np.zeros((10, 11), np.uint8))
    r, files = _run(["calibrate", str(d), "--corners", "7x5", "--square", "20mm",
                     "--side-by-side"], tmp_path)
    _assert_clean_error(r, files, "even width")


def test_refract_errors(tmp_path):
    r, _ = _run(["refract", str(tmp_path / "missing.yaml"), "-o", "w.yaml", "--water-index",
                 "1.34"], tmp_path)
    assert r.exit_code == 2 and "no such file" in r.stderr
    r, _ = _run(["refract", "x.yaml", "-o", "w.yaml"], tmp_path)
    assert r.exit_code == 2 and "exactly one" in r.stderr


@pytest.mark.skipif(not OPENCV_SET.is_dir(), reason="../shared/data/opencv-stereo-chessboard absent")
def test_calibrate_refract_compare_end_to_end(tmp_path):
    runner = CliRunner()
    with contextlib.chdir(tmp_path):
        r = runner.invoke(main, ["calibrate", str(OPENCV_SET), "--corners", "9x6", "--square",
                                 "1m", "--json", "--report-dir", "rep", "--jobs", "2"])
        assert r.exit_code == 0, r.output
        summary = json.loads(r.stdout)                # stdout is pure JSON (progress on stderr)
        assert JSON_KEYS <= set(summary)
        assert summary["views_used"] >= 12 and summary["rms_px"]["stereo"] <= 0.35
        assert summary["output"] == DEFAULT_CALIBRATION_FILE
        assert summary["medium"] == "air" and summary["refraction_model"] == "none"
        assert set(summary["left"]) == {"fx", "fy", "cx", "cy", "dist"}
        assert "detecting corners" not in r.stderr    # progress is silent off a terminal
        calib = read_calibration(DEFAULT_CALIBRATION_FILE)
        assert calib.baseline_m == pytest.approx(summary["baseline_m"])
        assert Path("rep/per_view_errors.png").is_file()
        r = runner.invoke(main, ["refract", DEFAULT_CALIBRATION_FILE, "-o", "water.yaml",
                                 "--model", "radial", "--salinity", "35", "--temperature", "20",
                                 "--port-distance", "5mm", "--glass-thickness", "8mm", "--json"])
        assert r.exit_code == 0, r.output
        info = json.loads(r.stdout)
        water = read_calibration("water.yaml")
        assert water.refraction_model == "radial" and info["water_index"] == pytest.approx(
            water.water_index)
        # Delta = (n_w - 1) d + (n_w / n_g - 1) t with d = 5 mm, t = 8 mm, n_g = 1.52.
        n = water.water_index
        assert water.centre_shift_m == pytest.approx((n - 1) * 0.005 + (n / 1.52 - 1) * 0.008)
        r = runner.invoke(main, ["calib-compare", DEFAULT_CALIBRATION_FILE, "water.yaml", "--json"])
        assert r.exit_code == 0, r.output
        assert json.loads(r.stdout)["focal_ratio_left"] == pytest.approx(n)


def test_refract_medium_air_applies_the_plate_shift(tmp_path):
    """A housed camera calibrated in air: only the port's plate shift changes (docs/optics.md §1.4)."""
    from uwrange.calib.file import read_calibration, write_calibration
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_air_calibration

    air = write_calibration(truth_air_calibration(default_rig((320, 240))), tmp_path / "air.yaml")
    out = tmp_path / "housed.yaml"
    res = CliRunner().invoke(main, ["refract", str(air), "-o", str(out), "--medium", "air",
                                    "--port-distance", "5mm", "--glass-thickness", "8mm"])
    assert res.exit_code == 0, res.output
    housed = read_calibration(out)
    # Delta_air = (1/1.52 - 1) * 8 mm = -2.737 mm: the virtual centre is in front of the lens
    assert housed.centre_shift_m == pytest.approx((1 / 1.52 - 1) * 0.008, abs=1e-9)
    assert housed.medium == "air" and housed.refraction_model == "none"
    res = CliRunner().invoke(main, ["refract", str(air), "-o", str(tmp_path / "x.yaml"), "--medium", "air"])
    assert res.exit_code == 2 and "--port-distance" in res.output.strip().splitlines()[-1]
    assert not (tmp_path / "x.yaml").exists()


def test_housed_air_calibration_needs_an_air_calibration():
    from uwrange.calib.water_models import housed_air_calibration
    from uwrange.errors import InputError
    from uwrange.optics.refraction import FlatPort
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_water_calibration

    water = truth_water_calibration(default_rig((320, 240), medium_index=1.34))
    with pytest.raises(InputError, match="in-air calibration"):
        housed_air_calibration(water, FlatPort(0.005, 0.008))
