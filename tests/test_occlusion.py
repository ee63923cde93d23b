"""The half-occluded left flank of a near target (uwrange.stereo.occlusion) and the median
that counts it (uwrange.stereo.ranging.measure_target)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uwrange.calib.rectification import RectifiedGeometry
from uwrange.stereo.occlusion import half_occluded_px, median_level
from uwrange.stereo.ranging import interval_median, measure_target

from conftest import CALIB_DATA, require

GEOMETRY = RectifiedGeometry(focal_px=800.0, cx=160.0, cy=120.0, baseline_m=0.1)


def _pipe(strip_px: int, *, width_px: int = 200, rows: int = 60):
    """A vertical pipe of radius 0.05 m with its axis at 0.35 m, across ``width_px`` columns
    of a 320 x 240 disparity map (rows 90-149): per column the depth of its front surface,
    Z(x) = Z_c - sqrt(r^2 - x^2); the leftmost ``strip_px`` columns unmatched (NaN)."""
    h, w = 240, 320
    x0 = (w - width_px) // 2
    r, zc = 0.05, 0.35
    x = (np.arange(width_px) + 0.5) / width_px * 2 * r - r
    z = zc - np.sqrt(r * r - x * x)
    disp = np.full((h, w), np.nan, np.float32)
    mask = np.zeros((h, w), bool)
    mask[90:90 + rows, x0:x0 + width_px] = True
    disp[90:90 + rows, x0:x0 + width_px] = (GEOMETRY.focal_px * GEOMETRY.baseline_m / z)
    truth = float(np.median(np.broadcast_to(z, (rows, width_px))))
    disp[90:90 + rows, x0:x0 + strip_px] = np.nan
    return disp, mask, truth


def _box(disp, mask):
    valid = mask & np.isfinite(disp)
    depth = np.where(valid, GEOMETRY.focal_px * GEOMETRY.baseline_m / disp, np.nan)
    return valid, depth


def test_a_receding_left_strip_is_counted_whole():
    disp, mask, _ = _pipe(12)
    valid, depth = _box(disp, mask)
    median = float(np.nanmedian(depth[valid]))
    assert half_occluded_px(mask, valid, depth, median, 200.0) == 60 * 12


def test_strips_that_are_not_a_half_occlusion_are_not_counted():
    disp, mask, _ = _pipe(12)
    valid, depth = _box(disp, mask)
    median = float(np.nanmedian(depth[valid]))
    # Wider than the disparity spread: not explained by the target's own occlusion.
    assert half_occluded_px(mask, valid, depth, median, 10.0) == 0
    # The surface beside the strip is nearer than the median (it does not recede into it).
    assert half_occluded_px(mask, valid, depth, float(np.nanmax(depth)) + 1.0, 200.0) == 0
    # A gap in the mask: the strip is not the target's own edge.
    gapped = mask.copy()
    gapped[:, np.argmax(mask.any(axis=0)) + 3] = False
    assert half_occluded_px(gapped, valid & gapped, depth, median, 200.0) == 0
    # A matched left edge has no strip.
    full, mask2, _ = _pipe(0)
    valid2, depth2 = _box(full, mask2)
    assert half_occluded_px(mask2, valid2, depth2, float(np.median(depth2[valid2])), 200.0) == 0


def _led(lead_px: int, strip_px: int):
    """The pipe of :func:`_pipe` with its leftmost ``lead_px`` columns matched (their true
    values, as SGBM often fills the outermost pixels of a flank) and the next ``strip_px``
    unmatched."""
    disp, mask, truth = _pipe(0)
    x0 = int(np.argmax(mask.any(axis=0)))
    disp[90:150, x0 + lead_px:x0 + lead_px + strip_px] = np.nan
    return disp, mask, truth


def test_a_strip_behind_a_matched_lead_at_the_edge_is_counted():
    """Measured on the rendered 0.3 m pipes (docs/matching.md, "Half-occluded flanks"): most
    rows had a few matched pixels at the outline before the unmatched strip."""
    disp, mask, _ = _led(4, 10)
    valid, depth = _box(disp, mask)
    median = float(np.nanmedian(depth[valid]))
    assert half_occluded_px(mask, valid, depth, median, 200.0) == 60 * 10
    # A lead wider than the disparity spread is not the flank's edge.
    assert half_occluded_px(mask, valid, depth, median, 3.0) == 0
    # A lead nearer than the median: the surface does not recede there.
    near = depth.copy()
    x0 = int(np.argmax(mask.any(axis=0)))
    near[90:150, x0:x0 + 4] = median - 0.01
    assert half_occluded_px(mask, valid, near, median, 200.0) == 0


def test_the_median_of_a_pipe_with_a_lead_and_a_hidden_strip_is_the_whole_pipe_s():
    disp, mask, truth = _led(4, 10)
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.1)
    assert m.half_occluded_px == 60 * 10
    assert abs(m.depth_m - truth) < 1e-4


def test_median_level():
    assert median_level(100, 0) == 0.5
    assert median_level(100, 20) == pytest.approx(0.6)
    assert median_level(10, 50) == 1.0


def test_interval_median_at_another_level_is_that_quantile():
    """Values on a fine 1e-4 grid with half-width 5e-5 (a continuous uniform mixture): the
    0.6 level is the 0.6 quantile within one half-width."""
    x = np.arange(10_000) * 1e-4 + 1.0
    m = interval_median(x, lambda v: np.full(v.shape, 5e-5), level=0.6)
    assert m == pytest.approx(np.quantile(x, 0.6), abs=1e-4)


@pytest.mark.parametrize("step", [None, 1.0 / 16.0])
def test_the_median_of_a_pipe_with_its_flank_hidden_is_the_whole_pipe_s(step):
    """Known geometry: with 12 of 200 columns hidden the matched median is 1.0 mm too near
    (the hidden pixels are the farthest); counted as beyond it, the depth is the whole pipe's
    within 0.1 mm (the quantile of 188 columns standing in for 200)."""
    disp, mask, truth = _pipe(12)
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.1, disparity_step_px=step)
    assert m.half_occluded_px == 60 * 12
    assert abs(m.depth_m - truth) < 1e-4
    valid, depth = _box(disp, mask)
    assert truth - float(np.median(depth[valid])) > 8e-4
    assert m.to_dict()["half_occluded_px"] == 720


def test_a_fully_matched_target_is_unchanged():
    disp, mask, truth = _pipe(0)
    m = measure_target(disp, mask, GEOMETRY, disparity_noise_px=0.1)
    valid, depth = _box(disp, mask)
    assert m.half_occluded_px == 0 and m.depth_m == pytest.approx(float(np.median(depth[valid])))


def test_measure_reports_the_hidden_flank_of_the_near_pipe(tmp_path):
    """water_0.30 (the pipe at 0.3 m) with its truth mask and its rig's true calibration:
    the strip is counted and the depth stays within 0.25 % of the truth."""
    from click.testing import CliRunner

    from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
    from uwrange.calib.file import write_calibration
    from uwrange.cli import main

    d = require(CALIB_DATA / "scenes" / "water_0.30")
    truth = read_truth(d)
    calib = write_calibration(truth_calibration(rig_from_truth(truth)), tmp_path / "calib.yaml")
    res = CliRunner().invoke(main, ["measure", str(d / "left.jpg"), str(d / "right.jpg"),
                                    "--calib", str(calib), "--mask", str(d / "target_mask.png"),
                                    "--json", "--quiet"])
    assert res.exit_code == 0, res.output
    (t,) = json.loads(res.stdout)["targets"]
    assert t["half_occluded_px"] > 500
    assert abs(t["depth_m"] / truth["target"]["median_depth_m"] - 1) < 0.0025


def _count_row_by_row(in_target, valid, depth, median, spread):
    """The rules of :func:`half_occluded_px` read one row at a time (the reference)."""
    from uwrange.stereo.occlusion import INNER_PX

    bound, total = spread + 1.0, 0
    h, w = in_target.shape
    for r in range(h):
        m, ok = in_target[r], valid[r]
        if not (m.any() and ok.any()):
            continue
        first = int(np.argmax(m))
        start = next((c for c in range(first, w) if m[c] and not ok[c]), None)
        if start is None or start - first > bound:
            continue
        end = next((c for c in range(start + 1, w) if m[c] and ok[c]), None)
        if end is None or end - start > bound or not m[first:end].all():
            continue
        inner = [min(c, w - 1) for c in range(end, end + INNER_PX)]
        if any(depth[r, c] <= median for c in range(first, start)) or \
                not all(ok[c] for c in inner) or np.median(depth[r, inner]) <= median:
            continue
        total += end - start
    return total


def test_the_count_is_the_rules_read_row_by_row():
    """Random masks (gaps, ragged edges), matches and depths: the vectorised count equals the
    rules applied to each row in turn."""
    rng = np.random.default_rng(0)
    for _ in range(200):
        h, w = int(rng.integers(3, 30)), int(rng.integers(5, 60))
        mask = np.zeros((h, w), bool)
        for r in range(h):
            a = int(rng.integers(0, w))
            mask[r, a:int(rng.integers(a, w + 1))] = True
            if rng.random() < 0.2:
                mask[r, int(rng.integers(0, w))] = False
        valid = mask & (rng.random((h, w)) < rng.uniform(0.3, 0.95))
        depth = np.where(valid, rng.uniform(0.9, 1.1, (h, w)), np.nan)
        median = float(np.nanmedian(depth[valid])) if valid.any() else 1.0
        spread = float(rng.uniform(0, 15))
        assert half_occluded_px(mask, valid, depth, median, spread) == \
            _count_row_by_row(mask, valid, depth, median, spread)
