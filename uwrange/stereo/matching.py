"""Stereo matching (OpenCV StereoSGBM / StereoBM), full frame or inside crop windows.

Inputs are rectified images (``(H, W)`` grey ``uint8``; SGBM modes also take ``(H, W, 3)``).
Outputs are disparities in float pixels, ``(H, W)`` float32, NaN where invalid, with
``d = u_left - u_right``. OpenCV's x16 fixed point is converted to pixels here and nowhere
else (:func:`fixed_point_to_px`).

A left-right consistency check matches the mirrored pair (right image as reference) and
compares the two disparities; their disagreement also gives the disparity noise estimate used
for the uncertainty of a range (:func:`estimate_disparity_noise_px`). The crop geometry,
the choice of the search range and the noise model are explained in ``docs/matching.md``.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import cv2
import numpy as np

import uwrange.order_stats as order_stats
from uwrange.errors import ConfigError, InputError
from uwrange.stereo.roi import (
    DEFAULT_MARGIN_PX,
    Window,
    crop_window,
    merge_ranged_windows,
    merge_windows,
)

__all__ = [
    "MATCHER_MODES",
    "DISPARITY_STEP_PX",
    "SUBPIXEL_FLOOR_PX",
    "LR_ERROR_SCALE",
    "MatcherConfig",
    "coarse_disparity",
    "range_covering",
    "range_of_coarse_values",
    "StereoMatch",
    "disparity_search_range",
    "fixed_point_to_px",
    "create_matcher",
    "match_stereo",
    "compute_disparity",
    "estimate_disparity_range",
    "estimate_disparity_range_reduced",
    "coarse_config",
    "left_right_difference",
    "estimate_disparity_noise_px",
    "estimate_disparity_noise_from_roughness_px",
    "ROUGHNESS_ERROR_SCALE",
]

#: Matcher modes: StereoSGBM 3-way, 5-direction SGBM, full 8-direction HH, HH4, StereoBM.
MATCHER_MODES = ("sgbm3way", "sgbm", "hh", "hh4", "bm")

_SGBM_MODES = {
    "sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY,
    "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
    "hh": cv2.STEREO_SGBM_MODE_HH,
    "hh4": cv2.STEREO_SGBM_MODE_HH4,
}

#: OpenCV's disparity resolution: fixed point with 4 fractional bits.
DISPARITY_STEP_PX = 1.0 / 16.0

#: Smallest disparity noise reported by :func:`estimate_disparity_noise_px`, px. OpenCV's
#: parabolic sub-pixel fit locks towards integer disparities: on a synthetic random-dot pair
#: with known disparity the mean |error| is 0.002-0.14 px depending on the fractional part
#: (largest at half a pixel), an error the left-right disagreement does not see.
SUBPIXEL_FLOOR_PX = 0.1

#: True disparity error / left-right disagreement, measured (see
#: :func:`estimate_disparity_noise_px`): both directions share most of the error.
LR_ERROR_SCALE = 3.0


@dataclass(frozen=True)
class MatcherConfig:
    """Options of the stereo matcher (validated on construction).

    Attributes
    ----------
    mode : str
        One of :data:`MATCHER_MODES`; ``"sgbm3way"`` (default) is the fastest SGBM.
    block_size : int
        Matched block size in px, odd; 1-11 for SGBM modes, 5-255 for ``"bm"``.
    min_disparity : int
        Smallest disparity searched, px (may be negative with ``doffs``).
    num_disparities : int
        Number of disparities searched, a positive multiple of 16. Choose the range with
        :func:`disparity_search_range` from the working distances.
    p1, p2 : int or None
        SGBM smoothness penalties; ``None`` derives them as ``8 c b^2`` and ``32 c b^2``
        (``c`` channels, ``b`` block size, OpenCV's recommendation).
    uniqueness_ratio : int
        Margin in percent by which the best cost must beat the second best.
    speckle_window_size : int
        Largest connected region (px) of similar disparity treated as a speckle and removed;
        0 switches speckle filtering off.
    speckle_range_px : int
        Largest disparity variation (px) inside one connected region.
    disp12_max_diff : int
        OpenCV's built-in left-right check tolerance, px (>= 1: OpenCV 5.1 treats <= 0 as 1).
    pre_filter_cap : int
        Clip value of the x-derivative pre-filter, 1-63.
    texture_threshold : int
        StereoBM only: minimum texture in the block.
    lr_check : bool
        Run our own left-right consistency check (matching the mirrored pair). Doubles the
        matching work; needed for :func:`estimate_disparity_noise_px`.
    lr_max_diff_px : float
        Pixels whose left and right disparities differ by more are set invalid.
    exact_3way_roi : bool
        ``"sgbm3way"`` only: match crop windows over the full image height. OpenCV's 3-way
        SGBM splits every image into 4 row stripes whose vertical pass restarts with an
        overlap of about 10 % of a stripe, so its output depends on the image height; a
        full-height column strip reproduces the full-frame stripes and makes ROI disparities
        bit-identical (margin >= 64 px), at the cost of matching whole columns. Off, compact
        windows agree to sub-pixel level (``docs/matching.md``).

    Raises
    ------
    ConfigError
        A field is out of its range.
    """

    mode: str = "sgbm3way"
    block_size: int = 5
    min_disparity: int = 0
    num_disparities: int = 64
    p1: int | None = None
    p2: int | None = None
    uniqueness_ratio: int = 10
    speckle_window_size: int = 100
    speckle_range_px: int = 2
    disp12_max_diff: int = 1
    pre_filter_cap: int = 63
    texture_threshold: int = 10
    lr_check: bool = True
    lr_max_diff_px: float = 1.0
    exact_3way_roi: bool = False

    def __post_init__(self) -> None:
        if self.mode not in MATCHER_MODES:
            raise ConfigError(f"expected matcher mode one of {MATCHER_MODES}, got {self.mode!r}")
        low, high = (5, 255) if self.mode == "bm" else (1, 11)
        if not (low <= self.block_size <= high and self.block_size % 2 == 1):
            raise ConfigError(
                f"expected an odd block_size in [{low}, {high}] for mode {self.mode!r}, "
                f"got {self.block_size}"
            )
        if self.num_disparities <= 0 or self.num_disparities % 16:
            raise ConfigError(
                f"expected num_disparities a positive multiple of 16, got {self.num_disparities}"
            )
        if (self.p1 is None) != (self.p2 is None):
            raise ConfigError(f"expected p1 and p2 both set or both None, got {self.p1}, {self.p2}")
        if self.p1 is not None and not 0 <= self.p1 < self.p2:
            raise ConfigError(f"expected 0 <= p1 < p2, got p1={self.p1}, p2={self.p2}")
        self._check_range("uniqueness_ratio", 0, 100)
        self._check_range("speckle_window_size", 0, 10**6)
        self._check_range("speckle_range_px", 0, 4096)
        self._check_range("pre_filter_cap", 1, 63)
        self._check_range("texture_threshold", 0, 10**6)
        if self.disp12_max_diff < 1:
            raise ConfigError(
                "expected disp12_max_diff >= 1 (OpenCV 5.1 treats <= 0 as 1), "
                f"got {self.disp12_max_diff}"
            )
        if not (math.isfinite(self.lr_max_diff_px) and self.lr_max_diff_px > 0):
            raise ConfigError(f"expected lr_max_diff_px > 0, got {self.lr_max_diff_px}")

    def _check_range(self, name: str, low: int, high: int) -> None:
        value = getattr(self, name)
        if not low <= value <= high:
            raise ConfigError(f"expected {name} in [{low}, {high}], got {value}")

    @property
    def max_disparity(self) -> int:
        """Largest disparity searched, px: ``min_disparity + num_disparities - 1``."""
        return self.min_disparity + self.num_disparities - 1

    def penalties(self, channels: int = 1) -> tuple[int, int]:
        """SGBM penalties ``(P1, P2)`` for images with ``channels`` channels."""
        if self.p1 is not None:
            return self.p1, self.p2
        area = channels * self.block_size**2
        return 8 * area, 32 * area

    def with_range(self, min_disparity: int, num_disparities: int) -> MatcherConfig:
        """A copy with another disparity search range (e.g. from
        :func:`disparity_search_range`)."""
        return replace(self, min_disparity=min_disparity, num_disparities=num_disparities)


@dataclass(frozen=True)
class StereoMatch:
    """Result of :func:`match_stereo`.

    Attributes
    ----------
    disparity_px : numpy.ndarray
        ``(H, W)`` float32 left disparity in px, NaN where invalid or not matched.
    lr_difference_px : numpy.ndarray or None
        ``(H, W)`` float32 left minus right disparity at the matched right pixel
        (:func:`left_right_difference`, before the check removed pixels), NaN where either is
        invalid; ``None`` when ``lr_check`` is off.
    windows : tuple of Window
        The windows that were matched (one full-frame window without ROI), after merging;
        with ``window_ranges`` the left crops of the shifted crops.
    window_ranges : tuple of (int, int)
        ``(min_disparity, num_disparities)`` searched in each window (the configured range
        for unshifted windows); empty when nothing was matched.
    """

    disparity_px: np.ndarray
    lr_difference_px: np.ndarray | None
    windows: tuple[Window, ...]
    window_ranges: tuple[tuple[int, int], ...] = ()


def disparity_search_range(
    focal_px: float,
    baseline_m: float,
    min_depth_m: float,
    max_depth_m: float,
    *,
    doffs_px: float = 0.0,
    centre_shift_m: float = 0.0,
    margin_px: int = 2,
) -> tuple[int, int]:
    """Disparity search range that covers every depth in a working range.

    Parameters
    ----------
    focal_px : float
        Rectified focal length, px.
    baseline_m : float
        Stereo baseline (its magnitude), m.
    min_depth_m, max_depth_m : float
        Nearest and farthest depth Z of interest, m; ``max_depth_m`` may be ``inf``.
    doffs_px : float, optional
        Difference of the principal points' x, right minus left (Middlebury ``doffs``), px.
    centre_shift_m : float, optional
        Refraction virtual-centre shift Delta, m (``Z = f B / (d + doffs) - Delta``).
    margin_px : int, optional
        Extra disparities on both ends: pixels at the end of the search range get no sub-pixel
        refinement, and calibration error moves disparities slightly.

    Returns
    -------
    min_disparity : int
        Smallest disparity to search, px.
    num_disparities : int
        Number of disparities, a multiple of 16.

    Raises
    ------
    InputError
        A value is not finite and positive, ``min_depth_m >= max_depth_m``, the nearest depth
        lies behind the virtual centre, or ``margin_px`` is negative.

    Notes
    -----
    Depth and disparity are related by :math:`Z = f B / (d + d_o) - \\Delta`, so
    :math:`d(Z) = f B / (Z + \\Delta) - d_o`, with focal length :math:`f` (px), baseline
    :math:`B` (m), ``doffs`` :math:`d_o` (px) and virtual-centre shift :math:`\\Delta` (m).
    The range searched is :math:`[\\lfloor d(Z_{max}) \\rfloor - m,
    \\lceil d(Z_{min}) \\rceil + m]` with :math:`m` = ``margin_px``, rounded up to a multiple
    of 16 disparities. The matching cost grows with the number of disparities, so a tight
    working range makes matching faster as well as removing far-away distractors.
    """
    for name, value in (("focal_px", focal_px), ("baseline_m", baseline_m),
                        ("min_depth_m", min_depth_m)):
        if not (math.isfinite(value) and value > 0):
            raise InputError(f"expected {name} finite and > 0, got {value}")
    if not (max_depth_m > min_depth_m):
        raise InputError(
            f"expected max_depth_m > min_depth_m, got {max_depth_m} <= {min_depth_m}"
        )
    if not (math.isfinite(doffs_px) and math.isfinite(centre_shift_m)):
        raise InputError(f"expected finite doffs_px and centre_shift_m, got "
                         f"{doffs_px}, {centre_shift_m}")
    if min_depth_m + centre_shift_m <= 0:
        raise InputError(
            f"expected min_depth_m > -centre_shift_m = {-centre_shift_m} m, got {min_depth_m}"
        )
    if margin_px < 0:
        raise InputError(f"expected margin_px >= 0, got {margin_px}")
    fb = focal_px * baseline_m
    d_high = fb / (min_depth_m + centre_shift_m) - doffs_px
    d_low = -doffs_px
    if math.isfinite(max_depth_m):
        d_low += fb / (max_depth_m + centre_shift_m)
    min_disparity = math.floor(d_low) - margin_px
    span = math.ceil(d_high) + margin_px - min_disparity + 1
    return int(min_disparity), int(16 * math.ceil(span / 16))


def fixed_point_to_px(raw_int16: np.ndarray, *, min_disparity: int = 0) -> np.ndarray:
    """Convert OpenCV's x16 fixed-point disparity to float pixels (the only place that does).

    Parameters
    ----------
    raw_int16 : numpy.ndarray
        int16 disparity from ``StereoSGBM.compute`` / ``StereoBM.compute``, any shape.
    min_disparity : int, optional
        The matcher's ``minDisparity``; OpenCV marks invalid pixels with
        ``(min_disparity - 1) * 16``.

    Returns
    -------
    numpy.ndarray
        float32 disparity in px, same shape, NaN where ``raw < 16 * min_disparity``.

    Raises
    ------
    InputError
        The array is not int16.
    """
    raw = np.asarray(raw_int16)
    if raw.dtype != np.int16:
        raise InputError(f"expected an int16 fixed-point disparity, got dtype {raw.dtype}")
    disparity = raw.astype(np.float32) * np.float32(DISPARITY_STEP_PX)
    disparity[raw < 16 * min_disparity] = np.nan
    return disparity


def create_matcher(config: MatcherConfig, *, channels: int = 1) -> cv2.StereoMatcher:
    """Create the OpenCV matcher for ``config`` and images with ``channels`` channels.

    Raises
    ------
    InputError
        ``"bm"`` with colour images (StereoBM takes grey only).
    """
    if config.mode == "bm":
        if channels != 1:
            raise InputError(f"expected grey images for mode 'bm', got {channels} channels")
        matcher = cv2.StereoBM.create(config.num_disparities, config.block_size)
        matcher.setMinDisparity(config.min_disparity)
        matcher.setPreFilterCap(config.pre_filter_cap)
        matcher.setTextureThreshold(config.texture_threshold)
        matcher.setUniquenessRatio(config.uniqueness_ratio)
        matcher.setSpeckleWindowSize(config.speckle_window_size)
        matcher.setSpeckleRange(config.speckle_range_px)
        matcher.setDisp12MaxDiff(config.disp12_max_diff)
        return matcher
    p1, p2 = config.penalties(channels)
    return cv2.StereoSGBM.create(
        minDisparity=config.min_disparity,
        numDisparities=config.num_disparities,
        blockSize=config.block_size,
        P1=p1,
        P2=p2,
        disp12MaxDiff=config.disp12_max_diff,
        preFilterCap=config.pre_filter_cap,
        uniquenessRatio=config.uniqueness_ratio,
        speckleWindowSize=config.speckle_window_size,
        speckleRange=config.speckle_range_px,
        mode=_SGBM_MODES[config.mode],
    )


def _check_pair(left: np.ndarray, right: np.ndarray) -> int:
    """Validate a rectified pair; return its channel count."""
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            kind = getattr(image, "dtype", type(image).__name__)
            raise InputError(f"expected the {name} image as a uint8 array, got {kind}")
        if not (image.ndim == 2 or (image.ndim == 3 and image.shape[2] == 3)):
            raise InputError(
                f"expected the {name} image (H, W) grey or (H, W, 3), got shape {image.shape}; "
                "convert with cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)"
            )
    if left.shape != right.shape:
        raise InputError(
            f"expected left and right images of the same shape, got {left.shape} and {right.shape}"
        )
    return 1 if left.ndim == 2 else 3


def _evaluable(width: int, config: MatcherConfig) -> bool:
    """Whether OpenCV evaluates any column of an image ``width`` px wide.

    OpenCV leaves columns ``x < min_disparity + num_disparities`` (and, for a negative
    ``min_disparity``, the last ``-min_disparity`` columns) without a disparity, and fails on
    images that leave no column at all.
    """
    return width - max(config.min_disparity, 0) - config.num_disparities - config.block_size > 0


def _match_left(left: np.ndarray, right: np.ndarray, matcher, config: MatcherConfig) -> np.ndarray:
    if not _evaluable(left.shape[1], config):
        return np.full(left.shape[:2], np.nan, dtype=np.float32)
    raw = matcher.compute(np.ascontiguousarray(left), np.ascontiguousarray(right))
    return fixed_point_to_px(raw, min_disparity=config.min_disparity)


def _match_right(left: np.ndarray, right: np.ndarray, matcher, config: MatcherConfig) -> np.ndarray:
    """Right-image disparity (positive: right pixel x matches left x + d), mirrored pair."""
    flipped = _match_left(cv2.flip(right, 1), cv2.flip(left, 1), matcher, config)
    return np.ascontiguousarray(flipped[:, ::-1])


def left_right_difference(disp_left_px: np.ndarray, disp_right_px: np.ndarray) -> np.ndarray:
    """Left disparity minus the right disparity at the matched right pixel.

    Parameters
    ----------
    disp_left_px : numpy.ndarray
        ``(H, W)`` left disparity, px, NaN invalid.
    disp_right_px : numpy.ndarray
        ``(H, W)`` right disparity, px, positive convention: right pixel ``x`` matches left
        pixel ``x + d``; NaN invalid.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` float32 ``e(u, v) = d_L(u, v) - d_R(round(u - d_L(u, v)), v)``; NaN where
        either is invalid or the matched pixel lies outside the image.

    Raises
    ------
    InputError
        The maps are not 2-D arrays of the same shape.
    """
    left = np.asarray(disp_left_px, dtype=np.float32)
    right = np.asarray(disp_right_px, dtype=np.float32)
    if left.ndim != 2 or left.shape != right.shape:
        raise InputError(
            f"expected two (H, W) disparity maps of the same shape, got {left.shape} and "
            f"{right.shape}"
        )
    height, width = left.shape
    rows, cols = np.nonzero(np.isfinite(left))
    target_cols = np.rint(cols - left[rows, cols]).astype(np.int64)
    inside = (target_cols >= 0) & (target_cols < width)
    rows, cols, target_cols = rows[inside], cols[inside], target_cols[inside]
    difference = np.full((height, width), np.nan, dtype=np.float32)
    difference[rows, cols] = left[rows, cols] - right[rows, target_cols]
    return difference


def _match_window(
    left: np.ndarray,
    right: np.ndarray,
    window: Window,
    matcher,
    config: MatcherConfig,
    *,
    shift_px: int = 0,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Disparity (and left-right difference) of one crop window, in crop coordinates.

    The left crop is ``window``, the right crop the same window ``shift_px`` columns further
    left; ``config`` holds the crop's search range and the result is shifted back to
    ``d = u_left - u_right``. The left-right difference does not depend on the shift.
    """
    rows, cols = window.slices
    right_cols = slice(window.x0 - shift_px, window.x1 - shift_px)
    disparity = _match_left(left[rows, cols], right[rows, right_cols], matcher, config)
    if not config.lr_check:
        return disparity + np.float32(shift_px), None
    # Right pixels of the target match left pixels up to num_disparities further right, so
    # the mirrored matcher needs the window extended to the right by num_disparities.
    width = left.shape[1]
    x1_wide = min(window.x1 + config.num_disparities, width, width + shift_px)
    disparity_right = _match_right(
        left[rows, window.x0:x1_wide],
        right[rows, window.x0 - shift_px:x1_wide - shift_px],
        matcher,
        config,
    )
    padded = np.full(disparity_right.shape, np.nan, dtype=np.float32)
    padded[:, : window.width] = disparity
    difference = left_right_difference(padded, disparity_right)[:, : window.width]
    return disparity + np.float32(shift_px), difference


def match_stereo(
    left_gray: np.ndarray,
    right_gray: np.ndarray,
    config: MatcherConfig,
    *,
    windows: Iterable[Window] | None = None,
    window_ranges: Iterable[tuple[int, int] | None] | None = None,
) -> StereoMatch:
    """Match a rectified pair on the full frame or only inside crop windows.

    Parameters
    ----------
    left_gray, right_gray : numpy.ndarray
        Rectified images, ``(H, W)`` uint8 (``(H, W, 3)`` accepted by the SGBM modes, at up
        to twice the cost).
    config : MatcherConfig
        Matcher options and disparity search range.
    windows : iterable of Window, optional
        Crop windows from :func:`uwrange.stereo.roi.crop_window`; overlapping windows are merged
        first. ``None`` matches the full frame.
    window_ranges : iterable of (int, int) or None, optional
        Match *shifted crops*: one ``(min_disparity, num_disparities)`` per window (``None``
        items: the configured range), windows from ``crop_window(..., shifted=True)``.
        Overlapping windows are merged with the union of their ranges
        (:func:`uwrange.stereo.roi.merge_ranged_windows`). ``None`` (default): every window is
        matched unshifted with the configured range.

    Returns
    -------
    StereoMatch
        Disparity (NaN outside the windows and where invalid), the left-right difference
        and the matched windows with their ranges.

    Raises
    ------
    InputError
        Bad image arrays, a window outside the image, ``window_ranges`` without windows or of
        another length, a bad range, or (full frame) an image too narrow for the disparity
        search range.

    Notes
    -----
    A shifted crop pairs the left window :math:`[x_0, x_1)` with the right columns
    :math:`[x_0 - d_0, x_1 - d_0)` and searches crop disparities :math:`d' \\in [0, N)`;
    left pixel :math:`x` and right pixel :math:`x - d_0 - d'` then meet at the image
    disparity :math:`d = d_0 + d'`, which is what is returned. OpenCV's path aggregation
    starts at the first evaluated column :math:`x_0 + N`, the same image column as in an
    unshifted window :math:`d_0` columns wider, so with the same range the two agree inside
    the target (``docs/matching.md``: measured bit-identical on the synthetic pair).
    """
    channels = _check_pair(left_gray, right_gray)
    height, width = left_gray.shape[:2]
    if windows is None:
        if window_ranges is not None:
            raise InputError("expected windows with window_ranges, got windows=None; "
                             "pass the shifted crop windows too")
        if not _evaluable(width, config):
            raise InputError(
                f"expected an image wider than min_disparity + num_disparities + block_size = "
                f"{max(config.min_disparity, 0) + config.num_disparities + config.block_size} "
                f"px, got {width} px; narrow the disparity range (raise the minimum distance)"
            )
        windows = (Window(0, 0, width, height),)
    else:
        windows = tuple(windows)
        for window in windows:
            if not isinstance(window, Window) or not window.fits((width, height)):
                raise InputError(
                    f"expected windows inside the {width}x{height} image, got {window}"
                )
        if config.mode == "sgbm3way" and config.exact_3way_roi:
            windows = [Window(w.x0, 0, w.x1, height) for w in windows]
    if window_ranges is None:
        windows = merge_windows(windows)
        jobs = [(w, (config.min_disparity, config.num_disparities), 0) for w in windows]
    else:
        ranges = [(config.min_disparity, config.num_disparities) if r is None else r
                  for r in window_ranges]
        merged = merge_ranged_windows(windows, ranges, image_size_wh=(width, height))
        # Shifted by max(d0, 0): a negative range is matched unshifted (stereo/roi.py).
        jobs = [(w, r, max(r[0], 0)) for w, r in merged]
    matchers: dict[tuple[int, int], tuple[cv2.StereoMatcher, MatcherConfig]] = {}
    disparity = np.full((height, width), np.nan, dtype=np.float32)
    difference = np.full((height, width), np.nan, dtype=np.float32) if config.lr_check else None
    for window, (d0, n), shift_px in jobs:
        crop_range = (d0 - shift_px, n)
        if crop_range not in matchers:
            crop_config = config.with_range(*crop_range)
            matchers[crop_range] = (create_matcher(crop_config, channels=channels), crop_config)
        matcher, crop_config = matchers[crop_range]
        window_disparity, window_difference = _match_window(
            left_gray, right_gray, window, matcher, crop_config, shift_px=shift_px
        )
        disparity[window.slices] = window_disparity
        if difference is not None:
            difference[window.slices] = window_difference
    if difference is not None:
        with np.errstate(invalid="ignore"):
            disparity[np.abs(difference) > config.lr_max_diff_px] = np.nan
    return StereoMatch(
        disparity_px=disparity,
        lr_difference_px=difference,
        windows=tuple(w for w, _, _ in jobs),
        window_ranges=tuple(r for _, r, _ in jobs),
    )


def compute_disparity(
    left_gray: np.ndarray, right_gray: np.ndarray, config: MatcherConfig
) -> np.ndarray:
    """Full-frame disparity ``(H, W)`` float32 px, NaN invalid (see :func:`match_stereo`)."""
    return match_stereo(left_gray, right_gray, config).disparity_px


def estimate_disparity_range(
    left_gray: np.ndarray,
    right_gray: np.ndarray,
    mask: np.ndarray,
    config: MatcherConfig,
    *,
    scale: int = 4,
    margin_px: int | None = None,
    low_percentile: float = 2.0,
    high_percentile: float = 98.0,
    min_valid_px: int = 20,
    fallback_to_configured: bool = True,
) -> tuple[int, int] | None:
    """Disparity range of one target from a coarse match of a downscaled pair.

    Parameters
    ----------
    left_gray, right_gray : numpy.ndarray
        Rectified pair, ``(H, W)`` uint8 (or ``(H, W, 3)`` for SGBM modes).
    mask : numpy.ndarray
        ``(H, W)`` bool, the target's pixels in the rectified left image.
    config : MatcherConfig
        Matcher options; its range is the working range the result is clipped to.
    scale : int, optional
        Downscaling factor :math:`s` (1-16); the coarse match costs about :math:`1/s^3` of
        a full-resolution match of the same window (:math:`s^2` fewer pixels, :math:`s`
        fewer disparities).
    margin_px : int, optional
        Safety margin added on both ends, full-resolution px; default :math:`2 s + 8`.
    low_percentile, high_percentile : float, optional
        Robust ends of the coarse target disparities, percent.
    min_valid_px : int, optional
        Fewer valid coarse target pixels fall back to the configured range.
    fallback_to_configured : bool, optional
        When the coarse pass finds no usable disparity, return the configured range (True)
        or None (False: the caller may skip a target that is very likely unmatchable, e.g.
        a textureless false-positive blob, instead of matching it over the whole range).

    Returns
    -------
    tuple of int or None
        ``(min_disparity, num_disparities)``: the smallest disparity to search for this
        target (px) and the number of disparities, a multiple of 16, inside the configured
        range wherever it allows (never wider than it); None on failure when
        ``fallback_to_configured`` is False.

    Raises
    ------
    InputError
        Bad image arrays, a mask of another shape or without pixels, ``scale`` outside
        1-16, a negative ``margin_px``, percentiles not in ``0 <= low < high <= 100`` or
        ``min_valid_px < 1``.

    Notes
    -----
    Both images are reduced by :math:`s` with ``cv2.INTER_AREA`` and matched with the
    configured options over :math:`[\\lfloor d_0 / s \\rfloor, \\lceil (d_0 + N) / s \\rceil)`
    (:math:`N` rounded up to 16) in a shifted crop around the reduced target
    (margin :math:`64 / s`). With :math:`p_{lo}, p_{hi}` the percentiles of the valid coarse
    disparities in the reduced mask and :math:`m` the margin, the range is

    .. math::

        [\\lfloor s\\, p_{lo} - m \\rfloor,\\; \\lceil s\\, p_{hi} + m \\rceil]

    clipped to :math:`[d_0, d_0 + N)` and widened to a multiple of 16. A coarse disparity
    is good to about a coarse pixel, :math:`s` px at full resolution, hence :math:`m = 2s + 8`
    (the 8 px also keep the true disparities off the ends of the range, where OpenCV gives
    no sub-pixel refinement). Coarse disparities at either end of the coarse range are not
    used. Too few valid coarse pixels (textureless or tiny target): the configured range.
    """
    _check_pair(left_gray, right_gray)
    height, width = left_gray.shape[:2]
    target = np.asarray(mask, dtype=bool)
    if target.shape != (height, width):
        raise InputError(f"expected a mask of shape {(height, width)}, got {target.shape}")
    if not target.any():
        raise InputError("expected a target mask with at least one pixel, got an empty mask")
    if not (isinstance(scale, (int, np.integer)) and 1 <= scale <= 16):
        raise InputError(f"expected an integer scale in [1, 16], got {scale!r}")
    margin_px = 2 * scale + 8 if margin_px is None else margin_px
    if margin_px < 0:
        raise InputError(f"expected margin_px >= 0, got {margin_px}")
    if not 0.0 <= low_percentile < high_percentile <= 100.0:
        raise InputError(
            "expected percentiles 0 <= low < high <= 100, got "
            f"{low_percentile}, {high_percentile}"
        )
    if min_valid_px < 1:
        raise InputError(f"expected min_valid_px >= 1, got {min_valid_px}")
    configured = (config.min_disparity, config.num_disparities) if fallback_to_configured else None
    size = (width // scale, height // scale)
    if min(size) < 1:
        return configured
    small = [cv2.resize(im[: size[1] * scale, : size[0] * scale], size,
                        interpolation=cv2.INTER_AREA) for im in (left_gray, right_gray)]
    cover = cv2.resize(target[: size[1] * scale, : size[0] * scale].astype(np.float32), size,
                       interpolation=cv2.INTER_AREA)
    small_mask = cover >= 0.5
    if not small_mask.any():
        small_mask = cover > 0
    return estimate_disparity_range_reduced(
        small[0], small[1], small_mask, config, scale=scale, margin_px=margin_px,
        low_percentile=low_percentile, high_percentile=high_percentile,
        min_valid_px=min_valid_px, fallback_to_configured=fallback_to_configured)


def coarse_config(config: MatcherConfig, scale: int) -> MatcherConfig:
    """The matcher of a pair reduced by ``scale``: the same options over the range
    :math:`[\\lfloor d_0 / s \\rfloor, \\lceil (d_0 + N) / s \\rceil)` (widened to a multiple
    of 16), the speckle window shrunk by :math:`s^2` (it counts pixels), no exact-3-way crop.
    """
    low = math.floor(config.min_disparity / scale)
    span = math.ceil((config.min_disparity + config.num_disparities) / scale) - low
    return replace(config, min_disparity=low, num_disparities=16 * math.ceil(span / 16),
                   speckle_window_size=config.speckle_window_size // scale**2,
                   exact_3way_roi=False)


def estimate_disparity_range_reduced(
    left_small: np.ndarray,
    right_small: np.ndarray,
    mask_small: np.ndarray,
    config: MatcherConfig,
    *,
    scale: int,
    margin_px: int,
    low_percentile: float = 2.0,
    high_percentile: float = 98.0,
    min_valid_px: int = 20,
    fallback_to_configured: bool = True,
) -> tuple[int, int] | None:
    """:func:`estimate_disparity_range` on a pair already reduced by ``scale``.

    ``left_small``, ``right_small`` and ``mask_small`` are the ``1/scale``-size rectified
    images and target mask (e.g. :func:`uwrange.calib.remap.rectify_reduced`); the other
    parameters, the result and the method are those of :func:`estimate_disparity_range`.
    The coarse match keeps ``config.lr_check``: at 1/16 of the pixels the mirrored pass is
    cheap, and it is what rejects a textureless blob (a false positive of open water) instead
    of sending it to a full-resolution match.
    """
    configured = (config.min_disparity, config.num_disparities) if fallback_to_configured else None
    small_mask = np.asarray(mask_small, dtype=bool)
    size = (left_small.shape[1], left_small.shape[0])
    if not small_mask.any():
        return configured
    coarse = coarse_config(config, scale)
    box = cv2.boundingRect(small_mask.astype(np.uint8))
    try:
        window = crop_window(box, image_size_wh=size, min_disparity=coarse.min_disparity,
                             num_disparities=coarse.num_disparities,
                             margin_px=math.ceil(DEFAULT_MARGIN_PX / scale), shifted=True)
    except InputError:
        return configured  # the target lies where no right pixel can match it
    match = match_stereo(left_small, right_small, coarse, windows=[window], window_ranges=[None])
    values = match.disparity_px[small_mask]
    # Values at the ends of the coarse range are no measurement: OpenCV refines none there,
    # and a target outside the range or a flat region (all costs 0) lands there.
    values = values[(values > coarse.min_disparity) & (values < coarse.max_disparity)]
    found = range_of_coarse_values(values, config, scale=scale, margin_px=margin_px,
                                   low_percentile=low_percentile,
                                   high_percentile=high_percentile, min_valid_px=min_valid_px)
    return configured if found is None else found


def range_of_coarse_values(values_px: np.ndarray, config: MatcherConfig, *, scale: int,
                           margin_px: float, low_percentile: float = 2.0,
                           high_percentile: float = 98.0, min_valid_px: int = 20
                           ) -> tuple[int, int] | None:
    """The full-resolution range of a target from its coarse disparities.

    ``values_px`` are the target's coarse disparities (coarse px; NaN, and values at the ends
    of the coarse range, already dropped or NaN). The range holds ``scale`` times their
    ``low_percentile``-``high_percentile`` span with ``margin_px`` on each side
    (:func:`range_covering`); None when fewer than ``min_valid_px`` are valid or the span
    lies outside the working range.
    """
    values = np.asarray(values_px, dtype=np.float64)
    values = values[np.isfinite(values)]
    if values.size < min_valid_px:
        return None
    p_low, p_high = np.percentile(values, [low_percentile, high_percentile])
    return range_covering(scale * p_low, scale * p_high, config, margin_px=margin_px)


def range_covering(low_px: float, high_px: float, config: MatcherConfig, *,
                   margin_px: float) -> tuple[int, int] | None:
    """The SGBM range ``(first, count)`` that holds ``[low_px, high_px]`` with ``margin_px``
    on each side, inside the configured working range.

    ``count`` is a multiple of 16 (SGBM's) at most the configured one, and the range is moved
    back inside the working range where its rounding reaches past the end. None when the
    interval lies wholly outside the working range.
    """
    first = max(math.floor(low_px - margin_px), config.min_disparity)
    last = min(math.ceil(high_px + margin_px), config.max_disparity)
    if last < first:
        return None
    count = min(16 * math.ceil((last - first + 1) / 16), config.num_disparities)
    first = max(config.min_disparity, min(first, config.min_disparity + config.num_disparities
                                          - count))
    return int(first), int(count)


def estimate_disparity_noise_px(
    lr_difference_px: np.ndarray,
    mask: np.ndarray | None = None,
    *,
    max_abs_px: float = 1.0,
    floor_px: float = SUBPIXEL_FLOOR_PX,
    scale: float = LR_ERROR_SCALE,
    min_samples: int = 20,
) -> float:
    """Disparity noise (standard deviation, px) from left-right disagreement.

    Parameters
    ----------
    lr_difference_px : numpy.ndarray
        ``(H, W)`` left-right difference (:attr:`StereoMatch.lr_difference_px`).
    mask : numpy.ndarray, optional
        ``(H, W)`` bool, the target's pixels; ``None`` uses every pixel.
    max_abs_px : float, optional
        Differences larger than this are mismatches (removed by the check), not noise.
    floor_px : float, optional
        Lower bound for the sub-pixel error that both directions share and the
        disagreement cannot see (:data:`SUBPIXEL_FLOOR_PX`).
    scale : float, optional
        Ratio of the true disparity error to the left-right disagreement
        (:data:`LR_ERROR_SCALE`, measured).
    min_samples : int, optional
        Fewer usable differences give NaN (no estimate).

    Returns
    -------
    float
        :math:`\\sigma_d = \\max(k \\sqrt{\\overline{e^2} / 2},\\ \\sigma_{floor})`, or NaN
        (:math:`k` = ``scale``).

    Raises
    ------
    InputError
        Shapes differ or the map is not 2-D.

    Notes
    -----
    If the left and right disparities carried independent errors of standard deviation
    :math:`\\sigma_d`, their difference :math:`e = d_L - d_R` would have the mean square
    :math:`2\\sigma_d^2`. The two directions match the same image content, so part of the
    error (sub-pixel "pixel locking", blur) is common to both and invisible to :math:`e`:
    measured, the true RMS error (of pixels within 1 px of the truth) is 2.6-3.8 times
    :math:`\\sqrt{\\overline{e^2}/2}` on a synthetic pair with image noise of 0-40 grey
    levels and 2.9 times on Middlebury Cones (0.21 vs 0.072 px), hence :math:`k = 3`. The
    floor keeps the estimate from collapsing to OpenCV's 1/16 px quantisation on clean
    images; the estimate grows above it where the images are noisy or the match is
    ambiguous. Errors of neighbouring pixels are correlated
    (block support, path aggregation): this is a per-pixel noise level, not an error of a
    mean.
    """
    difference = np.asarray(lr_difference_px, dtype=np.float32)
    if difference.ndim != 2:
        raise InputError(f"expected an (H, W) difference map, got shape {difference.shape}")
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != difference.shape:
            raise InputError(
                f"expected a mask of shape {difference.shape}, got {mask.shape}"
            )
        difference = difference[mask]
    values = difference[np.isfinite(difference)].astype(np.float64)
    values = values[np.abs(values) <= max_abs_px]
    if values.size < min_samples:
        return math.nan
    return max(scale * math.sqrt(float(np.mean(values**2)) / 2.0), floor_px)


#: True disparity error / second-difference roughness, measured on the bundled truth (see
#: :func:`estimate_disparity_noise_from_roughness_px`).
ROUGHNESS_ERROR_SCALE = 1.0
_ROUGHNESS_SAMPLES = 20000


def estimate_disparity_noise_from_roughness_px(
    disparity_px: np.ndarray,
    mask: np.ndarray,
    *,
    lag_px: int = 5,
    max_abs_px: float = 2.0,
    floor_px: float = SUBPIXEL_FLOOR_PX,
    scale: float = ROUGHNESS_ERROR_SCALE,
    min_samples: int = 20,
    bbox: tuple[int, int, int, int] | None = None,
) -> float:
    """Disparity noise (standard deviation, px) from the roughness of the target's disparities.

    A cheap stand-in for :func:`estimate_disparity_noise_px` that needs no mirrored
    (right-to-left) SGBM pass.

    Parameters
    ----------
    disparity_px : numpy.ndarray
        ``(H, W)`` disparity, px, NaN invalid.
    mask : numpy.ndarray
        ``(H, W)`` bool, the target's pixels.
    lag_px : int, optional
        Pixel step :math:`\\ell` of the second differences; about the block size, so that
        the three disparities come from (mostly) different blocks.
    max_abs_px : float, optional
        Larger second differences are mismatches or edges, not noise.
    floor_px : float, optional
        Lower bound (:data:`SUBPIXEL_FLOOR_PX`).
    scale : float, optional
        True error / roughness ratio :math:`k` (:data:`ROUGHNESS_ERROR_SCALE`).
    min_samples : int, optional
        Fewer usable differences give NaN (no estimate).
    bbox : tuple of int, optional
        The mask's bounding box ``(x, y, w, h)`` exactly as ``cv2.boundingRect`` gives it,
        when the caller has it: saves a pass over the whole mask. None: computed here.

    Returns
    -------
    float
        :math:`\\sigma_d = \\max(k\\, 1.4826\\, \\mathrm{MAD}(e) / \\sqrt 6,\\ \\sigma_{floor})`,
        or NaN.

    Raises
    ------
    InputError
        Shapes differ, the maps are not 2-D, or ``lag_px < 1``.

    Notes
    -----
    Along rows and columns, the second difference
    :math:`e = d(x + \\ell) - 2 d(x) + d(x - \\ell)` of three target pixels removes the
    surface's own slope (a plane or a gently curved pipe); for independent errors of
    standard deviation :math:`\\sigma_d` it has variance :math:`6 \\sigma_d^2`. The median
    absolute deviation makes it robust to edges and mismatches.
    """
    disp = np.asarray(disparity_px, dtype=np.float32)
    target = np.asarray(mask, dtype=bool)
    if disp.ndim != 2 or target.shape != disp.shape:
        raise InputError(f"expected an (H, W) disparity map and a mask of the same shape, got "
                         f"{disp.shape} and {target.shape}")
    if lag_px < 1:
        raise InputError(f"expected lag_px >= 1, got {lag_px}")
    x, y, w, h = (cv2.boundingRect(np.ascontiguousarray(target).view(np.uint8))
                  if bbox is None else bbox)
    if w == 0:
        return math.nan
    box = (slice(y, y + h), slice(x, x + w))
    # Differences along every k-th row and every k-th column only: about _ROUGHNESS_SAMPLES
    # of them (a robust spread needs no more), so a large near target costs what a small
    # one does; only those rows and columns are read.
    k = max(1, (2 * w * h) // (2 * _ROUGHNESS_SAMPLES))
    parts = []
    if w > 2 * lag_px:
        rows = np.where(target[box][k // 2::k], disp[box][k // 2::k], np.nan)
        parts.append((rows[:, 2 * lag_px:] - 2 * rows[:, lag_px:-lag_px] + rows[:, :-2 * lag_px]).ravel())
    if h > 2 * lag_px:
        cols = np.where(target[box][:, k // 2::k], disp[box][:, k // 2::k], np.nan)
        parts.append((cols[2 * lag_px:] - 2 * cols[lag_px:-lag_px] + cols[:-2 * lag_px]).ravel())
    if not parts:
        return math.nan
    e = np.concatenate(parts)
    e = e[np.isfinite(e) & (np.abs(e) <= max_abs_px)]
    if e.size < min_samples:
        return math.nan
    mad = float(order_stats.median(np.abs(e - order_stats.median(e))))
    return max(scale * 1.4826 * mad / math.sqrt(6.0), floor_px)


def coarse_disparity(left_small: np.ndarray, right_small: np.ndarray, matcher: MatcherConfig,
                     scale: int, *, margin_px: int = 0,
                     box: tuple[int, int, int, int] | None = None) -> np.ndarray:
    """The coarse disparity of a whole 1/``scale``-size rectified pair, coarse px, NaN invalid.

    Parameters
    ----------
    left_small, right_small : numpy.ndarray
        The reduced rectified pair (``(h, w)`` uint8; e.g.
        :func:`uwrange.calib.remap.rectify_reduced`).
    matcher : MatcherConfig
        The full-resolution matcher; :func:`~uwrange.stereo.matching.coarse_config` gives its
        coarse version.
    scale : int
        The reduction :math:`s`.
    margin_px : int, optional
        Context of the one window, coarse px.
    box : tuple of int, optional
        ``(x, y, w, h)``, coarse px: match only this box (and ``margin_px`` around it); NaN
        elsewhere. Default the whole frame.

    Returns
    -------
    numpy.ndarray
        ``(h, w)`` float32; disparities at either end of the coarse range are no measurement
        and are NaN. All NaN when no right pixel can match the frame.
    """
    h, w = left_small.shape[:2]
    coarse = coarse_config(matcher, scale)
    try:
        window = crop_window(box or (0, 0, w, h), image_size_wh=(w, h),
                             min_disparity=coarse.min_disparity,
                             num_disparities=coarse.num_disparities, margin_px=margin_px, shifted=True)
    except InputError:
        return np.full((h, w), np.nan, np.float32)
    d = match_stereo(left_small, right_small, coarse, windows=[window],
                     window_ranges=[None]).disparity_px
    return np.where((d > coarse.min_disparity) & (d < coarse.max_disparity), d, np.nan
                    ).astype(np.float32)
