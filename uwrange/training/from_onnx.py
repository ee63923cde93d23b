"""Load an exported uwrange DeepLabv3+ (ONNX) back into the training network.

The bundled model ships as ONNX only; fine-tuning it (``uwrange train``) needs its weights in
:class:`~uwrange.training.deeplab.DeepLabV3Plus`. The TorchScript exporter folds every
batch norm into the convolution before it (eval mode), so the graph holds, per convolution,
``W' = W * gamma / sqrt(var + eps)`` and ``b' = beta - mean * gamma / sqrt(var + eps)``
(per output channel) and no batch-norm parameters. Loading inverts nothing (the split into
``W`` and ``gamma`` is lost); instead each convolution gets ``W'`` and its batch norm the
identity with bias ``b'``: ``gamma = 1``, ``beta = b'``, ``mean = 0``, ``var = 1 - eps``,
so that ``BN(W' x) = W' x + b'`` exactly in eval mode.

Every ONNX ``Conv`` node is matched to its module by the node's scope name (the exporter
names nodes after the module path, e.g. ``/backbone/stages.0/stages.0.0/block/block.1/Conv``
is ``backbone.stages.0.0.block.1``); the batch norm is the module registered right after the
convolution. A graph that does not name every convolution of the network, or whose shapes
differ, is refused.

Fine-tune such a model with its batch norms frozen (:func:`freeze_batch_norm`): their running
statistics are the identity above, not statistics of the data, and re-estimating them on a few
user images in batches of 4 would move the network more than the images teach it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from uwrange.errors import ModelError
from uwrange.segment.card import ModelCard, card_path_for, load_model_card
from uwrange.training.deeplab import DeepLabConfig, DeepLabV3Plus

__all__ = ["load_onnx_deeplab", "conv_scope_to_module", "freeze_batch_norm"]


def conv_scope_to_module(node_name: str) -> str:
    """``/backbone/stem/stem.0/Conv`` -> ``backbone.stem.0`` (the exporter's scope naming).

    Each scope component repeats its parent's name as a prefix (``stages.0`` then
    ``stages.0.0``): only the new part is appended.
    """
    comps = node_name.strip("/").split("/")[:-1]
    parts: list[str] = []
    prev = None
    for comp in comps:
        if prev is not None and comp.startswith(prev + "."):
            parts.extend(comp[len(prev) + 1:].split("."))
        else:
            parts.extend(comp.split("."))
        prev = comp
    return ".".join(parts)


def load_onnx_deeplab(model_path: str | Path, card: ModelCard | str | Path | None = None
                      ) -> tuple[DeepLabV3Plus, ModelCard]:
    """The network of an exported uwrange DeepLabv3+, with the ONNX file's weights.

    Parameters
    ----------
    model_path : str or Path
        The ``.onnx`` written by :func:`uwrange.training.export.export_model`.
    card : ModelCard, str or Path, optional
        Its card (default beside the model); its ``architecture`` entry gives the
        :class:`DeepLabConfig`.

    Returns
    -------
    model : DeepLabV3Plus
        Eval mode; its logits equal the ONNX model's (float32 rounding, ~1e-5).
    card : ModelCard

    Raises
    ------
    ModelError
        The file is not readable ONNX, the card has no ``architecture``, or the graph's
        convolutions do not match the network's (names or shapes).
    """
    import onnx
    from onnx import numpy_helper

    model_path = Path(model_path)
    card = card if isinstance(card, ModelCard) else load_model_card(card_path_for(model_path, card))
    arch = card.info.get("architecture")
    if not isinstance(arch, dict):
        raise ModelError(f"model card {card.source}: expected an 'architecture' entry (a uwrange "
                         "DeepLabv3+ export) to rebuild the network, got none; only models "
                         "exported by uwrange can be fine-tuned")
    try:
        config = DeepLabConfig.from_dict({k: v for k, v in arch.items() if k != "name"})
    except (TypeError, ValueError) as exc:
        raise ModelError(f"model card {card.source}: expected a DeepLabConfig in 'architecture', "
                         f"got {exc}") from exc
    from google.protobuf.message import DecodeError

    if not model_path.is_file():
        raise ModelError(f"model file not found: expected an ONNX file at {model_path}")
    try:
        graph = onnx.load(str(model_path)).graph
    except (OSError, ValueError, DecodeError) as exc:
        raise ModelError(f"model file {model_path}: expected a readable ONNX model, got a corrupt "
                         f"file ({type(exc).__name__})") from exc
    # Copies: numpy_helper returns read-only views of the protobuf's bytes.
    inits = {i.name: np.array(numpy_helper.to_array(i)) for i in graph.initializer}
    net = DeepLabV3Plus(config)
    modules = dict(net.named_modules())
    order = list(modules)
    convs = {name for name, m in modules.items() if isinstance(m, nn.Conv2d)}
    loaded: set[str] = set()
    with torch.no_grad():
        for node in graph.node:
            if node.op_type != "Conv":
                continue
            name = conv_scope_to_module(node.name)
            conv = modules.get(name)
            if not isinstance(conv, nn.Conv2d):
                raise ModelError(f"model file {model_path}: expected its Conv nodes to name the "
                                 f"network's convolutions, got {node.name!r} ({name!r})")
            weight = inits[node.input[1]]
            bias = inits[node.input[2]] if len(node.input) > 2 else None
            if tuple(weight.shape) != tuple(conv.weight.shape):
                raise ModelError(f"model file {model_path}: expected {name} weights of shape "
                                 f"{tuple(conv.weight.shape)}, got {weight.shape}")
            conv.weight.copy_(torch.from_numpy(weight))
            nxt = modules[order[order.index(name) + 1]] if order.index(name) + 1 < len(order) else None
            if conv.bias is not None:
                conv.bias.copy_(torch.from_numpy(bias))
            elif isinstance(nxt, nn.BatchNorm2d):
                # BN(W'x) = (W'x - 0) / sqrt(1 - eps + eps) * 1 + b' = W'x + b'.
                nxt.weight.fill_(1.0)
                nxt.bias.copy_(torch.from_numpy(np.zeros(conv.out_channels, np.float32)
                                                if bias is None else bias))
                nxt.running_mean.zero_()
                nxt.running_var.fill_(1.0 - nxt.eps)
            elif bias is not None and np.any(bias != 0):
                raise ModelError(f"model file {model_path}: {name} has a bias in the graph but "
                                 "neither a bias nor a batch norm in the network")
            loaded.add(name)
    missing = sorted(convs - loaded)
    if missing:
        raise ModelError(f"model file {model_path}: expected weights for every convolution of "
                         f"the network, got none for {len(missing)} ({missing[0]}, ...)")
    return net.eval(), card


def freeze_batch_norm(model: nn.Module) -> nn.Module:
    """Put every batch norm of ``model`` in eval mode (running statistics kept, not updated).

    Call after ``model.train()``; the affine parameters stay trainable.
    """
    for m in model.modules():
        if isinstance(m, nn.BatchNorm2d):
            m.eval()
    return model
