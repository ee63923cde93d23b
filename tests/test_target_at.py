"""``measure --target-at u,v`` (uwrange.pipeline.seed and Pipeline._seed_targets): the object
under one raw left pixel, by the model's blob there or by the region of continuous coarse
disparity around it; checked against the rendered truth of calib_data/scenes/water_0.80
(truth.json, ids.png: per-pixel object ids, depth.png)."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.calib.rectification import map_mask_to_rectified
from uwrange.cli import main
from uwrange.errors import InputError, NoTargetError
from uwrange.pipeline.config import MatchOptions, RunConfig
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource, measure
from uwrange.pipeline.seed import blob_at, disparity_region, textured
from uwrange.training.evaluate import iou

SCENE = CALIB_DATA / "scenes" / "water_0.80"
PIPE_UV = (638.0, 468.0)  # raw left pixel on the pipe, half-way down (ids.png == 1)
SEABED_UV = (1000.0, 800.0)  # raw left pixel on the sand right of the pipe (ids.png == 2)
WATER_UV = (1000.0, 100.0)  # open water above the seabed: textureless


# ------------------------------------------------------------------ pure: seed.py

def _ramp_scene(h=60, w=80, seed=0):
    """A textured grey image; disparity: a floor ramp d = 5 + 0.1 v, and a bar (columns
    30-39) at d = 20 + 0.02 v standing before it."""
    rng = np.random.default_rng(seed)
    gray = rng.integers(0, 255, (h, w)).astype(np.uint8)
    vv, uu = np.mgrid[0:h, 0:w].astype(float)
    disp = 5 + 0.1 * vv
    bar = (uu >= 30) & (uu < 40)
    disp[bar] = 20 + 0.02 * vv[bar]
    return disp, gray, bar


def test_region_of_a_bar_before_a_floor():
    disp, gray, bar = _ramp_scene()
    r = disparity_region(disp, gray, (35, 30), trim_px=0)
    assert np.array_equal(r.mask, bar) and r.seed_px == (35, 30)
    assert r.disparity_px == pytest.approx(20.6, abs=0.02)
    # The trim takes trim_px columns off each side (SGBM's foreground fattening).
    trimmed = disparity_region(disp, gray, (35, 30), trim_px=2)
    assert trimmed.mask.sum() == 6 * 60 and trimmed.mask[:, 32:38].all()


def test_textureless_pixels_take_no_part_and_a_seed_moves_to_a_measurable_neighbour():
    disp, gray, bar = _ramp_scene()
    gray[:, 36:] = 128  # right of column 36 the image is flat: no measurement there
    assert not textured(gray, 5, 0.375)[:, 39:].any() and textured(gray, 5, 0.375)[:, :30].all()
    r = disparity_region(disp, gray, (39, 30), trim_px=0, radius_px=5)
    assert r.seed_px[0] < 39 and r.mask[:, 30:36].all() and not r.mask[:, 40:].any()
    with pytest.raises(NoTargetError, match="no measurable disparity"):
        disparity_region(disp, gray, (60, 30), trim_px=0)
    nan = disp.copy()
    nan[:, 30:40] = np.nan
    with pytest.raises(NoTargetError, match="no measurable disparity"):
        disparity_region(nan, gray, (35, 30), trim_px=0)


def test_region_size_bounds():
    disp, gray, bar = _ramp_scene()
    with pytest.raises(NoTargetError, match="at least 1000 coarse px"):
        disparity_region(disp, gray, (35, 30), min_px=1000)
    flat = np.full_like(disp, 12.0)  # one surface over the whole image: no object in it
    with pytest.raises(NoTargetError, match="100 % of the image"):
        disparity_region(flat, gray, (35, 30))


def test_region_errors():
    disp, gray, _ = _ramp_scene()
    with pytest.raises(InputError, match="grey image of its size"):
        disparity_region(disp, gray[:-1], (35, 30))
    with pytest.raises(InputError, match="grey image of its size"):
        disparity_region(disp[None], gray, (35, 30))
    with pytest.raises(InputError, match="inside the 80x60"):
        disparity_region(disp, gray, (80, 30))
    with pytest.raises(InputError, match="step_px"):
        disparity_region(disp, gray, (35, 30), step_px=0)
    with pytest.raises(InputError, match="step_px"):
        disparity_region(disp, gray, (35, 30), max_fraction=1.5)


def test_blob_at():
    a = np.zeros((20, 20), bool)
    a[5:8, 5:8] = True
    b = np.zeros((20, 20), bool)
    b[5:8, 11:14] = True
    assert blob_at([a, b], (6, 6)) == 0 and blob_at([a, b], (12, 6)) == 1
    assert blob_at([a, b], (9, 6)) == 0  # 2 px right of a, 2 px left of b: the first
    assert blob_at([a, b], (10, 6)) == 1  # 1 px from b
    assert blob_at([a, b], (6, 12)) is None and blob_at([], (6, 6)) is None


def test_roi_source_needs_a_finite_seed():
    with pytest.raises(InputError, match="finite pixel"):
        TargetSource("target-at")
    with pytest.raises(InputError, match="finite pixel"):
        TargetSource("target-at", seed_uv=(float("nan"), 3.0))


# ------------------------------------------------------------------ water_0.80, with truth

_CACHE: dict = {}


def _measure(seed_uv, classes=None, subpixel=None):
    key = (seed_uv, classes, subpixel)
    if key not in _CACHE:
        d = require(SCENE)
        p = Pipeline(truth_calibration(rig_from_truth(read_truth(d))),
                     RunConfig(target_classes=classes, matcher=MatchOptions(subpixel=subpixel)))
        r = measure(d / "left.jpg", d / "right.jpg", p, MeasureRequest(source=TargetSource("target-at", seed_uv=seed_uv)))
        ids = cv2.imread(str(d / "ids.png"), cv2.IMREAD_UNCHANGED)
        depth = cv2.imread(str(d / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float64) \
            * read_truth(d)["depth_png_unit_m"]
        depth_rect = cv2.remap(depth, *p.rectification.map_left, cv2.INTER_NEAREST)
        _CACHE[key] = (r, p, ids, depth_rect)
    return _CACHE[key]


def _truth_mask(p, ids, object_id):
    return map_mask_to_rectified(ids == object_id, p.rectification).astype(bool)


@pytest.mark.slow  # ~10 s: the water calibration's maps and the model
def test_pipe_by_the_model_blob():
    r, p, ids, _ = _measure(PIPE_UV)
    assert r.target_at["route"] == "model blob" and r.target_at["seed_uv"] == list(PIPE_UV)
    assert len(r.targets) == 1
    # Measured: IoU 0.986, depth 0.8080 m against the true median 0.8087 m (-0.08 %).
    assert iou(r.target_masks[0], _truth_mask(p, ids, 1)) >= 0.97
    truth_m = read_truth(SCENE)["target"]["median_depth_m"]
    assert abs(r.targets[0].depth_m / truth_m - 1) < 0.005


@pytest.mark.slow  # ~10 s: the water calibration's maps and the model
def test_pipe_by_the_disparity_region_when_the_model_marks_no_blob_there():
    """With the model asked for its 'background' class the pipe is no blob of it: the
    disparity region must find the pipe by geometry alone."""
    r, p, ids, _ = _measure(PIPE_UV, ("background",))
    assert r.target_at["route"] == "disparity region"
    # Measured: IoU 0.969 (0.855 without the trim of SGBM's fattening), depth 0.8086 m.
    assert iou(r.target_masks[0], _truth_mask(p, ids, 1)) >= 0.95
    truth_m = read_truth(SCENE)["target"]["median_depth_m"]
    assert abs(r.targets[0].depth_m / truth_m - 1) < 0.005


@pytest.mark.slow  # ~10 s: the water calibration's maps and the model
def test_seabed_the_model_does_not_mark_gives_a_region_on_the_seabed():
    """The model does not mark sand; the region grown there lies on the seabed (ids.png 2),
    and its depth is the true depth of its pixels. (Its IoU with the whole seabed is low by
    design: the far sand is textureless and the left 100 coarse columns cannot be matched.)"""
    # Without the sub-pixel re-fit: on this slanted, partly textureless floor the re-fit
    # (on by default with a calibration that has its ports) moves the median by -0.6 %
    # (-1.11 % against -0.52 % without; docs/measure.md, known limitations). The test is
    # about the region the seed grows.
    r, p, ids, depth = _measure(SEABED_UV, subpixel=False)
    assert r.target_at["route"] == "disparity region"
    m = r.target_masks[0]
    on_seabed = (m & _truth_mask(p, ids, 2)).sum() / m.sum()
    assert on_seabed >= 0.99  # measured 1.000
    # The median is taken over the pixels with a valid disparity; on a slanted floor whose
    # far part is textureless that is nearer than the median over the whole region.
    measured = m & np.isfinite(r.disparity_px) & (depth > 0)
    truth_m = float(np.median(depth[measured]))
    # Measured 2.6519 m against 2.6658 m true over the same pixels (-0.52 %; over the whole
    # region the truth is 2.7159 m).
    assert abs(r.targets[0].depth_m / truth_m - 1) < 0.01


@pytest.mark.slow  # ~10 s: the water calibration's maps and the model
def test_textureless_seed_is_no_target_exit_1(cli_case):
    res = _cli(cli_case, "--target-at", "%g,%g" % WATER_UV)
    assert res.exit_code == 1
    assert "no measurable disparity at the --target-at pixel" in res.output
    assert len(res.output.strip().splitlines()) == 1


# ------------------------------------------------------------------ the command line

@pytest.fixture(scope="module")
def cli_case(tmp_path_factory):
    from uwrange.calib.file import write_calibration

    d = require(SCENE)
    root = tmp_path_factory.mktemp("target_at")
    return {"dir": d, "calib": write_calibration(truth_calibration(rig_from_truth(read_truth(d))),
                                                 root / "calib.yaml")}


def _cli(case, *args):
    d = case["dir"]
    return CliRunner().invoke(main, ["measure", str(d / "left.jpg"), str(d / "right.jpg"),
                                     "--calib", str(case["calib"]), *map(str, args)])


@pytest.mark.slow  # ~10 s: the water calibration's maps and the model
def test_cli_json_records_route_and_seed(cli_case):
    res = _cli(cli_case, "--json", "--target-at", "638,468")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["roi_source"] == "target-at"
    assert doc["target_at"]["route"] == "model blob" and doc["target_at"]["seed_uv"] == [638, 468]
    assert len(doc["targets"]) == 1 and abs(doc["targets"][0]["depth_m"] - 0.808) < 0.004


@pytest.mark.slow  # ~15 s: the water calibration's maps, the model and a full-frame SGBM
def test_cli_target_at_on_the_full_frame_plan_finds_the_same_target(cli_case):
    """One skeleton: --target-at works with --full-frame too (the coarse pair exists on every
    window plan), and gives the windowed plan's target and distance."""
    res = _cli(cli_case, "--json", "--target-at", "638,468", "--full-frame")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["matching"] == "full-frame" and doc["target_at"]["route"] == "model blob"
    assert len(doc["targets"]) == 1 and abs(doc["targets"][0]["depth_m"] - 0.808) < 0.004


@pytest.mark.parametrize("args, message", [
    (["--target-at", "638"], "--target-at as 2 comma-separated numbers"),
    (["--target-at", "638,nan"], "--target-at as finite numbers"),
    (["--target-at", "1280,10"], "inside the 1280x960 left image"),
    (["--target-at", "-1,10"], "inside the 1280x960 left image"),
    (["--target-at", "638,468", "--roi", "600,400,50,50"], "--target-at or --mask/--roi"),
    # These two build the pipeline first (~10 s each).
    pytest.param(["--target-at", "0,0"], "expected --target-at inside the rectified image",
                 marks=pytest.mark.slow),
    pytest.param(["--target-at", "638,468", "--variant", "mixed"],
                 "--variant original with --target-at", marks=pytest.mark.slow),
])
def test_cli_bad_target_at_is_one_line_exit_2(cli_case, args, message):
    res = _cli(cli_case, *args)
    assert res.exit_code == 2, res.output
    assert message in res.output and len(res.output.strip().splitlines()) == 1
