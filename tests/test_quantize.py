"""Static int8 quantization of the segmenter (training/quantize.py) on the bundled model."""

import pytest

pytest.importorskip("onnxruntime.quantization")

from uwrange.errors import InputError  # noqa: E402
from uwrange.io.images import read_image  # noqa: E402
from uwrange.models import DEFAULT_MODEL_PATH  # noqa: E402
from uwrange.segment.card import card_path_for, load_model_card  # noqa: E402
from uwrange.segment.onnx import Segmenter  # noqa: E402
from uwrange.training.evaluate import iou  # noqa: E402
from uwrange.training.quantize import quantize_model  # noqa: E402
from uwrange.training.samples import VALIDATION_SEED_OFFSET  # noqa: E402

from conftest import CALIB_DATA, require  # noqa: E402


def test_int8_model_keeps_the_float_models_mask_and_records_itself(tmp_path):
    """Four calibration images are enough for a working model (the shipped recipe uses 64):
    on water_0.80 the int8 mask agrees with the float one (measured IoU 0.99 between them)."""
    scene = require(CALIB_DATA / "scenes" / "water_0.80")
    out = quantize_model(DEFAULT_MODEL_PATH, tmp_path / "q.onnx",
                         calibration=(("random", VALIDATION_SEED_OFFSET, 4),))
    card = load_model_card(card_path_for(out))
    assert card.model_file == "q.onnx"
    assert card.info["quantization"]["calibration_images"] == [
        {"family": "random", "seeds": [VALIDATION_SEED_OFFSET, VALIDATION_SEED_OFFSET + 3]}]
    assert card.info["file_size_bytes"] == out.stat().st_size < DEFAULT_MODEL_PATH.stat().st_size
    image = read_image(scene / "left.jpg")
    a = Segmenter(DEFAULT_MODEL_PATH).target_mask(image, "target").mask
    b = Segmenter(out).target_mask(image, "target").mask
    assert iou(a, b) > 0.95
    assert sorted(p.name for p in tmp_path.iterdir()) == ["q.onnx", "q.yaml"]  # no temp left


def test_quantizing_onto_the_float_model_is_refused(tmp_path):
    with pytest.raises(InputError, match="other than the float model"):
        quantize_model(DEFAULT_MODEL_PATH, DEFAULT_MODEL_PATH)
