"""Command-line interface: a thin click group over the library.

Each command lives in its own module and is imported only when it runs (or when its own
``--help`` is asked for), so ``uwrange --help`` and ``uwrange --version`` start without
loading OpenCV or onnxruntime. Library errors (:class:`uwrange.errors.UwrangeError`) are
turned into a one-line message and the error's exit status in exactly one place,
:class:`UwrangeGroup`; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import importlib
import io
import os
import signal
import sys
import threading
import traceback

import click

from uwrange.errors import UwrangeError, os_error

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
    "import": ("uwrange.cli.imports", "import_",
               "Import a calibration from DLT, MATLAB, Kalibr, ROS camera_info or OpenCV files."),
    "check": ("uwrange.cli.check", "check",
              "Does a calibration still fit the rig? Vertical residual of features in footage."),
    "calib-diff": ("uwrange.cli.check", "calib_diff",
                   "Projection and depth difference of two calibrations (before/after), chart."),
    "sync": ("uwrange.cli.sync", "sync",
             "Time offset of two free-running videos (flash, sound, image), its drift, checked."),
    "measure": ("uwrange.cli.measure", "measure",
                "Range the targets of a stereo pair or a sequence: rectify, segment, ROI SGBM, Z = fT/d."),
    "length": ("uwrange.cli.points", "length",
               "Lengths between left-image points (right points found), with 95 % intervals and the field's rules."),
    "points": ("uwrange.cli.points", "points",
               "3D points of left-image pixels (right points found or given), with 95 % intervals."),
    "segment": ("uwrange.cli.segment", "segment",
                "Run the segmenter alone on images of any size: mask, overlay, blobs (JSON)."),
    "train": ("uwrange.cli.train", "train",
              "Fine-tune the segmenter on your labelled images (mask PNGs, COCO, LabelMe)."),
    "bench": ("uwrange.cli.bench", "bench",
              "Speed and accuracy against ground truth (the paper's tables)."),
    "synth": ("uwrange.cli.synth", "synth",
              "Render calibration sets and target scenes with exact ground truth."),
    "view": ("uwrange.cli.view", "view",
             "Measure points and lengths by clicking, in a local web page (token-protected)."),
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
        """Run the command line; every exception ends here as one line and an exit status.

        0 done; 1 ran but found nothing (:class:`~uwrange.errors.NoTargetError`); 2 bad input
        (:class:`~uwrange.errors.UwrangeError`, click usage); 3 the environment failed
        (:class:`~uwrange.errors.EnvironmentFault`, any other :class:`OSError`,
        :class:`MemoryError`, standard output full or closed) or an internal error (any other
        exception: a bug, reported with its type); 130 interrupted (Ctrl-C or SIGTERM).
        ``uwrange --debug CMD`` prints the traceback before the line. ``docs/errors.md``.
        """
        argv = list(sys.argv[1:] if args is None else args)
        debug = _wants_debug(argv)
        _tolerant_streams()
        restore = _sigterm_as_interrupt()
        try:
            rv = super().main(args=argv, prog_name=prog_name, standalone_mode=False, **extra)
            code = rv if isinstance(rv, int) and not isinstance(rv, bool) else 0
            try:  # a full or closed stdout must fail here, not at interpreter exit
                sys.stdout.flush()
            except OSError as exc:
                raise _StdoutFault(exc) from exc
        except SystemExit:
            # click turns a broken pipe on stdout into a silent exit 1 and wraps stdout
            if type(sys.stdout).__name__ == "_PacifyFlushWrapper":
                click.echo("uwrange: error: could not write to standard output (broken pipe); "
                           "read all of it, or redirect it to a file", err=True)
                sys.exit(3)
            _flush_quietly()
            raise
        except BaseException as exc:  # the one boundary: every failure becomes one line
            if isinstance(exc, OSError) and _raised_writing_stdout(exc):
                exc = _StdoutFault(exc)
            code, message = _describe(exc)
            if message is None:
                raise
            if debug:
                traceback.print_exc()
            _flush_quietly()
            click.echo(f"uwrange: {message}", err=True)
        finally:
            restore()
        sys.exit(code)


def _wants_debug(argv: list[str]) -> bool:
    """``--debug`` among the group's options (before the command name)."""
    for token in argv:
        if token == "--debug":
            return True
        if not token.startswith("-"):
            return False
    return False


def _tolerant_streams() -> None:
    """Let text with undecodable file-name bytes reach the terminal instead of raising.

    Paths given as bytes that are not UTF-8 arrive as lone surrogates (PEP 383); with
    ``surrogateescape`` a UTF-8 stdout writes the original bytes back, exactly as the shell
    showed the name (``ls`` does the same); other encodings get a visible ``\\udcXX``.
    """
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is None:
            continue
        utf8 = (getattr(stream, "encoding", "") or "").lower().replace("-", "") == "utf8"
        try:
            reconfigure(errors="surrogateescape" if utf8 and stream is sys.stdout
                        else "backslashreplace")
        except (ValueError, OSError):  # a closed or detached stream: nothing to protect
            pass


def _sigterm_as_interrupt():
    """SIGTERM raises KeyboardInterrupt (atomic writers clean up, exit 130); returns the undo."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def interrupt(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    try:
        previous = signal.signal(signal.SIGTERM, interrupt)
    except (ValueError, OSError):
        return lambda: None
    return lambda: signal.signal(signal.SIGTERM, previous)


def _stdout_broken() -> OSError | None:
    """The error that flushing stdout gives, if it gives one (full device, closed pipe)."""
    try:
        sys.stdout.flush()
    except OSError as exc:
        return exc
    except ValueError:  # closed
        return None
    return None


def _silence_stdout() -> None:
    """Point stdout at /dev/null so that the interpreter's final flush does not fail again."""
    try:
        fd = sys.stdout.fileno()
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, fd)
        os.close(devnull)
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        pass


def _flush_quietly() -> None:
    if _stdout_broken() is not None:
        _silence_stdout()


class _StdoutFault(Exception):
    """Writing standard output failed (full device, closed pipe)."""

    def __init__(self, cause: OSError) -> None:
        super().__init__(cause.strerror or type(cause).__name__)


def _raised_writing_stdout(exc: OSError) -> bool:
    """True if ``exc`` came from a write of ``click.echo`` to stdout (not to a file)."""
    tb = exc.__traceback__
    while tb is not None:
        frame = tb.tb_frame
        if frame.f_code.co_name == "echo" and frame.f_locals.get("file") in (
                sys.stdout, sys.__stdout__) and frame.f_locals.get("err") is not True:
            return True
        tb = tb.tb_next
    return False


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def _describe(exc: BaseException) -> tuple[int, str | None]:
    """Exit status and the message (without ``uwrange: ``) of an exception; None re-raises."""
    if isinstance(exc, click.UsageError):
        hint = f" (see '{exc.ctx.command_path} --help')" if exc.ctx is not None else ""
        return exc.exit_code, f"error: {exc.format_message()}{hint}"
    if isinstance(exc, (click.exceptions.Abort, KeyboardInterrupt)):
        return 130, "interrupted; no output was left half-written"
    if isinstance(exc, click.ClickException):
        return exc.exit_code, f"error: {exc.format_message()}"
    if isinstance(exc, UwrangeError):
        return exc.exit_code, f"error: {exc}"
    if isinstance(exc, _StdoutFault):
        _silence_stdout()
        return 3, (f"error: could not write to standard output ({str(exc).lower()}); "
                   "redirect it to a file with free space, or read all of it")
    if isinstance(exc, OSError):
        return 3, f"error: {os_error(exc, 'at', exc.filename)}"
    if isinstance(exc, MemoryError):
        return 3, ("error: out of memory; use smaller images, a smaller --max-distance/"
                   "--min-distance range, or a machine with more memory")
    if isinstance(exc, Exception):
        return 3, (f"error: internal error: {type(exc).__name__}: {_one_line(exc)} "
                   "(run with --debug for the traceback, and please report it)")
    return 0, None  # SystemExit and GeneratorExit: not failures of ours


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
