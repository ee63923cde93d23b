"""A model card kept apart from its model (--card), and ``uwrange segment`` on single images."""

import json
import shutil
import stat
from dataclasses import replace

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

from uwrange.bench.truth import read_truth, rig_from_truth, truth_calibration
from uwrange.calib.file import write_calibration
from uwrange.cli import main
from uwrange.errors import ConfigError, ImageError, InputError, ModelError
from uwrange.models import DEFAULT_CARD_PATH, DEFAULT_MODEL_PATH
from uwrange.pipeline.config import RunConfig, load_run_config
from uwrange.pipeline.run import Pipeline
from uwrange.segment.card import card_path_for
from uwrange.segment.files import collect_images, describe_blobs, segment_files
from uwrange.segment.onnx import Segmenter
from uwrange.training.evaluate import iou

SCENE = CALIB_DATA / "scenes" / "water_0.80"


@pytest.fixture(scope="module")
def apart(tmp_path_factory):
    """The bundled model alone in a read-only folder, its card in another folder."""
    root = tmp_path_factory.mktemp("apart")
    models, cards = root / "ro-models", root / "cards"
    models.mkdir()
    cards.mkdir()
    shutil.copy(DEFAULT_MODEL_PATH, models / "pipe.onnx")
    shutil.copy(DEFAULT_CARD_PATH, cards / "pipe-card.yaml")
    models.chmod(stat.S_IRUSR | stat.S_IXUSR)
    yield {"model": models / "pipe.onnx", "card": cards / "pipe-card.yaml", "root": root}
    models.chmod(stat.S_IRWXU)


def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


# ------------------------------------------------------------------ --card

def test_card_path_for_default_and_explicit(tmp_path):
    assert card_path_for(tmp_path / "m.onnx") == tmp_path / "m.yaml"
    assert card_path_for(tmp_path / "m.onnx", "elsewhere/c.yaml").as_posix() == "elsewhere/c.yaml"


def test_segmenter_takes_a_card_kept_apart(apart):
    with pytest.raises(ModelError, match="--card"):
        Segmenter(apart["model"])  # no card beside it
    seg = Segmenter(apart["model"], apart["card"])
    assert seg.card.source == str(apart["card"]) and seg.card.min_blob_margin == 1.5
    assert sorted(p.name for p in apart["model"].parent.iterdir()) == ["pipe.onnx"]


def test_run_config_card_key(tmp_path):
    (tmp_path / "uwrange.yaml").write_text("model: m/pipe.onnx\ncard: c/pipe.yaml\n")
    config = load_run_config(tmp_path / "uwrange.yaml")
    assert config.card == tmp_path / "c" / "pipe.yaml" and config.model == tmp_path / "m" / "pipe.onnx"
    assert RunConfig().card is None
    assert config.with_overrides(card=tmp_path / "x.yaml").card == tmp_path / "x.yaml"
    (tmp_path / "bad.yaml").write_text("card: [1, 2]\n")
    with pytest.raises(ConfigError, match="path string for 'card'"):
        load_run_config(tmp_path / "bad.yaml")


def test_pipeline_loads_the_configured_card(apart):
    seg = Pipeline.load_segmenter(RunConfig(model=apart["model"], card=apart["card"]))
    assert seg.card.source == str(apart["card"])
    with pytest.raises(ModelError, match="model card not found"):
        Pipeline.load_segmenter(RunConfig(model=apart["model"]))


def test_measure_card_option(apart, tmp_path):
    require(SCENE)
    calib = write_calibration(truth_calibration(rig_from_truth(read_truth(SCENE))),
                              tmp_path / "calib.yaml")
    args = ["measure", SCENE / "left.jpg", SCENE / "right.jpg", "--calib", calib,
            "--model", apart["model"], "--json"]
    res = _run(*args)
    assert res.exit_code == 2 and "model card not found" in res.output
    res = _run(*args, "--card", apart["card"])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    truth_m = read_truth(SCENE)["target"]["median_depth_m"]
    # Same model, same card as the bundled one: the scene's distance within 1 %.
    assert abs(doc["targets"][0]["depth_m"] / truth_m - 1) < 0.01


# ------------------------------------------------------------------ segment (library)

def test_target_scores_mask_equals_target_mask_and_probability_is_softmax():
    require(SCENE)
    seg = Segmenter(DEFAULT_MODEL_PATH)
    image = cv2.imread(str(SCENE / "left.jpg"))
    scores = seg.target_scores(image, "target", min_area_px=400)
    assert np.array_equal(scores.mask, seg.target_mask(image, "target", min_area_px=400).mask)
    p = scores.probability
    assert p.shape == image.shape[:2] and p.dtype == np.float32 and 0 <= p.min() and p.max() <= 1
    # Two classes: p = sigmoid(z1 - z0), so p > 0.5 exactly where the margin is > 0, i.e. where
    # the unfiltered mask is; allow the bilinear interpolation of p vs of the margin 0.2 %.
    raw = Segmenter(DEFAULT_MODEL_PATH, replace(seg.card, min_blob_margin=0.0))
    unfiltered = raw.target_mask(image, "target").mask
    assert np.mean((p > 0.5) != unfiltered) < 0.002
    with pytest.raises(InputError, match="min_area_px"):
        seg.target_scores(image, "target", min_area_px=-1)


def test_describe_blobs_known_answer():
    mask = np.zeros((10, 12), bool)
    mask[1:3, 1:4] = True  # 6 px
    mask[5:9, 6:11] = True  # 20 px
    prob = np.where(mask, 0.5, 0.0).astype(np.float32)
    prob[5:9, 6:11] = 0.9
    b1, b2 = describe_blobs(mask, prob)
    assert (b1.id, b1.bbox, b1.pixels) == (1, (6, 5, 5, 4), 20) and b1.mean_confidence == pytest.approx(0.9)
    assert (b2.bbox, b2.pixels) == ((1, 1, 3, 2), 6) and b2.mean_confidence == pytest.approx(0.5)
    with pytest.raises(InputError, match="shape"):
        describe_blobs(mask, prob[:5])


def test_collect_images_errors(tmp_path):
    with pytest.raises(InputError, match="at least one image"):
        collect_images([])
    with pytest.raises(InputError, match="does not exist"):
        collect_images([tmp_path / "nope.jpg"])
    (tmp_path / "notes.txt").write_text("x")
    with pytest.raises(InputError, match="in folder"):
        collect_images([tmp_path])
    cv2.imwrite(str(tmp_path / "b.png"), np.zeros((4, 4), np.uint8))
    cv2.imwrite(str(tmp_path / "a.JPG"), np.zeros((4, 4), np.uint8))
    assert [p.name for p in collect_images([tmp_path, tmp_path / "b.png"])] == ["a.JPG", "b.png"]


# ------------------------------------------------------------------ segment (CLI)

def test_segment_calib_scene_mask_iou_and_json(tmp_path):
    require(SCENE)
    out = tmp_path / "out"
    res = _run("segment", SCENE / "left.jpg", "--out", out, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout.strip())
    assert (doc["image"], doc["width"], doc["height"]) == (str(SCENE / "left.jpg"), 1280, 960)
    mask = cv2.imread(str(out / "left_mask.png"), cv2.IMREAD_UNCHANGED)
    truth = cv2.imread(str(SCENE / "target_mask.png"), cv2.IMREAD_GRAYSCALE) > 127
    assert mask.shape == (960, 1280) and set(np.unique(mask)) <= {0, 255}
    # Bundled model on this scene: 0.931 (docs/model-card.md).
    assert iou(mask > 0, truth) >= 0.85
    assert doc["target_fraction"] == pytest.approx((mask > 0).mean(), abs=1e-6)
    assert sum(b["pixels"] for b in doc["blobs"]) == (mask > 0).sum()
    pipe = doc["blobs"][0]
    x, y, w, h = pipe["bbox"]
    assert h == 960 and pipe["mean_confidence"] > 0.9  # the pipe crosses the whole image
    overlay = cv2.imread(str(out / "left_overlay.jpg"))
    assert overlay.shape == (960, 1280, 3)
    assert sorted(p.name for p in out.iterdir()) == ["left_mask.png", "left_overlay.jpg"]


def test_segment_folder_of_small_images_replaces_only_its_outputs(tmp_path):
    require(SCENE)
    src = tmp_path / "imgs"
    src.mkdir()
    image = cv2.imread(str(SCENE / "left.jpg"))
    cv2.imwrite(str(src / "small.png"), cv2.resize(image, (200, 150), interpolation=cv2.INTER_AREA))
    cv2.imwrite(str(src / "tall.jpg"), image[:, 400:880])  # 480x960, another aspect ratio
    cv2.imwrite(str(src / "blank.png"), np.full((64, 96, 3), 90, np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    (out / "small_mask.png").write_bytes(b"old")
    # small_mask.png is there already: replaced only when asked (--force; tests/test_guard.py)
    res = _run("segment", src, "--out", out, "--json", "--min-area", "0", "--force")
    assert res.exit_code == 0, res.output
    docs = [json.loads(line) for line in res.stdout.splitlines()]
    assert [(d["width"], d["height"]) for d in docs] == [(96, 64), (200, 150), (480, 960)]
    assert docs[0]["target_fraction"] == 0 and docs[0]["blobs"] == []
    assert docs[1]["target_fraction"] > 0.05 and docs[2]["target_fraction"] > 0.2
    assert (out / "keep.txt").read_text() == "mine"
    small = cv2.imread(str(out / "small_mask.png"), cv2.IMREAD_UNCHANGED)
    assert small.shape == (150, 200)
    assert len(list(out.iterdir())) == 7 and not list(out.glob(".*"))
    human = _run("segment", src / "small.png")
    assert human.exit_code == 0 and "small.png 200x150:" in human.output and "blob 1:" in human.output


@pytest.mark.parametrize("case", ["none", "empty-dir", "unreadable", "missing", "same-stem"])
def test_segment_bad_input_one_line_exit_2_nothing_written(tmp_path, case):
    require(SCENE)
    src = tmp_path / "in"
    src.mkdir()
    cv2.imwrite(str(src / "good.png"), np.full((48, 64, 3), 100, np.uint8))
    args = {"none": [],
            "empty-dir": [tmp_path / "empty"],
            "unreadable": [src / "good.png", src / "broken.jpg"],
            "missing": [src / "good.png", src / "missing.png"],
            "same-stem": [src / "good.png", tmp_path / "other" / "good.jpg"]}[case]
    (tmp_path / "empty").mkdir()
    (tmp_path / "empty" / "readme.txt").write_text("no images")
    (src / "broken.jpg").write_bytes(b"\xff\xd8 not really a jpeg")
    (tmp_path / "other").mkdir()
    cv2.imwrite(str(tmp_path / "other" / "good.jpg"), np.full((48, 64, 3), 100, np.uint8))
    out = tmp_path / "out"
    res = _run("segment", *args, "--out", out, "--json")
    assert res.exit_code == 2, res.output
    assert res.output.count("\n") == 1 and res.output.startswith("uwrange: error: expected")
    assert not out.exists()


def test_segment_files_errors_before_work(tmp_path):
    seg = Segmenter(DEFAULT_MODEL_PATH)
    cv2.imwrite(str(tmp_path / "a.png"), np.zeros((8, 8, 3), np.uint8))
    with pytest.raises(InputError, match="unknown class"):
        next(segment_files([tmp_path / "a.png"], seg, "pipe"))
    with pytest.raises(InputError, match="min_area_px"):
        next(segment_files([tmp_path / "a.png"], seg, "target", min_area_px=-5))
    (tmp_path / "file").write_text("x")
    with pytest.raises(InputError, match="folder"):
        next(segment_files([tmp_path / "a.png"], seg, "target", out_dir=tmp_path / "file"))
    (tmp_path / "b.png").write_bytes(b"")
    with pytest.raises(ImageError, match="b.png"):
        next(segment_files([tmp_path], seg, "target"))
