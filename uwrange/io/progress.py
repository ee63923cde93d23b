"""Progress of long tasks on stderr: ``label: done/total, rate, ETA``, throttled.

One helper for every long task (corner detection per view, bench steps, training epochs,
sequences). It imports only :mod:`uwrange.errors`, so every layer from ``io`` up may use it.
It is silent when the stream is not a terminal (logs, pipes, CI) unless ``force=True``; on a
terminal it rewrites one line (carriage return), otherwise it prints one line per update.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from typing import TextIO

from uwrange.errors import InputError

__all__ = ["Progress", "format_duration"]


def format_duration(seconds: float) -> str:
    """``75`` -> ``1:15``, ``3725`` -> ``1:02:05``; ``?`` when unknown."""
    if not math.isfinite(seconds) or seconds < 0:
        return "?"
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Report ``done / total`` of a task with its rate and estimated time left.

    Parameters
    ----------
    label : str
        What is being done (``"detecting corners"``).
    total : int or None, optional
        Number of steps; None when unknown (no ETA then).
    unit : str, optional
        Name of a step in the rate (``"pairs"`` -> ``1.5 pairs/s``).
    stream : text file, optional
        Where to write; default ``sys.stderr`` (looked up when the object is made).
    force : bool, optional
        Write even when ``stream`` is not a terminal.
    min_interval_s : float, optional
        Updates closer together than this are not shown (the last one always is).
    clock : callable, optional
        Monotonic time in seconds (tests pass a fake clock).

    Notes
    -----
    The rate is ``done / elapsed`` since the object was made and the ETA
    ``(total - done) / rate``: a mean over all steps, so unequal steps (the bench's
    sections) give a rough estimate early on.

    Examples
    --------
    >>> import io
    >>> out = io.StringIO()
    >>> p = Progress("views", 4, stream=out, force=True, min_interval_s=0, clock=iter([0, 2]).__next__)
    >>> p.update(1)
    >>> out.getvalue().strip()
    'views: 1/4, 0.50 /s, ETA 0:06'
    """

    def __init__(self, label: str, total: int | None = None, *, unit: str = "",
                 stream: TextIO | None = None, force: bool = False, min_interval_s: float = 0.5,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if total is not None and total < 0:
            raise InputError(f"expected a total >= 0 steps, got {total}")
        self.label = label
        self.total = total
        self.unit = unit
        self.done = 0
        self._stream = sys.stderr if stream is None else stream
        isatty = getattr(self._stream, "isatty", None)
        self._tty = bool(isatty()) if callable(isatty) else False
        self.enabled = force or self._tty
        self._interval = float(min_interval_s)
        self._clock = clock
        self._start = clock()
        self._last_shown = -math.inf
        self._width = 0
        self.message = ""

    def line(self, now: float | None = None) -> str:
        """The text of the current state (without line ending)."""
        elapsed = (self._clock() if now is None else now) - self._start
        rate = self.done / elapsed if elapsed > 0 else float("nan")
        unit = f" {self.unit}/s" if self.unit else " /s"
        parts = [f"{self.label}: {self.done}/{self.total}" if self.total is not None
                 else f"{self.label}: {self.done}"]
        if math.isfinite(rate) and self.done:
            parts.append(f"{rate:.2f}{unit}" if rate < 10 else f"{rate:.0f}{unit}")
        if self.total is not None and self.done < self.total and math.isfinite(rate) and rate > 0:
            parts.append(f"ETA {format_duration((self.total - self.done) / rate)}")
        elif self.total is not None and self.done >= self.total:
            parts.append(f"took {format_duration(elapsed)}")
        else:
            parts.append(f"elapsed {format_duration(elapsed)}")
        text = ", ".join(parts)
        return f"{text} ({self.message})" if self.message else text

    def update(self, n: int = 1, *, message: str | None = None) -> None:
        """Count ``n`` more steps done (and optionally say which); show if due."""
        self.done += n
        if message is not None:
            self.message = message
        self._show(final=self.total is not None and self.done >= self.total)

    def __call__(self, done: int, total: int | None = None) -> None:
        """``progress(done, total)`` callback form (e.g. ``detect_views(progress=...)``)."""
        if total is not None:
            self.total = total
        self.update(done - self.done)

    def _show(self, *, final: bool = False) -> None:
        if not self.enabled:
            return
        now = self._clock()
        if not final and now - self._last_shown < self._interval:
            return
        self._last_shown = now
        text = self.line(now)
        if self._tty:
            pad = " " * max(0, self._width - len(text))
            self._stream.write("\r" + text + pad + ("\n" if final else ""))
            self._width = 0 if final else len(text)
        else:
            self._stream.write(text + "\n")
        self._stream.flush()

    def finish(self) -> None:
        """Mark the task complete (``total = done`` when the estimate was off) and show it."""
        self.total = self.done
        self.message = ""
        self._show(final=True)

    def close(self) -> None:
        """End the line on a terminal (when the last update was not final)."""
        if self.enabled and self._tty and self._width:
            self._stream.write("\n")
            self._stream.flush()
            self._width = 0

    def __enter__(self) -> "Progress":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
