"""``uwrange synth``: render calibration sets and target scenes with exact ground truth."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import click

from uwrange.cli.options import (
    Quantity,
    board_options,
    examples,
    guarded,
    number_list,
    output_file,
    output_folder,
    parse_numbers,
)
from uwrange.synth.bundle import (
    BUNDLED_SCENES,
    WATER_INDEX,
    build_calib_data,
    write_calibration_set,
    write_length_set,
    write_scene,
    write_sequence,
)
from uwrange.synth.calibset import check_pose_spread
from uwrange.synth.lengths import (
    DEFAULT_ANGLES_DEG,
    DEFAULT_DISTANCES_M,
    LENGTH_KINDS,
    length_set_specs,
)
from uwrange.synth.medium import WATER_TYPES
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec, sequence_specs

__all__ = ["synth"]


def _rig(medium: str, water_index: float, width: int, height: int, *, bare: bool = False,
         rig_file=None):
    rig = default_rig((width, height)) if rig_file is None else rig_file.scaled((width, height))
    if bare:  # the cameras out of their housings: the lenses alone (``--air-calib``'s input)
        rig = replace(rig, port_left=None, port_right=None)
    return rig if medium == "air" else rig.in_medium(water_index)


_size_options = [
    click.option("--width", type=click.IntRange(64, 8192), default=1280, show_default=True,
                 help="Image width in px (the rig's optics are rescaled)."),
    click.option("--height", type=click.IntRange(48, 8192), default=960, show_default=True,
                 help="Image height in px."),
    # A Quantity, not click.FloatRange: FloatRange lets a NaN through (NaN < 1.0 is False).
    click.option("--water-index", type=Quantity("a medium index", "", 1.0, 1.8),
                 default=None, help=f"Refractive index of the water [default: the --rig "
                                    f"file's, else {WATER_INDEX:g}]."),
    click.option("--rig", "rig_path", type=click.Path(dir_okay=False), default=None,
                 help="Rig description (YAML: focal_px, principal_point, distortion k1 k2 k3 "
                      "p1 p2, baseline_m, port_distance_m, glass_thickness_m, glass_index, "
                      "water_index; docs/synth.md) instead of the bundled rig."),
]


def _rig_and_water(rig_path, water_index, width, height):
    """(rig from --rig or None, water index): --water-index, else the file's, else the default.
    """
    if rig_path is None:
        return None, WATER_INDEX if water_index is None else water_index
    from uwrange.synth.rig import read_rig_spec

    rig, file_water = read_rig_spec(rig_path)
    return rig, file_water if water_index is None else water_index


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
    "uwrange synth calib bare_air --medium air --bare",
    "uwrange synth calib rig2_far --rig rig2.yaml --views 12 --distance-range 0.7,1.5 --max-tilt 45"))
@guarded(whole_folder=True)
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--medium", type=click.Choice(["air", "water"]), default="water", show_default=True)
@click.option("--views", type=click.IntRange(1, 500), default=23, show_default=True)
@board_options(required=False)
@click.option("--seed", type=int, default=0, show_default=True)
@click.option("--bare", is_flag=True,
              help="The cameras without their ports (a bare-lens set in air, as calibrated "
                   "before the housing goes on: the lens for `calibrate --air-calib`).")
@click.option("--distance-range", "distance_range_m", default=None, callback=number_list(2),
              help="Board distances NEAR,FAR in m [water 0.45,1.0; air 0.38,0.85].")
@click.option("--max-tilt", "max_tilt_deg", type=Quantity("a board tilt", "deg", 0.0, 80.0),
              default=38.0, show_default=True,
              help="Largest board tilt about the camera's x and y axes, degrees.")
@_with_size_options
def calib_cmd(out_dir, medium, views, corners, square, seed, bare, distance_range_m,
              max_tilt_deg, width, height, water_index, rig_path) -> None:
    """Render a checkerboard calibration set (stereo views + truth.json) into OUT_DIR."""
    from uwrange.calib.board import BoardSpec, parse_corners, parse_length

    if bare and medium != "air":
        raise click.UsageError("--bare renders the lenses without their housings, which only "
                               "works in air: add --medium air")
    cols, rows = parse_corners(corners)
    board = BoardSpec(cols, rows, parse_length(square))
    rig_file, water_index = _rig_and_water(rig_path, water_index, width, height)
    rig = _rig(medium, water_index, width, height, bare=bare, rig_file=rig_file)
    if distance_range_m is not None:  # refused before the progress bar starts
        check_pose_spread(distance_range_m, max_tilt_deg)
    with click.progressbar(length=views, label="rendering views", file=click.get_text_stream("stderr")) as bar:
        write_calibration_set(out_dir, rig, board=board, n_views=views, seed=seed,
                              distance_range_m=distance_range_m, max_tilt_deg=max_tilt_deg,
                              progress=lambda _label: bar.update(1))
    click.echo(f"wrote {views} stereo views to {out_dir}")


_DISTANCE = Quantity("a target distance", "m", 0.0, 6.5, lo_open=True,
                     hint="the depth truth PNG holds 0-6.55 m")
_water_option = click.option("--water", type=click.Choice(sorted(WATER_TYPES)), default="clear",
                             show_default=True, help="Water type, or 'air'.")


def _scene_rig(water: str, water_index, width: int, height: int, rig_path):
    """The rig of a target scene: in air for ``water='air'``, else in the water index."""
    rig_file, water_index = _rig_and_water(rig_path, water_index, width, height)
    return _rig("air" if water == "air" else "water", water_index, width, height,
                rig_file=rig_file)


@synth.command("scene", epilog=examples(
    "uwrange synth scene my_scene --distance 1.2"))
@guarded(whole_folder=True)
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--distance", "distance_m", type=_DISTANCE, required=True,
              help="Target distance in m.")
@_water_option
@click.option("--aim", "aim_px", default="0.5,0.5", show_default=True, callback=number_list(2),
              help="Where the pipe appears: fractions of width,height of the left image.")
@click.option("--seed", type=int, default=0, show_default=True)
@_with_size_options
def scene_cmd(out_dir, distance_m, water, aim_px, seed, width, height, water_index,
              rig_path) -> None:
    """Render a pipe target scene (pair + depth, ids, mask, truth.json) into OUT_DIR."""
    spec = PipeSceneSpec(distance_m, water, aim_px=aim_px, seed=seed)
    rig = _scene_rig(water, water_index, width, height, rig_path)
    write_scene(out_dir, rig, spec)
    click.echo(f"wrote scene ({water}, {distance_m:g} m) to {out_dir}")


@synth.command("sequence", epilog=examples(
    "uwrange synth sequence my_seq --frames 48 --distance 0.8 --to-distance 1.0 "
    "--aim 0.4,0.5 --to-aim 0.6,0.55"))
@guarded(whole_folder=True)
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--frames", type=click.IntRange(2, 10000), default=48, show_default=True,
              help="Frames of the sequence.")
@click.option("--distance", "distance_m", type=_DISTANCE, required=True,
              help="Target distance in the first frame, m.")
@click.option("--to-distance", "to_distance_m", type=_DISTANCE, default=None,
              help="Target distance in the last frame, m [default: --distance].")
@_water_option
@click.option("--aim", "aim_px", default="0.5,0.5", show_default=True, callback=number_list(2),
              help="Where the pipe appears in the first frame: fractions of width,height.")
@click.option("--to-aim", "to_aim_px", default=None, callback=number_list(2),
              help="Where it appears in the last frame [default: --aim].")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Background; frame k's image noise is seeded seed + k.")
@_with_size_options
def sequence_cmd(out_dir, frames, distance_m, to_distance_m, water, aim_px, to_aim_px, seed,
                 width, height, water_index, rig_path) -> None:
    """Render a pipe moving before a fixed background: a folder stream (left/, right/) and
    each frame's truth (frames/fNNNN/: depth, ids, mask, truth.json) in OUT_DIR."""
    start = PipeSceneSpec(distance_m, water, aim_px=aim_px, seed=seed)
    specs = sequence_specs(start, frames=frames,
                           to_distance_m=distance_m if to_distance_m is None else to_distance_m,
                           to_aim_px=aim_px if to_aim_px is None else to_aim_px)
    rig = _scene_rig(water, water_index, width, height, rig_path)
    with click.progressbar(length=frames, label="rendering frames",
                           file=click.get_text_stream("stderr")) as bar:
        write_sequence(out_dir, rig, specs, progress=lambda _label: bar.update(1))
    click.echo(f"wrote {frames} frames ({water}, {specs[0].distance_m:g}-{specs[-1].distance_m:g} m)"
               f" to {out_dir}")


@synth.command("dataset", epilog=examples(
    "uwrange synth dataset --force calib_copy",
    "uwrange synth dataset other_rig --rig rig.yaml --views 16"))
@guarded()
@click.argument("root", type=click.Path(file_okay=False, path_type=Path),
                callback=output_folder)
@click.option("--views", type=click.IntRange(1, 500), default=23, show_default=True)
@click.option("--scene", "scenes", multiple=True, type=click.Choice(sorted(BUNDLED_SCENES)),
              help="Only these bundled scenes (repeatable); default all.")
@click.option("--no-calibration", is_flag=True, help="Skip the air/water calibration sets.")
@click.option("--rig", "rig_path", type=click.Path(dir_okay=False), default=None,
              help="Render this rig description (as `synth calib --rig`) instead of the "
                   "bundled rig; air_bare/ (the lenses without ports) is added.")
def dataset_cmd(root, views, scenes, no_calibration, rig_path) -> None:
    """Regenerate the bundled calib_data (air/, water/, scenes/) deterministically.

    With --rig, the same layout for another rig (and air_bare/, its bare-lens views).
    """
    rig_file, water_index = _rig_and_water(rig_path, None, 0, 0)
    names = list(scenes) or list(BUNDLED_SCENES)
    total = (0 if no_calibration else (2 if rig_path is None else 3) * views) + len(names)
    with click.progressbar(length=total, label="rendering calib_data",
                           file=click.get_text_stream("stderr")) as bar:
        build_calib_data(root, n_views=views, scenes=names, calibration=not no_calibration,
                         progress=lambda _label: bar.update(1), rig=rig_file,
                         water_index=water_index)
    click.echo(f"wrote {root}")


def _any_numbers(ctx: click.Context, param: click.Parameter, value: str) -> tuple[float, ...]:
    """``"a,b,..."`` -> as many finite numbers as given."""
    return parse_numbers(value, len(value.split(",")), max(param.opts, key=len))


def _kinds(ctx: click.Context, param: click.Parameter, value: str) -> tuple[str, ...]:
    kinds = tuple(v.strip() for v in value.split(",") if v.strip())
    if not kinds or any(k not in LENGTH_KINDS for k in kinds):
        raise click.BadParameter(f"expected --kind as comma-separated names from "
                                 f"{', '.join(LENGTH_KINDS)}, got {value!r}")
    return kinds


@synth.command("lengths", epilog=examples(
    "uwrange synth lengths my_lengths --distance 0.5,1,2,3 --kind bar,fish --seed 7"))
@guarded(whole_folder=True)
@click.argument("out_dir", type=click.Path(file_okay=False, path_type=Path), callback=output_folder)
@click.option("--distance", "distances_m", default=",".join(f"{d:g}" for d in DEFAULT_DISTANCES_M),
              show_default=True, callback=_any_numbers,
              help="Distances (m) of the scenes, comma-separated: one scene per distance and kind.")
@click.option("--angle", "angles_deg", default=",".join(f"{a:g}" for a in DEFAULT_ANGLES_DEG),
              show_default=True, callback=_any_numbers,
              help="Angles (deg) of the lengths to the image plane: one object per angle (1-6).")
@click.option("--kind", "kinds", default=",".join(LENGTH_KINDS), show_default=True,
              callback=_kinds, help="Object kinds: bar (scale bar, marked ends), fish.")
@click.option("--water", type=click.Choice(sorted(k for k in WATER_TYPES if k != "air")),
              default="clear", show_default=True)
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of lengths, rolls and positions (another seed: a held-out set).")
@click.option("--supersample", type=click.IntRange(1, 8), default=2, show_default=True,
              help="Rays per pixel axis (2: 4 rays a pixel). An edge parallel to the pixel "
                   "columns moves in steps of 1/N px, which pulls a found end by up to "
                   "1/(2N) px per image (docs/lengths-accuracy.md); 4 takes 4x as long.")
@_with_size_options
def lengths_cmd(out_dir, distances_m, angles_deg, kinds, water, seed, supersample, width, height,
                water_index, rig_path) -> None:
    """Render scenes of objects of known length (pairs + truth.json with the end points).

    Each OUT_DIR/<kind>_<distance>/ has left.jpg, right.jpg, depth.png, ids.png,
    target_mask.png and truth.json: per object its exact length and both ends (3D, raw left
    and right pixels, visibility).

    \b
    Examples:
      uwrange synth lengths lengths_set
      uwrange synth lengths held_out --distance 1,3 --kind bar --seed 7
    """
    specs = length_set_specs(distances_m, kinds, angles_deg, water, seed)
    rig_file, water_index = _rig_and_water(rig_path, water_index, width, height)
    rig = _rig("water", water_index, width, height, rig_file=rig_file)
    with click.progressbar(length=len(specs), label="rendering length scenes",
                           file=click.get_text_stream("stderr")) as bar:
        write_length_set(out_dir, rig, specs, supersample=supersample,
                         progress=lambda _label: bar.update(1))
    click.echo(f"wrote {len(specs)} length scenes to {out_dir}")


@synth.command("board", epilog=examples(
    "uwrange synth board charuco:9x7,square=30mm,marker=22mm,dict=DICT_5X5_100 board.png --dpi 300"))
@guarded()
@click.argument("spec")
@click.argument("output", type=click.Path(dir_okay=False), callback=output_file)
@click.option("--dpi", type=click.FloatRange(50, 2400), default=300, show_default=True,
              help="Print resolution: print at this dpi, actual size (no scaling).")
def board_cmd(spec, output, dpi) -> None:
    """Draw a ChArUco board SPEC to scale as a PNG to print (docs/calibration.md).

    \b
    Examples:
      uwrange synth board charuco:9x7,square=30mm,marker=22mm,dict=DICT_5X5_100 board.png
      uwrange synth board charuco:7x5,square=40mm,marker=30mm,dict=DICT_4X4_50 a4.png --dpi 600
    """
    from uwrange.calib.charuco import parse_board, write_board_png

    board = parse_board(spec)
    w, h = write_board_png(board, output, dpi=dpi)
    click.echo(f"wrote {output}: {w}x{h} px at {dpi:g} dpi = {w / dpi * 25.4:.1f} x "
               f"{h / dpi * 25.4:.1f} mm; print at actual size and measure a square "
               f"(should be {board.square_m * 1e3:g} mm)")
