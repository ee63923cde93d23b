"""Board spec parsing, corner detection, ordering and quality checks."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange.calib.board import (
    BoardSpec,
    align_corner_order,
    board_area_fraction,
    coverage,
    detect_corners,
    find_duplicate_views,
    parse_corners,
    parse_length,
    sharpness,
    suggest_pattern_size,
    to_gray,
)
from uwrange.errors import InputError

OPENCV_SET = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "opencv-stereo-chessboard"


def render_board(cols, rows, *, square_px=24, size=(320, 240), angle_deg=0.0, offset=(0, 0)):
    """A synthetic chessboard with ``cols x rows`` inner corners, and the true corners (N, 2).

    The board is drawn at 8x resolution and area-averaged down, so edges are anti-aliased and
    the inner corners sit exactly on the drawn square grid (px coordinates below).
    """
    s = 8
    w, h = size
    big = np.full((h * s, w * s), 255, np.uint8)
    c, sn = np.cos(np.radians(angle_deg)), np.sin(np.radians(angle_deg))
    cx, cy = w / 2 + offset[0], h / 2 + offset[1]

    def to_img(i, j):  # board square coordinates -> image px (continuous, pixel centres at ints)
        x = (i - (cols + 1) / 2) * square_px
        y = (j - (rows + 1) / 2) * square_px
        return cx + c * x - sn * y, cy + sn * x + c * y

    for j in range(rows + 1):
        for i in range(cols + 1):
            if (i + j) % 2 == 0:
                quad = np.array([to_img(i, j), to_img(i + 1, j), to_img(i + 1, j + 1),
                                 to_img(i, j + 1)])
                pts = np.round(((quad + 0.5) * s - 0.5) * 256).astype(np.int32)  # 8-bit fixed point
                cv2.fillConvexPoly(big, pts, 0, lineType=cv2.LINE_AA, shift=8)
    img = cv2.resize(big, size, interpolation=cv2.INTER_AREA)
    truth = np.array([to_img(i + 1, j + 1) for j in range(rows) for i in range(cols)])
    return img, truth


def test_parse_corners():
    assert parse_corners("10x7") == (10, 7)
    assert parse_corners(" 9 X 6 ") == (9, 6)
    for bad in ("10", "10x", "axb", "1x7", "10x7x2"):
        with pytest.raises(InputError, match="expected"):
            parse_corners(bad)


def test_parse_length_units():
    assert parse_length("22mm") == pytest.approx(0.022)
    assert parse_length("2.2 cm") == pytest.approx(0.022)
    assert parse_length("0.022m") == pytest.approx(0.022)
    with pytest.raises(InputError, match="unit"):
        parse_length("22in")
    with pytest.raises(InputError, match="unit"):
        parse_length("22")
    with pytest.raises(InputError, match="expected a length"):
        parse_length("mm")
    with pytest.raises(InputError, match="positive"):
        parse_length("0mm")


def test_board_spec_object_points_and_errors():
    b = BoardSpec(4, 3, 0.03)
    obj = b.object_points()
    assert obj.shape == (12, 3)
    # Row-major: cols corners per row, x along cols, spacing = square size.
    np.testing.assert_allclose(obj[1], [0.03, 0, 0], atol=1e-7)
    np.testing.assert_allclose(obj[4], [0, 0.03, 0], atol=1e-7)
    with pytest.raises(InputError):
        BoardSpec(1, 3, 0.03)
    with pytest.raises(InputError):
        BoardSpec(4, 3, -1.0)


@pytest.mark.parametrize("args, needle", [
    ((0, 7, 0.022), "2x2 inner corners"),
    ((10, 1, 0.022), "2x2 inner corners"),
    ((10.5, 7, 0.022), "whole number"),
    ((10, 7, 0.0), "square size"),
    ((10, 7, -0.022), "square size"),
    ((10, 7, float("nan")), "square size"),
    ((10, 7, 22.0), "square size"),          # millimetres given as metres
])
def test_board_spec_one_validation_for_calibration_and_synth(args, needle):
    # uwrange calibrate and uwrange synth calib build the same class, so they reject the same
    # boards: the union of what each used to check.
    from uwrange.synth import calibset

    assert calibset.BoardSpec is BoardSpec
    with pytest.raises(InputError, match=needle):
        BoardSpec(*args)


def test_board_spec_defaults_and_renderer_corners():
    from uwrange.synth.calibset import BoardPose, board_corners_world

    spec = BoardSpec()
    assert (spec.cols, spec.rows, spec.square_m) == (10, 7, 0.022)   # the bundled board
    assert BoardSpec(9, 6, 1.0).square_m == 1.0        # OpenCV's sample: squares as the unit
    # The renderer's truth corners are the calibration's object points, in float64.
    corners = board_corners_world(spec, BoardPose(np.eye(3), np.zeros(3)))
    assert corners.dtype == np.float64 and spec.object_points().dtype == np.float32
    np.testing.assert_array_equal(corners[11], [0.022, 0.022, 0.0])   # row 1, column 1
    np.testing.assert_array_equal(corners, spec.object_points(np.float64))
    np.testing.assert_allclose(spec.object_points(), corners, atol=1e-8)


def test_to_gray_rejects_bad_shape():
    with pytest.raises(InputError, match="gray or BGR"):
        to_gray(np.zeros((4, 4, 2), np.uint8))


def test_detect_synthetic_board_subpixel():
    img, truth = render_board(7, 5, angle_deg=8.0)
    det = detect_corners(img, (7, 5))
    assert det.found and det.method == "sb"
    got = align_corner_order(truth, det.corners_px)
    # Anti-aliased synthetic edges: both detectors locate corners to well under 0.1 px here.
    assert np.max(np.linalg.norm(got - truth, axis=1)) < 0.1


def test_detect_not_found_and_suggestion():
    img, _ = render_board(7, 5)
    det = detect_corners(np.full((120, 160), 128, np.uint8), (7, 5))
    assert not det.found and det.method == "none"
    # User counted squares (8x6) instead of inner corners (7x5): the suggestion finds 7x5.
    assert suggest_pattern_size([img], (8, 6)) == (7, 5)
    assert suggest_pattern_size([np.full((120, 160), 128, np.uint8)], (8, 6)) is None


def test_align_corner_order_reverses_flipped_detection():
    _, truth = render_board(7, 5)
    flipped = truth[::-1] + np.array([5.0, 0.0])
    np.testing.assert_allclose(align_corner_order(truth, flipped), truth + [5.0, 0.0])
    np.testing.assert_allclose(align_corner_order(truth, truth + 1.0), truth + 1.0)


def test_quality_measures():
    img, truth = render_board(7, 5)
    blurred = cv2.GaussianBlur(img, (0, 0), 3)
    assert sharpness(blurred, truth) < 0.3 * sharpness(img, truth)
    # Board spans 6 x 4 squares of 24 px inside the inner corners: 144 x 96 px of 320 x 240.
    assert board_area_fraction(truth, (320, 240)) == pytest.approx(144 * 96 / (320 * 240), rel=1e-6)
    dups = find_duplicate_views([truth, truth + 30.0, truth[::-1] + 0.5])
    assert dups == {2: 0}
    cov = coverage([truth], (320, 240), grid=(4, 4))
    assert cov.occupied.shape == (4, 4)
    assert 0 < cov.grid_fraction < 1 and cov.edge_fraction < cov.grid_fraction + 1e-9


@pytest.mark.skipif(not OPENCV_SET.is_dir(), reason="../shared/data/opencv-stereo-chessboard absent")
def test_detect_real_opencv_image():
    img = cv2.imread(str(OPENCV_SET / "left01.jpg"), cv2.IMREAD_GRAYSCALE)
    det = detect_corners(img, (9, 6))
    assert det.found and det.corners_px.shape == (54, 2)
