"""``measure``: the one place where the stages are composed.

load -> rectify (one remap per camera, maps computed once per calibration) -> segment the
rectified left image (ONNX) or take a user mask / box -> match with SGBM only inside one crop
window per target (:mod:`uwrange.stereo.roi`) -> range each target (:mod:`uwrange.stereo.ranging`).

Use :class:`Pipeline` from Python to measure many pairs with one calibration and one model
(set-up once); :func:`measure` is the one-shot convenience the CLI calls.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from uwrange.calib.file import read_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import (
    Rectification,
    build_rectification,
    check_valid_area,
    map_mask_to_rectified,
    rectify_points,
)
from uwrange.errors import ImageError, InputError, ModelError
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.segment.masks import Target, clean_mask, split_targets
from uwrange.stereo.matching import (
    MatcherConfig,
    StereoMatch,
    disparity_search_range,
    estimate_disparity_noise_px,
    estimate_disparity_range,
    match_stereo,
)
from uwrange.stereo.ranging import (
    PointMeasurement,
    RectifiedGeometry,
    TargetMeasurement,
    depth_from_disparity,
    measure_target,
    points_from_disparity,
    range_point,
)
from uwrange.stereo.roi import Window, area_fraction, crop_window, merge_windows
from uwrange.timing import StageTimer

if TYPE_CHECKING:  # onnxruntime is imported only when a model is used (not for --roi/--mask)
    from uwrange.segment.onnx import Segmenter

__all__ = ['Pipeline', 'RoiSource', 'PairResult', 'COMPUTE_STAGES', 'apply_variant', 'VARIANTS', 'measure']

#: The stages that compare between ROI and full-frame runs (loading and writing are the same
#: work either way).
COMPUTE_STAGES = ("rectify", "segment", "match", "range")

#: The paper's image variants (Sci. Rep. 2024, Tables 3-4).
VARIANTS = ("original", "target", "mixed", "generated")
_RED_BGR = np.array([30, 30, 220], dtype=np.float32)


@dataclass(frozen=True)
class RoiSource:
    """Where the targets come from.

    kind : 'model' (segment the rectified left image), 'mask' (a raw-left-frame mask image),
    'roi' (a box ``(x, y, w, h)`` in raw left pixels), or 'none' (no target: ``--point`` only).
    """

    kind: str = "model"
    mask_path: Path | None = None
    box_xywh: tuple[int, int, int, int] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("model", "mask", "roi", "none"):
            raise InputError(f"expected an ROI source model|mask|roi|none, got {self.kind!r}")
        if self.kind == "mask" and self.mask_path is None:
            raise InputError("expected a mask path for ROI source 'mask'")
        if self.kind == "roi" and self.box_xywh is None:
            raise InputError("expected a box (x, y, w, h) for ROI source 'roi'")


@dataclass
class PairResult:
    """Everything one measurement produced (rectified left frame)."""

    targets: list[TargetMeasurement]
    target_masks: list[np.ndarray]
    disparity_px: np.ndarray
    windows: tuple[Window, ...]
    timing_ms: dict[str, float]
    rectified_left: np.ndarray
    roi_mask: np.ndarray
    matcher: MatcherConfig
    geometry: RectifiedGeometry
    window_ranges: tuple = ()
    point: PointMeasurement | None = None
    warnings: list[str] = field(default_factory=list)
    full_frame: "PairResult | None" = None

    @property
    def compute_ms(self) -> float:
        """Per-pair compute time: :data:`COMPUTE_STAGES` (loading and writing left out)."""
        return sum(v for k, v in self.timing_ms.items() if k in COMPUTE_STAGES)

    @property
    def matched_area_fraction(self) -> float:
        """Fraction of the image area that was matched (0 when nothing was)."""
        h, w = self.disparity_px.shape[:2]
        return area_fraction(self.windows, (w, h)) if self.windows else 0.0

    def points_m(self) -> np.ndarray:
        """3D points (H, W, 3) in the physical left camera frame, metres (NaN invalid)."""
        return points_from_disparity(self.disparity_px, self.geometry)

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


def apply_variant(image: np.ndarray, mask: np.ndarray, variant: str) -> np.ndarray:
    """The paper's image variants of a BGR image and its target mask (H, W) bool.

    ``original`` unchanged; ``target`` (target map) background black, target texture kept;
    ``mixed`` target tinted 50 % red over the kept background; ``generated`` target filled
    with one red, background black (textureless: matching must fail there).

    Raises
    ------
    InputError
        Unknown variant.
    """
    if variant not in VARIANTS:
        raise InputError(f"expected a variant in {VARIANTS}, got {variant!r}")
    if variant == "original":
        return image
    out = image.astype(np.float32)
    m = mask.astype(bool)
    if variant == "target":
        out[~m] = 0
    elif variant == "mixed":
        out[m] = 0.5 * out[m] + 0.5 * _RED_BGR
    else:
        out[~m] = 0
        out[m] = _RED_BGR
    return np.clip(out, 0, 255).astype(np.uint8)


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
        r = self.rectification
        # Targets are reported in the physical left camera frame (x_cam = R1^T x_rect): the
        # rectification rotation moves Z by up to 0.6 % at the image corners (ranging.py).
        self.geometry = RectifiedGeometry(r.focal_px, r.principal_point_px[0], r.principal_point_px[1],
                                          abs(r.baseline_m), r.doffs_px, r.centre_shift_m,
                                          tuple(np.asarray(self.calibration.R1, np.float64).T.ravel()))
        lo, n = disparity_search_range(r.focal_px, abs(r.baseline_m), config.min_distance_m,
                                       config.max_distance_m, doffs_px=r.doffs_px,
                                       centre_shift_m=r.centre_shift_m)
        m = config.matcher
        self.matcher = MatcherConfig(mode=m.mode, block_size=m.block_size, min_disparity=lo,
                                     num_disparities=n, lr_check=m.lr_check)
        self._segmenter = segmenter
        self.model_path: Path | None = None if segmenter is None else segmenter.model_path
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

    # ------------------------------------------------------------------ stages
    def _check_pair(self, left: np.ndarray, right: np.ndarray) -> None:
        if left.shape != right.shape:
            raise ImageError(f"expected left and right images of the same size, got "
                             f"{left.shape[1]}x{left.shape[0]} and {right.shape[1]}x{right.shape[0]}")
        w, h = self.calibration.image_size
        if left.shape[:2] != (h, w):
            raise ImageError(f"expected images of {w}x{h} px (the calibrated size), got "
                             f"{left.shape[1]}x{left.shape[0]}: use the calibration of this camera "
                             "and resolution")

    def _roi_mask(self, source: RoiSource, rect_left: np.ndarray, timer: StageTimer) -> np.ndarray:
        """Target mask (H, W) bool in the rectified left frame."""
        w, h = self.calibration.image_size
        if source.kind == "model":
            with timer.stage("segment"):
                tm = self.segmenter.target_mask(rect_left, self.target_classes(),
                                                min_area_px=self.config.segmentation.min_area_px,
                                                largest_only=self.config.segmentation.largest_only)
            return tm.mask
        with timer.stage("segment"):
            if source.kind == "mask":
                raw = read_image(source.mask_path, mode="gray",
                                 what="a mask image (PNG, non-zero = target)")
                if raw.shape != (h, w):
                    raise ImageError(f"expected a mask of {w}x{h} px (raw left image size), got "
                                     f"{raw.shape[1]}x{raw.shape[0]}")
                mask = map_mask_to_rectified(raw > 0, self.rectification)
                return clean_mask(mask, min_area_px=self.config.segmentation.min_area_px,
                                  largest_only=self.config.segmentation.largest_only)
            if source.kind == "roi":
                x, y, bw, bh = source.box_xywh
                if bw <= 0 or bh <= 0 or x < 0 or y < 0 or x + bw > w or y + bh > h:
                    raise InputError(f"expected --roi x,y,w,h inside the {w}x{h} image, got "
                                     f"{x},{y},{bw},{bh}")
                raw = np.zeros((h, w), bool)
                raw[y:y + bh, x:x + bw] = True
                return map_mask_to_rectified(raw, self.rectification)
            return np.zeros((h, w), bool)

    def measure_pair(self, left: np.ndarray, right: np.ndarray, *, source: RoiSource = RoiSource(),
                     full_frame: bool = False, variant: str = "original",
                     point_uv: tuple[float, float] | None = None,
                     timer: StageTimer | None = None) -> PairResult:
        """Measure the targets of one raw stereo pair (BGR or grey, calibrated size).

        Parameters
        ----------
        left, right : ndarray
            Raw images (H, W, 3) BGR or (H, W).
        source : RoiSource
            Where targets come from.
        full_frame : bool
            Match the whole frame instead of the crop windows (the paper's "original" timing).
        variant : str
            One of :data:`VARIANTS`. Non-original variants mask both rectified images, each
            with its own segmentation, so they need ``source.kind == 'model'``.
        point_uv : tuple of float, optional
            A raw left pixel to range on its own (the paper's "selected point").
        timer : StageTimer, optional
            To continue timing (the CLI times loading too).

        Returns
        -------
        PairResult

        Raises
        ------
        ImageError, InputError, ModelError
            Bad images, options or model.
        """
        timer = timer or StageTimer()
        self._check_pair(left, right)
        if variant != "original" and source.kind != "model":
            raise InputError(f"expected --variant original with --{source.kind}: the other "
                             "variants mask both images, which needs the segmentation model")
        warnings: list[str] = []
        with timer.stage("rectify"):
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
        mask = self._roi_mask(source, rect_l, timer)
        targets: list[Target] = split_targets(mask, min_area_px=max(1, self.config.segmentation.min_area_px)) \
            if mask.any() else []
        gray_l, gray_r = to_gray(rect_l), to_gray(rect_r)
        if variant != "original":
            with timer.stage("segment"):
                right_mask = self.segmenter.target_mask(
                    rect_r, self.target_classes(),
                    min_area_px=self.config.segmentation.min_area_px).mask
                gray_l = to_gray(apply_variant(rect_l, mask, variant))
                gray_r = to_gray(apply_variant(rect_r, right_mask, variant))
        point_rect = None
        if point_uv is not None:
            point_rect = tuple(rectify_points(np.array([point_uv], float), self.calibration, "left")[0])
            w, h = self.calibration.image_size
            if not (0 <= point_rect[0] < w and 0 <= point_rect[1] < h):
                raise InputError(f"expected --point inside the rectified image, got raw {point_uv} "
                                 f"-> rectified ({point_rect[0]:.1f}, {point_rect[1]:.1f})")
        skipped: set[int] = set()
        with timer.stage("match"):
            if full_frame:
                match = match_stereo(gray_l, gray_r, self.matcher)
            else:
                windows, ranges, skipped = self._windows(gray_l, gray_r, targets, point_rect)
                if not windows:
                    match = StereoMatch(np.full(gray_l.shape, np.nan, np.float32), None, ())
                else:
                    match = match_stereo(gray_l, gray_r, self.matcher, windows=windows,
                                         window_ranges=ranges)
        with timer.stage("range"):
            measured = self.range_targets(match, [t.mask for t in targets])
            for k in skipped:
                measured[k] = replace(measured[k], reliable=False, reason=(
                    "no disparity found by the coarse pass (textureless, occluded or outside "
                    "the working range): not matched"))
            point = None
            if point_rect is not None:
                noise = self._noise(match, None)
                point = range_point(match.disparity_px, point_rect[0], point_rect[1], self.geometry,
                                    disparity_noise_px=noise)
        if self.valid_area[0] < 0.8:
            warnings.append(f"rectification keeps only {100 * self.valid_area[0]:.0f} % of the "
                            "left image: check the calibration")
        return PairResult(measured, [t.mask for t in targets], match.disparity_px, match.windows,
                          timer.timing_ms, rect_l, mask, self.matcher, self.geometry,
                          tuple(match.window_ranges), point, warnings)

    def _windows(self, gray_l: np.ndarray, gray_r: np.ndarray, targets: list[Target], point_rect
                 ) -> tuple[list[Window], list[tuple[int, int] | None], set[int]]:
        """One crop window per target (and the point), with its disparity range.

        With ``adaptive_range`` each target's range comes from a coarse match of the pair at
        1/4 size (:func:`uwrange.stereo.matching.estimate_disparity_range`) and the window is a
        shifted crop that extends left only by that range; otherwise every window searches
        the working range (the crop then extends left by its largest disparity). Targets
        where the coarse pass finds nothing (textureless, e.g. a false-positive blob of open
        water) are not matched; their indices are returned as the third item.
        """
        size = self.calibration.image_size
        opts = self.config.matcher
        boxes: list[tuple[tuple[int, int, int, int], tuple[int, int] | None]] = []
        skipped: set[int] = set()
        for k, t in enumerate(targets):
            rng = None
            if opts.adaptive_range:
                rng = estimate_disparity_range(gray_l, gray_r, t.mask, self.matcher,
                                               fallback_to_configured=False)
                if rng is None:  # nothing matchable at 1/4 size: do not search 336 px for it
                    skipped.add(k)
                    continue
            boxes.append((t.bbox, rng))
        if point_rect is not None:
            u, v = int(round(point_rect[0])), int(round(point_rect[1]))
            x0, y0 = max(u - 4, 0), max(v - 4, 0)
            boxes.append(((x0, y0, min(9, size[0] - x0), min(9, size[1] - y0)), None))
        windows, ranges = [], []
        for box, rng in boxes:
            lo, n = rng if rng is not None else (self.matcher.min_disparity, self.matcher.num_disparities)
            windows.append(crop_window(box, image_size_wh=size, min_disparity=lo, num_disparities=n,
                                       margin_px=opts.margin_px, shifted=opts.adaptive_range))
            ranges.append(rng)
        if not opts.adaptive_range:
            merged = list(merge_windows(windows))
            return merged, [None] * len(merged), skipped
        return windows, ranges, skipped

    def _noise(self, match: StereoMatch, mask: np.ndarray | None) -> float:
        if match.lr_difference_px is None:
            return math.nan
        return estimate_disparity_noise_px(match.lr_difference_px, mask)

    def range_targets(self, match: StereoMatch, masks: list[np.ndarray]) -> list[TargetMeasurement]:
        """Range each target mask (rectified left frame) from one match; depth-gated to the
        working range, disparity noise from the left-right disagreement inside the target."""
        gate = (self.config.min_distance_m, self.config.max_distance_m)
        return [measure_target(match.disparity_px, m, self.geometry,
                               disparity_noise_px=self._noise(match, m), depth_gate_m=gate)
                for m in masks]

    def measure_full_frame(self, left: np.ndarray, right: np.ndarray,
                           masks: list[np.ndarray]) -> PairResult:
        """The reference a user would write: rectify, match the full frame, range ``masks``.

        Same matcher and disparity range as :meth:`measure_pair`; no segmentation (the masks
        are given), so its timing is rectify + match + range.
        """
        self._check_pair(left, right)
        timer = StageTimer()
        with timer.stage("rectify"):
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
            gray_l, gray_r = to_gray(rect_l), to_gray(rect_r)
        with timer.stage("match"):
            match = match_stereo(gray_l, gray_r, self.matcher)
        with timer.stage("range"):
            measured = self.range_targets(match, masks)
        roi = np.any(masks, axis=0) if masks else np.zeros(gray_l.shape, bool)
        return PairResult(measured, list(masks), match.disparity_px, match.windows,
                          timer.timing_ms, rect_l, roi, self.matcher, self.geometry)


def measure(left_path: str | Path, right_path: str | Path, pipeline: Pipeline, *,
            source: RoiSource = RoiSource(), full_frame: bool = False, variant: str = "original",
            point_uv: tuple[float, float] | None = None, compare_full: bool = False) -> PairResult:
    """Load a pair and measure it (times ``load`` too); optionally also full-frame for comparison.

    With ``compare_full`` the same rectified pair is also matched on the full frame with the
    same matcher and range (its timing: rectify + match + range; no segmentation) and ranged
    with the same target masks; the result is in ``result.full_frame``.
    """
    timer = StageTimer()
    with timer.stage("load"):
        left, right = read_image(left_path), read_image(right_path)
    result = pipeline.measure_pair(left, right, source=source, full_frame=full_frame,
                                   variant=variant, point_uv=point_uv, timer=timer)
    if compare_full:
        result.full_frame = pipeline.measure_full_frame(left, right, result.target_masks)
    return result
