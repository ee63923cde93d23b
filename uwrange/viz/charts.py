"""Small charts drawn with OpenCV (no plotting dependency): line charts and grouped bars.

Used by the bench (error vs distance, time per stage, area fraction vs time). Images are BGR
uint8 (H, W, 3), white background, axes with ticks and a legend.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

import cv2
import numpy as np

__all__ = ["line_chart", "bar_chart", "PALETTE"]

#: Distinguishable BGR colours (Okabe-Ito palette).
PALETTE = [(178, 114, 0), (0, 159, 230), (115, 158, 0), (0, 94, 213), (167, 121, 204),
           (66, 228, 240), (233, 180, 86), (0, 0, 0), (128, 128, 128), (60, 20, 140)]
_FONT = cv2.FONT_HERSHEY_SIMPLEX
_L, _R, _T, _B = 90, 250, 50, 70  # margins: left axis labels, right legend, title, x labels


def _nice_ticks(lo: float, hi: float, n: int = 5) -> np.ndarray:
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi <= lo:
        hi = lo + 1.0
    raw = (hi - lo) / n
    mag = 10 ** math.floor(math.log10(raw))
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=10 * mag)
    return np.arange(math.floor(lo / step) * step, hi + step * 0.5, step)


def _canvas(width: int, height: int, title: str) -> np.ndarray:
    img = np.full((height, width, 3), 255, np.uint8)
    cv2.putText(img, title, (_L, 32), _FONT, 0.7, (0, 0, 0), 2, cv2.LINE_AA)
    return img


def _axes(img, x_ticks, y_ticks, xlabel, ylabel, to_px, x_tick_labels=None):
    h, w = img.shape[:2]
    cv2.rectangle(img, (_L, _T), (w - _R, h - _B), (0, 0, 0), 1)
    for i, xt in enumerate(x_ticks):
        x, _ = to_px(xt, y_ticks[0])
        cv2.line(img, (x, h - _B), (x, h - _B + 5), (0, 0, 0), 1)
        text = x_tick_labels[i] if x_tick_labels is not None else f"{xt:g}"
        size = cv2.getTextSize(text, _FONT, 0.45, 1)[0]
        cv2.putText(img, text, (x - size[0] // 2, h - _B + 22), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    for yt in y_ticks:
        _, y = to_px(x_ticks[0], yt)
        cv2.line(img, (_L - 5, y), (w - _R, y), (225, 225, 225), 1)
        text = f"{yt:g}"
        size = cv2.getTextSize(text, _FONT, 0.45, 1)[0]
        cv2.putText(img, text, (_L - 10 - size[0], y + 5), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (_L + (w - _L - _R) // 2 - 60, h - 18), _FONT, 0.55, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (8, _T - 12), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)


def _legend(img, names):
    w = img.shape[1]
    for i, name in enumerate(names):
        y = _T + 20 + 24 * i
        cv2.rectangle(img, (w - _R + 12, y - 10), (w - _R + 30, y + 4), PALETTE[i % len(PALETTE)], -1)
        cv2.putText(img, name[:30], (w - _R + 36, y + 3), _FONT, 0.42, (0, 0, 0), 1, cv2.LINE_AA)


def line_chart(series: Mapping[str, tuple[Sequence[float], Sequence[float]]], *, title: str,
               xlabel: str, ylabel: str, size_wh: tuple[int, int] = (900, 520),
               zero_line: bool = False) -> np.ndarray:
    """Line chart with markers; ``series`` maps a name to ``(x values, y values)``; NaN skipped."""
    w, h = size_wh
    img = _canvas(w, h, title)
    xs = np.concatenate([np.asarray(v[0], float) for v in series.values()]) if series else np.zeros(1)
    ys = np.concatenate([np.asarray(v[1], float) for v in series.values()]) if series else np.zeros(1)
    ys = ys[np.isfinite(ys)] if np.isfinite(ys).any() else np.zeros(1)
    x_ticks = _nice_ticks(float(np.nanmin(xs)), float(np.nanmax(xs)))
    y_lo = min(0.0, float(ys.min())) if zero_line else float(ys.min())
    y_ticks = _nice_ticks(y_lo, float(ys.max()))

    def to_px(x, y):
        fx = (x - x_ticks[0]) / (x_ticks[-1] - x_ticks[0])
        fy = (y - y_ticks[0]) / (y_ticks[-1] - y_ticks[0])
        return int(_L + fx * (w - _L - _R)), int(h - _B - fy * (h - _T - _B))

    _axes(img, x_ticks, y_ticks, xlabel, ylabel, to_px)
    if zero_line:
        cv2.line(img, to_px(x_ticks[0], 0.0), to_px(x_ticks[-1], 0.0), (90, 90, 90), 1)
    for i, (name, (x, y)) in enumerate(series.items()):
        colour = PALETTE[i % len(PALETTE)]
        pts = [to_px(a, b) for a, b in zip(x, y) if math.isfinite(a) and math.isfinite(b)]
        for p, q in zip(pts, pts[1:]):
            cv2.line(img, p, q, colour, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, p, 4, colour, -1, cv2.LINE_AA)
    _legend(img, list(series))
    return img


def bar_chart(groups: Sequence[str], series: Mapping[str, Sequence[float]], *, title: str,
              ylabel: str, size_wh: tuple[int, int] = (900, 520)) -> np.ndarray:
    """Grouped bar chart: one group per label in ``groups``, one bar per series in each."""
    w, h = size_wh
    img = _canvas(w, h, title)
    values = np.array([list(v) for v in series.values()], float) if series else np.zeros((1, 1))
    y_ticks = _nice_ticks(0.0, float(np.nanmax(values)) if np.isfinite(values).any() else 1.0)
    n_g, n_s = len(groups), max(len(series), 1)
    slot = (w - _L - _R) / max(n_g, 1)

    def to_px(x, y):
        fy = (y - y_ticks[0]) / (y_ticks[-1] - y_ticks[0])
        return int(_L + (x + 0.5) * slot), int(h - _B - fy * (h - _T - _B))

    _axes(img, list(range(n_g)), y_ticks, "", ylabel, to_px, x_tick_labels=list(groups))
    bar_w = slot * 0.8 / n_s
    for s, (name, vals) in enumerate(series.items()):
        for g, v in enumerate(vals):
            if not math.isfinite(v):
                continue
            x0 = int(_L + g * slot + slot * 0.1 + s * bar_w)
            _, y = to_px(g, v)
            cv2.rectangle(img, (x0, y), (int(x0 + bar_w - 2), h - _B), PALETTE[s % len(PALETTE)], -1)
    _legend(img, list(series))
    return img
