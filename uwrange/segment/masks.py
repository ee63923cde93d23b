"""Target masks: segmentation results, blob clean-up and splitting into targets (no onnxruntime here).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ['SegmentTiming', 'Segmentation', 'TargetMask', 'TargetScores', 'Target', 'clean_mask', 'split_targets', 'drop_weak_blobs']


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SegmentTiming:
    """Wall time of the three segmentation stages, milliseconds."""

    pre_ms: float
    infer_ms: float
    post_ms: float

    @property
    def total_ms(self) -> float:
        """Sum of the three stages."""
        return self.pre_ms + self.infer_ms + self.post_ms

    def as_dict(self) -> dict[str, float]:
        """``{"pre": ..., "infer": ..., "post": ..., "total": ...}`` in milliseconds."""
        return {"pre": self.pre_ms, "infer": self.infer_ms, "post": self.post_ms, "total": self.total_ms}


@dataclass(frozen=True)
class Segmentation:
    """A label map ``(H, W)`` int32 at image size, and how long it took."""

    labels: np.ndarray
    timing: SegmentTiming


@dataclass(frozen=True)
class TargetMask:
    """A boolean target mask ``(H, W)`` at image size, the label values it covers, timing."""

    mask: np.ndarray
    class_ids: tuple[int, ...]
    timing: SegmentTiming


@dataclass(frozen=True)
class TargetScores:
    """A target mask and the target probability of every pixel, both ``(H, W)`` at image size.

    Attributes
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool, the same mask :meth:`Segmenter.target_mask` returns.
    probability : numpy.ndarray
        ``(H, W)`` float32 in [0, 1]: the softmax probability of the target classes.
    class_ids : tuple of int
        The label values of the target classes.
    timing : SegmentTiming
    """

    mask: np.ndarray
    probability: np.ndarray
    class_ids: tuple[int, ...]
    timing: SegmentTiming


@dataclass(frozen=True)
class Target:
    """One connected target region.

    Attributes
    ----------
    id : int
        1-based index, targets ordered by decreasing area.
    mask : numpy.ndarray
        ``(H, W)`` bool, this component only.
    bbox : tuple of int
        ``(x, y, w, h)`` in pixels of the image the mask belongs to.
    area_px : int
        Number of pixels in the component.
    """

    id: int
    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    area_px: int


# --------------------------------------------------------------------------- mask tools


def _check_mask(mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.size == 0:
        raise InputError(f"expected a 2-D (H, W) mask, got shape {mask.shape}")
    return mask.astype(bool, copy=False)


def _check_mask_and_area(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    mask = _check_mask(mask)
    if min_area_px < 0:
        raise InputError(f"expected min_area_px >= 0, got {min_area_px}")
    return mask


def _components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """8-connected components of a bool mask (label 0 = background)."""
    return cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)[:3]


def clean_mask(mask: np.ndarray, *, min_area_px: int = 0, largest_only: bool = False) -> np.ndarray:
    """Remove small blobs from a mask and optionally keep only its largest component.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` mask (non-zero = target).
    min_area_px : int, optional
        Components (8-connected) with fewer pixels are removed.
    largest_only : bool, optional
        Keep only the largest remaining component.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.

    Raises
    ------
    InputError
        The mask is not 2-D or ``min_area_px`` is negative.
    """
    mask = _check_mask_and_area(mask, min_area_px)
    if min_area_px <= 1 and not largest_only:
        return mask.copy()
    count, labels, stats = _components(mask)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = areas >= min_area_px
    if largest_only and keep.any():
        best = int(np.argmax(np.where(keep, areas, -1)))
        keep = np.zeros_like(keep)
        keep[best] = True
    lut = np.concatenate([[False], keep])
    return lut[labels]


def split_targets(mask: np.ndarray, *, min_area_px: int = 1) -> list[Target]:
    """Split a mask into connected targets (8-connectivity), largest first.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` mask (non-zero = target).
    min_area_px : int, optional
        Components with fewer pixels are dropped.

    Returns
    -------
    list of Target
        Ordered by decreasing ``area_px`` (ties: left-most bounding box first), ids 1..n.

    Raises
    ------
    InputError
        The mask is not 2-D or ``min_area_px`` is negative.
    """
    mask = _check_mask_and_area(mask, min_area_px)
    count, labels, stats = _components(mask)
    order = sorted(
        (i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= min_area_px),
        key=lambda i: (-int(stats[i, cv2.CC_STAT_AREA]), int(stats[i, cv2.CC_STAT_LEFT])),
    )
    targets = []
    for rank, i in enumerate(order, start=1):
        x, y, w, h, area = (int(v) for v in stats[i, :5])
        targets.append(Target(id=rank, mask=labels == i, bbox=(x, y, w, h), area_px=area))
    return targets


def drop_weak_blobs(mask: np.ndarray, margin: np.ndarray, min_mean_margin: float) -> np.ndarray:
    """Keep the 8-connected blobs of ``mask`` whose mean ``margin`` is at least ``min_mean_margin``.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool.
    margin : numpy.ndarray
        ``(H, W)`` float score margin (target minus best other logit).
    min_mean_margin : float
        Threshold on each blob's mean margin; ``0`` returns ``mask`` unchanged.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.
    """
    if min_mean_margin <= 0:
        return mask
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    sums = np.bincount(labels.ravel(), weights=margin.ravel(), minlength=n)
    counts = np.bincount(labels.ravel(), minlength=n)
    keep = sums / np.maximum(counts, 1) >= min_mean_margin
    keep[0] = False  # label 0 is the background
    return keep[labels]


def _resize_nearest(labels: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a small integer map to ``size_wh`` = (width, height)."""
    if labels.shape[::-1] == tuple(size_wh):
        return labels
    if labels.dtype == np.int32 and labels.max(initial=0) < 256 and labels.min(initial=0) >= 0:
        return cv2.resize(labels.astype(np.uint8), size_wh, interpolation=cv2.INTER_NEAREST).astype(np.int32)
    return cv2.resize(labels, size_wh, interpolation=cv2.INTER_NEAREST)
