"""Measuring a sequence of stereo pairs: set up once, then stream.

:func:`measure_sequence` takes a :class:`~uwrange.io.sources.FrameSource` (folders, globs,
videos, side-by-side streams) and a :class:`~uwrange.pipeline.run.Pipeline` (calibration
maps, matcher settings and, when used, the model session: built once) and yields one
:class:`SequenceResult` per pair, in frame order, as soon as it is measured. Only a few pairs
are in memory at any time (one per worker plus a short queue), however long the dive.

Where the pairs are measured:

- in this process (``jobs=1``, the default): each result also carries the full
  :class:`~uwrange.pipeline.result.Measurement` (disparity, masks, rectified image);
- in ``jobs`` worker processes (``jobs > 1``), each with its own pipeline and model session,
  built once per process;
- on a Dask cluster (``scheduler=``, :mod:`uwrange.pipeline.distributed`), each worker
  building the pipeline once.

Worker results carry the JSON document only (the arrays stay in the worker; per-frame
pictures are written there with ``frames_dir``).
"""

from __future__ import annotations

import sys
from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uwrange.errors import EnvironmentFault, InputError, NoTargetError, UwrangeError
from uwrange.io import guard
from uwrange.io.sources import Frame, FrameError, FrameSource
from uwrange.pipeline.carry import FrameCarry
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.smoothing import DepthTracker, SmootherConfig
from uwrange.pipeline.workers import (
    MeasureOptions,
    PipelineSpec,
    SequenceResult,
    measure_frame,
    pipeline_for,
)

__all__ = [
    "SequenceTally",
    "ON_ERROR",
    "MeasureOptions",
    "PipelineSpec",
    "SequenceResult",
    "measure_frame",
    "measure_sequence",
    "pipeline_for",
]

#: What to do with a frame that cannot be read or measured.
ON_ERROR = ("skip", "stop")


#: A worker process's set-up error (reported with each frame instead of breaking the pool).
_SETUP_ERROR: list[UwrangeError] = []


def _process_init(spec: PipelineSpec) -> None:
    try:
        pipeline_for(spec)  # set-up once per worker process, before the first frame
    except UwrangeError as exc:
        _SETUP_ERROR.append(exc)


def _process_task(spec: PipelineSpec, options: MeasureOptions, frame: Frame) -> SequenceResult:
    if _SETUP_ERROR:
        return SequenceResult(frame.index, frame.time_s, frame.left_label, frame.right_label,
                              error=_SETUP_ERROR[0])
    return measure_frame(pipeline_for(spec), frame, options, keep_measurement=False)


class _Done:
    """A finished result in the shape of a future (``.result()``)."""

    def __init__(self, value: SequenceResult) -> None:
        self._value = value

    def result(self) -> SequenceResult:
        return self._value

    def cancel(self) -> bool:
        return False


class _RestartingPool:
    """Worker processes that a killed worker does not end (``--jobs``).

    A worker that dies (SIGKILL, the out-of-memory killer) breaks a
    :class:`~concurrent.futures.ProcessPoolExecutor` for good: every frame it held would be
    lost. Here the pool is started again and each such frame submitted once more; a frame
    whose worker dies a second time is reported as failed (its error names the cause), so
    every frame is reported exactly once, in order.
    """

    def __init__(self, jobs: int, spec: PipelineSpec, options: MeasureOptions) -> None:
        self.jobs, self.spec, self.options = jobs, spec, options
        self.generation, self.restarts = 0, 0
        self._pool = self._start()

    def _start(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        # spawn, not fork: the parent holds OpenCV's (and maybe onnxruntime's) thread pools,
        # which a forked child inherits in an undefined state.
        return ProcessPoolExecutor(self.jobs, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_process_init, initargs=(self.spec,))

    def restart(self, generation: int) -> None:
        """Start a fresh pool if the one of ``generation`` is still the current (broken) one."""
        if generation != self.generation:
            return  # another frame of the same broken pool restarted it already
        self._pool.shutdown(wait=False, cancel_futures=True)
        self._pool = self._start()
        self.generation += 1
        self.restarts += 1
        sys.stderr.write("uwrange: warning: a worker process died (killed, or out of memory); "
                         "workers restarted, the frames it held are measured again\n")

    def submit(self, frame: Frame) -> _Resubmitted:
        return _Resubmitted(self, frame)

    def _submit(self, frame: Frame):
        return self._pool.submit(_process_task, self.spec, self.options, frame)

    def shutdown(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)


class _Resubmitted:
    """A frame's future on a :class:`_RestartingPool`: submitted again once after a dead worker."""

    def __init__(self, pool: _RestartingPool, frame: Frame) -> None:
        self.pool, self.frame, self.tries = pool, frame, 1
        self.generation, self.future = pool.generation, pool._submit(frame)

    def result(self) -> SequenceResult:
        from concurrent.futures.process import BrokenProcessPool

        while True:
            try:
                return self.future.result()
            except BrokenProcessPool:
                self.pool.restart(self.generation)
                if self.tries >= 2:
                    f = self.frame
                    return SequenceResult(f.index, f.time_s, f.left_label, f.right_label,
                                          error=EnvironmentFault(
                                              f"frame {f.index}: the worker process died twice "
                                              "measuring it (killed, or out of memory)"))
                self.tries += 1
                self.generation, self.future = self.pool.generation, self.pool._submit(self.frame)

    def cancel(self) -> bool:
        return self.future.cancel()


def _read_ahead(items: Iterable, depth: int = 1) -> Iterator:
    """``items`` in order, the next ``depth`` of them produced on a thread meanwhile.

    The in-process stream reads and decodes the next pair (``cv2.imread`` and video decoding
    release the GIL) while this one is measured, the same results (its frames per second:
    docs/benchmarks.md, "Reading the next pair ahead"). An exception of ``items`` is raised here, where the consumer asks for the
    item it stopped; closing this generator (the stream ending early) stops the thread within
    0.1 s and leaves ``items`` unfinished.
    """
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=depth)
    end = object()
    stop = threading.Event()

    def put(entry) -> bool:
        while not stop.is_set():
            try:
                q.put(entry, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for item in items:
                if not put((True, item)):
                    return
            put((True, end))
        except BaseException as exc:  # noqa: BLE001 (raised in the consumer's thread)
            put((False, exc))

    thread = threading.Thread(target=produce, name="uwrange-read-ahead", daemon=True)
    thread.start()
    try:
        while True:
            ok, item = q.get()
            if not ok:
                raise item
            if item is end:
                return
            yield item
    finally:
        stop.set()
        thread.join(timeout=1.0)


def _error_result(item: FrameError) -> SequenceResult:
    return SequenceResult(item.index, item.time_s, item.left_label, item.right_label,
                          error=item.error)


def _ordered(items: Iterable[Frame | FrameError], submit: Callable[[Frame], Any],
             window: int) -> Iterator[SequenceResult]:
    """Submit frames, at most ``window`` in flight, and yield results in frame order."""
    pending: deque = deque()
    try:
        for item in items:
            pending.append(_Done(_error_result(item)) if isinstance(item, FrameError)
                           else submit(item))
            while len(pending) >= window:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:  # the caller stopped early (error, Ctrl-C): do not leave work queued
        for f in pending:
            f.cancel()


def _smooth(doc: dict[str, Any], tracker: DepthTracker) -> None:
    """Add the tracker's estimates beside the raw depths (never instead of them)."""
    targets = doc["targets"]
    per_target, tracks = tracker.update(
        [t["depth_m"] if t["depth_m"] is not None and t["reliable"] else float("nan")
         for t in targets],
        [t["uncertainty_m"] if t["uncertainty_m"] is not None else float("nan") for t in targets],
        time_s=doc.get("time_s"))
    for t, est in zip(targets, per_target):
        t["track"] = None if est is None else est.track
        t["depth_smoothed_m"] = None if est is None else est.depth_m
        t["depth_smoothed_sigma_m"] = None if est is None else est.sigma_m
    doc["tracks"] = [{"track": e.track, "depth_m": e.depth_m, "sigma_m": e.sigma_m,
                      "speed_mps": e.speed_mps, "updated": e.updated,
                      "target": None if e.target is None else e.target + 1} for e in tracks]


@dataclass
class SequenceTally:
    """What a streamed sequence came to, counted as the results come.

    Attributes
    ----------
    measured : int
        Pairs measured (with or without a target).
    with_target : int
        Measured pairs with at least one target.
    skipped : int
        Pairs that could not be read or measured.
    first_error : UwrangeError or None
        Why the first skipped pair was skipped.
    """

    measured: int = 0
    with_target: int = 0
    skipped: int = 0
    first_error: UwrangeError | None = None

    def add(self, r: SequenceResult) -> None:
        """Count one result."""
        if r.error is not None:
            self.skipped += 1
            self.first_error = self.first_error or r.error
        else:
            self.measured += 1
            self.with_target += bool(r.targets)

    @property
    def done(self) -> int:
        return self.measured + self.skipped

    def summary(self) -> str:
        """One line for people."""
        return (f"measured {self.measured} of {self.done} frames ({self.skipped} skipped, "
                f"{self.with_target} with a target)")

    def failure(self) -> NoTargetError | None:
        """The error the run ends with when nothing was measured or nothing found (else None)."""
        if self.measured == 0 and self.first_error is not None:
            return NoTargetError(f"no frame could be measured ({self.skipped} skipped; the "
                                 f"first: {self.first_error})")
        if self.with_target == 0:
            return NoTargetError(f"no target found in any of the {self.measured} frames")
        return None


def measure_sequence(source: FrameSource, pipeline: Pipeline, *,
                     request: MeasureRequest = MeasureRequest(), on_error: str = "skip",
                     smoother: SmootherConfig | bool | None = None,
                     frames_dir: str | Path | None = None, jobs: int = 1,
                     scheduler: str | None = None, dask_workers: int = 2,
                     dask_processes: bool = True, carry: FrameCarry | None = None
                     ) -> Iterator[SequenceResult]:
    """Measure every pair of ``source``, yielding results in frame order as they come.

    Parameters
    ----------
    source : FrameSource
        From :func:`uwrange.io.sources.open_source`.
    pipeline : Pipeline
        Calibration, configuration and (when used) model; workers rebuild it from its
        calibration and configuration, once each.
    request : MeasureRequest
        As for :func:`uwrange.pipeline.result.measure_files`, applied to every pair (with
        ``compare_full`` each pair is also matched by the plain glue; the mirrored-pass
        reference is left out of sequences).
    on_error : {"skip", "stop"}
        A pair that cannot be read or measured: ``skip`` yields a result with ``error`` and
        goes on; ``stop`` raises its error, after every earlier pair has been yielded.
    smoother : SmootherConfig or bool, optional
        Track each persistent target's depth (:mod:`uwrange.pipeline.smoothing`) and add
        ``depth_smoothed_m`` beside the raw value; ``True`` uses the default settings.
    frames_dir : path, optional
        Write each pair's pictures and ``result.json`` to ``frames_dir/frame_NNNNNN``.
    jobs : int
        Worker processes on this machine (1: measure in this process).
    scheduler : str, optional
        A Dask scheduler address (``tcp://host:8786``) or ``"local"`` (a LocalCluster of
        ``dask_workers`` workers, processes unless ``dask_processes`` is False); needs the
        ``distributed`` extra.
    carry : FrameCarry, optional
        In-process streams (``jobs=1``, no scheduler): the carry-over, with which the frames
        reuse what the last one found where it still holds (:mod:`uwrange.pipeline.carry`;
        read its counters afterwards). None measures every frame on its own.

    Yields
    ------
    SequenceResult

    Raises
    ------
    InputError
        Bad ``on_error``/``jobs``, both ``jobs > 1`` and ``scheduler``, or a ``frames_dir``
        the run may not write (:func:`uwrange.io.guard.claim_folder`).
    UwrangeError
        With ``on_error="stop"``: the first pair's error.
    """
    if on_error not in ON_ERROR:
        raise InputError(f"expected on_error in {ON_ERROR}, got {on_error!r}")
    if jobs < 1:
        raise InputError(f"expected --jobs >= 1, got {jobs}")
    if jobs > 1 and scheduler is not None:
        raise InputError("expected either --jobs or --scheduler, got both: --jobs runs "
                         "processes on this machine, --scheduler on a Dask cluster")
    if frames_dir is not None:
        # Claimed here, in the main process: worker processes write inside it (no run there).
        guard.claim_folder(frames_dir)
    # Checked now, run lazily: the workers (and a cluster) start on the first next().
    return _stream(source, pipeline, MeasureOptions(
        request, None if frames_dir is None else Path(frames_dir)), on_error=on_error, smoother=smoother,
        jobs=jobs, scheduler=scheduler, dask_workers=dask_workers, dask_processes=dask_processes,
        carry=carry)


def _stream(source: FrameSource, pipeline: Pipeline, options: MeasureOptions, *, on_error: str,
            smoother: SmootherConfig | bool | None, jobs: int, scheduler: str | None,
            dask_workers: int, dask_processes: bool, carry: FrameCarry | None
            ) -> Iterator[SequenceResult]:
    tracker = None
    if smoother:
        tracker = DepthTracker(smoother if isinstance(smoother, SmootherConfig) else SmootherConfig())
    frames = source.frames(errors="yield")
    if scheduler is not None:
        from uwrange.pipeline.distributed import DaskExecutor

        executor = DaskExecutor(scheduler, PipelineSpec.of(pipeline, needs_model=options.uses_model),
                                n_workers=dask_workers, processes=dask_processes)
        results = _ordered(frames, lambda f: executor.submit(options, f), 2 * executor.n_workers)
        close: Callable[[], None] = executor.close
    elif jobs > 1:
        pool = _RestartingPool(jobs, PipelineSpec.of(pipeline, needs_model=options.uses_model),
                               options)
        results = _ordered(frames, pool.submit, 2 * jobs)
        close = pool.shutdown
    else:
        if options.uses_model:
            _ = pipeline.segmenter  # set-up, not the first pair's work
        # Frames are measured in order here: each may reuse what the last one found; the next
        # pair is read meanwhile.
        frames = _read_ahead(frames)
        results = _ordered(frames, lambda f: _Done(measure_frame(pipeline, f, options,
                                                                 carry=carry)), 1)
        close = frames.close
    try:
        for r in results:
            if r.error is not None:
                if on_error == "stop":
                    raise r.error
                yield r
                continue
            if tracker is not None:
                _smooth(r.document, tracker)
            yield r
    finally:
        results.close()
        close()

