"""``uwrange import FILE... --from FORMAT -o calib.yaml``: a thin click command."""

from __future__ import annotations

import click

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.calib.imports import IMPORT_FORMATS
from uwrange.calib.imports.dlt import DLT_ORIGINS
from uwrange.cli.options import echo_json, json_option, output_file

__all__ = ["import_"]


@click.command("import", epilog="""\b
Examples:
  uwrange import camchain-stereo.yaml --from kalibr -o calib.yaml
  uwrange import dlt_coefficients.csv --from dlt --image-size 1920x1080 -o calib.yaml""")
@click.argument("files", nargs=-1, required=True, type=click.Path())
@click.option("--from", "fmt", required=True, type=click.Choice(list(IMPORT_FORMATS)),
              help="; ".join(f"{k}: {v}" for k, v in IMPORT_FORMATS.items()) + ".")
@click.option("-o", "--output", required=True, type=click.Path(dir_okay=False),
              callback=output_file,
              help=f"uwrange calibration file to write (named, so that no "
                   f"{DEFAULT_CALIBRATION_FILE} is replaced unasked).")
@click.option("--image-size", default=None, metavar="WxH",
              help="Image size in px (dlt and opencv files do not hold it; checked against the "
                   "others).")
@click.option("--unit", default=None,
              help="Length unit of the file: mm, cm, m, or one unit as a length (24.5mm: a "
                   "board square). Default m; matlab: its WorldUnits.")
@click.option("--origin", type=click.Choice(DLT_ORIGINS), default="lower-left",
              show_default=True,
              help="dlt: pixel convention (lower-left: DLTdv and Argus, 1-based, v up; "
                   "upper-left: 1-based, v down; opencv: 0-based, v down).")
@click.option("--cameras", default=None,
              help="dlt: the two camera columns (1,2); kalibr: two camera keys (cam0,cam1).")
@json_option()
def import_(files, fmt, output, image_size, unit, origin, cameras, as_json):
    """Read a calibration made by another tool and write it as a uwrange calibration."""
    from uwrange.calib.file import write_calibration
    from uwrange.calib.imports import import_calibration
    from uwrange.calib.imports.rig import parse_image_size, parse_unit

    cams = None
    if cameras is not None:
        parts = tuple(c.strip() for c in cameras.split(","))
        if len(parts) != 2 or not all(parts):
            raise click.BadParameter(f"expected two cameras as A,B, got {cameras!r}",
                                     param_hint="--cameras")
        if fmt == "dlt":
            if not all(c.isdigit() for c in parts):
                raise click.BadParameter(f"expected two column numbers as 1,2, got {cameras!r}",
                                         param_hint="--cameras")
            parts = tuple(int(c) for c in parts)
        cams = parts
    result = import_calibration(list(files), fmt, image_size=parse_image_size(image_size),
                                unit_m=parse_unit(unit), origin=origin, cameras=cams)
    path = write_calibration(result.calibration, output)
    c = result.calibration
    if as_json:
        echo_json({"output": str(path), "format": fmt, "image_size": list(c.image_size),
                   "baseline_m": c.baseline_m, "focal_px": c.rectified_focal_px,
                   "notes": list(result.notes)})
        return
    for note in result.notes:
        click.echo(f"note: {note}")
    click.echo(f"wrote {path} ({c.image_size[0]}x{c.image_size[1]} px, baseline "
               f"{1e3 * c.baseline_m:.2f} mm, rectified f {c.rectified_focal_px:.1f} px)")
