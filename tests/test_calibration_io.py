"""Calibration file format: round trip, OpenCV readability, errors, ROS and Middlebury."""

import cv2
import numpy as np
import pytest
import yaml

from uwrange.calib.file import (
    DEFAULT_CALIBRATION_FILE,
    read_calibration,
    write_calibration,
)
from uwrange.calib.foreign import read_middlebury_calib, write_ros_camera_info
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.errors import CalibrationFileError, InputError


def make_calibration(model="none", water_index=None, size=(320, 240)):
    """A plausible rig: f = 300 px, 60 mm baseline, 1 degree of relative yaw."""
    K = np.array([[300.0, 0, 161.0], [0, 301.0, 119.0], [0, 0, 1]])
    K2 = K + np.array([[1.0, 0, -2.0], [0, 1.0, 1.5], [0, 0, 0]])
    dist = np.array([-0.12, 0.05, 1e-3, -5e-4, -0.01])
    R, _ = cv2.Rodrigues(np.array([0.002, np.radians(1.0), -0.001]))
    T = np.array([-0.06, 0.0005, 0.001])
    R1, R2, P1, P2, Q = stereo_rectify(K, dist, K2, dist * 0.9, R, T, size,
                                       refraction_model=model, water_index=water_index)
    return StereoCalibration(
        K_left=K, dist_left=dist, K_right=K2, dist_right=dist * 0.9, R=R, T=T, image_size=size,
        medium="air" if model == "none" else "water", refraction_model=model, R1=R1, R2=R2,
        P1=P1, P2=P2, Q=Q, water_index=water_index,
        rms_px={"left": 0.2, "right": 0.21, "stereo": 0.205},
        per_view_rms_px=np.array([[0.2, 0.21, 0.205], [0.19, 0.22, 0.206]]),
        view_names=("v01", "v02"), epipolar_error_px=0.08, source="test rig")


def test_default_name_is_yaml():
    assert DEFAULT_CALIBRATION_FILE.endswith(".yaml")


def test_round_trip_and_opencv_readable(tmp_path):
    calib = make_calibration()
    path = write_calibration(calib, tmp_path / "c.yaml")
    back = read_calibration(path)
    for name in ("K_left", "dist_left", "K_right", "dist_right", "R", "T", "R1", "R2", "P1",
                 "P2", "Q", "per_view_rms_px"):
        # FileStorage writes doubles with 16 significant digits: equal to ~1e-15 relative.
        np.testing.assert_allclose(getattr(back, name), getattr(calib, name), rtol=1e-14, atol=1e-15)
    assert back.image_size == (320, 240)
    assert back.view_names == ("v01", "v02")
    assert back.medium == "air" and back.refraction_model == "none" and back.water_index is None
    assert back.rms_px["stereo"] == pytest.approx(0.205)
    assert back.baseline_m == pytest.approx(np.linalg.norm([-0.06, 0.0005, 0.001]))
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(fs.getNode("K_left").mat(), calib.K_left)
    assert fs.getNode("units").string() == "metres"
    assert fs.getNode("format_version").real() == 1
    fs.release()
    assert [p.name for p in tmp_path.iterdir()] == ["c.yaml"]   # no temp file left behind


def test_round_trip_water_model(tmp_path):
    calib = make_calibration("radial", 1.34).replace(port_distance_m=0.01, port_thickness_m=0.008,
                                                     port_glass_index=1.49, centre_shift_m=0.0021)
    back = read_calibration(write_calibration(calib, tmp_path / "w.yml"))
    assert back.refraction_model == "radial" and back.water_index == pytest.approx(1.34)
    assert back.port_thickness_m == pytest.approx(0.008)
    assert back.centre_shift_m == pytest.approx(0.0021)


def test_write_rejects_bad_suffix(tmp_path):
    with pytest.raises(InputError, match=".yaml"):
        write_calibration(make_calibration(), tmp_path / "c.txt")


def test_dataclass_validation():
    calib = make_calibration()
    with pytest.raises(InputError, match="K_left"):
        calib.replace(K_left=np.eye(2))
    with pytest.raises(InputError, match="distortion"):
        calib.replace(dist_left=np.zeros(3))
    with pytest.raises(InputError, match="refraction model"):
        calib.replace(refraction_model="magic")
    with pytest.raises(InputError, match="water index"):
        calib.replace(refraction_model="radial")
    with pytest.raises(InputError, match="medium"):
        calib.replace(medium="space")
    with pytest.raises(InputError, match="image size"):
        calib.replace(image_size=(0, 10))


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationFileError, match="no such file"):
        read_calibration(tmp_path / "nope.yaml")


def test_truncated_file(tmp_path):
    path = write_calibration(make_calibration(), tmp_path / "c.yaml")
    text = path.read_text()
    cut = tmp_path / "cut.yaml"
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(CalibrationFileError, match="truncated|parse|expected"):
        read_calibration(cut)
    cut.write_text(text[: text.index("end_of_calibration")])
    with pytest.raises(CalibrationFileError, match="truncated"):
        read_calibration(cut)


def test_other_version_and_missing_key_and_foreign_file(tmp_path):
    text = write_calibration(make_calibration(), tmp_path / "c.yaml").read_text()
    other = tmp_path / "v.yaml"
    other.write_text(text.replace("format_version: 1", "format_version: 99"))
    with pytest.raises(CalibrationFileError, match="format_version 1, got 99"):
        read_calibration(other)
    lines = [ln for ln in text.splitlines() if not ln.startswith("medium:")]
    missing = tmp_path / "m.yaml"
    missing.write_text("\n".join(lines) + "\n")
    with pytest.raises(CalibrationFileError, match="'medium'"):
        read_calibration(missing)
    foreign = tmp_path / "f.yaml"
    foreign.write_text("%YAML:1.0\n---\nM1: 3\n")
    with pytest.raises(CalibrationFileError, match="format tag"):
        read_calibration(foreign)
    bad_value = tmp_path / "b.yaml"
    bad_value.write_text(text.replace("refraction_model: none", "refraction_model: magic"))
    with pytest.raises(CalibrationFileError, match="consistent"):
        read_calibration(bad_value)


def test_ros_camera_info(tmp_path):
    calib = make_calibration()
    left, right = write_ros_camera_info(calib, tmp_path / "left.yaml", tmp_path / "right.yaml")
    info = yaml.safe_load(left.read_text())
    assert info["image_width"] == 320 and info["distortion_model"] == "plumb_bob"
    np.testing.assert_allclose(np.reshape(info["camera_matrix"]["data"], (3, 3)), calib.K_left)
    np.testing.assert_allclose(np.reshape(info["projection_matrix"]["data"], (3, 4)), calib.P1)
    info_r = yaml.safe_load(right.read_text())
    np.testing.assert_allclose(np.reshape(info_r["rectification_matrix"]["data"], (3, 3)), calib.R2)
    with pytest.raises(CalibrationFileError, match="ROS export"):
        write_ros_camera_info(make_calibration("radial", 1.34), tmp_path / "a", tmp_path / "b")


MIDDLEBURY = """cam0=[3997.684 0 1176.728; 0 3997.684 1011.728; 0 0 1]
cam1=[3997.684 0 1307.839; 0 3997.684 1011.728; 0 0 1]
doffs=131.111
baseline=193.001
width=2964
height=1988
ndisp=280
isint=0
vmin=31
vmax=257
dyavg=0.918
dymax=1.516
"""


def test_middlebury_calib(tmp_path):
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    for calib in (read_middlebury_calib(path), read_calibration(path)):
        assert calib.prerectified and calib.doffs_px == pytest.approx(131.111)
        assert calib.baseline_m == pytest.approx(0.193001)
        assert calib.image_size == (2964, 1988)
        # Q reprojects (u, v, d) to Z = f B / (d + doffs) (Middlebury's definition).
        d = 100.0
        X = calib.Q @ np.array([1500.0, 900.0, d, 1.0])
        assert X[2] / X[3] == pytest.approx(3997.684 * 193.001e-3 / (d + 131.111), rel=1e-12)
    path.write_text(MIDDLEBURY.replace("doffs=131.111\n", ""))
    with pytest.raises(CalibrationFileError, match="'doffs'"):
        read_calibration(path)
    path.write_text(MIDDLEBURY.replace("cam1=[3997.684 0", "cam1=[3997.684"))
    with pytest.raises(CalibrationFileError, match="9 numbers"):
        read_middlebury_calib(path)
    with pytest.raises(CalibrationFileError, match="no such file"):
        read_middlebury_calib(tmp_path / "missing.txt")


def test_prerectified_calibration_is_one_construction(tmp_path):
    # Middlebury's calib.txt, KITTI's P_rect rows and any other rectified pair are built by one
    # function; Q is RectifiedGeometry.to_q of the same numbers, and build_rectification reads
    # the geometry back unchanged.
    from uwrange.calib.foreign import prerectified_calibration
    from uwrange.calib.rectification import RectifiedGeometry, build_rectification

    K0 = np.array([[3997.684, 0, 1176.728], [0, 3997.684, 1011.728], [0, 0, 1]])
    K1 = np.array([[3997.684, 0, 1307.839], [0, 3997.684, 1011.728], [0, 0, 1]])
    path = tmp_path / "calib.txt"
    path.write_text(MIDDLEBURY)
    mb = read_middlebury_calib(path)
    made = prerectified_calibration(K0, K1, 0.193001, (2964, 1988), doffs_px=131.111)
    for name in ("K_left", "K_right", "R", "T", "R1", "R2", "P1", "P2", "Q"):
        np.testing.assert_array_equal(getattr(made, name), getattr(mb, name), err_msg=name)
    # P2[0, 3] = -f B; Q[3] = (0, 0, 1/B, doffs/B) (OpenCV's convention, Middlebury's doffs).
    assert made.P2[0, 3] == pytest.approx(-3997.684 * 0.193001, rel=1e-15)
    np.testing.assert_allclose(made.Q[3], [0, 0, 1 / 0.193001, 131.111 / 0.193001], rtol=1e-15)
    geometry = RectifiedGeometry(3997.684, 1176.728, 1011.728, 0.193001, 131.111)
    np.testing.assert_array_equal(made.Q, geometry.to_q())
    rect = build_rectification(made)
    assert rect.geometry.baseline_m == pytest.approx(0.193001, rel=1e-15)
    assert (rect.focal_px, rect.principal_point_px, rect.doffs_px) == (
        3997.684, (1176.728, 1011.728), 131.111)
    assert not rect.right_is_left
    # Without doffs (KITTI) it is the principal point difference, 1307.839 - 1176.728.
    assert prerectified_calibration(K0, K1, 0.193001, (2964, 1988)).doffs_px == pytest.approx(
        131.111, abs=1e-9)
    with pytest.raises(InputError, match="baseline_m > 0"):
        prerectified_calibration(K0, K1, 0.0, (2964, 1988))
    with pytest.raises(InputError, match="3x3"):
        prerectified_calibration(K0[:2], K1, 0.1, (2964, 1988))
    path.write_text(MIDDLEBURY.replace("baseline=193.001", "baseline=0"))
    with pytest.raises(CalibrationFileError, match="usable rectified pair"):
        read_middlebury_calib(path)


def test_rectification_baseline_is_a_positive_length():
    # A rig calibrated with left and right swapped has P2[0, 3] > 0: the geometry keeps the
    # length (no caller takes abs()) and says which side is left.
    from uwrange.calib.rectification import build_rectification

    calib = make_calibration()
    normal = build_rectification(calib)
    assert normal.baseline_m == pytest.approx(-calib.P2[0, 3] / calib.P2[0, 0], rel=1e-15)
    assert normal.baseline_m == pytest.approx(0.06, rel=0.01) and not normal.right_is_left
    P2 = calib.P2.copy()
    P2[0, 3] = -P2[0, 3]
    swapped = build_rectification(calib.replace(P2=P2))
    assert swapped.baseline_m == normal.baseline_m and swapped.right_is_left
    # The geometry carries R1^T (rectified -> physical left camera frame).
    np.testing.assert_allclose(np.reshape(normal.geometry.rectified_to_camera, (3, 3)), calib.R1.T,
                               atol=1e-15)
