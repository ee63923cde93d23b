"""Options and output helpers shared by the commands, defined once.

Parsing problems become :class:`click.BadParameter` (one line naming the option, exit status 2,
through :class:`uwrange.cli.UwrangeGroup`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

__all__ = ["json_option", "echo_json", "number_list", "parse_numbers", "name_list",
           "check_output_path", "output_folder", "output_file", "water_index", "distance_m",
           "segmenter_options", "card_option", "board_options", "water_index_option",
           "glass_thickness_option", "examples", "offset_option", "resolve_offset"]


def json_option(help_text: str = "Print the result as JSON on stdout.") -> Callable:
    """The ``--json`` flag (parameter ``as_json``) of every command."""
    return click.option("--json", "as_json", is_flag=True, help=help_text)


def echo_json(doc: Any, *, indent: int | None = None) -> None:
    """Print a document as JSON (numpy values, dataclasses and paths converted; NaN as null)."""
    from uwrange.io.formats import to_jsonable

    click.echo(json.dumps(to_jsonable(doc), indent=indent))


def parse_numbers(text: str, count: int, option: str, *, integer: bool = False) -> tuple[float, ...]:
    """``"a,b,c"`` -> ``count`` finite numbers (rounded to int when ``integer``).

    Raises
    ------
    click.BadParameter
        Not ``count`` comma-separated finite numbers.
    """
    expected = f"expected {option} as {count} comma-separated numbers, got {text!r}"
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError as exc:
        raise click.BadParameter(expected) from exc
    if len(values) != count:
        raise click.BadParameter(expected)
    if not all(math.isfinite(v) for v in values):
        raise click.BadParameter(f"expected {option} as finite numbers, got {text!r}")
    return tuple(int(round(v)) for v in values) if integer else values


def number_list(count: int, *, integer: bool = False) -> Callable:
    """A click callback parsing an option's ``"a,b,..."`` value with :func:`parse_numbers`."""

    def callback(ctx: click.Context, param: click.Parameter, value: str | None):
        if value is None:
            return None
        name = max(param.opts, key=len) if param.opts else "--" + param.name.replace("_", "-")
        return parse_numbers(value, count, name, integer=integer)

    return callback


def name_list(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[str, ...] | None:
    """A click callback: ``"a, b,,c"`` -> ``("a", "b", "c")``."""
    if value is None:
        return None
    return tuple(v.strip() for v in value.split(",") if v.strip())


def check_output_path(path: str | os.PathLike, *, folder: bool, option: str) -> Path:
    """Refuse an output path that cannot be written, before any work is done.

    Parameters
    ----------
    path : str or path-like
        Where a command will write (any bytes; printed with :func:`os.fsdecode`).
    folder : bool
        True for an output folder (``--out``, ``--report-dir``), False for a file (``-o``).
    option : str
        The option's name, for the message.

    Returns
    -------
    Path

    Raises
    ------
    click.BadParameter
        The path is a file where a folder is expected (or the reverse), lies below a regular
        file, or its nearest existing folder is not writable (permissions, read-only file
        system: :func:`os.access` asks the kernel, so ``EROFS`` is seen too).

    Notes
    -----
    A check, not a guarantee (the disk can still fill up or change between now and the
    write, which the atomic writers report); it turns the common mistakes into an error
    before a calibration or a measurement has been computed for nothing.
    """
    p = Path(path)
    shown = os.fsdecode(p)
    if p.exists():
        if folder and not p.is_dir():
            raise click.BadParameter(f"expected a folder (or a new name) for {option}, got the "
                                     f"file {shown}; remove it or choose another folder")
        if not folder and p.is_dir():
            raise click.BadParameter(f"expected a file name for {option}, got the folder "
                                     f"{shown}; name a file inside it")
    anchor = p if folder and p.is_dir() else p.parent
    while not anchor.exists() and anchor != anchor.parent:
        anchor = anchor.parent
    if anchor.exists() and not anchor.is_dir():
        raise click.BadParameter(f"expected {option} below a folder, got {shown} below the file "
                                 f"{os.fsdecode(anchor)}; choose another path")
    if anchor.is_dir() and not os.access(anchor, os.W_OK | os.X_OK):
        raise click.BadParameter(f"expected a writable place for {option}, got {shown} in "
                                 f"{os.fsdecode(anchor)}, which is not writable (permissions or "
                                 "a read-only file system); choose another path")
    return p


def _output_callback(folder: bool) -> Callable:
    def callback(ctx: click.Context, param: click.Parameter, value):
        if value is None:
            return None
        name = max(param.opts, key=len) if isinstance(param, click.Option) else \
            param.human_readable_name
        checked = check_output_path(value, folder=folder, option=name)
        return checked if isinstance(value, Path) else value

    return callback


#: click callback: an output *folder* that can be created and written (see :func:`check_output_path`).
output_folder = _output_callback(True)
#: click callback: an output *file* that can be created and written (see :func:`check_output_path`).
output_file = _output_callback(False)


def water_index(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A click callback: a refractive index of water in the physical range [1.0, 1.6]."""
    from uwrange.calib.model import WATER_INDEX_RANGE

    lo, hi = WATER_INDEX_RANGE
    if value is not None and not (math.isfinite(value) and lo <= value <= hi):
        raise click.BadParameter(f"expected a water index between {lo} and {hi} (fresh water "
                                 f"1.333, sea water about 1.34), got {value:g}; a missing "
                                 "decimal point?")
    return value


def distance_m(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A click callback: a finite, positive working distance in metres."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise click.BadParameter(f"expected a positive distance in metres, got {value:g}")
    return value


# ------------------------------------------------------------------ options shared by commands
# Declared once here so that a shared option reads and behaves the same in every command.

def segmenter_options(model_help: str = "ONNX segmentation model (card next to it); default: "
                      "the bundled model.") -> Callable:
    """``--model FILE.onnx`` and ``--card FILE.yaml``: the segmenter (measure, segment)."""
    def decorate(f: Callable) -> Callable:
        f = click.option("--card", type=click.Path(path_type=Path),
                         help="The model's card (YAML) when it is not next to the model.")(f)
        return click.option("--model", type=click.Path(path_type=Path), help=model_help)(f)
    return decorate


def card_option(help_text: str = "The model's card (YAML) when it is not next to the model.") -> Callable:
    """``--card FILE.yaml`` alone (train: the card of its ``--init`` model)."""
    return click.option("--card", type=click.Path(path_type=Path), help=help_text)


def board_options(*, required: bool | None = True) -> Callable:
    """``--corners COLSxROWS`` and ``--square SIZE``: the checkerboard (calibrate, synth).

    ``required``: True, both must be given; False, the bundled board's 10x7 and 22 mm are the
    defaults; None, both default to None (another option, such as ``--board``, may say it).
    """
    if required is None:
        corners = square = dict(default=None)
    elif required:
        corners = square = dict(required=True)
    else:
        corners, square = dict(default="10x7", show_default=True), dict(default="22mm", show_default=True)

    def decorate(f: Callable) -> Callable:
        f = click.option("--square", **square,
                         help="Square side with unit: 22mm, 2.2cm, 0.022m.")(f)
        return click.option("--corners", **corners,
                            help="Inner corners COLSxROWS (not squares), e.g. 10x7.")(f)
    return decorate


def water_index_option(help_text: str) -> Callable:
    """``--water-index N``: the refractive index of water, checked by :func:`water_index`."""
    return click.option("--water-index", type=float, default=None, callback=water_index,
                        help=help_text)


def glass_thickness_option(help_text: str = "Port thickness, e.g. 8mm.") -> Callable:
    """``--glass-thickness T`` with its unit (parsed where it is used)."""
    return click.option("--glass-thickness", default=None, help=help_text)


def examples(*lines: str) -> str:
    """The epilog of a command's ``--help``: its examples, one per line, as typed.

    ``\\b`` keeps click from re-wrapping the lines.
    """
    return "\b\nExamples:\n" + "\n".join(f"  {line}" for line in lines)


def offset_option() -> Callable:
    """``--offset FRAMES|auto``: two free-running videos' offset (right frame i + offset shows
    left frame i), as ``uwrange sync`` measures it; ``auto`` measures it first."""
    def parse(ctx: click.Context, param: click.Parameter, value: str | None):
        if value is None or value == "auto":
            return value
        try:
            number = float(value)
        except ValueError:
            raise click.BadParameter(f"expected --offset as a number of frames or 'auto', got "
                                     f"{value!r}") from None
        if not math.isfinite(number):
            raise click.BadParameter(f"expected --offset as a finite number of frames, got {value!r}")
        return number
    return click.option("--offset", "offset", default=None, callback=parse,
                        help="Two free-running videos: right frame i + OFFSET shows left frame i "
                             "(uwrange sync); 'auto' measures it first. Rounded to a whole frame.")


def resolve_offset(offset: float | str | None, left, right, *, quiet: bool = False) -> int:
    """The whole-frame offset of ``--offset`` (0 when not given), measured when ``auto``.

    A fractional offset is rounded, and said so on stderr: frames are paired whole.
    """
    if offset is None:
        return 0
    if offset == "auto":
        from uwrange.sync.run import sync_videos

        if right is None:
            raise click.BadParameter("expected two videos LEFT RIGHT with --offset auto")
        result = sync_videos(left, right)
        offset = result.offset_frames
        if not quiet:
            click.echo(f"offset: right frame i + {offset:+.2f} shows left frame i "
                       f"({result.method}, confidence {result.confidence:.2f})", err=True)
    whole = int(round(offset))
    if abs(offset - whole) > 0.05 and not quiet:
        click.echo(f"uwrange: warning: --offset {offset:g} rounded to {whole} frames (pairs are "
                   "whole frames)", err=True)
    return whole
