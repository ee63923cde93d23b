"""uwrange sync: offsets of rendered free-running video pairs with known truth (docs/sync.md).

The renderer (uwrange/synth/videos.py) gives each camera its own clock: right frame
``o + drift * i`` shows left frame ``i``; a fractional ``o`` is rendered at its own time
samples (sub-frame motion, box exposure), so no estimate can read the answer off the files.
Tolerances: integer offsets must round to the truth, fractional ones within 0.1 frame (the
issue's requirement; measured errors are 0.00-0.04 frame, docs/sync.md).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from click.testing import CliRunner

from uwrange.calib.file import write_calibration
from uwrange.cli import main
from uwrange.errors import NoSignalError
from uwrange.sync.flash import find_events, match_events
from uwrange.sync.run import MIN_FRAMES, sync_videos
from uwrange.sync.xcorr import correlate
from uwrange.synth.videos import SyncVideoSpec, render_sync_videos


@pytest.fixture(scope="module")
def pairs(tmp_path_factory):
    """Rendered pairs by name, rendered once for the module (about 1 s each)."""
    root = tmp_path_factory.mktemp("sync")
    specs = {
        "integer": SyncVideoSpec(offset_frames=3, seed=1),
        "fraction": SyncVideoSpec(offset_frames=-2.4, seed=2),
        "flash": SyncVideoSpec(offset_frames=1.7, seed=3, flash_on_s=1.013, flash_off_s=1.9),
        "drift": SyncVideoSpec(offset_frames=1.3, drift=0.004, frames_left=120,
                               frames_right=120, seed=4),
        "flash_drift": SyncVideoSpec(offset_frames=-0.6, drift=0.004, frames_left=120,
                                     frames_right=120, seed=5, flash_on_s=0.4,
                                     flash_off_s=3.5),
        "static": SyncVideoSpec(static=True, frames_left=40, frames_right=40, seed=6),
        "short": SyncVideoSpec(frames_left=40, frames_right=MIN_FRAMES - 4, seed=7),
        "fps25": SyncVideoSpec(fps=25.0, frames_left=40, frames_right=40, seed=8),
    }
    out = {}
    for name, spec in specs.items():
        pair = render_sync_videos(root / name, spec)
        calib = write_calibration(pair.calibration, root / name / "calib.yaml")
        out[name] = (pair, calib)
    return out


def _cli(*args):
    return CliRunner().invoke(main, ["sync", *map(str, args)])


def _json(pair, calib=None, *extra):
    args = [pair.left, pair.right, "--json", *extra] + ([] if calib is None else ["--calib", calib])
    res = _cli(*args)
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_integer_offset_is_exact_and_the_geometry_rejects_its_neighbours(pairs):
    pair, calib = pairs["integer"]
    doc = _json(pair, calib)
    assert doc["method"] == "image"
    assert round(doc["offset_frames"]) == 3
    assert abs(doc["offset_frames"] - 3) < 0.1
    assert doc["offset_s"] == pytest.approx(doc["offset_frames"] / 30.0)
    assert 0 < doc["confidence"] <= 1
    geo = doc["geometry"]
    rms = geo["vertical_rms_px"]
    assert geo["accepted"] and geo["features"] > 100
    # the panel moves up to ~14 px per 0.5 s: one frame off is >1 px of vertical motion
    assert rms[1] < 0.6 and rms[0] > 2 * rms[1] and rms[2] > 2 * rms[1]


def test_fractional_offset_within_a_tenth_of_a_frame(pairs):
    pair, _ = pairs["fraction"]
    doc = _json(pair)
    assert doc["offset_frames"] == pytest.approx(-2.4, abs=0.1)


def test_flash_gives_the_offset_and_the_image_agrees(pairs):
    pair, calib = pairs["flash"]
    doc = _json(pair, calib)
    assert doc["method"] == "flash"
    assert doc["offset_frames"] == pytest.approx(1.7, abs=0.1)
    by_method = {e["method"]: e for e in doc["estimates"]}
    assert by_method["image"]["offset_frames"] == pytest.approx(1.7, abs=0.1)
    assert len(by_method["flash"]["events"]) == 2  # on and off
    assert doc["geometry"]["accepted"]


def test_drift_from_the_image_signal(pairs):
    pair, calib = pairs["drift"]
    doc = _json(pair, calib)
    assert doc["offset_frames"] == pytest.approx(1.3, abs=0.1)
    drift = doc["drift"]
    assert drift["significant"]
    # two 40-frame windows 78 frames apart, each offset to ~0.03 frame: ~25 % (docs/sync.md)
    assert drift["drift_ppm"] == pytest.approx(4000, rel=0.3)
    for key, frame in (("offset_frames_start", 0), ("offset_frames_end", 1)):
        truth = pair.spec.truth_offset(drift["left_frames"][frame])
        assert drift[key] == pytest.approx(truth, abs=0.1)
    assert doc["geometry"]["accepted"]


def test_drift_from_a_flash_on_and_off(pairs):
    pair, _ = pairs["flash_drift"]
    doc = _json(pair)
    assert doc["method"] == "flash"
    assert doc["offset_frames"] == pytest.approx(-0.6, abs=0.1)
    assert doc["drift"]["method"] == "flash" and doc["drift"]["significant"]
    assert doc["drift"]["drift_ppm"] == pytest.approx(4000, rel=0.1)


def test_output_file_holds_the_printed_document(pairs, tmp_path):
    pair, _ = pairs["integer"]
    out = tmp_path / "sync.json"
    doc = _json(pair, None, "-o", out)
    assert json.loads(out.read_text()) == doc


def test_text_summary(pairs):
    pair, calib = pairs["integer"]
    res = _cli(pair.left, pair.right, "--calib", calib)
    assert res.exit_code == 0, res.output
    first = res.output.splitlines()[0]
    assert first.startswith("offset: right frame i +") and "method image" in first
    assert round(float(first.split()[4])) == 3 and "accepted" in res.output


@pytest.mark.parametrize("case, code, words", [
    ("static", 1, "expected a signal common to"),
    ("short", 2, f"expected at least {MIN_FRAMES} frames"),
    ("fps", 2, "expected two videos of one frame rate"),
    ("not_video", 2, "expected a video OpenCV can open"),
    ("max_offset", 2, "expected --max-offset between"),
])
def test_bad_input_is_one_line_and_writes_nothing(pairs, tmp_path, case, code, words):
    left, right = pairs["integer"][0].left, pairs["integer"][0].right
    extra = []
    if case in ("static", "short"):
        left, right = pairs[case][0].left, pairs[case][0].right
    elif case == "fps":
        right = pairs["fps25"][0].right
    elif case == "not_video":
        left = tmp_path / "notes.avi"
        left.write_text("not a video")
    else:
        extra = ["--max-offset", "89"]
    out = tmp_path / "sync.json"
    res = _cli(left, right, "-o", out, *extra)
    assert res.exit_code == code, res.output
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in res.output
    assert not out.exists()


def test_no_signal_raises_from_the_library(pairs):
    pair, _ = pairs["static"]
    with pytest.raises(NoSignalError):
        sync_videos(pair.left, pair.right, audio=False)


def test_step_onset_formula_on_box_exposures():
    """A light switched on at t inside frame k lights (k + 1 - t) of it: t comes back."""
    rng = np.random.default_rng(0)
    for onset in (20.0, 20.3, 20.97, 31.5):
        frames = np.arange(60, dtype=np.float64)
        lit = np.clip(frames + 1 - onset, 0, 1) - np.clip(frames + 1 - (onset + 15), 0, 1)
        b = 80 + 50 * lit + rng.normal(0, 0.2, frames.size)
        events = find_events(b)
        assert [e.sign for e in events] == [1, -1]
        assert events[0].time_frames == pytest.approx(onset, abs=0.02)
        assert events[1].time_frames == pytest.approx(onset + 15, abs=0.02)


def test_events_match_under_a_lag_and_a_spurious_event_is_left_out():
    on = np.r_[np.zeros(20), np.ones(10), np.zeros(30)]
    b_left = 80 + 50 * on
    b_right = 80 + 50 * np.roll(on, 4)
    b_right[50] += 60  # a one-frame pulse in the right stream only
    pairs = match_events(find_events(b_left), find_events(b_right), max_lag=10)
    assert [round(r.time_frames - l.time_frames, 3) for l, r in pairs] == [4.0, 4.0]


def test_correlation_recovers_a_sub_sample_lag():
    t = np.arange(200.0)
    rng = np.random.default_rng(1)
    periods, phases = rng.uniform(8, 30, 5), rng.uniform(0, 6.3, 5)

    def signal(time):
        return np.sin(2 * np.pi * time[:, None] / periods + phases)

    c = correlate(signal(t), signal(t - 3.37), 20)  # right[i + 3.37] = left[i]
    assert c.lag_int == 3 and c.lag == pytest.approx(3.37, abs=0.01)
    assert c.peak > 0.99


def test_sound_tracks_give_a_sub_frame_offset(tmp_path):
    pytest.importorskip("av")
    spec = SyncVideoSpec(offset_frames=2.37, sound_clicks_s=(0.5, 1.7, 2.2), seed=9)
    pair = render_sync_videos(tmp_path, spec)
    doc = _json(pair)
    assert doc["method"] == "audio"
    assert doc["offset_frames"] == pytest.approx(2.37, abs=0.01)
    by_method = {e["method"]: e for e in doc["estimates"]}
    assert by_method["image"]["offset_frames"] == pytest.approx(2.37, abs=0.1)
    res = _cli(pair.left, pair.right, "--json", "--no-audio")
    assert json.loads(res.stdout)["method"] == "image"


def test_calibration_of_another_size_is_refused(pairs, tmp_path):
    from dataclasses import replace as dc_replace

    from uwrange.synth.videos import sync_rig_calibration

    pair, _ = pairs["integer"]
    other = write_calibration(sync_rig_calibration(dc_replace(pair.spec, image_size=(320, 240))),
                              tmp_path / "big.yaml")
    res = _cli(pair.left, pair.right, "--calib", other)
    assert res.exit_code == 2 and "the calibrated size" in res.stderr


def test_renderer_refuses_too_short_videos(tmp_path):
    from uwrange.errors import InputError

    with pytest.raises(InputError, match="at least 2 frames"):
        render_sync_videos(tmp_path, SyncVideoSpec(frames_right=1))
