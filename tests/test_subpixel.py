"""Sub-pixel refinement (stereo/subpixel.py): known shifts, reduced initial matches, the bundled truth."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.stereo.subpixel import (
    median_band,
    refine_disparity,
    refine_target,
    upsample_disparity,
)

H, W = 240, 320


def _pair(true_px: float, seed: int = 0, noise_dn: float = 1.5):
    """A blurred random texture and its copy shifted by ``true_px`` (right = left moved left).

    ``I_R(x) = T(x + 60 + d)`` and ``I_L(x) = T(x + 60)``, so ``I_L(x) = I_R(x - d)``: the
    disparity is ``d`` everywhere. The shift is made by bicubic resampling of a texture
    blurred with sigma 1.2 px (band-limited: the resampling itself is exact to ~0.002 px).
    """
    rng = np.random.default_rng(seed)
    tex = cv2.GaussianBlur(rng.normal(128, 40, (H, W + 200)).astype(np.float32), (0, 0), 1.2)
    ys = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).copy()
    xs = np.broadcast_to(np.arange(W, dtype=np.float32)[None, :] + 60, (H, W)).copy()
    left = tex[:, 60:60 + W]
    right = cv2.remap(tex, xs + np.float32(true_px), ys, cv2.INTER_CUBIC)
    noisy = [np.clip(im + rng.normal(0, noise_dn, im.shape), 0, 255).astype(np.uint8)
             for im in (left, right)]
    mask = np.zeros((H, W), bool)
    mask[40:200, 80:300] = True
    return noisy[0], noisy[1], mask


@pytest.mark.parametrize("true_px", [20.0, 20.25, 20.5, 20.75])
def test_recovers_a_fractional_shift_from_the_nearest_integer(true_px):
    """SGBM's parabola locks to integers (docs/measure.md: -0.04..+0.11 px by fraction on the
    bundled scenes); the re-fit from the rounded disparity is unbiased to 0.01 px (median)
    with 1.5 DN of noise; per-pixel |error| about 0.04 px (7 x 7 blocks)."""
    gl, gr, mask = _pair(true_px)
    d0 = np.full((H, W), float(round(true_px)), np.float32)
    res = refine_disparity(gl, gr, d0, mask)
    err = res.disparity_px[mask] - true_px
    assert abs(np.median(err)) < 0.01
    assert np.mean(np.abs(err)) < 0.06
    assert res.converged_fraction > 0.95
    # Outside the mask nothing changes.
    assert np.array_equal(res.disparity_px[~mask], d0[~mask])


def test_a_half_resolution_match_refines_to_the_full_resolution_answer():
    """An initial map from a half-size match (values x 2, 2 x 2 blocks: up to 0.5 px off)
    converges in 5 iterations to within 0.01 px of the truth."""
    true_px = 20.3
    gl, gr, mask = _pair(true_px, seed=1)
    half = np.full((H // 2, W // 2), 10.0, np.float32)
    half[::2] = 10.4  # a rough half-size map: 20.0 / 20.8 after doubling
    d0 = upsample_disparity(half, 2, (H, W))
    assert d0.shape == (H, W) and set(np.unique(d0)) == {20.0, np.float32(20.8)}
    res = refine_disparity(gl, gr, d0, mask, iterations=5)
    assert abs(np.median(res.disparity_px[mask]) - true_px) < 0.01


def test_untextured_blocks_keep_the_initial_disparity():
    flat = np.full((H, W), 100, np.uint8)
    mask = np.zeros((H, W), bool)
    mask[50:100, 50:100] = True
    d0 = np.full((H, W), 12.25, np.float32)
    res = refine_disparity(flat, flat, d0, mask)
    assert np.array_equal(res.disparity_px, d0)
    assert not res.converged.any() and res.converged_fraction == 0.0


def test_nan_and_empty_masks_are_left_alone():
    gl, gr, mask = _pair(20.0)
    d0 = np.full((H, W), np.nan, np.float32)
    res = refine_disparity(gl, gr, d0, mask)
    assert np.all(np.isnan(res.disparity_px)) and res.initial_px == 0
    res = refine_disparity(gl, gr, np.zeros((H, W), np.float32), np.zeros((H, W), bool))
    assert res.window == (0, 0, 0, 0)


def test_the_update_is_clamped_to_max_update():
    """A 3 px wrong start is not pulled more than ``max_update_px`` (a wrong match stays wrong
    rather than locking onto a neighbouring texture period)."""
    gl, gr, mask = _pair(20.0)
    d0 = np.full((H, W), 23.0, np.float32)
    res = refine_disparity(gl, gr, d0, mask, max_update_px=0.5)
    assert np.all(np.abs(res.disparity_px[mask] - 23.0) <= 0.5 + 1e-6)


def test_refining_the_median_band_gives_the_median_of_refining_everything():
    """A slanted plane (disparity 20-40 px across the target, fraction locked to integers):
    refining the band of :func:`median_band` only, with the whole target as support, gives
    the same median as refining every pixel (to 0.002 px), at a fraction of the pixels."""
    rng = np.random.default_rng(3)
    tex = cv2.GaussianBlur(rng.normal(128, 40, (H, W + 200)).astype(np.float32), (0, 0), 1.2)
    cols = np.arange(W, dtype=np.float32)
    true = np.broadcast_to(20.0 + 20.0 * cols / W, (H, W)).astype(np.float32)
    ys = np.broadcast_to(np.arange(H, dtype=np.float32)[:, None], (H, W)).copy()
    # I_R(x - d(x)) = I_L(x) for the slanted map: sample the right image by inverting x - d(x).
    xr = cols - true[0]
    right_x = np.interp(cols, xr, cols)  # left column that lands on right column x
    right = cv2.remap(tex, np.broadcast_to(right_x + 60, (H, W)).astype(np.float32), ys,
                      cv2.INTER_CUBIC)
    gl = np.clip(tex[:, 60:60 + W], 0, 255).astype(np.uint8)
    gr = np.clip(right, 0, 255).astype(np.uint8)
    mask = np.zeros((H, W), bool)
    mask[30:210, 60:300] = True
    locked = np.round(true).astype(np.float32)
    everything = refine_disparity(gl, gr, locked, mask).disparity_px
    band = median_band(locked, mask)
    assert 0.05 < band.sum() / mask.sum() < 0.6
    part = locked.copy()
    res = refine_target(gl, gr, part, mask)
    assert res.initial_px == band.sum()
    assert abs(np.median(part[mask]) - np.median(everything[mask])) < 0.002
    assert abs(np.median(part[mask]) - np.median(true[mask])) < 0.02


def test_bad_arguments_are_refused():
    gl, gr, mask = _pair(20.0)
    d0 = np.full((H, W), 20.0, np.float32)
    with pytest.raises(InputError, match="one shape"):
        refine_disparity(gl, gr[:-1], d0, mask)
    with pytest.raises(InputError, match="block_size_px"):
        refine_disparity(gl, gr, d0, mask, block_size_px=4)
    with pytest.raises(InputError, match="iterations"):
        refine_disparity(gl, gr, d0, mask, iterations=0)
    with pytest.raises(InputError, match="max_update_px"):
        refine_disparity(gl, gr, d0, mask, max_update_px=0.0)
    with pytest.raises(InputError, match="min_texture"):
        refine_disparity(gl, gr, d0, mask, min_texture=-1.0)
    with pytest.raises(InputError, match="float32 array"):
        refine_disparity(gl, gr, d0.astype(np.float64), mask, in_place=True)
    with pytest.raises(InputError, match="disparity map"):
        upsample_disparity(np.zeros(5), 2, (10, 10))
    with pytest.raises(InputError, match="scale"):
        upsample_disparity(np.zeros((5, 5)), 0, (10, 10))
    with pytest.raises(InputError, match="full shape"):
        upsample_disparity(np.zeros((5, 5)), 2, (9, 10))
    with pytest.raises(InputError, match="one shape"):
        median_band(d0, mask[:-1])


def test_run_config_options_of_the_refinement_and_the_triangulation(tmp_path):
    """``matcher.subpixel`` (true/false/auto) and ``raytrace`` are read from the run config,
    typed; auto re-fits exactly when the calibration has its ports."""
    from uwrange.calib.water_models import derive_water_calibration
    from uwrange.errors import ConfigError
    from uwrange.optics.refraction import FlatPort
    from uwrange.pipeline.config import RunConfig, load_run_config
    from uwrange.pipeline.request import MeasureRequest
    from uwrange.pipeline.run import Pipeline
    from uwrange.synth.rig import default_rig
    from uwrange.synth.truth import truth_air_calibration

    assert RunConfig().matcher.subpixel is None and RunConfig().raytrace is True
    path = tmp_path / "uwrange.yaml"
    path.write_text("raytrace: false\nmatcher:\n  subpixel: true\n")
    config = load_run_config(path)
    assert config.raytrace is False and config.matcher.subpixel is True
    path.write_text("matcher:\n  subpixel: auto\n")
    assert load_run_config(path).matcher.subpixel is None
    path.write_text("raytrace: 1\n")
    with pytest.raises(ConfigError, match="true/false for 'raytrace'"):
        load_run_config(path)
    path.write_text("matcher:\n  subpixel: yes please\n")
    with pytest.raises(ConfigError, match="true/false/auto for matcher.subpixel"):
        load_run_config(path)
    air = truth_air_calibration(default_rig(medium_index=1.0))
    ported = derive_water_calibration(air, model="radial", water_index=1.34,
                                      port=FlatPort(0.005, 0.008, 1.52))
    plain = Pipeline(air, RunConfig())
    assert plain.triangulator is None and plain.subpixel is False
    exact = Pipeline(ported, RunConfig())
    assert exact.triangulator is not None and exact.subpixel is True
    assert exact.error_model.disparity_bias_px < plain.error_model.disparity_bias_px + 1e-12
    off = Pipeline(ported, RunConfig(raytrace=False))
    assert off.triangulator is None and off.subpixel is False


@pytest.mark.slow
def test_pipeline_refit_removes_the_pixel_locking_of_a_far_bundled_target():
    """water_3.00 (27.7 px), truth mask, the renderer's calibration: SGBM's median disparity
    is 0.17 px off the truth correspondence's on the same pixels (0.6 % of depth); with
    ``matcher.subpixel`` it is within 0.05 px (measured 0.033 px)."""
    from pathlib import Path

    from conftest import CALIB_DATA, require

    from uwrange.bench.rectified_truth import rectified_truth
    from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
    from uwrange.io.images import read_image
    from uwrange.pipeline.config import MatchOptions, RunConfig
    from uwrange.pipeline.request import MeasureRequest
    from uwrange.pipeline.run import Pipeline, TargetSource

    folder = require(CALIB_DATA / "scenes" / "water_3.00")
    truth = read_truth(folder)
    rig = rig_from_truth(truth)
    calib = truth_calibration(rig)
    depth = cv2.imread(str(Path(folder) / "depth.png"), cv2.IMREAD_UNCHANGED) * 1e-4
    depth[depth == 0] = np.nan
    ids = cv2.imread(str(Path(folder) / "ids.png"), cv2.IMREAD_UNCHANGED)
    left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
    source = TargetSource(kind="mask", mask_path=folder / "target_mask.png")
    errors = {}
    for on in (False, True):
        pipe = Pipeline(calib, RunConfig(matcher=MatchOptions(subpixel=on)))
        res = pipe.measure_pair(left, right, MeasureRequest(source=source))
        true_d = rectified_truth(depth, rig, calib, pipe.rectification, object_ids=ids).disparity_px
        m = res.target_masks[0] & np.isfinite(res.disparity_px) & np.isfinite(true_d)
        errors[on] = float(np.median(res.disparity_px[m]) - np.median(true_d[m]))
    assert abs(errors[False]) > 0.1
    assert abs(errors[True]) < 0.05
