"""Frame sources: folders, globs, videos and side-by-side streams, thinning, and their errors."""

import cv2
import numpy as np
import pytest

from uwrange.errors import ImageError, InputError
from uwrange.io.sources import (
    Frame,
    FrameError,
    open_source,
    parse_position,
    source_kind,
)

W, H = 64, 48


def _frames(n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (H, W, 3), dtype=np.uint8) for _ in range(n)]


def _write_dir(path, side, images, pattern="{side}_{i:04d}.png"):
    path.mkdir(parents=True, exist_ok=True)
    for i, img in enumerate(images):
        cv2.imwrite(str(path / pattern.format(side=side, i=i)), img)
    return path


def _write_video(path, images, fps=10.0):
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h))
    assert writer.isOpened()
    for img in images:
        writer.write(img)
    writer.release()
    return path


def test_kinds(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "v.avi").write_bytes(b"x")
    assert source_kind(tmp_path / "d") == "dir"
    assert source_kind(str(tmp_path / "*.png")) == "glob"
    assert source_kind(tmp_path / "v.avi") == "video"
    assert source_kind(tmp_path / "missing.png") == "image"


def test_folders_matched_by_name_and_thinned(tmp_path):
    left, right = _frames(7, 1), _frames(7, 2)
    ld = _write_dir(tmp_path / "L", "left", left)
    rd = _write_dir(tmp_path / "R", "right", right)
    src = open_source(ld, rd)
    assert len(src) == 7 and src.kind == "dir"
    got = list(src)
    assert [f.index for f in got] == list(range(7)) and all(f.time_s is None for f in got)
    assert all(isinstance(f, Frame) for f in got)
    for f in got:  # PNG is lossless: the arrays are the ones written
        assert np.array_equal(f.left, left[f.index]) and np.array_equal(f.right, right[f.index])
        assert f.left_label.endswith(f"left_{f.index:04d}.png")
    thin = open_source(ld, rd, every=2, start=1, stop="6")
    assert [f.index for f in thin] == [1, 3, 5] and len(thin) == 3


def test_right_images_in_grey(tmp_path):
    """``right_gray``: the right images decoded in grey (the matcher's input), the left ones in
    colour; a grey PNG decode is the luma of the colour one within a grey level."""
    left, right = _frames(2, 3), _frames(2, 4)
    ld = _write_dir(tmp_path / "L", "left", left)
    rd = _write_dir(tmp_path / "R", "right", right)
    for f in open_source(ld, rd, right_gray=True):
        assert f.left.shape == (H, W, 3) and f.right.shape == (H, W)
        luma = cv2.cvtColor(right[f.index], cv2.COLOR_BGR2GRAY).astype(int)
        assert np.abs(f.right.astype(int) - luma).max() <= 1
    assert open_source(ld, rd).right_gray is False


def test_glob_sources(tmp_path):
    _write_dir(tmp_path, "left", _frames(3, 1))
    _write_dir(tmp_path, "right", _frames(3, 2))
    src = open_source(str(tmp_path / "left_*.png"), str(tmp_path / "right_*.png"))
    assert [f.index for f in src] == [0, 1, 2] and src.kind == "glob"


def test_folder_errors(tmp_path):
    (tmp_path / "empty").mkdir()
    ld = _write_dir(tmp_path / "L", "left", _frames(4))
    with pytest.raises(InputError, match="got none"):
        open_source(tmp_path / "empty", ld)
    rd = _write_dir(tmp_path / "R", "right", _frames(3))
    with pytest.raises(InputError, match=r"unequal counts \(4 in .*, 3 in .*\).*LEFT only: left_0003.png"):
        open_source(ld, rd)
    other = _write_dir(tmp_path / "O", "right", _frames(4), pattern="img_{i:03d}.png")
    with pytest.raises(InputError, match="8 unmatched names; in LEFT only: left_0000.png"):
        open_source(ld, other)
    with pytest.raises(InputError, match="same kind"):
        open_source(ld, ld / "left_0000.png")
    with pytest.raises(InputError, match="only LEFT"):
        open_source(ld)
    with pytest.raises(InputError, match="drop it"):
        open_source(ld, ld, side_by_side=True)
    with pytest.raises(InputError, match="frame index for images"):
        open_source(ld, ld, start="1.5s")
    with pytest.raises(InputError, match="--every >= 1"):
        open_source(ld, ld, every=0)
    with pytest.raises(InputError, match="--stop after --start"):
        open_source(ld, ld, start=3, stop=2)
    with pytest.raises(InputError, match="before the end"):
        open_source(ld, ld, start=9)


def test_unreadable_frame_reported_with_index_and_file(tmp_path):
    ld = _write_dir(tmp_path / "L", "left", _frames(4))
    rd = _write_dir(tmp_path / "R", "right", _frames(4))
    (rd / "right_0002.png").write_bytes(b"not a png")
    items = list(open_source(ld, rd).frames(errors="yield"))
    assert [type(i).__name__ for i in items] == ["Frame", "Frame", "FrameError", "Frame"]
    assert "frame 2:" in str(items[2].error) and "right_0002.png" in str(items[2].error)
    with pytest.raises(ImageError, match="frame 2: .*right_0002.png"):
        list(open_source(ld, rd))
    with pytest.raises(InputError, match="errors 'raise' or 'yield'"):
        list(open_source(ld, rd).frames(errors="ignore"))


def test_side_by_side_folder(tmp_path):
    left, right = _frames(2, 1), _frames(2, 2)
    sbs = [np.hstack([a, b]) for a, b in zip(left, right)]
    d = _write_dir(tmp_path / "S", "sbs", sbs)
    got = list(open_source(d, side_by_side=True))
    assert len(got) == 2
    for f in got:
        assert np.array_equal(f.left, left[f.index]) and np.array_equal(f.right, right[f.index])
    odd = _write_dir(tmp_path / "odd", "sbs", [np.zeros((H, 2 * W + 1, 3), np.uint8)])
    (item,) = open_source(odd, side_by_side=True).frames(errors="yield")
    assert isinstance(item, FrameError) and "even width" in str(item.error)


def test_videos_paired_by_index_lossless_and_timed(tmp_path):
    left, right = _frames(6, 1), _frames(6, 2)
    lv = _write_video(tmp_path / "l.avi", left)
    rv = _write_video(tmp_path / "r.avi", right)
    sv = _write_video(tmp_path / "s.avi", [np.hstack([a, b]) for a, b in zip(left, right)])
    for src in (open_source(lv, rv), open_source(sv, side_by_side=True)):
        got = list(src)
        assert [f.index for f in got] == list(range(6))
        assert [f.time_s for f in got] == pytest.approx([i / 10 for i in range(6)])
        for f in got:  # FFV1 is lossless
            assert np.array_equal(f.left, left[f.index]) and np.array_equal(f.right, right[f.index])
    # times: 0.2 s is frame 2 (10 fps), stop before 0.5 s
    assert [f.index for f in open_source(lv, rv, start="0.2s", stop="0.5s")] == [2, 3, 4]
    assert [f.index for f in open_source(lv, rv, every=4)] == [0, 4]


@pytest.mark.parametrize("offset", [2, -2])
def test_free_running_videos_paired_with_an_offset(tmp_path, offset):
    """Right frame i + offset shows left frame i: one scene (frames s_0..s_11) filmed by two
    cameras started apart, the right one 2 frames earlier (offset 2: right frame j is s_j) or
    2 frames later (offset -2: right frame j is s_(j+4)), the videos of different lengths."""
    scene = _frames(12, 3)
    left = scene[2:10]                                   # left frame i is s_(i+2)
    right = scene[2 - offset:11]                         # right frame j is s_(j+2-offset)
    lv, rv = _write_video(tmp_path / "l.avi", left), _write_video(tmp_path / "r.avi", right)
    with pytest.raises(InputError, match="same number of frames"):
        open_source(lv, rv)                              # unequal, and no offset given
    got = list(open_source(lv, rv, offset_frames=offset))
    first = max(0, -offset)
    assert got[0].index == first and got[0].time_s == pytest.approx(first / 10)
    for f in got:
        assert np.array_equal(f.left, left[f.index]) and np.array_equal(f.right, left[f.index])
    assert len(got) == min(len(left), len(right) - offset) - first
    with pytest.raises(InputError, match="frames in common"):
        open_source(lv, rv, offset_frames=40)
    d = _write_dir(tmp_path / "L", "left", left[:2])
    with pytest.raises(InputError, match="two videos"):
        open_source(d, _write_dir(tmp_path / "R", "right", left[:2]), offset_frames=1)


def test_video_errors(tmp_path):
    lv = _write_video(tmp_path / "l.avi", _frames(6))
    short = _write_video(tmp_path / "short.avi", _frames(5))
    with pytest.raises(InputError, match="same number of frames, got 6 in .*l.avi and 5 in .*short.avi"):
        open_source(lv, short)
    (tmp_path / "bad.avi").write_bytes(b"\x00" * 1000)
    with pytest.raises(ImageError, match="cannot"):
        open_source(tmp_path / "bad.avi", side_by_side=True)
    with pytest.raises(ImageError, match="no such file"):
        open_source(tmp_path / "none.avi", side_by_side=True)


def test_truncated_video_reports_the_frame(tmp_path):
    big = _frames(8, 3)
    v = _write_video(tmp_path / "v.avi", [np.hstack([a, a]) for a in big])
    data = v.read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # header still claims 8 frames
    items = list(open_source(cut, side_by_side=True).frames(errors="yield"))
    good = [i for i in items if isinstance(i, Frame)]
    bad = [i for i in items if isinstance(i, FrameError)]
    assert 0 < len(good) < 8 and bad
    assert f"frame {bad[0].index}" in str(bad[0].error) and "cut.avi" in str(bad[0].error)
    assert [f.index for f in good] == list(range(len(good)))


def test_parse_position():
    assert parse_position("12").frame == 12 and parse_position("12.5s").time_s == 12.5
    assert parse_position(None) is None and parse_position(3).frame == 3
    with pytest.raises(InputError, match="frame index"):
        parse_position("abc")
    with pytest.raises(InputError, match=">= 0"):
        parse_position("-1")
    with pytest.raises(InputError, match="time >= 0"):
        parse_position("-2s")
