"""The vertical residual of the rectification: does the calibration still fit the rig?

Known answers: synthetic pairs with a known vertical shift; the bundled rendered scene with its
true calibration (offset 0) and with that calibration's right rectified camera moved by a known
number of rows (``P2[1, 2]``: the rectified right image moves by exactly that) or its right
camera turned about x (offset f tan(theta)); OpenCV's real chessboard pairs with their published
calibration (offset about 0) and the same perturbations.

Cost (no wall-clock assert here): ``Pipeline._vertical_residual`` on the 1/4-size pair of
``calib_data/scenes/water_0.80`` with the ``make demo`` calibration, best of 60 calls, against
``PairResult.compute_ms`` of ``measure_pair`` with the scene's mask, best of 8, with the check
and with it replaced by a constant: 7.7 ms against 457-490 ms on 2 shared cores under load 5.
"""

from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, SHARED_DATA, require

from uwrange.calib.file import write_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.calib.water_models import derive_water_calibration
from uwrange.cli import main
from uwrange.errors import InputError
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource
from uwrange.stereo.epipolar import (
    MAX_VERTICAL_ERROR_PX,
    VerticalResidual,
    vertical_residual,
)
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

OPENCV_SET = SHARED_DATA / "opencv-stereo-chessboard"
OPENCV_PAIRS = (1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13, 14)


def _texture(shape, seed, blur=3):
    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur(rng.integers(0, 256, shape).astype(np.uint8), (blur, blur), 0)


def _shifted_pair(texture, disparity_px, dy_px, seed=0):
    """``texture`` as a left image and, shifted left by ``disparity_px`` and down by ``dy_px``
    (sub-pixel, bilinear), as the right one; independent noise of 2 DN on each."""
    rng = np.random.default_rng(seed)
    h, w = texture.shape
    m = np.float32([[1, 0, -disparity_px], [0, 1, dy_px]])
    right = cv2.warpAffine(texture.astype(np.float32), m, (w, h), flags=cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REFLECT)

    def noisy(a):
        return np.clip(a + rng.normal(0, 2, a.shape), 0, 255).astype(np.uint8)
    return noisy(texture.astype(np.float32)), noisy(right)


@pytest.mark.parametrize("dy", [0.0, 0.4, -0.7, 1.6, -3.3])
def test_known_shift_of_a_random_texture(dy):
    """Shifts at 1/4 size (x 4 at full size): -3.3 needs the wider second search."""
    left, right = _shifted_pair(_texture((240, 320), 1), 17, dy)
    r = vertical_residual(left, right, scale=4, min_disparity=0, max_disparity=40)
    # measured within 0.004 px of the shift (1/4-size px), spread 0.02 px; reported x 4
    assert r.matches >= 30 and r.offset_px == pytest.approx(4 * dy, abs=4 * 0.02)
    assert r.spread_px < 4 * 0.1


def test_textureless_and_repeated_scenes_give_no_offset():
    flat = np.full((240, 320), 128, np.uint8)
    assert vertical_residual(flat, flat) == VerticalResidual(None, None, 0)
    # A checkerboard of 12 px squares, shifted by 20 px and 0.5 px down: every corner matches
    # as well one period away (horizontally), so none is used rather than a guess.
    y, x = np.mgrid[:240, :320]
    board = (127 + 100 * ((x // 12 + y // 12) % 2 * 2 - 1)).astype(np.float32)
    left, right = _shifted_pair(cv2.GaussianBlur(board, (3, 3), 0), 20, 0.5)
    r = vertical_residual(left, right, min_disparity=0, max_disparity=60)
    assert r.offset_px is None and r.matches < 12


def test_bad_arguments():
    img = np.zeros((60, 80), np.uint8)
    with pytest.raises(InputError, match="uint8 images of one shape"):
        vertical_residual(img, img[:, :40])
    with pytest.raises(InputError, match="uint8"):
        vertical_residual(img.astype(float), img)
    with pytest.raises(InputError, match="scale >= 1"):
        vertical_residual(img, img, scale=0)
    with pytest.raises(InputError, match="max_disparity >= min_disparity"):
        vertical_residual(img, img, min_disparity=10, max_disparity=12)


# ------------------------------------------------------------------ the bundled scene

@pytest.fixture(scope="module")
def bundled():
    d = require(CALIB_DATA / "scenes" / "water_0.80")
    truth = json.loads((d / "truth.json").read_text())
    rig = rig_from_dict(truth["rig"])
    return {"dir": d, "rig": rig, "calib": truth_water_calibration(rig),
            "truth_m": truth["target"]["median_depth_m"],
            "left": cv2.imread(str(d / "left.jpg")), "right": cv2.imread(str(d / "right.jpg"))}


def _measure(b, calib, **kw):
    pipe = Pipeline(calib, RunConfig(min_distance_m=0.3, max_distance_m=3.0))
    return pipe.measure_pair(b["left"], b["right"], MeasureRequest(source=TargetSource("mask", mask_path=b["dir"] / "target_mask.png"), **kw))


def _moved_rows(calib: StereoCalibration, dy_px: float) -> StereoCalibration:
    """The right rectified image ``dy_px`` rows lower: a calibration that no longer fits."""
    P2 = calib.P2.copy()
    P2[1, 2] += dy_px
    return calib.replace(P2=P2)


@pytest.mark.slow
def test_bundled_scene_true_calibration_and_moved_rows(bundled):
    res = _measure(bundled, bundled["calib"])
    (t,) = res.targets
    # measured -0.07 px over 33 corners (all water scenes with the calibrated file: <= 0.11)
    assert abs(res.vertical_residual.offset_px) < 0.2 and res.vertical_residual.matches >= 20
    assert t.reliable and not any("vertically" in w for w in res.warnings)
    for dy in (2.0, -3.0):
        res = _measure(bundled, _moved_rows(bundled["calib"], dy))
        # measured 1.92 and -2.98 px (shifts of 1-2.8 px on every water scene with the
        # calibrated file: within 0.16 px)
        assert res.vertical_residual.offset_px == pytest.approx(dy, abs=0.3)
        (t,) = res.targets
        assert not t.reliable and "recalibrate" in t.reason and "vertically" in t.reason
        assert any("apart vertically" in w for w in res.warnings)
    # the full-frame path checks too (measured 1.95 px)
    res = _measure(bundled, _moved_rows(bundled["calib"], 2.0), full_frame=True)
    assert res.vertical_residual.offset_px == pytest.approx(2.0, abs=0.3)
    assert not res.targets[0].reliable


@pytest.mark.slow
def test_bundled_scene_right_camera_turned_about_x(bundled):
    rig = bundled["rig"]
    air = truth_air_calibration(rig)
    theta = math.radians(0.15)
    turned = air.replace(R=cv2.Rodrigues(np.array([theta, 0.0, 0.0]))[0] @ air.R)
    bad = derive_water_calibration(turned, model="radial", water_index=rig.medium_index,
                                   port=rig.port_left)
    res = _measure(bundled, bad)
    expected = bad.P1[0, 0] * math.tan(theta)  # about 3.6 px
    # measured within 5 % of f tan(theta) for 0.1-0.3 deg (the split of the rotation between
    # the two rectified cameras makes it vary across the image)
    assert res.vertical_residual.offset_px == pytest.approx(expected, rel=0.1)
    assert not res.targets[0].reliable


@pytest.mark.slow
def test_result_json_has_the_residual(bundled, tmp_path):
    calib = write_calibration(bundled["calib"], tmp_path / "c.yaml")
    d = bundled["dir"]
    res = CliRunner().invoke(main, ["measure", str(d / "left.jpg"), str(d / "right.jpg"),
                                    "--calib", str(calib), "--mask", str(d / "target_mask.png"),
                                    "--min-distance", "0.3", "--max-distance", "3", "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert abs(doc["rectification_vertical_error_px"]) < 0.2
    assert doc["rectification_vertical_matches"] >= 20
    assert 0 <= doc["rectification_vertical_spread_px"] < 0.5
    assert doc["targets"][0]["reliable"]


# ------------------------------------------------------------------ real pairs

def opencv_calibration() -> StereoCalibration:
    """OpenCV's stereo_calib sample set with the published intrinsics.yml / extrinsics.yml
    (lengths in chessboard squares: T is read as metres, so "metres" are squares)."""
    folder = require(OPENCV_SET)
    fi = cv2.FileStorage(str(folder / "intrinsics.yml"), cv2.FILE_STORAGE_READ)
    fe = cv2.FileStorage(str(folder / "extrinsics.yml"), cv2.FILE_STORAGE_READ)
    try:
        K1, D1, K2, D2 = (fi.getNode(k).mat() for k in ("M1", "D1", "M2", "D2"))
        R, T, R1, R2, P1, P2, Q = (fe.getNode(k).mat() for k in ("R", "T", "R1", "R2", "P1", "P2", "Q"))
    finally:
        fi.release()
        fe.release()
    return StereoCalibration(K_left=K1, dist_left=D1.ravel(), K_right=K2, dist_right=D2.ravel(),
                             R=R, T=T.ravel(), image_size=(640, 480), medium="air",
                             refraction_model="none", R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
                             source="OpenCV stereo_calib sample (third-party run)")


def _opencv_residuals(calib):
    pipe = Pipeline(calib, RunConfig(min_distance_m=5, max_distance_m=100))  # squares
    out = []
    for k in OPENCV_PAIRS:
        left = cv2.imread(str(OPENCV_SET / f"left{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(OPENCV_SET / f"right{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
        res = pipe.measure_pair(left, right, MeasureRequest(source=TargetSource("roi", box_xywh=(200, 150, 240, 180))))
        out.append(res.vertical_residual.offset_px)
    return [v for v in out if v is not None]


@pytest.mark.slow
def test_real_chessboard_pairs_with_their_calibration_and_wrong_ones():
    calib = opencv_calibration()
    right = _opencv_residuals(calib)
    # measured on 9 of the 13 pairs, |offset| <= 0.30 px; the other 4 are filled by the board,
    # whose repeated corners are left out (fewer than 12 distinct ones)
    assert len(right) >= 7 and max(map(abs, right)) < 0.5
    moved = _opencv_residuals(_moved_rows(calib, 2.0))
    # measured 1.74-2.17 px
    assert len(moved) >= 7 and all(abs(v - 2.0) < 0.4 for v in moved)
    theta = math.radians(0.3)
    R = cv2.Rodrigues(np.array([theta, 0.0, 0.0]))[0] @ calib.R
    R1, R2, P1, P2, Q = stereo_rectify(calib.K_left, calib.dist_left, calib.K_right,
                                       calib.dist_right, R, calib.T, calib.image_size)
    turned = _opencv_residuals(calib.replace(R=R, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q))
    expected = P1[0, 0] * math.tan(theta)  # about 2.3 px
    assert len(turned) >= 7 and abs(np.median(turned) / expected - 1) < 0.15
    assert min(map(abs, turned)) > MAX_VERTICAL_ERROR_PX
