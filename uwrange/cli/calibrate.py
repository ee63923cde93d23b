"""``uwrange calibrate``, ``uwrange refract`` and ``uwrange calib-compare``: thin click commands.

Each parses its options, calls one library function and prints; errors are turned into one
line and exit status 2 by :class:`uwrange.cli.UwrangeGroup`.
"""

from __future__ import annotations

import os

import click

from uwrange.calib.board import (
    CORNER_REFINEMENTS,
    DEFAULT_CORNER_REFINE,
    BoardSpec,
    parse_corners,
    parse_length,
)
from uwrange.calib.file import DEFAULT_CALIBRATION_FILE, read_calibration
from uwrange.calib.report import format_summary
from uwrange.calib.run import run_calibration
from uwrange.calib.water_models import WATER_MODELS, refract_file
from uwrange.calib.zhang import (
    DEFAULT_MIN_VIEWS,
    DEFAULT_PRUNE_K,
    DISTORTION_MODELS,
    compare_air_water,
)
from uwrange.cli.options import (
    GLASS_INDEX,
    JOBS,
    GLASS_THICKNESS,
    PORT_DISTANCE,
    Count,
    Quantity,
    Toleranced,
    board_options,
    echo_json,
    examples,
    exclusive,
    glass_thickness_option,
    guarded,
    json_option,
    output_file,
    output_folder,
    water_index_option,
)
from uwrange.io.progress import Progress
from uwrange.optics.water import (
    SALINITY_RANGE_PSU,
    TEMPERATURE_RANGE_C,
    WATER_PRESETS,
    WAVELENGTH_RANGE_NM,
)

__all__ = ["calibrate", "refract", "calib_compare"]


@click.command(epilog=examples(
    "uwrange calibrate calib_data/water --corners 10x7 --square 22mm --medium water "
    "--water-index 1.34 -o water.yaml --report-dir report",
    "uwrange calibrate left.mp4 right.mp4 --offset 3 --board "
    "charuco:8x6,square=30mm,marker=22mm,dict=DICT_5X5_100 -o rig.yaml",
    "uwrange calibrate water/ --corners 10x7 --square 22mm --medium water --refractive "
    "--air-views air_bare/ --air-views-bare --glass-thickness 8mm+-0.5mm "
    "--port-distance 10mm+-3mm -o water.yaml"))
@guarded()
@click.argument("sources", nargs=-1, required=True, type=click.Path())
@click.option("--offset", "offset_frames", type=Quantity("a frame offset", "frames"),
              default=0.0, show_default=True,
              help="Two videos: right frame i + OFFSET shows left frame i (uwrange sync); "
                   "rounded to a whole frame.")
@click.option("--every", type=click.IntRange(1, None), default=1, show_default=True,
              help="Two videos: look at every N-th frame.")
@click.option("--max-views", type=click.IntRange(6, 500), default=40, show_default=True,
              help="Two videos: most views kept (the most different poses).")
@board_options(required=None)
@click.option("--board", default=None,
              help="A ChArUco board instead of --corners/--square (partial views are used): "
                   "charuco:SQUARESxSQUARES,square=30mm,marker=22mm,dict=DICT_5X5_100 "
                   "(squares, not corners).")
@click.option("--medium", type=click.Choice(["air", "water"]), default="air", show_default=True,
              help="Where the board images were taken.")
@click.option("--left-glob", default="left*", show_default=True)
@click.option("--right-glob", default="right*", show_default=True)
@click.option("--side-by-side", is_flag=True,
              help="Each frame holds left|right halves of one sensor (split down the middle).")
@click.option("--frame-glob", default="*", show_default=True, help="Frames for --side-by-side.")
@click.option("-o", "--output", default=DEFAULT_CALIBRATION_FILE, show_default=True,
              type=click.Path(dir_okay=False), callback=output_file, help="Calibration file to write.")
@click.option("--distortion", type=click.Choice(sorted(DISTORTION_MODELS)), default="standard",
              show_default=True, help="standard: k1 k2 p1 p2 k3; rational: + k4 k5 k6.")
@click.option("--prune-k", type=Quantity("a prune factor (times the median view error)", "",
                                          1.0, None, lo_open=True),
              default=DEFAULT_PRUNE_K, show_default=True,
              help="Drop views whose error exceeds K x the median error.")
@click.option("--no-prune", is_flag=True, help="Keep every view.")
@click.option("--min-views", type=Count("a minimum number of views", lo=3,
                                        hint="Zhang's method needs 3 views"),
              default=DEFAULT_MIN_VIEWS, show_default=True)
@water_index_option("Water index to record with a --medium water calibration.")
@click.option("--report-dir", type=click.Path(file_okay=False), default=None, callback=output_folder,
              help="Write summary.txt and PNG charts (per-view errors, coverage) here.")
@click.option("--jobs", type=JOBS, default=1, show_default=True, help="Corner detection threads.")
@click.option("--refractive", is_flag=True,
              help="With --medium water: estimate the flat ports (distance, tilt), the water "
                   "index and the extrinsics by refractive bundle adjustment (model raytrace).")
@click.option("--air-calib", type=click.Path(dir_okay=False), default=None,
              help="--refractive: in-air calibration of the rig (its lens models start the "
                   "adjustment and are held; see --air-lenses).")
@click.option("--air-lenses", type=click.Choice(["exact", "prior"]), default="exact",
              show_default=True,
              help="--refractive --air-calib: hold the file's lenses (their covariance, where "
                   "the file has one, enters every stated sd), or re-fit them with the file as "
                   "a prior (tolerances: fx, fy, cx, cy 2 px, k1 0.005, k2 and k3 0.02, p1 and "
                   "p2 0.0005) for a file made elsewhere (docs/refractive-calibration.md).")
@click.option("--air-views", type=click.Path(file_okay=False), default=None,
              help="--refractive: folder of in-air board pairs through the same ports "
                   "(adjusted jointly; lens models estimated).")
@click.option("--air-views-bare", is_flag=True,
              help="--air-views were taken with the ports off (the bare lenses): they fix the "
                   "lenses, and the lens uncertainty enters the port's.")
@click.option("--keep-air-outliers", is_flag=True,
              help="--refractive --air-views: keep the air views that reproject far worse "
                   "than the others (by default they are dropped, named in a warning, and the "
                   "adjustment repeated without them).")
@click.option("--through-port", is_flag=True,
              help="With --medium air: the views were taken through the housing's flat ports "
                   "of --glass-thickness; the plate is taken out and the file holds the bare "
                   "lenses (for refract or --air-calib).")
@click.option("--port-distance", type=Toleranced(PORT_DISTANCE), default=None,
              help="--refractive: the housing's port distance (pupil to inner glass), fixed "
                   "(10mm) or a prior with its tolerance (10mm+-3mm); estimated freely when "
                   "not given.")
@click.option("--glass-thickness", type=Toleranced(GLASS_THICKNESS), default=None,
              help="--refractive: port thickness, fixed (8mm) or a prior (8mm+-0.5mm); "
                   "estimated freely when not given. --through-port: the ports' glass (fixed).")
@click.option("--glass-index", type=Toleranced(GLASS_INDEX), default=None,
              help="Port glass index, fixed (1.49) or, with --refractive, a prior "
                   "(1.49+-0.01) [default: 1.52, fixed].")
@click.option("--check-held-out", "held_out_every", type=Count("a held-out step", lo=0),
              default=0, show_default=True,
              help="--refractive: leave every N-th water view out of the adjustment and report "
                   "how its corners reproject (0: none).")
@click.option("--no-tilt", is_flag=True, help="--refractive: assume aligned ports.")
@click.option("--accept-loose-port", is_flag=True,
              help="--refractive: write the calibration even when the views determine the "
                   "port distance only to more than 1 mm (1 sd; refused by default, with what "
                   "would determine it).")
@click.option("--corner-refine", type=click.Choice(CORNER_REFINEMENTS), default=None,
              help="Chessboard corners as detected (none), or refined by a saddle-point fit "
                   "(saddle: half the corner error on rendered and real boards; "
                   f"docs/calibration.md) [default: {DEFAULT_CORNER_REFINE}].")
@json_option("Print the JSON summary on stdout.")
def calibrate(sources, offset_frames, every, max_views, corners, square, board, medium, left_glob, right_glob, side_by_side, frame_glob,
              output, distortion, prune_k, no_prune, min_views, water_index, report_dir, jobs,
              refractive, air_calib, air_lenses, air_views, air_views_bare, keep_air_outliers,
              through_port, port_distance, glass_thickness, glass_index, held_out_every, no_tilt,
              accept_loose_port, corner_refine, as_json):
    """Stereo-calibrate from chessboard (or ChArUco) image pairs in a FOLDER, or from two videos.

    SOURCES: a folder of left/right images, or LEFT_VIDEO RIGHT_VIDEO of a board waved in
    front of the rig (frames paired by --offset; the sharp, different views are kept).

    \b
    Examples:
      uwrange calibrate pairs/ --corners 10x7 --square 22mm -o calib.yaml
      uwrange calibrate pairs/ --board charuco:9x7,square=30mm,marker=22mm,dict=DICT_5X5_100
      uwrange calibrate left.mp4 right.mp4 --offset 12.4 --corners 10x7 --square 22mm
    """
    board = _board(corners, square, board)
    if corner_refine is not None and board.__class__ is not BoardSpec:
        from uwrange.errors import InputError

        raise InputError(f"expected a chessboard (--corners/--square) with --corner-refine "
                         f"{corner_refine}, got a ChArUco --board: its corners are OpenCV's "
                         "own interpolation")
    corner_refine = corner_refine or DEFAULT_CORNER_REFINE
    if len(sources) == 2:
        _calibrate_videos(sources, offset_frames, every, max_views, board, medium, output,
                          distortion, None if no_prune else prune_k, min_views, water_index,
                          report_dir, as_json, corner_refine)
        return
    if len(sources) != 1:
        raise click.UsageError(f"expected a FOLDER or LEFT_VIDEO RIGHT_VIDEO, got "
                               f"{len(sources)} arguments")
    folder = sources[0]
    if not os.path.isdir(folder) and os.path.exists(folder):
        raise click.BadParameter(f"expected a folder of board images, got the file {folder} "
                                 "(two videos are given as LEFT_VIDEO RIGHT_VIDEO)",
                                 param_hint="SOURCES")
    refractive_flags = (refractive or air_calib or air_views or air_views_bare or no_tilt
                        or port_distance or held_out_every or keep_air_outliers
                        or accept_loose_port)
    plate_m = _through_port_glass(through_port, medium, glass_thickness, distortion,
                                  refractive_flags, glass_index)
    if (refractive_flags or through_port) and board.__class__ is not BoardSpec:
        from uwrange.errors import InputError

        raise InputError("expected a chessboard (--corners/--square) with --refractive or "
                         "--through-port, got a ChArUco --board: they take whole-board views")
    if plate_m is None and (refractive_flags or glass_thickness):
        _calibrate_refractive(folder, board, medium, left_glob, right_glob, side_by_side,
                              frame_glob, output, water_index, jobs, refractive, air_calib,
                              air_views, air_views_bare, glass_thickness, glass_index, no_tilt,
                              as_json, port_distance, air_lenses, held_out_every,
                              keep_air_outliers, corner_refine, accept_loose_port)
        return
    with Progress("detecting corners", unit="pairs") as progress:
        result = run_calibration(
            folder, board, output=output, medium=medium, left_glob=left_glob,
            right_glob=right_glob, side_by_side=side_by_side, frame_glob=frame_glob,
            distortion_model=distortion, prune_k=None if no_prune else prune_k,
            min_views=min_views, water_index=water_index, report_dir=report_dir,
            progress=progress, workers=jobs, through_port_glass_m=plate_m,
            glass_index=1.52 if glass_index is None else glass_index.value,
            corner_refine=corner_refine)
    _print_result(result, output, as_json, format_summary)


def _calibrate_videos(sources, offset_frames, every, max_views, board, medium, output,
                      distortion, prune_k, min_views, water_index, report_dir, as_json,
                      corner_refine):
    from uwrange.calib.run import run_video_calibration
    from uwrange.io.sources import source_kind

    left, right = sources
    for path in sources:
        if source_kind(path) != "video":
            raise click.BadParameter(f"expected two videos (.mp4, .avi, ...), got {path}",
                                     param_hint="SOURCES")
    with Progress("reading videos", unit="pairs") as progress:
        result, selection, _ = run_video_calibration(
            left, right, board, output=output, offset_frames=offset_frames, every=every,
            max_views=max_views, medium=medium, distortion_model=distortion, prune_k=prune_k,
            min_views=min_views, water_index=water_index, report_dir=report_dir,
            progress=progress, corner_refine=corner_refine)
    if as_json:
        echo_json({**result.summary(output), "video": selection.as_dict()}, indent=2)
    else:
        click.echo(selection.describe())
        click.echo(format_summary(result))
        click.echo(f"wrote {output}")


def _board(corners, square, board):
    """The board of ``--corners``/``--square`` or of ``--board`` (exactly one of them)."""
    from uwrange.errors import InputError

    if board is not None:
        if corners is not None or square is not None:
            raise InputError("expected --board or --corners/--square, got both; a ChArUco spec "
                             "holds its squares and their size")
        from uwrange.calib.charuco import parse_board

        return parse_board(board)
    if corners is None or square is None:
        given = "--corners only" if corners else "--square only" if square else "neither"
        raise InputError("expected --corners and --square (a chessboard) or --board charuco:... "
                         f"(a ChArUco board), got {given}")
    cols, rows = parse_corners(corners)
    return BoardSpec(cols, rows, parse_length(square))


def _through_port_glass(through_port, medium, glass_thickness, distortion, refractive_flags,
                        glass_index=None):
    """``--through-port``'s glass thickness (m), None without it; refuses what cannot go with it."""
    from uwrange.errors import InputError

    if not through_port:
        return None
    for name, prior in (("--glass-thickness", glass_thickness), ("--glass-index", glass_index)):
        if prior is not None and not prior.fixed:
            raise InputError(f"expected a plain {name} with --through-port (the plate is "
                             f"modelled as given), got a tolerance: {prior.value:g} +- "
                             f"{prior.sd:g}")
    if medium != "air" or refractive_flags:
        raise InputError("expected --through-port with --medium air and without the "
                         "--refractive options (it calibrates the bare lenses in air)")
    if glass_thickness is None:
        raise InputError("expected --glass-thickness with --through-port (the ports' glass, "
                         "e.g. 8mm, from the housing's datasheet)")
    if distortion != "standard":
        raise InputError(f"expected --distortion standard with --through-port, got "
                         f"{distortion}: the plate model holds 5 coefficients per lens")
    return glass_thickness.value


def _calibrate_refractive(folder, board, medium, left_glob, right_glob, side_by_side,
                          frame_glob, output, water_index, jobs, refractive, air_calib,
                          air_views, air_views_bare, glass_thickness, glass_index, no_tilt,
                          as_json, port_distance=None, air_lenses="exact", held_out_every=0,
                          keep_air_outliers=False, corner_refine="none",
                          accept_loose_port=False):
    # Imported here: scipy loads only for a refractive calibration.
    from uwrange.calib.priors import DEFAULT_LENS_SD, HousingPriors
    from uwrange.calib.refractive import format_refractive_summary, run_refractive_calibration
    from uwrange.errors import InputError

    if not refractive or medium != "water":
        raise InputError("expected --refractive with --medium water for --air-calib, "
                         "--air-views, --air-views-bare, --keep-air-outliers, --port-distance, "
                         "--glass-thickness, --no-tilt or --accept-loose-port, got "
                         f"{'--refractive' if refractive else 'no --refractive'} and --medium {medium}")
    if keep_air_outliers and air_views is None:
        raise InputError("expected --air-views with --keep-air-outliers (it keeps the air views "
                         "that the joint adjustment would drop), got none")
    with Progress("detecting corners", unit="pairs") as progress:
        result = run_refractive_calibration(
            folder, board, output=output, air_calib=air_calib, air_views=air_views,
            air_views_bare=air_views_bare,
            water_index=water_index,
            housing=HousingPriors(port_distance, glass_thickness, glass_index),
            air_lens_sd=DEFAULT_LENS_SD if air_lenses == "prior" else None,
            held_out_every=held_out_every, prune_air_outliers=not keep_air_outliers,
            left_glob=left_glob, right_glob=right_glob,
            side_by_side=side_by_side, frame_glob=frame_glob, estimate_tilt=not no_tilt,
            progress=progress, workers=jobs, corner_refine=corner_refine,
            accept_loose_port=accept_loose_port)
    _print_result(result, output, as_json, format_refractive_summary)


@click.command(epilog=examples(
    "uwrange refract air.yaml -o water.yaml --water-index 1.34 --port-distance 5mm "
    "--glass-thickness 8mm",
    "uwrange refract air.yaml -o water.yaml --water-model paraxial --water seawater"))
@guarded()
@exclusive(("water_index",), ("salinity", "temperature", "wavelength"), ("preset",),
           why="each sets the water index")
@click.argument("air_calib", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              callback=output_file, help="Water calibration file to write.")
@click.option("--water-model", "--model", "model", type=click.Choice(WATER_MODELS),
              default="radial", show_default=True,
              help="The air-to-water model (--model is its former name).")
@water_index_option("n_w directly.")
@click.option("--salinity", type=Quantity("a salinity", "PSU", *SALINITY_RANGE_PSU), default=None,
              help="PSU (Quan & Fry).")
@click.option("--temperature", type=Quantity("a water temperature", "degC", *TEMPERATURE_RANGE_C),
              default=None, help="degC (Quan & Fry).")
@click.option("--wavelength", type=Quantity("a wavelength", "nm", *WAVELENGTH_RANGE_NM),
              default=None, help="nm (default 540).")
@click.option("--water", "preset", type=click.Choice(sorted(WATER_PRESETS)), default=None,
              help="Water preset.")
@click.option("--port-distance", type=PORT_DISTANCE, default=None,
              help="Entrance pupil to inner glass, e.g. 10mm.")
@glass_thickness_option()
@click.option("--glass-index", type=GLASS_INDEX, default=1.52, show_default=True)
@click.option("--no-centre-shift", is_flag=True, help="Do not move the virtual centre by Delta.")
@click.option("--medium", type=click.Choice(["water", "air"]), default="water", show_default=True,
              help="air: keep the rig in air and apply only the port's plate shift.")
@json_option()
def refract(air_calib, output, model, water_index, salinity, temperature, wavelength, preset,
            port_distance, glass_thickness, glass_index, no_centre_shift, medium, as_json):
    """Derive a water calibration from an in-air one (paraxial or radial flat-port model)."""
    water = refract_file(
        air_calib, output, model=model, water_index=water_index, salinity_psu=salinity,
        temperature_c=temperature, wavelength_nm=wavelength, preset=preset,
        port_distance_m=port_distance, port_thickness_m=glass_thickness,
        glass_index=glass_index, use_centre_shift=not no_centre_shift, medium=medium)
    info = {"output": str(output), "refraction_model": water.refraction_model,
            "water_index": water.water_index, "centre_shift_m": water.centre_shift_m,
            "rectified_focal_px": water.rectified_focal_px, "baseline_m": water.baseline_m}
    if as_json:
        echo_json(info, indent=2)
    else:
        n_text = "in air" if water.water_index is None else f"n_w {water.water_index:.5f}"
        click.echo(f"wrote {output}: model {water.refraction_model}, {n_text}, "
                   f"rectified focal {water.rectified_focal_px:.1f} px, "
                   f"Delta {water.centre_shift_m * 1e3:.2f} mm")


@click.command("calib-compare", epilog=examples(
    "uwrange calib-compare air.yaml water.yaml"))
@click.argument("air_calib", type=click.Path(dir_okay=False))
@click.argument("water_calib", type=click.Path(dir_okay=False))
@json_option()
def calib_compare(air_calib, water_calib, as_json):
    """Compare an air and a water calibration of one rig (f_water/f_air, baseline change)."""
    from uwrange.errors import InputError
    from uwrange.io.sources import same_file_contents

    if same_file_contents(air_calib, water_calib):
        raise InputError(f"expected two calibration files (air, then water), got the same "
                         f"file twice (or a copy of it): {air_calib} and {water_calib}")
    cmp = compare_air_water(read_calibration(air_calib), read_calibration(water_calib))
    if as_json:
        echo_json(cmp.as_dict(), indent=2)
    else:
        click.echo(f"f_water/f_air: left {cmp.focal_ratio_left:.4f}, right {cmp.focal_ratio_right:.4f}"
                   f"; baseline {cmp.baseline_air_m * 1e3:.2f} -> {cmp.baseline_water_m * 1e3:.2f} mm"
                   f" ({cmp.baseline_change:+.2%}); (f B)_water/(f B)_air "
                   f"{cmp.focal_baseline_ratio:.4f}")


def _print_result(result, output, as_json: bool, format_text) -> None:
    """The calibration's JSON summary, or its text summary and where it was written."""
    if as_json:
        echo_json(result.summary(output), indent=2)
    else:
        click.echo(format_text(result))
        click.echo(f"wrote {output}")
