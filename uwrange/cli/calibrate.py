"""``uwrange calibrate``, ``uwrange refract`` and ``uwrange calib-compare``: thin click commands.

Each parses its options, calls one library function and prints; errors are turned into one
line and exit status 2 by :class:`uwrange.cli.UwrangeGroup`.
"""

from __future__ import annotations

import click

from uwrange.calib.board import BoardSpec, parse_corners, parse_length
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
    board_options,
    echo_json,
    examples,
    glass_thickness_option,
    json_option,
    output_file,
    output_folder,
    water_index_option,
)
from uwrange.io.progress import Progress
from uwrange.optics.water import WATER_PRESETS

__all__ = ["calibrate", "refract", "calib_compare"]


@click.command(epilog=examples(
    "uwrange calibrate calib_data/water --corners 10x7 --square 22mm --medium water "
    "--water-index 1.34 -o water.yaml --report-dir report",
    "uwrange calibrate calib_data/air --corners 10x7 --square 22mm -o air.yaml"))
@click.argument("folder", type=click.Path(file_okay=False))
@board_options()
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
@click.option("--prune-k", type=float, default=DEFAULT_PRUNE_K, show_default=True,
              help="Drop views whose error exceeds K x the median error.")
@click.option("--no-prune", is_flag=True, help="Keep every view.")
@click.option("--min-views", type=int, default=DEFAULT_MIN_VIEWS, show_default=True)
@water_index_option("Water index to record with a --medium water calibration.")
@click.option("--report-dir", type=click.Path(file_okay=False), default=None, callback=output_folder,
              help="Write summary.txt and PNG charts (per-view errors, coverage) here.")
@click.option("--jobs", type=int, default=1, show_default=True, help="Corner detection threads.")
@click.option("--refractive", is_flag=True,
              help="With --medium water: estimate the flat ports (distance, tilt), the water "
                   "index and the extrinsics by refractive bundle adjustment (model raytrace).")
@click.option("--air-calib", type=click.Path(dir_okay=False), default=None,
              help="--refractive: in-air calibration of the rig (its lens models are kept).")
@click.option("--air-views", type=click.Path(file_okay=False), default=None,
              help="--refractive: folder of in-air board pairs through the same ports "
                   "(adjusted jointly; lens models estimated).")
@click.option("--air-views-bare", is_flag=True,
              help="--air-views were taken with the ports off (the bare lenses): they fix the "
                   "lenses, and the lens uncertainty enters the port's.")
@click.option("--through-port", is_flag=True,
              help="With --medium air: the views were taken through the housing's flat ports "
                   "of --glass-thickness; the plate is taken out and the file holds the bare "
                   "lenses (for refract or --air-calib).")
@glass_thickness_option("--refractive: port thickness, e.g. 8mm (estimated when not given); "
                        "--through-port: the ports' glass.")
@click.option("--glass-index", type=float, default=1.52, show_default=True,
              help="--refractive: port glass index.")
@click.option("--no-tilt", is_flag=True, help="--refractive: assume aligned ports.")
@json_option("Print the JSON summary on stdout.")
def calibrate(folder, corners, square, medium, left_glob, right_glob, side_by_side, frame_glob,
              output, distortion, prune_k, no_prune, min_views, water_index, report_dir, jobs,
              refractive, air_calib, air_views, air_views_bare, through_port, glass_thickness,
              glass_index, no_tilt, as_json):
    """Stereo-calibrate from chessboard image pairs in FOLDER."""
    cols, rows = parse_corners(corners)
    board = BoardSpec(cols, rows, parse_length(square))
    refractive_flags = refractive or air_calib or air_views or air_views_bare or no_tilt
    plate_m = _through_port_glass(through_port, medium, glass_thickness, distortion,
                                  refractive_flags)
    if plate_m is None and (refractive_flags or glass_thickness):
        _calibrate_refractive(folder, board, medium, left_glob, right_glob, side_by_side,
                              frame_glob, output, water_index, jobs, refractive, air_calib,
                              air_views, air_views_bare, glass_thickness, glass_index, no_tilt,
                              as_json)
        return
    with Progress("detecting corners", unit="pairs") as progress:
        result = run_calibration(
            folder, board, output=output, medium=medium, left_glob=left_glob,
            right_glob=right_glob, side_by_side=side_by_side, frame_glob=frame_glob,
            distortion_model=distortion, prune_k=None if no_prune else prune_k,
            min_views=min_views, water_index=water_index, report_dir=report_dir,
            progress=progress, workers=jobs, through_port_glass_m=plate_m,
            glass_index=glass_index)
    _print_result(result, output, as_json, format_summary)


def _through_port_glass(through_port, medium, glass_thickness, distortion, refractive_flags):
    """``--through-port``'s glass thickness (m), None without it; refuses what cannot go with it."""
    from uwrange.errors import InputError

    if not through_port:
        return None
    if medium != "air" or refractive_flags:
        raise InputError("expected --through-port with --medium air and without the "
                         "--refractive options (it calibrates the bare lenses in air)")
    if glass_thickness is None:
        raise InputError("expected --glass-thickness with --through-port (the ports' glass, "
                         "e.g. 8mm, from the housing's datasheet)")
    if distortion != "standard":
        raise InputError(f"expected --distortion standard with --through-port, got "
                         f"{distortion}: the plate model holds 5 coefficients per lens")
    return parse_length(glass_thickness)


def _calibrate_refractive(folder, board, medium, left_glob, right_glob, side_by_side,
                          frame_glob, output, water_index, jobs, refractive, air_calib,
                          air_views, air_views_bare, glass_thickness, glass_index, no_tilt,
                          as_json):
    # Imported here: scipy loads only for a refractive calibration.
    from uwrange.calib.refractive import format_refractive_summary, run_refractive_calibration
    from uwrange.errors import InputError

    if not refractive or medium != "water":
        raise InputError("expected --refractive with --medium water for --air-calib, "
                         "--air-views, --air-views-bare, --glass-thickness or --no-tilt, got "
                         f"{'--refractive' if refractive else 'no --refractive'} and --medium {medium}")
    with Progress("detecting corners", unit="pairs") as progress:
        result = run_refractive_calibration(
            folder, board, output=output, air_calib=air_calib, air_views=air_views,
            air_views_bare=air_views_bare,
            water_index=water_index,
            glass_thickness_m=None if glass_thickness is None else parse_length(glass_thickness),
            glass_index=glass_index, left_glob=left_glob, right_glob=right_glob,
            side_by_side=side_by_side, frame_glob=frame_glob, estimate_tilt=not no_tilt,
            progress=progress, workers=jobs)
    _print_result(result, output, as_json, format_refractive_summary)


@click.command(epilog=examples(
    "uwrange refract air.yaml -o water.yaml --water-index 1.34 --port-distance 5mm "
    "--glass-thickness 8mm",
    "uwrange refract air.yaml -o water.yaml --water-model paraxial --water seawater"))
@click.argument("air_calib", type=click.Path(dir_okay=False))
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              callback=output_file, help="Water calibration file to write.")
@click.option("--water-model", "--model", "model", type=click.Choice(WATER_MODELS),
              default="radial", show_default=True,
              help="The air-to-water model (--model is its former name).")
@water_index_option("n_w directly.")
@click.option("--salinity", type=float, default=None, help="PSU (Quan & Fry).")
@click.option("--temperature", type=float, default=None, help="degC (Quan & Fry).")
@click.option("--wavelength", type=float, default=None, help="nm (default 540).")
@click.option("--water", "preset", type=click.Choice(sorted(WATER_PRESETS)), default=None,
              help="Water preset.")
@click.option("--port-distance", default=None, help="Entrance pupil to inner glass, e.g. 10mm.")
@glass_thickness_option()
@click.option("--glass-index", type=float, default=1.52, show_default=True)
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
        port_distance_m=None if port_distance is None else parse_length(port_distance),
        port_thickness_m=None if glass_thickness is None else parse_length(glass_thickness),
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
