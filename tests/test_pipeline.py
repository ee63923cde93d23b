"""measure end to end on a small rendered scene with the true calibration, and its errors."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import ROOT

from uwrange.calib.file import write_calibration
from uwrange.cli import main
from uwrange.errors import ImageError, InputError
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline, TargetSource, apply_variant, measure
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration

SIZE = (480, 360)


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    """A 480x360 water scene at 0.7 m and the rig's true calibration with the radial model."""
    root = tmp_path_factory.mktemp("scene")
    rig = default_rig(SIZE, medium_index=1.34)
    write_scene(root / "s", rig, PipeSceneSpec(0.7, "clear", seed=2), supersample=1)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    truth = json.loads((root / "s" / "truth.json").read_text())["target"]
    return {"dir": root / "s", "calib": calib, "truth_m": truth["median_depth_m"], "root": root}


@pytest.fixture(scope="module")
def pipeline(scene):
    return Pipeline(scene["calib"], RunConfig(min_distance_m=0.4, max_distance_m=3.0))


def _measure(scene, pipeline, **kw):
    d = scene["dir"]
    return measure(d / "left.jpg", d / "right.jpg", pipeline, MeasureRequest(source=TargetSource("mask", mask_path=d / "target_mask.png"), **kw))


def test_mask_roi_depth_matches_truth(scene, pipeline):
    res = _measure(scene, pipeline, compare_full=True)
    (t,) = res.targets
    # Truth calibration + exact directions: what is left is the radial model's viewpoint
    # residual (< 0.2 % at 0.7 m, docs/optics.md §2c) and sub-pixel matching on a small image.
    assert t.reliable and abs(t.depth_m / scene["truth_m"] - 1) < 0.01
    assert t.uncertainty_m > 0 and t.valid_fraction > 0.8
    # ROI contract: the target distance agrees with full-frame matching to 0.1 %.
    ff = res.full_frame.targets[0]
    assert abs(t.depth_m / ff.depth_m - 1) < 1e-3
    assert set(res.timing_ms) >= {"load", "rectify", "segment", "match", "range", "total"}


def test_roi_box_and_point(scene, pipeline):
    truth = json.loads((scene["dir"] / "truth.json").read_text())["target"]
    x, y, w, h = truth["bbox_left_px"]
    box = (x + w // 4, y + h // 4, w // 2, h // 2)  # inner half of the pipe: no background
    res = measure(scene["dir"] / "left.jpg", scene["dir"] / "right.jpg", pipeline, MeasureRequest(source=TargetSource("roi", box_xywh=box), point_uv=(x + w / 2, y + h / 2)))
    assert abs(res.targets[0].depth_m / scene["truth_m"] - 1) < 0.02
    depth = cv2.imread(str(scene["dir"] / "depth.png"), cv2.IMREAD_UNCHANGED) * 1e-4
    z_point = depth[int(y + h / 2), int(x + w / 2)]
    assert abs(res.point.depth_m / z_point - 1) < 0.02


def test_apply_variant():
    img = np.full((4, 4, 3), 100, np.uint8)
    m = np.zeros((4, 4), bool)
    m[1:3, 1:3] = True
    assert np.array_equal(apply_variant(img, m, "original"), img)
    t = apply_variant(img, m, "target")
    assert t[0, 0].sum() == 0 and np.array_equal(t[1, 1], img[1, 1])
    g = apply_variant(img, m, "generated")
    assert len(np.unique(g[m].reshape(-1, 3), axis=0)) == 1 and g[0, 0].sum() == 0
    mixed = apply_variant(img, m, "mixed")
    assert np.array_equal(mixed[0, 0], img[0, 0]) and mixed[1, 1, 2] > img[1, 1, 2]
    with pytest.raises(InputError, match="variant"):
        apply_variant(img, m, "sepia")


def test_pipeline_errors(scene, pipeline, tmp_path):
    left = cv2.imread(str(scene["dir"] / "left.jpg"))
    with pytest.raises(ImageError, match="same size"):
        pipeline.measure_pair(left, left[:-2])
    with pytest.raises(ImageError, match="calibrated size"):
        pipeline.measure_pair(left[:-2], left[:-2])
    with pytest.raises(InputError, match="inside"):
        pipeline.measure_pair(left, left, MeasureRequest(source=TargetSource("roi", box_xywh=(400, 300, 200, 200))))
    cv2.imwrite(str(tmp_path / "small.png"), np.zeros((10, 10), np.uint8))
    with pytest.raises(ImageError, match="mask of 480x360"):
        pipeline.measure_pair(left, left, MeasureRequest(source=TargetSource("mask", mask_path=tmp_path / "small.png")))
    with pytest.raises(ImageError, match="could not read"):
        pipeline.measure_pair(left, left, MeasureRequest(source=TargetSource("mask", mask_path=tmp_path / "nope.png")))
    with pytest.raises(InputError, match="--variant original"):
        pipeline.measure_pair(left, left, MeasureRequest(source=TargetSource("roi", box_xywh=(0, 0, 10, 10)), variant="target"))
    with pytest.raises(InputError, match="target source"):
        TargetSource("lasso")
    with pytest.raises(InputError, match="mask path"):
        TargetSource("mask")
    with pytest.raises(InputError, match="box"):
        TargetSource("roi")
    with pytest.raises(InputError, match="--point inside"):
        pipeline.measure_pair(left, left, MeasureRequest(source=TargetSource("none"), point_uv=(-900.0, -900.0)))


# ------------------------------------------------------------------ CLI

def _run(args):
    return CliRunner().invoke(main, ["measure", *map(str, args)])


def test_cli_json_and_outputs(scene, tmp_path):
    d = scene["dir"]
    out = tmp_path / "out"
    res = _run([d / "left.jpg", d / "right.jpg", "--calib", scene["calib"], "--mask",
                d / "target_mask.png", "--min-distance", "0.4", "--max-distance", "3",
                "--json", "--out", out, "--compare-full"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    t = doc["targets"][0]
    for key in ("depth_m", "range_m", "uncertainty_m", "valid_fraction", "bbox", "centroid_m",
                "size_m", "reliable"):
        assert key in t
    assert doc["roi_source"] == "mask" and doc["calibration"]["path"] == str(scene["calib"])
    assert {"full_frame", "speedup", "agreement"} <= set(doc)
    assert t["range_m"] >= t["depth_m"] > 0
    for name in ("overlay.png", "disparity.png", "depth_color.png", "depth_mm.png", "depth.npy",
                 "mask.png", "target_1.ply", "result.json", "report.html"):
        assert (out / name).is_file(), name
    page = (out / "report.html").read_text(encoding="utf-8")
    assert f"{1000 * t['depth_m']:.1f}" in page and page.count("data:image/png;base64,") >= 3
    depth_mm = cv2.imread(str(out / "depth_mm.png"), cv2.IMREAD_UNCHANGED)
    depth = np.load(out / "depth.npy")
    ok = np.isfinite(depth) & (depth_mm > 0)
    assert np.abs(depth_mm[ok] / 1000.0 - depth[ok]).max() <= 0.0005 + 1e-6


def test_cli_no_target_exit_1_outputs_written(scene, tmp_path):
    d = scene["dir"]
    empty = tmp_path / "empty.png"
    cv2.imwrite(str(empty), np.zeros((SIZE[1], SIZE[0]), np.uint8))
    out = tmp_path / "o"
    res = _run([d / "left.jpg", d / "right.jpg", "--calib", scene["calib"], "--mask", empty, "--out", out])
    assert res.exit_code == 1
    assert "no target" in res.output.strip().splitlines()[-1]
    assert (out / "result.json").is_file()


@pytest.mark.parametrize("case, needle", [
    ("missing_image", "does not exist"),
    ("unreadable_image", "decode"),
    ("size_mismatch", "same size"),
    ("wrong_size", "calibrated size"),
    ("bad_calib", "calib"),
    ("no_calib", "uwrange calibrate"),
    ("roi_outside", "--roi"),
    ("model_missing", "does not exist"),
    ("model_not_onnx", "ONNX"),
    ("two_sources", "at most one"),
    ("bad_point", "--point"),
])
def test_cli_bad_input(scene, tmp_path, monkeypatch, case, needle):
    monkeypatch.chdir(tmp_path)  # no uwrange.yaml / uwrange_calib.yaml to pick up
    d = scene["dir"]
    left, right = d / "left.jpg", d / "right.jpg"
    args = [left, right, "--calib", scene["calib"]]
    if not case.startswith("model") and case != "two_sources":
        args += ["--roi", "100,100,50,50"]  # independent of the bundled model
    img = cv2.imread(str(left))
    if case == "missing_image":
        args[0] = tmp_path / "nope.png"
    elif case == "unreadable_image":
        (tmp_path / "bad.png").write_bytes(b"not a png")
        args[1] = tmp_path / "bad.png"
    elif case == "size_mismatch":
        cv2.imwrite(str(tmp_path / "r.png"), img[:-4])
        args[1] = tmp_path / "r.png"
    elif case == "wrong_size":
        cv2.imwrite(str(tmp_path / "l.png"), img[:-4])
        args[:2] = [tmp_path / "l.png", tmp_path / "l.png"]
    elif case == "bad_calib":
        (tmp_path / "c.yaml").write_text("%YAML:1.0\n---\nfoo: 1\n")
        args[3] = tmp_path / "c.yaml"
    elif case == "no_calib":
        args = [left, right, "--roi", "100,100,50,50"]
    elif case == "roi_outside":
        args[-1] = "470,350,50,50"
    elif case == "model_missing":
        args += ["--model", tmp_path / "m.onnx"]
    elif case == "model_not_onnx":
        (tmp_path / "m.onnx").write_bytes(b"garbage")
        card = (ROOT / "docs" / "examples" / "deeplabv3-mnv2-voc.card.yaml").read_text()
        (tmp_path / "m.yaml").write_text(card.replace("deeplabv3_257_mv_gpu.onnx", "m.onnx"))
        args += ["--model", tmp_path / "m.onnx"]
    elif case == "two_sources":
        args += ["--roi", "1,1,5,5", "--mask", d / "target_mask.png"]
    elif case == "bad_point":
        args += ["--point", "3"]
    res = _run(args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0], res.output


def test_textureless_blob_is_not_matched(scene, pipeline, tmp_path):
    """A blob of open water (a typical segmentation false positive) finds no disparity in the
    coarse pass: it is matched over the whole working range instead (never given up silently,
    issue 16), finds no valid disparity there either and is reported unreliable."""
    blob = np.zeros((SIZE[1], SIZE[0]), np.uint8)
    blob[10:60, 10:80] = 255  # top-left: open water, backscatter only
    cv2.imwrite(str(tmp_path / "blob.png"), blob)
    d = scene["dir"]
    res = measure(d / "left.jpg", d / "right.jpg", pipeline, MeasureRequest(source=TargetSource("mask", mask_path=tmp_path / "blob.png")))
    (t,) = res.targets
    assert not t.reliable and t.valid_px == 0 and "valid target pixels" in t.reason
    assert len(res.windows) == 1


def test_cli_no_options_uses_working_directory_files(scene, tmp_path, monkeypatch):
    """`uwrange measure L R` alone: ./uwrange_calib.yaml and the bundled model."""
    import shutil

    monkeypatch.chdir(tmp_path)
    shutil.copy(scene["calib"], tmp_path / "uwrange_calib.yaml")
    d = scene["dir"]
    res = _run([d / "left.jpg", d / "right.jpg", "--json"])
    assert res.exit_code in (0, 1), res.output  # 1 = the model found no target: still a result
    doc = json.loads(res.stdout)
    assert doc["calibration"]["path"].endswith("uwrange_calib.yaml")
    assert doc["model"]["path"].endswith("uwrange-pipe-deeplabv3p.onnx") and doc["roi_source"] == "model"


def test_cli_run_config_and_flag_override(scene, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "uwrange.yaml").write_text(
        f"calibration: {scene['calib']}\nmin_distance_m: 0.4\nmax_distance_m: 2.5\n"
        "matcher:\n  mode: sgbm\n")
    d = scene["dir"]
    res = _run([d / "left.jpg", d / "right.jpg", "--mask", d / "target_mask.png", "--json",
                "--max-distance", "3"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert doc["working_range_m"] == [0.4, 3.0]  # file value, then the flag overrides
    assert doc["matcher"]["mode"] == "sgbm"
    (tmp_path / "uwrange.yaml").write_text("colour: blue\n")
    res = _run([d / "left.jpg", d / "right.jpg", "--mask", d / "target_mask.png"])
    assert res.exit_code == 2 and "unknown ['colour']" in res.output


def test_the_rectification_check_and_the_lengths_run_on_the_side_thread(scene, pipeline,
                                                                        monkeypatch):
    """Both jobs run on the one side thread and give what they give inline; an error there is
    raised by measure_pair itself."""
    import threading

    import uwrange.pipeline.run as run

    where = {}
    residual, length = Pipeline._vertical_residual, Pipeline._target_length

    def recorded(name, fn):
        def call(self, *args):
            where[name] = threading.current_thread().name
            return fn(self, *args)
        return call

    monkeypatch.setattr(Pipeline, "_vertical_residual", recorded("residual", residual))
    monkeypatch.setattr(Pipeline, "_target_length", recorded("length", length))
    res = _measure(scene, pipeline)
    assert where["residual"].startswith("uwrange-side") and where["length"].startswith("uwrange-side")
    left, right = (cv2.imread(str(scene["dir"] / f)) for f in ("left.jpg", "right.jpg"))
    view = pipeline._rectify_coarse(left, right, pipeline.window_plan(MeasureRequest()),
                                    "original", run.StageTimer())
    assert res.vertical_residual == residual(pipeline, *view.small_gray)
    match = run.StereoMatch(res.disparity_px, None, ())
    assert res.target_lengths == tuple(length(pipeline, match, m) for m in res.target_masks)

    def broken(self, *args):
        raise InputError("the side job failed")

    monkeypatch.setattr(Pipeline, "_vertical_residual", broken)
    with pytest.raises(InputError, match="the side job failed"):
        _measure(scene, pipeline)


def test_a_forked_process_gets_its_own_side_thread(monkeypatch):
    import uwrange.pipeline.run as run

    here = run.side_thread()
    assert run.side_thread() is here
    monkeypatch.setattr(run.os, "getpid", lambda: -1)
    assert run.side_thread() is not here


@pytest.mark.parametrize("size_wh", [(1280, 960), (1920, 1080), (1279, 957), (642, 481)])
def test_a_blob_s_box_and_area_read_near_it_are_those_of_the_whole_frame(size_wh):
    # The box and the area are read only where the bilinear upsampling can reach (one coarse
    # pixel around the blob's coarse box): they must equal cv2.boundingRect and the count of
    # the whole full-resolution mask, for single pixels, ragged blobs and blobs at the edges,
    # also where the image is not a whole number of coarse pixels.
    from uwrange.pipeline.acquire import _upsample_blob, blob_at_full_resolution

    rng = np.random.default_rng(size_wh[0])
    ws, hs = size_wh[0] // 4, size_wh[1] // 4
    for trial in range(120):
        small = np.zeros((hs, ws), bool)
        x0, y0 = int(rng.integers(0, ws)), int(rng.integers(0, hs))
        if trial % 3 == 0:
            small[y0, x0] = True
        else:
            x1, y1 = min(ws, x0 + int(rng.integers(1, 30))), min(hs, y0 + int(rng.integers(1, 30)))
            small[y0:y1, x0:x1] = rng.random((y1 - y0, x1 - x0)) > (0.6 if trial % 3 == 2 else 0)
        if trial % 10 == 0:
            small[:, -1] = True  # along the right and bottom edges
            small[-1, :] = True
        full, bbox, area = blob_at_full_resolution(small, size_wh)
        whole = _upsample_blob(small, size_wh)
        assert np.array_equal(full, whole)
        assert bbox == tuple(cv2.boundingRect(whole.astype(np.uint8)))
        assert area == int(np.count_nonzero(whole))
    assert blob_at_full_resolution(np.zeros((hs, ws), bool), size_wh)[1:] == ((0, 0, 0, 0), 0)
