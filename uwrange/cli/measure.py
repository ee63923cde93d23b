"""``uwrange measure LEFT RIGHT``: range the target(s) of a stereo pair or of a whole sequence.

Parse -> call -> print. Two image files are one pair (the single-pair output, unchanged);
folders, quoted globs, videos or ``--side-by-side`` streams are a sequence
(:mod:`uwrange.io.sources`), measured by :func:`uwrange.pipeline.sequence.measure_sequence`
with JSON Lines on stdout (``--json``), ``results.csv``/``results.jsonl``/``range.png`` in
``--out`` and progress on stderr (``docs/sequences.md``).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

import click

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.cli.options import (
    Count,
    JOBS,
    echo_json,
    examples,
    frame_selection_options,
    guarded,
    json_option,
    number_list,
    offset_option,
    output_folder,
    resolve_offset,
    segmenter_options,
    working_range_options,
)
from uwrange.errors import InputError
from uwrange.pipeline.carry import FULL_EVERY, FrameCarry
from uwrange.pipeline.config import RUN_CONFIG_NAME
from uwrange.pipeline.variants import VARIANTS
from uwrange.stereo.matching import MATCHER_MODES

__all__ = ["measure"]


@click.command("measure", epilog=examples(
    "uwrange measure left.png right.png --calib water.yaml --min-distance 0.3 "
    "--max-distance 3 --out result",
    "uwrange measure dive/left dive/right --calib water.yaml --out dive_out --smooth"))
@guarded()
@click.argument("left", type=click.Path(path_type=Path))
@click.argument("right", type=click.Path(path_type=Path), required=False)
@click.option("--calib", "calib", type=click.Path(path_type=Path),
              help=f"Calibration file (or Middlebury calib.txt); default from the run config, "
                   f"else ./{DEFAULT_CALIBRATION_FILE}.")
@click.option("--config", "config_path", type=click.Path(path_type=Path),
              help=f"YAML run config; default ./{RUN_CONFIG_NAME} if present.")
@segmenter_options()
@click.option("--mask", "mask_path", type=click.Path(path_type=Path),
              help="Target mask PNG in raw left-image pixels (non-zero = target).")
@click.option("--roi", "roi_box", callback=number_list(4, integer=True),
              help="Target box x,y,w,h in raw left-image pixels.")
@click.option("--target-at", "target_at", callback=number_list(2),
              help="The object under raw left pixel u,v: the model's blob there, else the "
                   "region of continuous disparity around it (targets no model knows).")
@click.option("--refine-mask", is_flag=True,
              help="Check the target mask by the coarse disparity: merge blobs on one surface, "
                   "drop leaks, grow partial masks (the model's masks; with --mask/--roi theirs).")
@click.option("--full-frame", is_flag=True, help="Match the whole frame (no ROI crop): the paper's baseline.")
@click.option("--target", "targets", multiple=True, help="Target class of the model (repeatable).")
@working_range_options()
@click.option("--matcher", type=click.Choice(MATCHER_MODES), help="Stereo matcher (default sgbm3way).")
@click.option("--block-size", type=Count("a matcher block size in px", lo=1, hi=255),
              help="Matcher block size, px (odd).")
@click.option("--variant", type=click.Choice(VARIANTS), default="original", show_default=True,
              help="The paper's image variants.")
@click.option("--point", "point", callback=number_list(2, integer=True),
              help="Also range one raw left pixel u,v.")
@click.option("--compare-full", is_flag=True, help="Also match the full frame; report speed-up and agreement.")
@click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
              callback=output_folder, help="Write overlay, colour maps, depth PNG/npy, PLY, mask.png and result.json here.")
@json_option("Print the result JSON on stdout (a sequence: one JSON line per pair).")
@click.option("--side-by-side", is_flag=True,
              help="LEFT is one image, folder, glob or video whose frames hold left|right halves; no RIGHT.")
@offset_option()
@frame_selection_options()
@click.option("--jobs", type=JOBS, default=1, show_default=True,
              help="Sequences: worker processes, each with its own pipeline and model.")
@click.option("--scheduler", help="Sequences: Dask scheduler tcp://HOST:8786, or 'local' (needs uwrange[distributed]).")
@click.option("--dask-workers", type=JOBS, default=2, show_default=True,
              help="Workers of --scheduler local.")
@click.option("--on-error", type=click.Choice(["skip", "stop"]), default="skip", show_default=True,
              help="Sequences: a pair that cannot be read or measured is skipped (reported) or stops the run.")
@click.option("--save-frames", is_flag=True, help="Sequences: also write each pair's pictures under --out/frames.")
@click.option("--smooth", is_flag=True,
              help="Sequences: track each target's depth (gated Kalman filter); depth_smoothed_m beside the raw value.")
@click.option("--full-every", type=click.IntRange(1), default=FULL_EVERY, show_default=True,
              help="Sequences in one process: every N-th frame is measured on its own; the frames "
                   "between reuse what the last one found where it still holds (the rectification "
                   "check, the object and texture tests, each target's disparity range). 1: none.")
@click.option("--quiet", is_flag=True, help="No progress on stderr.")
def measure(left, right, calib, config_path, model, card, mask_path, roi_box, target_at, refine_mask,
            full_frame, targets,
            min_distance, max_distance, matcher, block_size, variant, point, compare_full,
            out_dir, as_json, side_by_side, offset, every, start, stop, jobs, scheduler, dask_workers,
            on_error, save_frames, smooth, full_every, quiet) -> None:
    """Measure the distance, position and size of the target in a stereo pair LEFT RIGHT.

    LEFT and RIGHT may each be an image, a folder (pairs matched by file name), a quoted glob
    or a video (frames paired by index); with --side-by-side one LEFT holds both halves.
    """
    from uwrange.pipeline.config import find_run_config, resolve_calibration
    from uwrange.pipeline.report import (
        format_summary,
        result_document,
        write_measure_outputs,
    )
    from uwrange.pipeline.request import MeasureRequest, TargetSource
    from uwrange.pipeline.result import measure_files
    from uwrange.pipeline.run import Pipeline

    if sum(x is not None for x in (model, mask_path, roi_box)) > 1:
        raise InputError("expected at most one of --model, --mask and --roi, got several")
    if target_at is not None and (mask_path is not None or roi_box is not None):
        raise InputError("expected --target-at or --mask/--roi (each chooses the target), got both")
    # --refine-mask with --mask/--roi refines the user's own mask too (asked for explicitly);
    # the run config's segmentation.refine_mask applies to the model's masks only.
    source = (TargetSource("mask", mask_path=mask_path, check_by_geometry=refine_mask)
              if mask_path is not None
              else TargetSource("roi", box_xywh=roi_box, check_by_geometry=refine_mask)
              if roi_box is not None
              else TargetSource("target-at", seed_uv=target_at, check_by_geometry=refine_mask)
              if target_at is not None
              else TargetSource("model"))
    request = MeasureRequest(source=source, variant=variant, full_frame=full_frame,
                             point_uv=None if point is None else tuple(map(float, point)),
                             compare_full=compare_full)
    cwd = Path.cwd()
    config = find_run_config(config_path, cwd).with_overrides(
        model=model, card=card, target_classes=tuple(targets) or None, min_distance_m=min_distance,
        max_distance_m=max_distance, matcher={"mode": matcher, "block_size": block_size},
        segmentation={"refine_mask": True if refine_mask else None})
    from uwrange.io.sources import source_kind

    single = not side_by_side and right is not None and source_kind(left) == "image" \
        and source_kind(right) == "image"
    if not single:
        return _measure_sequence(
            left, right, config, resolve_calibration(calib, config.calibration, cwd), request,
            out_dir=out_dir, as_json=as_json, side_by_side=side_by_side, offset=offset, every=every,
            start=start, stop=stop, jobs=jobs, scheduler=scheduler, dask_workers=dask_workers,
            on_error=on_error, save_frames=save_frames, smooth=smooth, full_every=full_every,
            quiet=quiet)
    sequence_only = {"--every": every != 1, "--start": start is not None, "--stop": stop is not None,
                     "--jobs": jobs != 1, "--scheduler": scheduler is not None,
                     "--save-frames": save_frames, "--smooth": smooth, "--offset": offset is not None,
                     "--full-every": full_every != FULL_EVERY}
    if used := [k for k, v in sequence_only.items() if v]:
        raise InputError(f"expected a sequence (folders, globs or videos) for {', '.join(used)}, "
                         "got two image files; drop the option or pass folders")
    pipeline = Pipeline(resolve_calibration(calib, config.calibration, cwd), config)
    m = measure_files(left, right, pipeline, request)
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


def _quiet_dask_logs() -> None:
    """Dask logs lost workers, connection retries and their tracebacks on stderr; the run
    says what matters in one line. Its configuration gives some loggers their own levels
    (applied when ``distributed`` is imported), so each is set, not only the parent; the
    worker processes of a LocalCluster read it from the environment (a user's own setting
    of ``DASK_LOGGING__DISTRIBUTED`` wins)."""
    import importlib
    import logging

    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED", "critical")
    try:
        importlib.import_module("distributed")  # applies Dask's logging configuration first
    except ImportError:
        return  # the run refuses without it, in one line
    names = [n for n in logging.root.manager.loggerDict if n.split(".")[0] == "distributed"]
    for name in ("distributed", "tornado", "asyncio", *names):
        logging.getLogger(name).setLevel(logging.CRITICAL)


def _frame_line(r) -> str:
    """One line per pair for people (millimetres)."""
    when = f" t={r.time_s:.2f}s" if r.time_s is not None else ""
    if r.error is not None:
        return f"frame {r.frame}{when}: skipped ({r.error})"
    parts = []
    for t in r.targets:
        if t["depth_m"] is None:
            parts.append(f"target {t['id']}: no depth")
            continue
        s = f"target {t['id']}: {1000 * t['depth_m']:.1f} +- {1000 * t['uncertainty_m']:.1f} mm"
        if t.get("depth_smoothed_m") is not None:
            s += f" (smoothed {1000 * t['depth_smoothed_m']:.1f})"
        parts.append(s + ("" if t["reliable"] else " UNRELIABLE"))
    return f"frame {r.frame}{when}: " + ("; ".join(parts) if parts else "no target")


def _measure_sequence(left, right, config, calibration, request, *, out_dir, as_json, side_by_side,
                      offset, every, start, stop, jobs,
                      scheduler, dask_workers, on_error, save_frames, smooth, full_every,
                      quiet) -> None:
    """Measure a sequence: stream results to stdout and ``--out`` as they come."""
    import json

    from uwrange.io.formats import to_jsonable
    from uwrange.io.progress import Progress
    from uwrange.io.sources import open_source
    from uwrange.pipeline.run import Pipeline
    from uwrange.pipeline.sequence import SequenceTally, measure_sequence
    from uwrange.pipeline.sequence_outputs import SequenceWriter, frame_document

    if save_frames and out_dir is None:
        raise InputError("expected --out DIR with --save-frames, got none")
    frames = open_source(left, right, side_by_side=side_by_side, every=every, start=start,
                         stop=stop, offset_frames=resolve_offset(offset, left, right, quiet=quiet),
                         right_gray=not request.right_in_colour)
    pipeline = Pipeline(calibration, config)
    if scheduler is not None:
        _quiet_dask_logs()
    carry = FrameCarry(refresh_every=full_every)
    results = measure_sequence(
        frames, pipeline, request=request, on_error=on_error, smoother=smooth, jobs=jobs, scheduler=scheduler,
        dask_workers=dask_workers, carry=carry,
        frames_dir=None if not save_frames else Path(out_dir) / "frames")
    writer = SequenceWriter(out_dir) if out_dir is not None else None
    # On a terminal one line redrawn 4 times a second; in a log a line every 10 s.
    progress = Progress("frames", len(frames) or None, unit="frames", force=not quiet,
                        min_interval_s=0.25 if sys.stderr.isatty() else 10.0)
    tally = SequenceTally()
    try:
        for r in results:
            if writer is not None:
                writer.add(r)
            if as_json:
                click.echo(json.dumps(to_jsonable(frame_document(r))))
                sys.stdout.flush()
            else:
                click.echo(_frame_line(r))
            tally.add(r)
            if r.error is not None:
                click.echo(f"uwrange: warning: {r.error}; skipped", err=True)
            progress.update()
    except KeyboardInterrupt:
        progress.close()
        where = f"; {out_dir}/results.csv and results.jsonl are complete up to it" if writer else ""
        click.echo(f"uwrange: interrupted after {progress.done} frames{where}", err=True)
        sys.exit(130)
    finally:
        results.close()
        if writer is not None:
            writer.close()
    if not quiet:
        progress.finish()
        click.echo(tally.summary(), err=True)
        if carry.carried_frames:
            click.echo(f"carry-over: {carry.carried_frames} of {tally.done} frames reused the last "
                       f"frame's checks and ranges ({carry.fallbacks} measured again; "
                       "--full-every 1 for none)", err=True)
    if (error := tally.failure()) is not None:
        raise error
