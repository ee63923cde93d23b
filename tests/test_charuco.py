"""ChArUco boards: spec, print to scale, detection of partial views, calibration (docs/calibration.md)."""

from __future__ import annotations

import json
import struct
from dataclasses import replace

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from uwrange.calib.board import BoardSpec
from uwrange.calib.charuco import (
    MIN_CORNERS,
    CharucoSpec,
    board_image,
    detect_charuco,
    parse_board,
    write_board_png,
)
from uwrange.calib.zhang import ImagePair, calibrate_views, detect_views, find_image_pairs
from uwrange.cli import main
from uwrange.errors import BoardNotFoundError, InputError

SPEC = "charuco:7x5,square=40mm,marker=30mm,dict=DICT_4X4_50"


def test_spec_counts_squares_and_keeps_the_chessboard_corner_numbering():
    board = parse_board(SPEC)
    assert isinstance(board, CharucoSpec) and isinstance(board, BoardSpec)
    assert board.squares == (7, 5) and (board.cols, board.rows) == (6, 4)
    assert board.square_m == pytest.approx(0.04) and board.marker_m == pytest.approx(0.03)
    assert board.n_markers == 17 and board.describe() == SPEC.replace("=40mm", "=40mm")
    # OpenCV's corner k sits at our corner k, one square further from the board's corner
    ocv = board.cv2_board().getChessboardCorners()
    np.testing.assert_allclose(ocv - [0.04, 0.04, 0], board.object_points(np.float64), atol=1e-9)
    assert parse_board("charuco:7x5,square=40mm,marker=30mm").dictionary == "DICT_5X5_100"


@pytest.mark.parametrize("text, words", [
    ("10x7", "expected a board such as charuco:"),
    ("charuco:", "expected the squares as COLSxROWS"),
    ("charuco:7x5,marker=30mm", "expected square=LENGTH"),
    ("charuco:7x5,square=40mm", "expected marker=LENGTH"),
    ("charuco:7x5,square=40mm,marker=30mm,size=3", "expected square=, marker= and dict="),
    ("charuco:7x5,square=40mm,marker=40mm", "expected a marker smaller than the square"),
    ("charuco:7x5,square=40mm,marker=30mm,dict=DICT_9X9_1", "expected an ArUco dictionary"),
    ("charuco:12x12,square=40mm,marker=30mm,dict=DICT_4X4_50", "expected at most 50 markers"),
])
def test_bad_specs(text, words):
    with pytest.raises(InputError, match=words):
        parse_board(text)


def test_print_is_to_scale_and_detected_exactly(tmp_path):
    board = parse_board(SPEC)
    dpi = 150.0
    out = tmp_path / "board.png"
    w, h = write_board_png(board, out, dpi=dpi)
    data = out.read_bytes()
    k = data.index(b"pHYs")
    ppm_x, ppm_y, unit = struct.unpack(">IIB", data[k + 4:k + 13])
    assert unit == 1 and ppm_x == ppm_y == round(dpi / 0.0254)
    img = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    assert img.shape == (h, w)
    square_px = 0.04 * dpi / 0.0254
    margin = round(10e-3 * dpi / 0.0254)
    assert w == round(7 * square_px) + 2 * margin
    corners, ids = detect_charuco(img, board)
    assert sorted(ids) == list(range(board.n_corners))
    expected = margin + (board.object_points(np.float64)[ids, :2] + 0.04) * (w - 2 * margin) / 0.28 - 0.5
    # OpenCV draws each square edge on the nearest pixel: half a dot (0.08 mm here) at most,
    # not accumulated over the board
    assert np.abs(corners - expected).max() < 0.75


def test_bad_print_resolution(tmp_path):
    with pytest.raises(InputError, match="dpi"):
        board_image(parse_board(SPEC), 20)
    with pytest.raises(InputError, match="at least 3 px per marker cell"):
        board_image(parse_board("charuco:7x5,square=4mm,marker=3mm,dict=DICT_4X4_50"), 60)


def _warped_views(tmp_path, board, shifts):
    """Views of the print through known homographies; ``shifts`` move it off the image."""
    print_img = board_image(board, 50, margin_mm=15)  # 610 x 453 px
    views = []
    for k, (dx, dy) in enumerate(shifts):
        H = np.array([[0.8, 0.04 * (k % 3 - 1), 60 + dx], [0.03 * (k % 2), 0.8, 40 + dy],
                      [1e-5 * k, 0, 1]])
        for side, extra in (("left", 0.0), ("right", -25.0)):
            Hs = np.array([[1, 0, extra], [0, 1, 0], [0, 0, 1]]) @ H
            img = cv2.warpPerspective(print_img, Hs, (640, 480), flags=cv2.INTER_AREA,
                                      borderValue=128)
            cv2.imwrite(str(tmp_path / f"{side}_{k:02d}.png"), img)
        views.append(H)
    return find_image_pairs(tmp_path)


def test_partial_views_are_used_and_counted(tmp_path):
    board = parse_board(SPEC)
    shifts = [(0, 0), (40, 30), (-260, 0), (0, -200), (260, 40), (-520, 0)]
    views = detect_views(_warped_views(tmp_path, board, shifts), board)
    assert len(views.names) == 5 and views.ids is not None
    assert views.partial_views == 3  # the three shifted ones that still show >= 6 corners
    for k, ids in enumerate(views.ids):
        assert len(ids) == len(views.left_px[k]) == len(views.right_px[k]) >= MIN_CORNERS
        np.testing.assert_allclose(views.object_points(k), board.object_points()[ids])
    assert [len(ids) for ids in views.ids[:2]] == [board.n_corners] * 2
    assert {r.name: r.reason for r in views.rejected} == {
        "left_05": "board not found in either image"}  # 520 px off: no marker left in view


def test_no_charuco_board_in_any_image(tmp_path):
    img = np.full((120, 160), 128, np.uint8)
    for side, grey in (("left", img), ("right", img - 1)):  # two images, not one twice
        cv2.imwrite(str(tmp_path / f"{side}_00.png"), grey)
    with pytest.raises(BoardNotFoundError, match="no ChArUco corner"):
        detect_views(find_image_pairs(tmp_path), parse_board(SPEC))


def test_a_chessboard_set_is_no_charuco_set(calib_data):
    air = calib_data.parent / "air"
    pairs = find_image_pairs(air)[:2]
    with pytest.raises(BoardNotFoundError, match="check the dictionary"):
        detect_views(pairs, parse_board(SPEC))


@pytest.mark.parametrize("args, words", [
    (["--board", SPEC, "--corners", "6x4"], "expected --board or --corners/--square, got both"),
    (["--corners", "6x4"], "got --corners only"),
    ([], "got neither"),
    (["--board", SPEC, "--medium", "water", "--refractive"], "expected a chessboard"),
])
def test_calibrate_board_options(tmp_path, args, words):
    res = CliRunner().invoke(main, ["calibrate", str(tmp_path), *args, "-o",
                                    str(tmp_path / "c.yaml")])
    assert res.exit_code == 2, res.output
    assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "c.yaml").exists()


def test_synth_board_command(tmp_path):
    out = tmp_path / "b.png"
    res = CliRunner().invoke(main, ["synth", "board", SPEC, str(out), "--dpi", "100"])
    assert res.exit_code == 0, res.output
    # 7 x 5 squares of 40 mm and 2 x 10 mm margin, each rounded to whole dots at 100 dpi
    assert "1180x865 px at 100 dpi = 299.7 x 219.7 mm" in res.output
    assert "should be 40 mm" in res.output and out.is_file()


@pytest.mark.slow
def test_rendered_set_with_partial_views_calibrates_like_a_chessboard_set(tmp_path):
    """A rendered ChArUco set (8 whole views + 6 cut by the image border) and a chessboard set
    of the same 8 poses, bare lenses in air (the pinhole model is then exact: truth known).

    Tolerance 0.6 %: at 640 x 480 with 24-corner boards, corner noise of 0.2-0.25 px (both
    detectors, measured against the truth) gives f and B errors of 0.1-0.5 % for either
    board (docs/calibration.md); the 0.1 % of the issue needs more views or pixels.
    """
    from uwrange.synth.bundle import write_calibration_set
    from uwrange.synth.rig import default_rig
    from uwrange.calib.board import detect_corners

    rig = replace(default_rig((640, 480)), port_left=None, port_right=None)
    charuco = parse_board(SPEC)
    chess = BoardSpec(6, 4, 0.04)
    write_calibration_set(tmp_path / "charuco", rig, board=charuco, n_views=8, seed=3,
                          partial_views=6)
    write_calibration_set(tmp_path / "chess", rig, board=chess, n_views=8, seed=3)
    f_true, b_true = rig.left.K[0, 0], float(np.linalg.norm(rig.T))
    errors = {}
    for name, board in (("chess", chess), ("charuco", charuco)):
        pairs = find_image_pairs(tmp_path / name)
        views = detect_views(pairs, board)
        c = calibrate_views(views, min_views=6).calibration
        errors[name] = (c.K_left[0, 0] / f_true - 1, c.baseline_m / b_true - 1)
        if name == "charuco":
            truth = json.loads((tmp_path / name / "truth.json").read_text())
            cut = [v["left"] for v in truth["views"] if not np.all(
                (np.array(v["corners_left_px"]) >= 0) & (np.array(v["corners_left_px"]) < [640, 480]))]
            used_cut = [n for n in views.names if n + ".jpg" in cut]
            assert len(used_cut) >= 4 and views.partial_views >= len(used_cut)
            # a chessboard detector cannot use them: the whole board is not in view
            for n in used_cut:
                img = cv2.imread(str(tmp_path / name / (n + ".jpg")), cv2.IMREAD_GRAYSCALE)
                assert not detect_corners(img, chess.pattern_size).found
    for name, (df, db) in errors.items():
        assert abs(df) < 0.006 and abs(db) < 0.006, (name, errors)


def test_partial_views_need_a_charuco_board(tmp_path):
    from uwrange.synth.bundle import write_calibration_set
    from uwrange.synth.rig import default_rig

    with pytest.raises(InputError, match="partial views with a ChArUco board only"):
        write_calibration_set(tmp_path / "x", default_rig((160, 120)), board=BoardSpec(6, 4, 0.04),
                              n_views=1, partial_views=2)
    assert not (tmp_path / "x").exists()
