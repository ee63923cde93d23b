"""``measure``: one skeleton that every measurement runs through.

rectify the coarse pair -> acquire the targets (:mod:`uwrange.pipeline.acquire`) -> check them
by geometry (when asked) -> plan the windows -> rectify the windows -> match -> sub-pixel
re-fit -> range -> finish (reliability flags, warnings). The full-frame and the windowed
measurements differ only in their :class:`WindowPlan`: the whole frame, one window per target
from the coarse pass (the default), or one window per target over the working range, merged
where they overlap.

Use :class:`Pipeline` from Python to measure many pairs with one calibration and one model
(set-up once); :func:`measure` is the one-shot convenience the CLI calls.
"""

from __future__ import annotations

import enum
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from uwrange.calib.file import read_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import (
    Rectification,
    RectifiedGeometry,
    build_rectification,
    check_valid_area,
    rectify_points,
)
from uwrange.calib.remap import rectify_reduced, rectify_region, reduced_maps
from uwrange.calib.uncertainty import error_model_for
from uwrange.errors import ImageError, InputError, ModelError, NoTargetError
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.acquire import (
    COARSE_SCALE,
    CoarseView,
    Targets,
    reduce_image,
    acquire_targets,
    check_by_geometry,
)
from uwrange.pipeline.carry import EDGE_SHARE, CarriedTarget, FrameCarry, edge_share
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.pair_result import COMPUTE_STAGES, PairResult
from uwrange.pipeline.reliability import (
    flag_ambiguous,
    flag_not_objects,
    flag_unsure,
    object_evidence_of,
)
from uwrange.pipeline.request import MeasureRequest, SourceKind, TargetSource
from uwrange.pipeline.variants import VARIANTS, apply_variant
from uwrange.stereo.ambiguity import ambiguous_fraction
from uwrange.stereo.epipolar import VerticalResidual, check_rectification, vertical_residual
from uwrange.stereo.matching import (
    DISPARITY_STEP_PX,
    SUBPIXEL_FLOOR_PX,
    MatcherConfig,
    StereoMatch,
    coarse_config,
    disparity_search_range,
    estimate_disparity_noise_from_roughness_px,
    estimate_disparity_noise_px,
    estimate_disparity_range_reduced,
    match_stereo,
    range_covering,
    range_of_coarse_values,
)
from uwrange.stereo.target_length import TargetLength, length_of_points
from uwrange.stereo.ranging import (
    PointMeasurement,
    TargetMeasurement,
    measure_target,
    points_of_pixels,
    range_point,
)
from uwrange.stereo.roi import Window, crop_window, merge_windows
from uwrange.stereo.subpixel import refine_target
from uwrange.stereo.triangulate import RaytraceTriangulator
from uwrange.stereo.window_groups import (
    HALF_RES_MIN_DISPARITY_PX,
    ROW_GROUP_DISPARITY_PX,
    match_window_groups,
)
from uwrange.timing import StageTimer

if TYPE_CHECKING:  # onnxruntime is imported only when a model is used (not for --roi/--mask)
    from uwrange.segment.onnx import Segmenter

__all__ = ["Pipeline", "WindowPlan", "MeasureRequest", "TargetSource", "SourceKind", "RoiSource",
           "PairResult", "COMPUTE_STAGES", "COARSE_SCALE", "apply_variant", "VARIANTS", "measure"]

#: The former name of :class:`TargetSource` (kept for scripts written against version 0.2).
RoiSource = TargetSource

#: Room the coarse pass leaves on each side of a target's coarse disparities (2nd-98th
#: percentile), full-resolution px: two coarse pixels, what a coarse disparity is good to. A
#: target whose matched disparities then sit at an end of its range is matched again with the
#: range widened by :data:`RANGE_WIDEN_PX` (docs/matching.md, "Constants").
COARSE_RANGE_MARGIN_PX = 2 * COARSE_SCALE

#: How far a target's range is widened on each side where its disparities sat at an end, px.
RANGE_WIDEN_PX = 16

#: Fewest valid disparities of a target for its share at the range's ends to be judged.
MIN_EDGE_VALUES = 20

#: Most pixels of a target that its automatic length is computed from (a larger target is
#: sampled on a coarser grid: docs/matching.md, "Constants").
TARGET_LENGTH_SAMPLES = 20_000


class WindowPlan(str, enum.Enum):
    """What is matched at full resolution: the one difference between the measuring routes."""

    #: One shifted crop per target, its range from the coarse 1/4-size pass (the default).
    PER_TARGET = "per-target"
    #: One crop per target over the whole working range, overlapping ones merged
    #: (``matcher.adaptive_range: false``).
    MERGED = "merged"
    #: The whole frame (``--full-frame``: the paper's "original" timing).
    FULL_FRAME = "full-frame"


_SIDE: tuple[int, ThreadPoolExecutor] | None = None


def side_thread() -> ThreadPoolExecutor:
    """The one worker thread beside the measuring thread, for stages that need nothing else.

    :meth:`Pipeline.measure_pair` checks the rectification there while it segments and
    matches, and measures the targets' lengths there while it ranges them: on 2 cores the
    pair's numpy stages leave one core idle (measured, the same results: docs/benchmarks.md,
    "The side thread"). One thread per process (a forked child makes its own: threads do not
    survive a fork), shared by every pipeline in it.
    """
    global _SIDE
    if _SIDE is None or _SIDE[0] != os.getpid():
        _SIDE = (os.getpid(), ThreadPoolExecutor(max_workers=1, thread_name_prefix="uwrange-side"))
    return _SIDE[1]


class Pipeline:
    """A calibrated rig, a segmenter and matcher settings, ready to measure pairs.

    Parameters
    ----------
    calibration : StereoCalibration or path
        The calibration (``measure`` needs nothing else about the rig).
    config : RunConfig
        Working range, matcher and segmentation options, model and classes.
    segmenter : Segmenter, optional
        Pre-built segmenter (for model-based ROI); built lazily from ``config.model`` (or the
        bundled model) when first needed.

    Raises
    ------
    CalibrationError
        Rectification loses most of the image (bad calibration or wrong alpha).
    """

    def __init__(self, calibration: StereoCalibration | str | Path, config: RunConfig, *,
                 segmenter: Segmenter | None = None) -> None:
        t0 = time.perf_counter()
        self.calibration_path = None if isinstance(calibration, StereoCalibration) else Path(calibration)
        self.calibration = (calibration if isinstance(calibration, StereoCalibration)
                            else read_calibration(calibration))
        self.config = config
        self.rectification: Rectification = build_rectification(self.calibration)
        self.valid_area = (1.0, 1.0)
        if not self.calibration.prerectified:
            self.valid_area = check_valid_area(self.rectification)
        # Targets are reported in the physical left camera frame (x_cam = R1^T x_rect, carried
        # by the geometry): the rectification rotation moves Z by up to 0.6 % at the image
        # corners (ranging.py).
        self.geometry: RectifiedGeometry = self.rectification.geometry
        g = self.geometry
        lo, n = disparity_search_range(g.focal_px, g.baseline_m, config.min_distance_m,
                                       config.max_distance_m, doffs_px=g.doffs_px,
                                       centre_shift_m=g.centre_shift_m)
        lo, n, self.setup_warnings = _clamp_to_image(lo, n, self.calibration.image_size[0], config)
        #: Exact ray triangulation of the targets when the calibration has its ports
        #: (``raytrace``, or ``radial`` with a port), unless the run config says no.
        self.triangulator = RaytraceTriangulator(self.calibration) \
            if config.raytrace and self.calibration.has_ports else None
        #: Re-fit the targets' disparities (``matcher.subpixel``; auto: with the ports).
        self.subpixel = config.matcher.subpixel if config.matcher.subpixel is not None \
            else self.triangulator is not None
        #: The calibration's systematic depth errors, for an honest 95 % interval.
        self.error_model = error_model_for(self.calibration, subpixel=self.subpixel)
        m = config.matcher
        self.matcher = MatcherConfig(mode=m.mode, block_size=m.block_size, min_disparity=lo,
                                     num_disparities=n, lr_check=m.lr_check)
        self._segmenter = segmenter
        self.model_path: Path | None = None if segmenter is None else segmenter.model_path
        # The ROI path's reduced rectification (segmenter input and coarse pass).
        r = self.rectification
        #: Window groups whose ranges start at this disparity (px) or more are matched at half
        #: resolution when the sub-pixel re-fit follows (None: never; docs/matching.md).
        self.half_resolution_from_px: int | None = HALF_RES_MIN_DISPARITY_PX
        #: Window groups not matched at half resolution average one row more into each matched
        #: row for every this many pixels their ranges start at (None: every row matched).
        self.row_group_px: int | None = ROW_GROUP_DISPARITY_PX
        self._maps_half = (reduced_maps(r.map_left, r.image_size, 2),
                           reduced_maps(r.map_right, r.image_size, 2))
        self._setup_ms = 1000 * (time.perf_counter() - t0)

    # ------------------------------------------------------------------ set-up helpers
    @staticmethod
    def load_segmenter(config: RunConfig) -> Segmenter:
        """The segmenter of ``config.model``, else the bundled model.

        Raises
        ------
        ModelError
            The model file does not exist (or is not a valid ONNX model with a card).
        """
        # Imported here, not at the top: runs with a mask or a box never load onnxruntime.
        from uwrange.models import DEFAULT_MODEL_PATH
        from uwrange.segment.onnx import Segmenter

        path = Path(config.model or DEFAULT_MODEL_PATH)
        if not path.is_file():
            raise ModelError(
                f"expected a segmentation model, {path} does not exist: pass --model FILE.onnx "
                "(with its card), or choose the target with --mask PNG or --roi x,y,w,h")
        return Segmenter(path, config.card)

    @property
    def segmenter(self) -> Segmenter:
        """The ONNX segmenter (built on first use)."""
        if self._segmenter is None:
            t0 = time.perf_counter()
            self._segmenter = self.load_segmenter(self.config)
            self.model_path = self._segmenter.model_path
            self._setup_ms += 1000 * (time.perf_counter() - t0)
        return self._segmenter

    @property
    def setup_ms(self) -> float:
        """One-time set-up so far: calibration, rectification maps and (once built) the model."""
        return self._setup_ms

    def target_classes(self) -> tuple[str, ...]:
        if self.config.target_classes:
            return self.config.target_classes
        from uwrange.models import DEFAULT_TARGET_CLASS

        return (DEFAULT_TARGET_CLASS,)

    # ------------------------------------------------------------------ the skeleton
    def window_plan(self, request: MeasureRequest) -> WindowPlan:
        """The window plan of ``request`` with this pipeline's configuration."""
        if request.full_frame:
            return WindowPlan.FULL_FRAME
        if not self.config.matcher.adaptive_range:
            return WindowPlan.MERGED
        return WindowPlan.PER_TARGET

    def measure_pair(self, left: np.ndarray, right: np.ndarray,
                     request: MeasureRequest = MeasureRequest(), *,
                     timer: StageTimer | None = None,
                     carry: FrameCarry | None = None) -> PairResult:
        """Measure the targets of one raw stereo pair (BGR or grey, calibrated size).

        Parameters
        ----------
        left, right : ndarray
            Raw images (H, W, 3) BGR or (H, W); the right one may be grey beside a colour left
            one (the variants other than ``original`` segment it: colour there).
        request : MeasureRequest
            Where the targets come from, the variant, the selected point, the full frame.
        timer : StageTimer, optional
            To continue timing (the CLI times loading too).
        carry : FrameCarry, optional
            A stream's carry-over (:mod:`uwrange.pipeline.carry`): what the last frame found
            is reused where it still holds, and this frame's findings are kept in it. Used on
            the per-target plan with the original images and no selected point; ignored
            otherwise.

        Returns
        -------
        PairResult

        Raises
        ------
        ImageError, InputError, ModelError, NoTargetError
            Bad images, options or model; nothing under ``--target-at``.

        Notes
        -----
        Every plan runs the same stages. Only the full-frame and merged plans and the
        variants (the paper's reference routes, which segment and mask the full-resolution
        rectified image) rectify the whole pair at full resolution; the per-target plan
        rectifies a 1/4-size pair and then only the windows (identical pixels inside them,
        :func:`uwrange.calib.remap.rectify_region`).
        """
        timer = timer or StageTimer()
        self._check_pair(left, right)
        plan = self.window_plan(request)
        if carry is not None and not self._carries(plan, request):
            carry = None
        ready = carry is not None and carry.ready
        view = self._rectify_coarse(left, right, plan, request.variant, timer)
        # Does the calibration still fit the rig? Checked on the side thread meanwhile: it
        # needs only the coarse pair, and the stages until matching leave a core idle.
        residual_job = None if ready else side_thread().submit(self._vertical_residual,
                                                               *view.small_gray)
        found = acquire_targets(self, request.source, view, timer)
        if found.targets and self._checks_by_geometry(request.source):
            found = check_by_geometry(self, found, view, timer)
        small_size = view.small_gray[0].shape[::-1]
        carried = carry.matches(found.small(small_size)) if ready else [None] * len(found.targets)
        coarse_map = None
        if carried and all(c is not None and c.evidence is not None for c in carried):
            evidence = [c.evidence for c in carried]
        else:
            evidence, coarse_map = object_evidence_of(self, request.source, found, view, timer)
        matched = self._matched_pair(view, request.variant, found, timer)
        point_rect = self.point_rectified(request.point_uv)
        windows, ranges, fractions = self._plan_windows(plan, matched, found, point_rect, timer,
                                                        carried=carried,
                                                        coarse_map=coarse_map if matched is view
                                                        else None)
        matcher = self._matcher_for(plan)
        gray_l, gray_r = self._rectify_windows(left, right, matched, windows, ranges, timer)
        with timer.stage("match"):
            match, halved, averaged = self._match(plan, matcher, gray_l, gray_r, windows,
                                                   ranges)
        if plan is WindowPlan.PER_TARGET:
            match, gray_l, gray_r = self._widen_at_edges(
                match, matcher, found, windows, ranges, carried, (left, right), matched,
                (gray_l, gray_r), timer)
        with timer.stage("match"):
            if plan is not WindowPlan.PER_TARGET or windows:
                self._refit_subpixel(match, found.masks, gray_l, gray_r)
        with timer.stage("match"):
            residual = carry.residual if ready else residual_job.result()
        if ready and not carry.ranges_hold(match.disparity_px, found.masks, carried):
            carry.fallbacks += 1
            carry.forget()
            return self.measure_pair(left, right, request, timer=timer, carry=carry)
        if carry is not None:
            n = len(found.targets)
            carry.remember(residual=residual, small_masks=found.small(small_size),
                           disparities_px=[match.disparity_px[m] for m in found.masks],
                           fractions=fractions or [None] * n, evidence=evidence or [None] * n,
                           matcher=self.matcher, carried=ready)
        with timer.stage("range"):
            # The targets' lengths on the side thread while their depths are ranged here.
            lengths_job = side_thread().submit(
                lambda: [self._target_length(match, m) for m in found.masks])
            measured = self.range_targets(match, found.masks, [t.bbox for t in found.targets])
            point = None if point_rect is None else self._range_point(match, point_rect)
            lengths = lengths_job.result()
        measured = flag_ambiguous(measured, fractions)
        measured = flag_not_objects(measured, evidence)
        if view.full is None:  # the floor holds for the model run on the coarse pair (see config)
            measured = flag_unsure(measured, found.confidences,
                                   self.config.segmentation.min_confidence)
        measured, warnings = self._finish(residual, measured)
        union = found.union_mask(self.calibration.image_size[::-1])
        left_image = view.full[0] if view.full is not None else (
            lambda: rectify_region(left, self.rectification.map_left, slice(None), slice(None)))
        return PairResult(targets=measured, target_masks=found.masks,
                          disparity_px=match.disparity_px, windows=match.windows,
                          timing_ms=timer.timing_ms, left_image=left_image,
                          target_union=union,
                          matcher=matcher, geometry=self.geometry,
                          window_ranges=tuple(match.window_ranges), point=point,
                          warnings=tuple(warnings), geometric_check=found.geometric_check,
                          vertical_residual=residual, ambiguous_fractions=tuple(fractions),
                          target_at=found.target_at, half_resolution_groups=halved,
                          averaged_rows_groups=averaged,
                          object_evidence=tuple(e.to_dict() for e in evidence),
                          confidences=tuple(found.confidences or ()),
                          target_lengths=tuple(lengths))

    # ------------------------------------------------------------------ stages
    def _check_pair(self, left: np.ndarray, right: np.ndarray) -> None:
        # A grey right image beside a colour left one is fine: only the left is segmented.
        if left.shape[:2] != right.shape[:2]:
            raise ImageError(f"expected left and right images of the same size, got "
                             f"{left.shape[1]}x{left.shape[0]} and {right.shape[1]}x{right.shape[0]}")
        w, h = self.calibration.image_size
        if left.shape[:2] != (h, w):
            raise ImageError(f"expected images of {w}x{h} px (the calibrated size), got "
                             f"{left.shape[1]}x{left.shape[0]}: use the calibration of this camera "
                             "and resolution")

    def _rectify_coarse(self, left: np.ndarray, right: np.ndarray, plan: WindowPlan,
                        variant: str, timer: StageTimer) -> CoarseView:
        """Stage 1: the coarse pair, and the full-resolution pair where the route needs it."""
        s = COARSE_SCALE
        with timer.stage("rectify"):
            if plan is WindowPlan.PER_TARGET and variant == "original":
                small_l = rectify_reduced(left, self._maps_half[0], s)
                small_r = rectify_reduced(right, self._maps_half[1], s)
                return CoarseView((to_gray(small_l), to_gray(small_r)), small_left=small_l)
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
        gray = (to_gray(rect_l), to_gray(rect_r))
        with timer.stage("match"):
            small = (reduce_image(gray[0], s), reduce_image(gray[1], s))
        return CoarseView(small, full=(rect_l, rect_r), full_gray=gray)

    @staticmethod
    def _carries(plan: WindowPlan, request: MeasureRequest) -> bool:
        """May a stream's carry-over serve this request? The per-target plan on the original
        images, without a selected point or a seed pixel (each frame finds its own)."""
        return (plan is WindowPlan.PER_TARGET and request.variant == "original"
                and request.point_uv is None and request.source.kind is not SourceKind.TARGET_AT)

    def _checks_by_geometry(self, source: TargetSource) -> bool:
        """Is the geometric mask check asked? The model's masks: by the config; a user's mask,
        box or seed only when the request asks too (a user's mask stays as given by default)."""
        if source.kind is SourceKind.MODEL:
            return self.config.segmentation.refine_mask
        return source.kind is not SourceKind.NONE and source.check_by_geometry

    def _matched_pair(self, view: CoarseView, variant: str, found: Targets, timer: StageTimer
                      ) -> CoarseView:
        """What the matcher sees: the coarse view, with the full grey pair where there is one.

        A variant other than ``original`` masks each rectified image with its own
        segmentation (the right one segmented here), and the coarse pair is made again from
        the masked images.
        """
        if view.full is None:
            return view
        rect_l, rect_r = view.full
        if variant == "original":
            return CoarseView(view.small_gray, full=view.full_gray)
        seg = self.config.segmentation
        with timer.stage("segment"):
            right_mask = self.segmenter.target_mask(rect_r, self.target_classes(),
                                                    min_area_px=seg.min_area_px).mask
            left_mask = found.union_mask(rect_l.shape[:2])
            gray_l = to_gray(apply_variant(rect_l, left_mask, variant))
            gray_r = to_gray(apply_variant(rect_r, right_mask, variant))
        small = (reduce_image(gray_l, COARSE_SCALE), reduce_image(gray_r, COARSE_SCALE))
        return CoarseView(small, full=(gray_l, gray_r))

    def _plan_windows(self, plan: WindowPlan, matched: CoarseView, found: Targets,
                      point_rect: tuple[float, float] | None, timer: StageTimer, *,
                      carried: list[CarriedTarget | None] | None = None,
                      coarse_map: np.ndarray | None = None
                      ) -> tuple[list[Window], list[tuple[int, int] | None], list[float]]:
        """Stage 3: the windows to match at full resolution, their ranges, and per target the
        share of ambiguous pixels (the per-target plan's coarse pass measures it; a target
        carried from the last frame of a stream keeps its range and share). With the object
        test's coarse match (``coarse_map``, the same matcher over the blobs' box) the ranges
        are read from it instead of a coarse match of each target's own."""
        if plan is WindowPlan.FULL_FRAME:
            return [], [], []
        size = self.calibration.image_size
        opts = self.config.matcher
        whole = (self.matcher.min_disparity, self.matcher.num_disparities)
        if plan is WindowPlan.MERGED:
            boxes = [t.bbox for t in found.targets]
            if point_rect is not None:
                boxes.append(self._point_box(point_rect))
            windows = merge_windows([crop_window(box, image_size_wh=size, min_disparity=whole[0],
                                                 num_disparities=whole[1],
                                                 margin_px=opts.margin_px, shifted=False)
                                     for box in boxes])
            return list(windows), [None] * len(windows), []
        s = COARSE_SCALE
        small_gl, small_gr = matched.small_gray
        small_masks = found.small((small_gl.shape[1], small_gl.shape[0]))
        boxes, fractions = [], []
        with timer.stage("match"):
            coarse = coarse_config(self.matcher, s)
            # OpenCV's own left-right check (disp12MaxDiff) only: the mirrored coarse pass
            # doubles the coarse cost for no change in range (docs/matching.md, "Constants").
            coarse_matcher = replace(self.matcher, lr_check=False)
            for t, m_small, c in zip(found.targets, small_masks,
                                     carried or [None] * len(found.targets)):
                if c is not None and c.ambiguous_fraction is not None:
                    fractions.append(c.ambiguous_fraction)
                    boxes.append((t.bbox, c.disparity_range))
                    continue
                fractions.append(ambiguous_fraction(small_gl, small_gr, m_small,
                                                    coarse.min_disparity, coarse.num_disparities))
                # A coarse disparity is good to about one coarse pixel (s px): two on each
                # side, and a range that still misses is widened after matching.
                if coarse_map is not None:
                    rng = range_of_coarse_values(coarse_map[m_small], coarse_matcher, scale=s,
                                                 margin_px=COARSE_RANGE_MARGIN_PX)
                else:
                    rng = estimate_disparity_range_reduced(
                        small_gl, small_gr, m_small, coarse_matcher, scale=s,
                        margin_px=COARSE_RANGE_MARGIN_PX, fallback_to_configured=False)
                boxes.append((t.bbox, rng or whole))  # missed by the coarse pass: whole range
            if point_rect is not None:
                boxes.append((self._point_box(point_rect), whole))
            windows = [self._shifted_window(box, rng) for box, rng in boxes]
        return windows, [rng for _, rng in boxes], fractions

    def _shifted_window(self, box: tuple[int, int, int, int], rng: tuple[int, int]) -> Window:
        """The per-target plan's shifted crop window of a box and its ``(first, count)``
        range."""
        return crop_window(box, image_size_wh=self.calibration.image_size,
                           min_disparity=rng[0], num_disparities=rng[1],
                           margin_px=self.config.matcher.margin_px, shifted=True)

    def _matcher_for(self, plan: WindowPlan) -> MatcherConfig:
        """The per-target plan relies on OpenCV's own left-right check (no mirrored pass: its
        noise comes from the disparities' roughness); the reference plans keep the config's."""
        return replace(self.matcher, lr_check=False) if plan is WindowPlan.PER_TARGET else self.matcher

    def _rectify_windows(self, left: np.ndarray, right: np.ndarray, matched: CoarseView,
                         windows: list[Window], ranges: list[tuple[int, int] | None],
                         timer: StageTimer) -> tuple[np.ndarray, np.ndarray]:
        """Stage 4: the grey pair at full resolution, remapped only where SGBM will read it
        (the full pair as it is where the route has one)."""
        if matched.full is not None:
            return matched.full
        rect = self.rectification
        w, h = rect.image_size
        if not windows:
            return np.zeros((h, w), np.uint8), np.zeros((h, w), np.uint8)
        y0, y1 = min(v.y0 for v in windows), max(v.y1 for v in windows)
        x0, x1 = min(v.x0 for v in windows), max(v.x1 for v in windows)
        # The right crop lies up to this far left (a negative range is matched unshifted, in
        # the window itself: stereo/roi.py).
        reach = max(0, max(d0 + n for d0, n in ranges))
        with timer.stage("rectify"):
            gray_l = rectify_region(to_gray(left), rect.map_left, slice(y0, y1), slice(x0, x1),
                                    out=np.zeros((h, w), np.uint8))
            gray_r = rectify_region(to_gray(right), rect.map_right, slice(y0, y1),
                                    slice(max(0, x0 - reach), x1), out=np.zeros((h, w), np.uint8))
        return gray_l, gray_r

    def _match(self, plan: WindowPlan, matcher: MatcherConfig, gray_l: np.ndarray,
               gray_r: np.ndarray, windows: list[Window], ranges: list
               ) -> tuple[StereoMatch, int, int]:
        """Stage 5: SGBM on the plan's windows (NaN = invalid); the window groups matched at
        half resolution (the per-target plan only, when the re-fit follows) and with their
        rows averaged (the per-target plan only)."""
        if plan is WindowPlan.FULL_FRAME:
            return match_stereo(gray_l, gray_r, matcher), 0, 0
        if not windows:
            return StereoMatch(np.full(gray_l.shape[:2], np.nan, np.float32), None, ()), 0, 0
        if plan is WindowPlan.MERGED:
            return (match_stereo(gray_l, gray_r, matcher, windows=windows, window_ranges=ranges),
                    0, 0)
        grouped = match_window_groups(
            gray_l, gray_r, matcher, windows, ranges,
            half_resolution_from_px=self.half_resolution_from_px if self.subpixel else None,
            row_group_px=self.row_group_px)
        return grouped.match, grouped.half_resolution_groups, grouped.averaged_rows_groups

    def _widen_at_edges(self, match: StereoMatch, matcher: MatcherConfig, found: Targets,
                        windows: list[Window], ranges: list[tuple[int, int]],
                        carried: list[CarriedTarget | None],
                        raw: tuple[np.ndarray, np.ndarray], matched: CoarseView,
                        gray: tuple[np.ndarray, np.ndarray], timer: StageTimer
                        ) -> tuple[StereoMatch, np.ndarray, np.ndarray]:
        """Stage 5b: each target whose disparities sit at an end of the range the coarse pass
        gave it (more than :data:`~uwrange.pipeline.carry.EDGE_SHARE` of them within
        :data:`~uwrange.pipeline.carry.EDGE_PX`) is matched again with the range widened by
        :data:`RANGE_WIDEN_PX` on each side, and takes those disparities. A carried range has
        its own check (the stream's fall-back). Returns the match and the grey pair, remapped
        further where the wider windows reach."""
        redo, wide = [], []
        for i, (t, c) in enumerate(zip(found.targets, carried)):
            if c is not None:
                continue
            x, y, w, h = t.bbox  # the target's box: a full-frame mask index scans every pixel
            box = (slice(y, y + h), slice(x, x + w))
            values = match.disparity_px[box][t.mask[box]]
            values = values[np.isfinite(values)]
            # A target with (almost) no disparity at all is no sign of a range too narrow.
            if values.size < MIN_EDGE_VALUES or edge_share(values, ranges[i]) <= EDGE_SHARE:
                continue
            d0, n = ranges[i]
            rng = range_covering(d0, d0 + n - 1, self.matcher, margin_px=RANGE_WIDEN_PX)
            if rng is not None and rng != ranges[i]:  # the working range's end: as is
                redo.append(i)
                wide.append(rng)
        if not redo:
            return match, *gray
        again_windows = [self._shifted_window(found.targets[i].bbox, r)
                         for i, r in zip(redo, wide)]
        gray = self._rectify_windows(*raw, matched, [*windows, *again_windows],
                                     [*ranges, *wide], timer)
        with timer.stage("match"):
            again, _, _ = self._match(WindowPlan.PER_TARGET, matcher, *gray, again_windows, wide)
        for i in redo:
            m = found.targets[i].mask
            match.disparity_px[m] = again.disparity_px[m]
        return (StereoMatch(match.disparity_px, match.lr_difference_px,
                            match.windows + again.windows,
                            match.window_ranges + again.window_ranges), *gray)

    def _refit_subpixel(self, match: StereoMatch, masks: list[np.ndarray], gray_l: np.ndarray,
                        gray_r: np.ndarray) -> None:
        """Stage 6: re-fit, in ``match.disparity_px``, the disparities that set each target's
        median (``matcher.subpixel``; :func:`uwrange.stereo.subpixel.refine_target`)."""
        if not self.subpixel:
            return
        for m in masks:
            refine_target(gray_l, gray_r, match.disparity_px, m)

    def _noise_px(self, match: StereoMatch, mask: np.ndarray | None,
                  bbox: tuple[int, int, int, int] | None = None) -> float:
        """The disparity noise: from the left-right disagreement where the match has a mirrored
        pass, else from the disparities' roughness at the block's lag (``bbox``: the mask's,
        when known)."""
        if match.lr_difference_px is not None:
            return estimate_disparity_noise_px(match.lr_difference_px, mask)
        return estimate_disparity_noise_from_roughness_px(match.disparity_px, mask,
                                                          lag_px=self.matcher.block_size,
                                                          bbox=bbox)

    def range_targets(self, match: StereoMatch, masks: list[np.ndarray],
                      boxes: list[tuple[int, int, int, int]] | None = None
                      ) -> list[TargetMeasurement]:
        """Stage 7: range each target mask, depth-gated to the working range (``boxes``: the
        masks' bounding boxes as ``cv2.boundingRect`` gives them, when known)."""
        gate = (self.config.min_distance_m, self.config.max_distance_m)
        # Without the re-fit the disparities come in SGBM's 1/16 px steps: the median of the
        # depths as intervals, not points (stereo/ranging.interval_median).
        step = None if self.subpixel else DISPARITY_STEP_PX
        return [measure_target(match.disparity_px, m, self.geometry, depth_gate_m=gate,
                               disparity_noise_px=self._noise_px(match, m, box),
                               error_model=self.error_model, triangulator=self.triangulator,
                               disparity_step_px=step, bbox=box)
                for m, box in zip(masks, boxes or [None] * len(masks))]

    def _target_length(self, match: StereoMatch, mask: np.ndarray) -> TargetLength | None:
        """A target's length along its major axis and its width across it at the middle
        (:func:`uwrange.stereo.target_length.length_of_points`), from its own 3D points; None
        when too few of its pixels have a depth.

        A large target is sampled on a grid of every ``s``-th pixel, ``s`` the smallest stride
        that leaves at most :data:`TARGET_LENGTH_SAMPLES` pixels (the extremes then move by
        under ``s`` pixels' footprint); the length is a lower bound when the target's box
        reaches the image border.
        """
        h, w = mask.shape
        x, y, bw, bh = cv2.boundingRect(mask.view(np.uint8))
        s = max(1, math.ceil(math.sqrt(int(np.count_nonzero(mask[y:y + bh, x:x + bw]))
                                       / TARGET_LENGTH_SAMPLES)))
        x0, y0 = x // s * s, y // s * s  # the grid of multiples of s
        rows, cols = np.nonzero(mask[y0:y + bh:s, x0:x + bw:s])
        iu, iv = x0 + s * cols, y0 + s * rows
        u, v = iu.astype(np.float64), iv.astype(np.float64)
        points = points_of_pixels(u, v, match.disparity_px[iv, iu].astype(np.float64),
                                  self.geometry)
        finite = np.all(np.isfinite(points), axis=1)
        touches = x == 0 or y == 0 or x + bw == w or y + bh == h
        try:
            return length_of_points(points[finite], u[finite], v[finite], lower_bound=touches)
        except NoTargetError:
            return None

    def _range_point(self, match: StereoMatch, point_rect: tuple[float, float]) -> PointMeasurement:
        """The selected point: its noise from the left-right disagreement of the whole match,
        else SGBM's sub-pixel floor (a single pixel has no roughness)."""
        noise = (estimate_disparity_noise_px(match.lr_difference_px, None)
                 if match.lr_difference_px is not None else SUBPIXEL_FLOOR_PX)
        return range_point(match.disparity_px, point_rect[0], point_rect[1], self.geometry,
                           disparity_noise_px=noise)

    def _finish(self, residual: VerticalResidual, measured: list[TargetMeasurement]
                ) -> tuple[list[TargetMeasurement], list[str]]:
        """Stage 8: the rectification check's flags, and every warning of the pair."""
        measured, warnings = check_rectification(residual, measured)
        if self.valid_area[0] < 0.8:
            warnings.append(f"rectification keeps only {100 * self.valid_area[0]:.0f} % of the "
                            "left image: check the calibration")
        warnings.extend(self.setup_warnings)
        return measured, warnings

    def _vertical_residual(self, gray_l: np.ndarray, gray_r: np.ndarray) -> VerticalResidual:
        """Do the rectified rows line up? Checked on the 1/4-size grey pair over the working
        range (:func:`uwrange.stereo.epipolar.vertical_residual`)."""
        s, m = COARSE_SCALE, self.matcher
        lo = math.floor(m.min_disparity / s)
        hi = max(math.ceil((m.min_disparity + m.num_disparities - 1) / s), lo + 6)
        return vertical_residual(gray_l, gray_r, scale=s, min_disparity=lo, max_disparity=hi)

    def _point_box(self, point_rect: tuple[float, float]) -> tuple[int, int, int, int]:
        """The 9x9 box ``(x, y, w, h)`` around a rectified point (clipped to the image)."""
        w, h = self.calibration.image_size
        u, v = int(round(point_rect[0])), int(round(point_rect[1]))
        x0, y0 = max(u - 4, 0), max(v - 4, 0)
        return (x0, y0, min(9, w - x0), min(9, h - y0))

    def point_rectified(self, point_uv: tuple[float, float] | None, option: str = "--point"
                        ) -> tuple[float, float] | None:
        """A raw left pixel in the rectified left frame (None when no point is asked).

        Raises
        ------
        InputError
            The pixel falls outside the rectified image.
        """
        if point_uv is None:
            return None
        point_rect = tuple(rectify_points(np.array([point_uv], float), self.calibration, "left")[0])
        w, h = self.calibration.image_size
        if not (0 <= point_rect[0] < w and 0 <= point_rect[1] < h):
            raise InputError(f"expected {option} inside the rectified image, got raw {point_uv} "
                             f"-> rectified ({point_rect[0]:.1f}, {point_rect[1]:.1f})")
        return point_rect

    def measure_full_frame(self, left: np.ndarray, right: np.ndarray,
                           masks: list[np.ndarray], *, checked: bool = False,
                           full_frame_plan: bool = False) -> PairResult:
        """The reference a user would write: rectify, match the full frame, range ``masks``.

        ``checked=False`` (the honest baseline, "the glue"): rectify both images, one
        full-frame SGBM over the same working range and block size with OpenCV's own
        left-right check, the median depth over each mask. ``checked=True``: the same with
        our mirrored right-to-left pass (two full-frame SGBMs) and its noise estimate.
        ``full_frame_plan=True``: what ``measure --full-frame`` matches (the configured
        matcher) with its sub-pixel re-fit where the calibration has one, on these masks: the
        accuracy rule's reference (:mod:`uwrange.bench.speed_accuracy`). No segmentation
        (the masks are given), so the timing is rectify + match + range.
        """
        self._check_pair(left, right)
        matcher = self.matcher if full_frame_plan else replace(self.matcher, lr_check=checked)
        timer = StageTimer()
        with timer.stage("rectify"):
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
            gray_l, gray_r = to_gray(rect_l), to_gray(rect_r)
        with timer.stage("match"):
            match = match_stereo(gray_l, gray_r, matcher)
            if full_frame_plan:
                self._refit_subpixel(match, masks, gray_l, gray_r)
        with timer.stage("range"):
            measured = self.range_targets(match, masks)
        union = np.any(masks, axis=0) if masks else np.zeros(gray_l.shape, bool)
        return PairResult(targets=measured, target_masks=list(masks),
                          disparity_px=match.disparity_px, windows=match.windows,
                          timing_ms=timer.timing_ms, left_image=rect_l, target_union=union,
                          matcher=matcher, geometry=self.geometry)


def _clamp_to_image(lo: int, n: int, width_px: int, config: RunConfig
                    ) -> tuple[int, int, list[str]]:
    """The disparity search range cut to what the image can hold, and the warning saying so.

    A disparity d is a shift of d px between the two images: SGBM allocates
    ``width x height x num_disparities`` costs (a ``--min-distance 0.0001`` asks for 800000
    disparities) and leaves the left ``min_disparity + num_disparities`` columns without a
    match, so a search wider than half the image would leave most of it unmeasurable. The
    search is cut to ``min_disparity + num_disparities <= width / 2`` (at least 16, a
    multiple of 16 as SGBM requires).
    """
    top = max(16, (width_px // 2 - max(lo, 0)) // 16 * 16)
    if n <= top:
        return lo, n, []
    return lo, top, [
        f"the working range {config.min_distance_m:g}-{config.max_distance_m:g} m needs "
        f"disparities {lo}..{lo + n - 1} px, more than half the {width_px} px wide image; "
        f"searching {lo}..{lo + top - 1} px only (targets nearer than that are not measured): "
        "set --min-distance to the nearest distance you need"]


def measure(left_path: str | Path, right_path: str | Path, pipeline: Pipeline,
            request: MeasureRequest = MeasureRequest()) -> PairResult:
    """Load a pair and measure it (times ``load`` too); optionally also full-frame for comparison.

    With ``request.compare_full`` the same pair is also matched on the full frame with the
    same matcher and range (its timing: rectify + match + range; no segmentation) and ranged
    with the same target masks: ``result.full_frame`` is the plain OpenCV glue (one SGBM, the
    honest baseline), ``result.full_frame_checked`` the same with the mirrored pass.
    """
    timer = StageTimer()
    with timer.stage("load"):
        left, right = read_image(left_path), read_image(right_path)
    result = pipeline.measure_pair(left, right, request, timer=timer)
    if request.compare_full:
        result = replace(result,
                         full_frame=pipeline.measure_full_frame(left, right, result.target_masks),
                         full_frame_checked=pipeline.measure_full_frame(
                             left, right, result.target_masks, checked=True))
    return result
