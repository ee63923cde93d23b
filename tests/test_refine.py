"""Target masks checked by geometry (uwrange.pipeline.refine): known answers on synthetic
disparities, and calib_data scenes whose true mask is damaged (split, leaked onto the floor,
cut to a third) and refined back from the coarse 1/4-size disparity."""

import math
from dataclasses import replace

import cv2
import numpy as np
import pytest
from conftest import CALIB_DATA, require

from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.calib.rectification import map_mask_to_rectified
from uwrange.errors import InputError
from uwrange.io.images import to_gray
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.refine import refine_mask
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline
from uwrange.stereo.matching import match_stereo
from uwrange.training.evaluate import iou

SCENES = CALIB_DATA / "scenes"


# ------------------------------------------------------------------ synthetic known answers

def _bar_scene(h=60, w=80):
    """A vertical bar (columns 30-39) at disparity 20 + 0.02 v before a floor d = 5 + 0.1 v."""
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    disp = 5 + 0.1 * vv
    bar = (uu >= 30) & (uu < 40)
    disp[bar] = 20 + 0.02 * vv[bar]
    return disp, bar


def test_split_bar_is_merged_and_joined():
    disp, bar = _bar_scene()
    mask = bar.copy()
    mask[25:32] = False
    res = refine_mask(mask, disp)  # same resolution (s = 1)
    assert np.array_equal(res.mask, bar)
    r = res.record
    assert (r.blobs_in, r.blobs_out, r.pixels_added, r.pixels_removed) == (2, 1, 70, 0)
    assert r.groups[0].blobs_merged == 2


def test_leak_onto_floor_is_removed_and_cut_bar_grows():
    disp, bar = _bar_scene()
    leak = bar.copy()
    leak[40:55, 40:60] = True  # floor beside the bar: disparity 9-10.4, the bar's ~21
    res = refine_mask(leak, disp)
    assert np.array_equal(res.mask, bar) and res.record.pixels_removed == 300
    third = np.zeros_like(bar)
    third[20:40] = bar[20:40]
    grown = refine_mask(third, disp)
    assert np.array_equal(grown.mask, bar) and grown.record.pixels_added == 400


def test_two_targets_on_different_surfaces_stay_apart_and_nan_is_left_alone():
    disp, bar = _bar_scene()
    vv, uu = np.mgrid[0:60, 0:80]
    second = (uu >= 60) & (uu < 66)
    disp[second] = 30.0
    res = refine_mask(bar | second, disp)
    assert np.array_equal(res.mask, bar | second) and res.record.blobs_out == 2
    assert all(g.blobs_merged == 1 for g in res.record.groups)
    unknown = np.full_like(disp, np.nan)
    res = refine_mask(bar, unknown)
    assert np.array_equal(res.mask, bar) and res.record.skipped_blobs == 1


def test_too_few_valid_disparities_leave_the_target_alone():
    """Under min_valid_fraction (0.5) of a target's coarse pixels valid, refine_mask does not
    act and says why; at 0.6 valid the same leak is still removed where it is measured."""
    disp, bar = _bar_scene()
    leak = bar.copy()
    leak[40:55, 40:60] = True
    vv, uu = np.mgrid[0:60, 0:80]
    holes = (uu % 5 < 3) & (vv % 5 < 3)  # 9 of 25 invalid: 64 % valid
    sparse = np.where(holes, np.nan, disp)
    worse = np.where(holes | ((uu % 5 < 4) & (vv % 5 == 4)), np.nan, disp)  # 13 of 25: 48 %
    acted = refine_mask(leak, sparse)
    (g,) = acted.record.groups
    assert g.skipped is None and g.valid_fraction == pytest.approx(0.64, abs=0.02)
    assert g.pixels_removed > 0.5 * 300 and "skipped" not in g.to_dict()
    res = refine_mask(leak, worse)
    (g,) = res.record.groups
    assert np.array_equal(res.mask, leak) and g.valid_fraction == pytest.approx(0.48, abs=0.02)
    assert (g.pixels_added, g.pixels_removed) == (0, 0)
    assert "too few to decide" in g.skipped and g.to_dict()["skipped"] == g.skipped
    # The threshold is the caller's: at 0.4 the same mask is refined.
    assert refine_mask(leak, worse, min_valid_fraction=0.4).record.groups[0].skipped is None


def test_full_resolution_changes_come_in_coarse_blocks():
    disp, bar = _bar_scene()
    full = np.repeat(np.repeat(bar, 4, 0), 4, 1)
    cut = full.copy()
    cut[100:140] = False
    res = refine_mask(cut, disp)
    assert np.array_equal(res.mask, full) and res.record.pixels_added == 40 * 40


def test_refine_errors():
    disp, bar = _bar_scene()
    with pytest.raises(InputError, match="integer multiple"):
        refine_mask(np.zeros((61, 80), bool), disp)
    with pytest.raises(InputError, match="2-D"):
        refine_mask(bar[None], disp)
    with pytest.raises(InputError, match="tau_px"):
        refine_mask(bar, disp, tau_px=0)
    with pytest.raises(InputError, match="min_valid_fraction"):
        refine_mask(bar, disp, min_valid_fraction=1.5)


# ------------------------------------------------------------------ calib_data scenes

_CACHE: dict = {}


def _scene(name):
    """Rectified truth mask, coarse (1/4) disparity, the pipeline and the grey pair of a scene."""
    if name in _CACHE:
        return _CACHE[name]
    d = require(SCENES / name)
    p = Pipeline(truth_calibration(rig_from_truth(read_truth(d))), RunConfig())
    rect_l, rect_r = p.rectification.rectify_pair(cv2.imread(str(d / "left.jpg")),
                                                  cv2.imread(str(d / "right.jpg")))
    truth = map_mask_to_rectified(cv2.imread(str(d / "target_mask.png"), 0) > 127,
                                  p.rectification).astype(bool)
    gl, gr = to_gray(rect_l), to_gray(rect_r)
    h, w = gl.shape
    small = [cv2.resize(g, (w // 4, h // 4), interpolation=cv2.INTER_AREA) for g in (gl, gr)]
    m = p.matcher
    lo = math.floor(m.min_disparity / 4)
    n = 16 * math.ceil((math.ceil((m.min_disparity + m.num_disparities) / 4) - lo) / 16)
    coarse = match_stereo(*small, replace(m, min_disparity=lo, num_disparities=n)).disparity_px
    _CACHE[name] = (truth, coarse, p, gl, gr)
    return _CACHE[name]


def _damage(mask, kind):
    ys = np.nonzero(mask)[0]
    y0, y1 = ys.min(), ys.max()
    out = mask.copy()
    if kind == "split":  # a band across the pipe: two blobs
        out[y0 + int(0.45 * (y1 - y0)):y0 + int(0.58 * (y1 - y0))] = False
    elif kind == "third":  # only the middle third
        out[:] = False
        a, b = y0 + int(0.33 * (y1 - y0)), y0 + int(0.66 * (y1 - y0))
        out[a:b] = mask[a:b]
    else:  # leak: a square of floor, 30 % of the pipe's area, beside its lower part
        a = y0 + int(0.7 * (y1 - y0))
        x1 = np.nonzero(mask[a])[0].max()
        side = int(np.sqrt(0.3 * mask.sum()))
        out[a:a + side, x1:x1 + side] = True
    return out


@pytest.mark.parametrize("kind, scene", [
    ("split", "water_0.80"), ("split", "water_1.50"), ("split", "air_0.97"),
    ("leak", "water_0.80"), ("leak", "water_0.55"), ("leak", "air_0.87"),
    ("third", "water_0.80"), ("third", "water_1.50"), ("third", "air_0.87"),
])
def test_damaged_truth_mask_recovers(kind, scene):
    truth, coarse, *_ = _scene(scene)
    damaged = _damage(truth, kind)
    res = refine_mask(damaged, coarse)
    # The undamaged mask scores 1 against itself; the issue asks for the refined one to be
    # within 0.05 of that. (All 13 scenes, including where it is not: docs/segmentation.md.)
    assert iou(damaged, truth) < 0.88
    assert iou(res.mask, truth) >= 0.95
    r = res.record
    if kind == "split":
        assert (r.blobs_in, r.blobs_out, r.groups[0].blobs_merged) == (2, 1, 2)
    elif kind == "leak":
        assert r.pixels_removed >= 0.8 * (damaged & ~truth).sum()
    else:
        assert r.pixels_added >= 0.8 * (truth & ~damaged).sum()


def test_undamaged_mask_is_left_almost_alone():
    truth, coarse, *_ = _scene("water_0.80")
    res = refine_mask(truth, coarse)
    assert iou(res.mask, truth) > 0.995 and res.record.blobs_out == 1


@pytest.mark.parametrize("scene", ["water_0.30", "air_0.27"])
def test_undamaged_near_masks_stay_one_piece(scene):
    """The nearest scenes (a third of the image, a magnified, curved pipe): before the leak
    rule kept only off-surface pieces reaching the mask's edge and the slivers a removed edge
    block leaves were dropped, refining their true masks gave 23-73 pieces. Measured after:
    one piece, IoU 0.962 / 0.952 (an edge strip of one coarse pixel goes, where the coarse
    disparity mixes pipe and background)."""
    truth, coarse, *_ = _scene(scene)
    res = refine_mask(truth, coarse)
    assert res.record.blobs_out <= 2
    n, labels, stats, _ = cv2.connectedComponentsWithStats(res.mask.astype(np.uint8), connectivity=8)
    assert stats[1:, cv2.CC_STAT_AREA].max() >= 0.99 * res.mask.sum()
    assert iou(res.mask, truth) > 0.95


def test_distance_of_the_refined_mask_matches_the_undamaged_one():
    truth, coarse, p, gl, gr = _scene("water_0.80")
    match = match_stereo(gl, gr, p.matcher)
    depth = {name: p.range_targets(match, [m])[0].depth_m for name, m in (
        ("truth", truth), ("leak", _damage(truth, "leak")),
        ("refined", refine_mask(_damage(truth, "leak"), coarse).mask))}
    assert abs(depth["refined"] / depth["truth"] - 1) < 1e-3  # the 0.1 %
    assert abs(depth["leak"] / depth["truth"] - 1) > 1e-3  # the leak did move it


# ------------------------------------------------------------------ uwrange measure --refine-mask

@pytest.fixture(scope="module")
def split_case(tmp_path_factory):
    """water_0.80 (1280x960): its truth calibration, and its true raw mask split in two by a
    band across the pipe (rows 45-58 % of its height), both as PNGs."""
    from uwrange.calib.file import write_calibration

    d = require(SCENES / "water_0.80")
    root = tmp_path_factory.mktemp("refine")
    calib = write_calibration(truth_calibration(rig_from_truth(read_truth(d))), root / "calib.yaml")
    raw = cv2.imread(str(d / "target_mask.png"), 0) > 127
    split = _damage(raw, "split")
    cv2.imwrite(str(root / "split.png"), split.astype(np.uint8) * 255)
    return {"dir": d, "calib": calib, "truth_png": d / "target_mask.png",
            "split_png": root / "split.png"}


def _measure_json(case, *args):
    import json

    from click.testing import CliRunner

    from uwrange.cli import main

    d = case["dir"]
    res = CliRunner().invoke(main, ["measure", str(d / "left.jpg"), str(d / "right.jpg"),
                                    "--calib", str(case["calib"]), "--json", *map(str, args)])
    assert res.exit_code == 0, res.output
    return json.loads(res.stdout)


def test_measure_refine_mask_joins_a_split_user_mask(split_case):
    undamaged = _measure_json(split_case, "--mask", split_case["truth_png"])
    split = _measure_json(split_case, "--mask", split_case["split_png"])
    refined = _measure_json(split_case, "--mask", split_case["split_png"], "--refine-mask")
    # Without the check the split mask is two targets (measured 0.790 and 0.830 m, one each
    # side of the pipe's 0.808 m) and the JSON says nothing of a refinement.
    assert len(undamaged["targets"]) == 1 and len(split["targets"]) == 2
    assert "refinement" not in split and "refinement" not in undamaged
    (t,) = refined["targets"]
    truth_depth = undamaged["targets"][0]["depth_m"]
    assert abs(t["depth_m"] / truth_depth - 1) < 1e-3  # the 0.1 % (measured 0.04 %)
    r = refined["refinement"]
    assert (r["blobs_in"], r["blobs_out"], r["pixels_removed"]) == (2, 1, 0)
    assert r["targets"][0]["blobs_merged"] == 2
    # The band removed 13 % of the pipe's rows (18 120 raw px); the join fills it in 4x4
    # blocks across the corridor, one coarse pixel wider than the pipe each side (measured
    # 25 248 px added, 1.39 times the cut).
    cut = int((cv2.imread(str(split_case["truth_png"]), 0) > 127).sum()
              - (cv2.imread(str(split_case["split_png"]), 0) > 127).sum())
    assert 0.9 * cut <= r["pixels_added"] <= 1.5 * cut


def test_refine_mask_config_leaves_a_user_mask_alone(split_case):
    """``segmentation.refine_mask`` is for the model's masks: a --mask is refined only when
    the run asks for it itself (TargetSource.refine, the CLI's --refine-mask)."""
    from uwrange.pipeline.config import SegmentOptions
    from uwrange.pipeline.run import TargetSource, measure

    d = split_case["dir"]
    config = RunConfig(segmentation=SegmentOptions(refine_mask=True))
    p = Pipeline(split_case["calib"], config)
    kept = measure(d / "left.jpg", d / "right.jpg", p, MeasureRequest(source=TargetSource("mask", mask_path=split_case["split_png"])))
    assert len(kept.targets) == 2 and kept.geometric_check is None
    # Asked for, the check runs on every window plan (the coarse pair exists on each) and
    # joins the two halves of the pipe into one target on both.
    source = TargetSource("mask", mask_path=split_case["split_png"], check_by_geometry=True)
    windowed = measure(d / "left.jpg", d / "right.jpg", p, MeasureRequest(source=source))
    whole = measure(d / "left.jpg", d / "right.jpg", p,
                    MeasureRequest(source=source, full_frame=True))
    for asked in (windowed, whole):
        assert len(asked.targets) == 1 and asked.geometric_check is not None
    assert abs(whole.targets[0].depth_m / windowed.targets[0].depth_m - 1) < 1e-3


def test_refine_mask_in_the_run_config(tmp_path):
    from uwrange.errors import ConfigError
    from uwrange.pipeline.config import load_run_config

    (tmp_path / "run.yaml").write_text("segmentation:\n  refine_mask: true\n")
    assert load_run_config(tmp_path / "run.yaml").segmentation.refine_mask is True
    assert RunConfig().segmentation.refine_mask is False
    (tmp_path / "bad.yaml").write_text("segmentation:\n  refine_mask: 1\n")
    with pytest.raises(ConfigError, match="true/false"):
        load_run_config(tmp_path / "bad.yaml")


# ------------------------------------------------------------------ the model path, end to end

class _DamagedSegmenter:
    """The bundled segmenter, its masks damaged on purpose (the issue's geometric check: the
    model's mask split, leaked onto the floor or cut to a third). ``kind`` None: undamaged.
    The damage is made on the model's own 320x240 output, before ``measure`` splits it."""

    def __init__(self, real):
        self.real, self.kind = real, None

    def __getattr__(self, name):
        return getattr(self.real, name)

    def target_mask(self, image, classes, **options):
        tm = self.real.target_mask(image, classes, **options)
        return tm if self.kind is None else replace(tm, mask=_damage(tm.mask, self.kind))

    def target_scores(self, image, classes, **options):  # what measure calls (confidences)
        ts = self.real.target_scores(image, classes, **options)
        return ts if self.kind is None else replace(ts, mask=_damage(ts.mask, self.kind))


@pytest.fixture(scope="module")
def model_case():
    """water_0.80 measured through the model path: one pipeline as is, one with
    ``segmentation.refine_mask``; both with the same (damageable) bundled segmenter."""
    from uwrange.pipeline.config import SegmentOptions
    from uwrange.pipeline.run import measure

    d = require(SCENES / "water_0.80")
    calib = truth_calibration(rig_from_truth(read_truth(d)))
    seg = _DamagedSegmenter(Pipeline.load_segmenter(RunConfig()))
    plain = Pipeline(calib, RunConfig(), segmenter=seg)
    refining = Pipeline(calib, RunConfig(segmentation=SegmentOptions(refine_mask=True)),
                        segmenter=seg)
    truth = map_mask_to_rectified(cv2.imread(str(d / "target_mask.png"), 0) > 127,
                                  plain.rectification).astype(bool)

    def run(pipeline, kind):
        seg.kind = kind
        try:
            return measure(d / "left.jpg", d / "right.jpg", pipeline)
        finally:
            seg.kind = None

    return {"run": run, "plain": plain, "refining": refining, "truth": truth,
            "undamaged": run(plain, None)}


def _on_pipe(result, truth):
    """The targets that lie on the pipe (most of their pixels in the true mask; the model
    also marks a patch of a rock on water_0.80, a target of its own) and the best one."""
    on = [(t, m) for t, m in zip(result.targets, result.target_masks)
          if (m & truth).sum() > 0.5 * m.sum()]
    best = max(on, key=lambda tm: iou(tm[1], truth))
    return on, best[0], iou(best[1], truth)


@pytest.mark.slow  # ~25 s with the fixture: the water calibration's maps, 7 measurements
@pytest.mark.parametrize("kind", ["split", "leak", "third"])
def test_model_mask_damaged_and_refined_back_through_measure(model_case, kind):
    c = model_case
    _, ref_target, ref_iou = _on_pipe(c["undamaged"], c["truth"])
    assert ref_iou > 0.97  # the bundled model on water_0.80 (measured 0.986)
    damaged = c["run"](c["plain"], kind)
    refined = c["run"](c["refining"], kind)
    on, damaged_target, damaged_iou = _on_pipe(damaged, c["truth"])
    # The damage is real: the pipe in two targets, or an IoU well below the model's.
    assert len(on) == 2 if kind == "split" else damaged_iou < 0.9
    on, refined_target, refined_iou = _on_pipe(refined, c["truth"])
    assert refined.geometric_check is not None and len(on) == 1
    # The issue: the refined mask's IoU within 0.05 of the undamaged result's (0.986), the
    # distance within 0.1 % of it (0.8080 m). Measured: split 0.451 -> 0.975 (0.7906 ->
    # 0.8083 m), leak 0.774 -> 0.972 (0.8171 -> 0.8083 m), third 0.326 -> 0.954 (0.8074 ->
    # 0.8085 m, +0.05 %).
    assert refined_iou >= ref_iou - 0.05
    assert abs(refined_target.depth_m / ref_target.depth_m - 1) < 1e-3
