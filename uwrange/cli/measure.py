"""``uwrange measure LEFT RIGHT``: range the target(s) of one stereo pair (parse -> call -> print)."""

from __future__ import annotations

from pathlib import Path

import click

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.cli.options import echo_json, json_option, number_list
from uwrange.errors import InputError
from uwrange.pipeline.config import RUN_CONFIG_NAME, RunConfig
from uwrange.pipeline.run import VARIANTS
from uwrange.stereo.matching import MATCHER_MODES

__all__ = ["measure"]


@click.command("measure")
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path))
@click.option("--calib", "calib", type=click.Path(path_type=Path),
              help=f"Calibration file (or Middlebury calib.txt); default from the run config, "
                   f"else ./{DEFAULT_CALIBRATION_FILE}.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help=f"YAML run config; default ./{RUN_CONFIG_NAME} if present.")
@click.option("--model", type=click.Path(path_type=Path), help="ONNX segmentation model (card next to it).")
@click.option("--card", type=click.Path(path_type=Path),
              help="The model's card (YAML) when it is not next to the model.")
@click.option("--mask", "mask_path", type=click.Path(path_type=Path),
              help="Target mask PNG in raw left-image pixels (non-zero = target).")
@click.option("--roi", "roi_box", callback=number_list(4, integer=True),
              help="Target box x,y,w,h in raw left-image pixels.")
@click.option("--full-frame", is_flag=True, help="Match the whole frame (no ROI crop): the paper's baseline.")
@click.option("--target", "targets", multiple=True, help="Target class of the model (repeatable).")
@click.option("--min-distance", type=float,
              help=f"Nearest working distance, m (default {RunConfig.min_distance_m:g}).")
@click.option("--max-distance", type=float,
              help=f"Farthest working distance, m (default {RunConfig.max_distance_m:g}).")
@click.option("--matcher", type=click.Choice(MATCHER_MODES), help="Stereo matcher (default sgbm3way).")
@click.option("--block-size", type=int, help="Matcher block size, px (odd).")
@click.option("--variant", type=click.Choice(VARIANTS), default="original", show_default=True,
              help="The paper's image variants.")
@click.option("--point", "point", callback=number_list(2, integer=True),
              help="Also range one raw left pixel u,v.")
@click.option("--compare-full", is_flag=True, help="Also match the full frame; report speed-up and agreement.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write overlay, colour maps, depth PNG/npy, PLY, mask.png and result.json here.")
@json_option("Print the result JSON on stdout.")
def measure(left, right, calib, config_path, model, card, mask_path, roi_box, full_frame, targets,
            min_distance, max_distance, matcher, block_size, variant, point, compare_full,
            out_dir, as_json) -> None:
    """Measure the distance, position and size of the target in a stereo pair LEFT RIGHT."""
    from uwrange.pipeline.config import find_run_config, resolve_calibration
    from uwrange.pipeline.report import (
        format_summary,
        result_document,
        write_measure_outputs,
    )
    from uwrange.pipeline.result import measure_files
    from uwrange.pipeline.run import Pipeline, RoiSource

    if sum(x is not None for x in (model, mask_path, roi_box)) > 1:
        raise InputError("expected at most one of --model, --mask and --roi, got several")
    source = (RoiSource("mask", mask_path=mask_path) if mask_path is not None else
              RoiSource("roi", box_xywh=roi_box) if roi_box is not None else RoiSource("model"))
    cwd = Path.cwd()
    config = find_run_config(config_path, cwd).with_overrides(
        model=model, card=card, target_classes=tuple(targets) or None, min_distance_m=min_distance,
        max_distance_m=max_distance, matcher={"mode": matcher, "block_size": block_size})
    pipeline = Pipeline(resolve_calibration(calib, config.calibration, cwd), config)
    m = measure_files(left, right, pipeline, source=source, full_frame=full_frame, variant=variant,
                      point_uv=None if point is None else tuple(map(float, point)),
                      compare_full=compare_full)
    if out_dir is not None:
        m = write_measure_outputs(m, out_dir)
    doc = result_document(m)
    if as_json:
        echo_json(doc)
    else:
        click.echo(format_summary(doc))
        click.echo(f"(set-up, once per calibration and model: {m.setup_ms:.0f} ms)", err=True)
    if (error := m.no_target_error()) is not None:
        raise error
