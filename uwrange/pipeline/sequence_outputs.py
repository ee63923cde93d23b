"""The output folder of a sequence: ``results.csv``, ``results.jsonl`` and the range plot.

:class:`SequenceWriter` appends one JSON line per pair to ``results.jsonl`` and one CSV row per
pair and target to ``results.csv`` as the results come, each written whole and flushed, so an
interrupted run (Ctrl-C, a crash, a full disk on the next frame) leaves both files valid and
complete up to the last finished frame. The summary plot ``range.png`` (range over time with
its one-sigma band, and the smoothed depth when tracked) is written atomically at the end,
also after an interruption.
"""

from __future__ import annotations

import csv
import io
import json
import math
from array import array
from pathlib import Path
from typing import Any

from uwrange.errors import InputError
from uwrange.io import guard
from uwrange.io.atomic import atomic_path
from uwrange.io.formats import to_jsonable
from uwrange.pipeline.report import MEASURE_FORMAT
from uwrange.pipeline.workers import SequenceResult

__all__ = ["CSV_COLUMNS", "SequenceWriter", "frame_document", "write_range_plot"]

#: Columns of ``results.csv`` (one row per pair and target; a pair without a target, or one
#: that failed, has one row with the target columns empty). Added columns go at the end.
CSV_COLUMNS = ("frame", "time_s", "left", "right", "target", "depth_m", "depth_smoothed_m",
               "track", "range_m", "uncertainty_m", "centroid_x_m", "centroid_y_m",
               "centroid_z_m", "size_w_m", "size_h_m", "valid_fraction", "reliable", "reason",
               "rectify_ms", "segment_ms", "match_ms", "range_ms", "total_ms", "error",
               "calibrated_depths")


def frame_document(r: SequenceResult) -> dict[str, Any]:
    """The JSON document of a pair: the single-pair one, or the error of a failed pair."""
    if r.document is not None:
        return r.document
    return {"format": MEASURE_FORMAT, "frame": r.frame, "time_s": r.time_s, "left": r.left,
            "right": r.right, "targets": [], "error": str(r.error)}


def _num(v: Any) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return ""
    return f"{v:.6g}" if isinstance(v, float) else str(v)


def _rows(r: SequenceResult) -> list[list[str]]:
    head = [str(r.frame), _num(r.time_s), r.left, r.right]
    if r.document is None or not r.document["targets"]:
        tail = [""] * (len(CSV_COLUMNS) - len(head) - 7)
        timing = r.document["timing_ms"] if r.document else {}
        return [head + tail + [_num(timing.get(k)) for k in ("rectify", "segment", "match",
                                                              "range", "total")]
                + ["" if r.error is None else str(r.error), ""]]
    timing = r.document["timing_ms"]
    rows = []
    for t in r.document["targets"]:
        c = t.get("centroid_m") or [None] * 3
        size = t.get("size_m") or [None] * 2
        rows.append(head + [
            str(t["id"]), _num(t["depth_m"]), _num(t.get("depth_smoothed_m")),
            _num(t.get("track")), _num(t["range_m"]), _num(t["uncertainty_m"]),
            _num(c[0]), _num(c[1]), _num(c[2]), _num(size[0]), _num(size[1]),
            _num(t["valid_fraction"]), str(bool(t["reliable"])).lower(), t.get("reason") or "",
            *(_num(timing.get(k)) for k in ("rectify", "segment", "match", "range", "total")),
            "", t.get("calibrated_depths") or ""])
    return rows


class SequenceWriter:
    """Write a sequence's results into ``out_dir`` as they come (module docstring).

    Use as a context manager; :meth:`add` each result in frame order.

    Raises
    ------
    InputError
        ``out_dir`` cannot be created or written.
    """

    def __init__(self, out_dir: str | Path) -> None:
        self.out = Path(out_dir)
        for name in ("results.jsonl", "results.csv"):  # opened for appending, not atomic
            guard.claim_file(self.out / name)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
            # Line-buffered text: each line reaches the OS when written (flushed again per frame).
            self._jsonl = open(self.out / "results.jsonl", "w", encoding="utf-8", newline="\n")
            self._csv = open(self.out / "results.csv", "w", encoding="utf-8", newline="")
        except OSError as exc:
            raise InputError(f"expected a writable output folder, got {self.out} "
                             f"({exc.strerror}); choose another --out") from exc
        self._csv.write(",".join(CSV_COLUMNS) + "\n")
        self._csv.flush()
        # Plot data: (x, series, range, sigma, smoothed) in compact arrays (constant-ish memory:
        # 40 bytes per target and frame).
        self._x, self._series = array("d"), array("l")
        self._range, self._sigma, self._smooth = array("d"), array("d"), array("d")
        self.uses_time = None
        self.frames = 0

    def add(self, r: SequenceResult) -> None:
        """Append one pair to both files and flush them."""
        doc = frame_document(r)
        line = json.dumps(to_jsonable(doc))
        buf = io.StringIO()
        csv.writer(buf, lineterminator="\n").writerows(_rows(r))
        try:
            self._jsonl.write(line + "\n")
            self._csv.write(buf.getvalue())
            self._jsonl.flush()
            self._csv.flush()
        except OSError as exc:
            raise InputError(f"expected to write {self.out}/results.*, got {exc.strerror}; "
                             "check free space (the files are complete up to frame "
                             f"{r.frame - 1})") from exc
        self.frames += 1
        if self.uses_time is None:
            self.uses_time = r.time_s is not None
        x = r.time_s if self.uses_time and r.time_s is not None else float(r.frame)
        for t in doc["targets"]:
            if t["range_m"] is None or not t["reliable"]:
                continue
            self._x.append(x)
            self._series.append(int(t.get("track") or t["id"]))
            self._range.append(t["range_m"])
            self._sigma.append(t["uncertainty_m"] if t["uncertainty_m"] is not None else math.nan)
            s = t.get("depth_smoothed_m")
            # the smoothed value is a depth; shown on the range axis scaled by range/depth
            self._smooth.append(math.nan if s is None else s * t["range_m"] / t["depth_m"])

    def close(self) -> Path | None:
        """Close the files and write ``range.png``; returns its path (None: nothing to plot)."""
        self._jsonl.close()
        self._csv.close()
        if not len(self._x):
            return None
        return write_range_plot(self.out / "range.png", self._x, self._series, self._range,
                                self._sigma, self._smooth, x_label="time (s)" if self.uses_time
                                else "frame")

    def __enter__(self) -> SequenceWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def write_range_plot(path: Path, x, series, range_m, sigma_m, smoothed_m, *, x_label: str) -> Path:
    """Range over time per target (or track) with its one-sigma band and the smoothed value.

    Written atomically (PNG, 1200 x 600 px) with matplotlib's Agg canvas (no display needed).
    """
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    x, series = np.asarray(x), np.asarray(series)
    r, s, sm = np.asarray(range_m), np.asarray(sigma_m), np.asarray(smoothed_m)
    fig = Figure(figsize=(12, 6), dpi=100)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    for k in np.unique(series)[:12]:  # more than 12 series is unreadable anyway
        sel = series == k
        order = np.argsort(x[sel], kind="stable")
        xs, rs, ss, sms = x[sel][order], r[sel][order], s[sel][order], sm[sel][order]
        line, = ax.plot(xs, rs, ".-", lw=0.8, ms=3, label=f"{'track' if np.isfinite(sms).any() else 'target'} {k}: range")
        ok = np.isfinite(ss)
        ax.fill_between(xs[ok], (rs - ss)[ok], (rs + ss)[ok], color=line.get_color(), alpha=0.25,
                        lw=0, label="one-sigma band")
        if np.isfinite(sms).any():
            ax.plot(xs, sms, "-", lw=2, color=line.get_color(), alpha=0.7, label="smoothed")
    ax.set_xlabel(x_label)
    ax.set_ylabel("range (m)")
    ax.set_title("uwrange measure: range over the sequence")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png")
    return path
