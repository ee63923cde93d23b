"""Command-line interface: a thin click group over the library.

Each command lives in its own module and is imported only when it runs (or when its own
``--help`` is asked for), so ``uwrange --help`` and ``uwrange --version`` start without
loading OpenCV or onnxruntime. Library errors (:class:`uwrange.errors.UwrangeError`) are
turned into a one-line message and the error's exit status in exactly one place,
:class:`UwrangeGroup`; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import importlib
import sys

import click

from uwrange.errors import UwrangeError

__all__ = ["main", "UwrangeGroup", "COMMANDS"]

#: Command name -> (module, attribute, one-line help shown by ``uwrange --help``), in the order
#: shown. The help line is kept here so that listing the commands imports none of them.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "calibrate": ("uwrange.cli.calibrate", "calibrate",
                  "Zhang stereo calibration from checkerboard pairs, in air or in water."),
    "refract": ("uwrange.cli.calibrate", "refract",
                "Carry an in-air calibration into water with a flat-port refraction model."),
    "calib-compare": ("uwrange.cli.calibrate", "calib_compare",
                      "Compare an air and a water calibration (the paper's f_water / f_air)."),
    "export": ("uwrange.cli.export", "export",
               "Export a calibration for ROS (camera_info), OpenCV, Middlebury or as JSON."),
    "measure": ("uwrange.cli.measure", "measure",
                "Range the target(s) of one stereo pair: rectify, segment, ROI SGBM, Z = fT/d."),
    "segment": ("uwrange.cli.segment", "segment",
                "Run the segmenter alone on images of any size: mask, overlay, blobs (JSON)."),
    "train": ("uwrange.cli.train", "train",
              "Fine-tune the segmenter on your labelled images (mask PNGs, COCO, LabelMe)."),
    "bench": ("uwrange.cli.bench", "bench",
              "Speed and accuracy against ground truth (the paper's tables)."),
    "synth": ("uwrange.cli.synth", "synth",
              "Render calibration sets and target scenes with exact ground truth."),
}


class UwrangeGroup(click.Group):
    """A click group with lazily imported commands that maps errors to one line and an exit code.

    :class:`UwrangeError` becomes ``uwrange: error: ...`` with the error's ``exit_code``; usage
    errors found by click itself (unknown option, bad choice) are printed the same way: one
    line, exit status 2.
    """

    def list_commands(self, ctx: click.Context) -> list[str]:
        return list(COMMANDS) + sorted(set(self.commands) - set(COMMANDS))

    def get_command(self, ctx: click.Context, name: str) -> click.Command | None:
        if name in self.commands:
            return self.commands[name]
        if name not in COMMANDS:
            return None
        module, attr, _ = COMMANDS[name]
        command = getattr(importlib.import_module(module), attr)
        self.add_command(command, name)
        return command

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        rows = [(name, COMMANDS[name][2]) for name in COMMANDS]
        with formatter.section("Commands"):
            formatter.write_dl(rows)

    def main(self, args=None, prog_name=None, **extra):
        try:
            return super().main(args=args, prog_name=prog_name, standalone_mode=False, **extra)
        except click.UsageError as exc:
            hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
            click.echo(f"uwrange: error: {exc.format_message()}{hint}", err=True)
            sys.exit(exc.exit_code)
        except click.exceptions.Exit as exc:
            sys.exit(exc.exit_code)
        except click.exceptions.Abort:
            click.echo("uwrange: aborted", err=True)
            sys.exit(1)
        except click.ClickException as exc:
            click.echo(f"uwrange: error: {exc.format_message()}", err=True)
            sys.exit(exc.exit_code)

    def invoke(self, ctx: click.Context):
        try:
            return super().invoke(ctx)
        except UwrangeError as exc:
            if ctx.obj and ctx.obj.get("debug"):
                raise
            click.echo(f"uwrange: error: {exc}", err=True)
            sys.exit(exc.exit_code)


def _version() -> str:
    from uwrange import __version__

    return __version__


@click.group(cls=UwrangeGroup)
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.version_option(version=_version(), prog_name="uwrange")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """uwrange: underwater stereo ranging (calibrate, refract, measure, bench, synth)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug
