"""``uwrange synth``: render calibration sets and target scenes with exact ground truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from uwrange.cli.options import board_options, examples, number_list, output_folder
from uwrange.synth.bundle import (
    BUNDLED_SCENES,
    WATER_INDEX,
    build_calib_data,
    write_calibration_set,
    write_scene,
)
from uwrange.synth.medium import WATER_TYPES
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec

__all__ = ["synth"]


def _rig(medium: str, water_index: float, width: int, height: int, *, bare: bool = False):
    rig = default_rig((width, height))
    if bare:  # the cameras out of their housings: the lenses alone (``--air-calib``'s input)
        rig = replace(rig, port_left=None, port_right=None)
    return rig if medium == "air" else rig.in_medium(water_index)


_size_options = [
    click.option("--width", type=click.IntRange(64, 8192), default=1280, show_default=True,
                 help="Image width in px (the rig's optics are rescaled)."),
    click.option("--height", type=click.IntRange(48, 8192), default=960, show_default=True,
                 help="Image height in px."),
    click.option("--water-index", type=click.FloatRange(1.0, 1.8), default=WATER_INDEX,
                 show_default=True, help="Refractive index of the water."),
]


def _with_size_options(fn):
    for opt in reversed(_size_options):
        fn = opt(fn)
    return fn


@click.group(epilog=examples(
    "uwrange synth calib my_calib --medium water",
    "uwrange synth scene my_scene --distance 1.2"))
def synth() -> None:
    """Render synthetic underwater stereo data with exact ground truth."""


@synth.command("calib", epilog=examples(
    "uwrange synth calib my_calib --medium water --views 23",
    "uwrange synth calib bare_air --medium air --bare"))
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--medium", type=click.Choice(["air", "water"]), default="water", show_default=True)
@click.option("--views", type=click.IntRange(1, 500), default=23, show_default=True)
@board_options(required=False)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--bare", is_flag=True,
              help="The cameras without their ports (a bare-lens set in air, as calibrated "
                   "before the housing goes on: the lens for `calibrate --air-calib`).")
@_with_size_options
def calib_cmd(out_dir, medium, views, corners, square, seed, bare, width, height,
              water_index) -> None:
    """Render a checkerboard calibration set (stereo views + truth.json) into OUT_DIR."""
    from uwrange.calib.board import BoardSpec, parse_corners, parse_length

    if bare and medium != "air":
        raise click.UsageError("--bare renders the lenses without their housings, which only "
                               "works in air: add --medium air")
    cols, rows = parse_corners(corners)
    board = BoardSpec(cols, rows, parse_length(square))
    rig = _rig(medium, water_index, width, height, bare=bare)
    with click.progressbar(length=views, label="rendering views", file=click.get_text_stream("stderr")) as bar:
        write_calibration_set(out_dir, rig, board=board, n_views=views, seed=seed,
                              progress=lambda _label: bar.update(1))
    click.echo(f"wrote {views} stereo views to {out_dir}")


@synth.command("scene", epilog=examples(
    "uwrange synth scene my_scene --distance 1.2"))
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--distance", "distance_m", type=float, required=True, help="Target distance in m.")
@click.option("--water", type=click.Choice(sorted(WATER_TYPES)), default="clear", show_default=True,
              help="Water type, or 'air'.")
@click.option("--aim", "aim_px", default="0.5,0.5", show_default=True, callback=number_list(2),
              help="Where the pipe appears: fractions of width,height of the left image.")
@click.option("--seed", type=int, default=0, show_default=True)
@_with_size_options
def scene_cmd(out_dir, distance_m, water, aim_px, seed, width, height, water_index) -> None:
    """Render a pipe target scene (pair + depth, ids, mask, truth.json) into OUT_DIR."""
    spec = PipeSceneSpec(distance_m, water, aim_px=aim_px, seed=seed)
    rig = _rig("air" if water == "air" else "water", water_index, width, height)
    write_scene(out_dir, rig, spec)
    click.echo(f"wrote scene ({water}, {distance_m:g} m) to {out_dir}")


@synth.command("dataset", epilog=examples(
    "uwrange synth dataset calib_copy"))
@click.argument("root", type=click.Path(file_okay=False, path_type=Path))
@click.option("--views", type=click.IntRange(1, 500), default=23, show_default=True)
@click.option("--scene", "scenes", multiple=True, type=click.Choice(sorted(BUNDLED_SCENES)),
              help="Only these bundled scenes (repeatable); default all.")
@click.option("--no-calibration", is_flag=True, help="Skip the air/water calibration sets.")
def dataset_cmd(root, views, scenes, no_calibration) -> None:
    """Regenerate the bundled calib_data (air/, water/, scenes/) deterministically."""
    names = list(scenes) or list(BUNDLED_SCENES)
    total = (0 if no_calibration else 2 * views) + len(names)
    with click.progressbar(length=total, label="rendering calib_data",
                           file=click.get_text_stream("stderr")) as bar:
        build_calib_data(root, n_views=views, scenes=names, calibration=not no_calibration,
                         progress=lambda _label: bar.update(1))
    click.echo(f"wrote {root}")
