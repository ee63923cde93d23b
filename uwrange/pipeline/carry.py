"""What one frame of a sequence leaves to the next: the carry-over of a stream.

Pairs of one rig a frame apart differ little: the rectified rows still line up, a target seen
in the last frame is still an object (or still a piece of a surface), its texture is still
periodic or not, and its disparities lie close to where they were. :class:`FrameCarry` keeps
those facts, and the next frame (:meth:`uwrange.pipeline.run.Pipeline.measure_pair` with
``carry=``) skips the stages that found them: the rectification check, the object test, the
periodic-texture test and the coarse pass that sets each target's disparity range. Only the
targets the segmenter finds again where they were are carried (their 1/4-size masks overlap
by at least ``min_overlap``, intersection over union); any other target takes the full path.

A carried range is the one that holds the target's last disparities (2nd to 98th
percentile) with :func:`carried_margin_px` on each side; when a target's new disparities come
within :data:`EDGE_PX` of an end of its range on more than :data:`EDGE_SHARE` of its pixels
(it moved out of the range), the frame is measured again on the full path. Every
``refresh_every``-th frame takes the full path too. The accuracy against the truth on moving
sequences: ``docs/benchmarks.md``, "Sequences: the carry-over".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from uwrange.pipeline.acquire import COARSE_SCALE, Targets
from uwrange.segment.masks import Target
from uwrange.stereo.epipolar import VerticalResidual
from uwrange.stereo.matching import MatcherConfig, range_covering
from uwrange.stereo.objectness import ObjectEvidence

__all__ = ["CarriedTarget", "FrameCarry", "EDGE_PX", "EDGE_SHARE", "FULL_EVERY",
           "SEARCH_PX", "carried_margin_px", "edge_share", "shift_mask", "track_shift_px"]

#: ``measure --full-every``'s default: every this-many-th frame of a stream takes the full path.
FULL_EVERY = 8
#: ``measure --segment-every``'s default: the model's frames; those between track its blobs.
SEGMENT_EVERY = 1

#: A disparity within this many px of an end of its window's range sits at the range's edge.
EDGE_PX = 1.0
#: More of a carried target's valid pixels than this at an edge of its range: measured again.
EDGE_SHARE = 0.01
#: How far a tracked target may move between two frames, 1/4-size px (16 px at full size).
SEARCH_PX = 4
#: A track whose best mean squared difference is above this share of the search's median is
#: lost (the target changed, not moved): the frame is segmented.
TRACK_CONTRAST = 0.5


def carried_margin_px(high_px: float) -> float:
    """The room a carried range leaves on each side of the last frame's disparities, px.

    Notes
    -----
    The coarse pass's own margin (12 px: two coarse pixels and 4 px) plus 5 % of the
    disparity: a target's disparity ``d = f B / Z`` moves by ``d dZ / Z`` when its depth moves
    by ``dZ``, so 5 % is a frame's move of 5 % of the distance.
    """
    return 12.0 + 0.05 * max(high_px, 0.0)


@dataclass(frozen=True)
class CarriedTarget:
    """One target of the last frame, as the next frame may reuse it.

    Attributes
    ----------
    small_mask : ndarray (h, w) bool
        Its 1/4-size mask.
    disparity_range : tuple of int
        ``(first, count)``, full-resolution px: where its next disparities are looked for.
    ambiguous_fraction : float or None
        Its periodic-texture share (None when the plan measured none).
    evidence : ObjectEvidence or None
        Its object test (None when none ran).
    """

    small_mask: np.ndarray
    disparity_range: tuple[int, int]
    ambiguous_fraction: float | None
    evidence: ObjectEvidence | None


def track_shift_px(prev_gray: np.ndarray, gray: np.ndarray, mask: np.ndarray, *,
                   search_px: int = SEARCH_PX) -> tuple[float, float] | None:
    """How far a target moved between two frames: ``(dx, dy)`` px of ``gray`` against
    ``prev_gray`` (same size), or None when it cannot be told.

    Parameters
    ----------
    prev_gray, gray : ndarray (h, w) uint8
        The last frame and this one.
    mask : ndarray (h, w) bool
        The target's pixels in ``prev_gray``.
    search_px : int
        Largest move looked for on each axis.

    Returns
    -------
    tuple of float or None
        None when too little of the target lies far enough inside the image for the search
        (the template is the part of it at least ``search_px`` from the border), the best
        match lies on the search's edge, or the match is no better than :data:`TRACK_CONTRAST` times the median
        of the search (a changed target, not a moved one).

    Notes
    -----
    The target's own pixels (``mask``) of ``prev_gray`` are the template of a masked sum of
    squared differences :math:`S(\\delta) = \\sum_{p \\in M} (I_1(p + \\delta) - I_0(p))^2`
    over :math:`|\\delta_x|, |\\delta_y| \\le` ``search_px`` (``cv2.matchTemplate``,
    ``TM_SQDIFF`` with a mask: the background, which may stand still, has no say), refined
    to sub-pixel by a parabola through the minimum and its neighbours on each axis.
    """
    h, w = gray.shape[:2]
    s = search_px
    x, y, bw, bh = cv2.boundingRect(mask.astype(np.uint8))
    # The template: the part of the target whose search stays inside the image.
    x0, y0 = max(x, s), max(y, s)
    x1, y1 = min(x + bw, w - s), min(y + bh, h - s)
    if x1 - x0 < 3 or y1 - y0 < 3 or np.count_nonzero(mask[y0:y1, x0:x1]) < 20:
        return None
    template = np.ascontiguousarray(prev_gray[y0:y1, x0:x1], dtype=np.float32)
    weights = np.ascontiguousarray(mask[y0:y1, x0:x1], dtype=np.float32)
    search = np.ascontiguousarray(gray[y0 - s:y1 + s, x0 - s:x1 + s], dtype=np.float32)
    cost = cv2.matchTemplate(search, template, cv2.TM_SQDIFF, mask=weights)
    j, i = np.unravel_index(int(np.argmin(cost)), cost.shape)
    if not (0 < i < cost.shape[1] - 1 and 0 < j < cost.shape[0] - 1):
        return None
    best = float(cost[j, i])
    if best > TRACK_CONTRAST * float(np.median(cost)):
        return None

    def vertex(c_minus: float, c0: float, c_plus: float) -> float:
        curvature = c_minus - 2.0 * c0 + c_plus
        return 0.5 * (c_minus - c_plus) / curvature if curvature > 0 else 0.0

    dx = i - s + vertex(float(cost[j, i - 1]), best, float(cost[j, i + 1]))
    dy = j - s + vertex(float(cost[j - 1, i]), best, float(cost[j + 1, i]))
    return float(dx), float(dy)


def shift_mask(mask: np.ndarray, dx_px: int, dy_px: int) -> np.ndarray:
    """``mask`` moved by whole pixels (what leaves the image is dropped)."""
    h, w = mask.shape
    out = np.zeros_like(mask)
    ys, yd = (slice(0, h - dy_px), slice(dy_px, h)) if dy_px >= 0 else \
        (slice(-dy_px, h), slice(0, h + dy_px))
    xs, xd = (slice(0, w - dx_px), slice(dx_px, w)) if dx_px >= 0 else \
        (slice(-dx_px, w), slice(0, w + dx_px))
    out[yd, xd] = mask[ys, xs]
    return out


def _overlap(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two masks of one shape (0 for two empty ones)."""
    union = np.count_nonzero(a | b)
    return np.count_nonzero(a & b) / union if union else 0.0


def edge_share(values_px: np.ndarray, disparity_range: tuple[int, int]) -> float:
    """Share of finite ``values_px`` within :data:`EDGE_PX` of either end of the range."""
    v = values_px[np.isfinite(values_px)]
    if not v.size:
        return 1.0
    first, count = disparity_range
    last = first + count - 1
    return float(np.count_nonzero((v <= first + EDGE_PX) | (v >= last - EDGE_PX)) / v.size)


@dataclass
class FrameCarry:
    """The carry-over of one stream (one per stream; not shared between processes).

    Parameters
    ----------
    refresh_every : int
        Every this-many-th frame takes the full path (1: every frame, no carry-over).
    min_overlap : float
        Least intersection over union of a target's 1/4-size masks in two frames for it to
        count as the same target.
    segment_every : int
        The model segments every this-many-th frame; the frames between move the last
        frame's blobs by their tracked shift (:func:`track_shift_px`) instead (1: the model
        segments every frame). A blob that cannot be tracked sends the frame to the model.

    Attributes
    ----------
    residual : VerticalResidual or None
        The last rectification check.
    targets : list of CarriedTarget
        The last frame's targets.
    carried_frames, full_frames, fallbacks : int
        Frames measured with something carried, on the full path, and measured again because
        a carried range did not hold (counted in ``full_frames`` as well).
    """

    refresh_every: int = FULL_EVERY
    min_overlap: float = 0.5
    segment_every: int = SEGMENT_EVERY
    residual: VerticalResidual | None = None
    targets: list[CarriedTarget] = field(default_factory=list)
    carried_frames: int = 0
    full_frames: int = 0
    fallbacks: int = 0
    tracked_frames: int = 0
    _since_full: int = 0
    _since_segmented: int = 0
    _left_small: np.ndarray | None = None
    _found: Targets | None = None

    def tracked_targets(self, left_small: np.ndarray) -> Targets | None:
        """The last frame's model blobs moved to where they are in ``left_small`` (this
        frame's 1/4-size grey left image), or None when this frame is for the model: not
        :attr:`ready`, the model's turn, a blob of the user, none kept, or one not tracked."""
        found = self._found
        if (not self.ready or self.segment_every <= 1 or found is None or not found.targets
                or found.confidences is None or self._left_small is None
                or self._left_small.shape != left_small.shape
                or self._since_segmented >= self.segment_every - 1):
            return None
        s = COARSE_SCALE
        targets, small = [], []
        for t, m in zip(found.targets, found.small_masks or []):
            shift = track_shift_px(self._left_small, left_small, m)
            if shift is None:
                return None
            dx, dy = round(s * shift[0]), round(s * shift[1])
            full = shift_mask(t.mask, dx, dy)
            if not full.any():
                return None
            x, y, bw, bh = cv2.boundingRect(full.astype(np.uint8))
            targets.append(Target(len(targets) + 1, full, (x, y, bw, bh), int(full.sum())))
            small.append(shift_mask(m, round(shift[0]), round(shift[1])))
        return Targets(targets, small, confidences=list(found.confidences))

    @property
    def ready(self) -> bool:
        """May the next frame reuse the last one's facts?"""
        return (self.residual is not None and self.refresh_every > 1
                and self._since_full < self.refresh_every - 1)

    def matches(self, small_masks: list[np.ndarray]) -> list[CarriedTarget | None]:
        """For each new target, the last frame's target it is (best overlap at or above
        ``min_overlap``, each used once), else None. All None when not :attr:`ready`."""
        if not self.ready:
            return [None] * len(small_masks)
        free = list(self.targets)
        out: list[CarriedTarget | None] = []
        for m in small_masks:
            scores = [_overlap(m, c.small_mask) if c.small_mask.shape == m.shape else 0.0
                      for c in free]
            k = int(np.argmax(scores)) if scores else -1
            if k >= 0 and scores[k] >= self.min_overlap:
                out.append(free.pop(k))
            else:
                out.append(None)
        return out

    def remember(self, *, residual: VerticalResidual, small_masks: list[np.ndarray],
                 disparities_px: list[np.ndarray], fractions: list[float | None],
                 evidence: list[ObjectEvidence | None], matcher: MatcherConfig,
                 carried: bool, found: Targets | None = None,
                 left_small: np.ndarray | None = None, tracked: bool = False) -> None:
        """Keep this frame's facts for the next one.

        ``disparities_px`` holds each target's final disparities (any shape, NaN invalid); a
        target with fewer than 20 valid ones is not kept (the next frame finds its range by
        the coarse pass). ``found`` and ``left_small`` (the 1/4-size grey left image) are what
        the next frame tracks; ``tracked``: this frame's targets were tracked, not segmented.
        """
        self._found, self._left_small = found, left_small
        if tracked:
            self.tracked_frames += 1
            self._since_segmented += 1
        else:
            self._since_segmented = 0
        kept = []
        for m, d, f, e in zip(small_masks, disparities_px, fractions, evidence):
            v = d[np.isfinite(d)]
            if v.size < 20:
                continue
            low, high = np.percentile(v.astype(np.float64), [2.0, 98.0])
            rng = range_covering(float(low), float(high), matcher,
                                 margin_px=carried_margin_px(float(high)))
            if rng is not None:
                kept.append(CarriedTarget(m, rng, f, e))
        self.residual, self.targets = residual, kept
        if carried:
            self.carried_frames += 1
            self._since_full += 1
        else:
            self.full_frames += 1
            self._since_full = 0

    def forget(self) -> None:
        """Drop what was kept: the next frame takes the full path."""
        self.residual, self.targets, self._found = None, [], None

    def summary(self) -> dict[str, int]:
        """The counters, for a report."""
        return {"carried_frames": self.carried_frames, "full_frames": self.full_frames,
                "fallbacks": self.fallbacks, "tracked_frames": self.tracked_frames}

