"""Sequences end to end: the same frames as folders, videos and side-by-side, in-process, with
--jobs and on a Dask LocalCluster; outputs written as they come; the smoother; bad input."""

import csv
import json
import math
import os
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import ROOT

from uwrange.calib.file import write_calibration
from uwrange.cli import main
from uwrange.errors import ImageError, InputError
from uwrange.io.sources import open_source
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource
from uwrange.pipeline.carry import FrameCarry
from uwrange.pipeline.sequence import measure_sequence
from uwrange.pipeline.sequence_outputs import CSV_COLUMNS, SequenceWriter
from uwrange.pipeline.smoothing import CHI2_1DOF_99, DepthTracker, SmootherConfig
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration

SIZE = (480, 360)
N = 4


def _video(path, images, fps=10.0):
    h, w = images[0].shape[:2]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (w, h))
    for img in images:
        writer.write(img)
    writer.release()
    return path


@pytest.fixture(scope="module")
def seq(tmp_path_factory):
    """A 480x360 water scene at 0.7 m; N frames of it with fresh sensor noise, written as two
    folders, two FFV1 videos and one side-by-side FFV1 video (all lossless)."""
    root = tmp_path_factory.mktemp("seq")
    rig = default_rig(SIZE, medium_index=1.34)
    write_scene(root / "s", rig, PipeSceneSpec(0.7, "clear", seed=2), supersample=1)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    base = [cv2.imread(str(root / "s" / f"{side}.jpg")).astype(np.int16) for side in ("left", "right")]
    rng = np.random.default_rng(7)
    frames = [[np.clip(b + rng.normal(0, 2.0, b.shape), 0, 255).astype(np.uint8) for b in base]
              for _ in range(N)]
    for side, k in (("left", 0), ("right", 1)):
        (root / side).mkdir()
        for i, f in enumerate(frames):
            cv2.imwrite(str(root / side / f"{side}_{i:03d}.png"), f[k])
        _video(root / f"{side}.avi", [f[k] for f in frames])
    _video(root / "sbs.avi", [np.hstack(f) for f in frames])
    truth = json.loads((root / "s" / "truth.json").read_text())["target"]["median_depth_m"]
    return {"root": root, "calib": calib, "mask": root / "s" / "target_mask.png", "truth_m": truth}


@pytest.fixture(scope="module")
def pipeline(seq):
    return Pipeline(seq["calib"], RunConfig(min_distance_m=0.4, max_distance_m=3.0))


def _depths(results):
    return [(r.frame, tuple(t["depth_m"] for t in r.targets)) for r in results]


@pytest.fixture(scope="module")
def reference(seq, pipeline):
    r = seq["root"]
    # Every frame on its own (no carry-over): the reference the other routes must equal.
    results = list(measure_sequence(open_source(r / "left", r / "right"), pipeline, request=MeasureRequest(source=TargetSource("mask", mask_path=seq["mask"]))))
    return results


def test_folders_measured_against_truth(seq, reference):
    assert [r.frame for r in reference] == list(range(N))
    for r in reference:
        (t,) = r.targets
        # truth calibration, 480x360: within 1 % like the single-pair test
        assert t["reliable"] and abs(t["depth_m"] / seq["truth_m"] - 1) < 0.01
        assert r.document["frame"] == r.frame and r.document["left"].endswith(f"left_{r.frame:03d}.png")
        assert r.measurement is not None and r.measurement.result.targets[0].depth_m == t["depth_m"]
    # fresh noise per frame: the frames are not identical, so neither are the depths
    assert len({r.targets[0]["depth_m"] for r in reference}) > 1


def test_videos_and_side_by_side_give_identical_depths(seq, pipeline, reference):
    r, src = seq["root"], TargetSource("mask", mask_path=seq["mask"])
    two = list(measure_sequence(open_source(r / "left.avi", r / "right.avi"), pipeline, request=MeasureRequest(source=src), carry=FrameCarry()))
    sbs = list(measure_sequence(open_source(r / "sbs.avi", side_by_side=True), pipeline, request=MeasureRequest(source=src), carry=FrameCarry()))
    assert _depths(two) == _depths(sbs)  # bit-identical: FFV1 is lossless
    # Carried over from frame to frame (as `measure` does in one process): a carried range may
    # move SGBM's values by a 1/16 px step on some pixels; far below the depth's uncertainty.
    for (f1, a), (f2, b) in zip(_depths(two), _depths(reference)):
        assert f1 == f2 and a == pytest.approx(b, rel=1e-4)
    assert [x.time_s for x in two] == pytest.approx([i / 10 for i in range(N)])
    assert two[0].left.endswith("left.avi") and sbs[0].right.endswith("sbs.avi")


def test_jobs_2_same_results_in_order(seq, pipeline, reference):
    r = seq["root"]
    got = list(measure_sequence(open_source(r / "left", r / "right"), pipeline, request=MeasureRequest(source=TargetSource("mask", mask_path=seq["mask"])), jobs=2))
    assert _depths(got) == _depths(reference)
    assert all(x.measurement is None and x.document is not None for x in got)


def test_dask_local_cluster_2_workers(seq, pipeline, reference):
    pytest.importorskip("distributed")
    r = seq["root"]
    got = list(measure_sequence(open_source(r / "left", r / "right"), pipeline, request=MeasureRequest(source=TargetSource("mask", mask_path=seq["mask"])), scheduler="local", dask_workers=2, dask_processes=False))
    assert _depths(got) == _depths(reference)


def test_dead_scheduler_fails_fast(seq, pipeline):
    pytest.importorskip("distributed")
    r = seq["root"]
    t0 = time.monotonic()
    with pytest.raises(InputError, match="expected a Dask scheduler at tcp://127.0.0.1:9"):
        next(measure_sequence(open_source(r / "left", r / "right"), pipeline, request=MeasureRequest(source=TargetSource("mask", mask_path=seq["mask"])), scheduler="tcp://127.0.0.1:9"))
    assert time.monotonic() - t0 < 10  # the limit, not a speed benchmark


def test_bad_frame_skip_or_stop(seq, pipeline, tmp_path, reference):
    r = seq["root"]
    left, right = tmp_path / "L", tmp_path / "R"
    left.mkdir(), right.mkdir()
    for i in range(N):
        for side, d in (("left", left), ("right", right)):
            os.link(r / side / f"{side}_{i:03d}.png", d / f"{side}_{i:03d}.png")
    (right / "right_002.png").unlink()
    (right / "right_002.png").write_bytes(b"broken")
    src = TargetSource("mask", mask_path=seq["mask"])
    got = list(measure_sequence(open_source(left, right), pipeline, request=MeasureRequest(source=src), on_error="skip", carry=FrameCarry()))
    assert [x.frame for x in got] == [0, 1, 2, 3]
    assert got[2].error is not None and "frame 2" in str(got[2].error) and "right_002.png" in str(got[2].error)
    # Frame 3 carried over from frame 1 (frame 2 failed): within a 1/16 px step's effect.
    assert got[3].targets[0]["depth_m"] == pytest.approx(reference[3].targets[0]["depth_m"], rel=1e-4)
    seen = []
    with pytest.raises(ImageError, match="frame 2"):
        for x in measure_sequence(open_source(left, right), pipeline, request=MeasureRequest(source=src), on_error="stop"):
            seen.append(x.frame)
    assert seen == [0, 1]  # everything before the bad frame came out first
    with pytest.raises(InputError, match="on_error"):
        measure_sequence(open_source(left, right), pipeline, on_error="ignore")
    with pytest.raises(InputError, match="--jobs >= 1"):
        measure_sequence(open_source(left, right), pipeline, jobs=0)
    with pytest.raises(InputError, match="either --jobs or --scheduler"):
        measure_sequence(open_source(left, right), pipeline, jobs=2, scheduler="local")


def test_writer_files(seq, reference, tmp_path):
    with SequenceWriter(tmp_path / "o") as w:
        for r in reference:
            w.add(r)
    lines = (tmp_path / "o" / "results.jsonl").read_text().splitlines()
    docs = [json.loads(x) for x in lines]
    assert [d["frame"] for d in docs] == list(range(N))
    assert docs[1]["targets"][0]["depth_m"] == reference[1].targets[0]["depth_m"]
    with open(tmp_path / "o" / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == list(CSV_COLUMNS) and len(rows) == N
    # Every row has every column (DictReader puts extra cells under None, missing ones as None).
    assert all(None not in row and None not in row.values() for row in rows)
    assert {row["calibrated_depths"] for row in rows} <= {"", "inside", "nearer", "farther"}
    assert float(rows[2]["depth_m"]) == pytest.approx(reference[2].targets[0]["depth_m"], rel=1e-5)
    png = cv2.imread(str(tmp_path / "o" / "range.png"))
    assert png is not None and png.shape == (600, 1200, 3)
    with pytest.raises(InputError, match="writable output folder"):
        (tmp_path / "file").write_text("x")
        SequenceWriter(tmp_path / "file")


# ------------------------------------------------------------------ smoother

def test_smoother_gates_a_false_blob_and_beats_raw():
    """Constant-velocity approach 1.5 -> 0.5 m over 40 frames, 0.6 % noise (reported as 0.4 %,
    the usual underestimate), one frame where only a false blob at 2.6 m is seen."""
    truth = np.linspace(1.5, 0.5, 40)
    raw_rms, smooth_rms = [], []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        meas = truth + rng.normal(0, 1, 40) * 0.006 * truth
        tr, est = DepthTracker(), np.full(40, np.nan)
        for i in range(40):
            z = 2.6 if i == 20 else meas[i]
            per_target, tracks = tr.update([z], [0.004 * truth[i]])
            if i == 20:
                (new,) = [t for t in tracks if t.updated]
                (coast,) = [t for t in tracks if not t.updated]
                assert per_target[0].track == new.track != coast.track  # a track of its own
                assert abs(coast.depth_m - truth[i]) < 0.02  # the real track was not dragged
                est[i] = coast.depth_m
            else:
                assert per_target[0].track == 1  # one persistent track
                est[i] = per_target[0].depth_m
        ok = np.arange(40) != 20
        raw_rms.append(np.sqrt(np.mean((meas - truth)[ok] ** 2)))
        smooth_rms.append(np.sqrt(np.mean((est - truth)[5:] ** 2)))  # after 5 frames of warm-up
    # measured: raw 6.1 mm, smoothed 3.9 mm mean RMS over the 10 seeds
    assert np.mean(smooth_rms) < 0.75 * np.mean(raw_rms)


def test_smoother_track_ends_and_restarts():
    tr = DepthTracker(SmootherConfig(max_misses=2))
    tr.update([1.0], [0.01])
    tr.update([float("nan")], [float("nan")])  # an unreliable target joins nothing
    _, tracks = tr.update([], [])
    assert tracks == []  # two misses: ended
    per_target, _ = tr.update([3.0], [0.01])
    assert per_target[0].track == 2 and per_target[0].depth_m == 3.0
    assert CHI2_1DOF_99 == pytest.approx(2.5758293035489 ** 2)  # z_{0.995}^2


def test_smoother_errors():
    with pytest.raises(InputError, match="accel_sigma_mps2 > 0"):
        SmootherConfig(accel_sigma_mps2=0)
    with pytest.raises(InputError, match="max_misses >= 1"):
        SmootherConfig(max_misses=0)
    with pytest.raises(InputError, match="one uncertainty per depth"):
        DepthTracker().update([1.0], [])


# ------------------------------------------------------------------ CLI

def _run(args):
    return CliRunner().invoke(main, ["measure", *map(str, args)])


def _base(seq):
    return ["--calib", seq["calib"], "--mask", seq["mask"], "--min-distance", "0.4",
            "--max-distance", "3"]


def test_cli_sequence_json_lines_and_out(seq, reference, tmp_path):
    r = seq["root"]
    out = tmp_path / "o"
    res = _run([r / "sbs.avi", "--side-by-side", *_base(seq), "--json", "--out", out, "--smooth",
                "--quiet", "--save-frames", "--every", "2", "--full-every", "1"])
    assert res.exit_code == 0, res.output
    docs = [json.loads(x) for x in res.stdout.splitlines()]
    assert [d["frame"] for d in docs] == [0, 2]
    for d in docs:
        assert d["format"] == "uwrange-measure/1" and d["left"].endswith("sbs.avi")
        t = d["targets"][0]
        assert t["depth_m"] == reference[d["frame"]].targets[0]["depth_m"]  # raw kept as is
        assert t["track"] == 1 and math.isfinite(t["depth_smoothed_m"])
    assert (out / "results.jsonl").read_text().count("\n") == 2
    assert (out / "frames" / "frame_000002" / "overlay.png").is_file()
    assert (out / "range.png").is_file()


def test_cli_human_output_and_progress(seq, tmp_path):
    r = seq["root"]
    res = _run([r / "left", r / "right", *_base(seq), "--stop", "2"])
    assert res.exit_code == 0, res.output
    lines = res.stdout.splitlines()
    assert lines[0].startswith("frame 0: target 1: ") and "mm" in lines[0] and len(lines) == 2
    assert "frames: 2/2" in res.stderr and "frames/s" in res.stderr


@pytest.mark.parametrize("case, needle, code", [
    ("empty_dir", "got none", 2),
    ("unequal", "unequal counts", 2),
    ("bad_video", "OpenCV can open", 2),
    ("dead_scheduler", "expected a Dask scheduler", 2),
    ("stop_on_bad_frame", "frame 1", 2),
    ("nothing_measured", "no frame could be measured", 1),
    ("sequence_option_on_pair", "expected a sequence", 2),
    ("save_frames_no_out", "--out DIR", 2),
])
def test_cli_bad_input(seq, tmp_path, case, needle, code):
    r = seq["root"]
    left, right = r / "left", r / "right"
    extra = []
    if case == "empty_dir":
        (tmp_path / "e").mkdir()
        left = tmp_path / "e"
    elif case == "unequal":
        (tmp_path / "u").mkdir()
        os.link(r / "right" / "right_000.png", tmp_path / "u" / "right_000.png")
        right = tmp_path / "u"
    elif case == "bad_video":
        (tmp_path / "v.avi").write_bytes(b"\x00" * 500)
        left, right = tmp_path / "v.avi", r / "right.avi"
    elif case == "dead_scheduler":
        pytest.importorskip("distributed")
        extra = ["--scheduler", "tcp://127.0.0.1:9"]
    elif case in ("stop_on_bad_frame", "nothing_measured"):
        (tmp_path / "b").mkdir(), (tmp_path / "a").mkdir()
        for i in range(2):
            os.link(r / "left" / f"left_{i:03d}.png", tmp_path / "a" / f"left_{i:03d}.png")
        left = tmp_path / "a"
        (tmp_path / "b" / "right_001.png").write_bytes(b"broken")
        if case == "stop_on_bad_frame":
            os.link(r / "right" / "right_000.png", tmp_path / "b" / "right_000.png")
            extra = ["--on-error", "stop", "--out", tmp_path / "o"]
        else:
            (tmp_path / "b" / "right_000.png").write_bytes(b"broken")
        right = tmp_path / "b"
    elif case == "sequence_option_on_pair":
        left, right = r / "left" / "left_000.png", r / "right" / "right_000.png"
        extra = ["--every", "2"]
    elif case == "save_frames_no_out":
        extra = ["--save-frames"]
    t0 = time.monotonic()
    res = _run([left, right, *_base(seq), "--quiet", *extra])
    assert res.exit_code == code, res.output
    errors = [x for x in res.stderr.splitlines() if x.startswith("uwrange: error")]
    assert len(errors) == 1 and needle in errors[0] and "Traceback" not in res.output, res.output
    if case == "stop_on_bad_frame":  # frame 0 was written before frame 1 stopped the run
        docs = [json.loads(x) for x in (tmp_path / "o" / "results.jsonl").read_text().splitlines()]
        assert [d["frame"] for d in docs] == [0] and docs[0]["targets"]
    if case == "dead_scheduler":
        assert time.monotonic() - t0 < 10


def _default_sigint():
    """A shell's background job starts with SIGINT ignored, and Python then installs no
    KeyboardInterrupt handler: give the child the default, as a terminal would."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_cli_ctrl_c_leaves_valid_files(seq, tmp_path):
    """SIGINT in the middle of a run: results.jsonl and results.csv hold whole lines only,
    the same frames in both, and the exit status is 130."""
    r = seq["root"]
    left, right = tmp_path / "L", tmp_path / "R"
    left.mkdir(), right.mkdir()
    n_frames = 12  # long enough to interrupt after two
    for i in range(n_frames):
        os.link(r / "left" / f"left_{i % N:03d}.png", left / f"left_{i:03d}.png")
        os.link(r / "right" / f"right_{i % N:03d}.png", right / f"right_{i:03d}.png")
    out = tmp_path / "o"
    proc = subprocess.Popen([sys.executable, "-c", "from uwrange.cli import main; main()", "measure", str(left), str(right),
                             *map(str, _base(seq)), "--out", str(out), "--quiet"],
                            cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            preexec_fn=_default_sigint)
    jsonl = out / "results.jsonl"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if jsonl.is_file() and jsonl.read_text().count("\n") >= 2:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert b"interrupted after" in err
    docs = [json.loads(x) for x in jsonl.read_text().splitlines()]  # every line whole
    with open(out / "results.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert 2 <= len(docs) < n_frames and [int(x["frame"]) for x in rows] == [d["frame"] for d in docs]


# ---------------------------------------------------------------- reading the next pair ahead

def test_read_ahead_keeps_the_order_and_reads_one_item_ahead():
    """Every item once, in order; while the consumer holds item k, item k + 1 is produced."""
    import threading

    from uwrange.pipeline.sequence import _read_ahead

    produced = []
    ahead = threading.Event()

    def items():
        for k in range(50):
            produced.append(k)
            if k == 1:
                ahead.set()
            yield k

    seen = []
    for k in _read_ahead(items()):
        if k == 0:
            assert ahead.wait(2.0), "the next item was not produced while the first was held"
        seen.append(k)
    assert seen == list(range(50)) and produced == list(range(50))


def test_read_ahead_raises_the_sources_error_where_it_happened():
    from uwrange.pipeline.sequence import _read_ahead

    def items():
        yield 1
        yield 2
        raise ImageError("frame 2: cannot decode")

    got = []
    with pytest.raises(ImageError, match="frame 2: cannot decode"):
        for k in _read_ahead(items()):
            got.append(k)
    assert got == [1, 2]


def test_read_ahead_stops_its_thread_when_the_stream_ends_early():
    import itertools
    import threading

    from uwrange.pipeline.sequence import _read_ahead

    stream = _read_ahead(itertools.count())
    assert [next(stream) for _ in range(3)] == [0, 1, 2]
    stream.close()
    assert not any(t.name == "uwrange-read-ahead" and t.is_alive() for t in threading.enumerate())


def test_a_failed_pair_has_a_full_csv_row():
    """A pair that could not be measured still fills every column (empty where unknown)."""
    from uwrange.errors import ImageError
    from uwrange.pipeline.sequence_outputs import _rows
    from uwrange.pipeline.workers import SequenceResult

    (row,) = _rows(SequenceResult(7, None, "l.png", "r.png", error=ImageError("frame 7: bad")))
    assert len(row) == len(CSV_COLUMNS)
    rec = dict(zip(CSV_COLUMNS, row))
    assert rec["frame"] == "7" and rec["error"] == "frame 7: bad" and rec["calibrated_depths"] == ""
