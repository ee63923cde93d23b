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
sequences: ``docs/sequences.md``, "Carry-over between frames".
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uwrange.errors import InputError
from uwrange.stereo.epipolar import VerticalResidual
from uwrange.stereo.matching import MatcherConfig, range_covering
from uwrange.stereo.objectness import ObjectEvidence

__all__ = ["CarriedTarget", "FrameCarry", "EDGE_PX", "EDGE_SHARE", "FULL_EVERY",
           "carried_margin_px", "edge_share"]

#: ``measure --full-every``'s default: every this-many-th frame of a stream takes the full path.
FULL_EVERY = 8

#: A disparity within this many px of an end of its window's range sits at the range's edge.
EDGE_PX = 1.0
#: More of a carried target's valid pixels than this at an edge of its range: measured again.
EDGE_SHARE = 0.01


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

    Raises
    ------
    InputError
        ``refresh_every < 1``.
    min_overlap : float
        Least intersection over union of a target's 1/4-size masks in two frames for it to
        count as the same target.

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
    residual: VerticalResidual | None = None
    targets: list[CarriedTarget] = field(default_factory=list)
    carried_frames: int = 0
    full_frames: int = 0
    fallbacks: int = 0
    _since_full: int = 0

    def __post_init__(self) -> None:
        if self.refresh_every < 1:
            raise InputError(f"expected --full-every >= 1, got {self.refresh_every}")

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
                 carried: bool) -> None:
        """Keep this frame's facts for the next one.

        ``disparities_px`` holds each target's final disparities (any shape, NaN invalid); a
        target with fewer than 20 valid ones is not kept (the next frame finds its range by
        the coarse pass).
        """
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

    def ranges_hold(self, disparity_px: np.ndarray, masks: list[np.ndarray],
                    carried: list[CarriedTarget | None]) -> bool:
        """Did each carried target's new disparities (``disparity_px`` over its mask) stay
        inside its carried range: at most :data:`EDGE_SHARE` of them at an edge?"""
        return all(c is None or edge_share(disparity_px[m], c.disparity_range) <= EDGE_SHARE
                   for c, m in zip(carried, masks))

    def forget(self) -> None:
        """Drop what was kept: the next frame takes the full path."""
        self.residual, self.targets = None, []

    def summary(self) -> dict[str, int]:
        """The counters, for a report."""
        return {"carried_frames": self.carried_frames, "full_frames": self.full_frames,
                "fallbacks": self.fallbacks}

