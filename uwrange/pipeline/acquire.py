"""The skeleton's first stage: the targets of a pair, and their check by geometry.

Where the targets come from is the request's :class:`~uwrange.pipeline.request.TargetSource`:
the model's blobs, a user's mask or box, or the object under one pixel (``--target-at``).
Every route gives the same thing: full-resolution target masks (rectified left frame) and,
where the plan needs them, their 1/4-size masks for the coarse pass. The geometric mask check
(:func:`uwrange.pipeline.refine.refine_mask`) then merges, cleans and grows them by the coarse
disparity.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from uwrange.calib.rectification import map_mask_to_rectified
from uwrange.errors import ImageError, InputError
from uwrange.io.images import read_image
from uwrange.pipeline.refine import refine_mask
from uwrange.pipeline.request import SourceKind, TargetSource
from uwrange.segment.masks import Target, clean_mask, split_targets
from uwrange.stereo.matching import coarse_config, coarse_disparity
from uwrange.stereo.roi import DEFAULT_MARGIN_PX
from uwrange.timing import StageTimer

if TYPE_CHECKING:
    from uwrange.pipeline.run import Pipeline

__all__ = ["COARSE_SCALE", "CoarseView", "Targets", "acquire_targets", "blob_at_full_resolution",
           "check_by_geometry", "reduce_image", "seed_targets", "user_mask"]

#: Reduction of the coarse rectified pair (the segmenter's input on the windowed plan, the
#: coarse disparity pass, the rectification check).
COARSE_SCALE = 4


@dataclass
class CoarseView:
    """The rectified pair as the skeleton's early stages see it.

    Attributes
    ----------
    small_gray : tuple of ndarray
        The 1/:data:`COARSE_SCALE`-size grey pair (h, w) uint8: the coarse pass and the
        rectification check.
    small_left : ndarray or None
        The 1/4-size colour left image (the segmenter's input on the windowed plan); made
        from ``full`` on first use when None.
    full : tuple of ndarray or None
        The full-resolution rectified pair (colour as read, or what is matched), when the plan
        matches the whole frame or a variant masks both images; None on the windowed plan
        (nothing at full resolution outside the windows).
    full_gray : tuple of ndarray or None
        ``full`` in grey (H, W) uint8, when there is one.
    """

    small_gray: tuple[np.ndarray, np.ndarray]
    small_left: np.ndarray | None = None
    full: tuple[np.ndarray, np.ndarray] | None = None
    full_gray: tuple[np.ndarray, np.ndarray] | None = None

    def left_small(self) -> np.ndarray:
        """The 1/4-size colour left image (made from the full one when needed)."""
        if self.small_left is None:
            self.small_left = reduce_image(self.full[0], COARSE_SCALE)
        return self.small_left


@dataclass
class Targets:
    """The targets of a pair.

    Attributes
    ----------
    targets : list of Target
        Full-resolution masks (rectified left frame), largest first.
    small_masks : list of ndarray or None
        Their 1/4-size masks (None until a stage needs them: :meth:`small`).
    union : ndarray or None
        The target mask as acquired (a user's mask keeps blobs the split drops); None means
        the union of ``targets``.
    target_at : dict or None
        With ``--target-at``: the seed and the route taken.
    geometric_check : dict or None
        What the geometric mask check did, once it ran.
    confidences : list of float or None
        The model's blobs: each one's mean target probability (None for a user's targets).
    """

    targets: list[Target]
    small_masks: list[np.ndarray] | None = None
    union: np.ndarray | None = None
    target_at: dict | None = None
    geometric_check: dict | None = None
    confidences: list[float] | None = None

    @property
    def masks(self) -> list[np.ndarray]:
        return [t.mask for t in self.targets]

    def union_mask(self, shape_hw: tuple[int, int]) -> np.ndarray:
        """The target mask (H, W) bool: as acquired, else the union of the targets."""
        if self.union is not None:
            return self.union
        return np.any(self.masks, axis=0) if self.targets else np.zeros(shape_hw, bool)

    def small(self, small_size_wh: tuple[int, int]) -> list[np.ndarray]:
        """The 1/4-size masks, made from the full ones (area average >= 0.5) when needed."""
        if self.small_masks is None:
            self.small_masks = [_small_mask(t.mask, small_size_wh) for t in self.targets]
        return self.small_masks


def reduce_image(image: np.ndarray, s: int) -> np.ndarray:
    """An image (H, W[, C]) reduced by ``s`` (area average), cut to whole coarse pixels:
    the coarse pair of the full-resolution routes."""
    h, w = image.shape[0] // s, image.shape[1] // s
    return cv2.resize(image[: h * s, : w * s], (w, h), interpolation=cv2.INTER_AREA)


def _small_mask(mask: np.ndarray, small_size_wh: tuple[int, int]) -> np.ndarray:
    ws, hs = small_size_wh
    s = COARSE_SCALE
    return cv2.resize(mask[: hs * s, : ws * s].astype(np.float32), (ws, hs),
                      interpolation=cv2.INTER_AREA) >= 0.5


def _upsample_blob(mask_small: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """A 1/4-size blob at full resolution (bilinear, >= half)."""
    return cv2.resize(mask_small.astype(np.uint8) * 255, size_wh, interpolation=cv2.INTER_LINEAR) >= 128


def blob_at_full_resolution(mask_small: np.ndarray, size_wh: tuple[int, int]
                            ) -> tuple[np.ndarray, tuple[int, int, int, int], int]:
    """A 1/4-size blob at full resolution, with its bounding box and its area.

    Parameters
    ----------
    mask_small : ndarray
        The blob, (h, w) bool.
    size_wh : tuple of int
        The full-resolution ``(W, H)``.

    Returns
    -------
    mask : ndarray
        (H, W) bool (:func:`_upsample_blob`).
    bbox : tuple of int
        ``(x, y, w, h)``, as ``cv2.boundingRect`` of ``mask`` gives it ((0, 0, 0, 0) when
        empty).
    area_px : int
        Its pixels.

    Notes
    -----
    A bilinear upsampling by :math:`f = W / w` reads, for the full pixel :math:`x`, the two
    coarse pixels around :math:`(x + 1/2) / f - 1/2`, so a blob whose coarse box spans
    columns :math:`b_0 \ldots b_1 - 1` can set only full columns in
    :math:`[(b_0 - 1) f, (b_1 + 1) f)` (rows alike). The box and area are read there, not by
    three passes over the whole frame (docs/benchmarks.md, twelfth round).
    """
    full = _upsample_blob(mask_small, size_wh)
    bx, by, bw, bh = cv2.boundingRect(np.ascontiguousarray(mask_small, dtype=bool).view(np.uint8))
    if bw == 0:
        return full, (0, 0, 0, 0), 0
    (w, h), (hs, ws) = size_wh, mask_small.shape
    fx, fy = w / ws, h / hs
    x0, y0 = max(0, math.floor((bx - 1) * fx)), max(0, math.floor((by - 1) * fy))
    x1, y1 = min(w, math.ceil((bx + bw + 1) * fx)), min(h, math.ceil((by + bh + 1) * fy))
    part = full[y0:y1, x0:x1]
    x, y, pw, ph = cv2.boundingRect(part.view(np.uint8))
    bbox = (x + x0, y + y0, pw, ph) if pw else (0, 0, 0, 0)
    return full, bbox, int(np.count_nonzero(part))


def user_mask(pipeline: Pipeline, source: TargetSource) -> np.ndarray:
    """A user's mask or box (raw left frame) in the rectified left frame, (H, W) bool.

    Raises
    ------
    ImageError
        The mask image is not of the raw left image's size.
    InputError
        The box is not inside the image.
    """
    w, h = pipeline.calibration.image_size
    seg = pipeline.config.segmentation
    if source.kind is SourceKind.MASK:
        raw = read_image(source.mask_path, mode="gray", what="a mask image (PNG, non-zero = target)")
        if raw.shape != (h, w):
            raise ImageError(f"expected a mask of {w}x{h} px (raw left image size), got "
                             f"{raw.shape[1]}x{raw.shape[0]}")
        mask = map_mask_to_rectified(raw > 0, pipeline.rectification)
        return clean_mask(mask, min_area_px=seg.min_area_px, largest_only=seg.largest_only)
    if source.kind is SourceKind.BOX:
        x, y, bw, bh = source.box_xywh
        if bw <= 0 or bh <= 0 or x < 0 or y < 0 or x + bw > w or y + bh > h:
            raise InputError(f"expected --roi x,y,w,h inside the {w}x{h} image, got "
                             f"{x},{y},{bw},{bh}")
        raw = np.zeros((h, w), bool)
        raw[y:y + bh, x:x + bw] = True
        return map_mask_to_rectified(raw, pipeline.rectification)
    return np.zeros((h, w), bool)


def _split(mask: np.ndarray, min_area_px: int) -> list[Target]:
    return split_targets(mask, min_area_px=max(1, min_area_px)) if mask.any() else []


def _model_blobs_small(pipeline: Pipeline, small_left: np.ndarray) -> Targets:
    """The model's blobs segmented on the 1/4-size image, each brought to full resolution."""
    seg = pipeline.config.segmentation
    size = pipeline.calibration.image_size
    tm = pipeline.segmenter.target_scores(small_left, pipeline.target_classes(),
                                          min_area_px=math.ceil(seg.min_area_px / COARSE_SCALE**2),
                                          largest_only=seg.largest_only)
    blobs = split_targets(tm.mask, min_area_px=1) if tm.mask.any() else []
    targets, small, confidences = [], [], []
    for b in blobs:
        full, bbox, area = blob_at_full_resolution(b.mask, size)
        if not area:
            continue
        targets.append(Target(len(targets) + 1, full, bbox, area))
        small.append(b.mask)
        confidences.append(float(tm.probability[b.mask].mean()))
    return Targets(targets, small, confidences=confidences)


def acquire_targets(pipeline: Pipeline, source: TargetSource, view: CoarseView,
                    timer: StageTimer) -> Targets:
    """The targets of ``source`` on ``view``.

    On the windowed plan (``view.full`` is None) the model segments the 1/4-size rectified
    image (its input is that size or smaller: no full-resolution image is made) and each blob
    is brought to full resolution by a bilinear upsampling; with the full-resolution pair at
    hand (full frame, merged windows, variants: the paper's routes) it segments the full
    rectified image, as the paper does. ``--target-at`` is found on the coarse pair on every
    plan (:func:`seed_targets`).

    Raises
    ------
    ImageError, InputError, ModelError, NoTargetError
        A bad mask or box, no model, or no object under the ``--target-at`` pixel.
    """
    seg = pipeline.config.segmentation
    if source.kind is SourceKind.TARGET_AT:
        return seed_targets(pipeline, source, view, timer)
    if view.full is not None:
        with timer.stage("segment"):
            if source.kind is SourceKind.MODEL:
                scores = pipeline.segmenter.target_scores(
                    view.full[0], pipeline.target_classes(), min_area_px=seg.min_area_px,
                    largest_only=seg.largest_only)
                targets = _split(scores.mask, seg.min_area_px)
                return Targets(targets, union=scores.mask, confidences=[
                    float(scores.probability[t.mask].mean()) for t in targets])
            mask = user_mask(pipeline, source)
        return Targets(_split(mask, seg.min_area_px), union=mask)
    if source.kind is SourceKind.MODEL:
        with timer.stage("segment"):
            return _model_blobs_small(pipeline, view.left_small())
    with timer.stage("segment"):
        mask = user_mask(pipeline, source)
        found = Targets(_split(mask, seg.min_area_px))
        hs, ws = view.small_gray[0].shape[:2]
        found.small((ws, hs))
    return found


def seed_targets(pipeline: Pipeline, source: TargetSource, view: CoarseView,
                 timer: StageTimer) -> Targets:
    """The one target under ``source.seed_uv`` (``--target-at``) and how it was found.

    The model's blob that contains the seed, or lies within
    :data:`~uwrange.pipeline.seed.BLOB_RADIUS_PX` coarse px of it (route ``model blob``);
    else the region of continuous disparity around it
    (:func:`uwrange.pipeline.seed.disparity_region`, route ``disparity region``) on one
    coarse match of the whole 1/4-size pair (:func:`uwrange.stereo.matching.coarse_disparity`),
    brought to full size as the model's blobs are.

    Raises
    ------
    InputError
        The seed is outside the raw or rectified image.
    NoTargetError
        No model blob there and no measurable region of continuous disparity.
    """
    from uwrange.pipeline.seed import blob_at, disparity_region

    s = COARSE_SCALE
    w, h = pipeline.calibration.image_size
    u, v = source.seed_uv
    if not (0 <= u < w and 0 <= v < h):
        raise InputError(f"expected --target-at u,v inside the {w}x{h} left image, got "
                         f"{u:g},{v:g}")
    ur, vr = pipeline.point_rectified((u, v), option="--target-at")
    small_gl, small_gr = view.small_gray
    hs, ws = small_gl.shape[:2]
    # Coarse pixel k covers full pixels s k .. s k + s - 1 (its centre at s k + (s - 1) / 2).
    seed = (min(ws - 1, max(0, round((ur - (s - 1) / 2) / s))),
            min(hs - 1, max(0, round((vr - (s - 1) / 2) / s))))
    record = {"seed_uv": [float(u), float(v)], "seed_rectified": [float(ur), float(vr)]}
    with timer.stage("segment"):
        blobs = _model_blobs_small(pipeline, view.left_small())
    k = blob_at(blobs.small_masks, seed)
    if k is not None:
        t = blobs.targets[k]
        record.update(route="model blob", model=str(pipeline.model_path),
                      classes=list(pipeline.target_classes()))
        return Targets([Target(1, t.mask, t.bbox, t.area_px)], [blobs.small_masks[k]],
                       target_at=record)
    coarse = coarse_config(pipeline.matcher, s)
    with timer.stage("match"):
        d = coarse_disparity(small_gl, small_gr, pipeline.matcher, s)
    with timer.stage("segment"):
        region = disparity_region(d, small_gl, seed, block_px=coarse.block_size)
        full, bbox, area = blob_at_full_resolution(region.mask, (w, h))
    record.update(route="disparity region", region_coarse_px=int(region.mask.sum()),
                  coarse_seed_px=list(region.seed_px),
                  coarse_disparity_px=round(region.disparity_px, 3))
    return Targets([Target(1, full, bbox, area)], [region.mask], target_at=record)


def check_by_geometry(pipeline: Pipeline, found: Targets, view: CoarseView,
                      timer: StageTimer) -> Targets:
    """The targets checked by the coarse disparity (:func:`uwrange.pipeline.refine.refine_mask`).

    One coarse match of the whole 1/4-size pair (:func:`uwrange.stereo.matching.coarse_disparity`:
    a mask that covers a third of a pipe must be able to grow to its ends, which a window
    around the mask's box would cut off); the whole target mask is refined, re-split into
    targets and their 1/4-size masks.
    """
    s = COARSE_SCALE
    small_gl, small_gr = view.small_gray
    hs, ws = small_gl.shape[:2]
    seg = pipeline.config.segmentation
    with timer.stage("match"):
        d = coarse_disparity(small_gl, small_gr, pipeline.matcher, s,
                             margin_px=math.ceil(DEFAULT_MARGIN_PX / s))
    with timer.stage("segment"):
        full = np.any(found.masks, axis=0)
        refined = full.copy()
        # refine_mask needs the mask s times the coarse size; rows and columns past the last
        # whole coarse pixel keep the mask as it was.
        res = refine_mask(full[: hs * s, : ws * s], d)
        refined[: hs * s, : ws * s] = res.mask
        new = _split(refined, seg.min_area_px)
        if seg.largest_only:
            new = new[:1]
        small = [_small_mask(t.mask, (ws, hs)) for t in new]
    return Targets(new, small, target_at=found.target_at, geometric_check=res.record.to_dict())
