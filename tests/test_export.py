"""uwrange export: ROS camera_info read back as sensor_msgs/CameraInfo, the other formats, refusals."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import yaml
from click.testing import CliRunner

from test_report import synthetic_views
from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.foreign import export_calibration, read_middlebury_calib, ros_camera_info_documents
from uwrange.calib.water_models import derive_water_calibration
from uwrange.calib.zhang import calibrate_views
from uwrange.cli import main
from uwrange.errors import CalibrationFileError, InputError

#: sensor_msgs/CameraInfo as camera_calibration_parsers writes it: key -> (rows, cols).
CAMERA_INFO_SHAPES = {"camera_matrix": (3, 3), "rectification_matrix": (3, 3),
                      "projection_matrix": (3, 4)}


@pytest.fixture(scope="module")
def calib():
    return calibrate_views(synthetic_views(0.1, seed=7), prune_k=None).calibration


@pytest.fixture(scope="module")
def calib_file(calib, tmp_path_factory):
    return write_calibration(calib, tmp_path_factory.mktemp("c") / "calib.yaml")


def test_ros_export_reads_back_as_camera_info(calib_file, tmp_path):
    r = CliRunner().invoke(main, ["export", str(calib_file), "--to", "ros", "-o", str(tmp_path / "ros")])
    assert r.exit_code == 0, r.output
    calib = read_calibration(calib_file)
    docs = {}
    for side in ("left", "right"):
        doc = yaml.safe_load((tmp_path / "ros" / f"{side}.yaml").read_text())
        assert set(doc) == {"image_width", "image_height", "camera_name", "camera_matrix",
                            "distortion_model", "distortion_coefficients",
                            "rectification_matrix", "projection_matrix"}
        assert (doc["image_width"], doc["image_height"]) == calib.image_size
        assert doc["camera_name"] == side and doc["distortion_model"] == "plumb_bob"
        for key, shape in CAMERA_INFO_SHAPES.items():
            assert (doc[key]["rows"], doc[key]["cols"]) == shape
            assert len(doc[key]["data"]) == shape[0] * shape[1]
        assert (doc["distortion_coefficients"]["rows"], doc["distortion_coefficients"]["cols"]) == (1, 5)
        docs[side] = {k: np.array(doc[k]["data"]).reshape(s) for k, s in CAMERA_INFO_SHAPES.items()}
    np.testing.assert_array_equal(docs["left"]["camera_matrix"], calib.K_left)
    P1, P2 = docs["left"]["projection_matrix"], docs["right"]["projection_matrix"]
    assert P1[0, 3] == 0.0
    # ROS: Tx = P2[0, 3] = -f B, so -Tx / f is the baseline (stereo_image_proc's Z = -Tx / d).
    assert -P2[0, 3] / P2[0, 0] == pytest.approx(calib.baseline_m, rel=1e-9)
    assert P2[0, 0] == P1[0, 0] and P2[1, 3] == 0.0


def test_other_formats(calib, tmp_path):
    paths = export_calibration(calib, "opencv", tmp_path / "cv")
    assert [p.name for p in paths] == ["intrinsics.yml", "extrinsics.yml"]
    fs = cv2.FileStorage(str(paths[0]), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("M1").mat(), calib.K_left)
    fs = cv2.FileStorage(str(paths[1]), cv2.FILE_STORAGE_READ)
    np.testing.assert_array_equal(fs.getNode("P2").mat(), calib.P2)
    np.testing.assert_array_equal(fs.getNode("T").mat().ravel(), calib.T)
    (mb,) = export_calibration(calib, "middlebury", tmp_path / "mb")
    back = read_middlebury_calib(mb)
    assert back.baseline_m == pytest.approx(calib.baseline_m, rel=1e-12)
    assert back.P1[0, 0] == calib.P1[0, 0] and back.doffs_px == calib.P2[0, 2] - calib.P1[0, 2]
    (js,) = export_calibration(calib, "json", tmp_path / "js")
    doc = json.loads(js.read_text())
    assert doc["format"] == "uwrange-calibration-json/1"
    assert np.array(doc["P2"]).shape == (3, 4) and doc["baseline_m"] == calib.baseline_m


def test_paraxial_exports_its_effective_lens_radial_is_refused(calib, tmp_path):
    par = derive_water_calibration(calib, model="paraxial", water_index=1.34)
    docs = ros_camera_info_documents(par)
    K = np.array(docs["left.yaml"]["camera_matrix"]["data"]).reshape(3, 3)
    assert K[0, 0] == pytest.approx(1.34 * calib.K_left[0, 0], rel=1e-12)
    rad = derive_water_calibration(calib, model="radial", water_index=1.34)
    for to in ("ros", "opencv"):
        with pytest.raises(CalibrationFileError, match="Snell"):
            export_calibration(rad, to, tmp_path / to)
    assert not any(tmp_path.iterdir())
    export_calibration(rad, "middlebury", tmp_path / "mb")        # rectified: a pinhole pair
    shifted = rad.replace(centre_shift_m=0.004)
    with pytest.raises(CalibrationFileError, match="centre shift"):
        export_calibration(shifted, "middlebury", tmp_path / "mb2")


def test_ros_refuses_more_than_8_nonzero_coefficients(calib):
    d = np.zeros(14)
    d[:5] = calib.dist_left
    assert ros_camera_info_documents(calib.replace(dist_left=d))["left.yaml"][
        "distortion_model"] == "rational_polynomial"            # zero extras: exact in 8
    d[9] = 1e-3
    with pytest.raises(CalibrationFileError, match="at most 8 distortion"):
        ros_camera_info_documents(calib.replace(dist_left=d))


def test_bad_input_one_line_exit_2_nothing_written(calib_file, tmp_path):
    runner = CliRunner()
    not_calib = tmp_path / "notes.yaml"
    not_calib.write_text("hello: world\n")
    blocker = tmp_path / "blocker"
    blocker.write_text("x")
    cases = [
        (["export", str(not_calib), "--to", "ros", "-o", str(tmp_path / "o1")], "calibration"),
        (["export", str(calib_file), "--to", "kalibr", "-o", str(tmp_path / "o2")], "--to"),
        (["export", str(calib_file), "--to", "ros", "-o", str(blocker / "sub")], "below the file"),
        (["export", str(calib_file), "--to", "json", "-o", str(blocker)], "a file"),
    ]
    before = sorted(tmp_path.iterdir())
    for args, words in cases:
        r = runner.invoke(main, args)
        assert r.exit_code == 2, (args, r.output)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("uwrange: error:") and words in lines[0]
        assert r.stdout == ""
    assert sorted(tmp_path.iterdir()) == before and blocker.read_text() == "x"
    with pytest.raises(InputError, match="export format"):
        export_calibration(read_calibration(calib_file), "kalibr", tmp_path / "o3")
