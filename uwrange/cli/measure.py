"""``uwrange measure LEFT RIGHT``: range the target(s) of one stereo pair."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import click

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.errors import ConfigError, InputError, NoTargetError
from uwrange.pipeline.config import RUN_CONFIG_NAME, find_run_config

__all__ = ["measure"]


def _ints(text: str, n: int, option: str) -> tuple[int, ...]:
    try:
        values = tuple(int(round(float(v))) for v in text.split(","))
    except ValueError as exc:
        raise InputError(f"expected {option} as {n} comma-separated numbers, got {text!r}") from exc
    if len(values) != n:
        raise InputError(f"expected {option} as {n} comma-separated numbers, got {text!r}")
    return values


def resolve_calibration(flag: Path | None, config_value: Path | None, cwd: Path) -> Path:
    """The calibration to use: flag, run config, else ``uwrange_calib.yaml`` in ``cwd``."""
    for candidate in (flag, config_value):
        if candidate is not None:
            return Path(candidate)
    default = cwd / DEFAULT_CALIBRATION_FILE
    if default.is_file():
        return default
    raise ConfigError(
        f"expected a calibration: pass --calib FILE, set 'calibration:' in {RUN_CONFIG_NAME}, or run "
        f"'uwrange calibrate DIR --corners 10x7 --square 22mm --medium water' here to write "
        f"{DEFAULT_CALIBRATION_FILE}")


@click.command("measure")
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path))
@click.option("--calib", "calib", type=click.Path(path_type=Path),
              help=f"Calibration file (or Middlebury calib.txt); default from the run config, "
                   f"else ./{DEFAULT_CALIBRATION_FILE}.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help=f"YAML run config; default ./{RUN_CONFIG_NAME} if present.")
@click.option("--model", type=click.Path(path_type=Path), help="ONNX segmentation model (card next to it).")
@click.option("--mask", "mask_path", type=click.Path(path_type=Path),
              help="Target mask PNG in raw left-image pixels (non-zero = target).")
@click.option("--roi", "roi_box", help="Target box x,y,w,h in raw left-image pixels.")
@click.option("--full-frame", is_flag=True, help="Match the whole frame (no ROI crop): the paper's baseline.")
@click.option("--target", "targets", multiple=True, help="Target class of the model (repeatable).")
@click.option("--min-distance", type=float, help="Nearest working distance, m (default 0.25).")
@click.option("--max-distance", type=float, help="Farthest working distance, m (default 5).")
@click.option("--matcher", type=click.Choice(["sgbm3way", "sgbm", "hh", "hh4", "bm"]),
              help="Stereo matcher (default sgbm3way).")
@click.option("--block-size", type=int, help="Matcher block size, px (odd).")
@click.option("--variant", type=click.Choice(["original", "target", "mixed", "generated"]),
              default="original", show_default=True, help="The paper's image variants.")
@click.option("--point", "point", help="Also range one raw left pixel u,v.")
@click.option("--compare-full", is_flag=True, help="Also match the full frame; report speed-up and agreement.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write overlay, colour maps, depth PNG/npy, PLY, mask.png and result.json here.")
@click.option("--json", "as_json", is_flag=True, help="Print the result JSON on stdout.")
def measure(left, right, calib, config_path, model, mask_path, roi_box, full_frame, targets,
            min_distance, max_distance, matcher, block_size, variant, point, compare_full,
            out_dir, as_json) -> None:
    """Measure the distance, position and size of the target in a stereo pair LEFT RIGHT."""
    from uwrange.io.formats import write_json
    from uwrange.pipeline.report import (
        format_summary,
        result_document,
        write_measure_outputs,
    )
    from uwrange.pipeline.run import Pipeline, RoiSource
    from uwrange.pipeline.run import measure as run_measure

    if sum(x is not None for x in (model, mask_path, roi_box)) > 1:
        raise InputError("expected at most one of --model, --mask and --roi, got several")
    source = (RoiSource("mask", mask_path=mask_path) if mask_path is not None else
              RoiSource("roi", box_xywh=_ints(roi_box, 4, "--roi")) if roi_box is not None else
              RoiSource("model"))
    point_uv = tuple(float(v) for v in _ints(point, 2, "--point")) if point else None
    cwd = Path.cwd()
    config = find_run_config(config_path, cwd).with_overrides(
        model=model, target_classes=tuple(targets) or None, min_distance_m=min_distance,
        max_distance_m=max_distance, matcher={"mode": matcher, "block_size": block_size})
    calib_path = resolve_calibration(calib, config.calibration, cwd)
    t0 = time.perf_counter()
    pipeline = Pipeline(calib_path, config)
    if source.kind == "model":
        _ = pipeline.segmenter  # build the ONNX session now: set-up, not per-pair work
    setup_ms = 1000 * (time.perf_counter() - t0)
    no_target = None
    result = run_measure(left, right, pipeline, source=source, full_frame=full_frame,
                         variant=variant, point_uv=point_uv, compare_full=compare_full)
    if not result.targets and point_uv is None:
        no_target = NoTargetError(
            f"no target of class {', '.join(pipeline.target_classes())} found" if source.kind == "model"
            else f"no target pixels in the --{source.kind} after rectification")
    doc_args = dict(left=str(left), right=str(right), roi_source=source.kind, variant=variant,
                    full_frame=full_frame, output_dir=str(out_dir) if out_dir else None)
    if out_dir is not None:
        t_write = time.perf_counter()
        write_measure_outputs(result, pipeline, out_dir)
        result.timing_ms["write"] = 1000 * (time.perf_counter() - t_write)
        result.timing_ms["total"] += result.timing_ms["write"]
    doc = result_document(result, pipeline, **doc_args)
    doc["setup_ms"] = setup_ms
    if out_dir is not None:
        write_json(out_dir / "result.json", doc)
    if as_json:
        click.echo(json.dumps(_jsonable(doc)))
    else:
        click.echo(format_summary(doc))
        click.echo(f"(set-up, once per calibration and model: {setup_ms:.0f} ms)", err=True)
    if no_target is not None:
        raise no_target


def _jsonable(doc):
    from uwrange.io.formats import to_jsonable

    return to_jsonable(doc)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(measure())
