"""Faults in scale-out (--jobs): a worker process killed mid-sequence, and a frame that kills
every worker it reaches. Every frame is reported exactly once, in order, and the failure is
named. Real processes and real signals (SIGKILL); slow because each pool spawns Python with
OpenCV."""

import multiprocessing
import os
import signal

import numpy as np
import pytest
from conftest import water_scene

from uwrange.io.sources import Frame, open_source
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.sequence import _RestartingPool, measure_sequence
from uwrange.pipeline.workers import MeasureOptions, PipelineSpec

pytestmark = pytest.mark.slow
N = 10
ROI = MeasureRequest(source=TargetSource("roi", box_xywh=(40, 30, 80, 60)))


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    root = tmp_path_factory.mktemp("faults")
    scene = water_scene(root, (160, 120))
    for side in ("left", "right"):
        (root / side).mkdir()
        for k in range(N):
            os.link(scene[side], root / side / f"f{k:02d}.jpg")
    pipeline = Pipeline(scene["calib"], RunConfig(min_distance_m=0.3, max_distance_m=3.0))
    return {"root": root, "pipeline": pipeline}


def test_a_killed_worker_loses_no_frame(frames, capfd):
    root = frames["root"]
    results = measure_sequence(open_source(root / "left", root / "right"), frames["pipeline"],
                               request=ROI, jobs=2)
    got = [next(results)]
    workers = multiprocessing.active_children()
    assert workers
    os.kill(workers[0].pid, signal.SIGKILL)
    got += list(results)
    assert [r.frame for r in got] == list(range(N))  # each once, in order
    assert all(r.error is None and r.targets for r in got)
    assert "a worker process died" in capfd.readouterr().err


class _KillsItsWorker:
    """Unpickled in the worker, it ends the process at once (os._exit): a frame that crashes
    every worker it reaches."""

    def __reduce__(self):
        return (os._exit, (9,))


def test_a_frame_that_kills_every_worker_is_reported_failed(frames):
    pipeline = frames["pipeline"]
    options = MeasureOptions(ROI)
    pool = _RestartingPool(2, PipelineSpec.of(pipeline, needs_model=False), options)
    src = list(open_source(frames["root"] / "left", frames["root"] / "right").frames())[:3]
    poison = Frame(1, None, "poison", "poison", _KillsItsWorker(), np.zeros(1))
    try:
        futures = [pool.submit(src[0]), pool.submit(poison), pool.submit(src[2])]
        out = [f.result() for f in futures]
    finally:
        pool.shutdown()
    assert [r.frame for r in out] == [0, 1, 2]
    assert out[0].error is None and out[2].error is None
    assert "died twice measuring it" in str(out[1].error) and pool.restarts >= 2
