"""calibrate LEFT_VIDEO RIGHT_VIDEO: views chosen from two videos of a waved board.

The videos are exact pinhole warps of the board's print (uwrange/synth/videos.py,
render_board_videos: f = 500 px, B = 80 mm, no distortion), the right one 3 frames late,
with held poses (redundant frames) and blurred frames, so the truth of the calibration and of
the selection is known.
"""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from uwrange.calib.charuco import parse_board
from uwrange.cli import main
from uwrange.synth.videos import BoardVideoSpec, render_board_videos

SPEC = "charuco:9x7,square=30mm,marker=22mm,dict=DICT_5X5_100"


@pytest.mark.slow
def test_board_video_calibrates_to_the_truth_and_says_what_it_kept(tmp_path):
    spec = BoardVideoSpec(offset_frames=3)
    left, right, truth, blurred = render_board_videos(tmp_path, parse_board(SPEC), spec)
    out = tmp_path / "calib.yaml"
    res = CliRunner().invoke(main, ["calibrate", str(left), str(right), "--offset", "3",
                                    "--board", SPEC, "-o", str(out), "--json"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    video = doc["video"]
    assert video["pairs_read"] == len(spec.key_poses) * (spec.hold + spec.move)
    assert video["kept"] == doc["views_used"] + sum(
        1 for r in doc["views_rejected"] if r["reason"].startswith("outlier"))
    assert video["redundant"] >= len(spec.key_poses) * (spec.hold - 1) // 2  # held poses
    assert not set(video["kept_frames"]) & set(blurred)
    # f within 0.1 %, B within 0.15 % of the truth (measured: +0.08 %, +0.12 %)
    assert doc["left"]["fx"] == pytest.approx(truth.K_left[0, 0], rel=1e-3)
    assert doc["right"]["fx"] == pytest.approx(truth.K_right[0, 0], rel=1e-3)
    assert doc["baseline_m"] == pytest.approx(truth.baseline_m, rel=1.5e-3)
    assert out.is_file()
    # the wrong offset pairs frames of different poses: a worse fit
    res0 = CliRunner().invoke(main, ["calibrate", str(left), str(right), "--offset", "0",
                                     "--board", SPEC, "-o", str(tmp_path / "c0.yaml"), "--json"])
    if res0.exit_code == 0:
        assert json.loads(res0.stdout)["rms_px"]["stereo"] > 3 * doc["rms_px"]["stereo"]


def _blank_videos(tmp_path, sizes=((160, 120), (160, 120))):
    paths = []
    for name, size in zip(("left.avi", "right.avi"), sizes):
        path = tmp_path / name
        writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, size)
        for _ in range(8):
            writer.write(np.full((size[1], size[0], 3), 120, np.uint8))
        writer.release()
        paths.append(path)
    return paths


@pytest.mark.parametrize("case, words", [
    ("no_board", "expected the board in both videos, got it in no frame pair of 8"),
    ("sizes", "expected two videos of one frame size"),
    ("folder_and_video", "expected two videos"),
    ("three", "expected a FOLDER or LEFT_VIDEO RIGHT_VIDEO, got 3 arguments"),
])
def test_bad_video_input(tmp_path, case, words):
    sizes = ((160, 120), (200, 120)) if case == "sizes" else ((160, 120), (160, 120))
    left, right = _blank_videos(tmp_path, sizes)
    args = {"no_board": [left, right], "sizes": [left, right],
            "folder_and_video": [tmp_path, right], "three": [left, right, right]}[case]
    out = tmp_path / "c.yaml"
    res = CliRunner().invoke(main, ["calibrate", *map(str, args), "--board", SPEC, "-o",
                                    str(out)])
    assert res.exit_code == 2, res.output
    assert words in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_selection_options_are_checked(tmp_path):
    from uwrange.calib.video import views_from_videos
    from uwrange.errors import InputError

    left, right = _blank_videos(tmp_path)
    for kwargs in ({"every": 0}, {"max_views": 5}):
        with pytest.raises(InputError, match="expected --every >= 1"):
            views_from_videos(left, right, parse_board(SPEC), **kwargs)
