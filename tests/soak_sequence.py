"""Soak: N frames of a looped side-by-side video streamed through measure_sequence and the
SequenceWriter; peak RSS and open file descriptors sampled at given frames; then a resumed run
(--start K) compared row by row with the full run's rows from K on.

usage: PYTHONPATH=. python tests/soak_sequence.py N OUT_JSON [RESUME_START]
(a measurement, not a test: docs/errors.md "Measured")
"""
import csv
import json
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.file import write_calibration
from uwrange.io.sources import open_source
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.sequence import measure_sequence
from uwrange.pipeline.sequence_outputs import SequenceWriter
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration

N = int(sys.argv[1])
root = Path(tempfile.mkdtemp(prefix="soak-"))
size = (160, 120)
rig = default_rig(size, medium_index=1.34)
scenes = []
for i, d in enumerate((0.6, 0.8, 1.0)):
    write_scene(root / f"s{i}", rig, PipeSceneSpec(d, "clear", seed=i), supersample=1)
    scenes.append(np.hstack([cv2.imread(str(root / f"s{i}" / "left.jpg")),
                             cv2.imread(str(root / f"s{i}" / "right.jpg"))]))
calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
video = root / "dive.avi"
w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (2 * size[0], size[1]))
for k in range(N):  # a loop of three scenes
    w.write(scenes[k % 3])
w.release()
config = RunConfig().with_overrides(min_distance_m=0.3, max_distance_m=3.0)
pipeline = Pipeline(calib, config)
roi = MeasureRequest(source=TargetSource("roi", box_xywh=(40, 30, 80, 60)))


def fds():
    return len(os.listdir("/proc/self/fd"))


def rss_mib():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS"):
                return int(line.split()[1]) / 1024


marks = {100, 1000, 10000, N}
samples = []


def run(out, start=None):
    src = open_source(video, side_by_side=True, start=start)
    writer = SequenceWriter(out)
    t0 = time.perf_counter()
    n = 0
    res = measure_sequence(src, pipeline, request=roi)
    try:
        for r in res:
            writer.add(r)
            n += 1
            if start is None and n in marks:
                samples.append({"frames": n, "rss_mib": round(rss_mib(), 1),
                                "peak_rss_mib": round(resource.getrusage(
                                    resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                                "open_fds": fds(), "elapsed_s": round(time.perf_counter() - t0, 1)})
                print(samples[-1], flush=True)
    finally:
        res.close()
        writer.close()
    return n, time.perf_counter() - t0


n_full, t_full = run(root / "full")
start = int(sys.argv[3]) if len(sys.argv) > 3 else N // 2
n_res, t_res = run(root / "resumed", start=start)
key = ("frame", "target", "depth_m", "range_m", "uncertainty_m", "centroid_x_m", "error")


def rows(p, first=0):
    with open(p / "results.csv") as f:
        return [tuple(r[k] for k in key) for r in csv.DictReader(f) if int(r["frame"]) >= first]


full_rows, res_rows = rows(root / "full", start), rows(root / "resumed")
frames_full = [int(r["frame"]) for r in csv.DictReader(open(root / "full" / "results.csv"))]
doc = {"frames": N, "frame_size": [2 * size[0], size[1]], "measured_full": n_full,
       "seconds_full": round(t_full, 1), "ms_per_frame": round(1000 * t_full / n_full, 1),
       "samples": samples, "resume_start": start, "resumed_frames": n_res,
       "resumed_rows_equal": full_rows == res_rows, "rows_compared": len(res_rows),
       "frames_in_csv_unique": len(set(frames_full)), "frames_in_order": frames_full == sorted(frames_full)}
print(json.dumps(doc, indent=1))
Path(sys.argv[2]).write_text(json.dumps(doc, indent=1))
