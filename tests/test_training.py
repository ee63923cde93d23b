"""Tests of uwrange.training: the DeepLabv3+ model, ONNX export + card, dataset, training loop.

All need torch (the ``train`` extra) and skip without it; they use random weights and tiny
inputs, so they do not depend on a trained model and stay fast.
"""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from uwrange.errors import InputError, ModelError  # noqa: E402
from uwrange.segment.card import card_path_for, load_model_card  # noqa: E402
from uwrange.segment.onnx import Segmenter, image_to_tensor  # noqa: E402
from uwrange.training.deeplab import DeepLabConfig, DeepLabV3Plus, make_divisible  # noqa: E402
from uwrange.training.export import (  # noqa: E402
    INPUT_NAME,
    export_model,
    export_onnx,
    load_checkpoint,
    make_card,
)


@pytest.fixture(scope="module")
def small_model():
    torch.manual_seed(0)
    model = DeepLabV3Plus(DeepLabConfig(num_classes=3, width=0.35, aspp_channels=32,
                                        low_level_channels=16, decoder_channels=32))
    # Non-trivial batch-norm statistics, so that eval-mode export is really tested.
    model.train()
    with torch.no_grad():
        for _ in range(2):
            model(torch.randn(2, 3, 64, 96))
    return model.eval()


def test_make_divisible():
    # MobileNet's rounding: 32 * 0.35 = 11.2 -> 16 (8 would be < 90 % of 11.2); 24 * 0.5 = 12 -> 16.
    assert make_divisible(11.2) == 16
    assert make_divisible(12) == 16
    assert make_divisible(320 * 0.5) == 160
    assert make_divisible(3) == 8


@pytest.mark.parametrize("width", [0.35, 0.5])
def test_output_stride_and_shapes(width):
    model = DeepLabV3Plus(DeepLabConfig(num_classes=3, width=width)).eval()
    x = torch.zeros(1, 3, 96, 128)  # (N, C, H, W): height 96, width 128
    with torch.no_grad():
        low, high = model.backbone(x)
        out = model(x)
    # Low-level features at 1/4, high-level at 1/16 (output stride 16), logits at input size.
    assert low.shape == (1, make_divisible(24 * width), 24, 32)
    assert high.shape == (1, make_divisible(320 * width), 6, 8)
    assert out.shape == (1, 3, 96, 128)


def test_dilation_replaces_last_stride():
    model = DeepLabV3Plus(DeepLabConfig(width=0.35))
    convs = [m for m in model.backbone.modules() if isinstance(m, torch.nn.Conv2d)]
    strides = [m.stride[0] for m in convs]
    dilations = sorted({m.dilation[0] for m in convs})
    # Stem + 3 stride-2 stages = 4 stride-2 convolutions (stride 16); the 5th stage is dilated.
    assert strides.count(2) == 4
    assert dilations == [1, 2]
    aspp_dilations = sorted({m.dilation[0] for m in model.aspp.modules() if isinstance(m, torch.nn.Conv2d)})
    assert aspp_dilations == [1, 6, 12, 18]


def test_aspp_and_decoder_are_separable():
    model = DeepLabV3Plus(DeepLabConfig(width=0.5, aspp_channels=64, decoder_channels=64))
    for part in (model.aspp, model.decoder):
        for m in part.modules():
            if isinstance(m, torch.nn.Conv2d) and m.kernel_size == (3, 3):
                assert m.groups == m.in_channels  # depthwise


def test_width_changes_size():
    small = sum(p.numel() for p in DeepLabV3Plus(DeepLabConfig(width=0.35)).parameters())
    large = sum(p.numel() for p in DeepLabV3Plus(DeepLabConfig(width=0.5)).parameters())
    assert small < large


def test_config_validation_and_roundtrip():
    cfg = DeepLabConfig(num_classes=3, width=0.35, atrous_rates=(3, 6, 9))
    assert DeepLabConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(InputError, match="num_classes >= 2"):
        DeepLabConfig(num_classes=1)
    with pytest.raises(InputError, match="width multiplier"):
        DeepLabConfig(width=0.0)
    with pytest.raises(InputError, match="3 atrous rates"):
        DeepLabConfig(atrous_rates=(6, 12))
    with pytest.raises(InputError, match="aspp_channels >= 1"):
        DeepLabConfig(aspp_channels=0)


def test_export_matches_torch_through_segmenter(tmp_path, small_model):
    """ONNX export + card, run through the same Segmenter as any user model."""
    path = tmp_path / "m.onnx"
    card = export_model(small_model, path, input_size_wh=(96, 64), classes=["background", "target", "seabed"],
                        info={"training_data": "none (random weights)"}, speed_image_size_wh=(192, 128))
    import onnx

    assert max(op.version for op in onnx.load(str(path)).opset_import if op.domain in ("", "ai.onnx")) >= 17
    loaded = load_model_card(card_path_for(path))
    assert loaded.input_size == (96, 64) and loaded.classes == ("background", "target", "seabed")
    assert loaded.info["training_data"] == "none (random weights)"
    assert loaded.info["file_size_bytes"] == path.stat().st_size
    assert loaded.info["speed_ms"]["total_ms"] > 0
    assert loaded.info["architecture"]["width"] == 0.35
    assert card.to_dict() == loaded.to_dict()
    # The segmenter's label map at model size equals the torch argmax on the same tensor.
    rng = np.random.default_rng(1)
    image = rng.integers(0, 256, (64, 96, 3), dtype=np.uint8)
    tensor = image_to_tensor(image, loaded)
    with torch.no_grad():
        ref = small_model(torch.from_numpy(tensor)).numpy()[0].argmax(axis=0)
    labels = Segmenter(path).segment(image).labels
    # Float summation order differs between torch and onnxruntime (~1e-5 in the logits), so
    # only near-ties could flip: allow 0.1 % of pixels.
    assert labels.shape == (64, 96)
    assert np.mean(labels != ref) < 1e-3


def test_export_errors(tmp_path, small_model):
    with pytest.raises(InputError, match="opset >= 17"):
        export_onnx(small_model, tmp_path / "a.onnx", input_size_wh=(64, 64), opset=13)
    with pytest.raises(InputError, match="multiples of 16"):
        export_onnx(small_model, tmp_path / "a.onnx", input_size_wh=(60, 64))
    assert not list(tmp_path.iterdir())


def test_make_card_fields():
    card = make_card((256, 192), ["background", "target"])
    assert card.input_name == INPUT_NAME and card.layout == "NCHW" and card.color_order == "rgb"
    assert card.input_size == (256, 192)
    assert card.mean == (127.5,) * 3 and card.std == (127.5,) * 3


def test_checkpoint_roundtrip_and_errors(tmp_path, small_model):
    path = tmp_path / "ck.pt"
    torch.save({"config": small_model.config.to_dict(), "state_dict": small_model.state_dict(),
                "input_size": [96, 64], "classes": ["background", "target", "seabed"]}, path)
    model, meta = load_checkpoint(path)
    x = torch.randn(1, 3, 64, 96)
    with torch.no_grad():
        assert torch.equal(model(x), small_model(x))
    assert meta["input_size"] == [96, 64]
    with pytest.raises(ModelError, match="checkpoint not found"):
        load_checkpoint(tmp_path / "none.pt")
    torch.save({"state_dict": {}}, tmp_path / "bad.pt")
    with pytest.raises(ModelError, match="expected a uwrange training checkpoint"):
        load_checkpoint(tmp_path / "bad.pt")
    from uwrange.training.export import main as export_main

    with pytest.raises(InputError, match="min-blob-margin >= 0"):
        export_main([str(path), "--out", str(tmp_path / "m.onnx"), "--min-blob-margin", "-1"])
    assert not (tmp_path / "m.onnx").exists()
    assert make_card((32, 24), ["a", "b"], min_blob_margin=1.5).to_dict()["output"]["min_blob_margin"] == 1.5


# --------------------------------------------------------------------------- dataset


def test_random_scene_is_seeded_and_has_targets():
    from uwrange.training.samples import random_scene

    a, b = random_scene(7), random_scene(7)
    assert a.describe() == b.describe()
    assert random_scene(8).describe() != a.describe()
    for seed in range(20):
        scene = random_scene(seed)
        targets = [o for o in scene.objects if o.is_target]
        assert 1 <= len(targets) <= 2
        # The target class is cylinders only; boxes and spheres are always background.
        assert all(type(o).__name__ == "Cylinder" for o in targets)
        assert all(type(o).__name__ != "Cylinder" for o in scene.objects if not o.is_target)
        assert scene.water in ("air", "clear", "coastal", "turbid")
    waters = {random_scene(seed).water for seed in range(40)}
    assert "air" in waters and len(waters) == 4


def test_render_sample_and_split_roundtrip(tmp_path):
    from uwrange.training.samples import load_split, render_sample, save_split

    samples = [render_sample(seed, (48, 32)) for seed in (3, 4)]
    for s in samples:
        assert s.image.shape == (32, 48, 3) and s.image.dtype == np.uint8
        assert s.labels.shape == (32, 48) and set(np.unique(s.labels)) <= {0, 1}
    again = render_sample(3, (48, 32))
    assert np.array_equal(again.image, samples[0].image)
    assert np.array_equal(again.labels, samples[0].labels)
    path = save_split(samples, tmp_path / "s.npz")
    images, labels, seeds = load_split(path)
    assert images.shape == (2, 32, 48, 3) and labels.shape == (2, 32, 48)
    assert seeds.tolist() == [3, 4]
    assert np.array_equal(images[1], samples[1].image)


def test_split_errors(tmp_path):
    from uwrange.errors import DatasetError
    from uwrange.training.samples import load_split, save_split

    with pytest.raises(DatasetError, match="expected a rendered split"):
        load_split(tmp_path / "none.npz")
    np.savez(tmp_path / "bad.npz", other=np.zeros(3))
    with pytest.raises(DatasetError, match="expected images/labels/seeds"):
        load_split(tmp_path / "bad.npz")
    with pytest.raises(InputError, match="at least one sample"):
        save_split([], tmp_path / "e.npz")


# --------------------------------------------------------------------------- training


def test_iou_known_answers():
    from uwrange.training.evaluate import iou

    a = np.zeros((4, 4), bool)
    b = np.zeros((4, 4), bool)
    a[:2] = True  # 8 px
    b[1:3] = True  # 8 px, 4 shared -> 4 / 12
    assert iou(a, b) == pytest.approx(1 / 3)
    assert iou(a, a) == 1.0
    assert iou(np.zeros(3, bool), np.zeros(3, bool)) == 1.0
    assert iou(a, ~a) == 0.0


def _bright_squares(seed):
    """8 dark 32x32 images with a bright 14x14 square each (the target): an easy task."""
    rng = np.random.default_rng(seed)
    images = rng.integers(0, 60, (8, 32, 32, 3), dtype=np.uint8)
    labels = np.zeros((8, 32, 32), np.uint8)
    for i in range(8):
        y0, x0 = rng.integers(0, 16, 2)
        images[i, y0:y0 + 14, x0:x0 + 14] = 230
        labels[i, y0:y0 + 14, x0:x0 + 14] = 1
    return images, labels


def test_train_model_reduces_loss_and_keeps_best_epoch(tmp_path):
    """A few steps on an easy task (bright square = target): the training loss must fall."""
    from uwrange.training.train import evaluate, to_tensors, train_model

    images, labels = _bright_squares(0)
    x, y = to_tensors(images, labels, (32, 32))
    assert x.shape == (8, 3, 32, 32) and x.dtype == torch.float32
    # to_tensors uses the export card: RGB, (x - 127.5) / 127.5.
    assert float(x[0, 0, 0, 0]) == pytest.approx((float(images[0, 0, 0, 2]) - 127.5) / 127.5)
    cfg = DeepLabConfig(num_classes=2, width=0.35, aspp_channels=16, low_level_channels=8,
                        decoder_channels=16)
    model, history = train_model(x, y, x, y, config=cfg, epochs=4, batch=4, lr=1e-2, seed=0,
                                 max_minutes=5)
    losses = [e["loss"] for e in history["epochs"]]
    # Cross-entropy + Dice starts near 0.7 + 0.8; eight Adam steps on this task lower it
    # clearly (measured 1.45 -> 1.05); asserting only "lower" keeps the test robust.
    assert losses[-1] < losses[0]
    assert len(losses) == 4
    # The returned weights are those of the best validation epoch.
    assert evaluate(model, x, y) == pytest.approx(history["best_iou"], abs=1e-6)
    best = max(history["epochs"], key=lambda e: e["val_iou"])
    assert history["best_epoch"] == best["epoch"]
    # The time guard stops after the first epoch that crosses it.
    _, short = train_model(x, y, x, y, config=cfg, epochs=3, batch=8, lr=1e-2, seed=0, max_minutes=0,
                           checkpoint=tmp_path / "best.pt",
                           checkpoint_meta={"input_size": [32, 32], "classes": ["background", "target"]})
    assert len(short["epochs"]) == 1
    # The best-so-far checkpoint loads as a model (a run stopped early keeps its best epoch).
    saved = torch.load(tmp_path / "best.pt", weights_only=True)
    again = DeepLabV3Plus(DeepLabConfig.from_dict(saved["config"]))
    again.load_state_dict(saved["state_dict"])
    # ... and carries what the export needs (python -m uwrange.training.export).
    _, meta = load_checkpoint(tmp_path / "best.pt")
    assert meta["input_size"] == [32, 32] and meta["classes"] == ["background", "target"]


def test_augment_keeps_labels_on_their_pixels():
    """Flip and zoom move image and labels together; jitter stays in the normalised range."""
    from uwrange.training.train import augment

    n, h, w = 64, 24, 32
    y = torch.zeros(n, h, w, dtype=torch.long)
    y[:, 6:14, 4:12] = 1
    # Image channel 0 is +1 on the target and -1 elsewhere: after any flip / zoom the target
    # pixels must still be the bright ones (photometric jitter keeps their order).
    x = (y.float() * 2 - 1)[:, None].repeat(1, 3, 1, 1)
    xa, ya = augment(x, y, torch.Generator().manual_seed(0))
    assert xa.shape == x.shape and ya.shape == y.shape and ya.dtype == torch.long
    assert float(xa.min()) >= -1.0 and float(xa.max()) <= 1.0
    for i in range(n):
        bright = xa[i, 0] > xa[i, 0].mean()
        # Bilinear image vs nearest labels differ by at most a one-pixel rim at the edges.
        assert (bright != (ya[i] == 1)).float().mean() < 0.05
    assert torch.equal(x, (y.float() * 2 - 1)[:, None].repeat(1, 3, 1, 1))  # inputs untouched
    flipped = [i for i in range(n) if bool(ya[i, 10, 26]) and not bool(ya[i, 10, 5])]
    zoomed = [i for i in range(n) if int(ya[i].sum()) > 64 + 8]
    assert flipped and zoomed  # both happen with these probabilities over 64 samples
    again = augment(x, y, torch.Generator().manual_seed(0))
    assert torch.equal(again[0], xa) and torch.equal(again[1], ya)  # seeded


def test_air_fraction_sets_the_medium_mix():
    from uwrange.training.samples import random_scene

    assert {random_scene(seed, air_fraction=1.0).water for seed in range(10)} == {"air"}
    assert "air" not in {random_scene(seed, air_fraction=0.0).water for seed in range(10)}


def _noise_task(seed):
    """Four random 32x32 images with random labels and a tiny network's config."""
    from uwrange.training.train import to_tensors

    rng = np.random.default_rng(seed)
    x, y = to_tensors(rng.integers(0, 255, (4, 32, 32, 3), dtype=np.uint8),
                      (rng.random((4, 32, 32)) > 0.5).astype(np.uint8), (32, 32))
    cfg = DeepLabConfig(num_classes=2, width=0.35, aspp_channels=16, low_level_channels=8,
                        decoder_channels=16)
    return x, y, cfg


def test_fine_tuning_starts_from_the_given_weights():
    from uwrange.training.train import main, train_model

    x, y, cfg = _noise_task(1)
    torch.manual_seed(5)
    start = {k: v.clone() for k, v in DeepLabV3Plus(cfg).state_dict().items()}
    # A vanishing learning rate: the weights stay the initial ones (batch-norm running
    # statistics still update in train mode, so only parameters are compared).
    model, _ = train_model(x, y, x, y, config=cfg, epochs=1, batch=4, lr=1e-12, seed=0,
                           max_minutes=5, init_state=start)
    for name, value in model.named_parameters():
        assert torch.allclose(value, start[name], atol=1e-6), name
    with pytest.raises(InputError, match="air-fraction"):
        main(["--out", "unused.onnx", "--air-fraction", "1.5"])


def test_freeze_bn_keeps_the_running_statistics():
    """An ONNX export's batch norms are folded (identity statistics): fine-tuning it must not
    replace them with batch statistics; without freeze_bn they move."""
    from uwrange.training.train import train_model

    x, y, cfg = _noise_task(2)
    torch.manual_seed(6)
    start = {k: v.clone() for k, v in DeepLabV3Plus(cfg).state_dict().items()}
    stats = [k for k in start if k.endswith(("running_mean", "running_var"))]
    frozen, _ = train_model(x, y, x, y, config=cfg, epochs=1, batch=4, lr=1e-3, seed=0,
                            max_minutes=5, init_state=start, freeze_bn=True)
    moving, _ = train_model(x, y, x, y, config=cfg, epochs=1, batch=4, lr=1e-3, seed=0,
                            max_minutes=5, init_state=start)
    assert stats and all(torch.equal(frozen.state_dict()[k], start[k]) for k in stats)
    assert not all(torch.equal(moving.state_dict()[k], start[k]) for k in stats)


def test_render_sample_redraws_unanswerable_scenes():
    """Targets the model cannot see (under 0.2 % of the image) or that fill it are re-drawn."""
    from uwrange.training.samples import render_sample

    for seed in range(6):
        fraction = render_sample(seed, (64, 48)).labels.mean()
        assert 0.002 <= fraction <= 0.6


def test_lab_scene_is_seeded_and_structured():
    """Lab scenes: one cylinder target before a floor, a wall in air, boxes never targets."""
    from uwrange.training.samples import lab_scene, random_scene

    assert lab_scene(5).describe() == lab_scene(5).describe()
    assert lab_scene(5).describe() != lab_scene(6).describe()
    assert lab_scene(5).describe() != random_scene(5).describe()  # its own random stream
    for seed in range(20):
        scene = lab_scene(seed, air_fraction=1.0)
        targets = [o for o in scene.objects if o.is_target]
        assert len(targets) == 1 and type(targets[0]).__name__ == "Cylinder"
        assert scene.water == "air" and scene.meta["background"] == "lab"
        names = [o.name for o in scene.objects]
        assert "floor" in names and "wall" in names  # the lab wall is always there in air
        assert all(type(o).__name__ in ("Box", "Sphere", "Plane") for o in scene.objects if not o.is_target)
    assert "air" not in {lab_scene(seed, air_fraction=0.0).water for seed in range(10)}
    # Half of the lab scenes are in air by default.
    assert 5 <= sum(lab_scene(seed).water == "air" for seed in range(40)) <= 35


def test_render_sample_families_and_errors():
    from uwrange.training.samples import render_sample
    from uwrange.training.train import main

    lab = render_sample(3, (64, 48), family="lab")
    assert lab.image.shape == (48, 64, 3) and 0.002 <= lab.labels.mean() <= 0.6
    assert not np.array_equal(lab.image, render_sample(3, (64, 48)).image)
    with pytest.raises(InputError, match="scene family"):
        render_sample(3, (64, 48), family="nope")
    with pytest.raises(InputError, match="lab-images"):
        main(["--out", "unused.onnx", "--lab-images", "-1"])


# --------------------------------------------------------------------------- scene evaluation


def _identity_segmenter(tmp_path):
    """A 2-class model whose logits are the R and G channels: red pixels = class 0."""
    import onnx
    from onnx import TensorProto, helper

    from uwrange.segment.card import ModelCard

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3, 30, 40])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 2, 30, 40])
    inits = [helper.make_tensor(n, TensorProto.INT64, [1], [v]) for n, v in (("s", 0), ("e", 2), ("a", 1))]
    graph = helper.make_graph([helper.make_node("Slice", ["x", "s", "e", "a"], ["y"])], "g", [x], [y],
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    onnx.save(model, str(tmp_path / "m.onnx"))
    card = ModelCard(input_name="x", input_size=(40, 30), layout="NCHW", color_order="rgb",
                     mean=(0, 0, 0), std=(1, 1, 1), output_kind="logits", classes=("red", "target"))
    return Segmenter(tmp_path / "m.onnx", card)


def test_score_scenes_known_iou(tmp_path):
    import cv2

    from uwrange.errors import DatasetError
    from uwrange.training.evaluate import score_scenes

    seg = _identity_segmenter(tmp_path)
    scene = tmp_path / "scenes" / "a"
    scene.mkdir(parents=True)
    image = np.zeros((30, 40, 3), np.uint8)
    image[:, :20] = (0, 0, 200)  # red (class 0) on the left
    image[:, 20:] = (0, 200, 0)  # green (class 1 = target) on the right
    truth = np.zeros((30, 40), np.uint8)
    truth[:, 10:] = 255  # 30 columns, 20 of them predicted
    cv2.imwrite(str(scene / "left.png"), image)
    cv2.imwrite(str(scene / "target_mask.png"), truth)
    (score,) = score_scenes(tmp_path / "scenes", seg)
    # Prediction = columns 20-39 (exact at model size), truth = columns 10-39: IoU 20 / 30.
    assert score.name == "a"
    assert score.iou == pytest.approx(2 / 3)
    assert score.truth_fraction == pytest.approx(0.75) and score.predicted_fraction == pytest.approx(0.5)
    with pytest.raises(DatasetError, match="expected scene folders"):
        score_scenes(tmp_path / "nothing", seg)
    (tmp_path / "scenes" / "b").mkdir()
    (tmp_path / "scenes" / "b" / "target_mask.png").write_bytes(b"x")
    with pytest.raises(DatasetError, match="expected a readable image"):
        score_scenes(tmp_path / "scenes", seg)


def test_extra_validation_splits_are_recorded_and_choose_the_epoch_together():
    """Named further splits (``lab``, ``composite``) get their own IoU per epoch, and the
    best epoch is the one with the best IoU over every split together (``all_val_iou``)."""
    from uwrange.training.evaluate import iou
    from uwrange.training.train import predict, to_tensors, train_model

    images, labels = _bright_squares(1)
    x, y = to_tensors(images, labels, (32, 32))
    cfg = DeepLabConfig(num_classes=2, width=0.35, aspp_channels=16, low_level_channels=8,
                        decoder_channels=16)
    extra = {"lab": (x[:4], y[:4]), "composite": (x[4:], y[4:])}
    model, history = train_model(x, y, x[:2], y[:2], config=cfg, epochs=3, batch=4, lr=1e-2,
                                 seed=0, max_minutes=5, extra_val=extra)
    for e in history["epochs"]:
        assert {"val_iou", "lab_val_iou", "composite_val_iou", "all_val_iou"} <= set(e)
    best = max(history["epochs"], key=lambda e: e["all_val_iou"])
    assert history["best_epoch"] == best["epoch"]
    # The returned model is that epoch's: its IoU over the three splits together.
    xs = torch.cat([x[:2], x[:4], x[4:]])
    ys = torch.cat([y[:2], y[:4], y[4:]]).numpy() == 1
    assert iou(predict(model, xs), ys) == pytest.approx(history["best_iou"], abs=1e-6)
