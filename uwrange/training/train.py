"""Train the bundled DeepLabv3+ on rendered underwater scenes and export it (one command).

::

    python -m uwrange.training.train --out uwrange/models/uwrange-pipe-deeplabv3p.onnx

renders the training split (seeds ``0 .. n-1``) and the held-out validation split (seeds from
:data:`~uwrange.training.samples.VALIDATION_SEED_OFFSET`), trains with a fixed seed, keeps the
epoch with the best validation IoU of class ``target``, exports it to ONNX with its model card
(validation IoU, speed, size, training description) and prints progress on the way. Rendered
splits are cached (``--cache``) so a later run skips rendering. Everything is seeded. The
defaults are the first stage of the shipped model (320x240 input, width 0.35, 4000 training
and 200 validation images, 9 epochs); on the 2-core reference machine rendering the 4200
images takes about 8 min (2 processes) and one epoch of 4000 images 5.2 min when the machine
is quiet (500 steps of 8 at 0.63 s), 8-10 min when shared: that stage trained for 58 min.

``--init CKPT`` fine-tunes a checkpoint; ``--lab-images N`` adds N lab scenes
(:func:`~uwrange.training.samples.lab_scene`, seeds following the random ones) and
``--lab-val-images N`` a held-out lab split, on which together with the random one the best
epoch is then chosen. The shipped model is four such stages (``make model``,
``docs/model-card.md``).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from uwrange.errors import InputError
from uwrange.segment.onnx import image_to_tensor
from uwrange.training.deeplab import DeepLabConfig, DeepLabV3Plus
from uwrange.training.evaluate import iou
from uwrange.training.export import export_model, make_card
from uwrange.training.from_onnx import freeze_batch_norm
from uwrange.training.samples import (
    AIR_FRACTION,
    CLASSES,
    DATASET_VERSION,
    LAB_VALIDATION_SEED_OFFSET,
    VALIDATION_SEED_OFFSET,
    load_split,
    render_samples,
    save_split,
)

__all__ = ["to_tensors", "rendered_split", "train_model", "predict", "evaluate", "main"]


def to_tensors(images: np.ndarray, labels: np.ndarray, input_size_wh: tuple[int, int]
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """Images (N, H, W, 3) uint8 BGR and labels (N, H, W) -> model tensors.

    The images go through :func:`uwrange.segment.onnx.image_to_tensor` with the export card,
    the very pre-processing the segmenter applies at run time.
    """
    card = make_card(input_size_wh, CLASSES)
    x = np.concatenate([image_to_tensor(im, card) for im in images])
    return torch.from_numpy(x), torch.from_numpy(labels.astype(np.int64))


def _render(seeds: Sequence[int], size: tuple[int, int], workers: int, label: str,
            air_fraction: float | None, family: str) -> tuple:
    t0 = time.perf_counter()
    samples = render_samples([(int(s), size, air_fraction, family) for s in seeds], workers)
    print(f"rendered {len(samples)} {label} images {size[0]}x{size[1]} in "
          f"{time.perf_counter() - t0:.0f} s", flush=True)
    return samples


def rendered_split(cache: Path | None, name: str, seeds: Sequence[int], size, workers,
                   air_fraction: float | None = None, family: str = "random"):
    """Images and labels of ``seeds`` from the cache, or rendered (and cached)."""
    mix = "" if air_fraction is None else f"-air{air_fraction:g}"
    kind = "" if family == "random" else f"-{family}"
    path = None if cache is None else cache / f"{name}{kind}-v{DATASET_VERSION}{mix}-{size[0]}x{size[1]}-{seeds[0]}-{len(seeds)}.npz"
    if path is not None and path.is_file():
        images, labels, _ = load_split(path)
        print(f"loaded {len(images)} {name} images from {path}", flush=True)
        return images, labels
    samples = _render(seeds, size, workers, name + kind, air_fraction, family)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        save_split(samples, path)
    return np.stack([s.image for s in samples]), np.stack([s.labels for s in samples])


def _loss(logits: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
    """Cross-entropy + soft Dice of the target class (Dice counters the class imbalance)."""
    ce = F.cross_entropy(logits, labels)
    p = torch.softmax(logits, dim=1)[:, 1]
    t = (labels == 1).float()
    dice = 1 - (2 * (p * t).sum() + 1) / (p.sum() + t.sum() + 1)
    return ce + dice


def augment(xb: torch.Tensor, yb: torch.Tensor, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    """Random flip, zoom and photometric jitter of a normalised batch (new tensors).

    - horizontal flip (p = 0.5): scenes have no left/right preference;
    - zoom (p = 0.4): a random window of 1/s of the image, s in [1, 1.6], resized back
      (bilinear image, nearest labels): targets nearer than rendered, and partial views;
    - per image: contrast c in [0.7, 1.3] about the image mean, per-channel gain in
      [0.85, 1.15] and an offset in [-0.15, 0.15] (about +-19 DN), clamped to the
      normalised range [-1, 1]: white balance, exposure and water colour the renderer did not
      draw. No vertical flip: the seabed is below.

    Parameters
    ----------
    xb : torch.Tensor
        (N, 3, H, W) images normalised to [-1, 1] (``(v - 127.5) / 127.5``).
    yb : torch.Tensor
        (N, H, W) int64 labels.
    gen : torch.Generator
        Seeded generator (training is reproducible).
    """
    n, _, h, w = xb.shape
    xb, yb = xb.clone(), yb.clone()
    flip = torch.rand(n, generator=gen) < 0.5
    xb[flip] = xb[flip].flip(-1)
    yb[flip] = yb[flip].flip(-1)
    zoom = torch.rand(n, generator=gen) < 0.4
    for i in torch.nonzero(zoom).flatten().tolist():
        s = 1.0 + 0.6 * float(torch.rand(1, generator=gen))
        ch, cw = max(8, int(h / s)), max(8, int(w / s))
        y0 = int(torch.randint(0, h - ch + 1, (1,), generator=gen))
        x0 = int(torch.randint(0, w - cw + 1, (1,), generator=gen))
        xb[i] = F.interpolate(xb[i:i + 1, :, y0:y0 + ch, x0:x0 + cw], size=(h, w), mode="bilinear",
                              align_corners=False)[0]
        yb[i] = F.interpolate(yb[i:i + 1, None, y0:y0 + ch, x0:x0 + cw].float(), size=(h, w),
                              mode="nearest")[0, 0].long()
    contrast = 0.7 + 0.6 * torch.rand(n, 1, 1, 1, generator=gen)
    gain = 0.85 + 0.3 * torch.rand(n, 3, 1, 1, generator=gen)
    offset = 0.3 * torch.rand(n, 1, 1, 1, generator=gen) - 0.15
    mean = xb.mean(dim=(1, 2, 3), keepdim=True)
    xb = ((xb - mean) * contrast + mean) * gain + offset
    return xb.clamp_(-1.0, 1.0), yb


def predict(model: DeepLabV3Plus, x: torch.Tensor, *, batch: int = 16) -> np.ndarray:
    """Target masks (N, H, W) bool of ``model`` (eval mode) on tensors ``x``."""
    model.eval()
    preds = []
    with torch.no_grad():
        for i in range(0, len(x), batch):
            preds.append(model(x[i:i + batch].contiguous(memory_format=torch.channels_last)).argmax(1))
    return torch.cat(preds).numpy() == 1


def evaluate(model: DeepLabV3Plus, x: torch.Tensor, y: torch.Tensor, *, batch: int = 16) -> float:
    """Dataset-level IoU of class 1 (``target``) of ``model`` on tensors ``x``, ``y``."""
    return iou(predict(model, x, batch=batch), y.numpy() == 1)


def train_model(x: torch.Tensor, y: torch.Tensor, xv: torch.Tensor, yv: torch.Tensor, *,
                config: DeepLabConfig, epochs: int, batch: int, lr: float, seed: int,
                max_minutes: float, checkpoint: Path | None = None,
                init_state: dict | None = None, checkpoint_meta: dict | None = None,
                extra_val: Mapping[str, tuple[torch.Tensor, torch.Tensor]] | None = None,
                freeze_bn: bool = False) -> tuple[DeepLabV3Plus, dict]:
    """Train with AdamW and a one-cycle schedule; keep the best validation epoch.

    Parameters
    ----------
    x, y : torch.Tensor
        Training tensors (N, 3, H, W) float and (N, H, W) int64.
    xv, yv : torch.Tensor
        Validation tensors.
    config : DeepLabConfig
        Model hyper-parameters.
    epochs, batch : int
        Epochs and batch size.
    lr : float
        Peak learning rate.
    seed : int
        Seed of weights, shuffling and augmentation.
    max_minutes : float
        Stop after the epoch that crosses this wall time.
    checkpoint : Path, optional
        Where to save the best weights so far after each improving epoch (``config`` and
        ``state_dict``), so that a long run stopped early still leaves its best model.
    init_state : dict, optional
        Start from these weights (fine-tuning) instead of a random initialisation.
    checkpoint_meta : dict, optional
        Extra entries of ``checkpoint`` (``input_size``, ``classes``), so that
        ``python -m uwrange.training.export`` can export it.
    extra_val : mapping of str to tuple of torch.Tensor, optional
        Further validation splits by name (``"lab"``: the lab scenes, ``"composite"``: targets
        on held-out real photographs); the best epoch is then chosen on the IoU of all splits
        together (``all_val_iou``), and each split's IoU is recorded as ``<name>_val_iou``.
    freeze_bn : bool, optional
        Keep every batch norm in eval mode (:func:`uwrange.training.from_onnx.freeze_batch_norm`):
        needed when ``init_state`` comes from an ONNX export, whose batch norms are folded
        into the convolutions (identity statistics that batch statistics would overwrite).

    Returns
    -------
    model : DeepLabV3Plus
        Best-epoch weights, eval mode.
    history : dict
        Per-epoch loss and validation IoU, best epoch, wall time.
    """
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    model = DeepLabV3Plus(config)
    if init_state is not None:
        model.load_state_dict(init_state)
    model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.AdamW(model.parameters(), lr=lr, weight_decay=1e-4)
    steps_per_epoch = math.ceil(len(x) / batch)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=lr, total_steps=epochs * steps_per_epoch,
                                                pct_start=0.15)
    history = {"epochs": [], "best_epoch": 0, "best_iou": -1.0}
    best_state = None
    # Truth masks of the validation splits, once (they do not change between epochs).
    val_truth = yv.numpy() == 1
    extra_val = dict(extra_val or {})
    extra_truth = {name: yy.numpy() == 1 for name, (_, yy) in extra_val.items()}
    all_truth = np.concatenate([val_truth, *extra_truth.values()]) if extra_val else None
    t0 = time.perf_counter()
    for epoch in range(1, epochs + 1):
        model.train()
        if freeze_bn:
            freeze_batch_norm(model)
        order = torch.randperm(len(x), generator=gen)
        losses = []
        for i in range(0, len(x), batch):
            idx = order[i:i + batch]
            xb, yb = augment(x[idx], y[idx], gen)
            loss = _loss(model(xb.contiguous(memory_format=torch.channels_last)), yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        pred = predict(model, xv)
        val_iou = iou(pred, val_truth)
        entry = {"epoch": epoch, "loss": round(float(np.mean(losses)), 4), "val_iou": round(val_iou, 4)}
        text = f"val IoU(target) {val_iou:.4f}"
        if extra_val:
            preds = [pred]
            for name, (xx, _) in extra_val.items():
                preds.append(predict(model, xx))
                entry[f"{name}_val_iou"] = round(iou(preds[-1], extra_truth[name]), 4)
                text += f"  {name} {entry[f'{name}_val_iou']:.4f}"
            val_iou = iou(np.concatenate(preds), all_truth)
            entry["all_val_iou"] = round(val_iou, 4)
            text += f"  all {val_iou:.4f}"
        elapsed = (time.perf_counter() - t0) / 60
        entry["minutes"] = round(elapsed, 2)
        history["epochs"].append(entry)
        print(f"epoch {epoch}/{epochs}: loss {np.mean(losses):.4f}  {text}  {elapsed:.1f} min", flush=True)
        if val_iou > history["best_iou"]:
            history["best_iou"], history["best_epoch"] = val_iou, epoch
            best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            if checkpoint is not None:
                torch.save({"config": config.to_dict(), "state_dict": best_state,
                            "history": history, **(checkpoint_meta or {})}, checkpoint)
        if elapsed > max_minutes and epoch < epochs:
            print(f"stopping: {elapsed:.1f} min > --max-minutes {max_minutes}", flush=True)
            break
    history["minutes"] = round((time.perf_counter() - t0) / 60, 2)
    model.load_state_dict(best_state)
    return model.eval().to(memory_format=torch.contiguous_format), history


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError as exc:
        raise InputError(f"expected a size WIDTHxHEIGHT such as 256x192, got {text!r}") from exc
    return w, h


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry: render, train, export (see the module docstring)."""
    p = argparse.ArgumentParser(description="Train and export the bundled uwrange segmenter.")
    p.add_argument("--out", required=True, help="destination .onnx (card written next to it)")
    p.add_argument("--input-size", type=_size, default=(320, 240), help="model input WIDTHxHEIGHT")
    p.add_argument("--width", type=float, default=0.35, help="MobileNetV2 width multiplier")
    p.add_argument("--aspp-channels", type=int, default=96)
    p.add_argument("--decoder-channels", type=int, default=64)
    p.add_argument("--train-images", type=int, default=4000)
    p.add_argument("--val-images", type=int, default=200)
    p.add_argument("--epochs", type=int, default=9)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--lr", type=float, default=3e-3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    p.add_argument("--workers", type=int, default=2, help="rendering processes")
    p.add_argument("--max-minutes", type=float, default=180.0, help="training time guard")
    p.add_argument("--air-fraction", type=float, default=AIR_FRACTION,
                   help="share of in-air lab scenes in the training split (validation keeps the default)")
    p.add_argument("--lab-images", type=int, default=0,
                   help="add this many lab scenes (uwrange.training.samples.lab_scene) to the training split")
    p.add_argument("--lab-val-images", type=int, default=0,
                   help="held-out lab scenes; the best epoch is then chosen on both validation splits")
    p.add_argument("--init", type=Path, default=None,
                   help="fine-tune from this checkpoint (.pt written by a previous run)")
    p.add_argument("--cache", type=Path, default=Path("build/train-cache"),
                   help="folder for rendered splits (reused by later runs)")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    size = args.input_size
    if args.train_images >= VALIDATION_SEED_OFFSET:
        raise InputError(f"expected fewer than {VALIDATION_SEED_OFFSET} training images, got {args.train_images}")
    if not 0.0 <= args.air_fraction <= 1.0:
        raise InputError(f"expected --air-fraction in [0, 1], got {args.air_fraction}")
    if min(args.lab_images, args.lab_val_images) < 0 or args.train_images + args.lab_images >= VALIDATION_SEED_OFFSET:
        raise InputError(f"expected --lab-images and --lab-val-images >= 0 and fewer than {VALIDATION_SEED_OFFSET} "
                         f"training images in all, got {args.lab_images}, {args.lab_val_images}")
    init_state, base_info = None, None
    if args.init is not None:  # loaded before rendering, so a bad checkpoint fails at once
        from uwrange.training.export import load_checkpoint

        base, base_meta = load_checkpoint(args.init)
        base_info = base_meta.get("card_info")
        init_state = base.state_dict()
        config = base.config  # fine-tuning keeps the checkpoint's architecture
    else:
        config = DeepLabConfig(num_classes=len(CLASSES), width=args.width,
                               aspp_channels=args.aspp_channels, decoder_channels=args.decoder_channels)
    t_start = time.perf_counter()
    mix = None if args.air_fraction == AIR_FRACTION else args.air_fraction
    images, labels = rendered_split(args.cache, "train", range(args.train_images), size, args.workers, mix)
    if args.lab_images:  # lab seeds follow the random seeds (their streams differ anyway)
        lab_images, lab_labels = rendered_split(args.cache, "train", range(args.train_images, args.train_images
                                        + args.lab_images), size, args.workers, family="lab")
        images, labels = np.concatenate([images, lab_images]), np.concatenate([labels, lab_labels])
    v_images, v_labels = rendered_split(args.cache, "val", range(VALIDATION_SEED_OFFSET,
                                VALIDATION_SEED_OFFSET + args.val_images), size, args.workers)
    lab_val = None
    if args.lab_val_images:
        lab_val = to_tensors(*rendered_split(args.cache, "val", range(LAB_VALIDATION_SEED_OFFSET, LAB_VALIDATION_SEED_OFFSET
                                     + args.lab_val_images), size, args.workers, family="lab"), size)
    render_min = (time.perf_counter() - t_start) / 60
    x, y = to_tensors(images, labels, size)
    xv, yv = to_tensors(v_images, v_labels, size)
    print(f"target pixels: train {y.float().mean():.3f}, val {yv.float().mean():.3f}", flush=True)
    model, history = train_model(x, y, xv, yv, config=config, epochs=args.epochs, batch=args.batch,
                                 lr=args.lr, seed=args.seed, max_minutes=args.max_minutes,
                                 checkpoint=Path(args.cache) / "best-so-far.pt", init_state=init_state,
                                 checkpoint_meta={"input_size": list(size), "classes": list(CLASSES)},
                                 extra_val=None if lab_val is None else {"lab": lab_val})
    out = Path(args.out)
    best = history["epochs"][history["best_epoch"] - 1]
    info = {
        "description": "uwrange bundled segmenter: man-made underwater targets (pipes, pile legs, "
                       "cylinders, subsea modules) vs. everything else",
        "training_data": {
            "source": "uwrange.synth ray-traced underwater scenes (uwrange.training.samples.random_scene)",
            "train_images": args.train_images, "train_seeds": [0, args.train_images - 1],
            "air_fraction": args.air_fraction,
            "val_images": args.val_images,
            "val_seeds": [VALIDATION_SEED_OFFSET, VALIDATION_SEED_OFFSET + args.val_images - 1],
            "lab_images": args.lab_images,
            **({"lab_seeds": [args.train_images, args.train_images + args.lab_images - 1],
                "lab_source": "uwrange.training.samples.lab_scene (pipe before floor, wall, rocks, boxes; "
                              "half in air)"} if args.lab_images else {}),
            "lab_val_images": args.lab_val_images,
            **({"lab_val_seeds": [LAB_VALIDATION_SEED_OFFSET, LAB_VALIDATION_SEED_OFFSET + args.lab_val_images - 1]}
               if args.lab_val_images else {}),
            "image_size": list(size),
            "dataset_version": DATASET_VERSION,
            "varies": "target shape/size/pose/distance 0.3-3.5 m (coastal 2.5 m, turbid 1.3 m; at "
                      "least 1.2 % of the focal length across, 0.2-60 % of the image)/material, "
                      "partial views, "
                      "distractor rocks, open water/seabed/rock wall, clear/coastal/turbid water, "
                      "light direction, ambient, lamp, exposure, sensor noise",
        },
        "training": {"epochs_run": len(history["epochs"]), "best_epoch": history["best_epoch"],
                     "batch": args.batch, "lr": args.lr, "seed": args.seed,
                     "loss": "cross-entropy + soft Dice (target)", "augmentation": "horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset "
                                     "jitter (uwrange.training.train.augment)",
                     "render_minutes": round(render_min, 1), "train_minutes": history["minutes"],
                     "history": history["epochs"],
                     "command": "python -m uwrange.training.train "
                                + " ".join(sys.argv[1:] if argv is None else argv)},
        **({"fine_tuned_from": {"checkpoint": str(args.init), **{k: base_info[k] for k in
                                ("training_data", "training", "validation_iou", "fine_tuned_from") if k in base_info}}}
           if args.init is not None and base_info else {}),
        "validation_iou": {"target": best["val_iou"],
                           **({"lab": best["lab_val_iou"], "both": best["all_val_iou"]} if lab_val else {}),
                           "note": "dataset-level IoU at model input size on the held-out split"
                                   + (" (random scenes); lab: held-out lab scenes; the best epoch is "
                                      "chosen on both" if lab_val else "")},
        "license": "Apache-2.0",
    }
    ckpt = out.with_suffix(".pt")
    torch.save({"config": config.to_dict(), "state_dict": model.state_dict(), "input_size": list(size),
                "classes": list(CLASSES), "card_info": info}, Path(args.cache) / ckpt.name)
    card = export_model(model, out, input_size_wh=size, classes=CLASSES, info=info)
    print(f"wrote {out} ({out.stat().st_size / 1e6:.2f} MB) and its card; validation IoU "
          f"{info['validation_iou']}; speed at 1280x960 {card.info['speed_ms']}", flush=True)


if __name__ == "__main__":
    main()
