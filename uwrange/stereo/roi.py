"""Crop windows around targets that keep stereo matching exact inside the target.

A target found in the rectified left image is matched on a crop of both rectified images
instead of the full frame. The crop must contain every candidate match of every target pixel
and enough context for the block support and the semi-global path aggregation; then the
disparities inside the target equal the full-frame ones (see ``docs/matching.md``).

All coordinates are rectified pixels; windows are half-open ``[x0, x1) x [y0, y1)``; image
sizes are ``(width, height)``; arrays are ``(H, W)``.

A *shifted* crop (``crop_window(..., shifted=True)``) pairs the left window with a right
window moved left by the window's own ``min_disparity``, so a target whose disparities are
known to lie in a narrow range far from zero needs a much smaller window.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from uwrange.errors import InputError

__all__ = [
    "DEFAULT_MARGIN_PX",
    "Window",
    "crop_window",
    "shifted_bounds",
    "merge_windows",
    "merge_ranged_windows",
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
    shifted: bool = False,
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
    shifted : bool, optional
        Geometry of a *shifted crop* (``match_stereo(..., window_ranges=...)``): the window
        is the left crop, the right crop is the same window moved ``min_disparity`` columns
        to the left, so the window extends left only by ``num_disparities + margin_px``.

    Returns
    -------
    Window
        The crop window, clipped to the image. Unshifted: cut the same window out of both
        rectified images; disparities computed on the crop need no correction. Shifted: the
        left crop; also clipped to ``x0 >= d_0`` so that the right crop ``[x0 - d_0, x1 - d_0)``
        lies inside the image (:func:`shifted_bounds`); for ``d_0 < 0`` the unshifted window.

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

    Shifted (``shifted=True``), the matcher searches crop disparities :math:`[0, N)` between
    the left crop and a right crop :math:`d_0` columns further left and adds :math:`d_0`, so
    the window is

    .. math::

        [x_a - N - m,\\; x_b + m) \\times [y_a - m,\\; y_b + m)

    clipped to the image and to the columns whose right crop exists. With the
    window's own (narrow) range this saves :math:`d_0` columns of the left extension. The
    shift is :math:`\\max(d_0, 0)`: for :math:`d_0 < 0` the window is the unshifted one (the
    matcher searches :math:`[d_0, d_0 + N)` in it), which reaches the columns
    :math:`[d_0 + N, N)` at the left border that a crop shifted by :math:`d_0` cannot.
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
    # A negative min_disparity is not shifted (the shift is max(d_0, 0)): moving the right crop
    # |d_0| columns right would hide the right columns [x_0, x_0 + |d_0|) that the target's
    # positive disparities need, at the left border where the left crop cannot extend
    # (docs/matching.md, "Constants").
    if shifted and min_disparity >= 0:
        x0, x1 = shifted_bounds(x - num_disparities - margin_px, x + w + margin_px,
                                min_disparity=min_disparity, image_width=width)
        if x1 <= x0:
            raise InputError(
                f"expected a box that reaches right of column {max(min_disparity, 0)} "
                f"(min_disparity), got {(x, y, w, h)}; no right pixel matches it"
            )
        return Window(x0, max(y - margin_px, 0), x1, min(y + h + margin_px, height))
    left_px = max(min_disparity + num_disparities, 0) + margin_px
    right_px = max(-min_disparity, 0) + margin_px
    return Window(
        max(x - left_px, 0),
        max(y - margin_px, 0),
        min(x + w + right_px, width),
        min(y + h + margin_px, height),
    )


def shifted_bounds(x0: int, x1: int, *, min_disparity: int, image_width: int) -> tuple[int, int]:
    """Clip a shifted crop's left columns ``[x0, x1)`` so that its right crop exists.

    Parameters
    ----------
    x0, x1 : int
        Wanted left-crop columns (may lie outside the image).
    min_disparity : int
        The crop's shift :math:`d_0`; the right crop is ``[x0 - d_0, x1 - d_0)``.
    image_width : int
        Image width :math:`W`, px.

    Returns
    -------
    x0, x1 : int
        ``max(x0, d_0, 0)`` and ``min(x1, W, W + d_0)``; ``x1 <= x0`` when nothing is left.

    Notes
    -----
    Full-frame matching evaluates left columns :math:`x \\ge d_0 + N` only, so the left
    columns :math:`x < d_0` that the clip removes never carry a disparity of their own; the
    shifted crop's first evaluated column :math:`x_0 + N` then coincides with the full
    frame's. For :math:`d_0 < 0` the full frame also reaches columns
    :math:`[d_0 + N, N)` at the left image border that a shifted crop cannot (it would need
    left pixels left of the image): :func:`crop_window` and :func:`merge_ranged_windows`
    therefore shift by :math:`\\max(d_0, 0)` and pass 0 here for a negative range.
    """
    return max(int(x0), int(min_disparity), 0), min(int(x1), image_width,
                                                   image_width + int(min_disparity))


def _union_range(ranges: Sequence[tuple[int, int]]) -> tuple[int, int]:
    """Smallest range ``(d_0, N)``, N a multiple of 16, that contains every range."""
    low = min(d0 for d0, _ in ranges)
    end = max(d0 + n for d0, n in ranges)
    return low, 16 * math.ceil((end - low) / 16)


def merge_ranged_windows(
    windows: Iterable[Window],
    ranges: Iterable[tuple[int, int]],
    *,
    image_size_wh: tuple[int, int],
) -> tuple[tuple[Window, tuple[int, int]], ...]:
    """Merge overlapping shifted-crop windows, each with its own disparity range.

    Parameters
    ----------
    windows : iterable of Window
        Shifted-crop windows (``crop_window(..., shifted=True)``), one per target.
    ranges : iterable of (int, int)
        ``(min_disparity, num_disparities)`` of each window.
    image_size_wh : tuple of int
        Image size ``(width, height)``.

    Returns
    -------
    tuple of (Window, (int, int))
        Pairwise disjoint windows with their ranges, sorted by ``(y0, x0)``, each clipped by
        :func:`shifted_bounds` (windows left empty by the clip are dropped: no column in them
        can be matched).

    Raises
    ------
    InputError
        The counts differ, an item is not a :class:`Window`, a range is not two integers with
        ``num_disparities`` a positive multiple of 16, or the size is not positive.

    Notes
    -----
    Two overlapping windows :math:`i, j` become one window with the union range
    :math:`[d_u, d_u + N_u)` (:math:`N_u` rounded up to 16). Window :math:`i` evaluates its
    columns from :math:`x_{0,i} + N_i` on; the merged window keeps every such column
    evaluated by starting at :math:`\\min_i (x_{0,i} + N_i) - N_u`, so it keeps each
    target's margin (the union only adds context and search range).
    """
    width, _ = _check_size(image_size_wh)
    pending = []
    items = list(windows)
    range_list = list(ranges)
    if len(items) != len(range_list):
        raise InputError(
            f"expected one range per window, got {len(items)} windows and "
            f"{len(range_list)} ranges"
        )
    for window, window_range in zip(items, range_list):
        if not isinstance(window, Window):
            raise InputError(f"expected Window objects, got {type(window).__name__}")
        pending.append((window, _check_range(window_range)))
    merged = _merge_until_disjoint(pending, lambda a, b: a[0].overlaps(b[0]), _merge_two)
    clipped = []
    for window, (d0, n) in merged:
        # The shift is max(d0, 0) (crop_window): an unshifted window only needs the image.
        x0, x1 = shifted_bounds(window.x0, window.x1, min_disparity=max(d0, 0), image_width=width)
        if x1 > x0:
            clipped.append((Window(x0, window.y0, x1, window.y1), (d0, n)))
    return tuple(sorted(clipped, key=lambda item: (item[0].y0, item[0].x0, item[0].y1,
                                                   item[0].x1)))


def _check_range(window_range) -> tuple[int, int]:
    try:
        d0, n = window_range
    except (TypeError, ValueError) as exc:
        raise InputError(
            f"expected a range (min_disparity, num_disparities), got {window_range!r}"
        ) from exc
    ok = all(isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in (d0, n))
    if not ok or n <= 0 or n % 16:
        raise InputError(
            "expected a range (min_disparity, num_disparities) of integers with "
            f"num_disparities a positive multiple of 16, got {window_range!r}"
        )
    return int(d0), int(n)


def _merge_two(a: tuple[Window, tuple[int, int]],
               b: tuple[Window, tuple[int, int]]) -> tuple[Window, tuple[int, int]]:
    (wa, (da, na)), (wb, (db, nb)) = a, b
    d0, n = _union_range([(da, na), (db, nb)])
    union = wa.union(wb)

    # A window shifted by max(d, 0) evaluates its columns [x0 + max(min(d, 0) + N, 0),
    # x1 + min(d, 0)) (OpenCV drops the last -d columns of a negative range); the merged
    # window keeps both windows' evaluated columns (for d >= 0: from min(x0 + N) - N_u on).
    def reach(d, count):
        return max(min(d, 0) + count, 0)
    x0 = max(min(wa.x0 + reach(da, na), wb.x0 + reach(db, nb)) - reach(d0, n), 0)
    x1 = max(wa.x1 + min(da, 0), wb.x1 + min(db, 0)) - min(d0, 0)
    return Window(min(x0, union.x0), union.y0, max(x1, union.x1), union.y1), (d0, n)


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
    merged = _merge_until_disjoint(pending, Window.overlaps, Window.union)
    return tuple(sorted(merged, key=lambda w: (w.y0, w.x0, w.y1, w.x1)))


def _merge_until_disjoint(pending: list, overlaps, merge) -> list:
    """Merge overlapping items (``merge(a, b)``) until no two ``overlaps``; order-independent
    result for windows, since a merged item can overlap items already set aside."""
    pending = list(pending)
    merged: list = []
    while pending:
        current = pending.pop()
        changed = True
        while changed:
            changed = False
            for other in [*pending, *merged]:
                if overlaps(current, other):
                    current = merge(current, other)
                    (pending if other in pending else merged).remove(other)
                    changed = True
        merged.append(current)
    return merged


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
