"""``uwrange train IMAGES MASKS -o model.onnx``: fine-tune the segmenter on labelled images.

Parse -> call -> print. Needs the ``train`` extra (torch, onnx). Every input problem is found
before anything is written (one line, exit status 2).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from uwrange.cli.options import card_option, echo_json, examples, json_option, output_file

__all__ = ["train"]

_FORMATS = ("auto", "png", "coco", "labelme")


@click.command("train", epilog=examples(
    "uwrange train my_images my_masks -o my_model.onnx",
    "uwrange train images annotations.json --format coco -o my_model.onnx --epochs 4"))
@click.argument("images", type=click.Path(path_type=Path))
@click.argument("masks", type=click.Path(path_type=Path))
@click.option("-o", "--out", "out_path", required=True, type=click.Path(path_type=Path),
              callback=output_file,
              help="The fine-tuned model (.onnx); its card is written beside it (.yaml).")
@click.option("--init", default="bundled", show_default=True,
              help="Start from 'bundled', a uwrange .onnx export or a .pt training checkpoint.")
@card_option("The --init model's card when it is not beside it.")
@click.option("--format", "fmt", type=click.Choice(_FORMATS), default="auto", show_default=True,
              help="MASKS: mask PNGs (by file stem), a COCO JSON file or LabelMe JSON files.")
@click.option("--class", "classes", multiple=True,
              help="COCO category / LabelMe label that is the target (repeatable; default all).")
@click.option("--target", default="target", show_default=True, help="The model's class the masks mark.")
@click.option("--epochs", type=int, default=20, show_default=True)
@click.option("--val-fraction", type=float, default=0.2, show_default=True,
              help="Share of the images held out for validation (seeded, stratified).")
@click.option("--batch", type=int, default=4, show_default=True)
@click.option("--lr", type=float, default=3e-4, show_default=True, help="Peak learning rate.")
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--max-minutes", type=float, default=20.0, show_default=True,
              help="Stop after the epoch that crosses this wall time.")
@click.option("--threads", type=int, default=2, show_default=True, help="torch CPU threads.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
@json_option("Print the training record (validation IoU before/after, split, timing) as JSON.")
def train(images, masks, out_path, init, card, fmt, classes, target, epochs, val_fraction, batch,
          lr, seed, max_minutes, threads, quiet, as_json) -> None:
    """Fine-tune the segmenter on labelled IMAGES (masks in MASKS) and export it to -o."""
    from uwrange.errors import InputError

    if out_path.suffix.lower() != ".onnx":
        raise InputError(f"expected -o to name an .onnx file, got {out_path}")
    if out_path.is_dir():
        raise InputError(f"expected -o to name a file, got the folder {out_path}")
    try:
        import torch
    except ImportError as exc:
        raise InputError("expected torch for training, got none installed: pip install "
                         "'uwrange[train]' (torch CPU build)") from exc
    from uwrange.models import DEFAULT_MODEL_PATH
    from uwrange.io.progress import Progress
    from uwrange.training.finetune import check_start, fine_tune, load_start, split_indices
    from uwrange.training.labelled import load_labelled

    if threads < 1:
        raise InputError(f"expected --threads >= 1, got {threads}")
    torch.set_num_threads(threads)
    data = load_labelled(images, masks, fmt=fmt, classes=classes or None)
    split_indices([m.any() for m in data.masks], val_fraction, seed)  # a bad fraction fails now
    model, start_card, record = load_start(init, bundled_path=DEFAULT_MODEL_PATH, card=card)
    check_start(model, start_card)
    progress = Progress("fine-tuning", epochs, unit="epochs", force=not quiet, min_interval_s=0)
    progress.enabled = not quiet

    def on_epoch(e: dict) -> None:
        progress.update(1, message=f"loss {e['loss']:.3f}, val IoU {e['val_iou']:.3f}, best "
                                   f"{e['best_val_iou']:.3f}, {e['seconds']:.0f} s/epoch")

    res = fine_tune(model, start_card, data, epochs=epochs, val_fraction=val_fraction, seed=seed,
                    batch=batch, lr=lr, max_minutes=max_minutes, target_class=target,
                    on_epoch=on_epoch)
    progress.close()
    info = _card_info(data, res, record, start_card, images=images, val_fraction=val_fraction,
                      seed=seed, batch=batch, lr=lr, target=target)
    from uwrange.training.export import export_model

    written = export_model(res.model, out_path, input_size_wh=start_card.input_size,
                           classes=start_card.classes, info=info)
    doc = {"model": str(out_path), "card": str(out_path.with_suffix(".yaml")),
           "validation_iou": info["validation_iou"], "train_images": list(res.train_names),
           "val_images": list(res.val_names), "best_epoch": res.best_epoch,
           "seconds_per_epoch": round(res.seconds_per_epoch, 1), "minutes": round(res.minutes, 2),
           "speed_ms": written.info.get("speed_ms")}
    if as_json:
        echo_json(doc)
    else:
        click.echo(f"wrote {out_path} and its card: validation IoU {res.val_iou_before:.3f} -> "
                   f"{res.val_iou_after:.3f} on {len(res.val_names)} held-out image(s) "
                   f"(best epoch {res.best_epoch}, {res.seconds_per_epoch:.0f} s/epoch)")
    sys.stdout.flush()


def _card_info(data, res, record, start_card, *, images, val_fraction, seed, batch, lr, target) -> dict:
    """The card's record of this fine-tune."""
    return {
        "description": f"fine-tuned by uwrange train from {record['model']} on the user's "
                       f"labelled images (class {target!r})",
        "training_data": {
            "images": str(images), "masks": data.source, "format": data.format,
            "n_images": len(data.names), "with_target": data.positives,
            "without_target": len(data.names) - data.positives,
            "train": list(res.train_names), "val": list(res.val_names),
            "split": f"seeded (seed {seed}), stratified by target present/absent, "
                     f"val_fraction {val_fraction}",
        },
        "training": {
            "epochs_run": len(res.history), "best_epoch": res.best_epoch, "batch": batch,
            "lr": lr, "seed": seed, "schedule": "AdamW, 10 % warm-up, cosine decay",
            "loss": "cross-entropy + soft Dice (target)",
            "augmentation": "horizontal flip, zoom 1-1.6x (p 0.4), contrast/gain/offset jitter "
                            "(uwrange.training.train.augment)",
            "batch_norm": "frozen (running statistics of the start model)",
            "seconds_per_epoch": round(res.seconds_per_epoch, 1),
            "train_minutes": round(res.minutes, 2), "history": res.history,
        },
        "fine_tuned_from": {**record, "architecture": start_card.info.get("architecture")},
        "validation_iou": {
            "target": round(res.val_iou_after, 4),
            "before": round(res.val_iou_before, 4), "after": round(res.val_iou_after, 4),
            "n_val_images": len(res.val_names),
            "note": "dataset-level IoU at the model's input size on the held-out images: "
                    "'before' is the start model, 'after' the best fine-tuned epoch (chosen on "
                    "these same images, so it is optimistic on a small split)",
        },
        "license": start_card.info.get("license", "see the start model"),
    }
