"""Crop windows around targets that keep stereo matching exact inside the target.

A target found in the rectified left image is matched on a crop of both rectified images
instead of the full frame. The crop must contain every candidate match of every target pixel
and enough context for the block support and the semi-global path aggregation; then the
disparities inside the target equal the full-frame ones (see ``docs/matching.md``).

All coordinates are rectified pixels; windows are half-open ``[x0, x1) x [y0, y1)``; image
sizes are ``(width, height)``; arrays are ``(H, W)``.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from uwrange.errors import InputError

__all__ = [
    "DEFAULT_MARGIN_PX",
    "Window",
    "crop_window",
    "merge_windows",
    "area_fraction",
]

#: Margin added on every side of a crop window. Measured on the Middlebury pairs and on a
#: synthetic pair (``docs/matching.md``): 64 px keeps every matcher mode bit-identical to
#: full-frame matching inside the target; 32 px leaves sub-pixel differences at occlusion
#: boundaries that cross the window edge.
DEFAULT_MARGIN_PX = 64


@dataclass(frozen=True)
class Window:
    """An axis-aligned, half-open pixel window ``[x0, x1) x [y0, y1)``.

    Attributes
    ----------
    x0, y0 : int
        First column and row inside the window (rectified pixels).
    x1, y1 : int
        One past the last column and row.

    Raises
    ------
    InputError
        A coordinate is not an integer, negative, or the window is empty.
    """

    x0: int
    y0: int
    x1: int
    y1: int

    def __post_init__(self) -> None:
        values = (self.x0, self.y0, self.x1, self.y1)
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in values):
            raise InputError(f"expected integer window coordinates, got {values}")
        if self.x0 < 0 or self.y0 < 0 or self.x1 <= self.x0 or self.y1 <= self.y0:
            raise InputError(
                "expected a window with 0 <= x0 < x1 and 0 <= y0 < y1, "
                f"got x0={self.x0}, y0={self.y0}, x1={self.x1}, y1={self.y1}"
            )
        for name, value in zip(("x0", "y0", "x1", "y1"), values):
            object.__setattr__(self, name, int(value))

    @property
    def width(self) -> int:
        """Number of columns."""
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        """Number of rows."""
        return self.y1 - self.y0

    @property
    def area_px(self) -> int:
        """Number of pixels."""
        return self.width * self.height

    @property
    def slices(self) -> tuple[slice, slice]:
        """``(rows, columns)`` slices that cut this window out of an ``(H, W)`` array."""
        return slice(self.y0, self.y1), slice(self.x0, self.x1)

    def fits(self, image_size_wh: tuple[int, int]) -> bool:
        """Whether the window lies inside an image of size ``(width, height)``."""
        return self.x1 <= image_size_wh[0] and self.y1 <= image_size_wh[1]

    def overlaps(self, other: Window) -> bool:
        """Whether the two windows share at least one pixel."""
        return (
            self.x0 < other.x1 and other.x0 < self.x1 and self.y0 < other.y1 and other.y0 < self.y1
        )

    def union(self, other: Window) -> Window:
        """The smallest window containing both."""
        return Window(
            min(self.x0, other.x0),
            min(self.y0, other.y0),
            max(self.x1, other.x1),
            max(self.y1, other.y1),
        )


def _check_size(image_size_wh: Sequence[int]) -> tuple[int, int]:
    try:
        width, height = (int(v) for v in image_size_wh)
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"expected image_size_wh as (width, height), got {image_size_wh!r}"
        ) from exc
    if width <= 0 or height <= 0:
        raise InputError(f"expected a positive image size (width, height), got {image_size_wh!r}")
    return width, height


def crop_window(
    bbox_xywh: Sequence[int],
    *,
    image_size_wh: tuple[int, int],
    min_disparity: int,
    num_disparities: int,
    margin_px: int = DEFAULT_MARGIN_PX,
) -> Window:
    """Window to match on so that disparities inside ``bbox_xywh`` equal full-frame ones.

    Parameters
    ----------
    bbox_xywh : sequence of int
        Target bounding box ``(x, y, w, h)`` in the rectified left image; must lie inside it.
    image_size_wh : tuple of int
        Rectified image size ``(width, height)``.
    min_disparity, num_disparities : int
        The matcher's disparity search range (``MatcherConfig``).
    margin_px : int, optional
        Context added on every side for block support and path aggregation.

    Returns
    -------
    Window
        The crop window, clipped to the image. Cut the same window out of both rectified
        images; disparities computed on the crop need no correction.

    Raises
    ------
    InputError
        The box is empty or not inside the image, the size is not positive, ``margin_px`` is
        negative or ``num_disparities`` is not a positive multiple of 16.

    Notes
    -----
    With the disparity search range :math:`[d_0, d_0 + N - 1]` (``d_0 = min_disparity``,
    ``N = num_disparities``) and margin :math:`m`, the window for a box
    :math:`[x_a, x_b) \\times [y_a, y_b)` is

    .. math::

        [x_a - \\max(d_0 + N, 0) - m,\\; x_b + \\max(-d_0, 0) + m) \\times [y_a - m,\\; y_b + m)

    clipped to the image. A left pixel :math:`x` matches right pixels :math:`x - d`, so the
    right crop must reach :math:`d_0 + N - 1` columns further left; OpenCV also evaluates only
    crop columns :math:`x \\ge d_0 + N` (and, for :math:`d_0 < 0`, drops the last
    :math:`-d_0` columns). Clipping at the image border is exact because the crop border then
    is the image border. The measured effect of :math:`m` is in ``docs/matching.md``.
    """
    width, height = _check_size(image_size_wh)
    try:
        x, y, w, h = (int(v) for v in bbox_xywh)
    except (TypeError, ValueError) as exc:
        raise InputError(f"expected bbox_xywh as (x, y, w, h), got {bbox_xywh!r}") from exc
    if w <= 0 or h <= 0 or x < 0 or y < 0 or x + w > width or y + h > height:
        raise InputError(
            f"expected a non-empty box (x, y, w, h) inside the {width}x{height} image, "
            f"got {(x, y, w, h)}; pick a box inside the rectified left image"
        )
    if margin_px < 0:
        raise InputError(f"expected margin_px >= 0, got {margin_px}")
    if num_disparities <= 0 or num_disparities % 16:
        raise InputError(
            f"expected num_disparities a positive multiple of 16, got {num_disparities}"
        )
    left_px = max(min_disparity + num_disparities, 0) + margin_px
    right_px = max(-min_disparity, 0) + margin_px
    return Window(
        max(x - left_px, 0),
        max(y - margin_px, 0),
        min(x + w + right_px, width),
        min(y + h + margin_px, height),
    )


def merge_windows(windows: Iterable[Window]) -> tuple[Window, ...]:
    """Replace overlapping windows by their union until no two windows overlap.

    Parameters
    ----------
    windows : iterable of Window
        Crop windows, e.g. one per target.

    Returns
    -------
    tuple of Window
        Pairwise disjoint windows covering every input window, sorted by ``(y0, x0)``. The
        union of two exact windows is exact for both targets (it only adds context).

    Raises
    ------
    InputError
        An item is not a :class:`Window`.
    """
    pending = list(windows)
    for item in pending:
        if not isinstance(item, Window):
            raise InputError(f"expected Window objects, got {type(item).__name__}")
    merged: list[Window] = []
    while pending:
        current = pending.pop()
        changed = True
        while changed:
            changed = False
            for other in [*pending, *merged]:
                if current.overlaps(other):
                    current = current.union(other)
                    (pending if other in pending else merged).remove(other)
                    changed = True
        merged.append(current)
    return tuple(sorted(merged, key=lambda w: (w.y0, w.x0, w.y1, w.x1)))


def area_fraction(windows: Iterable[Window], image_size_wh: tuple[int, int]) -> float:
    """Fraction of the image covered by the union of the windows (overlaps counted once).

    Parameters
    ----------
    windows : iterable of Window
        Windows inside the image.
    image_size_wh : tuple of int
        Image size ``(width, height)``.

    Returns
    -------
    float
        Covered pixels / (width x height), in [0, 1].

    Raises
    ------
    InputError
        The size is not positive, an item is not a :class:`Window` or does not fit the image.
    """
    width, height = _check_size(image_size_wh)
    covered = np.zeros((height, width), dtype=bool)
    for window in windows:
        if not isinstance(window, Window):
            raise InputError(f"expected Window objects, got {type(window).__name__}")
        if not window.fits((width, height)):
            raise InputError(
                f"expected windows inside the {width}x{height} image, got {window}"
            )
        covered[window.slices] = True
    return float(covered.mean())
