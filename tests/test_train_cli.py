"""uwrange train: the bundled ONNX back into torch, labelled data in three formats, the split,
bad input, and a short fine-tune whose card states what the exported model scores."""

import json

import cv2
import numpy as np
import pytest
from click.testing import CliRunner
from conftest import CALIB_DATA, require

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

import onnxruntime as ort  # noqa: E402

from uwrange.cli import main  # noqa: E402
from uwrange.errors import DatasetError, InputError, ModelError  # noqa: E402
from uwrange.models import DEFAULT_CARD_PATH, DEFAULT_MODEL_PATH  # noqa: E402
from uwrange.segment.card import load_model_card  # noqa: E402
from uwrange.segment.onnx import Segmenter, image_to_tensor  # noqa: E402
from uwrange.training.evaluate import iou  # noqa: E402
from uwrange.training.finetune import split_indices  # noqa: E402
from uwrange.training.from_onnx import conv_scope_to_module, load_onnx_deeplab  # noqa: E402
from uwrange.training.labelled import load_labelled, rasterise_polygons  # noqa: E402

SCENE = CALIB_DATA / "scenes" / "water_0.80"


# ------------------------------------------------------------------ ONNX -> torch

def test_conv_scope_to_module_known_answers():
    assert conv_scope_to_module("/backbone/stem/stem.0/Conv") == "backbone.stem.0"
    assert conv_scope_to_module(
        "/backbone/stages.0/stages.0.0/block/block.0/block.0.0/Conv") == "backbone.stages.0.0.block.0.0"
    assert conv_scope_to_module("/aspp/pool/pool.1/Conv") == "aspp.pool.1"
    assert conv_scope_to_module("/classifier/Conv") == "classifier"


def test_bundled_onnx_round_trip_reproduces_logits():
    require(SCENE)
    net, card = load_onnx_deeplab(DEFAULT_MODEL_PATH)
    x = image_to_tensor(cv2.imread(str(SCENE / "left.jpg")), card)
    sess = ort.InferenceSession(str(DEFAULT_MODEL_PATH), providers=["CPUExecutionProvider"])
    ref = sess.run(["logits"], {"image": x})[0]
    with torch.no_grad():
        got = net(torch.from_numpy(x)).numpy()
    # Logits reach |z| ~ 38 here; float32 summation order differs between the two runtimes.
    assert np.abs(got - ref).max() < 1e-4
    assert (got.argmax(1) == ref.argmax(1)).mean() > 0.9999


def test_from_onnx_errors(tmp_path):
    with pytest.raises(ModelError, match="does not exist|not found"):
        load_onnx_deeplab(tmp_path / "none.onnx", DEFAULT_CARD_PATH)
    card = load_model_card(DEFAULT_CARD_PATH)
    text = DEFAULT_CARD_PATH.read_text().split("\narchitecture:")[0]
    (tmp_path / "noarch.yaml").write_text(text)
    with pytest.raises(ModelError, match="architecture"):
        load_onnx_deeplab(DEFAULT_MODEL_PATH, tmp_path / "noarch.yaml")
    (tmp_path / "bad.onnx").write_bytes(b"not a protobuf at all \x00\xff")
    with pytest.raises(ModelError, match="readable ONNX"):
        load_onnx_deeplab(tmp_path / "bad.onnx", card)


# ------------------------------------------------------------------ data

def _bar_set(root, n=6, size=(320, 240), empty=()):
    """n images of a bright vertical bar on noise, masks = the bar (mask PNGs by stem)."""
    rng = np.random.default_rng(0)
    (root / "images").mkdir(parents=True)
    (root / "masks").mkdir()
    w, h = size
    for i in range(n):
        im = rng.integers(40, 90, (h, w, 3), dtype=np.uint8)
        m = np.zeros((h, w), np.uint8)
        if i not in empty:
            x0 = 30 + 40 * i % (w - 60)
            m[:, x0:x0 + 24] = 255
            im[m > 0] = (60, 200, 230)
        cv2.imwrite(str(root / "images" / f"img{i}.png"), im)
        cv2.imwrite(str(root / "masks" / f"img{i}.png"), m)
    return root / "images", root / "masks"


def test_rasterise_polygons_known_area():
    m = rasterise_polygons([[2, 2, 11, 2, 11, 7, 2, 7]], (16, 10))
    # Pixel centres inside or on the border of [2, 11] x [2, 7]: 10 x 6.
    assert m.sum() == 60 and m[2, 2] and m[7, 11] and not m[8, 5]
    assert not rasterise_polygons([[1, 1, 3, 3]], (5, 5)).any()  # two points: no area


def test_load_png_coco_labelme_agree(tmp_path):
    images, masks = _bar_set(tmp_path / "png", n=3, size=(64, 48))
    png = load_labelled(images, masks)
    assert png.format == "png" and png.names == ("img0.png", "img1.png", "img2.png")
    # The same bars as COCO polygons (one as uncompressed RLE) and as LabelMe rectangles.
    coco = {"images": [], "annotations": [], "categories": [{"id": 1, "name": "bar"},
                                                            {"id": 2, "name": "other"}]}
    (tmp_path / "lm").mkdir()
    for k, (name, m) in enumerate(zip(png.names, png.masks)):
        ys, xs = np.nonzero(m)
        x0, x1, y0, y1 = (int(v) for v in (xs.min(), xs.max(), ys.min(), ys.max()))
        coco["images"].append({"id": k, "file_name": f"some/dir/{name}", "width": 64, "height": 48})
        if k == 1:
            flat = m.T.ravel()
            change = np.flatnonzero(np.diff(flat.astype(int))) + 1
            runs = np.diff(np.concatenate([[0], change, [flat.size]]))
            counts = ([0] if flat[0] else []) + runs.tolist()
            seg = {"size": [48, 64], "counts": counts}
        else:
            seg = [[x0, y0, x1, y0, x1, y1, x0, y1]]
        coco["annotations"].append({"image_id": k, "category_id": 1, "segmentation": seg})
        coco["annotations"].append({"image_id": k, "category_id": 2,
                                    "segmentation": [[0, 0, 5, 0, 5, 5, 0, 5]]})
        (tmp_path / "lm" / f"{name[:-4]}.json").write_text(json.dumps({
            "imageWidth": 64, "imageHeight": 48,
            "shapes": [{"label": "bar", "shape_type": "rectangle", "points": [[x0, y0], [x1, y1]]},
                       {"label": "fish", "points": [[0, 40], [5, 40], [5, 47]]}]}))
    (tmp_path / "coco.json").write_text(json.dumps(coco))
    c = load_labelled(images, tmp_path / "coco.json", classes=["bar"])
    lm = load_labelled(images, tmp_path / "lm", classes=["bar"])
    assert c.format == "coco" and lm.format == "labelme"
    for a, b, d in zip(png.masks, c.masks, lm.masks):
        assert np.array_equal(a, b) and np.array_equal(a, d)
    every = load_labelled(images, tmp_path / "coco.json")  # default: all categories
    assert every.masks[0][:6, :6].all() and every.masks[0].sum() == png.masks[0].sum() + 36


@pytest.mark.parametrize("case, match", [
    ("no-images", "expected images"),
    ("one-image", "at least 2"),
    ("missing-mask", "expected a mask for every image"),
    ("other-size", "at the image's size"),
    ("all-empty", "target pixels in at least one mask"),
    ("unknown-format", "neither"),
    ("coco-as-folder", "COCO .json"),
    ("bad-json", "readable JSON"),
    ("circle", "polygon or rectangle"),
])
def test_load_labelled_errors(tmp_path, case, match):
    images, masks = _bar_set(tmp_path / "d", n=3, size=(64, 48),
                             empty=(0, 1, 2) if case == "all-empty" else ())
    fmt = "auto"
    if case == "no-images":
        images = tmp_path / "none"
        images.mkdir()
    elif case == "one-image":
        for f in list(images.iterdir())[1:]:
            f.unlink()
    elif case == "missing-mask":
        (masks / "img1.png").unlink()
    elif case == "other-size":
        cv2.imwrite(str(masks / "img2.png"), np.zeros((24, 32), np.uint8))
    elif case == "unknown-format":
        masks = tmp_path / "txt"
        masks.mkdir()
        (masks / "a.txt").write_text("x")
    elif case == "coco-as-folder":
        fmt = "coco"
    elif case in ("bad-json", "circle"):
        masks = tmp_path / "lm"
        masks.mkdir()
        for i in range(3):
            doc = {"shapes": [{"label": "x", "shape_type": "circle", "points": [[1, 1], [4, 4]]}]}
            (masks / f"img{i}.json").write_text("{nope" if case == "bad-json" else json.dumps(doc))
    with pytest.raises(DatasetError, match=match):
        load_labelled(images, masks, fmt=fmt)


def test_split_is_seeded_and_stratified():
    positive = [True] * 8 + [False] * 2
    train, val = split_indices(positive, 0.25, seed=3)
    assert (train, val) == split_indices(positive, 0.25, seed=3)
    assert len(val) == 3 and sum(positive[i] for i in val) == 2 and sorted(train + val) == list(range(10))
    assert split_indices(positive, 0.25, seed=4) != (train, val)
    assert split_indices([True, True], 0.5, seed=0)[1] in ([0], [1])
    with pytest.raises(InputError, match="val-fraction"):
        split_indices(positive, 1.0, seed=0)


# ------------------------------------------------------------------ CLI

def _run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


@pytest.mark.parametrize("case", ["no-images", "other-size", "empty", "format", "out-suffix",
                                  "fraction", "init"])
def test_train_bad_input_one_line_exit_2_nothing_written(tmp_path, case):
    images, masks = _bar_set(tmp_path / "d", n=3, size=(64, 48),
                             empty=(0, 1, 2) if case == "empty" else ())
    out = tmp_path / "out" / "m.onnx"
    extra = []
    if case == "no-images":
        images = tmp_path / "none"
        images.mkdir()
    elif case == "other-size":
        cv2.imwrite(str(masks / "img0.png"), np.zeros((10, 10), np.uint8))
    elif case == "format":
        extra = ["--format", "xml"]
    elif case == "out-suffix":
        out = tmp_path / "out" / "m.pt"
    elif case == "fraction":
        extra = ["--val-fraction", "0"]
    elif case == "init":
        extra = ["--init", tmp_path / "missing.pt"]
    res = _run("train", images, masks, "-o", out, "--quiet", *extra)
    assert res.exit_code == 2, res.output
    assert res.output.count("\n") == 1 and res.output.startswith("uwrange: error:")
    assert not (tmp_path / "out").exists()


def test_train_short_fine_tune_card_states_the_exported_models_iou(tmp_path):
    images, masks = _bar_set(tmp_path / "d", n=5, empty=(4,))
    out = tmp_path / "out" / "bars.onnx"
    res = _run("train", images, masks, "-o", out, "--epochs", "1", "--val-fraction", "0.4",
               "--quiet", "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    card = load_model_card(out.with_suffix(".yaml"))
    v = card.info["validation_iou"]
    assert doc["validation_iou"] == v and v["n_val_images"] == len(doc["val_images"]) == 2
    assert set(doc["train_images"]) | set(doc["val_images"]) == {f"img{i}.png" for i in range(5)}
    assert card.info["fine_tuned_from"]["sha256"] and card.info["training"]["epochs_run"] == 1
    # The IoU the card states is the exported ONNX model's on the held-out images (320x240 =
    # the input size: no resizing, so the segmenter's mask is the network's argmax).
    seg = Segmenter(out)
    pred, truth = [], []
    for name in doc["val_images"]:
        pred.append(seg.target_mask(cv2.imread(str(images / name)), "target").mask)
        truth.append(cv2.imread(str(masks / name), cv2.IMREAD_GRAYSCALE) > 0)
    assert iou(np.array(pred), np.array(truth)) == pytest.approx(v["after"], abs=2e-3)
    assert sorted(p.name for p in out.parent.iterdir()) == ["bars.onnx", "bars.yaml"]
