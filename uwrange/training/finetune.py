"""Fine-tune a uwrange segmenter on a user's labelled images (what ``uwrange train`` runs).

1. The start: the bundled model (its ONNX weights loaded back into the training network,
   :mod:`uwrange.training.from_onnx`), another uwrange ONNX export, or a training checkpoint.
2. A seeded held-out split (:func:`split_indices`), stratified so that images with and without
   the target are both represented in the validation part when there are any.
3. Images and masks at the model's input size, through the segmenter's own pre-processing
   (:func:`uwrange.segment.onnx.image_to_tensor`); masks by area averaging, > 0.5.
4. Validation IoU of the starting weights, then ``epochs`` of AdamW (cosine learning rate,
   the augmentation of :func:`uwrange.training.train.augment`, cross-entropy + soft Dice)
   with the batch norms frozen (:func:`~uwrange.training.from_onnx.freeze_batch_norm`: a few
   images in batches of 4 give no usable batch statistics); the epoch with the best
   validation IoU is kept.
5. Export to ONNX with a card that states the validation IoU before and after, the split,
   the data and the starting model (:func:`uwrange.training.export.export_model`).

Dataset-level IoU at the model's input size (the convention of the bundled model's card).
"""

from __future__ import annotations

import hashlib
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from uwrange.errors import DatasetError, InputError, ModelError
from uwrange.segment.card import ModelCard
from uwrange.segment.onnx import image_to_tensor
from uwrange.training.deeplab import DeepLabV3Plus
from uwrange.training.evaluate import iou
from uwrange.training.from_onnx import freeze_batch_norm, load_onnx_deeplab
from uwrange.training.labelled import LabelledSet
from uwrange.training.train import _loss, augment, predict

__all__ = ["FineTuneResult", "split_indices", "load_start", "to_model_tensors", "fine_tune",
           "sha256_of"]


def sha256_of(path: str | Path) -> str:
    """SHA-256 of a file, hex."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def split_indices(positive: Sequence[bool], val_fraction: float, seed: int
                  ) -> tuple[list[int], list[int]]:
    """Seeded train / validation split, stratified by whether an image has the target.

    Of the ``n_p`` images with target pixels ``max(1, floor(f n_p + 1/2))`` go to validation,
    and of the ``n_n`` without ``floor(f n_n + 1/2)``; both parts keep at least one image. The same inputs
    and seed give the same split on every machine (``numpy.random.default_rng``).

    Returns
    -------
    train, val : list of int
        Sorted indices.

    Raises
    ------
    InputError
        ``val_fraction`` outside (0, 1), or fewer than 2 images.
    """
    if not 0.0 < val_fraction < 1.0:
        raise InputError(f"expected --val-fraction in (0, 1), got {val_fraction}")
    n = len(positive)
    if n < 2:
        raise InputError(f"expected at least 2 images to split, got {n}")
    rng = np.random.default_rng(seed)
    val: list[int] = []
    for want in (True, False):
        idx = [i for i, p in enumerate(positive) if bool(p) == want]
        if not idx:
            continue
        k = math.floor(val_fraction * len(idx) + 0.5)  # half up (round() would go to even)
        if want:
            k = max(1, k)
        k = min(k, len(idx) - (1 if want else 0))
        val += [int(i) for i in rng.permutation(idx)[:k]]
    if len(val) >= n:  # only positives and one image each: keep one for training
        val = val[:n - 1]
    train = sorted(set(range(n)) - set(val))
    return train, sorted(val)


def load_start(init: str | Path, *, bundled_path: Path, card: str | Path | None = None
               ) -> tuple[DeepLabV3Plus, ModelCard, dict[str, Any]]:
    """The starting network: ``"bundled"``, a uwrange ``.onnx`` export, or a ``.pt`` checkpoint.

    Returns
    -------
    model : DeepLabV3Plus
    card : ModelCard
        For a checkpoint, the export card built from its input size and classes.
    record : dict
        What the card's ``fine_tuned_from`` states (path, SHA-256, its validation IoU).

    Raises
    ------
    ModelError
        The file is missing, not a uwrange export / checkpoint.
    """
    from uwrange.training.export import load_checkpoint, make_card

    path = bundled_path if str(init) == "bundled" else Path(init)
    if not path.is_file():
        raise ModelError(f"expected --init 'bundled', a uwrange .onnx export or a .pt checkpoint, "
                         f"got {path}, which does not exist")
    if path.suffix.lower() == ".pt":
        model, meta = load_checkpoint(path)
        if "input_size" not in meta or "classes" not in meta:
            raise ModelError(f"checkpoint {path}: expected 'input_size' and 'classes' entries, got "
                             f"{sorted(meta)}")
        start_card = make_card(tuple(meta["input_size"]), meta["classes"],
                               info=meta.get("card_info") or {})
    else:
        model, start_card = load_onnx_deeplab(path, card)
    record = {"model": "bundled " + path.name if str(init) == "bundled" else str(path),
              "sha256": sha256_of(path)}
    if "validation_iou" in start_card.info:
        record["validation_iou"] = start_card.info["validation_iou"]
    return model, start_card, record


def to_model_tensors(data: LabelledSet, card: ModelCard, target_label: int = 1
                     ) -> tuple[torch.Tensor, torch.Tensor]:
    """Images and masks at the card's input size: ``(N, 3, h, w)`` float, ``(N, h, w)`` int64.

    Masks are area-averaged to the input size and thresholded at 0.5 (the share of target
    pixels in each model pixel); ``target_label`` is the label value of the target.
    """
    w, h = card.input_size
    x = np.concatenate([image_to_tensor(im, card) for im in data.images])
    ys = []
    for m in data.masks:
        small = cv2.resize(m.astype(np.float32), (w, h), interpolation=cv2.INTER_AREA)
        ys.append(np.where(small > 0.5, target_label, 0).astype(np.int64))
    return torch.from_numpy(x), torch.from_numpy(np.stack(ys))


@dataclass
class FineTuneResult:
    """What a fine-tune did: the best network and the record the card states."""

    model: DeepLabV3Plus
    val_iou_before: float
    val_iou_after: float
    best_epoch: int
    history: list[dict] = field(default_factory=list)
    train_names: tuple[str, ...] = ()
    val_names: tuple[str, ...] = ()
    seconds_per_epoch: float = float("nan")
    minutes: float = 0.0


def fine_tune(model: DeepLabV3Plus, card: ModelCard, data: LabelledSet, *, epochs: int = 20,
              val_fraction: float = 0.2, seed: int = 0, batch: int = 4, lr: float = 3e-4,
              max_minutes: float = 20.0, target_class: str = "target",
              on_epoch: Callable[[dict], None] | None = None) -> FineTuneResult:
    """Fine-tune ``model`` on ``data`` with a held-out split (see the module docstring).

    Parameters
    ----------
    model : DeepLabV3Plus
        The starting network (trained in place; the best epoch's weights are returned).
    card : ModelCard
        Its card (input size, normalisation, classes).
    data : LabelledSet
    epochs, batch : int
    val_fraction : float
        Share of the images held out (stratified, seeded).
    seed : int
        Seeds the split, the shuffling and the augmentation.
    lr : float
        Peak learning rate (cosine decay to 0 over all steps, after a 10 % warm-up).
    max_minutes : float
        Stop after the epoch that crosses this wall time.
    target_class : str
        The card's class that the masks mark.
    on_epoch : callable, optional
        Called with each epoch's record (progress).

    Returns
    -------
    FineTuneResult

    Raises
    ------
    InputError
        Bad ``epochs``, ``batch``, ``lr``, ``val_fraction`` or a class not in the card.
    DatasetError
        The validation split has no target pixels at the model's size (targets too small).
    """
    if epochs < 1 or batch < 1 or not (lr > 0 and math.isfinite(lr)) or max_minutes <= 0:
        raise InputError(f"expected epochs >= 1, batch >= 1, lr > 0 and max_minutes > 0, got "
                         f"{epochs}, {batch}, {lr}, {max_minutes}")
    (label,) = card.class_ids(target_class)
    train_idx, val_idx = split_indices([m.any() for m in data.masks], val_fraction, seed)
    x, y = to_model_tensors(data, card, label)
    xt, yt, xv, yv = x[train_idx], y[train_idx], x[val_idx], y[val_idx]
    val_truth = yv.numpy() == label
    if not val_truth.any():
        raise DatasetError(f"expected target pixels in the held-out images at the model's input "
                           f"size {card.input_size[0]}x{card.input_size[1]}, got none: the targets "
                           "are too small for this model")

    def val_iou(net: DeepLabV3Plus) -> float:
        return iou(_predict_class(net, xv, label), val_truth)

    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = model.to(memory_format=torch.channels_last)
    before = val_iou(model)
    opt = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=lr,
                            weight_decay=1e-4)
    steps = epochs * math.ceil(len(xt) / batch)
    warm = max(1, steps // 10)
    sched = torch.optim.lr_scheduler.LambdaLR(
        opt, lambda s: (s + 1) / warm if s < warm else 0.5 * (1 + math.cos(math.pi * (s - warm) / max(1, steps - warm))))
    best = {"iou": -1.0, "epoch": 0, "state": None}
    history = []
    t0 = time.perf_counter()
    epoch_s = []
    for epoch in range(1, epochs + 1):
        te = time.perf_counter()
        freeze_batch_norm(model.train())
        order = torch.randperm(len(xt), generator=gen)
        losses = []
        for i in range(0, len(xt), batch):
            idx = order[i:i + batch]
            xb, yb = augment(xt[idx], (yt[idx] == label).long(), gen)
            loss = _loss(_two_class(model(xb.contiguous(memory_format=torch.channels_last)), label), yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        score = val_iou(model)
        epoch_s.append(time.perf_counter() - te)
        entry = {"epoch": epoch, "loss": round(float(np.mean(losses)), 4), "val_iou": round(score, 4),
                 "seconds": round(epoch_s[-1], 1)}
        history.append(entry)
        if score > best["iou"]:
            best = {"iou": score, "epoch": epoch,
                    "state": {k: v.detach().clone() for k, v in model.state_dict().items()}}
        if on_epoch is not None:
            on_epoch({**entry, "epochs": epochs, "best_val_iou": round(best["iou"], 4)})
        if (time.perf_counter() - t0) / 60 > max_minutes and epoch < epochs:
            break
    model.load_state_dict(best["state"])
    model = model.eval().to(memory_format=torch.contiguous_format)
    return FineTuneResult(model=model, val_iou_before=before, val_iou_after=best["iou"],
                          best_epoch=best["epoch"], history=history,
                          train_names=tuple(data.names[i] for i in train_idx),
                          val_names=tuple(data.names[i] for i in val_idx),
                          seconds_per_epoch=float(np.median(epoch_s)),
                          minutes=(time.perf_counter() - t0) / 60)


def _two_class(logits: torch.Tensor, label: int) -> torch.Tensor:
    """``(N, C, h, w)`` logits -> target vs the best other class, for the 2-class loss.

    For a 2-class model with the target at label 1 this is the logits themselves.
    """
    if logits.shape[1] == 2 and label == 1:
        return logits
    others = torch.cat([logits[:, :label], logits[:, label + 1:]], dim=1).amax(1, keepdim=True)
    return torch.cat([others, logits[:, label:label + 1]], dim=1)


def _predict_class(model: DeepLabV3Plus, x: torch.Tensor, label: int) -> np.ndarray:
    if label == 1 and model.config.num_classes == 2:
        return predict(model, x)
    model.eval()
    with torch.no_grad():
        return np.concatenate([model(x[i:i + 16]).argmax(1).numpy() == label
                               for i in range(0, len(x), 16)])


def check_start(model: DeepLabV3Plus, card: ModelCard) -> None:
    """The start must be a uwrange export fed ``(x - 127.5) / 127.5`` RGB (what augment assumes).

    Raises
    ------
    ModelError
        Another normalisation or colour order.
    """
    from uwrange.training.export import MEAN_RGB, STD_RGB

    if card.color_order != "rgb" or tuple(card.mean) != MEAN_RGB or tuple(card.std) != STD_RGB:
        raise ModelError(f"model card {card.source}: expected a uwrange export (RGB, mean/std "
                         f"127.5), got {card.color_order} {card.mean}/{card.std}")
