"""Static int8 quantization (QDQ) of a segmenter, calibrated on held-out training-like images.

::

    python -m uwrange.training.quantize build/pre1/uwrange-pipe-deeplabv3p.onnx \\
        --out build/pre1-int8/uwrange-pipe-deeplabv3p.onnx

onnxruntime's ``quantize_static`` inserts QuantizeLinear/DequantizeLinear pairs (the QDQ
format: int8 weights per output channel, uint8 activations) whose activation ranges come
from running the float model on calibration images (:data:`CALIBRATION_SEEDS`: rendered
random and lab scenes from the *validation* seeds, so the test split of
:mod:`uwrange.training.heldout` stays unseen). The card is copied with its
``model`` file name changed and a ``quantization`` record, and its speed re-measured; whether
the int8 model keeps the IoU is for :mod:`uwrange.training.heldout` to say (the shipped
model is replaced only when it does: ``docs/model-card.md``).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uwrange.errors import InputError
from uwrange.io import guard
from uwrange.segment.card import card_path_for, load_model_card, write_model_card
from uwrange.segment.onnx import image_to_tensor
from uwrange.training.samples import LAB_VALIDATION_SEED_OFFSET, VALIDATION_SEED_OFFSET, render_sample

__all__ = ["CALIBRATION_SEEDS", "quantize_model", "main"]

#: (family, first seed, count) of the calibration images: from the validation splits.
CALIBRATION_SEEDS = (("random", VALIDATION_SEED_OFFSET, 48), ("lab", LAB_VALIDATION_SEED_OFFSET, 16))


def quantize_model(model_path: str | Path, out_path: str | Path, *,
                   calibration: Sequence[tuple[str, int, int]] = CALIBRATION_SEEDS) -> Path:
    """Write the int8 QDQ model of ``model_path`` (and its card) to ``out_path``.

    ``calibration`` lists ``(family, first seed, count)`` of the rendered calibration images.

    Raises
    ------
    InputError
        ``out_path`` is the input itself (the float model would be lost).
    """
    from onnxruntime.quantization import (
        CalibrationDataReader,
        QuantFormat,
        QuantType,
        quantize_static,
    )

    from uwrange.segment.speed import measure_speed

    model_path, out_path = Path(model_path), Path(out_path)
    if out_path.resolve() == model_path.resolve():
        raise InputError(f"expected --out other than the float model {model_path}, got the same "
                         "path")
    card = load_model_card(card_path_for(model_path))
    tensors = [image_to_tensor(render_sample(first + i, tuple(card.input_size), None,
                                             family).image, card)
               for family, first, n in calibration for i in range(n)]

    class _Reader(CalibrationDataReader):
        def __init__(self) -> None:
            self._it = iter(tensors)

        def get_next(self):
            x = next(self._it, None)
            return None if x is None else {card.input_name: x.astype(np.float32)}

    guard.claim_file(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    tmp = out_path.with_name(f".{out_path.name}.tmp.onnx")
    try:
        quantize_static(str(model_path), str(tmp), _Reader(), quant_format=QuantFormat.QDQ,
                        per_channel=True, weight_type=QuantType.QInt8,
                        activation_type=QuantType.QUInt8)
        tmp.replace(out_path)
    finally:
        tmp.unlink(missing_ok=True)
    info = dict(card.info)
    info["quantization"] = {
        "method": "onnxruntime.quantization.quantize_static, QDQ, per-channel int8 weights, "
                  "uint8 activations (MinMax)",
        "calibration_images": [{"family": f, "seeds": [s, s + n - 1]} for f, s, n in calibration],
        "float_model": model_path.name,
    }
    info["file_size_bytes"] = out_path.stat().st_size
    new = dataclasses.replace(card, model_file=out_path.name, info=info)
    info["speed_ms"] = {**info.get("speed_ms", {}), **measure_speed(out_path, new)}
    write_model_card(dataclasses.replace(new, info=info), card_path_for(out_path))
    return out_path


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry (see the module docstring)."""
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("model", type=Path)
    p.add_argument("--out", required=True, type=Path)
    args = p.parse_args(argv)
    out = quantize_model(args.model, args.out)
    card = load_model_card(card_path_for(out))
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB); speed {card.info['speed_ms']}")


if __name__ == "__main__":
    main()
