"""Periodic-texture ambiguity: a second cost minimum as deep as the first."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.stereo.ambiguity import ambiguous_fraction

H, W, D = 120, 200, 10  # image size and true disparity, px


def _pair(texture: np.ndarray, rng) -> tuple[np.ndarray, np.ndarray]:
    """A rectified pair at disparity D with independent sensor noise (sigma 4 DN) per image."""
    def noisy(a):
        return np.clip(a + rng.normal(0, 4, a.shape), 0, 255).astype(np.uint8)
    return noisy(texture[:, 40:40 + W]), noisy(texture[:, 40 + D:40 + D + W])


@pytest.fixture
def mask():
    m = np.zeros((H, W), bool)
    m[30:90, 80:160] = True
    return m


def test_random_texture_is_not_ambiguous(mask):
    rng = np.random.default_rng(0)
    texture = cv2.GaussianBlur(rng.integers(0, 256, (H, W + 60)).astype(np.uint8), (3, 3), 0)
    left, right = _pair(texture.astype(float), rng)
    # measured 0.00; the bundled scenes at 1/4 size give 0.000-0.050
    assert ambiguous_fraction(left, right, mask, 0, 32) < 0.1


def test_stripes_inside_the_range_are_ambiguous(mask):
    """Square-wave stripes of period 9 px: minima at d = 1, 10, 19, 28 inside 0..31."""
    rng = np.random.default_rng(1)
    x = np.arange(W + 60)
    stripes = (127 + 100 * np.sign(np.sin(2 * np.pi * x / 9.0)))[None, :].repeat(H, axis=0)
    left, right = _pair(stripes, rng)
    # measured 0.52 (noise decides between equal minima); pipeline threshold 0.25
    assert ambiguous_fraction(left, right, mask, 0, 32) > 0.35


def test_edge_cases_and_errors(mask):
    img = np.zeros((H, W), np.uint8)
    assert math.isnan(ambiguous_fraction(img, img, np.zeros((H, W), bool), 0, 32))
    with pytest.raises(InputError, match="uint8"):
        ambiguous_fraction(img.astype(float), img, mask, 0, 32)
    with pytest.raises(InputError, match="odd block"):
        ambiguous_fraction(img, img, mask, 0, 32, block_px=4)
    with pytest.raises(InputError, match="ratio"):
        ambiguous_fraction(img, img, mask, 0, 32, ratio=0.0)
    with pytest.raises(InputError, match="disparities"):
        ambiguous_fraction(img, img, mask, 0, 4)


def _pipeline_pair(texture: np.ndarray, disparity_px: int, rng):
    """A 640x480 prerectified pair (f 600 px, B 0.1 m) of ``texture`` at one disparity."""
    h, w = 480, 640

    def noisy(a):
        return np.clip(a + rng.normal(0, 3, a.shape), 0, 255).astype(np.uint8)
    left = noisy(texture[:h, 100:100 + w])
    right = noisy(texture[:h, 100 + disparity_px:100 + disparity_px + w])
    return np.dstack([left] * 3), np.dstack([right] * 3)


def test_measure_marks_a_striped_target_unreliable():
    """End to end: a fronto-parallel plane at Z = 600 * 0.1 / 60 = 1 m, matched with a box."""
    from uwrange.calib.foreign import prerectified_calibration
    from uwrange.pipeline.config import RunConfig
    from uwrange.pipeline.request import MeasureRequest
    from uwrange.pipeline.run import Pipeline, TargetSource

    K = np.array([[600.0, 0, 320], [0, 600.0, 240], [0, 0, 1]])
    pipe = Pipeline(prerectified_calibration(K, K, 0.1, (640, 480)),
                    RunConfig(min_distance_m=0.5, max_distance_m=3.0))
    source = TargetSource("roi", box_xywh=(260, 160, 200, 160))
    rng = np.random.default_rng(2)
    x = np.arange(900)
    stripes = (127 + 90 * np.sign(np.sin(2 * np.pi * x / 20.0)))[None, :].repeat(480, axis=0)
    (t,) = pipe.measure_pair(*_pipeline_pair(stripes, 60, rng), MeasureRequest(source=source)).targets
    assert not t.reliable and "periodic texture" in t.reason
    noise = cv2.GaussianBlur(rng.integers(0, 256, (480, 900)).astype(np.uint8), (5, 5), 0)
    (t,) = pipe.measure_pair(*_pipeline_pair(noise.astype(float), 60, rng), MeasureRequest(source=source)).targets
    assert t.reliable and t.depth_m == pytest.approx(1.0, rel=0.01)


def test_real_chessboards_no_reliable_target_is_a_period_off():
    """OpenCV's 13 real chessboard pairs (a periodic texture) with their published calibration:
    the board's box measured with ``--roi``, its distance known from solvePnP of its corners
    (same calibration; lengths in squares)."""
    from test_epipolar import OPENCV_PAIRS, OPENCV_SET, opencv_calibration

    from uwrange.pipeline.config import RunConfig
    from uwrange.pipeline.request import MeasureRequest
    from uwrange.pipeline.run import Pipeline, TargetSource

    calib = opencv_calibration()
    pipe = Pipeline(calib, RunConfig(min_distance_m=5, max_distance_m=100))  # squares
    board = np.zeros((54, 3))
    board[:, :2] = np.mgrid[0:9, 0:6].T.reshape(-1, 2)
    rows = []
    for k in OPENCV_PAIRS:
        left = cv2.imread(str(OPENCV_SET / f"left{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(OPENCV_SET / f"right{k:02d}.jpg"), cv2.IMREAD_GRAYSCALE)
        found, corners = cv2.findChessboardCorners(left, (9, 6))
        assert found, k
        corners = cv2.cornerSubPix(left, corners, (11, 11), (-1, -1),
                                   (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        _, rvec, tvec = cv2.solvePnP(board, corners, calib.K_left, calib.dist_left)
        z_true = float(np.median((cv2.Rodrigues(rvec)[0] @ board.T + tvec)[2]))
        (x0, y0), (x1, y1) = corners.reshape(-1, 2).min(axis=0), corners.reshape(-1, 2).max(axis=0)
        res = pipe.measure_pair(left, right, MeasureRequest(source=TargetSource(
            "roi", box_xywh=(int(x0), int(y0), int(x1 - x0), int(y1 - y0)))))
        (t,) = res.targets
        rows.append((k, t.depth_m / z_true - 1, res.ambiguous_fractions[0], t))
    wrong = [r for r in rows if abs(r[1]) > 0.3]
    # measured: pair 4 one period off (+120 %, ambiguous fraction 0.32), flagged; the other 12
    # within -0.4..-4.3 % (a tilted board's box against its corners), ambiguous 0.06-0.36: two
    # of them flagged as well (0.30, 0.36), where SGBM took the right one of equal minima
    assert [r[0] for r in wrong] == [4]
    for k, rel, fraction, t in rows:
        if t.reliable:
            assert abs(rel) < 0.07 and fraction <= 0.25, (k, rel, fraction)
        else:
            assert fraction > 0.25 and "periodic texture" in t.reason, (k, t.reason)
    assert sum(t.reliable for *_, t in rows) >= 9
