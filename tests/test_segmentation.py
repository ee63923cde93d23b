"""Tests of uwrange.segment.onnx: model card, graph checks, pre/post-processing, targets.

Two kinds of models are used:

* tiny ONNX graphs built here with ``onnx.helper`` (``onnx`` is a training-only dependency;
  these tests skip without it) whose output is a known function of the input, so every
  pre-processing choice (colour order, normalisation, layout, size order) has an exact answer;
* the external DeepLabv3 MobileNetV2 PASCAL VOC model in ``../shared/data`` (a model this
  project did not make), run on real SUIM diver photographs (skipped when absent).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml

from uwrange.errors import InputError, ModelError
from uwrange.segment.card import (
    ModelCard,
    card_path_for,
    load_model_card,
    write_model_card,
)
from uwrange.segment.masks import clean_mask, split_targets
from uwrange.segment.onnx import Segmenter

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
VOC_DIR = DATA / "deeplabv3-mnv2-voc"
VOC_MODEL = VOC_DIR / "deeplabv3_257_mv_gpu.onnx"
VOC_CARD = Path(__file__).resolve().parents[1] / "docs" / "examples" / "deeplabv3-mnv2-voc.card.yaml"
SUIM = DATA / "suim-samples"

# Tiny model geometry: input (width, height) = (8, 6), deliberately not square so that a
# swapped (width, height) shows up; test images are 40x30 (5x the model input).
W, H = 8, 6
IMG_W, IMG_H = 40, 30


# --------------------------------------------------------------------------- helpers


def _card_dict(**over):
    card = {
        "format": "uwrange-model-card",
        "format_version": 1,
        "input": {
            "name": "x",
            "size": [W, H],
            "layout": "NCHW",
            "color_order": "rgb",
            "dtype": "float32",
            "normalization": {"mean": [0, 0, 0], "std": [1, 1, 1]},
        },
        "output": {"name": "y", "kind": "logits"},
        "classes": ["red", "green", "blue"],
        "license": "test",
    }
    for dotted, value in over.items():
        keys = dotted.split("__")
        node = card
        for k in keys[:-1]:
            node = node[k]
        if value is _DELETE:
            del node[keys[-1]]
        else:
            node[keys[-1]] = value
    return card


_DELETE = object()


def _write_card(path: Path, **over) -> Path:
    path.write_text(yaml.safe_dump(_card_dict(**over)), encoding="utf-8")
    return path


def _tiny_model(path: Path, kind: str) -> Path:
    """Save a tiny ONNX graph; ``kind`` picks the graph.

    identity_nchw / identity_nhwc: logits = normalised input (3 classes = 3 channels);
    argmax_nchw: label map = argmax over channels (int64, (1, h, w));
    uint8_nhwc: uint8 input cast to float (logits NHWC);
    reshape_dynamic: dynamic input size but a fixed Reshape inside, so it fails at run time
    unless the input is exactly (1, 3, 6, 8).
    """
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    f32, u8, i64 = TensorProto.FLOAT, TensorProto.UINT8, TensorProto.INT64
    inits = []
    if kind == "identity_nchw":
        x = helper.make_tensor_value_info("x", f32, [1, 3, H, W])
        y = helper.make_tensor_value_info("y", f32, [1, 3, H, W])
        nodes = [helper.make_node("Identity", ["x"], ["y"])]
    elif kind == "identity_nhwc":
        x = helper.make_tensor_value_info("x", f32, [1, H, W, 3])
        y = helper.make_tensor_value_info("y", f32, [1, H, W, 3])
        nodes = [helper.make_node("Identity", ["x"], ["y"])]
    elif kind == "argmax_nchw":
        x = helper.make_tensor_value_info("x", f32, [1, 3, H, W])
        y = helper.make_tensor_value_info("y", i64, [1, H, W])
        nodes = [helper.make_node("ArgMax", ["x"], ["y"], axis=1, keepdims=0)]
    elif kind == "uint8_nhwc":
        x = helper.make_tensor_value_info("x", u8, [1, H, W, 3])
        y = helper.make_tensor_value_info("y", f32, [1, H, W, 3])
        nodes = [helper.make_node("Cast", ["x"], ["y"], to=f32)]
    elif kind == "reshape_dynamic":
        x = helper.make_tensor_value_info("x", f32, [1, 3, "h", "w"])
        y = helper.make_tensor_value_info("y", f32, [1, 3, H, W])
        inits = [helper.make_tensor("shape", i64, [4], [1, 3, H, W])]
        nodes = [helper.make_node("Reshape", ["x", "shape"], ["y"])]
    else:  # pragma: no cover - test helper misuse
        raise AssertionError(kind)
    graph = helper.make_graph(nodes, kind, [x], [y], initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(path))
    return path


def _two_colour_image() -> np.ndarray:
    """40x30 BGR image: left half pure red (R=200), right half pure blue (B=200)."""
    image = np.zeros((IMG_H, IMG_W, 3), np.uint8)
    image[:, : IMG_W // 2, 2] = 200  # BGR index 2 = red
    image[:, IMG_W // 2 :, 0] = 200  # BGR index 0 = blue
    return image


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Folder with the tiny models, each with a matching card next to it."""
    folder = tmp_path_factory.mktemp("tiny")
    models = {}
    for kind in ("identity_nchw", "identity_nhwc", "argmax_nchw", "uint8_nhwc", "reshape_dynamic"):
        path = _tiny_model(folder / f"{kind}.onnx", kind)
        over = {}
        if kind == "identity_nhwc":
            over["input__layout"] = "NHWC"
        if kind == "argmax_nchw":
            over["output__kind"] = "labels"
        if kind == "uint8_nhwc":
            over.update(input__layout="NHWC", input__dtype="uint8")
        _write_card(card_path_for(path), **over)
        models[kind] = path
    return models


# --------------------------------------------------------------------------- tiny models


@pytest.mark.parametrize("kind", ["identity_nchw", "identity_nhwc", "argmax_nchw", "uint8_nhwc"])
@pytest.mark.parametrize("upsample", ["nearest", "bilinear"])
def test_label_map_known_answer(tiny, kind, upsample):
    # RGB input: left half argmax = channel 0 (red), right half = channel 2 (blue).
    seg = Segmenter(tiny[kind], upsample=upsample)
    result = seg.segment(_two_colour_image())
    assert result.labels.shape == (IMG_H, IMG_W)
    # Exact: the model input pixels split at column 4 = image column 20 (factor 5); nearest
    # upsampling maps column j to j // 5, and bilinear logits cross over exactly half-way
    # between the model pixel centres at image x = 17 and 22, i.e. between columns 19 and 20
    # (the two colours are symmetric, 200 vs 0).
    assert np.all(result.labels[:, :20] == 0)
    assert np.all(result.labels[:, 20:] == 2)
    t = result.timing
    assert t.pre_ms >= 0 and t.infer_ms > 0 and t.post_ms >= 0
    assert t.total_ms == pytest.approx(t.pre_ms + t.infer_ms + t.post_ms)
    assert set(t.as_dict()) == {"pre", "infer", "post", "total"}


def test_bgr_colour_order_swaps_classes(tmp_path, tiny):
    card = load_model_card(card_path_for(tiny["identity_nchw"]))
    bgr = ModelCard.from_dict(
        _card_dict(input__color_order="bgr"), source="bgr-card"
    )
    labels = Segmenter(tiny["identity_nchw"], bgr).segment(_two_colour_image()).labels
    # In BGR order the red half is channel 2 and the blue half channel 0.
    assert np.all(labels[:, :20] == 2) and np.all(labels[:, 20:] == 0)
    assert card.color_order == "rgb"


def test_normalisation_mean_std_and_scale_offset(tiny):
    # mean (255, 0, 10) in RGB order: the red half becomes (-55, 0, -10), so its argmax is
    # green (1); the blue half becomes (-255, 0, 190) and stays blue (2). Nearest upsampling keeps the
    # split exact (bilinear would move it, the logits are no longer symmetric).
    image = _two_colour_image()
    by_mean = ModelCard.from_dict(
        _card_dict(input__normalization={"mean": [255, 0, 10], "std": [1, 1, 1]})
    )
    # Same transform written as x * scale + offset.
    by_scale = ModelCard.from_dict(
        _card_dict(input__normalization={"scale": [1, 1, 1], "offset": [-255, 0, -10]})
    )
    assert by_scale.mean == pytest.approx(by_mean.mean) and by_scale.std == pytest.approx(by_mean.std)
    for card in (by_mean, by_scale):
        labels = Segmenter(tiny["identity_nchw"], card, upsample="nearest").segment(image).labels
        assert np.all(labels[:, :20] == 1) and np.all(labels[:, 20:] == 2)


def test_target_mask_and_cleaning(tiny):
    seg = Segmenter(tiny["identity_nchw"])
    image = _two_colour_image()
    image[2:4, 30:32] = (0, 0, 200)  # a 2x2 red speck inside the blue half
    # The speck is below the model's resolution (one 5x5 model pixel mixes it away): nearest
    # upsampling therefore gives exactly the left half.
    res = Segmenter(tiny["identity_nchw"], upsample="nearest").target_mask(image, "red")
    assert res.mask.dtype == bool and res.mask.shape == (IMG_H, IMG_W)
    assert res.class_ids == (0,)
    assert res.mask[:, :20].all() and not res.mask[:, 20:].any()
    # Two classes at once, given as a comma-separated string or a list.
    both = seg.target_mask(image, "red, blue").mask
    assert both.all()
    assert np.array_equal(seg.target_mask(image, ["blue"]).mask, ~res.mask)
    # Blob removal: the 600 px red half is removed by min_area_px=601 and kept by 600.
    assert not seg.target_mask(image, "red", min_area_px=601).mask.any()
    assert seg.target_mask(image, "red", min_area_px=600).mask.sum() == 600


def test_bilinear_mask_equals_argmax_for_two_classes(tmp_path):
    """For two classes the margin shortcut equals bilinear logits + argmax exactly."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    # logits = first two input channels (R and G after RGB reordering).
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, H, W])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, H, W])
    starts = helper.make_tensor("s", TensorProto.INT64, [1], [0])
    ends = helper.make_tensor("e", TensorProto.INT64, [1], [2])
    axes = helper.make_tensor("a", TensorProto.INT64, [1], [1])
    node = helper.make_node("Slice", ["x", "s", "e", "a"], ["y"])
    graph = helper.make_graph([node], "slice", [x], [y], initializer=[starts, ends, axes])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "two.onnx"
    onnx.save(model, str(path))
    _write_card(card_path_for(path), classes=["a", "b"])
    image = np.random.default_rng(3).integers(0, 256, (IMG_H, IMG_W, 3), dtype=np.uint8)
    seg = Segmenter(path, upsample="bilinear")
    labels = seg.segment(image).labels
    mask = seg.target_mask(image, "b").mask
    # Interpolation is linear, so margin(z_b - z_a) > 0 <=> z_b > z_a pixel by pixel; only
    # exact ties (measure zero with random data) could differ.
    assert np.array_equal(mask, labels == 1)
    assert 0.2 < mask.mean() < 0.8  # random colours: both classes present


def test_drop_weak_blobs_known_answer():
    from uwrange.segment.masks import drop_weak_blobs

    margin = np.full((10, 12), -2.0, np.float32)
    margin[1:4, 1:4] = 3.0   # strong blob: mean 3
    margin[6:9, 6:11] = 1.0  # weak blob: mean 1
    margin[6, 6] = 4.0       # ... mean (14 * 1 + 4) / 15 = 1.2
    mask = margin > 0
    kept = drop_weak_blobs(mask, margin, 2.0)
    assert kept[1:4, 1:4].all() and not kept[6:9, 6:11].any()
    assert int(kept.sum()) == 9
    assert drop_weak_blobs(mask, margin, 1.2)[6:9, 6:11].all()  # mean 1.2 >= 1.2 is kept
    assert drop_weak_blobs(mask, margin, 0.0) is mask  # 0 = off
    assert not drop_weak_blobs(np.zeros_like(mask), margin, 2.0).any()


@pytest.mark.parametrize("upsample", ["nearest", "bilinear"])
def test_min_blob_margin_drops_weak_blobs_at_image_size(tmp_path, upsample):
    """A card's output.min_blob_margin removes a weak blob and keeps the strong one whole."""
    onnx = pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    # Two classes: logits = (R, G) of the normalised input, margin = G - R.
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, H, W])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, H, W])
    inits = [helper.make_tensor(n, TensorProto.INT64, [1], [v]) for n, v in (("s", 0), ("e", 2), ("a", 1))]
    graph = helper.make_graph([helper.make_node("Slice", ["x", "s", "e", "a"], ["y"])], "g", [x], [y],
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    path = tmp_path / "two.onnx"
    onnx.save(model, str(path))
    # Model pixels (W x H = 8 x 6): a strong blob (margin 200) in columns 0-2, a weak one
    # (margin 20) in columns 6-7, background (margin -100) between; each model pixel is 5x5
    # image pixels.
    small = np.zeros((H, W, 3), np.uint8)
    small[:, :, 2] = 100                     # R (BGR index 2): background margin -100
    small[1:5, 0:3, 2], small[1:5, 0:3, 1] = 0, 200   # strong: margin +200
    small[1:5, 6:8, 2], small[1:5, 6:8, 1] = 0, 20    # weak: margin +20
    image = cv2.resize(small, (IMG_W, IMG_H), interpolation=cv2.INTER_NEAREST)
    for margin, weak_kept in ((0.0, True), (50.0, False)):
        _write_card(card_path_for(path), classes=["a", "b"], output__min_blob_margin=margin)
        mask = Segmenter(path, upsample=upsample).target_mask(image, "b").mask
        assert mask[10:20, 2:12].all()  # the strong blob's interior survives either way
        assert bool(mask[10:20, 32:38].any()) == weak_kept
    assert load_model_card(card_path_for(path)).to_dict()["output"]["min_blob_margin"] == 50.0


def test_grey_image_accepted(tiny):
    grey = np.full((IMG_H, IMG_W), 100, np.uint8)
    labels = Segmenter(tiny["identity_nchw"]).segment(grey).labels
    # All channels equal -> argmax takes the first class everywhere.
    assert labels.shape == (IMG_H, IMG_W) and np.all(labels == 0)


def test_card_roundtrip_and_from_card(tmp_path, tiny):
    card = ModelCard.from_dict(_card_dict(model="identity_nchw.onnx"), source="x")
    assert card.input_size == (W, H)
    assert card.info == {"license": "test"}
    path = write_model_card(card, tmp_path / "copy.yaml")
    again = load_model_card(path)
    assert again.to_dict() == card.to_dict()
    assert not list(tmp_path.glob("*.tmp"))
    # from_card finds the model from the card's `model` field, relative to the card.
    (tmp_path / "identity_nchw.onnx").write_bytes(tiny["identity_nchw"].read_bytes())
    seg = Segmenter.from_card(path)
    assert seg.model_path == tmp_path / "identity_nchw.onnx"
    # Without a `model` field it takes the card's name with .onnx.
    seg2 = Segmenter.from_card(card_path_for(tiny["argmax_nchw"]))
    assert seg2.model_path == tiny["argmax_nchw"]


# --------------------------------------------------------------------------- errors


def test_missing_model_file(tmp_path):
    _write_card(tmp_path / "none.yaml")
    with pytest.raises(ModelError, match="model file not found"):
        Segmenter(tmp_path / "none.onnx")


def test_corrupt_model_file(tmp_path):
    path = tmp_path / "bad.onnx"
    path.write_bytes(b"this is not a protobuf \x00\xff" * 10)
    _write_card(card_path_for(path))
    with pytest.raises(ModelError, match="expected a valid ONNX model"):
        Segmenter(path)


def test_missing_card(tiny, tmp_path):
    model = tmp_path / "lonely.onnx"
    model.write_bytes(tiny["identity_nchw"].read_bytes())
    with pytest.raises(ModelError, match="model card not found"):
        Segmenter(model)


def test_card_not_yaml_and_not_mapping(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("input: [unclosed\n", encoding="utf-8")
    with pytest.raises(ModelError, match="expected readable YAML"):
        load_model_card(bad)
    bad.write_text("- just\n- a list\n", encoding="utf-8")
    with pytest.raises(ModelError, match="expected a YAML mapping"):
        load_model_card(bad)


@pytest.mark.parametrize(
    "field, name",
    [
        ("input", "input"),
        ("input__name", "input.name"),
        ("input__size", "input.size"),
        ("input__layout", "input.layout"),
        ("input__color_order", "input.color_order"),
        ("input__normalization", "input.normalization"),
        ("output", "output"),
        ("output__kind", "output.kind"),
        ("classes", "classes"),
    ],
)
def test_card_missing_field_is_named(tmp_path, field, name):
    path = _write_card(tmp_path / "card.yaml", **{field: _DELETE})
    with pytest.raises(ModelError, match=f"missing field '{name}'"):
        load_model_card(path)


@pytest.mark.parametrize(
    "over, match",
    [
        ({"input__size": [8]}, "input.size"),
        ({"input__size": [8, -6]}, "input.size"),
        ({"input__layout": "NCWH"}, "input.layout one of NCHW, NHWC"),
        ({"input__color_order": "hsv"}, "input.color_order"),
        ({"input__dtype": "float16"}, "input.dtype"),
        ({"output__kind": "probabilities"}, "output.kind"),
        ({"classes": ["only"]}, "at least 2 distinct"),
        ({"classes": ["a", "a"]}, "at least 2 distinct"),
        ({"input__normalization": {"mean": [1, 2], "std": 1}}, "3 numbers"),
        ({"input__normalization": {"mean": ["x", 0, 0], "std": 1}}, "expected numbers"),
        ({"input__normalization": {"mean": 0, "std": 0}}, "positive normalization std"),
        ({"input__normalization": {"scale": 0, "offset": 0}}, "non-zero normalization.scale"),
        ({"input__normalization": {"scale": 1}}, "missing field 'input.normalization.offset'"),
        ({"input__normalization": 3}, "to be a mapping"),
        ({"output__min_blob_margin": -1.0}, "min_blob_margin as a number >= 0"),
        ({"output__min_blob_margin": "high"}, "min_blob_margin as a number >= 0"),
        ({"output__min_blob_margin": True}, "min_blob_margin as a number >= 0"),
        ({"output__min_blob_margin": 1.0, "output__kind": "labels"}, "needs output.kind logits"),
    ],
)
def test_card_invalid_values(over, match):
    with pytest.raises(ModelError, match=match):
        ModelCard.from_dict(_card_dict(**over))


@pytest.mark.parametrize(
    "over, match",
    [
        ({"input__name": "image"}, "expected input 'image', the graph has x"),
        ({"input__size": [8, 8]}, r"expected input 'x' of shape \[1, 3, 8, 8\]"),
        ({"input__layout": "NHWC"}, r"of shape \[1, 6, 8, 3\]"),
        ({"input__dtype": "uint8"}, "expected input type tensor\\(uint8\\)"),
        ({"output__name": "logits"}, "expected output 'logits', the graph has y"),
        ({"classes": ["a", "b", "c", "d"]}, "with 4 classes on axis 1"),
    ],
)
def test_card_graph_mismatch(tmp_path, tiny, over, match):
    card = ModelCard.from_dict(_card_dict(**over), source="card.yaml")
    with pytest.raises(ModelError, match="does not match") as info:
        Segmenter(tiny["identity_nchw"], card)
    assert info.match(match)


def test_label_output_shape_mismatch(tiny):
    # A logits model described as a label map: rank-4 output with 3 channels is not a map.
    card = ModelCard.from_dict(_card_dict(output__kind="labels"))
    with pytest.raises(ModelError, match="label map"):
        Segmenter(tiny["identity_nchw"], card)


def test_model_run_failure_is_model_error(tiny):
    # The graph accepts any h, w but reshapes to 6x8: a 4x4 card passes the (dynamic) shape
    # check and then fails at run time.
    card = ModelCard.from_dict(_card_dict(input__size=[4, 4]))
    seg = Segmenter(tiny["reshape_dynamic"], card)
    with pytest.raises(ModelError, match="failed to run"):
        seg.segment(_two_colour_image())


def test_unknown_class_lists_available(tiny):
    seg = Segmenter(tiny["identity_nchw"])
    with pytest.raises(InputError, match="unknown class 'pipe'.*expected one of red, green, blue"):
        seg.target_mask(_two_colour_image(), "pipe")
    with pytest.raises(InputError, match="at least one target class"):
        seg.target_mask(_two_colour_image(), " , ")


def test_bad_image_and_options(tiny):
    seg = Segmenter(tiny["identity_nchw"])
    with pytest.raises(InputError, match=r"expected a BGR uint8 image of shape \(H, W, 3\)"):
        seg.segment(np.zeros((10, 10, 4), np.uint8))
    with pytest.raises(InputError, match="BGR uint8"):
        seg.segment(np.zeros((10, 10, 3), np.float32))
    with pytest.raises(InputError, match="min_area_px >= 0"):
        seg.target_mask(_two_colour_image(), "red", min_area_px=-1)
    with pytest.raises(InputError, match="upsample one of nearest, bilinear"):
        Segmenter(tiny["identity_nchw"], upsample="cubic")
    with pytest.raises(InputError, match="threads >= 1"):
        Segmenter(tiny["identity_nchw"], threads=0)


# --------------------------------------------------------------------------- mask tools


def _blobs() -> np.ndarray:
    mask = np.zeros((50, 60), bool)
    mask[5:15, 40:55] = True  # 10x15 = 150 px
    mask[20:40, 5:25] = True  # 20x20 = 400 px
    mask[45:47, 2:4] = True  # 2x2 = 4 px
    mask[44, 30] = True  # single pixel, diagonal neighbour of nothing
    return mask


def test_split_targets_known_components():
    targets = split_targets(_blobs(), min_area_px=5)
    assert [t.id for t in targets] == [1, 2]
    assert [t.area_px for t in targets] == [400, 150]
    assert targets[0].bbox == (5, 20, 20, 20)
    assert targets[1].bbox == (40, 5, 15, 10)
    assert targets[1].mask.sum() == 150 and targets[1].mask[5:15, 40:55].all()
    assert len(split_targets(_blobs())) == 4
    assert split_targets(np.zeros((4, 4), bool)) == []
    # 8-connectivity: two diagonal pixels are one target.
    diag = np.eye(3, dtype=bool)
    assert [t.area_px for t in split_targets(diag)] == [3]


def test_clean_mask():
    mask = _blobs()
    cleaned = clean_mask(mask, min_area_px=100)
    assert cleaned.sum() == 550
    largest = clean_mask(mask, largest_only=True)
    assert largest.sum() == 400 and largest[20:40, 5:25].all()
    assert clean_mask(mask).sum() == mask.sum()
    # Nothing left after removal: largest_only keeps nothing rather than failing.
    assert not clean_mask(mask, min_area_px=1000, largest_only=True).any()


def test_mask_tool_errors():
    with pytest.raises(InputError, match=r"2-D \(H, W\) mask"):
        split_targets(np.zeros((3, 3, 3), bool))
    with pytest.raises(InputError, match="min_area_px >= 0"):
        split_targets(np.zeros((3, 3), bool), min_area_px=-2)
    with pytest.raises(InputError, match="min_area_px >= 0"):
        clean_mask(np.zeros((3, 3), bool), min_area_px=-2)


# --------------------------------------------------------------------------- external model


@pytest.fixture(scope="module")
def voc():
    if not VOC_MODEL.is_file():
        pytest.skip("../shared/data/deeplabv3-mnv2-voc is absent")
    return Segmenter(VOC_MODEL, VOC_CARD)


def _suim_diver_mask(name: str) -> np.ndarray:
    """SUIM mask: RGB thresholded at 128; divers are code 001 (only blue set)."""
    bgr = cv2.imread(str(SUIM / "masks" / f"{name}.png"), cv2.IMREAD_COLOR)
    b, g, r = (bgr[:, :, i] >= 128 for i in range(3))
    return b & ~g & ~r


def test_example_card_matches_labels_file():
    if not VOC_DIR.is_dir():
        pytest.skip("../shared/data/deeplabv3-mnv2-voc is absent")
    labels = (VOC_DIR / "deeplabv3_257_mv_gpu.labels.txt").read_text().split("\n")
    labels = [lab for lab in labels if lab.strip()]
    card = load_model_card(VOC_CARD)
    assert len(card.classes) == len(labels) == 21
    assert card.classes.index("person") == labels.index("person") == 15


def test_voc_model_person_on_suim_divers(voc):
    if not (SUIM / "images").is_dir():
        pytest.skip("../shared/data/suim-samples is absent")
    ious = {}
    for name in ("d_r_47_", "d_r_598_"):
        image = cv2.imread(str(SUIM / "images" / f"{name}.jpg"), cv2.IMREAD_COLOR)
        truth = _suim_diver_mask(name)
        res = voc.target_mask(image, "person")
        assert res.mask.shape == truth.shape == image.shape[:2]
        ious[name] = (res.mask & truth).sum() / (res.mask | truth).sum()
    # Measured (onnxruntime 1.32, bilinear): d_r_47_ IoU 0.58, d_r_598_ IoU 0.00 (the land
    # model misses the second diver entirely). A land model on underwater photographs: we only
    # assert that it finds a clear part of the first diver and that the code path works.
    assert ious["d_r_47_"] > 0.4
    assert 0.0 <= ious["d_r_598_"] <= 1.0


def test_voc_label_map(voc):
    if not (SUIM / "images").is_dir():
        pytest.skip("../shared/data/suim-samples is absent")
    image = cv2.imread(str(SUIM / "images" / "d_r_47_.jpg"), cv2.IMREAD_COLOR)
    res = voc.segment(image)
    assert res.labels.shape == image.shape[:2]
    assert res.labels.min() >= 0 and res.labels.max() < 21
    # Measured: 4.7 % of the pixels are "person" (class 15). The label map (21 logits
    # upsampled, then argmax) and target_mask (margin upsampled) may differ only where the
    # margin shortcut differs from the full argmax, next to three-class junctions: measured
    # 0 pixels here; 0.5 % leaves room for other onnxruntime builds.
    person = res.labels == 15
    mask = voc.target_mask(image, "person").mask
    assert person.mean() > 0.02
    assert np.mean(person != mask) < 0.005


# --------------------------------------------------------------------------- bundled model


def _bundled():
    from uwrange.models import DEFAULT_MODEL_PATH

    if not DEFAULT_MODEL_PATH.is_file():
        pytest.skip("the bundled model is not built (python -m uwrange.training.train)")
    return Segmenter(DEFAULT_MODEL_PATH)


def test_bundled_model_card():
    from uwrange.models import (
        DEFAULT_CARD_PATH,
        DEFAULT_MODEL_PATH,
        DEFAULT_TARGET_CLASS,
    )

    seg = _bundled()
    assert seg.card.source == str(DEFAULT_CARD_PATH)
    assert DEFAULT_TARGET_CLASS in seg.card.classes
    assert DEFAULT_MODEL_PATH.stat().st_size <= 8 * 1024 * 1024  # issue 4: at most 8 MB
    info = seg.card.info
    for key in ("training_data", "validation_iou", "speed_ms", "file_size_bytes", "license"):
        assert key in info
    assert info["file_size_bytes"] == DEFAULT_MODEL_PATH.stat().st_size
    assert info["onnx_opset"] >= 17
    # The blob filter chosen on validation is part of the shipped card (docs/model-card.md).
    assert seg.card.min_blob_margin > 0 and "postprocess" in info


def test_bundled_model_on_held_out_renders():
    """The shipped model on 3 held-out validation scenes (seeds never used for training)."""
    pytest.importorskip("uwrange.synth.render")
    from uwrange.training.samples import VALIDATION_SEED_OFFSET, render_sample

    seg = _bundled()
    inter = union = 0
    for seed in range(VALIDATION_SEED_OFFSET + 200, VALIDATION_SEED_OFFSET + 203):
        sample = render_sample(seed, seg.card.input_size)
        mask = seg.target_mask(sample.image, "target").mask
        truth = sample.labels == 1
        inter += int((mask & truth).sum())
        union += int((mask | truth).sum())
    # Held-out seeds beyond the card's validation split. 0.7 catches a broken export /
    # pre-processing (IoU near 0.2, the target fraction, or 0) while allowing for the model's
    # scene-to-scene spread (validation IoU 0.89 over 200 scenes, docs/model-card.md).
    assert inter / union > 0.7


def test_bundled_model_on_calib_scenes():
    """The shipped model on the bundled scenes (1280x960).

    Measured (docs/model-card.md): IoU 0.855-0.995 on all 13 scenes. The threshold 0.80
    leaves room for onnxruntime / OpenCV resize differences between machines; it still fails
    for a broken model or pre-processing (the version-3 model scored 0.01 in air).
    """
    from uwrange.training.evaluate import score_scenes

    root = Path(__file__).resolve().parents[1] / "calib_data" / "scenes"
    if not (root / "water_0.30").is_dir():
        pytest.skip("calib_data/scenes is not present")
    scores = {s.name: s.iou for s in score_scenes(root, _bundled())}
    assert len(scores) == 13
    for name, value in scores.items():
        assert value >= 0.80, (name, value)
