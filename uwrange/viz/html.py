"""Self-contained HTML report pages: key-number tables and PNG images inlined as base64.

One file, no external CSS, scripts or images, so that the page can be mailed, archived next to
the data, or opened offline on the vehicle's laptop. :func:`build_page` is generic (a title
and sections); :func:`measurement_page` builds the page of one ``uwrange measure`` result
from its JSON document (``uwrange.pipeline.report.result_document``).
"""

from __future__ import annotations

import base64
import html
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.atomic import atomic_write

__all__ = ["Table", "Image", "Section", "png_bytes", "build_page", "write_page", "bench_page",
           "measurement_page"]

_CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:2em auto;
max-width:1400px;padding:0 1em;color:#1a1a1a;line-height:1.4}
h1{font-size:1.6em;margin-bottom:.2em} h2{font-size:1.25em;border-bottom:1px solid #ccc;
padding-bottom:.2em;margin-top:1.8em} .sub{color:#555;margin-top:0}
table{border-collapse:collapse;margin:.6em 0;font-size:.92em}
th,td{border:1px solid #d0d0d0;padding:.25em .6em;text-align:left;vertical-align:top}
th{background:#eef2f7} td.num{text-align:right;font-variant-numeric:tabular-nums}
figure{margin:1em 0} figure img{max-width:100%;height:auto;border:1px solid #e0e0e0}
figcaption{color:#444;font-size:.9em;margin-top:.3em}
.warn{color:#a4300b;font-weight:600} code{background:#f3f3f3;padding:0 .2em}
"""


@dataclass(frozen=True)
class Table:
    """A table: ``header`` cells and ``rows`` of cells (numbers are right-aligned)."""

    header: tuple[str, ...]
    rows: tuple[tuple[Any, ...], ...]
    caption: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "header", tuple(str(h) for h in self.header))
        rows = tuple(tuple(r) for r in self.rows)
        for k, r in enumerate(rows):
            if len(r) != len(self.header):
                raise InputError(f"expected {len(self.header)} cells in table row {k}, got {len(r)}")
        object.__setattr__(self, "rows", rows)


@dataclass(frozen=True)
class Image:
    """A PNG image (encoded bytes) with a caption."""

    png: bytes
    caption: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.png, (bytes, bytearray)) or not bytes(self.png).startswith(
                b"\x89PNG\r\n\x1a\n"):
            raise InputError("expected PNG bytes for a report image, got data without the PNG "
                             "signature; encode it with png_bytes()")


@dataclass(frozen=True)
class Section:
    """A titled part of a page: paragraphs, warnings, tables and images, in that order."""

    title: str
    paragraphs: tuple[str, ...] = ()
    tables: tuple[Table, ...] = ()
    images: tuple[Image, ...] = ()
    warnings: tuple[str, ...] = field(default=())


def png_bytes(image: np.ndarray) -> bytes:
    """Encode a BGR or grey uint8 image (H, W[, 3]) as PNG bytes.

    Raises
    ------
    InputError
        If the array is not a uint8 image or OpenCV fails to encode it.
    """
    arr = np.asarray(image)
    if arr.dtype != np.uint8 or arr.ndim not in (2, 3) or arr.size == 0:
        raise InputError(f"expected a non-empty uint8 (H, W[, 3]) image, got {arr.dtype} {arr.shape}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(arr))
    if not ok:
        raise InputError(f"expected OpenCV to encode a PNG of shape {arr.shape}, got a failure")
    return buf.tobytes()


def _cell(value: Any) -> str:
    if isinstance(value, bool) or value is None:
        return f"<td>{html.escape(str(value if value is not None else '-'))}</td>"
    if isinstance(value, (int, np.integer)):
        return f'<td class="num">{int(value)}</td>'
    if isinstance(value, (float, np.floating)):
        text = "-" if not math.isfinite(float(value)) else f"{float(value):.6g}"
        return f'<td class="num">{text}</td>'
    return f"<td>{html.escape(str(value))}</td>"


def _table(t: Table) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in t.header)
    body = "".join("<tr>" + "".join(_cell(v) for v in r) + "</tr>" for r in t.rows)
    cap = f"<caption>{html.escape(t.caption)}</caption>" if t.caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _image(im: Image) -> str:
    data = base64.b64encode(bytes(im.png)).decode("ascii")
    alt = html.escape(im.caption or "chart", quote=True)
    cap = f"<figcaption>{html.escape(im.caption)}</figcaption>" if im.caption else ""
    return f'<figure><img alt="{alt}" src="data:image/png;base64,{data}">{cap}</figure>'


def build_page(title: str, sections: Sequence[Section], *, subtitle: str = "") -> str:
    """Build one self-contained HTML5 page.

    Parameters
    ----------
    title : str
        Page title and heading.
    sections : sequence of Section
    subtitle : str, optional
        A line under the heading (e.g. what made the page and when).

    Returns
    -------
    str
        The page; every text is HTML-escaped, images are ``data:image/png;base64`` URIs.
    """
    parts = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
             f"<title>{html.escape(title)}</title>", f"<style>{_CSS}</style></head><body>",
             f"<h1>{html.escape(title)}</h1>"]
    if subtitle:
        parts.append(f'<p class="sub">{html.escape(subtitle)}</p>')
    for s in sections:
        parts.append(f"<section><h2>{html.escape(s.title)}</h2>")
        parts += [f"<p>{html.escape(p)}</p>" for p in s.paragraphs]
        parts += [f'<p class="warn">warning: {html.escape(w)}</p>' for w in s.warnings]
        parts += [_table(t) for t in s.tables]
        parts += [_image(im) for im in s.images]
        parts.append("</section>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


def write_page(path: str | os.PathLike, page: str) -> Path:
    """Write an HTML page (UTF-8) atomically; returns the path.

    Raises
    ------
    InputError
        If the file cannot be written.
    """
    with atomic_write(path) as handle:
        # File names with bytes that are not UTF-8 hold lone surrogates (PEP 383): written
        # as \udcXX escapes, as in the JSON files, so the page stays valid UTF-8.
        handle.write(page.encode("utf-8", "backslashreplace"))
    return Path(path)


def _read_png(path: str | os.PathLike, what: str) -> bytes:
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"expected the {what} image at {p}, got {exc.strerror}") from exc
    if not data.startswith(b"\x89PNG\r\n\x1a\n"):
        raise InputError(f"expected a PNG file for the {what} image, got {p} (not a PNG)")
    return data


def _fixed(value: Any, digits: int, suffix: str = "") -> str:
    """A number for people: ``digits`` decimals and a unit suffix, ``-`` when missing."""
    if value is None or not math.isfinite(float(value)):
        return "-"
    return f"{float(value):.{digits}f}{suffix}"


def _mm(value: Any) -> str:
    return "-" if value is None or not math.isfinite(float(value)) else f"{1000 * float(value):.1f}"


def measurement_page(doc: Mapping[str, Any], *, images: Mapping[str, str | os.PathLike] | None = None,
                     title: str = "uwrange measure") -> str:
    """The HTML page of one measurement, from its JSON document.

    Parameters
    ----------
    doc : mapping
        The ``result_document`` of :mod:`uwrange.pipeline.report` (``format
        uwrange-measure/1``): ``calibration``, ``targets``, ``timing_ms``, ``warnings``, ...
    images : mapping, optional
        Caption -> PNG file to inline, in order (e.g. ``{"overlay": out / "overlay.png",
        "depth (colour map)": out / "depth_color.png"}``).
    title : str, optional

    Returns
    -------
    str
        The page (write it with :func:`write_page`).

    Raises
    ------
    InputError
        If ``doc`` lacks the keys of a measurement document or an image is missing or not a PNG.
    """
    from uwrange.viz.charts import bar_chart

    missing = [k for k in ("calibration", "targets", "timing_ms") if k not in doc]
    if missing:
        raise InputError(f"expected a uwrange measure document with {missing}, got keys "
                         f"{sorted(doc)[:8]}")
    cal = doc["calibration"]
    key = Table(("quantity", "value"), (
        ("left image", str(doc.get("left", "-"))), ("right image", str(doc.get("right", "-"))),
        ("calibration", str(cal.get("path") or "(in memory)")),
        ("medium / refraction model", f"{cal.get('medium')} / {cal.get('refraction_model')}"),
        ("focal length (px)", _fixed(cal.get("focal_px"), 1)),
        ("baseline (mm)", _mm(cal.get("baseline_m"))),
        ("boards' depths (m)", "-" if not cal.get("board_depth_m") else
         f"{cal['board_depth_m'][0]:.2f}-{cal['board_depth_m'][1]:.2f}"),
        ("matching", str(doc.get("matching", "-"))),
        ("matched area (% of image)", _fixed(100 * float(doc.get("matched_area_fraction", math.nan)), 1)),
        ("speed-up vs full frame", _fixed(doc.get("speedup"), 2, "x")),
    ))
    rows = []
    for t in doc["targets"]:
        size = t.get("size_m") or [math.nan, math.nan]
        rows.append((t.get("id"), _mm(t.get("depth_m")), _mm(t.get("uncertainty_m")),
                     _mm(t.get("range_m")), f"{_mm(size[0])} x {_mm(size[1])}",
                     _fixed(100 * float(t.get("valid_fraction", math.nan)), 1), t.get("valid_px"),
                     "yes" if t.get("reliable") else "no", t.get("reason") or "",
                     t.get("calibrated_depths") or "-"))
    targets = Table(("target", "depth (mm)", "+- (mm, 95 %)", "range (mm)", "size (mm)",
                     "valid (%)", "valid px", "reliable", "reason", "calibrated depths"),
                    tuple(rows))
    timing = {k: float(v) for k, v in doc["timing_ms"].items()}
    stages = [k for k in timing if k != "total"]
    timing_table = Table(("stage", "ms"), tuple((k, timing[k]) for k in stages + (
        ["total"] if "total" in timing else [])))
    chart = bar_chart(["this run"], {s: [timing[s]] for s in stages},
                      title="time per stage (ms)", ylabel="ms", size_wh=(700, 360))
    pics = tuple(Image(_read_png(p, name), name) for name, p in (images or {}).items())
    sections = [
        Section("Result", tables=(key, targets), warnings=tuple(doc.get("warnings", ()))),
        Section("Images", images=pics) if pics else None,
        Section("Timing", tables=(timing_table,), images=(Image(png_bytes(chart), "time per stage"),)),
    ]
    made = doc.get("made_by") or {}
    subtitle = f"{made.get('software', 'uwrange')} {made.get('version', '')} " \
               f"{made.get('created_utc', '')}".strip()
    return build_page(title, [s for s in sections if s is not None], subtitle=subtitle)


def _accuracy_cell(acc: Mapping[str, Any] | None) -> str:
    """``fast % / full % (diff) pass`` of a speed row's accuracy rule; empty without one."""
    if not acc:
        return ""
    return (f"{acc['fast_error_pct']:.3f} / {acc['full_error_pct']:.3f} % "
            f"({acc['difference_points']:+.3f}) {'pass' if acc['passed'] else 'FAIL'}")


def bench_page(doc: Mapping[str, Any], *, plots: Sequence[str | os.PathLike] = ()) -> str:
    """The HTML page of a ``uwrange bench`` run: environment, speed per scene, plots.

    Parameters
    ----------
    doc : mapping
        The bench document (``uwrange-bench/1``, ``bench.json``).
    plots : sequence of path
        PNG files to inline (:func:`uwrange.bench.run.write_plots`).

    Returns
    -------
    str

    Raises
    ------
    InputError
        If ``doc`` has no ``environment`` or a plot is missing or not a PNG.
    """
    env = doc.get("environment")
    if not isinstance(env, Mapping):
        raise InputError("expected a uwrange bench document (with 'environment'), got none")
    sections = [Section("Environment", tables=(Table(("key", "value"),
                                                     tuple((k, v) for k, v in env.items())),))]
    scenes = (doc.get("speed") or {}).get("scenes") or []
    if scenes:
        rows = tuple((r["scene"], r.get("medium", ""), r["targets"],
                      f"{r['roi']['total']['median']:.0f}",
                      f"{r['glue']['total']['median']:.0f}", f"{r['speedup_total']:.2f}x",
                      f"{r['speedup_vs_checked']:.2f}x",
                      " ".join(f"{100 * d:+.3f} %" for d in r["depth_rel_diff_vs_glue"]),
                      _accuracy_cell(r.get("accuracy")))
                     for r in scenes)
        sections.append(Section(
            "Speed against the plain OpenCV glue",
            paragraphs=("Compute ms (rectify + segment + match + range), median of the repeats; "
                        "glue: rectify both images, one full-frame SGBM, median depth. "
                        "Accuracy rule: |depth error| vs the truth (truth mask) of uwrange's "
                        "path / of full-frame matching with the same calibration; it passes "
                        "within 0.05 points and the distance's target where the full frame "
                        "meets it.",),
            tables=(Table(("scene", "calibration", "targets", "uwrange ms", "glue ms", "speed-up",
                           "vs checked full frame", "depth vs glue", "accuracy rule"), rows),)))
    if plots:
        sections.append(Section("Plots", images=tuple(
            Image(_read_png(p, Path(p).stem), caption=Path(p).stem) for p in plots)))
    return build_page("uwrange bench", sections, subtitle=str(doc.get("root", "")))
