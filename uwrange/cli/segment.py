"""``uwrange segment IMAGE_OR_DIR...``: the segmenter alone on single images (parse -> call -> print)."""

from __future__ import annotations

from pathlib import Path

import click

from uwrange.cli.options import echo_json, examples, json_option, output_folder, segmenter_options
from uwrange.pipeline.config import SegmentOptions

__all__ = ["segment"]


@click.command("segment", epilog=examples(
    "uwrange segment photos/*.jpg --out masks",
    "uwrange segment left.png --model my.onnx --json"))
@click.argument("inputs", nargs=-1, type=click.Path(path_type=Path))
@segmenter_options()
@click.option("--target", "targets", multiple=True,
              help="Target class of the model (repeatable); default: the bundled model's 'target'.")
@click.option("--min-area", type=int, default=SegmentOptions.min_area_px, show_default=True,
              help="Drop blobs smaller than this many pixels (at the image's size), as measure does.")
@click.option("--out", "out_dir", type=click.Path(path_type=Path), callback=output_folder,
              help="Write <name>_mask.png (0/255) and <name>_overlay.jpg per image here.")
@json_option("Print one JSON line per image (image, width, height, target_fraction, blobs).")
def segment(inputs, model, card, targets, min_area, out_dir, as_json) -> None:
    """Segment IMAGE_OR_DIR... with the model alone (images of any size): masks and blobs."""
    from uwrange.models import DEFAULT_MODEL_PATH, DEFAULT_TARGET_CLASS
    from uwrange.segment.files import segment_files
    from uwrange.segment.onnx import Segmenter

    segmenter = Segmenter(model or DEFAULT_MODEL_PATH, card)
    classes = tuple(targets) or (DEFAULT_TARGET_CLASS,)
    for report in segment_files(inputs, segmenter, classes, out_dir=out_dir, min_area_px=min_area):
        if as_json:
            echo_json(report.to_dict())
            continue
        blobs = "; ".join(f"blob {b.id}: {b.pixels} px at {','.join(map(str, b.bbox))}, "
                          f"p {b.mean_confidence:.2f}" for b in report.blobs)
        click.echo(f"{report.image} {report.width}x{report.height}: "
                   f"{100 * report.target_fraction:.2f} % target, {len(report.blobs)} blob(s)"
                   + (f" ({blobs})" if blobs else ""))
