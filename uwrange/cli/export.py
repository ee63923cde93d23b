"""``uwrange export CALIB --to ros|opencv|middlebury|json [-o DIR]``: a thin click command."""

from __future__ import annotations

import click

from uwrange.calib.foreign import EXPORT_FORMATS
from uwrange.cli.options import examples, output_folder

__all__ = ["export"]


@click.command("export", epilog=examples(
    "uwrange export water.yaml --to ros -o ros_info",
    "uwrange export water.yaml --to opencv -o opencv_files"))
@click.argument("calib", type=click.Path(dir_okay=False))
@click.option("--to", "to", required=True, type=click.Choice(EXPORT_FORMATS),
              help="ros: left.yaml + right.yaml camera_info; opencv: intrinsics.yml + "
                   "extrinsics.yml (stereo_calib layout); middlebury: calib.txt of the "
                   "rectified pair; json: calibration.json (every field).")
@click.option("-o", "--output-dir", default=".", show_default=True,
              type=click.Path(file_okay=False), callback=output_folder,
              help="Folder to write into (created).")
def export(calib, to, output_dir):
    """Export the calibration file CALIB in another tool's format."""
    from uwrange.calib.file import read_calibration
    from uwrange.calib.foreign import export_calibration

    for path in export_calibration(read_calibration(calib), to, output_dir):
        click.echo(f"wrote {path}")
