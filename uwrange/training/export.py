"""Export a trained DeepLabv3+ to ONNX with its model card, and measure its speed.

The exported graph takes ``(1, 3, h, w)`` float32 RGB normalised with
:data:`MEAN_RGB` / :data:`STD_RGB` (``x' = (x - 127.5) / 127.5``) and returns
``(1, C, h, w)`` logits. The card is written next to the model (same name, ``.yaml``) and is
what :class:`uwrange.segment.onnx.Segmenter` reads.

Command line (re-export a checkpoint written by :mod:`uwrange.training.train`)::

    python -m uwrange.training.export CHECKPOINT.pt --out uwrange/models/uwrange-pipe-deeplabv3p.onnx
"""

from __future__ import annotations

import argparse
import platform
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
import torch

from uwrange.errors import InputError, ModelError
from uwrange.io import guard
from uwrange.segment.card import ModelCard, card_path_for, write_model_card
from uwrange.segment.speed import measure_speed
from uwrange.training.deeplab import DeepLabConfig, DeepLabV3Plus

__all__ = [
    "MEAN_RGB",
    "STD_RGB",
    "INPUT_NAME",
    "OUTPUT_NAME",
    "ONNX_OPSET",
    "make_card",
    "export_onnx",
    "measure_speed",
    "export_model",
    "load_checkpoint",
]

MEAN_RGB = (127.5, 127.5, 127.5)
STD_RGB = (127.5, 127.5, 127.5)
INPUT_NAME = "image"
OUTPUT_NAME = "logits"
ONNX_OPSET = 17


def make_card(
    input_size_wh: tuple[int, int],
    classes: Sequence[str],
    *,
    model_file: str | None = None,
    info: Mapping[str, Any] | None = None,
    min_blob_margin: float = 0.0,
) -> ModelCard:
    """The model card of a uwrange DeepLabv3+ export.

    Parameters
    ----------
    input_size_wh : tuple of int
        Model input ``(width, height)`` in pixels.
    classes : sequence of str
        Class names, index = label value.
    model_file : str, optional
        Model file name relative to the card.
    info : mapping, optional
        Free fields (training data, validation IoU, speed, size, ...).
    min_blob_margin : float, optional
        ``output.min_blob_margin`` of the card (:class:`~uwrange.segment.card.ModelCard`).

    Returns
    -------
    ModelCard
    """
    return ModelCard(
        input_name=INPUT_NAME,
        input_size=(int(input_size_wh[0]), int(input_size_wh[1])),
        layout="NCHW",
        color_order="rgb",
        mean=MEAN_RGB,
        std=STD_RGB,
        output_kind="logits",
        output_name=OUTPUT_NAME,
        classes=tuple(classes),
        model_file=model_file,
        min_blob_margin=float(min_blob_margin),
        info=dict(info or {}),
        source="<export>",
    )


def export_onnx(model: DeepLabV3Plus, path: str | Path, *, input_size_wh: tuple[int, int],
                opset: int = ONNX_OPSET) -> Path:
    """Export ``model`` (eval mode) to ONNX with a static ``(1, 3, h, w)`` input.

    Written to a temporary file and renamed, so a failed export leaves nothing behind.

    Parameters
    ----------
    model : DeepLabV3Plus
        The network.
    path : str or Path
        Destination ``.onnx`` file.
    input_size_wh : tuple of int
        Input ``(width, height)``; multiples of 16 (the output stride).
    opset : int, optional
        ONNX opset, at least 17.

    Returns
    -------
    Path

    Raises
    ------
    InputError
        Opset below 17 or a size that is not a multiple of 16.
    """
    w, h = input_size_wh
    if opset < 17:
        raise InputError(f"expected ONNX opset >= 17, got {opset}")
    if w % 16 or h % 16 or w <= 0 or h <= 0:
        raise InputError(f"expected input size (width, height) in multiples of 16, got {input_size_wh}")
    path = Path(path)
    guard.claim_file(path)
    tmp = path.with_name(path.name + ".tmp")
    was_training = model.training
    model.eval()
    try:
        # The TorchScript exporter (dynamo=False) needs no onnxscript; torch flags it as legacy.
        with torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", (DeprecationWarning, FutureWarning, UserWarning))
            torch.onnx.export(
                model, torch.zeros(1, 3, h, w), str(tmp), input_names=[INPUT_NAME],
                output_names=[OUTPUT_NAME], opset_version=opset, dynamo=False,
            )
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
        model.train(was_training)
    return path


def export_model(model: DeepLabV3Plus, out_path: str | Path, *, input_size_wh: tuple[int, int],
                 classes: Sequence[str], info: Mapping[str, Any] | None = None,
                 speed_image_size_wh: tuple[int, int] = (1280, 960),
                 min_blob_margin: float = 0.0) -> ModelCard:
    """Export to ONNX, check it against torch, measure its speed and write its card.

    Parameters
    ----------
    model : DeepLabV3Plus
        The trained network.
    out_path : str or Path
        Destination ``.onnx``; the card goes to the same path with ``.yaml``.
    input_size_wh : tuple of int
        Model input ``(width, height)``.
    classes : sequence of str
        Class names.
    info : mapping, optional
        Extra card fields (training data, validation IoU, ...).
    speed_image_size_wh : tuple of int, optional
        Image size for the speed measurement written into the card.
    min_blob_margin : float, optional
        The card's ``output.min_blob_margin`` (0 = keep every blob).

    Returns
    -------
    ModelCard
        The written card.

    Raises
    ------
    ModelError
        The ONNX model's output differs from the torch model's by more than 1e-3.
    """
    out_path = Path(out_path)
    out_path.parent.mkdir(parents=True, exist_ok=True)
    export_onnx(model, out_path, input_size_wh=input_size_wh)
    w, h = input_size_wh
    x = torch.randn(1, 3, h, w, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        ref = model.eval()(x).numpy()
    sess = ort.InferenceSession(str(out_path), providers=["CPUExecutionProvider"])
    got = sess.run([OUTPUT_NAME], {INPUT_NAME: x.numpy()})[0]
    # float32 kernels differ between torch and onnxruntime in summation order: ~1e-5 typical.
    err = float(np.abs(got - ref).max())
    if err > 1e-3:
        raise ModelError(f"expected the ONNX export to match torch within 1e-3, got {err:.2e}")
    card = make_card(input_size_wh, classes, model_file=out_path.name, min_blob_margin=min_blob_margin)
    speed = measure_speed(out_path, card, image_size_wh=speed_image_size_wh)
    full = dict(info or {})
    full.update({
        "architecture": {
            "name": f"DeepLabv3+ (Chen et al. 2018), "
                    f"{'EfficientNet-Lite0' if model.config.backbone == 'efficientnet-lite0' else 'MobileNetV2'} "
                    "backbone, output stride 16, depthwise-separable ASPP and decoder",
            **model.config.to_dict(),
        },
        "onnx_opset": ONNX_OPSET,
        "onnx_max_abs_diff_vs_torch": float(f"{err:.3g}"),
        "file_size_bytes": out_path.stat().st_size,
        "speed_ms": {
            "image_size": list(speed_image_size_wh),
            "threads": 2,
            "onnxruntime": ort.__version__,
            "cpu": platform.processor() or platform.machine(),
            **speed,
            "note": "median of 20 runs of Segmenter.target_mask incl. pre- and post-processing",
        },
    })
    card = make_card(input_size_wh, classes, model_file=out_path.name, info=full,
                     min_blob_margin=min_blob_margin)
    write_model_card(card, card_path_for(out_path))
    return card


def load_checkpoint(path: str | Path) -> tuple[DeepLabV3Plus, dict[str, Any]]:
    """Load a checkpoint written by :mod:`uwrange.training.train`.

    Returns
    -------
    model : DeepLabV3Plus
        In eval mode.
    meta : dict
        Everything else the checkpoint stores (input size, classes, card info).

    Raises
    ------
    ModelError
        The file is missing or not a uwrange checkpoint.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(f"checkpoint not found: expected a .pt file at {path}")
    try:
        data = torch.load(path, map_location="cpu", weights_only=True)
        model = DeepLabV3Plus(DeepLabConfig.from_dict(data["config"]))
        model.load_state_dict(data["state_dict"])
    except (KeyError, TypeError, RuntimeError, OSError, EOFError) as exc:
        raise ModelError(f"checkpoint {path}: expected a uwrange training checkpoint, got {exc}".splitlines()[0]) from exc
    return model.eval(), {k: v for k, v in data.items() if k not in ("config", "state_dict")}


def main(argv: Sequence[str] | None = None) -> None:
    """Re-export a training checkpoint to ONNX + card."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("checkpoint")
    parser.add_argument("--out", required=True, help="destination .onnx (card written next to it)")
    parser.add_argument("--min-blob-margin", type=float, default=0.0,
                        help="card output.min_blob_margin: drop blobs whose mean logit margin is below it")
    args = parser.parse_args(argv)
    if not 0.0 <= args.min_blob_margin < float("inf"):
        raise InputError(f"expected --min-blob-margin >= 0, got {args.min_blob_margin}")
    model, meta = load_checkpoint(args.checkpoint)
    card = export_model(model, args.out, input_size_wh=tuple(meta["input_size"]),
                        classes=meta["classes"], info=meta.get("card_info"),
                        min_blob_margin=args.min_blob_margin)
    print(f"wrote {args.out} and {card_path_for(args.out)}; speed {card.info['speed_ms']}")


if __name__ == "__main__":
    main()
