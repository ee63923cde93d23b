"""Measuring a sequence on a Dask cluster (the optional ``distributed`` extra).

``pip install "uwrange[distributed]"`` installs ``dask[distributed]``. :class:`DaskExecutor`
connects to a running scheduler (``tcp://host:8786``) or starts a ``LocalCluster``
(``"local"``), registers a worker plugin that builds each worker's
:class:`~uwrange.pipeline.run.Pipeline` (calibration, rectification maps and, when used, the
model session) once, at registration, and then submits one task per pair. The pairs are sent
as decoded arrays, so the workers need no access to the input files; with ``--save-frames``
they write into the output folder, which must then be on a file system they share.
"""

from __future__ import annotations

import asyncio
import time
from concurrent.futures import CancelledError
from typing import Any

from uwrange.errors import EnvironmentFault, InputError
from uwrange.io.sources import Frame
from uwrange.pipeline.workers import (
    MeasureOptions,
    PipelineSpec,
    SequenceResult,
    measure_frame,
    pipeline_for,
)

__all__ = ["CONNECT_TIMEOUT_S", "DaskExecutor"]

#: How long to try to reach a scheduler before giving up (a dead address fails this fast).
CONNECT_TIMEOUT_S = 5.0


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise InputError("expected the Dask extra for --scheduler, got no module 'distributed': "
                         "pip install \"uwrange[distributed]\" (or \"dask[distributed]\")") from None
    return distributed


def _dask_task(spec: PipelineSpec, options: MeasureOptions, frame: Frame) -> SequenceResult:
    # The plugin built the pipeline at registration; this is a cache hit.
    return measure_frame(pipeline_for(spec), frame, options, keep_measurement=False)


def _plugin_class():
    distributed = _import_distributed()

    class PipelinePlugin(distributed.WorkerPlugin):
        """Builds the worker's pipeline once, when the plugin is registered on the worker."""

        def __init__(self, spec: PipelineSpec) -> None:
            self.spec = spec

        def setup(self, worker: Any) -> None:
            pipeline_for(self.spec)

    return PipelinePlugin


def _lost(address: str, index: int, exc: BaseException) -> EnvironmentFault:
    """The one line a run ends with when its Dask scheduler went away."""
    return EnvironmentFault(
        f"expected the Dask scheduler at {address} to stay up, lost it at frame {index} "
        f"({type(exc).__name__}): every earlier frame is in the results; start it again and "
        f"resume with --start {index}")


#: What a Dask future raises when its worker or its scheduler went away.
_LOST = (CancelledError, asyncio.CancelledError, OSError, TimeoutError)


class _DaskResult:
    """A Dask future of one frame that survives its worker's death.

    A worker that dies takes the frame's scattered data with it, so the frame is submitted
    again (twice at most; then it is reported failed, named, and the run goes on). A lost
    scheduler ends the run as :class:`EnvironmentFault` (exit 3), every earlier frame kept.
    """

    def __init__(self, executor: DaskExecutor, options: MeasureOptions, frame: Frame) -> None:
        self.executor, self.options, self.frame = executor, options, frame
        self.future = executor._submit(options, frame)

    def result(self) -> SequenceResult:
        f = self.frame
        for attempt in range(3):
            try:
                return self.future.result()
            except _LOST as exc:
                if not self.executor.connected():
                    raise _lost(self.executor.address, f.index, exc) from None
                if attempt == 2:
                    return SequenceResult(f.index, f.time_s, f.left_label, f.right_label,
                                          error=EnvironmentFault(
                                              f"frame {f.index}: its Dask worker died three "
                                              f"times measuring it ({type(exc).__name__})"))
                self.future = self.executor._submit(self.options, f)
        raise AssertionError("unreachable")

    def cancel(self) -> Any:
        try:
            return self.future.cancel()
        except Exception:  # the client is already gone: nothing left to cancel
            return False


class DaskExecutor:
    """Submit pairs to a Dask cluster whose workers each hold one pipeline.

    Parameters
    ----------
    scheduler : str
        ``tcp://host:port`` of a running scheduler, or ``"local"`` to start a LocalCluster.
    spec : PipelineSpec
        What each worker builds once.
    n_workers : int
        Workers of a LocalCluster (one thread each); ignored for a remote scheduler.
    processes : bool
        LocalCluster workers as processes (True) or threads of this process.

    Raises
    ------
    InputError
        ``distributed`` not installed, or the scheduler cannot be reached within
        :data:`CONNECT_TIMEOUT_S`, or a worker cannot build the pipeline.
    """

    def __init__(self, scheduler: str, spec: PipelineSpec, *, n_workers: int = 2,
                 processes: bool = True) -> None:
        distributed = _import_distributed()
        self.spec, self._cluster = spec, None
        if scheduler == "local":
            if n_workers < 1:
                raise InputError(f"expected >= 1 Dask workers, got {n_workers}")
            self._cluster = distributed.LocalCluster(n_workers=n_workers, threads_per_worker=1,
                                                     processes=processes, dashboard_address=None)
            address: Any = self._cluster
        else:
            if "://" not in scheduler:
                raise InputError(f"expected --scheduler tcp://HOST:PORT or 'local', got "
                                 f"{scheduler!r}")
            address = scheduler
        try:
            self.client = distributed.Client(address, timeout=f"{CONNECT_TIMEOUT_S}s",
                                             set_as_default=False)
        except (OSError, TimeoutError) as exc:
            self._close_cluster()
            raise InputError(f"expected a Dask scheduler at {scheduler}, got none within "
                             f"{CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}); start one with "
                             "'dask scheduler' and 'dask worker ADDRESS' (docs/sequences.md), or "
                             "use --scheduler local") from None
        self.address = "a LocalCluster" if scheduler == "local" else scheduler
        workers = self.client.scheduler_info().get("workers", {})
        self.n_workers = max(len(workers), 1)
        try:
            self.client.register_plugin(_plugin_class()(spec), name=f"uwrange-{spec.token[:12]}")
        except Exception as exc:  # a worker's set-up error comes back wrapped by Dask
            self.close()
            raise InputError(f"expected every Dask worker to load the calibration and model, "
                             f"got: {exc}") from None

    def submit(self, options: MeasureOptions, frame: Frame) -> _DaskResult:
        """Queue one pair; returns a future whose ``.result()`` is a SequenceResult.

        Raises
        ------
        EnvironmentFault
            The scheduler went away (here, or from ``.result()``).
        """
        try:
            return _DaskResult(self, options, frame)
        except _LOST as exc:
            raise _lost(self.address, frame.index, exc) from None

    def _submit(self, options: MeasureOptions, frame: Frame) -> Any:
        """Scatter the frame to a worker and submit its task; a worker that died before the
        scheduler noticed is tried again (three times, half a second apart)."""
        for attempt in range(3):
            try:
                # scatter: the arrays go to a worker as data, not inside the task graph.
                data = self.client.scatter(frame, hash=False)
                return self.client.submit(_dask_task, self.spec, options, data, pure=False)
            except _LOST:
                if attempt == 2 or not self.connected():
                    raise
                time.sleep(0.5)
        raise AssertionError("unreachable")

    def connected(self) -> bool:
        """Is the client still connected to its scheduler?"""
        return getattr(self.client, "status", None) == "running"

    def _close_cluster(self) -> None:
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def close(self) -> None:
        """Disconnect (and stop a LocalCluster this executor started); a scheduler already
        gone is no error here (the run's own error, if any, is the one to report)."""
        client = getattr(self, "client", None)
        if client is not None:
            try:
                client.close(timeout=CONNECT_TIMEOUT_S)
            except _LOST:
                pass
        self._close_cluster()
