"""Matching many shifted crop windows: grouped by cost, near groups at reduced resolution.

The windowed path of :mod:`uwrange.pipeline.run` hands every target's shifted crop window
(:func:`uwrange.stereo.roi.crop_window`) with its own disparity range to
:func:`match_window_groups`. Two overlapping windows are matched as one only when the merged
crop costs no more than the two apart (:func:`sgbm_cost`); a group whose whole range starts
at a large disparity may be matched on the halved pair (:func:`match_at_half_resolution`),
which the caller must then re-fit at full resolution
(:func:`uwrange.stereo.subpixel.refine_target`), and a group whose range starts at a
moderate disparity with its rows averaged in groups of :func:`rows_per_group`
(:func:`match_at_averaged_rows`: every column kept). Why the thresholds are where they are:
``docs/matching.md`` ("Window groups and half resolution", "Fewer rows").
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.stereo.matching import MatcherConfig, StereoMatch, match_stereo
from uwrange.stereo.roi import Window, merge_ranged_windows
from uwrange.stereo.subpixel import upsample_disparity

__all__ = ["HALF_RES_MIN_DISPARITY_PX", "ROW_GROUP_DISPARITY_PX", "MAX_ROWS_PER_GROUP",
           "GroupedMatch", "half_ranges", "half_fits", "rows_per_group",
           "match_at_half_resolution", "match_at_averaged_rows", "match_window_groups",
           "sgbm_cost"]

#: A window group whose whole disparity range lies at or above this (px) may be matched at
#: half resolution, when its disparities are re-fitted at full resolution afterwards.
HALF_RES_MIN_DISPARITY_PX = 128

#: A window group not matched at half resolution has one row more averaged into each matched
#: row for every this many pixels its range starts at (:func:`rows_per_group`: pairs from
#: 96 px). The averaged rows move a target's median disparity by a fraction of a pixel, which
#: only a large disparity makes small in depth (measured against the truth in
#: docs/matching.md, "Fewer rows").
ROW_GROUP_DISPARITY_PX = 48

#: At most this many rows averaged into one: the averaged rows' shift of the depth grows with
#: their number (docs/matching.md, "Fewer rows").
MAX_ROWS_PER_GROUP = 4


@dataclass(frozen=True)
class GroupedMatch:
    """The result of :func:`match_window_groups`.

    Attributes
    ----------
    match : StereoMatch
        Disparities (H, W) at full resolution, NaN outside the windows or invalid; the
        windows and ranges as matched, group by group.
    half_resolution_groups : int
        How many groups were matched on the halved pair (0 when none; then no re-fit is
        needed for the half-pixel step).
    averaged_rows_groups : int
        How many groups were matched with their rows averaged (:func:`rows_per_group`).
    """

    match: StereoMatch
    half_resolution_groups: int = 0
    averaged_rows_groups: int = 0


def sgbm_cost(window: Window, num_disparities: int) -> float:
    """Relative SGBM cost of a crop, ``W H (36 + N)``.

    Notes
    -----
    SGBM's time on this machine is about 0.047 us per pixel plus 0.0013 us per pixel and
    disparity (``docs/costs.md`` §2), i.e. proportional to :math:`W H (36 + N)` for a crop of
    :math:`W \\times H` px searched over :math:`N` disparities.
    """
    return window.width * window.height * (36.0 + num_disparities)


def half_ranges(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Full-resolution ``(d0, N)`` ranges at half size.

    ``d0 / 2 - 2`` and ``N / 2 + 4`` rounded up to SGBM's multiple of 16: two half pixels
    each way for the rounding.
    """
    return [(d0 // 2 - 2, 16 * math.ceil((n / 2 + 4) / 16)) for d0, n in ranges]


def half_fits(windows: list[Window], ranges: list[tuple[int, int]]) -> bool:
    """Can every half crop reach left by its wider half range, its right crop still inside?

    SGBM leaves the first ``N`` columns of a crop unmatched, so the half crop must reach
    further left by the extra half disparities; where it cannot (a target near the left
    border) a band of the target would go unmatched, and the group must be matched at full
    resolution instead.
    """
    return all(v.x0 // 2 - (hn - n // 2) - hd0 >= 0
               for v, (_, n), (hd0, hn) in zip(windows, ranges, half_ranges(ranges)))


def match_at_half_resolution(gray_l: np.ndarray, gray_r: np.ndarray, matcher: MatcherConfig,
                             windows: list[Window], ranges: list[tuple[int, int]]
                             ) -> StereoMatch:
    """Match full-resolution windows on the half-size pair; the result at full resolution.

    Parameters
    ----------
    gray_l, gray_r : ndarray
        The rectified grey pair (H, W) uint8 at full resolution.
    matcher : MatcherConfig
        Matcher settings (block size, mode); the ranges come from ``ranges``.
    windows : list of Window
        Full-resolution left crops.
    ranges : list of (int, int)
        Full-resolution ``(min_disparity, num_disparities)`` of each window.

    Returns
    -------
    StereoMatch
        Disparities (H, W) at full resolution inside ``windows`` only, NaN elsewhere.

    Notes
    -----
    Both images are halved (``cv2.INTER_AREA``), each window and range halved
    (:func:`half_ranges`), matched, and the disparities doubled onto the full-resolution grid
    (:func:`~uwrange.stereo.subpixel.upsample_disparity`, nearest). SGBM's 1/16 px step at
    half size is a 1/8 px step at full size: the caller re-fits the result at full
    resolution (:func:`~uwrange.stereo.subpixel.refine_target`).
    """
    h, w = gray_l.shape[:2]
    hl = cv2.resize(gray_l, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    hr = cv2.resize(gray_r, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    halved = half_ranges(ranges)
    # The wider half range needs the crop to reach further left by the extra disparities.
    half_windows = [Window(max(0, v.x0 // 2 - (hn - n // 2)), v.y0 // 2,
                           max(v.x0 // 2 + 1, min(w // 2, -(-v.x1 // 2))),
                           max(v.y0 // 2 + 1, min(h // 2, -(-v.y1 // 2))))
                    for v, (_, n), (_, hn) in zip(windows, ranges, halved)]
    m = match_stereo(hl, hr, matcher, windows=half_windows, window_ranges=halved)
    # Upsampled over the windows' bounding box only (even-aligned, so each full pixel still
    # takes the half pixel it lies in): the rest of the map is NaN anyway.
    y0, x0 = min(v.y0 for v in windows) // 2, min(v.x0 for v in windows) // 2
    y1, x1 = -(-max(v.y1 for v in windows) // 2), -(-max(v.x1 for v in windows) // 2)
    box = m.disparity_px[y0:y1, x0:x1]
    up = upsample_disparity(box, 2, (2 * box.shape[0], 2 * box.shape[1]))
    return _inside_windows(up[:h - 2 * y0, :w - 2 * x0], (2 * y0, 2 * x0), (h, w), windows,
                           ranges)


def rows_per_group(range_start_px: int, per_row_px: int | None = ROW_GROUP_DISPARITY_PX,
                   max_rows: int = MAX_ROWS_PER_GROUP) -> int:
    """How many rows a window group's matching averages into one.

    Parameters
    ----------
    range_start_px : int
        The smallest disparity of the group's ranges, px.
    per_row_px : int or None, optional
        One row more for every this many pixels of ``range_start_px``; None: always 1.
    max_rows : int, optional
        The largest number of rows averaged.

    Returns
    -------
    int
        :math:`k = \\min(k_{max}, \\lfloor d_0 / p \\rfloor)`, at least 1 (1: every row matched).

    Notes
    -----
    A group of :math:`k` rows at disparity :math:`d` spans :math:`k B / d` of the scene
    vertically (baseline :math:`B`: a row is :math:`Z / f = B / d` high at depth
    :math:`Z = f B / d`), so :math:`k \\propto d` keeps that height about :math:`B / p`
    whatever the distance: the near targets, large and expensive at full resolution, lose
    no more vertical detail than the far ones.
    """
    if per_row_px is None:
        return 1
    return max(1, min(max_rows, range_start_px // per_row_px))


def match_at_averaged_rows(gray_l: np.ndarray, gray_r: np.ndarray, matcher: MatcherConfig,
                           windows: list[Window], ranges: list[tuple[int, int]],
                           rows: int = 2) -> StereoMatch:
    """Match full-resolution windows on the pair with its rows averaged in groups.

    Parameters
    ----------
    gray_l, gray_r, matcher, windows, ranges
        As for :func:`match_at_half_resolution`: the full-resolution grey pair, the
        matcher settings, the shifted left crops and their full-resolution ``(d0, N)``
        ranges (matched as they are: the columns are not reduced).
    rows : int, optional
        How many rows are averaged into one (2: pairs; :func:`rows_per_group`).

    Returns
    -------
    StereoMatch
        Disparities (H, W) at full resolution inside ``windows`` only, NaN elsewhere; every
        row of a group carries the disparity of their average.

    Notes
    -----
    Rectified rows are epipolar lines: a disparity is a shift along a row, so averaging
    rows :math:`k g \\ldots k g + k - 1` of both images (``cv2.INTER_AREA`` to (W, H/k))
    divides the pixels SGBM matches by :math:`k` while every column, and with it SGBM's
    1/16 px disparity step, is kept. The price is vertical detail: a disparity is then that
    of a block :math:`k` times as tall (docs/matching.md, "Fewer rows").
    """
    k = rows
    h, w = gray_l.shape[:2]
    y0 = min(v.y0 for v in windows) // k * k
    y_end = min(h, max(v.y1 for v in windows))
    reduced = -(-(y_end - y0) // k)
    # Only the columns SGBM reads: each left crop and its right crop, d0 further left (a
    # negative range is matched in place and reaches -d0 to the right: stereo/roi.py).
    x0 = max(0, min(v.x0 - max(d0, 0) for v, (d0, _) in zip(windows, ranges)))
    x1 = min(w, max(v.x1 - min(d0, 0) for v, (d0, _) in zip(windows, ranges)))
    # A last group that the image's bottom cuts short averages the rows it has (the last
    # one repeated), so that every window row is matched.
    y1 = min(h, y0 + k * reduced)
    pad = y0 + k * reduced - y1
    hl, hr = ((cv2.copyMakeBorder(g[y0:y1, x0:x1], 0, pad, 0, 0, cv2.BORDER_REPLICATE)
               if pad else g[y0:y1, x0:x1]) for g in (gray_l, gray_r))
    hl = cv2.resize(hl, (x1 - x0, reduced), interpolation=cv2.INTER_AREA)
    hr = cv2.resize(hr, (x1 - x0, reduced), interpolation=cv2.INTER_AREA)
    reduced_windows = []
    for v in windows:
        top = min(reduced - 1, (v.y0 - y0) // k)
        reduced_windows.append(Window(v.x0 - x0, top, v.x1 - x0,
                                      max(top + 1, min(reduced, -(-(v.y1 - y0) // k)))))
    m = match_stereo(hl, hr, matcher, windows=reduced_windows, window_ranges=ranges)
    return _inside_windows(np.repeat(m.disparity_px, k, axis=0), (y0, x0), (h, w), windows,
                           ranges)


def _inside_windows(box: np.ndarray, origin_yx: tuple[int, int], shape_hw: tuple[int, int],
                    windows: list[Window], ranges: list[tuple[int, int]]) -> StereoMatch:
    """A reduced match brought back to full resolution (``box``, its top-left pixel at
    ``origin_yx`` of the full (H, W) map), kept inside the windows asked for only (a reduced
    crop may reach a pixel further); NaN elsewhere."""
    out = np.full(shape_hw, np.nan, np.float32)
    oy, ox = origin_yx
    for v in windows:
        # The window's part that the box covers (the box may stop short of the image edge).
        y0, y1 = max(v.y0, oy), min(v.y1, oy + box.shape[0])
        x0, x1 = max(v.x0, ox), min(v.x1, ox + box.shape[1])
        if y1 > y0 and x1 > x0:
            out[y0:y1, x0:x1] = box[y0 - oy:y1 - oy, x0 - ox:x1 - ox]
    return StereoMatch(out, None, tuple(windows), tuple(ranges))


def _groups(windows: list[Window], ranges: list[tuple[int, int]], image_size_wh: tuple[int, int]
            ) -> list[tuple[list[Window], list[tuple[int, int]]]]:
    """Overlapping windows joined while the joined crop costs no more than the parts apart."""
    groups = [([w], [r]) for w, r in zip(windows, ranges)]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                a, b = groups[i], groups[j]
                if not any(wa.overlaps(wb) for wa in a[0] for wb in b[0]):
                    continue
                union = merge_ranged_windows(a[0] + b[0], a[1] + b[1], image_size_wh=image_size_wh)
                apart = sum(sgbm_cost(w, n) for w, (_, n) in zip(a[0] + b[0], a[1] + b[1]))
                if sum(sgbm_cost(w, n) for w, (_, n) in union) <= apart:
                    groups[i] = (a[0] + b[0], a[1] + b[1])
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return groups


def match_window_groups(gray_l: np.ndarray, gray_r: np.ndarray, matcher: MatcherConfig,
                        windows: list[Window], ranges: list[tuple[int, int]], *,
                        half_resolution_from_px: int | None = None,
                        row_group_px: int | None = None) -> GroupedMatch:
    """Match shifted crop windows, each with its own range, merging only where it is cheaper.

    Parameters
    ----------
    gray_l, gray_r : ndarray
        The rectified grey pair (H, W) uint8 (only the windows' pixels are read).
    matcher : MatcherConfig
        Matcher settings; the ranges come from ``ranges``.
    windows : list of Window
        Left crops (:func:`uwrange.stereo.roi.crop_window` with ``shifted=True``).
    ranges : list of (int, int)
        ``(min_disparity, num_disparities)`` of each window.
    half_resolution_from_px : int, optional
        Match a group on the halved pair (:func:`match_at_half_resolution`) when its ranges
        all start at this disparity or more and its half crops fit (:func:`half_fits`); None:
        every group at full resolution. The caller must re-fit such groups.
    row_group_px : int, optional
        Match a group not halved so with its rows averaged
        (:func:`match_at_averaged_rows`) in groups of ``rows_per_group(d0, row_group_px)``
        where that is 2 or more; None: every row matched.

    Returns
    -------
    GroupedMatch

    Notes
    -----
    :func:`uwrange.stereo.matching.match_stereo` merges overlapping windows into one with the
    union range; for a large target beside a small one at another distance that can triple the
    cost. Here two groups are merged only when the merged crop costs no more than the two apart
    (:func:`sgbm_cost`). Groups that still overlap are matched one after another, smallest
    first, and where two write the same pixel the later (larger) one wins, so that a large
    target's pixels are never overwritten by a small neighbour's.
    """
    groups = _groups(windows, ranges, (gray_l.shape[1], gray_l.shape[0]))
    groups.sort(key=lambda g: sum(w.width * w.height for w in g[0]))
    disparity = None
    done_windows, done_ranges, halved, averaged = [], [], 0, 0
    for group_windows, group_ranges in groups:
        range_start_px = min(d0 for d0, _ in group_ranges)
        if (half_resolution_from_px is not None and range_start_px >= half_resolution_from_px
                and half_fits(group_windows, group_ranges)):
            m = match_at_half_resolution(gray_l, gray_r, matcher, group_windows, group_ranges)
            halved += 1
        elif (k := rows_per_group(range_start_px, row_group_px)) > 1:
            m = match_at_averaged_rows(gray_l, gray_r, matcher, group_windows, group_ranges,
                                       rows=k)
            averaged += 1
        else:
            m = match_stereo(gray_l, gray_r, matcher, windows=group_windows,
                             window_ranges=group_ranges)
        if disparity is None:  # NaN outside its windows already: the first group's map is kept
            disparity = m.disparity_px
        else:
            for w in m.windows:
                block = m.disparity_px[w.slices]
                disparity[w.slices] = np.where(np.isfinite(block), block, disparity[w.slices])
        done_windows += m.windows
        done_ranges += m.window_ranges
    if disparity is None:
        disparity = np.full(gray_l.shape[:2], np.nan, np.float32)
    return GroupedMatch(StereoMatch(disparity, None, tuple(done_windows), tuple(done_ranges)),
                        halved, averaged)
