"""When is a measured target reliable? The flags the skeleton's last stage sets.

A target keeps its numbers but is marked unreliable, with the reason and what to do, when
its coarse pass saw periodic texture (it may be a period off), when the stereo pair does not
show a blob of the model to be an object (:mod:`uwrange.stereo.objectness`: a piece of a wall
or a floor continuous in depth with what is around it), or when the model is not sure of the
blob (``segmentation.min_confidence``). The constants and the measurements behind them:
``docs/matching.md`` and ``docs/objectness.md``.
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import cv2
import numpy as np

from uwrange.pipeline.acquire import COARSE_SCALE, CoarseView, Targets
from uwrange.pipeline.request import SourceKind, TargetSource
from uwrange.stereo.matching import coarse_config, coarse_disparity
from uwrange.stereo.objectness import GAP_PX, RING_PX, ObjectEvidence, object_evidence
from uwrange.stereo.ranging import TargetMeasurement
from uwrange.timing import StageTimer

if TYPE_CHECKING:
    from uwrange.pipeline.run import Pipeline

__all__ = ["AMBIGUOUS_FRACTION", "flag_ambiguous", "flag_not_objects", "flag_unsure",
           "object_evidence_of"]

#: Targets where more of the sampled pixels than this have a second cost minimum as deep as
#: the first are marked unreliable (periodic texture; the measured values behind it:
#: docs/matching.md, "Constants").
AMBIGUOUS_FRACTION = 0.25


def object_evidence_of(pipeline: Pipeline, source: TargetSource, found: Targets,
                       view: CoarseView, timer: StageTimer
                       ) -> tuple[list[ObjectEvidence], np.ndarray | None]:
    """The model's blobs only: is each an object, or a piece of the surface behind it?

    :func:`uwrange.stereo.objectness.object_evidence` on one coarse match around the blobs
    and their ring; empty when ``segmentation.object_test`` is off or the targets are the
    user's (a mask, a box or a pixel is the user's word).

    Returns
    -------
    evidence : list of ObjectEvidence
        One per target (empty when the test does not run).
    coarse_disparity_px : ndarray (h, w) or None
        The coarse match the test ran on (coarse px, NaN outside the blobs' box and at the
        ends of the range; the next stage reads each target's range from it), or None.
    """
    if (source.kind is not SourceKind.MODEL or not found.targets
            or not pipeline.config.segmentation.object_test):
        return [], None
    small_gl, small_gr = view.small_gray
    small = found.small((small_gl.shape[1], small_gl.shape[0]))
    # The matcher the object test was measured with: OpenCV's own left-right check only
    # (a mirrored pass invalidates the occlusion band at the very steps it looks for).
    coarse = replace(pipeline.matcher, lr_check=False)
    with timer.stage("match"):
        # Only around the blobs: their ring (GAP_PX + RING_PX outside) and 2 px more.
        boxes = np.array([cv2.boundingRect(m.astype(np.uint8)) for m in small])
        x0, y0 = boxes[:, 0].min(), boxes[:, 1].min()
        x1, y1 = (boxes[:, 0] + boxes[:, 2]).max(), (boxes[:, 1] + boxes[:, 3]).max()
        d = coarse_disparity(small_gl, small_gr, coarse, COARSE_SCALE,
                             margin_px=GAP_PX + RING_PX + 2,
                             box=(int(x0), int(y0), int(x1 - x0), int(y1 - y0)))
    with timer.stage("segment"):
        block = coarse_config(coarse, COARSE_SCALE).block_size
        return [object_evidence(m, d, small_gl, block_px=block) for m in small], d


def _unreliable(measured: list[TargetMeasurement], reasons: list[str | None], *,
                first_reason_wins: bool = True) -> list[TargetMeasurement]:
    """``measured`` with each target whose reason is given marked unreliable for it; with
    ``first_reason_wins`` a target already unreliable keeps its own reason. Targets past the
    end of ``reasons`` are unchanged."""
    return [replace(m, reliable=False, reason=r)
            if r and (m.reliable or not first_reason_wins) else m
            for m, r in zip(measured, reasons)] + measured[len(reasons):]


def flag_ambiguous(measured: list[TargetMeasurement], fractions: list[float]
                   ) -> list[TargetMeasurement]:
    """Targets whose coarse pass saw periodic texture (more than :data:`AMBIGUOUS_FRACTION`
    of their pixels match as well at a second disparity), unreliable."""
    return _unreliable(measured, [
        f"periodic texture: {100 * f:.0f} % of the target's pixels match as well at a second "
        "disparity, so the depth may be a period off (narrow --min-distance/--max-distance "
        "around the expected range)" if f > AMBIGUOUS_FRACTION else None for f in fractions],
        first_reason_wins=False)  # a period off is the reason that matters most


def flag_not_objects(measured: list[TargetMeasurement], evidence: list[ObjectEvidence]
                     ) -> list[TargetMeasurement]:
    """Targets the stereo pair does not show to be objects, unreliable, saying why and what
    to do."""
    return _unreliable(measured, [
        None if ev.is_object else
        f"not shown to be an object: {ev.reason} (point at the target with --target-at u,v, "
        "give --roi x,y,w,h, or teach the model your targets: uwrange train)"
        for ev in evidence])


def flag_unsure(measured: list[TargetMeasurement], confidences: list[float] | None,
                floor: float) -> list[TargetMeasurement]:
    """The model's blobs whose mean target probability is under ``floor``, unreliable."""
    return _unreliable(measured, [
        None if c >= floor else
        f"the model is not sure this is a target (confidence {c:.3f}, under {floor:g}): "
        "confirm it with --target-at u,v or --roi x,y,w,h" for c in confidences or ()])
