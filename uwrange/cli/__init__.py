"""Command-line interface: a thin click group over the library.

Each command group lives in its own module and is registered here. Library errors
(:class:`uwrange.errors.UwrangeError`) are turned into a one-line message and the error's
exit status in exactly one place, :class:`UwrangeGroup`; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import sys

import click

from uwrange.errors import UwrangeError

__all__ = ["main", "UwrangeGroup"]


class UwrangeGroup(click.Group):
    """A click group that maps :class:`UwrangeError` to ``uwrange: error: ...`` and an exit code.

    Usage errors found by click itself (unknown option, bad choice) are printed the same way:
    one line, exit status 2.
    """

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


@click.group(cls=UwrangeGroup)
@click.option("--debug", is_flag=True, help="Show full tracebacks instead of one-line errors.")
@click.version_option(package_name="uwrange")
@click.pass_context
def main(ctx: click.Context, debug: bool) -> None:
    """uwrange: underwater stereo ranging (calibrate, refract, measure, bench, synth)."""
    ctx.ensure_object(dict)
    ctx.obj["debug"] = debug


def _register() -> None:
    """Attach every command module; each defines one click command or group."""
    # One line per command module, in the order shown by --help.
    from uwrange.cli import synth_cmd
    from uwrange.cli import calibrate_cmd
    from uwrange.cli import measure_cmd
    from uwrange.cli import bench_cmd

    main.add_command(synth_cmd.synth)
    main.add_command(measure_cmd.measure)
    main.add_command(bench_cmd.bench)
    main.add_command(calibrate_cmd.calibrate); main.add_command(calibrate_cmd.refract); main.add_command(calibrate_cmd.calib_compare)  # noqa: E702


_register()
