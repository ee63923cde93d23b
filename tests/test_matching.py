"""Tests for uwrange.stereo.matching: configuration, search range, fixed point, accuracy on a
synthetic pair with known disparity, and the ROI contract on synthetic and real data."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from uwrange.calib.rectification import RectifiedGeometry
from uwrange.errors import ConfigError, InputError
from uwrange.stereo.matching import (
    SUBPIXEL_FLOOR_PX,
    MatcherConfig,
    compute_disparity,
    create_matcher,
    disparity_search_range,
    estimate_disparity_noise_from_roughness_px,
    estimate_disparity_noise_px,
    estimate_disparity_range,
    fixed_point_to_px,
    left_right_difference,
    match_stereo,
)
from uwrange.stereo.ranging import measure_target
from uwrange.stereo.roi import Window, crop_window

SHARED = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"

# ---------------------------------------------------------------- synthetic pair


def _texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """Smooth random-dot texture, float32 grey levels 20..220."""
    dots = rng.random((height // 2, width // 2)).astype(np.float32)
    texture = cv2.resize(dots, (width, height), interpolation=cv2.INTER_CUBIC)
    texture = cv2.GaussianBlur(texture, (0, 0), 0.8)
    return 20 + 200 * (texture - texture.min()) / (texture.max() - texture.min())


def synthetic_pair(size_wh=(320, 240), box=(120, 80, 100, 80), target_px=24.25,
                   background_px=10.5, seed=0):
    """A fronto-parallel textured target in front of a textured background plane.

    The right image samples each surface at ``x + d`` (Middlebury convention: left ``x``
    matches right ``x - d``), with the target occluding the background. Returns
    ``(left, right, target_mask)``; the truth disparity is ``target_px`` inside the mask.
    """
    width, height = size_wh
    rng = np.random.default_rng(seed)
    background, target = _texture(rng, height, width), _texture(rng, height, width)
    x0, y0, w, h = box
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)

    def in_box(x):
        return (x >= x0) & (x < x0 + w) & (ys >= y0) & (ys < y0 + h)

    left = np.where(in_box(xs), target, background)
    shifted_t = cv2.remap(target, xs + target_px, ys, cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)
    shifted_b = cv2.remap(background, xs + background_px, ys, cv2.INTER_CUBIC,
                          borderMode=cv2.BORDER_REFLECT)
    right = np.where(in_box(xs + target_px), shifted_t, shifted_b)
    to_u8 = lambda a: np.clip(np.rint(a), 0, 255).astype(np.uint8)  # noqa: E731
    return to_u8(left), to_u8(right), in_box(xs)


@pytest.fixture(scope="module")
def pair():
    return synthetic_pair()


def _agreement(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(fraction of pixels identical incl. NaN == NaN, max |a - b| over both-valid)."""
    same = (a == b) | (np.isnan(a) & np.isnan(b))
    both = np.isfinite(a) & np.isfinite(b)
    return float(same.mean()), float(np.max(np.abs(a[both] - b[both]), initial=0.0))


# ---------------------------------------------------------------- configuration


def test_config_defaults_and_penalties():
    config = MatcherConfig()
    assert config.mode == "sgbm3way" and config.max_disparity == 63
    # P1 = 8 c b^2, P2 = 32 c b^2 with b = 5.
    assert config.penalties(1) == (200, 800)
    assert config.penalties(3) == (600, 2400)
    assert MatcherConfig(p1=10, p2=100).penalties(3) == (10, 100)
    ranged = config.with_range(-16, 96)
    assert (ranged.min_disparity, ranged.num_disparities, ranged.max_disparity) == (-16, 96, 79)


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(mode="fast"),
        dict(block_size=4),
        dict(block_size=13),
        dict(mode="bm", block_size=3),
        dict(num_disparities=40),
        dict(num_disparities=0),
        dict(p1=10),
        dict(p1=100, p2=100),
        dict(uniqueness_ratio=101),
        dict(speckle_window_size=-1),
        dict(speckle_range_px=-1),
        dict(pre_filter_cap=0),
        dict(texture_threshold=-1),
        dict(disp12_max_diff=0),
        dict(lr_max_diff_px=0.0),
        dict(lr_max_diff_px=math.nan),
    ],
)
def test_config_rejects_bad_values(kwargs):
    with pytest.raises(ConfigError, match="expected"):
        MatcherConfig(**kwargs)


def test_create_matcher_modes():
    assert isinstance(create_matcher(MatcherConfig(mode="bm", block_size=9)), cv2.StereoBM)
    sgbm = create_matcher(MatcherConfig(mode="hh", min_disparity=4), channels=3)
    assert sgbm.getMode() == cv2.STEREO_SGBM_MODE_HH and sgbm.getP1() == 600
    assert sgbm.getMinDisparity() == 4
    with pytest.raises(InputError, match="grey"):
        create_matcher(MatcherConfig(mode="bm", block_size=9), channels=3)


# ---------------------------------------------------------------- search range


def test_search_range_hand_values():
    # f B = 1200 * 0.06 = 72 px m: d(3 m) = 24, d(0.3 m) = 240; margins of 2 px give
    # [22, 242] = 221 disparities -> 224 (multiple of 16).
    assert disparity_search_range(1200.0, 0.06, 0.3, 3.0) == (22, 224)
    # Unbounded far range: d_min = -doffs = 0 -> -2.
    assert disparity_search_range(1200.0, 0.06, 0.5, math.inf, margin_px=0) == (0, 144 + 16)
    # doffs 10 px and Delta 2 mm: d(Z) = 72 / (Z + 0.002) - 10.
    lo, n = disparity_search_range(1200.0, 0.06, 0.5, 2.0, doffs_px=10.0, centre_shift_m=0.002,
                                   margin_px=0)
    assert lo == math.floor(72 / 2.002 - 10)  # 25
    high = math.ceil(72 / 0.502 - 10)  # 134
    assert n == 16 * math.ceil((high - lo + 1) / 16)


@pytest.mark.parametrize(
    "args, kwargs",
    [
        ((0.0, 0.06, 0.3, 3.0), {}),
        ((1200.0, -0.06, 0.3, 3.0), {}),
        ((1200.0, 0.06, 0.0, 3.0), {}),
        ((1200.0, 0.06, 3.0, 3.0), {}),
        ((1200.0, 0.06, 0.3, 3.0), dict(doffs_px=math.inf)),
        ((1200.0, 0.06, 0.3, 3.0), dict(centre_shift_m=-0.5)),
        ((1200.0, 0.06, 0.3, 3.0), dict(margin_px=-1)),
    ],
)
def test_search_range_errors(args, kwargs):
    with pytest.raises(InputError, match="expected"):
        disparity_search_range(*args, **kwargs)


# ---------------------------------------------------------------- fixed point


def test_fixed_point_to_px_hand_values():
    raw = np.array([-16, 0, 16, 24, 128], dtype=np.int16)
    out = fixed_point_to_px(raw)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, [np.nan, 0.0, 1.0, 1.5, 8.0])
    # minDisparity 8: OpenCV's invalid value is (8 - 1) * 16 = 112; anything below 128 is out
    # of the searched range.
    out = fixed_point_to_px(np.array([112, 127, 128, 136], dtype=np.int16), min_disparity=8)
    np.testing.assert_array_equal(out, [np.nan, np.nan, 8.0, 8.5])


def test_fixed_point_to_px_rejects_float():
    with pytest.raises(InputError, match="int16"):
        fixed_point_to_px(np.zeros(3, dtype=np.float32))


# ---------------------------------------------------------------- accuracy


@pytest.mark.parametrize("truth_px", [24.0, 24.25, 24.5, 24.75])
def test_subpixel_accuracy_on_synthetic_pair(truth_px):
    left, right, mask = synthetic_pair(target_px=truth_px)
    disparity = compute_disparity(left, right, MatcherConfig(num_disparities=48))
    core = np.zeros_like(mask)
    core[90:150, 130:210] = True  # the target minus a 10 px border (block + occlusion edge)
    error = disparity[core] - truth_px
    assert np.isfinite(error).mean() > 0.99
    # OpenCV's parabolic sub-pixel fit locks towards integers (measured: mean |error| 0.002
    # px at integer, up to 0.14 px at half-pixel disparities) and quantises to 1/16 px.
    assert abs(np.nanmedian(error)) <= 0.15
    assert np.nanmean(np.abs(error)) <= 0.2


def test_colour_input_matches(pair):
    left, right, mask = pair
    colour = [cv2.cvtColor(im, cv2.COLOR_GRAY2BGR) for im in (left, right)]
    disparity = compute_disparity(*colour, MatcherConfig(num_disparities=48, mode="sgbm"))
    # Same content in all channels: same target disparity to the sub-pixel tolerance above.
    assert abs(np.nanmedian(disparity[mask]) - 24.25) <= 0.15


# ---------------------------------------------------------------- left-right check


def test_left_right_difference_hand_values():
    left = np.array([[np.nan, 1.0, 2.0, 3.4]], dtype=np.float32)
    right = np.array([[2.0, 0.5, 9.0, 1.0]], dtype=np.float32)
    # u=1: 1 - right[0] = -1; u=2: 2 - right[0] = 0; u=3: round(3 - 3.4) = 0 -> 3.4 - 2.
    np.testing.assert_allclose(left_right_difference(left, right)[0], [np.nan, -1, 0, 1.4],
                               rtol=1e-6)
    # A match outside the image has no difference.
    out = left_right_difference(np.array([[5.0, np.nan]], np.float32), np.ones((1, 2), np.float32))
    assert np.isnan(out).all()
    with pytest.raises(InputError, match="same shape"):
        left_right_difference(np.zeros((2, 2)), np.zeros((2, 3)))


def test_lr_check_removes_inconsistent_pixels(pair):
    left, right, _ = pair
    checked = match_stereo(left, right, MatcherConfig(num_disparities=48, lr_max_diff_px=0.25))
    unchecked = match_stereo(left, right, MatcherConfig(num_disparities=48, lr_check=False))
    assert unchecked.lr_difference_px is None
    diff = checked.lr_difference_px
    assert np.all(np.isnan(checked.disparity_px[np.abs(np.nan_to_num(diff)) > 0.25]))
    kept = np.isfinite(checked.disparity_px)
    np.testing.assert_array_equal(checked.disparity_px[kept], unchecked.disparity_px[kept])
    # The check removes the occluded strip left of the target (about dt - db = 14 px wide).
    assert np.isfinite(unchecked.disparity_px).sum() > kept.sum()


def test_noise_estimate_recovers_known_sigma():
    rng = np.random.default_rng(3)
    sigma = 0.3
    # e = d_L - d_R with independent N(0, sigma^2) errors on both sides.
    diff = (rng.normal(0, sigma, (100, 100)) - rng.normal(0, sigma, (100, 100))).astype(np.float32)
    diff[0, :] = np.nan
    # |e| > 1 px (3.3 % of samples at sigma_e = 0.42) are cut as mismatches, which biases the
    # RMS low by about 6 %; the 10 000-sample RMS itself is good to about 1 %.
    assert estimate_disparity_noise_px(diff, max_abs_px=5.0, scale=1.0) == pytest.approx(
        sigma, rel=0.03)
    assert estimate_disparity_noise_px(diff, scale=1.0) == pytest.approx(sigma, rel=0.10)
    assert estimate_disparity_noise_px(diff, scale=3.0, max_abs_px=5.0) == pytest.approx(
        3 * sigma, rel=0.03)
    mask = np.zeros(diff.shape, bool)
    mask[1:3, :5] = True  # 10 samples < min_samples
    assert math.isnan(estimate_disparity_noise_px(diff, mask))
    assert estimate_disparity_noise_px(np.zeros((10, 10), np.float32)) == SUBPIXEL_FLOOR_PX
    with pytest.raises(InputError, match="shape"):
        estimate_disparity_noise_px(diff, mask[:5])
    with pytest.raises(InputError, match="difference map"):
        estimate_disparity_noise_px(np.zeros(5))


def test_roughness_noise_recovers_known_sigma_on_a_slanted_plane():
    # d = plane + N(0, sigma^2): the second difference d(x+l) - 2 d(x) + d(x-l) removes the
    # plane and has variance 6 sigma^2, so 1.4826 MAD / sqrt(6) is sigma (|e| <= 2 px keeps
    # 99.4 % of them at sigma_e = 0.73 px; the ~20 000 differences are good to about 2 %).
    rng = np.random.default_rng(5)
    sigma = 0.3
    yy, xx = np.mgrid[0:240, 0:320]
    disp = (30 + 0.05 * xx + 0.02 * yy + rng.normal(0, sigma, xx.shape)).astype(np.float32)
    mask = ((xx - 160) / 120.0) ** 2 + ((yy - 120) / 90.0) ** 2 <= 1
    est = estimate_disparity_noise_from_roughness_px(disp, mask, lag_px=5, floor_px=0.0)
    assert est == pytest.approx(sigma, rel=0.05)
    # The caller's box (cv2.boundingRect of the mask) gives the same number without the pass.
    box = tuple(int(v) for v in cv2.boundingRect(mask.astype(np.uint8)))
    assert estimate_disparity_noise_from_roughness_px(disp, mask, lag_px=5, floor_px=0.0,
                                                      bbox=box) == est
    # A noiseless plane reads the sub-pixel floor; an empty mask or too few pixels, NaN.
    plane = (30 + 0.05 * xx + 0.02 * yy).astype(np.float32)
    assert estimate_disparity_noise_from_roughness_px(plane, mask) == SUBPIXEL_FLOOR_PX
    assert math.isnan(estimate_disparity_noise_from_roughness_px(disp, np.zeros_like(mask)))
    small = np.zeros_like(mask)
    small[100:103, 100:108] = True  # narrower and lower than 2 lags: no difference at all
    assert math.isnan(estimate_disparity_noise_from_roughness_px(disp, small))
    with pytest.raises(InputError, match="same shape"):
        estimate_disparity_noise_from_roughness_px(disp, mask[:10])
    with pytest.raises(InputError, match="lag_px >= 1"):
        estimate_disparity_noise_from_roughness_px(disp, mask, lag_px=0)


def test_noise_estimate_tracks_true_error(pair):
    left, right, mask = pair
    rng = np.random.default_rng(5)
    config = MatcherConfig(num_disparities=48)
    noisy = [np.clip(im + rng.normal(0, 25, im.shape), 0, 255).astype(np.uint8)
             for im in (left, right)]
    clean = estimate_disparity_noise_px(match_stereo(left, right, config).lr_difference_px, mask)
    result = match_stereo(*noisy, config)
    dirty = estimate_disparity_noise_px(result.lr_difference_px, mask)
    error = result.disparity_px[mask] - 24.25
    true_rms = float(np.sqrt(np.mean(error[np.abs(error) < 1] ** 2)))  # measured 0.31 px
    assert clean == pytest.approx(SUBPIXEL_FLOOR_PX, abs=0.03)  # measured 0.115 px
    # Measured 0.25 px against a true RMS of 0.31 px; the scale k = 3 is calibrated on this
    # kind of data, so allow a factor 1.5 either way.
    assert true_rms / 1.5 <= dirty <= 1.5 * true_rms
    assert dirty > clean


# ---------------------------------------------------------------- input errors


def test_match_input_errors(pair):
    left, right, _ = pair
    config = MatcherConfig(num_disparities=48)
    with pytest.raises(InputError, match="uint8"):
        compute_disparity(left.astype(np.float32), right, config)
    with pytest.raises(InputError, match="uint8"):
        compute_disparity([[1]], right, config)
    with pytest.raises(InputError, match="grey or"):
        compute_disparity(left[..., None], right[..., None], config)
    with pytest.raises(InputError, match="same shape"):
        compute_disparity(left, right[:, :-1], config)
    with pytest.raises(InputError, match="wider"):
        compute_disparity(left[:, :50], right[:, :50], config)
    with pytest.raises(InputError, match="inside"):
        match_stereo(left, right, config, windows=[Window(0, 0, 400, 10)])
    with pytest.raises(InputError, match="inside"):
        match_stereo(left, right, config, windows=[(0, 0, 10, 10)])


def test_window_narrower_than_search_range_gives_nan(pair):
    left, right, _ = pair
    # OpenCV crashes on images narrower than the search range; the window is skipped and, as
    # in the full frame, these columns x < num_disparities have no disparity.
    out = match_stereo(left, right, MatcherConfig(num_disparities=48),
                       windows=[Window(0, 0, 40, 240)]).disparity_px
    assert np.isnan(out).all()


# ---------------------------------------------------------------- ROI contract


@pytest.mark.parametrize("mode", ["sgbm3way", "sgbm", "hh", "hh4"])
@pytest.mark.parametrize("lr_check", [False, True])
def test_roi_equals_full_frame_on_synthetic_pair(pair, mode, lr_check):
    left, right, mask = pair
    config = MatcherConfig(mode=mode, num_disparities=48, lr_check=lr_check)
    full = compute_disparity(left, right, config)
    window = crop_window((120, 80, 100, 80), image_size_wh=(320, 240), min_disparity=0,
                         num_disparities=48)
    result = match_stereo(left, right, config, windows=[window])
    assert result.windows == (window,)
    assert np.isnan(result.disparity_px[:, : window.x0]).all()  # nothing matched outside
    # Measured: bit-identical inside the target with the default 64 px margin in all modes.
    assert _agreement(full[mask], result.disparity_px[mask]) == (1.0, 0.0)


def test_roi_bm_agrees_on_synthetic_pair(pair):
    left, right, mask = pair
    config = MatcherConfig(mode="bm", block_size=9, num_disparities=48)
    full = compute_disparity(left, right, config)
    window = crop_window((120, 80, 100, 80), image_size_wh=(320, 240), min_disparity=0,
                         num_disparities=48)
    same, max_diff = _agreement(full[mask], match_stereo(
        left, right, config, windows=[window]).disparity_px[mask])
    # StereoBM: disparities equal where both are valid; measured 0.2 % of target pixels
    # change validity (BM's texture/uniqueness decisions near the crop), allow 1 %.
    assert max_diff == 0.0 and same >= 0.99


def test_two_targets_and_overlapping_windows(pair):
    left, right, _ = pair
    config = MatcherConfig(num_disparities=48, lr_check=False)
    full = compute_disparity(left, right, config)
    boxes = [(120, 80, 50, 80), (170, 80, 50, 80)]  # two halves of the target
    windows = [crop_window(b, image_size_wh=(320, 240), min_disparity=0, num_disparities=48)
               for b in boxes]
    result = match_stereo(left, right, config, windows=windows)
    assert len(result.windows) == 1  # merged
    for x, y, w, h in boxes:
        region = (slice(y, y + h), slice(x, x + w))
        assert _agreement(full[region], result.disparity_px[region]) == (1.0, 0.0)


def _middlebury_pairs():
    pairs = [(SHARED / "middlebury2006" / name / "left.png",
              SHARED / "middlebury2006" / name / "right.png",
              SHARED / "middlebury2006" / name / "true_disp.png")
             for name in ("Aloe", "Baby", "Bowling")]
    cones = SHARED / "middlebury2003-cones"
    pairs.append((cones / "Cones_LEFT.tif", cones / "Cones_RIGHT.tif", cones / "Cones_LEFT_GT.tif"))
    return pairs


@pytest.fixture(scope="module", params=_middlebury_pairs(), ids=lambda p: p[0].parent.name)
def real_pair(request):
    paths = request.param
    if not all(p.exists() for p in paths):
        pytest.skip(f"shared data {paths[0].parent} not present")
    left, right = (cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths[:2])
    truth = cv2.imread(str(paths[2]), cv2.IMREAD_UNCHANGED)
    truth = (truth[..., 0] if truth.ndim == 3 else truth).astype(np.float32)
    # Target: the largest connected region of the nearest quarter of known disparities (it
    # crosses occlusion boundaries), plus its bounding box.
    near = (truth >= np.percentile(truth[truth > 0], 75)).astype(np.uint8)
    _, labels, stats, _ = cv2.connectedComponentsWithStats(near)
    best = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    return left, right, labels == best, tuple(int(v) for v in stats[best, :4])


def _roi_vs_full(real_pair, config, margin_px):
    left, right, mask, box = real_pair
    height, width = left.shape
    window = crop_window(box, image_size_wh=(width, height), min_disparity=config.min_disparity,
                         num_disparities=config.num_disparities, margin_px=margin_px)
    full = compute_disparity(left, right, config)[mask]
    roi = match_stereo(left, right, config, windows=[window]).disparity_px[mask]
    return full, roi


@pytest.mark.parametrize("mode", ["sgbm", "hh", "hh4"])
def test_roi_contract_on_middlebury(real_pair, mode):
    config = MatcherConfig(mode=mode, num_disparities=96)
    full, roi = _roi_vs_full(real_pair, config, margin_px=64)
    same, max_diff = _agreement(full, roi)
    # Measured with the default 64 px margin on these four pairs: at most 0.6 % of target
    # pixels differ, by at most 0.19 px (path costs entering through the window edge).
    assert same >= 0.99 and max_diff <= 0.25
    # The target distance (median disparity) agrees to 0.1 %.
    assert np.nanmedian(roi) == pytest.approx(np.nanmedian(full), rel=1e-3)


def test_roi_contract_bit_identical_with_128px_margin(real_pair):
    config = MatcherConfig(mode="sgbm", num_disparities=96)
    full, roi = _roi_vs_full(real_pair, config, margin_px=128)
    assert _agreement(full, roi) == (1.0, 0.0)  # measured: identical on all four pairs


def test_roi_contract_3way_exact_full_height(real_pair):
    config = MatcherConfig(num_disparities=96, exact_3way_roi=True)
    full, roi = _roi_vs_full(real_pair, config, margin_px=64)
    same, max_diff = _agreement(full, roi)
    # Full-height strips reproduce OpenCV's 3-way row stripes; measured: identical except
    # 0.01 % of one pair's target pixels, by 1/16 px.
    assert same >= 0.999 and max_diff <= 0.0625


def test_roi_contract_3way_compact(real_pair):
    config = MatcherConfig(num_disparities=96)
    full, roi = _roi_vs_full(real_pair, config, margin_px=64)
    both = np.isfinite(full) & np.isfinite(roi)
    # Compact windows change OpenCV's 3-way row stripes (4 per image, each restarting the
    # vertical pass): measured up to 40 % of pixels of a textureless target differ, but at
    # most 2.1 % by more than 0.25 px and at most 0.2 % change validity.
    assert np.mean(np.abs(full[both] - roi[both]) > 0.25) <= 0.05
    assert np.mean(np.isfinite(full) != np.isfinite(roi)) <= 0.01
    assert np.nanmedian(roi) == pytest.approx(np.nanmedian(full), rel=1e-3)


# ---------------------------------------------------------------- end to end with ranging


def test_synthetic_pair_ranges_to_known_depth(pair):
    left, right, mask = pair
    geometry = RectifiedGeometry(focal_px=800.0, cx=160.0, cy=120.0, baseline_m=0.1)
    config = MatcherConfig(num_disparities=48)
    window = crop_window((120, 80, 100, 80), image_size_wh=(320, 240), min_disparity=0,
                         num_disparities=48)
    result = match_stereo(left, right, config, windows=[window])
    noise = estimate_disparity_noise_px(result.lr_difference_px, mask)
    target = measure_target(result.disparity_px, mask, geometry, disparity_noise_px=noise)
    truth_m = 800.0 * 0.1 / 24.25  # 3.299 m
    # 0.15 px of sub-pixel bias at d = 24.25 px is 0.6 % of depth.
    assert target.depth_m == pytest.approx(truth_m, rel=0.006)
    assert target.reliable and target.valid_fraction > 0.95
    # The error bar covers the actual error.
    assert abs(target.depth_m - truth_m) <= 3 * target.uncertainty_m


# ---------------------------------------------------------------- shifted crops, coarse range

BOX = (120, 80, 100, 80)  # the synthetic target's box


@pytest.mark.parametrize("mode", ["sgbm3way", "sgbm", "hh", "hh4"])
@pytest.mark.parametrize("lr_check", [False, True])
@pytest.mark.parametrize("d0, n", [(8, 32), (16, 16)])
def test_shifted_crop_reproduces_windowed_match(pair, mode, lr_check, d0, n):
    left, right, mask = pair
    kwargs = dict(image_size_wh=(320, 240), min_disparity=d0, num_disparities=n)
    plain, shifted = crop_window(BOX, **kwargs), crop_window(BOX, **kwargs, shifted=True)
    assert shifted.x0 == plain.x0 + d0  # d0 columns saved on the left
    # With OpenCV's internal left-right check off (disp12MaxDiff huge) the shifted crop is
    # bit-identical to the unshifted window, disparity and left-right difference alike.
    exact = MatcherConfig(mode=mode, min_disparity=d0, num_disparities=n, lr_check=lr_check,
                          disp12_max_diff=1000)
    a = match_stereo(left, right, exact, windows=[plain])
    b = match_stereo(left, right, exact, windows=[shifted], window_ranges=[None])
    assert b.window_ranges == ((d0, n),) and b.windows == (shifted,)
    assert _agreement(a.disparity_px[mask], b.disparity_px[mask]) == (1.0, 0.0)
    if lr_check:
        assert _agreement(a.lr_difference_px[mask], b.lr_difference_px[mask]) == (1.0, 0.0)
    # Default disp12MaxDiff = 1: OpenCV's pseudo right disparity decides a few occlusion-edge
    # pixels differently. Measured on this pair: at most 0.25 % of target pixels differ, by
    # at most 1/16 px (SGBM, 3-way) or 0.625 px (HH, HH4); allow 0.5 % and 1 px.
    config = replace(exact, disp12_max_diff=1)
    a = match_stereo(left, right, config, windows=[plain]).disparity_px[mask]
    b = match_stereo(left, right, config, windows=[shifted], window_ranges=[None]).disparity_px
    same, max_diff = _agreement(a, b[mask])
    assert same >= 0.995 and max_diff <= 1.0
    assert np.nanmedian(b[mask]) == np.nanmedian(a)


def test_shifted_crop_errors(pair):
    left, right, _ = pair
    config = MatcherConfig(num_disparities=48)
    with pytest.raises(InputError, match="expected windows with window_ranges"):
        match_stereo(left, right, config, window_ranges=[(0, 16)])
    with pytest.raises(InputError, match="one range per window"):
        match_stereo(left, right, config, windows=[Window(0, 0, 100, 100)], window_ranges=[])
    with pytest.raises(InputError, match="multiple of 16"):
        match_stereo(left, right, config, windows=[Window(0, 0, 100, 100)],
                     window_ranges=[(0, 20)])


@pytest.fixture(scope="module")
def wide_pair():
    """640 x 480 pair, target at 60.25 px over a background at 20.5 px."""
    return synthetic_pair(size_wh=(640, 480), box=(300, 180, 160, 120), target_px=60.25,
                          background_px=20.5, seed=1)


def test_coarse_range_contains_truth_and_keeps_the_median(wide_pair):
    left, right, mask = wide_pair
    config = MatcherConfig(min_disparity=4, num_disparities=192)
    d0, n = estimate_disparity_range(left, right, mask, config)
    # Measured (4, 80): the 2nd percentile sees the occluded background strip at the target's
    # left edge (20.5 px); the range must contain the target (60.25 px) with the margin of
    # 2 s + 8 = 16 px on the near side and stay inside the configured range.
    assert n % 16 == 0 and config.min_disparity <= d0 and d0 + n <= 4 + 192
    assert d0 <= 60.25 - 16 and d0 + n - 1 >= 60.25 + 16
    assert n <= 96  # at most half of the configured 192 disparities
    full = match_stereo(left, right, config).disparity_px
    window = crop_window((300, 180, 160, 120), image_size_wh=(640, 480), min_disparity=d0,
                         num_disparities=n, shifted=True)
    roi = match_stereo(left, right, config, windows=[window], window_ranges=[(d0, n)])
    # The narrower range changes SGBM's path costs, so pixels may differ; the target's median
    # disparity (its distance) must agree to 0.1 % (measured: identical, 60.1875 px).
    assert np.nanmedian(roi.disparity_px[mask]) == pytest.approx(np.nanmedian(full[mask]),
                                                                 rel=1e-3)
    assert np.isfinite(roi.disparity_px[mask]).mean() >= 0.95  # measured 0.99


def test_coarse_range_falls_back_without_texture(wide_pair):
    left, right, mask = wide_pair
    config = MatcherConfig(min_disparity=4, num_disparities=192)
    flat = np.full_like(left, 128)
    # No texture: every cost is 0 and OpenCV returns the first disparity of the range, which
    # is not used, so the configured range comes back.
    assert estimate_disparity_range(flat, flat, mask, config) == (4, 192)
    # the pipeline asks for None instead, and then skips the (unmatchable) target
    assert estimate_disparity_range(flat, flat, mask, config, fallback_to_configured=False) is None
    # Fewer valid coarse pixels than min_valid_px (the reduced target has 40 x 30 px).
    assert estimate_disparity_range(left, right, mask, config, min_valid_px=5000) == (4, 192)
    # A target thinner than a coarse pixel's majority still gives a range (from any coverage).
    thin = np.zeros_like(mask)
    thin[200:202, 320:330] = True
    d0, n = estimate_disparity_range(left, right, thin, config, min_valid_px=1)
    assert 4 <= d0 and d0 + n <= 196 and n % 16 == 0


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(scale=0), "scale"),
        (dict(scale=2.0), "scale"),
        (dict(margin_px=-1), "margin_px"),
        (dict(low_percentile=50.0, high_percentile=50.0), "percentiles"),
        (dict(min_valid_px=0), "min_valid_px"),
    ],
)
def test_coarse_range_errors(wide_pair, kwargs, match):
    left, right, mask = wide_pair
    with pytest.raises(InputError, match=match):
        estimate_disparity_range(left, right, mask, MatcherConfig(), **kwargs)


def test_coarse_range_mask_errors(wide_pair):
    left, right, mask = wide_pair
    with pytest.raises(InputError, match="shape"):
        estimate_disparity_range(left, right, mask[:10], MatcherConfig())
    with pytest.raises(InputError, match="empty"):
        estimate_disparity_range(left, right, np.zeros_like(mask), MatcherConfig())
    with pytest.raises(InputError, match="uint8"):
        estimate_disparity_range(left.astype(float), right, mask, MatcherConfig())
