"""What measuring one pair produced, as one frozen value (rectified left frame)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from uwrange.calib.rectification import RectifiedGeometry
from uwrange.stereo.epipolar import VerticalResidual
from uwrange.stereo.matching import MatcherConfig
from uwrange.stereo.ranging import PointMeasurement, TargetMeasurement, depth_from_disparity
from uwrange.stereo.roi import Window, area_fraction

__all__ = ["PairResult", "COMPUTE_STAGES"]

#: The stages that compare between windowed and full-frame runs (loading and writing are the
#: same work either way).
COMPUTE_STAGES = ("rectify", "segment", "match", "range")


@dataclass(frozen=True, kw_only=True, eq=False)
class PairResult:
    """Everything one measurement produced (rectified left frame).

    Attributes
    ----------
    targets : list of TargetMeasurement
        One per target, in the order of ``target_masks``.
    target_masks : list of ndarray
        Each target's pixels (H, W) bool.
    disparity_px : ndarray
        (H, W) float32, NaN where not matched or invalid.
    windows, window_ranges : tuple
        The crop windows matched and their ``(min_disparity, num_disparities)``.
    timing_ms : dict
        Per-stage milliseconds (:class:`uwrange.timing.StageTimer`).
    left_image : ndarray or callable
        The rectified left image, or a function that makes it (the windowed path rectifies
        the whole image only when asked: :attr:`rectified_left`).
    target_union : ndarray
        (H, W) bool, all targets together.
    matcher : MatcherConfig
        The matcher settings used.
    geometry : RectifiedGeometry
    point : PointMeasurement or None
        The selected point (``--point``).
    warnings : tuple of str
    full_frame, full_frame_checked : PairResult or None
        With ``--compare-full``: the plain glue (one full-frame SGBM) and the same with the
        mirrored left-right pass.
    geometric_check : dict or None
        What the geometric mask check did (:meth:`uwrange.pipeline.refine.RefineRecord.to_dict`);
        None when it did not run.
    vertical_residual : VerticalResidual or None
        Vertical offset of the rectified pair (:func:`uwrange.stereo.epipolar.vertical_residual`).
    ambiguous_fractions : tuple of float
        Per target, the share of sampled pixels with a second cost minimum as deep as the
        first (:func:`uwrange.stereo.ambiguity.ambiguous_fraction`); empty where not measured.
    target_at : dict or None
        With ``--target-at``: the seed and the route taken.
    half_resolution_groups : int
        Window groups matched on the halved pair (:mod:`uwrange.stereo.window_groups`).
    averaged_rows_groups : int
        Window groups matched with their rows averaged (the same module).
    target_lengths : tuple of TargetLength or None
        Per target, its length along its major axis and its width across it at the middle
        (:func:`uwrange.stereo.target_length.target_length`; ends in the physical left camera
        frame and in rectified pixels); None where too few pixels have a depth.
    confidences : tuple of float
        Per target of the model, its mean target probability; empty for a user's targets.
    object_evidence : tuple of dict
        Per target of the model, what the object test found
        (:meth:`uwrange.stereo.objectness.ObjectEvidence.to_dict`); empty when it did not run.
    """

    targets: list[TargetMeasurement]
    target_masks: list[np.ndarray]
    disparity_px: np.ndarray
    windows: tuple[Window, ...]
    timing_ms: dict[str, float]
    left_image: np.ndarray | Callable[[], np.ndarray]
    target_union: np.ndarray
    matcher: MatcherConfig
    geometry: RectifiedGeometry
    window_ranges: tuple = ()
    point: PointMeasurement | None = None
    warnings: tuple[str, ...] = field(default_factory=tuple)
    full_frame: PairResult | None = None
    full_frame_checked: PairResult | None = None
    geometric_check: dict | None = None
    vertical_residual: VerticalResidual | None = None
    ambiguous_fractions: tuple[float, ...] = ()
    target_at: dict | None = None
    half_resolution_groups: int = 0
    averaged_rows_groups: int = 0
    object_evidence: tuple[dict, ...] = ()
    confidences: tuple[float, ...] = ()
    target_lengths: tuple = ()

    @cached_property
    def rectified_left(self) -> np.ndarray:
        """The rectified left image (H, W[, 3]); the windowed path rectifies it only when asked."""
        return self.left_image() if callable(self.left_image) else self.left_image

    @property
    def compute_ms(self) -> float:
        """Per-pair compute time: :data:`COMPUTE_STAGES` (loading and writing left out)."""
        return sum(v for k, v in self.timing_ms.items() if k in COMPUTE_STAGES)

    @property
    def matched_area_fraction(self) -> float:
        """Fraction of the image area that was matched (0 when nothing was)."""
        h, w = self.disparity_px.shape[:2]
        return area_fraction(self.windows, (w, h)) if self.windows else 0.0

    @property
    def depth_m(self) -> np.ndarray:
        """Depth Z (H, W) float32 on the rectified pixel grid, NaN invalid.

        Z is measured from the physical camera centre along the *rectified* optical axis (the
        grid's own frame); target statistics use the physical camera's axis instead
        (:mod:`uwrange.stereo.ranging`), which differs by up to 0.6 % at the image corners.
        """
        g = self.geometry
        return depth_from_disparity(self.disparity_px, focal_px=g.focal_px, baseline_m=g.baseline_m,
                                    doffs_px=g.doffs_px, centre_shift_m=g.centre_shift_m
                                    ).astype(np.float32)
