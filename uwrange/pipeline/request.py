"""What one measurement is asked to do, as frozen values built and checked once.

:class:`TargetSource` says where the targets come from; :class:`MeasureRequest` bundles it
with the image variant, the selected point and the full-frame choices. The CLI, the config
file, sequences and their workers all build one request and hand it down unchanged, so a
combination is refused in exactly one place (:meth:`MeasureRequest.__post_init__`).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from pathlib import Path

from uwrange.errors import InputError
from uwrange.pipeline.variants import VARIANTS

__all__ = ["SourceKind", "TargetSource", "MeasureRequest"]


class SourceKind(str, enum.Enum):
    """Where the targets come from (the value is the CLI's word for it).

    A ``str`` enum, so ``kind == "model"`` and JSON output read as before.
    """

    #: Segment the rectified left image with the ONNX model.
    MODEL = "model"
    #: A mask image in the raw left frame (``--mask``).
    MASK = "mask"
    #: A box ``(x, y, w, h)`` in raw left pixels (``--roi``).
    BOX = "roi"
    #: The object under one raw left pixel (``--target-at``): the model's blob there, else
    #: the region of continuous coarse disparity around it.
    TARGET_AT = "target-at"
    #: No target (``--point`` only).
    NONE = "none"

    def __str__(self) -> str:
        return self.value


@dataclass(frozen=True)
class TargetSource:
    """Where the targets come from.

    Parameters
    ----------
    kind : SourceKind or str
        See :class:`SourceKind`; a string is converted (``"model"``, ``"mask"``, ``"roi"``,
        ``"target-at"``, ``"none"``).
    mask_path : Path, optional
        The mask image of ``kind="mask"`` (raw left frame, non-zero = target).
    box_xywh : tuple of int, optional
        The box of ``kind="roi"``, raw left pixels.
    check_by_geometry : bool
        Check a ``mask``, ``roi`` or ``target-at`` target by the coarse disparity too
        (``--refine-mask``); the model's masks follow ``segmentation.refine_mask``.
    seed_uv : tuple of float, optional
        The raw left pixel of ``kind="target-at"``.

    Raises
    ------
    InputError
        An unknown kind, or a kind without the value it needs.
    """

    kind: SourceKind = SourceKind.MODEL
    mask_path: Path | None = None
    box_xywh: tuple[int, int, int, int] | None = None
    check_by_geometry: bool = False
    seed_uv: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "kind", SourceKind(self.kind))
        except ValueError:
            raise InputError(f"expected a target source in "
                             f"{'|'.join(k.value for k in SourceKind)}, got {self.kind!r}") from None
        if self.kind is SourceKind.TARGET_AT and (
                self.seed_uv is None or len(self.seed_uv) != 2
                or not all(math.isfinite(x) for x in self.seed_uv)):
            raise InputError(f"expected a finite pixel (u, v) for target source 'target-at', got "
                             f"{self.seed_uv!r}")
        if self.kind is SourceKind.MASK and self.mask_path is None:
            raise InputError("expected a mask path for target source 'mask'")
        if self.kind is SourceKind.BOX and self.box_xywh is None:
            raise InputError("expected a box (x, y, w, h) for target source 'roi'")

    @property
    def uses_model(self) -> bool:
        """Does finding the targets need the segmenter (the model, or ``--target-at``)?"""
        return self.kind in (SourceKind.MODEL, SourceKind.TARGET_AT)


@dataclass(frozen=True, kw_only=True)
class MeasureRequest:
    """One measurement's choices, checked together once.

    Parameters
    ----------
    source : TargetSource
        Where the targets come from.
    variant : str
        The paper's image variant matched (:data:`uwrange.pipeline.variants.VARIANTS`);
        variants other than ``original`` mask both images with the model's segmentation.
    point_uv : tuple of float, optional
        A raw left pixel to range on its own (the paper's "selected point").
    full_frame : bool
        Match the whole frame instead of the targets' windows (the paper's "original" timing).
    compare_full : bool
        Also match the full frame with the plain glue's matcher and range the same masks
        (``--compare-full``: the speed-up and the agreement in the report).

    Raises
    ------
    InputError
        An unknown variant, a variant without the model, or a point that is not two finite
        numbers.
    """

    source: TargetSource = TargetSource()
    variant: str = "original"
    point_uv: tuple[float, float] | None = None
    full_frame: bool = False
    compare_full: bool = False

    def __post_init__(self) -> None:
        if self.variant not in VARIANTS:
            raise InputError(f"expected a variant in {VARIANTS}, got {self.variant!r}")
        if self.variant != "original" and self.source.kind is not SourceKind.MODEL:
            raise InputError(f"expected --variant original with --{self.source.kind}: the other "
                             "variants mask both images, which needs the segmentation model")
        if self.point_uv is not None:
            if len(self.point_uv) != 2 or not all(math.isfinite(float(x)) for x in self.point_uv):
                raise InputError(f"expected --point u,v as two finite numbers, got {self.point_uv!r}")
            object.__setattr__(self, "point_uv", tuple(float(x) for x in self.point_uv))

    @property
    def uses_model(self) -> bool:
        """Does this request need the segmenter (its source, or a masked variant)?"""
        return self.source.uses_model or self.variant != "original"

    @property
    def right_in_colour(self) -> bool:
        """Must the right image be read in colour? Only a masked variant segments it; the
        matcher reads grey."""
        return self.variant != "original"
