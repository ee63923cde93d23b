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
    """An equidistant lens (50 deg off axis at the corners) is carried into the rational
    model; the depth of the equidistant rig's points then agrees to what the fit's 3e-5 px
    allows."""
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
    res = CliRunner().invoke(main, ["import", str(src), "--from", "kalibr", "-o",
                                    str(tmp_path / "c2.yaml"), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["image_size"] == [1280, 960] and doc["baseline_m"] == pytest.approx(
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
    cols = zip(np.r_[P[0], P[1], P[2, :3]].tolist(), np.r_[Pm[0], Pm[1], Pm[2, :3]].tolist())
    csv.write_text("\n".join(f"{a!r},{b!r}" for a, b in cols))
    with pytest.raises(CalibrationFileError, match="opposite handedness"):
        import_calibration(csv, "dlt", image_size=(10, 10), origin="opencv")


# ------------------------------------------------------------------ each refusal of the readers

def _kdoc(known):
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = known.R, known.T

    def cam(K):
        return {"camera_model": "pinhole", "intrinsics": [float(K[0, 0]), float(K[1, 1]),
                                                           float(K[0, 2]), float(K[1, 2])],
                "distortion_model": "radtan", "distortion_coeffs": [0.0, 0.0, 0.0, 0.0],
                "resolution": list(known.image_size)}
    return {"cam0": cam(known.K_left), "cam1": cam(known.K_right) | {"T_cn_cnm1": M.tolist()}}


@pytest.mark.parametrize("edit,match", [
    (lambda d: d["cam0"].update(camera_model="omni"), "expected camera_model pinhole"),
    (lambda d: d["cam1"].update(resolution=[640, 480]), "one resolution"),
    (lambda d: d["cam1"]["T_cn_cnm1"][3].__setitem__(0, 1.0), "rigid 4x4"),
    (lambda d: d["cam0"].update(intrinsics=[1, 2, 3]), "expected 4 numbers"),
    (lambda d: d["cam0"].update(intrinsics=["a", 1, 2, 3]), "expected numbers"),
    (lambda d: d["cam0"].update(intrinsics=[float("nan"), 1, 2, 3]), "finite numbers"),
    (lambda d: d["cam1"].update(T_cn_cnm1=np.eye(4).tolist()), "a rig OpenCV can rectify"),
    (lambda d: d["cam1"].update(T_cn_cnm1=(np.diag([1.01, 1.01, 1.01, 1.0]) @ np.array(
        d["cam1"]["T_cn_cnm1"])).tolist()), "usable stereo calibration"),
    (lambda d: d["cam0"].update(distortion_model="equidistant",
                                distortion_coeffs=[0, 0, 0, 0], intrinsics=[200, 200, 640, 480]),
     "less than 80 deg"),
])
def test_kalibr_refusals(known, tmp_path, edit, match):
    doc = _kdoc(known)
    edit(doc)
    p = tmp_path / "c.yaml"
    p.write_text(yaml.safe_dump(doc))
    with pytest.raises((CalibrationFileError, InputError), match=match):
        import_calibration(p, "kalibr")


def test_kalibr_parse_error_and_unit(known, tmp_path):
    p = tmp_path / "c.yaml"
    p.write_text("cam0: [unclosed\n")
    with pytest.raises(CalibrationFileError, match="YAML parse error"):
        import_calibration(p, "kalibr")
    p.write_text(yaml.safe_dump(_kdoc(known)))
    with pytest.raises(InputError, match="no --unit with --from kalibr"):
        import_calibration(p, "kalibr", unit_m=1e-3)
    with pytest.raises(InputError, match="expected one file"):
        import_calibration([p, p], "kalibr")
    with pytest.raises(CalibrationFileError, match="expected a MATLAB .mat or a Kalibr"):
        from uwrange.calib.imports import read_foreign
        read_foreign(tmp_path / "nothing.txt")


def test_equidistant_fit_refused_when_too_wide():
    from uwrange.calib.imports.fisheye import rational_from_equidistant
    K = np.array([[655.0, 0, 640], [0, 655.0, 480], [0, 0, 1]])   # 70 deg at the corners
    with pytest.raises(CalibrationFileError, match="within 0.01 px, got 0.01"):
        rational_from_equidistant(K, np.array([-0.02, 0.004, -0.001, 0.0002]), (1280, 960), "x")


def test_ros_refusals(known, tmp_path):
    export_calibration(known, "ros", tmp_path)
    left, right = tmp_path / "left.yaml", tmp_path / "right.yaml"
    doc = yaml.safe_load(right.read_text())

    def fails(d, match, target=right):
        target.write_text(d if isinstance(d, str) else yaml.safe_dump(d))
        with pytest.raises((CalibrationFileError, InputError), match=match):
            import_calibration([left, right], "ros")

    fails("a: [unclosed\n", "YAML parse error")
    fails("- 1\n", "camera_info mapping")
    fails(doc | {"distortion_model": "plumb_bob", "distortion_coefficients":
                 {"rows": 1, "cols": 4, "data": [0, 0, 0, 0]}}, "expected distortion_model")
    fails(doc | {"image_width": 1000}, "one image size")
    P = np.array(doc["projection_matrix"]["data"]).reshape(3, 4)
    P[1, 1] *= 1.01
    fails(doc | {"projection_matrix": {"rows": 3, "cols": 4, "data": P.ravel().tolist()}},
          "horizontally rectified")
    ldoc = yaml.safe_load(left.read_text())
    P1 = np.array(ldoc["projection_matrix"]["data"]).reshape(3, 4)
    P1[0, 3] = 5.0
    right.write_text(yaml.safe_dump(doc))
    fails(ldoc | {"projection_matrix": {"rows": 3, "cols": 4, "data": P1.ravel().tolist()}},
          "got a translation", target=left)
    P1[0, 3], P1[0, 0] = 0.0, -1.0
    P1[1, 1] = -1.0
    fails(ldoc | {"projection_matrix": {"rows": 3, "cols": 4, "data": P1.ravel().tolist()}},
          "horizontally rectified", target=left)


def test_opencv_refusals(known, tmp_path):
    export_calibration(known, "opencv", tmp_path)
    ext = tmp_path / "extrinsics.yml"
    text = ext.read_text()
    ext.write_text("%YAML:1.0\n---\n- [1, 2\n")
    with pytest.raises(CalibrationFileError, match="extrinsics"):
        import_calibration(tmp_path, "opencv", image_size=known.image_size)
    ext.write_text("%YAML:1.0\n---\n- 1\n- 2\n")
    with pytest.raises(CalibrationFileError, match="without one"):
        import_calibration(tmp_path, "opencv", image_size=known.image_size)
    # R of another run: the rectification disagrees
    import cv2 as _cv2
    fs = _cv2.FileStorage(text, _cv2.FILE_STORAGE_READ | _cv2.FILE_STORAGE_MEMORY)
    mats = {k: fs.getNode(k).mat() for k in ("R", "T", "R1", "R2", "P1", "P2", "Q")}
    fs.release()
    mats["R"] = _cv2.Rodrigues(np.array([0.01, 0, 0]))[0] @ mats["R"]
    out = _cv2.FileStorage("e.yml", _cv2.FILE_STORAGE_WRITE | _cv2.FILE_STORAGE_MEMORY)
    for k, v in mats.items():
        out.write(k, v)
    ext.write_text(out.releaseAndGetString())
    with pytest.raises(CalibrationFileError, match="files of two runs"):
        import_calibration(tmp_path, "opencv", image_size=known.image_size)


@pytest.mark.parametrize("edit,match", [
    (lambda s: s.pop("CameraParameters2"), "expected CameraParameters2"),
    (lambda s: s["CameraParameters1"].pop("IntrinsicMatrix"), "expected IntrinsicMatrix or K"),
    (lambda s: s["CameraParameters1"]["IntrinsicMatrix"].__setitem__((1, 0), 0.5),
     "expected no skew"),
    (lambda s: s["CameraParameters1"].pop("RadialDistortion"), "expected RadialDistortion"),
    (lambda s: s["CameraParameters1"].update(RadialDistortion=np.zeros(4)),
     "2 or 3 radial"),
    (lambda s: s["CameraParameters2"].update(ImageSize=np.array([480.0, 640.0])),
     "one ImageSize"),
    (lambda s: s.pop("RotationOfCamera2"), "expected RotationOfCamera2"),
    (lambda s: s.update(WorldUnits="furlongs"), "expected WorldUnits"),
])
def test_matlab_refusals(known, tmp_path, edit, match, monkeypatch):
    captured = {}
    real = scipy.io.savemat

    def grab(path, doc):
        captured.update(doc["s"])
    monkeypatch.setattr(scipy.io, "savemat", grab)
    _matlab(known, tmp_path / "s.mat")
    monkeypatch.setattr(scipy.io, "savemat", real)
    s = {k: (dict(v) if isinstance(v, dict) else v) for k, v in captured.items()}
    edit(s)
    scipy.io.savemat(str(tmp_path / "s.mat"), {"s": s})
    with pytest.raises(CalibrationFileError, match=match):
        import_calibration(tmp_path / "s.mat", "matlab")


def test_matlab_v73_is_refused(tmp_path):
    p = tmp_path / "v73.mat"
    # the HDF5 signature of a v7.3 file after MATLAB's 128-byte text header
    p.write_bytes(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: x HDF5 schema 1.00 ."
                  .ljust(116) + b"\x00" * 8 + b"\x00\x02IM" + b"\x89HDF\r\n\x1a\n" + b"\x00" * 64)
    with pytest.raises(CalibrationFileError, match="v7.3 \\(HDF5\\)"):
        import_calibration(p, "matlab")


def test_dlt_skew_and_bad_values(known, tmp_path):
    K = known.K_left.copy()
    csv = tmp_path / "d.csv"

    def write(KL, KR):
        cols = []
        for Kc, t in ((KL, np.zeros(3)), (KR, np.array([-0.06, 0, 0]))):
            P = Kc @ np.hstack([np.eye(3), (t + [0, 0, 1.0])[:, None]])
            P = P / P[2, 3]
            cols.append(np.r_[P[0], P[1], P[2, :3]])
        csv.write_text("\n".join(f"{float(a)!r},{float(b)!r}" for a, b in zip(*cols)))

    Ks = K.copy()
    Ks[0, 1] = 5.0          # 5 px of skew moves pixels by about 2.6 px: refused
    write(Ks, K)
    with pytest.raises(CalibrationFileError, match="without skew"):
        import_calibration(csv, "dlt", image_size=known.image_size, origin="opencv")
    Ks[0, 1] = 0.1          # 0.05 px: dropped with a note
    write(Ks, K)
    res = import_calibration(csv, "dlt", image_size=known.image_size, origin="opencv")
    assert any("skew" in n and "dropped" in n for n in res.notes)
    csv.write_text("\n".join(["1,nan"] * 11))
    with pytest.raises(CalibrationFileError, match="finite"):
        import_calibration(csv, "dlt", image_size=(10, 10))
    from uwrange.calib.imports.dlt import read_dlt
    with pytest.raises(InputError, match="pixel origin"):
        write(K, K)
        read_dlt(csv, image_size=known.image_size, origin="centre")


def test_units_and_cameras_options(known, tmp_path):
    from uwrange.calib.imports.rig import parse_unit
    assert parse_unit("mm") == pytest.approx(1e-3) and parse_unit("25mm") == pytest.approx(0.025)
    with pytest.raises(InputError):
        parse_unit("furlong")
    src = _kalibr(known, tmp_path / "c.yaml")
    res = CliRunner().invoke(main, ["import", str(src), "--from", "kalibr", "--cameras", "cam0",
                                    "-o", str(tmp_path / "o.yaml")])
    assert res.exit_code == 2 and "expected two cameras as A,B" in res.output


def test_rectified_pair_without_baseline_and_matlab_k_layout(known, tmp_path):
    export_calibration(known, "ros", tmp_path)
    right = tmp_path / "right.yaml"
    doc = yaml.safe_load(right.read_text())
    P = np.array(doc["projection_matrix"]["data"]).reshape(3, 4)
    P[:, 3] = 0.0
    right.write_text(yaml.safe_dump(doc | {"projection_matrix": {
        "rows": 3, "cols": 4, "data": P.ravel().tolist()}}))
    with pytest.raises(CalibrationFileError, match="usable rectified pair"):
        import_calibration(tmp_path, "ros")
    # newer MATLAB releases store K (not transposed) instead of IntrinsicMatrix
    K1, K2 = known.K_left.copy(), known.K_right.copy()
    K1[:2, 2] += 1.0
    K2[:2, 2] += 1.0
    cams = {}
    for name, K, D in (("CameraParameters1", K1, known.dist_left),
                       ("CameraParameters2", K2, known.dist_right)):
        cams[name] = {"K": K, "RadialDistortion": np.array([D[0], D[1], D[4]]),
                      "TangentialDistortion": np.array([D[2], D[3]]),
                      "ImageSize": np.array([known.image_size[1], known.image_size[0]], float)}
    mat = tmp_path / "k.mat"
    scipy.io.savemat(str(mat), {"stereoParams": cams | {
        "RotationOfCamera2": known.R.T, "TranslationOfCamera2": known.T[None, :],
        "WorldUnits": "meters"}})
    _same_depth(known, import_calibration(mat, "matlab").calibration, _points())


def test_ros_equidistant_pair_is_fitted(known, tmp_path):
    export_calibration(known, "ros", tmp_path)
    for name in ("left.yaml", "right.yaml"):
        p = tmp_path / name
        doc = yaml.safe_load(p.read_text())
        doc["distortion_model"] = "equidistant"
        doc["distortion_coefficients"] = {"rows": 1, "cols": 4,
                                          "data": [-0.02, 0.004, -0.001, 0.0002]}
        p.write_text(yaml.safe_dump(doc))
    res = import_calibration(tmp_path, "ros")
    assert res.calibration.dist_left.size == 8
    assert sum("equidistant" in n for n in res.notes) == 2


def test_kalibr_chain_of_three_cameras(known, tmp_path):
    """cam0 -> cam1 -> cam2: the pair (cam0, cam2) multiplies the two transforms."""
    doc = _kdoc(known)
    half = np.eye(4)
    half[:3, 3] = [-0.02, 0.0, 0.0]                    # cam1: 20 mm right of cam0
    # T_c2_c1 @ T_c1_c0 must be the rig's [R | T]: T_c2_c1 = [R | T] @ inv(T_c1_c0)
    rest = np.vstack([np.hstack([known.R, known.T[:, None]]), [0, 0, 0, 1]]) @ np.linalg.inv(half)
    doc["cam2"] = dict(doc["cam1"]) | {"T_cn_cnm1": rest.tolist()}
    doc["cam1"] = dict(doc["cam0"]) | {"T_cn_cnm1": half.tolist()}
    doc["camX"] = dict(doc["cam0"])
    p = tmp_path / "chain.yaml"
    p.write_text(yaml.safe_dump(doc))
    got = import_calibration(p, "kalibr", cameras=("cam0", "cam2")).calibration
    assert np.allclose(got.R, known.R, atol=1e-12) and np.allclose(got.T, known.T, atol=1e-12)
    for cams, match in ((("cam2", "cam0"), "after the left one"),
                        (("camX", "cam2"), "camera keys cam0, cam1")):
        with pytest.raises(CalibrationFileError, match=match):
            import_calibration(p, "kalibr", cameras=cams)
