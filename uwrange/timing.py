"""Per-stage wall-clock timing, the timing report, and robust summaries for benchmarks.

:class:`StageTimer` times named stages with :func:`time.perf_counter` and produces a
``timing_ms`` dict (one key per stage, in the order the stages first ran, and ``total``).
:func:`format_timing_report` turns it into text for people; :func:`median_and_spread` and
:func:`summarize_timings` condense repeated runs into medians and inter-quartile ranges.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import asdict, dataclass

import numpy as np

from uwrange.errors import InputError

__all__ = [
    "StageTimer",
    "Spread",
    "format_timing_report",
    "median_and_spread",
    "summarize_timings",
    "repeat_timed",
]

TOTAL_KEY = "total"


class StageTimer:
    """Time named stages of a computation.

    Parameters
    ----------
    clock : callable, optional
        Returns seconds as a float; :func:`time.perf_counter` by default (monotonic, the
        highest resolution available). Tests pass a fake clock.

    Notes
    -----
    A stage that runs several times (e.g. ``match`` once per target) accumulates. Stages do
    not nest (that would count time twice). ``total`` is the wall time from the start of the
    first stage to the end of the last one, so it also contains the glue between stages and
    is never smaller than the sum of the stages. A stage that raises is still recorded.

    Examples
    --------
    >>> timer = StageTimer()
    >>> with timer.stage("load"):
    ...     pass
    >>> sorted(timer.timing_ms)
    ['load', 'total']
    """

    def __init__(self, *, clock: Callable[[], float] = time.perf_counter) -> None:
        self._clock = clock
        self._elapsed_s: dict[str, float] = {}
        self._first_start_s: float | None = None
        self._last_end_s: float | None = None
        self._running: str | None = None

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Context manager that adds the time spent inside it to stage ``name``.

        Parameters
        ----------
        name : str
            Stage name, e.g. ``"rectify"``; not empty and not ``"total"``.

        Raises
        ------
        InputError
            If the name is empty or ``"total"``, or another stage is running (no nesting).
        """
        if not isinstance(name, str) or not name or name == TOTAL_KEY:
            raise InputError(f"expected a non-empty stage name other than 'total', got {name!r}")
        if self._running is not None:
            raise InputError(
                f"expected stages one after another, got {name!r} started inside "
                f"{self._running!r}; end the running stage first"
            )
        self._running = name
        start = self._clock()
        if self._first_start_s is None:
            self._first_start_s = start
        try:
            yield
        finally:
            end = self._clock()
            self._elapsed_s[name] = self._elapsed_s.get(name, 0.0) + (end - start)
            self._last_end_s = end
            self._running = None

    @property
    def timing_ms(self) -> dict[str, float]:
        """Elapsed milliseconds per stage (first-run order) and ``total``; a new dict each call."""
        out = {name: seconds * 1000.0 for name, seconds in self._elapsed_s.items()}
        if self._first_start_s is None or self._last_end_s is None:
            out[TOTAL_KEY] = 0.0
        else:
            out[TOTAL_KEY] = (self._last_end_s - self._first_start_s) * 1000.0
        return out


def format_timing_report(
    timing_ms: Mapping[str, float],
    *,
    title: str = "timing",
    reference_ms: Mapping[str, float] | None = None,
    reference_label: str = "full frame",
) -> str:
    """Format a ``timing_ms`` dict as an aligned text table for people.

    Parameters
    ----------
    timing_ms : mapping of str to float
        Milliseconds per stage, with a ``total`` key (as from :attr:`StageTimer.timing_ms`).
    title : str, optional
        First line of the report.
    reference_ms : mapping of str to float, optional
        A second timing (e.g. full-frame matching) shown in its own column, with the speed-up
        ``reference / timing`` per stage present in both.
    reference_label : str, optional
        Column heading of the reference timing.

    Returns
    -------
    str
        Lines ``stage  ms  share`` (share of ``total``, percent), ending with the total line;
        no trailing newline.

    Raises
    ------
    InputError
        If ``total`` is missing or a value is negative or not finite.
    """
    _check_timing(timing_ms, "timing_ms")
    if reference_ms is not None:
        _check_timing(reference_ms, "reference_ms")
    stages = [k for k in timing_ms if k != TOTAL_KEY]
    if reference_ms is not None:
        stages += [k for k in reference_ms if k != TOTAL_KEY and k not in timing_ms]
    width = max([len(s) for s in stages] + [len(TOTAL_KEY), 5])
    total = float(timing_ms[TOTAL_KEY])
    header = f"{'stage':<{width}}  {'ms':>9}  {'share':>6}"
    if reference_ms is not None:
        header += f"  {reference_label + ' ms':>14}  {'speed-up':>8}"
    lines = [title, header]

    def row(name: str) -> str:
        value = timing_ms.get(name)
        text = f"{name:<{width}}  "
        if value is None:
            text += f"{'-':>9}  {'-':>6}"
        else:
            share = f"{100.0 * value / total:5.1f}%" if total > 0 else "    -"
            text += f"{value:9.1f}  {share:>6}"
        if reference_ms is not None:
            ref = reference_ms.get(name)
            text += f"  {ref:14.1f}" if ref is not None else f"  {'-':>14}"
            if ref is not None and value is not None and value > 0:
                text += f"  {ref / value:7.2f}x"
            else:
                text += f"  {'-':>8}"
        return text

    lines += [row(name) for name in stages]
    lines.append(row(TOTAL_KEY))
    return "\n".join(lines)


def _check_timing(timing_ms: Mapping[str, float], name: str) -> None:
    if TOTAL_KEY not in timing_ms:
        raise InputError(f"expected {name} with a 'total' key, got keys {sorted(timing_ms)}")
    for key, value in timing_ms.items():
        if not np.isfinite(value) or value < 0:
            raise InputError(f"expected {name}[{key!r}] >= 0 ms, got {value}")


@dataclass(frozen=True)
class Spread:
    """Robust summary of repeated measurements (same unit as the samples).

    Attributes
    ----------
    median, q1, q3 : float
        Median and first/third quartiles (linear interpolation, NumPy's default).
    iqr : float
        Inter-quartile range ``q3 - q1``.
    min, max : float
        Smallest and largest sample.
    n : int
        Number of samples.
    """

    median: float
    q1: float
    q3: float
    iqr: float
    min: float
    max: float
    n: int

    def as_dict(self, *, quartiles: bool = True) -> dict[str, float | int]:
        """Return the summary as a plain ``dict``.

        Parameters
        ----------
        quartiles : bool, optional
            Keep ``q1`` and ``q3``; False gives ``median, iqr, min, max, n`` (the keys of the
            bench's JSON).
        """
        out = asdict(self)
        if not quartiles:
            del out["q1"], out["q3"]
        return out


def median_and_spread(samples: Sequence[float] | np.ndarray) -> Spread:
    """Summarise repeated measurements by their median and inter-quartile range.

    Parameters
    ----------
    samples : sequence of float
        At least one finite value (e.g. milliseconds of one stage over repeats).

    Returns
    -------
    Spread

    Raises
    ------
    InputError
        If there are no samples, they are not 1-D, or one is not finite.

    Notes
    -----
    The median and IQR are used instead of mean and standard deviation because timings on a
    shared machine have a heavy right tail (an occasional slow run from another process).
    """
    values = np.asarray(samples, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise InputError(f"expected a non-empty 1-D sequence of samples, got shape {values.shape}")
    if not np.all(np.isfinite(values)):
        raise InputError(f"expected finite samples, got {values[~np.isfinite(values)][:3]}")
    q1, median, q3 = np.percentile(values, [25.0, 50.0, 75.0])
    return Spread(
        median=float(median),
        q1=float(q1),
        q3=float(q3),
        iqr=float(q3 - q1),
        min=float(values.min()),
        max=float(values.max()),
        n=int(values.size),
    )


def summarize_timings(
    runs: Sequence[Mapping[str, float]],
    *,
    exclude: Sequence[str] = (),
    missing_ms: float | None = None,
) -> dict[str, Spread]:
    """Summarise the ``timing_ms`` dicts of repeated runs stage by stage.

    Parameters
    ----------
    runs : sequence of mapping of str to float
        One ``timing_ms`` per run.
    exclude : sequence of str, optional
        Stages left out (e.g. ``"load"``).
    missing_ms : float, optional
        None (default): every run must have the same stages. A number: a stage that some run
        lacks counts as this many milliseconds there (0.0: the stage did not run).

    Returns
    -------
    dict of str to Spread
        One entry per stage, in the first run's key order (then stages first seen later).

    Raises
    ------
    InputError
        If there are no runs, or their stages differ and ``missing_ms`` is None.
    """
    if len(runs) == 0:
        raise InputError("expected at least one run to summarise, got none")
    skip = set(exclude)
    keys = [k for k in dict.fromkeys(k for run in runs for k in run) if k not in skip]
    if missing_ms is None:
        first = [k for k in runs[0] if k not in skip]
        for i, run in enumerate(runs):
            stages = [k for k in run if k not in skip]
            if set(stages) != set(first):
                raise InputError(
                    f"expected every run to have stages {sorted(first)}, got {sorted(stages)} in "
                    f"run {i}; pass missing_ms=0.0 if a stage may not run"
                )
    return {key: median_and_spread([run.get(key, missing_ms) for run in runs]) for key in keys}


def repeat_timed(
    fn: Callable[[], object],
    *,
    repeats: int = 5,
    warmup: int = 1,
    clock: Callable[[], float] = time.perf_counter,
) -> list[float]:
    """Call ``fn`` ``warmup`` times untimed, then ``repeats`` times timed.

    Parameters
    ----------
    fn : callable
        Called with no arguments; its result is discarded.
    repeats : int, optional
        Number of timed calls, >= 1.
    warmup : int, optional
        Number of untimed calls first (caches, lazy initialisation), >= 0.
    clock : callable, optional
        Seconds as a float; :func:`time.perf_counter` by default.

    Returns
    -------
    list of float
        Elapsed milliseconds of each timed call.

    Raises
    ------
    InputError
        If ``repeats < 1`` or ``warmup < 0``.
    """
    if int(repeats) != repeats or repeats < 1:
        raise InputError(f"expected repeats >= 1, got {repeats}")
    if int(warmup) != warmup or warmup < 0:
        raise InputError(f"expected warmup >= 0, got {warmup}")
    for _ in range(warmup):
        fn()
    elapsed_ms = []
    for _ in range(repeats):
        start = clock()
        fn()
        elapsed_ms.append((clock() - start) * 1000.0)
    return elapsed_ms
