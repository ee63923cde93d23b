"""The saddle-point corner refinement against the renderer's truth corners, and its errors."""

import contextlib
import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from test_board import render_board
from conftest import require
from test_cli_calibrate import OPENCV_SET, _assert_clean_error, _pairs, _run

from uwrange.calib.board import (
    BoardSpec,
    align_corner_order,
    detect_corners,
    refine_corners_saddle,
    to_gray,
)
from uwrange.calib.file import read_calibration
from uwrange.calib.zhang import detect_views, find_image_pairs
from uwrange.cli import main
from uwrange.errors import InputError
from uwrange.synth.calibset import BoardPose, board_corners_world, board_scene
from uwrange.synth.render import render_view
from uwrange.synth.rig import default_rig


def _tilted_view():
    """A bare-lens air view of an 8x6 board tilted about 40 degrees, and its truth corners."""
    rig = default_rig((640, 480), with_ports=False)
    spec = BoardSpec(8, 6, 0.02)
    R = cv2.Rodrigues(np.array([0.55, -0.45, 0.15]))[0]
    centre = np.array([3.5 * spec.square_m, 2.5 * spec.square_m, 0.0])
    pose = BoardPose(R, np.array([0.0, 0.0, 0.42]) - R @ centre)
    image = render_view(rig, board_scene(spec, pose, water="air"), "left", noise_sigma=1.2)
    return to_gray(image), rig.project("left", board_corners_world(spec, pose)), spec


def test_saddle_refinement_halves_the_detectors_error_on_a_rendered_tilted_view():
    gray, truth, spec = _tilted_view()
    rms = {}
    for refine in ("none", "saddle"):
        found = detect_corners(gray, spec.pattern_size, refine=refine)
        assert found.method == "sb"
        err = align_corner_order(truth, found.corners_px) - truth
        rms[refine] = float(np.sqrt(np.mean(np.sum(err ** 2, axis=1))))
        if refine == "saddle":
            assert np.abs(err).max() < 0.25
    # Measured 0.159 px (SB) and 0.081 px (saddle). On the three rendered rigs' 336 views the
    # saddle fit's RMS is 0.059-0.074 px against SB's 0.12-0.16 px; what is left is mostly
    # the renderer's 2x2 point supersampling (a staircase on every edge), hence 0.11 px here.
    assert rms["saddle"] < 0.11
    assert rms["saddle"] < 0.7 * rms["none"]


def test_saddle_refinement_moves_a_corner_to_the_exact_crossing():
    # An 8x-supersampled, area-averaged board (no staircase): corners started 0.4 px off
    # come back to the drawn crossing.
    img, truth = render_board(7, 5, square_px=24, angle_deg=8.0)
    start = truth + np.array([0.4, -0.3])
    refined = refine_corners_saddle(img, start, (7, 5))
    assert np.abs(refined - truth).max() < 0.03


def test_saddle_refinement_keeps_a_corner_where_the_image_has_no_saddle():
    img, truth = render_board(7, 5, square_px=24)
    flat = np.full_like(img, 128)
    np.testing.assert_array_equal(refine_corners_saddle(flat, truth, (7, 5)), truth)


def test_saddle_refinement_rejects_a_wrong_corner_count():
    img, truth = render_board(7, 5)
    with pytest.raises(InputError, match="expected 35 corners for a 7x5 board, got 34"):
        refine_corners_saddle(img, truth[:-1], (7, 5))


def test_unknown_refinement_is_refused():
    img, _ = render_board(7, 5)
    with pytest.raises(InputError, match="expected a corner refinement in none, saddle, got 'x'"):
        detect_corners(img, (7, 5), refine="x")


def test_detect_views_refuses_an_unknown_refinement(tmp_path):
    pairs = find_image_pairs(_pairs(tmp_path / "d", 2))
    with pytest.raises(InputError, match="expected a corner refinement in none, saddle"):
        detect_views(pairs, BoardSpec(7, 5, 0.02), refine="bogus")


def test_detect_views_refines_both_images_of_every_pair(tmp_path):
    pairs = find_image_pairs(_pairs(tmp_path / "d", 2))
    board = BoardSpec(7, 5, 0.02)
    plain = detect_views(pairs, board, refine="none")
    refined = detect_views(pairs, board, refine="saddle")
    for pair, lp, rp, lr, rr in zip(pairs, plain.left_px, plain.right_px, refined.left_px,
                                    refined.right_px):
        left = cv2.imread(str(pair.left_path), cv2.IMREAD_GRAYSCALE)
        right = cv2.imread(str(pair.right_path), cv2.IMREAD_GRAYSCALE)
        np.testing.assert_allclose(lr, refine_corners_saddle(left, lp, (7, 5)), atol=1e-9)
        np.testing.assert_allclose(rr, refine_corners_saddle(right, rp, (7, 5)), atol=1e-9)


@pytest.mark.slow
def test_calibrate_real_chessboards_with_saddle_corners(tmp_path):
    # 13 real pairs (OpenCV's samples, 640x480): the SB corners give a stereo RMS of 0.270 px
    # (test_cli_calibrate), the saddle-refined ones 0.178 px (measured, 2026-12-24).
    with contextlib.chdir(tmp_path):
        r = CliRunner().invoke(main, ["calibrate", str(require(OPENCV_SET)), "--corners", "9x6",
                                      "--square", "1m", "-o", "saddle.yaml", "--json",
                                      "--corner-refine", "saddle"])
        assert r.exit_code == 0, r.output
        assert read_calibration("saddle.yaml").image_size == (640, 480)
    summary = json.loads(r.stdout)
    assert summary["views_used"] == 13
    assert summary["rms_px"]["stereo"] < 0.2


def test_saddle_refinement_is_refused_for_a_charuco_board(tmp_path):
    sources = [str(_pairs(tmp_path / "d", 1))]
    extra = ["--board", "charuco:7x5,square=40mm,marker=30mm,dict=DICT_4X4_50"]
    r, files = _run(["calibrate", *sources, *extra, "--corner-refine", "saddle"], tmp_path)
    _assert_clean_error(r, files, "expected a chessboard (--corners/--square) with "
                                  "--corner-refine saddle, got a ChArUco --board")
