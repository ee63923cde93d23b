"""Calibrations from other tools (``uwrange import``): known answers and bad input.

Each format: the bundled rig's true calibration (``calib_data/scenes/air_0.87/truth.json``)
written in that format and read back ranges the same points to 1e-6 relative (depth from the
raw pixels of points 0.3-3 m away, through each calibration's own rectification). DLT: a
distortion-free rig's projection matrices, in DLTdv's pixel convention and in mm, triangulate
the rig's points to 1e-6. OpenCV: the published ``stereo_calib`` sample files (../shared).
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import scipy.io
import yaml
from click.testing import CliRunner
from conftest import CALIB_DATA, SHARED_DATA, require

from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.foreign import export_calibration
from uwrange.calib.imports import import_calibration
from uwrange.calib.imports.dlt import decompose_projection
from uwrange.calib.rectification import rectify_points, stereo_rectify
from uwrange.cli import main
from uwrange.errors import CalibrationFileError, InputError
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration


@pytest.fixture(scope="module")
def known():
    truth = json.loads(require(CALIB_DATA / "scenes" / "air_0.87" / "truth.json").read_text())
    return truth_air_calibration(rig_from_dict(truth["rig"]))


def _points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.3, 3.0, n)
    return np.stack([rng.uniform(-0.4, 0.4, n) * z, rng.uniform(-0.3, 0.3, n) * z, z], axis=1)


def _raw_pixels(calib, X):
    zero = np.zeros(3)
    left = cv2.projectPoints(X.reshape(-1, 1, 3), zero, zero, calib.K_left, calib.dist_left)[0]
    right = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(calib.R)[0], calib.T,
                              calib.K_right, calib.dist_right)[0]
    return left.reshape(-1, 2), right.reshape(-1, 2)


def _depth(calib, left_px, right_px):
    """Depth from raw pixels through the calibration's rectification: Z = f B / (d + doffs)."""
    ul = rectify_points(left_px, calib, "left")
    ur = rectify_points(right_px, calib, "right")
    f, b = calib.P1[0, 0], -calib.P2[0, 3] / calib.P2[0, 0]
    # depth of the rectified frame, rotated back to the left camera's z
    Zr = f * b / (ul[:, 0] - ur[:, 0] + calib.doffs_px)
    Xr = np.stack([(ul[:, 0] - calib.P1[0, 2]) * Zr / f, (ul[:, 1] - calib.P1[1, 2]) * Zr / f, Zr],
                  axis=1)
    return (Xr @ calib.R1)[:, 2]


def _same_depth(a, b, X):
    left, right = _raw_pixels(a, X)
    za, zb = _depth(a, left, right), _depth(b, left, right)
    assert np.allclose(za, X[:, 2], rtol=1e-6)          # the known calibration itself
    rel = np.max(np.abs(zb / za - 1))
    print(f"max relative depth difference {rel:.2e}")
    assert rel < 1e-6, rel
    return rel


# ------------------------------------------------------------------ writers of the formats

def _kalibr(calib, path, *, equi=None):
    def cam(K, D):
        d = {"camera_model": "pinhole",
             "intrinsics": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
             "resolution": list(calib.image_size), "rostopic": "/cam/image_raw"}
        if equi is None:
            d |= {"distortion_model": "radtan", "distortion_coeffs": [float(v) for v in D[:4]]}
        else:
            d |= {"distortion_model": "equidistant", "distortion_coeffs": list(equi)}
        return d

    M = np.eye(4)
    M[:3, :3], M[:3, 3] = calib.R, calib.T
    cam1 = cam(calib.K_right, calib.dist_right) | {"T_cn_cnm1": M.tolist()}
    path.write_text(yaml.safe_dump({"cam0": cam(calib.K_left, calib.dist_left), "cam1": cam1}))
    return path


def _matlab(calib, path, *, units="millimeters", scale=1e3):
    def cam(K, D):
        Km = K.copy()
        Km[:2, 2] += 1.0                     # 0-based -> MATLAB's 1-based
        return {"IntrinsicMatrix": Km.T, "RadialDistortion": np.array([D[0], D[1], D[4]]),
                "TangentialDistortion": np.array([D[2], D[3]]),
                "ImageSize": np.array([calib.image_size[1], calib.image_size[0]], float)}

    s = {"CameraParameters1": cam(calib.K_left, calib.dist_left),
         "CameraParameters2": cam(calib.K_right, calib.dist_right),
         "RotationOfCamera2": calib.R.T, "TranslationOfCamera2": calib.T[None, :] * scale,
         "WorldUnits": units}
    scipy.io.savemat(str(path), {"s": s})
    return path


# ------------------------------------------------------------------ round trips

def test_kalibr_radtan_round_trip(known, tmp_path):
    # the truth lens has k3 = -0.012: radtan holds 4, so compare against the k3-free rig
    base = known.replace(dist_left=np.r_[known.dist_left[:4], 0.0],
                         dist_right=np.r_[known.dist_right[:4], 0.0])
    R1, R2, P1, P2, Q = stereo_rectify(base.K_left, base.dist_left, base.K_right,
                                       base.dist_right, base.R, base.T, base.image_size)
    base = base.replace(R1=R1, R2=R2, P1=P1, P2=P2, Q=Q)
    got = import_calibration(_kalibr(base, tmp_path / "camchain.yaml"), "kalibr").calibration
    _same_depth(base, got, _points())


def test_kalibr_equidistant_is_fitted_within_its_stated_error(known, tmp_path):
    """An equidistant lens (70 deg across) is carried into the rational model; the depth of
    the equidistant rig's points then agrees to what the fit's 1e-5 px allows."""
    k = [-0.02, 0.004, -0.001, 0.0002]
    res = import_calibration(_kalibr(known, tmp_path / "c.yaml", equi=k), "kalibr")
    got = res.calibration
    assert got.dist_left.size == 8 and any("equidistant" in n for n in res.notes)
    X = _points()
    zero = np.zeros(3)
    kk = np.array(k).reshape(1, 4)
    left = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), zero, zero, known.K_left, kk)[0]
    right = cv2.fisheye.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(known.R)[0], known.T,
                                      known.K_right, kk)[0]
    z = _depth(got, left.reshape(-1, 2), right.reshape(-1, 2))
    print(f"equidistant: max relative depth difference {np.max(np.abs(z / X[:, 2] - 1)):.2e}")
    # measured 1.8e-7 relative: a fit error of about 3e-5 px against disparities of 20-180 px
    assert np.max(np.abs(z / X[:, 2] - 1)) < 1e-5


def test_ros_pair_round_trip(known, tmp_path):
    export_calibration(known, "ros", tmp_path)
    got = import_calibration([tmp_path / "left.yaml", tmp_path / "right.yaml"], "ros").calibration
    _same_depth(known, got, _points())
    assert np.allclose(got.R, known.R, atol=1e-12) and np.allclose(got.T, known.T, atol=1e-12)
    # a folder holding left.yaml and right.yaml reads the same
    assert np.allclose(import_calibration(tmp_path, "ros").calibration.T, known.T)


def test_opencv_pair_round_trip(known, tmp_path):
    export_calibration(known, "opencv", tmp_path)
    got = import_calibration(tmp_path, "opencv", image_size=known.image_size).calibration
    _same_depth(known, got, _points())


def test_matlab_round_trip(known, tmp_path):
    got = import_calibration(_matlab(known, tmp_path / "stereo.mat"), "matlab").calibration
    _same_depth(known, got, _points())
    assert np.allclose(got.K_left, known.K_left)   # the 1-based principal point moved back


def test_dlt_of_a_distortion_free_rig_triangulates_its_points(known, tmp_path):
    K1, K2, R, T = known.K_left, known.K_right, known.R, known.T
    # a calibration frame in mm, 1.2 m in front, turned; left-handed (Y up) like many rigs
    Rw = cv2.Rodrigues(np.array([0.3, -0.2, 0.1]))[0] @ np.diag([1.0, -1.0, 1.0])
    tw = np.array([0.05, -0.02, 1.2])
    S = np.diag([1e-3, 1e-3, 1e-3])                 # mm -> m
    h = known.image_size[1]
    A_inv = np.linalg.inv(np.array([[1.0, 0, -1], [0, -1, h], [0, 0, 1]]))   # DLTdv pixels
    cols = []
    for K, Rc, tc in ((K1, Rw, tw), (K2, R @ Rw, R @ tw + T)):
        P = A_inv @ K @ np.hstack([Rc @ S, tc[:, None]])
        P = P / P[2, 3]
        cols.append(np.r_[P[0], P[1], P[2, :3]])
    csv = tmp_path / "dlt.csv"
    csv.write_text("\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(*cols)) + "\n")
    res = import_calibration(csv, "dlt", image_size=known.image_size, unit_m=1e-3)
    got = res.calibration
    assert np.allclose(got.K_left, K1, rtol=1e-9) and np.allclose(got.R, R, atol=1e-9)
    X = _points()
    zero = np.zeros(3)
    ul = cv2.projectPoints(X.reshape(-1, 1, 3), zero, zero, K1, np.zeros(5))[0].reshape(-1, 2)
    ur = cv2.projectPoints(X.reshape(-1, 1, 3), cv2.Rodrigues(R)[0], T, K2,
                           np.zeros(5))[0].reshape(-1, 2)
    P1 = got.K_left @ np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = got.K_right @ np.hstack([got.R, got.T[:, None]])
    Xh = cv2.triangulatePoints(P1, P2, ul.T, ur.T)
    Xt = (Xh[:3] / Xh[3]).T
    assert np.max(np.linalg.norm(Xt - X, axis=1) / X[:, 2]) < 1e-6
    _same_depth(known.replace(dist_left=np.zeros(5), dist_right=np.zeros(5), **dict(zip(
        ("R1", "R2", "P1", "P2", "Q"), stereo_rectify(K1, np.zeros(5), K2, np.zeros(5), R, T,
                                                     known.image_size)))), got, X)
    assert any("left-handed" in n for n in res.notes)


def test_decompose_projection_recovers_k_r_t():
    K = np.array([[900.0, 0.0, 640.0], [0.0, 905.0, 470.0], [0.0, 0.0, 1.0]])
    R = cv2.Rodrigues(np.array([0.1, 0.4, -0.2]))[0]
    t = np.array([0.1, -0.2, 2.0])
    K2, R2, t2 = decompose_projection(-3.0 * -1 * K @ np.hstack([R, t[:, None]]))
    assert np.allclose(K2, K) and np.allclose(R2, R) and np.allclose(t2, t)


def test_opencv_sample_files_read(tmp_path):
    """The published stereo_calib output: lengths in board squares (--unit of one square)."""
    folder = require(SHARED_DATA / "opencv-stereo-chessboard")
    got = import_calibration([folder / "intrinsics.yml", folder / "extrinsics.yml"], "opencv",
                             image_size=(640, 480)).calibration
    assert got.baseline_m == pytest.approx(3.3430, abs=1e-4)     # squares
    assert got.P1[0, 0] == pytest.approx(439.6486, abs=1e-3) and got.dist_left.size == 14


# ------------------------------------------------------------------ the command and bad input

def test_cli_writes_a_calibration_that_reads_back(known, tmp_path):
    src = _kalibr(known.replace(dist_left=np.r_[known.dist_left[:4], 0.0],
                                dist_right=np.r_[known.dist_right[:4], 0.0]), tmp_path / "c.yaml")
    out = tmp_path / "calib.yaml"
    res = CliRunner().invoke(main, ["import", str(src), "--from", "kalibr", "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "wrote" in res.output and read_calibration(out).baseline_m == pytest.approx(
        known.baseline_m, rel=1e-12)
    # --calib of other commands reads a camchain or a .mat directly
    assert read_calibration(src).baseline_m == pytest.approx(known.baseline_m, rel=1e-12)
    mat = _matlab(known, tmp_path / "s.mat")
    assert read_calibration(mat).baseline_m == pytest.approx(known.baseline_m, rel=1e-9)


def _fails(args, tmp_path, match, code=2):
    out = tmp_path / "never.yaml"
    res = CliRunner().invoke(main, ["import", *args, "-o", str(out)])
    assert res.exit_code == code, res.output
    assert match in res.output and len(res.output.strip().splitlines()) == 1, res.output
    assert not out.exists()


def test_bad_input_is_one_line_exit_2_and_nothing_written(known, tmp_path):
    src = _kalibr(known, tmp_path / "c.yaml")
    _fails([str(src), "--from", "kalibr", "--image-size", "640x480"], tmp_path,
           "expected --image-size to match the 1280x960")
    _fails([str(src), "--from", "ros"], tmp_path, "expected two files for --from ros")
    _fails([str(src), str(src), "--from", "ros"], tmp_path, "expected 'image_width'")
    _fails([str(src), "--from", "matlab"], tmp_path, "expected a MATLAB .mat file")
    _fails([str(src), "--from", "dlt", "--image-size", "1280x960"], tmp_path, "expected numbers")
    _fails([str(src), "--from", "kalibr", "--cameras", "cam0,cam3"], tmp_path,
           "expected a camera 'cam3'")
    doc = yaml.safe_load(src.read_text())
    del doc["cam1"]["T_cn_cnm1"]
    src.write_text(yaml.safe_dump(doc))
    _fails([str(src), "--from", "kalibr"], tmp_path, "expected T_cn_cnm1")
    doc["cam1"]["distortion_model"] = "fov"
    src.write_text(yaml.safe_dump(doc))
    _fails([str(src), "--from", "kalibr"], tmp_path, "expected distortion_model radtan")
    del doc["cam0"]["intrinsics"]
    src.write_text(yaml.safe_dump(doc))
    _fails([str(src), "--from", "kalibr"], tmp_path, "expected 'intrinsics'")
    src.write_text("- a list\n")
    _fails([str(src), "--from", "kalibr"], tmp_path, "expected a Kalibr camchain")
    _fails([str(tmp_path / "missing.yaml"), "--from", "kalibr"], tmp_path, "no such file")


def test_bad_dlt_and_opencv_and_matlab_files(known, tmp_path):
    csv = tmp_path / "d.csv"
    csv.write_text("1,2\n" * 10)
    _fails([str(csv), "--from", "dlt", "--image-size", "10x10"], tmp_path, "expected 11 rows")
    _fails([str(csv), "--from", "dlt"], tmp_path, "expected --image-size")
    _fails([str(csv), "--from", "dlt", "--image-size", "ten"], tmp_path, "WIDTHxHEIGHT")
    csv.write_text("1\n" * 11)
    _fails([str(csv), "--from", "dlt", "--image-size", "10x10"], tmp_path, "at least 2")
    csv.write_text("1,2\n" * 11)
    _fails([str(csv), "--from", "dlt", "--image-size", "10x10", "--cameras", "1,3"], tmp_path,
           "expected two different camera columns")
    _fails([str(csv), "--from", "dlt", "--image-size", "10x10", "--cameras", "a,b"], tmp_path,
           "column numbers")
    _fails([str(csv), "--from", "dlt", "--image-size", "10x10"], tmp_path, "singular")
    export_calibration(known, "opencv", tmp_path / "cv")
    _fails([str(tmp_path / "cv"), "--from", "opencv"], tmp_path, "expected --image-size")
    _fails([str(tmp_path / "cv"), "--from", "opencv", "--image-size", "640x480"], tmp_path,
           "principal point inside")
    (tmp_path / "cv" / "extrinsics.yml").write_text("%YAML:1.0\n---\nR: 1\n")
    _fails([str(tmp_path / "cv"), "--from", "opencv", "--image-size", "1280x960"], tmp_path,
           "expected a matrix 'R'")
    scipy.io.savemat(str(tmp_path / "x.mat"), {"other": np.eye(3)})
    _fails([str(tmp_path / "x.mat"), "--from", "matlab"], tmp_path, "variables other")
    with pytest.raises(InputError, match="expected a format"):
        import_calibration(csv, "nope")
    # one camera seeing the calibration frame mirrored: no single frame fits both
    P = np.array([[1000.0, 0, 5, 0], [0, 1000, 5, 0], [0, 0, 1, 1.0]])
    Pm = P @ np.diag([1, 1, -1, 1.0])
    csv.write_text("\n".join(f"{a!r},{b!r}" for a, b in zip(np.r_[P[0], P[1], P[2, :3]].tolist(),
                                                             np.r_[Pm[0], Pm[1], Pm[2, :3]].tolist())))
    with pytest.raises(CalibrationFileError, match="opposite handedness"):
        import_calibration(csv, "dlt", image_size=(10, 10), origin="opencv")
