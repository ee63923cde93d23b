"""Colour maps of disparity and depth with a colour bar (turbo, NaN drawn black).
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.formats import _as_value_map, write_png
from uwrange.viz.overlay import _FONT, label_font

__all__ = ['colorize', 'render_colormap', 'write_disparity_colormap', 'write_depth_colormap']


def _value_range(values: np.ndarray, vmin: float | None, vmax: float | None) -> tuple[float, float]:
    finite = values[np.isfinite(values)]
    lo = float(finite.min()) if vmin is None and finite.size else (0.0 if vmin is None else vmin)
    hi = float(finite.max()) if vmax is None and finite.size else (1.0 if vmax is None else vmax)
    if not (math.isfinite(lo) and math.isfinite(hi)) or hi < lo:
        raise InputError(f"expected finite vmin <= vmax, got vmin={lo}, vmax={hi}")
    if hi == lo:  # a constant map: widen so that the colour bar has a span
        lo, hi = lo - 0.5, hi + 0.5
    return lo, hi


def colorize(
    values: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
    reverse: bool = False,
) -> tuple[np.ndarray, float, float]:
    """Map a scalar image to colours with an OpenCV colour map; invalid pixels are black.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        Any numeric map (disparity px, depth m); NaN or inf = invalid.
    vmin, vmax : float, optional
        Values mapped to the ends of the colour map; default: the finite minimum / maximum.
        Values outside are clipped to the ends.
    colormap : int, optional
        An OpenCV ``cv2.COLORMAP_*`` constant (TURBO by default).
    reverse : bool, optional
        Map ``vmax`` to the low end (used for depth, so that near is warm as in disparity).

    Returns
    -------
    bgr : ndarray, shape (H, W, 3), uint8
        Colours; exactly ``(0, 0, 0)`` where ``values`` is not finite.
    vmin, vmax : float
        The range actually used (widened by +-0.5 for a constant map).

    Raises
    ------
    InputError
        If ``values`` is not a numeric (H, W) array or ``vmin > vmax``.

    Notes
    -----
    Index ``i = round(255 (v - vmin) / (vmax - vmin))`` clipped to [0, 255] (``255 - i``
    when ``reverse``) into the colour map's 256-entry table.
    """
    array = _as_value_map(values, "values")
    lo, hi = _value_range(array, vmin, vmax)
    valid = np.isfinite(array)
    scaled = np.zeros(array.shape, np.float64)
    scaled[valid] = (array[valid] - lo) / (hi - lo) * 255.0
    index = np.clip(np.rint(scaled), 0, 255).astype(np.uint8)
    if reverse:
        index = 255 - index
    bgr = cv2.applyColorMap(index, colormap)
    bgr[~valid] = 0
    return bgr, lo, hi


def _tick_format(lo: float, hi: float) -> str:
    span = hi - lo
    decimals = max(0, 2 - int(math.floor(math.log10(span)))) if span > 0 else 2
    return f"{{:.{min(decimals, 4)}f}}"


def render_colormap(
    values: np.ndarray,
    *,
    quantity: str,
    units: str,
    vmin: float | None = None,
    vmax: float | None = None,
    colormap: int = cv2.COLORMAP_TURBO,
    reverse: bool = False,
) -> np.ndarray:
    """Render a colour-mapped image with a title strip, a colour bar and tick labels.

    Parameters
    ----------
    values : ndarray, shape (H, W)
        The map; NaN or inf = invalid (black).
    quantity : str
        What is shown, e.g. ``"disparity d"``.
    units : str
        Units of the values and ticks, e.g. ``"px"`` or ``"m"``.
    vmin, vmax, colormap, reverse
        As in :func:`colorize`.

    Returns
    -------
    ndarray, shape (H + h_title, W + w_bar, 3), uint8
        The colour-mapped values occupy the bottom-left ``(H, W)`` block, unchanged; the
        title strip ``"<quantity> [<units>], black = invalid"`` is on top, the colour bar
        with five tick labels on the right (``vmax`` at the top).

    Raises
    ------
    InputError
        As :func:`colorize`.
    """
    mapped, lo, hi = colorize(values, vmin=vmin, vmax=vmax, colormap=colormap, reverse=reverse)
    height, width = mapped.shape[:2]
    scale, thickness = label_font(max(height, 240))
    scale *= 0.7
    fmt = _tick_format(lo, hi)
    ticks = np.linspace(hi, lo, 5)
    (tick_w, tick_h), _ = cv2.getTextSize(max((fmt.format(t) for t in ticks), key=len), _FONT,
                                          scale, thickness)
    pad = max(4, tick_h // 2)
    bar_w = max(12, height // 24)
    title = f"{quantity} [{units}], black = invalid"
    (title_w, title_h), _ = cv2.getTextSize(title, _FONT, scale, thickness)
    title_strip = title_h + 2 * pad
    panel_w = pad + bar_w + pad + tick_w + pad
    out = np.full((height + title_strip, max(width + panel_w, title_w + 2 * pad), 3), 255, np.uint8)
    out[title_strip:, :width] = mapped
    cv2.putText(out, title, (pad, pad + title_h), _FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)
    # Colour bar: row 0 of the bar is vmax, the last row vmin, through the same colorize().
    bar_values = np.repeat(np.linspace(hi, lo, height)[:, None], bar_w, axis=1)
    bar, _, _ = colorize(bar_values, vmin=lo, vmax=hi, colormap=colormap, reverse=reverse)
    x_bar = width + pad
    out[title_strip:, x_bar:x_bar + bar_w] = bar
    for tick in ticks:
        y = title_strip + int(round((hi - tick) / (hi - lo) * (height - 1)))
        y_text = int(np.clip(y + tick_h // 2, title_strip + tick_h, title_strip + height - 1))
        cv2.line(out, (x_bar + bar_w, y), (x_bar + bar_w + pad // 2, y), (0, 0, 0), 1)
        cv2.putText(out, fmt.format(tick), (x_bar + bar_w + pad, y_text), _FONT, scale,
                    (0, 0, 0), thickness, cv2.LINE_AA)
    return out


def write_disparity_colormap(
    path: str | os.PathLike,
    disparity_px: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
) -> Path:
    """Write a disparity map as a colour PNG with a colour bar (near = large d = red).

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    disparity_px : ndarray, shape (H, W)
        Disparity, float px, NaN = invalid (black).
    vmin, vmax : float, optional
        Colour range in px; default the finite minimum / maximum.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, or the file cannot be written.
    """
    image = render_colormap(disparity_px, quantity="disparity d", units="px", vmin=vmin, vmax=vmax)
    return write_png(path, image)


def write_depth_colormap(
    path: str | os.PathLike,
    depth_m: np.ndarray,
    *,
    vmin: float | None = None,
    vmax: float | None = None,
    focus: np.ndarray | None = None,
) -> Path:
    """Write a depth map as a colour PNG with a colour bar in metres (near = red).

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    depth_m : ndarray, shape (H, W)
        Depth Z, metres, NaN = invalid (black).
    vmin, vmax : float, optional
        Colour range in metres; default the finite minimum / maximum (of ``focus`` when
        given).
    focus : ndarray of bool, shape (H, W), optional
        The pixels that matter (the targets): the rest is drawn at a quarter of its
        brightness, so that a crop window's background does not compete with the target.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        If the map is not a numeric (H, W) array, ``focus`` is not of its shape, or the file
        cannot be written.
    """
    depth_m = np.asarray(depth_m)
    if focus is not None:
        focus = np.asarray(focus, bool)
        if focus.shape != depth_m.shape[:2]:
            raise InputError(f"expected a focus mask of shape {depth_m.shape[:2]}, got {focus.shape}")
        inside = depth_m[focus & np.isfinite(depth_m)]
        if inside.size and vmin is None and vmax is None:
            vmin, vmax = float(inside.min()), float(inside.max())
    image = render_colormap(depth_m, quantity="depth Z", units="m", vmin=vmin, vmax=vmax,
                            reverse=True)
    if focus is not None:
        h, w = focus.shape
        block = image[image.shape[0] - h:, :w]  # the map's block (render_colormap's Returns)
        block[~focus] = (block[~focus].astype(np.uint16) // 4).astype(np.uint8)
    return write_png(path, image)
