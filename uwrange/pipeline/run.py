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
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from functools import cached_property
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
    map_mask_to_rectified,
    rectify_points,
)
from uwrange.calib.remap import rectify_reduced, rectify_region, reduced_maps
from uwrange.calib.uncertainty import error_model_for
from uwrange.errors import ImageError, InputError, ModelError
from uwrange.io.images import read_image, to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.refine import refine_mask
from uwrange.segment.masks import Target, clean_mask, split_targets
from uwrange.stereo.ambiguity import ambiguous_fraction
from uwrange.stereo.epipolar import (
    VerticalResidual,
    check_rectification,
    vertical_residual,
)
from uwrange.stereo.matching import (
    SUBPIXEL_FLOOR_PX,
    MatcherConfig,
    StereoMatch,
    coarse_config,
    disparity_search_range,
    estimate_disparity_noise_from_roughness_px,
    estimate_disparity_noise_px,
    estimate_disparity_range,
    estimate_disparity_range_reduced,
    match_stereo,
)
from uwrange.stereo.ranging import (
    PointMeasurement,
    TargetMeasurement,
    depth_from_disparity,
    measure_target,
    range_point,
)
from uwrange.stereo.roi import (
    DEFAULT_MARGIN_PX,
    Window,
    area_fraction,
    crop_window,
    merge_ranged_windows,
    merge_windows,
)
from uwrange.stereo.subpixel import refine_target, upsample_disparity
from uwrange.stereo.triangulate import RaytraceTriangulator
from uwrange.timing import StageTimer

if TYPE_CHECKING:  # onnxruntime is imported only when a model is used (not for --roi/--mask)
    from uwrange.segment.onnx import Segmenter

__all__ = ['Pipeline', 'RoiSource', 'PairResult', 'COMPUTE_STAGES', 'apply_variant', 'VARIANTS', 'measure']

#: The stages that compare between ROI and full-frame runs (loading and writing are the same
#: work either way).
COMPUTE_STAGES = ("rectify", "segment", "match", "range")

#: Reduction of the ROI path's coarse rectified pair (segmenter input, coarse disparity pass).
COARSE_SCALE = 4

#: Targets where more of the sampled pixels than this have a second cost minimum as deep as
#: the first are marked unreliable (periodic texture). The bundled scenes give 0.000-0.050,
#: stripes of a period inside the range 0.52; OpenCV's 13 real chessboard pairs 0.06-0.36, the
#: one measured a period off 0.32 (tests/test_ambiguity.py): on a real board a right and a
#: wrong answer can be equally ambiguous, so the flag also fires on 2 of 12 right ones.
AMBIGUOUS_FRACTION = 0.25

#: The paper's image variants (Sci. Rep. 2024, Tables 3-4).
VARIANTS = ("original", "target", "mixed", "generated")
_RED_BGR = np.array([30, 30, 220], dtype=np.float32)


@dataclass(frozen=True)
class RoiSource:
    """Where the targets come from.

    kind : 'model' (segment the rectified left image), 'mask' (a raw-left-frame mask image),
    'roi' (a box ``(x, y, w, h)`` in raw left pixels), 'target-at' (the object under the raw
    left pixel ``seed_uv``: the model's blob there, else the region of continuous coarse
    disparity around it, :mod:`uwrange.pipeline.seed`) or 'none' (no target: ``--point`` only).
    refine : check a 'mask', 'roi' or 'target-at' target by the coarse disparity too
    (``--refine-mask`` given with them); the model's masks follow ``segmentation.refine_mask``.
    """

    kind: str = "model"
    mask_path: Path | None = None
    box_xywh: tuple[int, int, int, int] | None = None
    refine: bool = False
    seed_uv: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.kind not in ("model", "mask", "roi", "target-at", "none"):
            raise InputError(f"expected an ROI source model|mask|roi|target-at|none, got {self.kind!r}")
        if self.kind == "target-at" and (self.seed_uv is None or len(self.seed_uv) != 2
                                         or not all(math.isfinite(x) for x in self.seed_uv)):
            raise InputError(f"expected a finite pixel (u, v) for ROI source 'target-at', got "
                             f"{self.seed_uv!r}")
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
    left_image: np.ndarray | Callable[[], np.ndarray]
    roi_mask: np.ndarray
    matcher: MatcherConfig
    geometry: RectifiedGeometry
    window_ranges: tuple = ()
    point: PointMeasurement | None = None
    warnings: list[str] = field(default_factory=list)
    full_frame: "PairResult | None" = None
    full_frame_checked: "PairResult | None" = None
    #: What the geometric mask check did (:meth:`uwrange.pipeline.refine.RefineRecord.to_dict`);
    #: None when it did not run.
    refinement: dict | None = None
    #: Vertical offset of the rectified pair (:func:`uwrange.stereo.epipolar.vertical_residual`);
    #: None when not checked (the full-frame comparison runs).
    vertical_residual: VerticalResidual | None = None
    #: Per target, the share of sampled pixels with a second cost minimum as deep as the first
    #: (:func:`uwrange.stereo.ambiguity.ambiguous_fraction`; the ROI path only, else empty).
    ambiguous_fractions: tuple[float, ...] = ()
    #: With ``--target-at``: the seed and the route taken (``Pipeline._seed_targets``).
    target_at: dict | None = None

    @cached_property
    def rectified_left(self) -> np.ndarray:
        """The rectified left image (H, W[, 3]); the ROI path rectifies it only when asked."""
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


def _sgbm_cost(window: Window, num_disparities: int) -> float:
    """Relative SGBM cost of a crop: ``W H (36 + N)`` (docs/costs.md §2: 0.047 us per pixel
    plus 0.0013 us per pixel and disparity on this machine)."""
    return window.width * window.height * (36.0 + num_disparities)


#: A group of windows whose whole disparity range lies at or above this (px) is matched at
#: half resolution when its disparities are re-fitted at full resolution anyway
#: (``matcher.subpixel``): after the re-fit the median is that of a full-resolution match
#: within 0.035 % on the nearest bundled and held-out scenes, at a quarter to a fifth of the
#: SGBM time (docs/benchmarks.md). 128 px is about 0.55 m with the bundled rig.
HALF_RES_MIN_DISPARITY_PX = 128


def _half_ranges(ranges: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """Full-resolution ``(d0, N)`` ranges at half size: ``d0 / 2 - 2``, ``N / 2 + 4`` rounded
    up to SGBM's multiple of 16 (2 half pixels each way for the rounding)."""
    return [(d0 // 2 - 2, 16 * math.ceil((n / 2 + 4) / 16)) for d0, n in ranges]


def _half_fits(windows: list[Window], ranges: list[tuple[int, int]]) -> bool:
    """Can every half crop reach left by its wider half range, its right crop still inside
    the image? Where it cannot (a target near the left border) the extra unmatched columns
    would cut a band out of the target (held-out clear_0.40_off: +0.19 % before this check),
    so that group is matched at full resolution."""
    return all(v.x0 // 2 - (hn - n // 2) - hd0 >= 0
               for v, (_, n), (hd0, hn) in zip(windows, ranges, _half_ranges(ranges)))


def _match_half(gray_l: np.ndarray, gray_r: np.ndarray, matcher: MatcherConfig,
                windows: list[Window], ranges: list[tuple[int, int]]) -> StereoMatch:
    """Match full-resolution windows on the half-size pair; the result at full resolution.

    Both images are halved (``cv2.INTER_AREA``), each window and range halved
    (:func:`_half_ranges`), matched, and the disparities doubled onto the full-resolution
    grid (:func:`~uwrange.stereo.subpixel.upsample_disparity`, nearest). The caller re-fits
    them at full resolution (:func:`refine_target`): without the re-fit the half-size step of
    1/16 px would be a 1/8 px step at full size.
    """
    h, w = gray_l.shape[:2]
    hl = cv2.resize(gray_l, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    hr = cv2.resize(gray_r, (w // 2, h // 2), interpolation=cv2.INTER_AREA)
    half_ranges = _half_ranges(ranges)
    # SGBM leaves the first N columns of a crop unmatched: a wider half range needs the crop
    # to reach further left by the extra disparities, or a band of the target goes unmatched.
    half_windows = [Window(max(0, v.x0 // 2 - (hn - n // 2)), v.y0 // 2,
                           max(v.x0 // 2 + 1, min(w // 2, -(-v.x1 // 2))),
                           max(v.y0 // 2 + 1, min(h // 2, -(-v.y1 // 2))))
                    for v, (_, n), (_, hn) in zip(windows, ranges, half_ranges)]
    m = match_stereo(hl, hr, matcher, windows=half_windows, window_ranges=half_ranges)
    full = upsample_disparity(m.disparity_px, 2, (h, w))
    out = np.full((h, w), np.nan, np.float32)
    for v in windows:  # only the windows asked for (a half crop may reach a pixel further)
        out[v.slices] = full[v.slices]
    return StereoMatch(out, None, tuple(windows), tuple(ranges))


def _match_groups(gray_l: np.ndarray, gray_r: np.ndarray, matcher: MatcherConfig,
                  windows: list[Window], ranges: list[tuple[int, int]], *,
                  half_near: bool = False) -> StereoMatch:
    """Match shifted crop windows, merging two overlapping ones only when that is cheaper.

    :func:`uwrange.stereo.matching.match_stereo` merges overlapping windows into one with the
    union range; for a large target beside a small one at another distance that can triple
    the cost. Here windows are merged only when the merged crop costs no more than the two
    apart (:func:`_sgbm_cost`); groups that still overlap are matched one after another, each
    with its own range, and where two write the same pixel the group matched last wins. The
    caller ranges each target inside its own window, which its group matched. With
    ``half_near`` a group whose ranges all start at :data:`HALF_RES_MIN_DISPARITY_PX` or more
    and fit (:func:`_half_fits`) is matched at half resolution (:func:`_match_half`); the
    caller must then re-fit it.
    """
    groups = [([w], [r]) for w, r in zip(windows, ranges)]
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                a, b = groups[i], groups[j]
                if not any(wa.overlaps(wb) for wa in a[0] for wb in b[0]):
                    continue
                union = merge_ranged_windows(a[0] + b[0], a[1] + b[1],
                                             image_size_wh=(gray_l.shape[1], gray_l.shape[0]))
                apart = sum(_sgbm_cost(w, n) for w, (_, n) in zip(a[0] + b[0], a[1] + b[1]))
                if sum(_sgbm_cost(w, n) for w, (_, n) in union) <= apart:
                    groups[i] = (a[0] + b[0], a[1] + b[1])
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    # Largest group last: its (main) target's pixels are never overwritten by a small one.
    groups.sort(key=lambda g: sum(w.width * w.height for w in g[0]))
    disparity = np.full(gray_l.shape[:2], np.nan, np.float32)
    done_windows, done_ranges = [], []
    for group_windows, group_ranges in groups:
        if (half_near and min(d0 for d0, _ in group_ranges) >= HALF_RES_MIN_DISPARITY_PX
                and _half_fits(group_windows, group_ranges)):
            m = _match_half(gray_l, gray_r, matcher, group_windows, group_ranges)
        else:
            m = match_stereo(gray_l, gray_r, matcher, windows=group_windows,
                             window_ranges=group_ranges)
        for w in m.windows:
            block = m.disparity_px[w.slices]
            disparity[w.slices] = np.where(np.isfinite(block), block, disparity[w.slices])
        done_windows += m.windows
        done_ranges += m.window_ranges
    return StereoMatch(disparity, None, tuple(done_windows), tuple(done_ranges))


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
        if not full_frame and variant == "original" and self.config.matcher.adaptive_range:
            return self._measure_roi(left, right, source, point_uv, timer)
        if source.kind == "target-at":
            raise InputError("expected --target-at on the ROI path (its coarse pass finds the "
                             "object), got --full-frame or matcher adaptive_range: false; drop "
                             "--full-frame, or give --roi/--mask")
        warnings: list[str] = []
        with timer.stage("rectify"):
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
        mask = self._roi_mask(source, rect_l, timer)
        targets: list[Target] = split_targets(mask, min_area_px=max(1, self.config.segmentation.min_area_px)) \
            if mask.any() else []
        gray_l, gray_r = to_gray(rect_l), to_gray(rect_r)
        with timer.stage("match"):  # does the calibration still fit the rig? (at 1/4 size)
            hs, ws = gray_l.shape[0] // COARSE_SCALE, gray_l.shape[1] // COARSE_SCALE
            small = [cv2.resize(g[: hs * COARSE_SCALE, : ws * COARSE_SCALE], (ws, hs),
                                interpolation=cv2.INTER_AREA) for g in (gray_l, gray_r)]
            residual = self._vertical_residual(*small)
        if variant != "original":
            with timer.stage("segment"):
                right_mask = self.segmenter.target_mask(
                    rect_r, self.target_classes(),
                    min_area_px=self.config.segmentation.min_area_px).mask
                gray_l = to_gray(apply_variant(rect_l, mask, variant))
                gray_r = to_gray(apply_variant(rect_r, right_mask, variant))
        point_rect = self._point_rect(point_uv)
        with timer.stage("match"):
            if full_frame:
                match = match_stereo(gray_l, gray_r, self.matcher)
            else:
                windows, ranges = self._windows(gray_l, gray_r, targets, point_rect)
                if not windows:
                    match = StereoMatch(np.full(gray_l.shape, np.nan, np.float32), None, ())
                else:
                    match = match_stereo(gray_l, gray_r, self.matcher, windows=windows,
                                         window_ranges=ranges)
            self._refine_subpixel(match, [t.mask for t in targets], gray_l, gray_r)
        with timer.stage("range"):
            measured = self.range_targets(match, [t.mask for t in targets])
            point = None
            if point_rect is not None:
                noise = self._noise(match, None)
                point = range_point(match.disparity_px, point_rect[0], point_rect[1], self.geometry,
                                    disparity_noise_px=noise)
        if targets and self._refines(source):
            warnings.append("the mask check by geometry (refine_mask) runs on the ROI path only "
                            "(it needs its coarse pass): not applied with --full-frame, a variant "
                            "or adaptive_range: false")
        if self.valid_area[0] < 0.8:
            warnings.append(f"rectification keeps only {100 * self.valid_area[0]:.0f} % of the "
                            "left image: check the calibration")
        warnings.extend(self.setup_warnings)
        measured, residual_warnings = check_rectification(residual, measured)
        warnings.extend(residual_warnings)
        return PairResult(measured, [t.mask for t in targets], match.disparity_px, match.windows,
                          timer.timing_ms, rect_l, mask, self.matcher, self.geometry,
                          tuple(match.window_ranges), point, warnings,
                          vertical_residual=residual)

    def _measure_roi(self, left: np.ndarray, right: np.ndarray, source: RoiSource,
                     point_uv: tuple[float, float] | None, timer: StageTimer) -> PairResult:
        """The ROI path: nothing at full resolution outside the targets' crop windows.

        1/4-size rectified pair -> segmenter (at its own resolution) and the coarse disparity
        pass per target -> one shifted crop window per target, remapped at full resolution
        from the same tables as a full-frame remap (identical pixels inside) -> SGBM in the
        windows with OpenCV's internal left-right check (no mirrored pass) -> ranging on the
        targets' pixels; the disparity noise comes from the disparities' roughness.
        """
        s = COARSE_SCALE
        rect = self.rectification
        with timer.stage("rectify"):
            small_l = rectify_reduced(left, self._maps_half[0], s)
            small_r = rectify_reduced(right, self._maps_half[1], s)
            small_gl, small_gr = to_gray(small_l), to_gray(small_r)
        with timer.stage("match"):  # does the calibration still fit the rig?
            residual = self._vertical_residual(small_gl, small_gr)
        target_at = None
        if source.kind == "target-at":
            targets, small_masks, target_at = self._seed_targets(source, small_l, small_gl,
                                                                 small_gr, timer)
        else:
            targets, small_masks = self._roi_targets(source, small_l, timer)
        refinement = None
        if targets and self._refines(source):
            targets, small_masks, refinement = self._refine_targets(targets, small_masks,
                                                                    small_gl, small_gr, timer)
        point_rect = self._point_rect(point_uv)
        w, h = rect.image_size
        with timer.stage("match"):
            boxes, ambiguous, fractions = [], {}, []
            coarse = coarse_config(self.matcher, s)
            # OpenCV's own left-right check (disp12MaxDiff) only: a mirrored coarse pass would
            # double the coarse cost and changed no range on the bundled scenes (docs/measure.md).
            coarse_matcher = replace(self.matcher, lr_check=False)
            for k, (t, m_small) in enumerate(zip(targets, small_masks)):
                fraction = ambiguous_fraction(small_gl, small_gr, m_small, coarse.min_disparity,
                                              coarse.num_disparities)
                fractions.append(fraction)
                if fraction > AMBIGUOUS_FRACTION:
                    ambiguous[k] = fraction
                # Margin 2s + 4 (12 px): a coarse disparity is good to about one coarse pixel
                # (s px); the 4 px keep the true values off the range's ends. 2s + 8 gave the
                # same depths to 0.004 % on the bundled scenes at 16 more disparities.
                rng = estimate_disparity_range_reduced(
                    small_gl, small_gr, m_small, coarse_matcher, scale=s, margin_px=2 * s + 4,
                    fallback_to_configured=False)
                if rng is None:  # the coarse pass missed it: search the whole working range
                    rng = (self.matcher.min_disparity, self.matcher.num_disparities)
                boxes.append((t.bbox, rng))
            if point_rect is not None:
                boxes.append((self._point_box(point_rect),
                              (self.matcher.min_disparity, self.matcher.num_disparities)))
            windows = [crop_window(box, image_size_wh=(w, h), min_disparity=rng[0],
                                   num_disparities=rng[1], margin_px=self.config.matcher.margin_px,
                                   shifted=True) for box, rng in boxes]
        matcher = replace(self.matcher, lr_check=False)
        if windows:
            gray_l, gray_r = self._rectify_windows(left, right, windows, [r for _, r in boxes],
                                                   timer)
        masks = [t.mask for t in targets]
        with timer.stage("match"):
            match = _match_groups(gray_l, gray_r, matcher, windows, [r for _, r in boxes],
                                  half_near=self.subpixel) \
                if windows else StereoMatch(np.full((h, w), np.nan, np.float32), None, ())
            if windows:
                self._refine_subpixel(match, masks, gray_l, gray_r)
        with timer.stage("range"):
            measured = self._range_masks(match, masks)
            for k, fraction in ambiguous.items():
                measured[k] = replace(measured[k], reliable=False, reason=(
                    f"periodic texture: {100 * fraction:.0f} % of the target's pixels match as "
                    "well at a second disparity, so the depth may be a period off (narrow "
                    "--min-distance/--max-distance around the expected range)"))
            point = None
            if point_rect is not None:
                point = range_point(match.disparity_px, point_rect[0], point_rect[1], self.geometry,
                                    disparity_noise_px=SUBPIXEL_FLOOR_PX)
        roi = np.any(masks, axis=0) if masks else np.zeros((h, w), bool)
        measured, warnings = check_rectification(residual, measured)
        if self.valid_area[0] < 0.8:
            warnings.append(f"rectification keeps only {100 * self.valid_area[0]:.0f} % of the "
                            "left image: check the calibration")
        warnings.extend(self.setup_warnings)
        return PairResult(measured, masks, match.disparity_px, match.windows, timer.timing_ms,
                          lambda: rectify_region(left, rect.map_left, slice(None), slice(None)), roi, matcher, self.geometry,
                          tuple(match.window_ranges), point, warnings, refinement=refinement,
                          vertical_residual=residual, ambiguous_fractions=tuple(fractions),
                          target_at=target_at)

    def _vertical_residual(self, gray_l: np.ndarray, gray_r: np.ndarray) -> VerticalResidual:
        """Do the rectified rows line up? Checked on the 1/4-size grey pair over the working
        range (:func:`uwrange.stereo.epipolar.vertical_residual`)."""
        s, m = COARSE_SCALE, self.matcher
        lo = math.floor(m.min_disparity / s)
        hi = max(math.ceil((m.min_disparity + m.num_disparities - 1) / s), lo + 6)
        return vertical_residual(gray_l, gray_r, scale=s, min_disparity=lo, max_disparity=hi)

    def _refines(self, source: RoiSource) -> bool:
        """Is the geometric mask check asked for this source? The model's masks: by the
        config; a user's mask or box only when the run asked for it too (issue 12: "keep
        --mask/--roi untouched unless asked")."""
        if source.kind == "model":
            return self.config.segmentation.refine_mask
        return source.kind in ("mask", "roi", "target-at") and source.refine

    def _refine_targets(self, targets: list[Target], small_masks: list[np.ndarray],
                        small_gl: np.ndarray, small_gr: np.ndarray, timer: StageTimer
                        ) -> tuple[list[Target], list[np.ndarray], dict]:
        """The targets checked by the coarse disparity (:func:`uwrange.pipeline.refine.refine_mask`).

        One coarse match of the 1/4-size pair (the matcher of the per-target coarse pass,
        :func:`uwrange.stereo.matching.coarse_config`) in one shifted window; the whole target mask is refined, re-split into targets and
        their 1/4-size masks. Coarse disparities at the ends of the coarse range are no
        measurement (as in :func:`~uwrange.stereo.matching.estimate_disparity_range_reduced`)
        and count as invalid. The window is the whole 1/4-size frame, so that growth can reach
        a target's ends.
        """
        s = COARSE_SCALE
        hs, ws = small_gl.shape[:2]
        seg = self.config.segmentation
        coarse = coarse_config(self.matcher, s)
        with timer.stage("match"):
            # The whole 1/4-size frame (1/16 of the pixels): a mask that covers a third of a
            # pipe must be able to grow to its ends (issue 12's "cut to a third"), which a
            # window around the mask's box would cut off.
            box = (0, 0, ws, hs)
            try:
                window = crop_window(box, image_size_wh=(ws, hs), min_disparity=coarse.min_disparity,
                                     num_disparities=coarse.num_disparities,
                                     margin_px=math.ceil(DEFAULT_MARGIN_PX / s), shifted=True)
            except InputError:  # no right pixel can match the targets: nothing to check by
                return targets, small_masks, None
            d = match_stereo(small_gl, small_gr, coarse, windows=[window],
                             window_ranges=[None]).disparity_px
            d = np.where((d > coarse.min_disparity) & (d < coarse.max_disparity), d, np.nan)
        with timer.stage("segment"):
            full = np.any([t.mask for t in targets], axis=0)
            refined = full.copy()
            # refine_mask needs the mask s times the coarse size; rows and columns past the
            # last whole coarse pixel keep the mask as it was.
            res = refine_mask(full[: hs * s, : ws * s], d)
            refined[: hs * s, : ws * s] = res.mask
            new = split_targets(refined, min_area_px=max(1, seg.min_area_px)) if refined.any() else []
            if seg.largest_only:
                new = new[:1]
            small = [cv2.resize(t.mask[: hs * s, : ws * s].astype(np.float32), (ws, hs),
                                interpolation=cv2.INTER_AREA) >= 0.5 for t in new]
        return new, small, res.record.to_dict()

    def _roi_targets(self, source: RoiSource, small_left: np.ndarray, timer: StageTimer
                     ) -> tuple[list[Target], list[np.ndarray]]:
        """Targets (full-resolution masks) and their 1/4-size masks for the coarse pass.

        The model segments the 1/4-size rectified image (its input is that size or smaller:
        no full-resolution image is made); blobs are cleaned and split at that size, and
        each is brought to full resolution by a bilinear upsampling of its mask.
        """
        s = COARSE_SCALE
        w, h = self.calibration.image_size
        seg = self.config.segmentation
        if source.kind != "model":
            mask = self._roi_mask(source, None, timer)
            with timer.stage("segment"):
                targets = split_targets(mask, min_area_px=max(1, seg.min_area_px)) if mask.any() else []
                small = [cv2.resize(t.mask[: h // s * s, : w // s * s].astype(np.float32),
                                    (w // s, h // s), interpolation=cv2.INTER_AREA) >= 0.5
                         for t in targets]
            return targets, small
        with timer.stage("segment"):
            tm = self.segmenter.target_mask(small_left, self.target_classes(),
                                            min_area_px=math.ceil(seg.min_area_px / s**2),
                                            largest_only=seg.largest_only)
            blobs = split_targets(tm.mask, min_area_px=1) if tm.mask.any() else []
            targets, small = [], []
            for b in blobs:
                full = cv2.resize(b.mask.astype(np.uint8) * 255, (w, h),
                                  interpolation=cv2.INTER_LINEAR) >= 128
                if not full.any():
                    continue
                x, y, bw, bh = cv2.boundingRect(full.astype(np.uint8))
                targets.append(Target(len(targets) + 1, full, (x, y, bw, bh), int(full.sum())))
                small.append(b.mask)
        return targets, small

    def _seed_targets(self, source: RoiSource, small_left: np.ndarray, small_gl: np.ndarray,
                      small_gr: np.ndarray, timer: StageTimer
                      ) -> tuple[list[Target], list[np.ndarray], dict]:
        """The one target under ``source.seed_uv`` (``--target-at``), its 1/4-size mask and
        the record of how it was found.

        The model's blob that contains the seed, or lies within
        :data:`~uwrange.pipeline.seed.BLOB_RADIUS_PX` coarse px of it (route ``model blob``);
        else the region of continuous disparity around it
        (:func:`uwrange.pipeline.seed.disparity_region`, route ``disparity region``) on one
        coarse match of the whole 1/4-size pair, brought to full size as the model's blobs are.

        Raises
        ------
        InputError
            The seed is outside the raw or rectified image.
        NoTargetError
            No model blob there and no measurable region of continuous disparity.
        """
        from uwrange.pipeline.seed import blob_at, disparity_region

        s = COARSE_SCALE
        w, h = self.calibration.image_size
        u, v = source.seed_uv
        if not (0 <= u < w and 0 <= v < h):
            raise InputError(f"expected --target-at u,v inside the {w}x{h} left image, got "
                             f"{u:g},{v:g}")
        ur, vr = self._point_rect((u, v), option="--target-at")
        hs, ws = small_gl.shape[:2]
        # Coarse pixel k covers full pixels s k .. s k + s - 1 (its centre at s k + (s - 1) / 2).
        seed = (min(ws - 1, max(0, round((ur - (s - 1) / 2) / s))),
                min(hs - 1, max(0, round((vr - (s - 1) / 2) / s))))
        record = {"seed_uv": [float(u), float(v)], "seed_rectified": [float(ur), float(vr)]}
        targets, small = self._roi_targets(RoiSource("model"), small_left, timer)
        k = blob_at(small, seed)
        if k is not None:
            t = targets[k]
            record.update(route="model blob", model=str(self.model_path),
                          classes=list(self.target_classes()))
            return [Target(1, t.mask, t.bbox, t.area_px)], [small[k]], record
        coarse = coarse_config(self.matcher, s)
        with timer.stage("match"):
            window = crop_window((0, 0, ws, hs), image_size_wh=(ws, hs),
                                 min_disparity=coarse.min_disparity,
                                 num_disparities=coarse.num_disparities, margin_px=0, shifted=True)
            d = match_stereo(small_gl, small_gr, coarse, windows=[window],
                             window_ranges=[None]).disparity_px
            # The ends of the coarse range are no measurement (_refine_targets).
            d = np.where((d > coarse.min_disparity) & (d < coarse.max_disparity), d, np.nan)
        with timer.stage("segment"):
            region = disparity_region(d, small_gl, seed, block_px=coarse.block_size)
            full = cv2.resize(region.mask.astype(np.uint8) * 255, (w, h),
                              interpolation=cv2.INTER_LINEAR) >= 128
            bbox = cv2.boundingRect(full.astype(np.uint8))
        record.update(route="disparity region", region_coarse_px=int(region.mask.sum()),
                      coarse_seed_px=list(region.seed_px),
                      coarse_disparity_px=round(region.disparity_px, 3))
        return [Target(1, full, bbox, int(full.sum()))], [region.mask], record

    def _rectify_windows(self, left: np.ndarray, right: np.ndarray, windows: list[Window],
                         ranges: list[tuple[int, int]], timer: StageTimer
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Grey rectified pair, remapped at full resolution only where SGBM will read it."""
        rect = self.rectification
        w, h = rect.image_size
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

    def _point_box(self, point_rect: tuple[float, float]) -> tuple[int, int, int, int]:
        """The 9x9 box ``(x, y, w, h)`` around a rectified point (clipped to the image)."""
        w, h = self.calibration.image_size
        u, v = int(round(point_rect[0])), int(round(point_rect[1]))
        x0, y0 = max(u - 4, 0), max(v - 4, 0)
        return (x0, y0, min(9, w - x0), min(9, h - y0))

    def _point_rect(self, point_uv: tuple[float, float] | None, option: str = "--point"
                    ) -> tuple[float, float] | None:
        """A raw left pixel in the rectified left frame (None when no point is asked)."""
        if point_uv is None:
            return None
        point_rect = tuple(rectify_points(np.array([point_uv], float), self.calibration, "left")[0])
        w, h = self.calibration.image_size
        if not (0 <= point_rect[0] < w and 0 <= point_rect[1] < h):
            raise InputError(f"expected {option} inside the rectified image, got raw {point_uv} "
                             f"-> rectified ({point_rect[0]:.1f}, {point_rect[1]:.1f})")
        return point_rect

    def _refine_subpixel(self, match: StereoMatch, masks: list[np.ndarray], gray_l: np.ndarray,
                         gray_r: np.ndarray) -> None:
        """Re-fit, in ``match.disparity_px``, the disparities that set each target's median
        (``matcher.subpixel``; :func:`uwrange.stereo.subpixel.refine_target`)."""
        if not self.subpixel:
            return
        for m in masks:
            refine_target(gray_l, gray_r, match.disparity_px, m)

    def _range_masks(self, match: StereoMatch, masks: list[np.ndarray]) -> list[TargetMeasurement]:
        """Range each target from a match without a mirrored pass (noise from roughness)."""
        gate = (self.config.min_distance_m, self.config.max_distance_m)
        return [measure_target(match.disparity_px, m, self.geometry, depth_gate_m=gate,
                               disparity_noise_px=estimate_disparity_noise_from_roughness_px(
                                   match.disparity_px, m, lag_px=self.matcher.block_size),
                               error_model=self.error_model, triangulator=self.triangulator)
                for m in masks]

    def _windows(self, gray_l: np.ndarray, gray_r: np.ndarray, targets: list[Target], point_rect
                 ) -> tuple[list[Window], list[tuple[int, int] | None]]:
        """One crop window per target (and the point), with its disparity range.

        With ``adaptive_range`` each target's range comes from a coarse match of the pair at
        1/4 size (:func:`uwrange.stereo.matching.estimate_disparity_range`) and the window is a
        shifted crop that extends left only by that range; otherwise every window searches
        the working range (the crop then extends left by its largest disparity). A target
        where the coarse pass finds nothing is searched over the whole working range.
        """
        size = self.calibration.image_size
        opts = self.config.matcher
        boxes: list[tuple[tuple[int, int, int, int], tuple[int, int] | None]] = []
        for t in targets:
            rng = None
            if opts.adaptive_range:
                rng = estimate_disparity_range(gray_l, gray_r, t.mask, self.matcher,
                                               fallback_to_configured=False)
                if rng is None:  # the coarse pass missed it: search the whole working range
                    rng = (self.matcher.min_disparity, self.matcher.num_disparities)
            boxes.append((t.bbox, rng))
        if point_rect is not None:
            boxes.append((self._point_box(point_rect), None))
        windows, ranges = [], []
        for box, rng in boxes:
            lo, n = rng if rng is not None else (self.matcher.min_disparity, self.matcher.num_disparities)
            windows.append(crop_window(box, image_size_wh=size, min_disparity=lo, num_disparities=n,
                                       margin_px=opts.margin_px, shifted=opts.adaptive_range))
            ranges.append(rng)
        if not opts.adaptive_range:
            merged = list(merge_windows(windows))
            return merged, [None] * len(merged)
        return windows, ranges

    def _noise(self, match: StereoMatch, mask: np.ndarray | None) -> float:
        if match.lr_difference_px is None:
            return math.nan
        return estimate_disparity_noise_px(match.lr_difference_px, mask)

    def range_targets(self, match: StereoMatch, masks: list[np.ndarray]) -> list[TargetMeasurement]:
        """Range each target mask (rectified left frame) from one match; depth-gated to the
        working range, disparity noise from the left-right disagreement inside the target."""
        gate = (self.config.min_distance_m, self.config.max_distance_m)
        return [measure_target(match.disparity_px, m, self.geometry,
                               disparity_noise_px=self._noise(match, m), depth_gate_m=gate,
                               error_model=self.error_model, triangulator=self.triangulator)
                for m in masks]

    def measure_full_frame(self, left: np.ndarray, right: np.ndarray,
                           masks: list[np.ndarray], *, checked: bool = False) -> PairResult:
        """The reference a user would write: rectify, match the full frame, range ``masks``.

        ``checked=False`` (the honest baseline, "the glue"): rectify both images, one
        full-frame SGBM over the same working range and block size with OpenCV's own
        left-right check, the median depth over each mask. ``checked=True``: the same with
        our mirrored right-to-left pass (two full-frame SGBMs) and its noise estimate. No
        segmentation (the masks are given), so the timing is rectify + match + range.
        """
        self._check_pair(left, right)
        matcher = replace(self.matcher, lr_check=checked)
        timer = StageTimer()
        with timer.stage("rectify"):
            rect_l, rect_r = self.rectification.rectify_pair(left, right)
            gray_l, gray_r = to_gray(rect_l), to_gray(rect_r)
        with timer.stage("match"):
            match = match_stereo(gray_l, gray_r, matcher)
        with timer.stage("range"):
            measured = self.range_targets(match, masks) if checked else self._range_masks(match, masks)
        roi = np.any(masks, axis=0) if masks else np.zeros(gray_l.shape, bool)
        return PairResult(measured, list(masks), match.disparity_px, match.windows,
                          timer.timing_ms, rect_l, roi, matcher, self.geometry)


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


def measure(left_path: str | Path, right_path: str | Path, pipeline: Pipeline, *,
            source: RoiSource = RoiSource(), full_frame: bool = False, variant: str = "original",
            point_uv: tuple[float, float] | None = None, compare_full: bool = False) -> PairResult:
    """Load a pair and measure it (times ``load`` too); optionally also full-frame for comparison.

    With ``compare_full`` the same rectified pair is also matched on the full frame with the
    same matcher and range (its timing: rectify + match + range; no segmentation) and ranged
    with the same target masks: ``result.full_frame`` is the plain OpenCV glue (one SGBM, the
    honest baseline), ``result.full_frame_checked`` the same with the mirrored pass.
    """
    timer = StageTimer()
    with timer.stage("load"):
        left, right = read_image(left_path), read_image(right_path)
    result = pipeline.measure_pair(left, right, source=source, full_frame=full_frame,
                                   variant=variant, point_uv=point_uv, timer=timer)
    if compare_full:
        result.full_frame = pipeline.measure_full_frame(left, right, result.target_masks)
        result.full_frame_checked = pipeline.measure_full_frame(left, right, result.target_masks,
                                                                checked=True)
    return result
