"""The measurement overlay: target outlines and labels drawn on the rectified left image.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.io.formats import write_png

__all__ = ['label_font', 'place_labels', 'draw_overlay', 'write_overlay', 'draw_lengths']

_FONT = cv2.FONT_HERSHEY_SIMPLEX
#: Bright BGR colours for targets: black text on them stays legible.
_PALETTE_BGR = ((0, 255, 255), (255, 255, 0), (255, 0, 255), (0, 255, 0), (0, 165, 255),
                (255, 128, 128))


def label_font(image_height: int) -> tuple[float, int]:
    """Return the OpenCV ``(font_scale, thickness)`` for labels on an image this tall.

    Parameters
    ----------
    image_height : int
        Image height in px.

    Returns
    -------
    font_scale : float
        ``max(0.4, image_height / 960)``: Hershey Simplex capitals are then about 22 px tall
        at 960 px (2.3 % of the height), legible when the image is viewed whole.
    thickness : int
        Stroke width in px, ``max(1, round(2 * font_scale))``.
    """
    scale = max(0.4, float(image_height) / 960.0)
    return scale, max(1, int(round(2 * scale)))


def _text_size(text: str, scale: float, thickness: int) -> tuple[int, int, int]:
    """``(width, height, baseline)`` of ``text`` in px; ``±`` measures as ``+`` (drawn so)."""
    (w, h), base = cv2.getTextSize(text.replace("±", "+"), _FONT, scale, thickness)
    return w, h, base


def _put_text(out: np.ndarray, text: str, org: tuple[int, int], scale: float,
              thickness: int) -> None:
    """``cv2.putText`` in black that also draws ``±`` (Hershey fonts are ASCII only)."""
    x, y = org
    for k, part in enumerate(text.split("±")):
        if k:
            w, h, _ = _text_size("+", scale, thickness)
            cv2.putText(out, "+", (x, y), _FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)
            cv2.line(out, (x + max(1, w // 6), y + max(1, thickness)),
                     (x + w - max(1, w // 6), y + max(1, thickness)), (0, 0, 0), thickness,
                     cv2.LINE_AA)
            x += w
        if part:
            cv2.putText(out, part, (x, y), _FONT, scale, (0, 0, 0), thickness, cv2.LINE_AA)
            x += _text_size(part, scale, thickness)[0]


def _box_size(text: str, scale: float, thickness: int) -> tuple[int, int, int, int]:
    w, h, base = _text_size(text, scale, thickness)
    pad = max(2, h // 4)
    return w + 2 * pad, h + base + 2 * pad + thickness, pad, h


def _overlaps(a: tuple[int, int, int, int], b: tuple[int, int, int, int]) -> bool:
    return a[0] < b[0] + b[2] and b[0] < a[0] + a[2] and a[1] < b[1] + b[3] and b[1] < a[1] + a[3]


def place_labels(image_size: tuple[int, int], anchors: Sequence[tuple[int, int, int, int]],
                 box_sizes: Sequence[tuple[int, int]], *,
                 reserved: Sequence[tuple[int, int, int, int]] = ()
                 ) -> list[tuple[int, int, int, int]]:
    """Choose where each label box goes: inside the image, clear of the others and the title.

    Parameters
    ----------
    image_size : tuple of int
        ``(width, height)``.
    anchors : sequence of tuple of int
        The target boxes ``(x, y, w, h)`` the labels belong to.
    box_sizes : sequence of tuple of int
        ``(w, h)`` of each label box (at most the image size).
    reserved : sequence of tuple of int, optional
        Rectangles ``(x, y, w, h)`` no label may cover (the title).

    Returns
    -------
    list of tuple of int
        ``(x, y, w, h)`` per label. Tried in order: just above the target's top-left corner,
        just inside it, then the free place nearest to the target's top (flush under or
        above the title and the labels already placed, or in steps of half a label): right
        under the title for a target at the image's top-left. A label overlaps another only
        when no free place exists.
    """
    width, height = image_size
    taken = list(reserved)
    placed = []
    for (x, y, w, h), (bw, bh) in zip(anchors, box_sizes):
        x0 = int(np.clip(x, 0, max(0, width - bw)))
        step = max(1, bh // 2)
        # Nearest first: flush against a rectangle already there, or in half-label steps.
        near = [t[1] + t[3] for t in taken] + [t[1] - bh for t in taken]
        near += [y + k * step for k in range(1, 2 * height // step + 2)]
        near += [y - k * step for k in range(1, 2 * height // step + 2)]
        ys = [y - bh, y] + sorted(near, key=lambda c: (abs(c - y), c))
        choice = None
        seen = set()
        for cand in ys:
            cy = int(np.clip(cand, 0, max(0, height - bh)))
            if cy in seen:
                continue
            seen.add(cy)
            rect = (x0, cy, bw, bh)
            if not any(_overlaps(rect, t) for t in taken):
                choice = rect
                break
        if choice is None:  # no free row at this x: keep it in the image, below the title
            below = max((t[1] + t[3] for t in reserved), default=0)
            choice = (x0, int(np.clip(below, 0, max(0, height - bh))), bw, bh)
        taken.append(choice)
        placed.append(choice)
    return placed


def _label_text(label: str, uncertainty_m: float | None, size_m) -> str:
    text = str(label)
    if uncertainty_m is not None and np.isfinite(uncertainty_m):
        text += f" ±{1000 * uncertainty_m:.0f} mm"
    if size_m is not None and len(size_m) >= 2 and all(np.isfinite(v) for v in size_m[:2]):
        text += f", {1000 * size_m[0]:.0f} x {1000 * size_m[1]:.0f} mm"
    return text


def draw_overlay(
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
    uncertainties_m: Sequence[float | None] | None = None,
    sizes_m: Sequence[Sequence[float] | None] | None = None,
    suffixes: Sequence[str] | None = None,
) -> np.ndarray:
    """Draw target contours and one label per target (e.g. its distance) on an image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        Grey or BGR picture (e.g. the rectified left image); not modified.
    masks : sequence of ndarray, shape (H, W)
        One region per target; non-zero = inside.
    labels : sequence of str
        One text per target, drawn by the top-left of its bounding box (see
        :func:`place_labels`: never over the title, another label or outside the image).
    title : str, optional
        A line drawn at the top-left of the image (e.g. calibration and model used).
    uncertainties_m : sequence of float, optional
        One-sigma depth uncertainty per target: appended as ``±12 mm`` (NaN/None: left out).
    sizes_m : sequence of (float, float), optional
        Target width and height per target: appended as ``, 340 x 120 mm``.
    suffixes : sequence of str, optional
        Text appended last, per target (e.g. its length, or why it is not reliable).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        The BGR overlay. Target ``k`` uses palette colour ``k mod 6``: contour and a filled
        label box in that colour, black text.

    Raises
    ------
    InputError
        If the image is not uint8 (H, W[, 3]), a mask's shape differs, or the numbers of
        masks, labels, uncertainties and sizes differ.
    """
    picture = _checked_picture(image)
    if len(masks) != len(labels):
        raise InputError(f"expected one label per mask, got {len(masks)} masks and "
                         f"{len(labels)} labels")
    for name, extra in (("uncertainty", uncertainties_m), ("size", sizes_m), ("suffix", suffixes)):
        if extra is not None and len(extra) != len(masks):
            raise InputError(f"expected one {name} per mask, got {len(extra)} for "
                             f"{len(masks)} masks")
    out, scale, thickness, reserved, title_scale = _canvas(picture, title)
    height, width = out.shape[:2]
    line_px = max(2, int(round(height / 480)))
    anchors, texts, colours, scales = [], [], [], []
    for k, (mask, text) in enumerate(zip(masks, labels)):
        region = np.asarray(mask)
        if region.shape != (height, width):
            raise InputError(f"expected mask {k} of shape {(height, width)}, got {region.shape}")
        binary = region.astype(bool).astype(np.uint8)
        if not binary.any():
            continue
        colour = _PALETTE_BGR[k % len(_PALETTE_BGR)]
        contours, _ = cv2.findContours(binary, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colour, line_px, cv2.LINE_AA)
        full = _label_text(text, None if uncertainties_m is None else uncertainties_m[k],
                           None if sizes_m is None else sizes_m[k])
        full += "" if suffixes is None else suffixes[k]
        anchors.append(cv2.boundingRect(binary))
        texts.append(full)
        colours.append(colour)
        scales.append(_fit_scale(full, scale, thickness, width))
    _draw_labels(out, anchors, texts, colours, scales, thickness, reserved, title, title_scale)
    return out


#: Colour of a rejected length (BGR): grey, its label says why it was rejected elsewhere.
_REJECTED_BGR = (160, 160, 160)


def draw_lengths(image: np.ndarray, segments_px: Sequence[tuple[tuple[float, float],
                                                                tuple[float, float]]],
                 labels: Sequence[str], *, accepted: Sequence[bool] | None = None,
                 title: str | None = None) -> np.ndarray:
    """Draw measured lengths (a line between the two ends, each end marked) with their labels.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        The picture the end points are in (the raw left image); not modified.
    segments_px : sequence of ((u0, v0), (u1, v1))
        The ends of each length, pixels of ``image``.
    labels : sequence of str
        One text per length (e.g. ``"fish 1: 0.412 m ±3 mm"``), placed by
        :func:`place_labels` next to the length.
    accepted : sequence of bool, optional
        Rejected lengths are drawn in grey (default: all accepted).
    title : str, optional
        A line at the top-left.

    Returns
    -------
    ndarray, shape (H, W, 3), uint8

    Raises
    ------
    InputError
        If the image is not uint8 (H, W[, 3]) or the numbers of segments, labels and
        ``accepted`` differ.
    """
    picture = _checked_picture(image)
    ok = [True] * len(segments_px) if accepted is None else list(accepted)
    if not len(segments_px) == len(labels) == len(ok):
        raise InputError(f"expected one label and one acceptance per length, got "
                         f"{len(segments_px)} lengths, {len(labels)} labels, {len(ok)} flags")
    out, scale, thickness, reserved, title_scale = _canvas(picture, title)
    height, width = out.shape[:2]
    line_px = max(1, int(round(height / 480)))
    anchors, texts, colours, scales = [], [], [], []
    for k, ((a, b), text, good) in enumerate(zip(segments_px, labels, ok)):
        if not all(np.isfinite(v) for v in (*a, *b)):
            continue
        colour = _PALETTE_BGR[k % len(_PALETTE_BGR)] if good else _REJECTED_BGR
        p0 = (int(round(a[0])), int(round(a[1])))
        p1 = (int(round(b[0])), int(round(b[1])))
        cv2.line(out, p0, p1, colour, line_px, cv2.LINE_AA)
        for p in (p0, p1):
            cv2.circle(out, p, 3 * line_px + 2, colour, line_px, cv2.LINE_AA)
        x, y = min(p0[0], p1[0]), min(p0[1], p1[1])
        anchors.append((x, y, abs(p1[0] - p0[0]) + 1, abs(p1[1] - p0[1]) + 1))
        texts.append(str(text))
        colours.append(colour)
        scales.append(_fit_scale(str(text), scale, thickness, width))
    _draw_labels(out, anchors, texts, colours, scales, thickness, reserved, title, title_scale)
    return out


def _checked_picture(image: np.ndarray) -> np.ndarray:
    """The image as an array, checked to be uint8 (H, W) or (H, W, 3)."""
    picture = np.asarray(image)
    if picture.dtype != np.uint8 or picture.ndim not in (2, 3) or (
        picture.ndim == 3 and picture.shape[2] != 3
    ):
        raise InputError(f"expected a uint8 (H, W) or (H, W, 3) image, got {picture.dtype} "
                         f"{picture.shape}")
    return picture


def _canvas(picture: np.ndarray, title: str | None):
    """A BGR copy to draw on, the label font ``(scale, thickness)``, the title's rectangle
    (a list of 0 or 1) and its font scale."""
    out = cv2.cvtColor(picture, cv2.COLOR_GRAY2BGR) if picture.ndim == 2 else picture.copy()
    height, width = out.shape[:2]
    scale, thickness = label_font(height)
    reserved, title_scale = _title_box(title, scale, thickness, width, height)
    return out, scale, thickness, reserved, title_scale


def _title_box(title: str | None, scale: float, thickness: int, width: int, height: int
               ) -> tuple[list[tuple[int, int, int, int]], float]:
    """The rectangle the title takes (a list of 0 or 1) and its font scale."""
    title_scale = scale * 0.8
    if not title:
        return [], title_scale
    title_scale = _fit_scale(title, title_scale, thickness, width)
    bw, bh, _, _ = _box_size(title, title_scale, thickness)
    return [(0, 0, min(bw, width), min(bh, height))], title_scale


def _draw_labels(out: np.ndarray, anchors, texts, colours, scales, thickness: int, reserved,
                 title: str | None, title_scale: float) -> None:
    """Place the label boxes (:func:`place_labels`) and draw them, then the title."""
    height, width = out.shape[:2]
    sizes = [_box_size(t, s, thickness)[:2] for t, s in zip(texts, scales)]
    sizes = [(min(w, width), min(h, height)) for w, h in sizes]
    for rect, text, colour, s in zip(place_labels((width, height), anchors, sizes,
                                                  reserved=reserved), texts, colours, scales):
        _draw_box(out, text, rect, colour, s, thickness)
    if title:
        _draw_box(out, title, reserved[0], (255, 255, 255), title_scale, thickness)


def _fit_scale(text: str, scale: float, thickness: int, width: int) -> float:
    """``scale``, reduced until the label box fits the image width (down to 0.3)."""
    while scale > 0.3 and _box_size(text, scale, thickness)[0] > width:
        scale *= 0.9
    return scale


def _draw_box(out: np.ndarray, text: str, rect: tuple[int, int, int, int],
              colour: tuple[int, ...], scale: float, thickness: int) -> None:
    """Draw ``text`` in black on a filled box of ``colour`` at ``rect = (x, y, w, h)``."""
    x0, y0, bw, bh = rect
    _, _, pad, text_h = _box_size(text, scale, thickness)
    cv2.rectangle(out, (x0, y0), (x0 + bw - 1, y0 + bh - 1), colour, cv2.FILLED)
    _put_text(out, text, (x0 + pad, y0 + pad + text_h), scale, thickness)


def write_overlay(
    path: str | os.PathLike,
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
    uncertainties_m: Sequence[float | None] | None = None,
    sizes_m: Sequence[Sequence[float] | None] | None = None,
    suffixes: Sequence[str] | None = None,
) -> Path:
    """Draw an overlay with :func:`draw_overlay` and write it as PNG, atomically.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    image, masks, labels, title, uncertainties_m, sizes_m, suffixes
        As in :func:`draw_overlay`.

    Returns
    -------
    Path
        The written file.

    Raises
    ------
    InputError
        As :func:`draw_overlay`, or if the file cannot be written.
    """
    return write_png(path, draw_overlay(image, masks, labels, title=title,
                                        uncertainties_m=uncertainties_m, sizes_m=sizes_m,
                                        suffixes=suffixes))
