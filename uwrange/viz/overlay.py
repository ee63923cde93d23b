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

__all__ = ['label_font', 'draw_overlay', 'write_overlay']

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


def draw_overlay(
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
) -> np.ndarray:
    """Draw target contours and one label per target (e.g. its distance) on an image.

    Parameters
    ----------
    image : ndarray, shape (H, W) or (H, W, 3), uint8
        Grey or BGR picture (e.g. the rectified left image); not modified.
    masks : sequence of ndarray, shape (H, W)
        One region per target; non-zero = inside.
    labels : sequence of str
        One text per target, drawn at the top-left of its bounding box.
    title : str, optional
        A line drawn at the top-left of the image (e.g. calibration and model used).

    Returns
    -------
    ndarray, shape (H, W, 3), uint8
        The BGR overlay. Target ``k`` uses palette colour ``k mod 6``: contour and a filled
        label box in that colour, black text.

    Raises
    ------
    InputError
        If the image is not uint8 (H, W[, 3]), a mask's shape differs, or the numbers of
        masks and labels differ.
    """
    picture = np.asarray(image)
    if picture.dtype != np.uint8 or picture.ndim not in (2, 3) or (
        picture.ndim == 3 and picture.shape[2] != 3
    ):
        raise InputError(f"expected a uint8 (H, W) or (H, W, 3) image, got {picture.dtype} "
                         f"{picture.shape}")
    if len(masks) != len(labels):
        raise InputError(f"expected one label per mask, got {len(masks)} masks and "
                         f"{len(labels)} labels")
    out = cv2.cvtColor(picture, cv2.COLOR_GRAY2BGR) if picture.ndim == 2 else picture.copy()
    height, width = out.shape[:2]
    scale, thickness = label_font(height)
    line_px = max(2, int(round(height / 480)))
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
        x, y, _, _ = cv2.boundingRect(binary)
        _draw_label(out, str(text), (x, y), colour, scale, thickness)
    if title:
        _draw_label(out, title, (0, 0), (255, 255, 255), scale * 0.8, thickness, above=False)
    return out


def _draw_label(out: np.ndarray, text: str, anchor_xy: tuple[int, int], colour: tuple[int, ...],
                scale: float, thickness: int, *, above: bool = True) -> None:
    """Draw ``text`` in black on a filled box of ``colour``, above ``anchor_xy`` if it fits."""
    height, width = out.shape[:2]
    (text_w, text_h), baseline = cv2.getTextSize(text, _FONT, scale, thickness)
    pad = max(2, text_h // 4)
    box_w, box_h = text_w + 2 * pad, text_h + baseline + 2 * pad
    x0 = int(np.clip(anchor_xy[0], 0, max(0, width - box_w)))
    y0 = anchor_xy[1] - box_h if above and anchor_xy[1] - box_h >= 0 else anchor_xy[1]
    y0 = int(np.clip(y0, 0, max(0, height - box_h)))
    cv2.rectangle(out, (x0, y0), (x0 + box_w - 1, y0 + box_h - 1), colour, cv2.FILLED)
    cv2.putText(out, text, (x0 + pad, y0 + pad + text_h), _FONT, scale, (0, 0, 0), thickness,
                cv2.LINE_AA)


def write_overlay(
    path: str | os.PathLike,
    image: np.ndarray,
    masks: Sequence[np.ndarray],
    labels: Sequence[str],
    *,
    title: str | None = None,
) -> Path:
    """Draw an overlay with :func:`draw_overlay` and write it as PNG, atomically.

    Parameters
    ----------
    path : str or path-like
        Output PNG.
    image, masks, labels, title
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
    return write_png(path, draw_overlay(image, masks, labels, title=title))
