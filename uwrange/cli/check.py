"""``uwrange check CALIB LEFT RIGHT`` and ``uwrange calib-diff CALIB_A CALIB_B``: thin click
commands over :mod:`uwrange.calib.check` and :mod:`uwrange.calib.diff`."""

from __future__ import annotations

import click

from uwrange.cli.options import (
    Quantity,
    echo_json,
    frame_selection_options,
    guarded,
    json_option,
    number_list,
    output_file,
)

__all__ = ["check", "calib_diff"]


#: A limit on a residual in px: finite and positive (the options' type, cli/options.py).
LIMIT_PX = Quantity("a positive limit in px", "", 0.0, None, lo_open=True)


@click.command("check", epilog="""\b
Examples:
  uwrange check calib.yaml dive/left.mp4 dive/right.mp4 --every 30 --chart rows.png
  uwrange check calib.yaml left/ right/ --json""")
@guarded()
@click.argument("calib", type=click.Path(dir_okay=False))
@click.argument("left", type=click.Path())
@click.argument("right", type=click.Path(), required=False)
@click.option("--side-by-side", is_flag=True, help="LEFT holds both halves of each frame.")
@frame_selection_options()
@click.option("--chart", type=click.Path(dir_okay=False), default=None, callback=output_file,
              help="Write the residual over the image and its histogram as a PNG.")
@click.option("--max-turn-rms", type=LIMIT_PX, default=None,
              help="Limit of the rows a turn of the right camera explains, px RMS "
                   "(default 0.1; docs/check.md).")
@click.option("--max-rms", type=LIMIT_PX, default=None,
              help="Limit of the whole vertical residual, px RMS (default 0.5).")
@click.option("--quiet", is_flag=True, help="No progress line.")
@json_option()
def check(calib, left, right, side_by_side, every, start, stop, chart, max_turn_rms, max_rms,
          quiet, as_json):
    """Does the calibration CALIB still fit the rig? Judged from footage, no board needed.

    Features matched between the raw LEFT and RIGHT images are rectified by CALIB; their
    vertical residual, the turn of the right camera that explains it and a verdict (holds or
    recalibrate) are printed. Exit 0 with a verdict, 1 when the footage has too few features
    to judge, 2 on bad input.
    """
    from uwrange.calib.check import check_calibration
    from uwrange.calib.file import read_calibration
    from uwrange.io.progress import Progress
    from uwrange.io.sources import open_source

    calibration = read_calibration(calib)
    frames = open_source(left, right, side_by_side=side_by_side, every=every, start=start,
                         stop=stop)
    # A line on a terminal (stderr), none in a log or with --quiet.
    with Progress("matching features", len(frames) or None, unit="frames") as progress:
        limits = {k: v for k, v in (("max_turn_rms_px", max_turn_rms), ("max_rms_px", max_rms))
                  if v is not None}
        result = check_calibration(calibration, frames,
                                   progress=None if quiet else progress.update, **limits)
    if chart is not None:
        from uwrange.io.formats import write_png
        from uwrange.viz.check_charts import row_residual_chart

        write_png(chart, row_residual_chart(
            result.points, calibration.image_size, limit_px=result.thresholds_px["rms"],
            title=f"{result.verdict}: RMS {result.rms_px:.2f} px, turn explains "
                  f"{result.turn_rms_px:.2f} px ({result.matches} matches, "
                  f"{result.frames_used}/{result.frames} frames)"))
    if as_json:
        echo_json(result.to_dict())
        return
    t = result.turn_deg
    click.echo(f"verdict: {result.verdict}")
    click.echo(f"vertical residual over {result.matches} matches in {result.frames_used} of "
               f"{result.frames} frames: median {result.median_px:+.3f} px, spread "
               f"{result.spread_px:.3f} px, RMS {result.rms_px:.3f} px, 95 % within "
               f"{result.p95_px:.3f} px")
    click.echo(f"right camera turned by pitch {t['pitch']:+.3f} +- {t['pitch_sigma']:.3f}, yaw "
               f"{t['yaw']:+.3f} +- {t['yaw_sigma']:.3f}, roll {t['roll']:+.3f} +- "
               f"{t['roll_sigma']:.3f} deg; the rows it moves: RMS {result.turn_rms_px:.3f} px")
    click.echo(f"limits: {result.thresholds_px['turn_rms']:g} px explained by a turn, "
               f"{result.thresholds_px['rms']:g} px RMS in all (docs/check.md: on the bundled "
               "scenes a calibration that fits leaves <= 0.05 px and <= 0.27 px)")
    if chart is not None:
        click.echo(f"wrote {chart}")


@click.command("calib-diff", epilog="""\b
Examples:
  uwrange calib-diff before.yaml after.yaml --chart diff.png
  uwrange calib-diff before.yaml after.yaml --distances 0.5,1,2 --fit rotation --json""")
@guarded()
@click.argument("calib_a", type=click.Path(dir_okay=False))
@click.argument("calib_b", type=click.Path(dir_okay=False))
@click.option("--distances", default="0.5,1,2,3", show_default=True,
              help="Working distances in m, comma-separated.")
@click.option("--fit", type=click.Choice(["none", "rotation"]), default="none",
              show_default=True,
              help="none: the left camera is both calibrations' frame; rotation: take out the "
                   "best common rotation of the rig first (mrcal's implied transform).")
@click.option("--chart", type=click.Path(dir_okay=False), default=None, callback=output_file,
              help="Write the projection-difference maps and the depth difference as a PNG.")
@json_option()
def calib_diff(calib_a, calib_b, distances, fit, chart, as_json):
    """How far apart are two calibrations? Projection difference (px) over the image and depth
    difference (%) at working distances, B against A."""
    from uwrange.calib.diff import calibration_diff
    from uwrange.calib.file import read_calibration

    dist = number_list(len(distances.split(",")))(None, click.Option(["--distances"]),
                                                   distances)
    diff = calibration_diff(read_calibration(calib_a), read_calibration(calib_b),
                            distances_m=dist, fit=fit)
    summary = diff.summary()
    rows = summary["distances"]
    if chart is not None:
        from uwrange.io.formats import write_png
        from uwrange.viz.check_charts import projection_diff_chart

        k = min(range(len(dist)), key=lambda i: abs(dist[i] - 1.0))
        fitted = f", rotation {summary['rotation_deg']:.3f} deg" if fit == "rotation" else ""
        write_png(chart, projection_diff_chart(
            diff.grid_px, {s: diff.projection_px[s][k] for s in ("left", "right")}, dist[k],
            dist, [r["depth_median_percent"] for r in rows],
            [r["depth_max_abs_percent"] for r in rows],
            title=f"{calib_b} against {calib_a} (fit: {fit}{fitted})"))
    if as_json:
        echo_json(summary)
        return
    if fit == "rotation":
        click.echo(f"common rotation taken out: {summary['rotation_deg']:.4f} deg")
    click.echo("distance  left px (median/max)  right px (median/max)  depth % (median/max |.|)")
    for r in rows:
        click.echo(f"{r['distance_m']:7.2f} m  {r['left_median_px']:8.3f} / {r['left_max_px']:7.3f}"
                   f"  {r['right_median_px']:9.3f} / {r['right_max_px']:7.3f}"
                   f"  {r['depth_median_percent']:+10.3f} / {r['depth_max_abs_percent']:6.3f}")
    if chart is not None:
        click.echo(f"wrote {chart}")
