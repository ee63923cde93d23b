"""Options and output helpers shared by the commands, defined once.

Parsing problems become :class:`click.BadParameter` (one line naming the option, exit status 2,
through :class:`uwrange.cli.UwrangeGroup`).
"""

from __future__ import annotations

import functools
import json
import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import click

from uwrange.calib.model import WATER_INDEX_RANGE

__all__ = ["json_option", "echo_json", "number_list", "parse_numbers",
           "check_output_path", "output_folder", "output_file", "WATER_INDEX", "DISTANCE",
           "guarded", "path_roles", "distance_m", "water_index", "name_list", "Quantity",
           "Length", "Count", "NameList", "exclusive",
           "option_table", "JOBS", "GLASS_THICKNESS", "PORT_DISTANCE", "GLASS_INDEX",
           "Toleranced",
           "segmenter_options", "card_option", "board_options", "water_index_option",
           "glass_thickness_option", "examples", "offset_option", "resolve_offset", "frame_selection_options",
           "working_range_options"]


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

    callback.output_kind = "folder" if folder else "file"  # read by path_roles
    return callback


#: click callback: an output *folder* that can be created and written (see :func:`check_output_path`).
output_folder = _output_callback(True)
#: click callback: an output *file* that can be created and written (see :func:`check_output_path`).
output_file = _output_callback(False)


def path_roles(command: click.Command, params: dict) -> tuple[list, list]:
    """The input and the output paths among a command's parsed parameters.

    A :class:`click.Path` parameter is an output when its callback is :data:`output_folder`
    or :data:`output_file`, else an input.

    Returns
    -------
    inputs : list of path
        The values given (``multiple``/``nargs`` values flattened; ``None`` left out).
    outputs : list of (path, str)
        Each output value with its kind, ``"file"`` or ``"folder"``.
    """
    inputs, outputs = [], []
    for param in command.params:
        if not isinstance(param.type, click.Path) or params.get(param.name) is None:
            continue
        value = params[param.name]
        values = list(value) if isinstance(value, (tuple, list)) else [value]
        kind = getattr(param.callback, "output_kind", None)
        if kind is None:
            inputs.extend(values)
        else:
            outputs.extend((v, kind) for v in values)
    return inputs, outputs


def guarded(*, whole_folder: bool = False) -> Callable:
    """Add ``--force`` to a command that writes, and start its run's output guard.

    The command runs inside a run of :mod:`uwrange.io.guard` (ended when it returns): every input path
    argument is noted, and each output file (``-o``) is checked at once: not an input, and not
    an existing file unless ``--force``. The atomic writers check every file again as it is
    written (the names a folder receives are known only then).

    Parameters
    ----------
    whole_folder : bool, optional
        The command's output folder is written whole (``synth``): it is checked at once too
        (not an input, holds no input, empty or new unless ``--force``).

    Raises
    ------
    InputError
        At the start of the command, from :func:`uwrange.io.guard.claim_file` or
        :func:`~uwrange.io.guard.claim_folder`.
    """

    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args, force: bool = False, **kwargs):
            from uwrange.io import guard

            ctx = click.get_current_context()
            inputs, outputs = path_roles(ctx.command, ctx.params)
            with guard.run(force=force):
                guard.note_inputs(inputs)
                for out, kind in outputs:
                    if kind == "file":
                        guard.claim_file(out)
                    elif whole_folder:
                        guard.claim_folder(out)
                return fn(*args, **kwargs)

        wrapper.guarded = True  # read by the tests that enumerate the writing commands
        return click.option(
            "--force", is_flag=True,
            help="Replace output files that already exist (never this run's inputs).")(wrapper)

    return decorate


def _fmt(v: float) -> str:
    return f"{v:g}"


class Quantity(click.ParamType):
    """A finite number with a unit and a range, checked where it enters (one-line error).

    Parameters
    ----------
    what : str
        What the number is, for messages (``"a prune factor"``).
    unit : str
        Its unit as the user types it (``"m"``, ``"x the median"``, ``""``).
    lo, hi : float, optional
        Bounds (``None``: unbounded).
    lo_open, hi_open : bool, optional
        Exclude the bound itself.
    hint : str, optional
        The likely mistake, appended to the message (``"a unit slip: mm given as m?"``).

    Notes
    -----
    NaN and infinities are refused as not finite (``float("nan") <= 1`` is False, so a range
    test alone lets a NaN through).
    """

    name = "number"
    integer = False

    def __init__(self, what: str, unit: str = "", lo: float | None = None,
                 hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
                 hint: str = "") -> None:
        self.what, self.unit, self.lo, self.hi = what, unit, lo, hi
        self.lo_open, self.hi_open, self.hint = lo_open, hi_open, hint

    def range_text(self) -> str:
        """The accepted range in words: ``"> 1"``, ``"in [0.001, 0.5] m"``."""
        u = f" {self.unit}" if self.unit else ""
        if self.lo is not None and self.hi is not None:
            return (f"in {'(' if self.lo_open else '['}{_fmt(self.lo)}, {_fmt(self.hi)}"
                    f"{')' if self.hi_open else ']'}{u}")
        if self.lo is not None:
            return f"{'>' if self.lo_open else '>='} {_fmt(self.lo)}{u}"
        if self.hi is not None:
            return f"{'<' if self.hi_open else '<='} {_fmt(self.hi)}{u}"
        return f"(finite, in {self.unit})" if self.unit else "(finite)"

    def _number(self, value: Any, param, ctx) -> float:
        try:
            number = float(value)
        except (TypeError, ValueError):
            self.fail(f"expected {self.what} as a number {self.range_text()}, got {value!r}",
                      param, ctx)
        if self.integer and math.isfinite(number) and number != int(number):
            self.fail(f"expected {self.what} as a whole number, got {value!r}", param, ctx)
        return number

    def convert(self, value: Any, param, ctx):
        if value is None:
            return None
        number = value if isinstance(value, (int, float)) and not isinstance(value, bool) \
            else self._number(value, param, ctx)
        self.check(number, param, ctx, shown=value)
        return int(number) if self.integer else float(number)

    def check(self, number: float, param=None, ctx=None, *, shown: Any = None) -> None:
        """Fail (``click.BadParameter``) unless ``number`` is finite and in the range."""
        shown = number if shown is None else shown
        if not math.isfinite(number):
            self.fail(f"expected {self.what} as a finite number {self.range_text()}, got "
                      f"{shown!r}", param, ctx)
        low = self.lo is not None and (number <= self.lo if self.lo_open else number < self.lo)
        high = self.hi is not None and (number >= self.hi if self.hi_open else number > self.hi)
        if low or high:
            hint = f"; {self.hint}" if self.hint else ""
            self.fail(f"expected {self.what} {self.range_text()}, got {shown}{hint}", param, ctx)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.what!r}, {self.range_text()!r})"


class Count(Quantity):
    """A whole number in a range (``--jobs``, ``--min-views``): :class:`Quantity` for ints."""

    name = "integer"
    integer = True


class Length(Quantity):
    """A length typed with its unit (``8mm``, ``1.2cm``, ``0.01m``), converted to metres and
    checked against a range in metres (:func:`uwrange.calib.board.parse_length`)."""

    name = "length"

    def __init__(self, what: str, lo_m: float | None = None, hi_m: float | None = None, *,
                 hint: str = "") -> None:
        super().__init__(what, "m", lo_m, hi_m, lo_open=lo_m == 0, hint=hint)

    def range_text(self) -> str:
        def mm(v):
            return f"{v * 1e3:g} mm"

        if self.lo is not None and self.hi is not None:
            return f"{'above' if self.lo_open else 'from'} {mm(self.lo)} to {mm(self.hi)}"
        if self.hi is not None:
            return f"up to {mm(self.hi)}"
        return "a positive length"

    def convert(self, value: Any, param, ctx):
        from uwrange.calib.board import parse_length
        from uwrange.errors import InputError

        if value is None or isinstance(value, float):
            return value
        try:
            metres = parse_length(str(value))
        except InputError as exc:
            self.fail(str(exc), param, ctx)
        self.check(metres, param, ctx, shown=value)
        return metres


class Toleranced(Quantity):
    """A quantity of type ``base`` with an optional tolerance, ``10mm+-3mm`` (also ``+/-``,
    ``±``): a :class:`uwrange.calib.priors.Prior`, held fixed when no tolerance is typed."""

    def __init__(self, base: Quantity) -> None:
        super().__init__(base.what, base.unit, base.lo, base.hi, lo_open=base.lo_open,
                         hi_open=base.hi_open, hint=base.hint)
        self.base = base
        self.name = f"{base.name}[+-tolerance]"

    def range_text(self) -> str:
        return f"{self.base.range_text()}, optionally +- a positive tolerance"

    def convert(self, value: Any, param, ctx):
        from uwrange.calib.priors import Prior, parse_prior
        from uwrange.errors import InputError

        if value is None or isinstance(value, Prior):
            return value
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return Prior(self.base.convert(value, param, ctx))

        def value_part(text):
            return self.base.convert(text, param, ctx)

        def sd_part(text):
            if isinstance(self.base, Length):
                from uwrange.calib.board import parse_length

                return parse_length(text)
            number = self.base._number(text, param, ctx)
            if not (math.isfinite(number) and number > 0):
                raise InputError(f"expected a positive finite tolerance, got {text!r}")
            return number

        try:
            return parse_prior(str(value), value_part, sd_part)
        except InputError as exc:
            self.fail(f"{exc} (for {self.what}: a value such as {self.base.range_text()}, "
                      "optionally +- its tolerance)", param, ctx)


class NameList(click.ParamType):
    """Comma-separated names, each one of ``choices`` (``--modes sgbm3way,bm``)."""

    name = "names"

    def __init__(self, choices, what: str) -> None:
        self.choices, self.what = tuple(choices), what

    def range_text(self) -> str:
        return "comma-separated, each of " + ", ".join(self.choices)

    def convert(self, value: Any, param, ctx):
        if isinstance(value, tuple):
            return value
        names = tuple(v.strip() for v in str(value).split(",") if v.strip())
        bad = [n for n in names if n not in self.choices]
        if not names or bad:
            self.fail(f"expected {self.what} among {', '.join(self.choices)}, got "
                      f"{', '.join(map(repr, bad)) if bad else 'none'}", param, ctx)
        return names


def exclusive(*groups: tuple[str, ...], why: str) -> Callable:
    """Refuse, before the command runs, options of more than one group given together.

    Parameters
    ----------
    *groups : tuple of str
        Parameter names; the options of one group go together, two groups exclude each other
        (``("water_index",), ("salinity", "temperature", "wavelength"), ("preset",)``).
    why : str
        What they all set, for the message (``"each sets the water index"``).

    Raises
    ------
    click.UsageError
        Options of two groups given on the command line (defaults do not count).
    """

    def decorate(fn: Callable) -> Callable:
        @functools.wraps(fn)
        def wrapper(*args, **kwargs):
            ctx = click.get_current_context()
            names = {p.name: max(p.opts, key=len) for p in ctx.command.params if p.opts}
            given = [[n for n in g if ctx.get_parameter_source(n)
                      not in (None, click.core.ParameterSource.DEFAULT)] for g in groups]
            used = [g for g in given if g]
            if len(used) > 1:
                shown = " and ".join("/".join(names.get(n, n) for n in g) for g in used)
                raise click.UsageError(f"expected one of {shown}, got both: {why}, so one would "
                                       "be ignored", ctx)
            return fn(*args, **kwargs)

        wrapper.exclusive_groups = getattr(fn, "exclusive_groups", ()) + ((groups, why),)
        return wrapper

    return decorate


def _type_text(param: click.Parameter) -> tuple[str, str]:
    """(type, accepted values) of a parameter, in words, for the table of options."""
    t = _CALLBACK_TYPES.get(param.callback, param.type)
    if isinstance(t, Quantity):
        return type(t).__name__.lower(), t.range_text()
    if isinstance(t, NameList):
        return "names", t.range_text()
    if isinstance(t, click.Choice):
        return "choice", ", ".join(map(str, t.choices))
    if isinstance(t, (click.IntRange, click.FloatRange)):
        return t.name, t._describe_range()
    if isinstance(t, click.Path):
        kind = getattr(param.callback, "output_kind", None)
        return ("output " + kind) if kind else "input path", ""
    if param.is_flag if isinstance(param, click.Option) else False:
        return "flag", ""
    return t.name, ""


def option_table() -> str:
    """The Markdown table of every command's options: type, accepted values, check.

    Generated from :data:`uwrange.cli.COMMANDS` and the parameters' types, so
    ``docs/errors.md`` cannot drift from the code (``tests/test_options.py``).

    Returns
    -------
    str
        One row per option with a checked type (numbers, lengths, choices, paths).
    """
    import importlib

    from uwrange.cli import COMMANDS

    rows = ["| command | option | type | accepted | refused with |", "|---|---|---|---|---|"]

    def walk(name: str, command: click.Command) -> None:
        if isinstance(command, click.Group):
            for sub_name, sub in sorted(command.commands.items()):
                walk(f"{name} {sub_name}", sub)
            return
        for param in command.params:
            kind, accepted = _type_text(param)
            if kind in ("text", "boolean", "flag") and not accepted:
                continue
            opt = max(param.opts, key=len) if isinstance(param, click.Option) else \
                param.human_readable_name
            if isinstance(_CALLBACK_TYPES.get(param.callback, param.type), Quantity):
                t = _CALLBACK_TYPES.get(param.callback, param.type)
                check = f"expected {t.what} {t.range_text()}" + (f"; {t.hint}" if t.hint else "")
            elif kind.startswith("output"):
                check = "an input of the run; an existing file without --force"
            elif isinstance(param.type, (click.Choice, NameList)):
                check = "a name not in the list"
            elif isinstance(param.type, (click.IntRange, click.FloatRange)):
                check = "a value out of range"
            elif kind == "input path":
                check = "never written by the run (an output naming it is refused)"
            else:
                check = ("not an " if kind[:1] in "aeiou" else "not a ") + kind
            rows.append(f"| {name} | `{opt}` | {kind} | {accepted.replace('|', '/')} | "
                        f"{check} |")
        for groups, why in getattr(command.callback, "exclusive_groups", ()):
            names = {p.name: max(p.opts, key=len) for p in command.params if p.opts}
            shown = " / ".join("+".join(f"`{names[n]}`" for n in g) for g in groups)
            rows.append(f"| {name} | {shown} | exclusive | one group | {why} |")

    for name, (module, attr, _) in COMMANDS.items():
        walk(name, getattr(importlib.import_module(module), attr))
    return "\n".join(rows) + "\n"


#: Shared types of quantities several commands take (one definition, one message).
JOBS = Count("a number of workers", lo=1, hi=256)
GLASS_THICKNESS = Length("a port glass thickness", 0.0, 0.05,
                         hint="a unit slip? flat ports are a few mm to a few cm thick (8mm)")
PORT_DISTANCE = Length("a port distance (entrance pupil to the inner glass)", 0.0, 0.5,
                       hint="a unit slip? a port sits mm to cm in front of the lens (10mm, not "
                            "10m)")
#: The calibration model's own range of n_w (uwrange.calib.model.WATER_INDEX_RANGE).
WATER_INDEX = Quantity("a water index", "", *WATER_INDEX_RANGE,
                       hint="fresh water 1.333, sea water about 1.34; a missing decimal point?")
DISTANCE = Quantity("a positive distance", "m", 0.0, None, lo_open=True)
GLASS_INDEX = Quantity("a port glass index", "", 1.3, 2.0,
                       hint="acrylic 1.49, BK7 1.52, sapphire 1.77")


def distance_m(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A click callback for options declared ``type=float``: :data:`DISTANCE`'s check."""
    return None if value is None else DISTANCE.convert(value, param, ctx)


def water_index(ctx: click.Context, param: click.Parameter, value: float | None) -> float | None:
    """A click callback for options declared ``type=float``: :data:`WATER_INDEX`'s check."""
    return None if value is None else WATER_INDEX.convert(value, param, ctx)


def name_list(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[str, ...] | None:
    """A click callback: ``"a, b,,c"`` -> ``("a", "b", "c")`` (names not checked: use
    :class:`NameList` where the names form a closed set)."""
    if value is None:
        return None
    return tuple(v.strip() for v in value.split(",") if v.strip())


#: Callbacks that check a plain float like a type (for the table of options).
_CALLBACK_TYPES = {distance_m: DISTANCE, water_index: WATER_INDEX}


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
    """``--water-index N``: the refractive index of water, of type :data:`WATER_INDEX`."""
    return click.option("--water-index", type=WATER_INDEX, default=None, help=help_text)


def glass_thickness_option(help_text: str = "Port thickness, e.g. 8mm.") -> Callable:
    """``--glass-thickness T`` with its unit, of type :data:`GLASS_THICKNESS` (metres)."""
    return click.option("--glass-thickness", type=GLASS_THICKNESS, default=None,
                        help=help_text)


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


def frame_selection_options() -> Callable:
    """``--every N``, ``--start F|Ts`` and ``--stop F|Ts``: which frames of a sequence
    (measure, check, view), as :func:`uwrange.io.sources.open_source` takes them."""
    def decorate(f: Callable) -> Callable:
        f = click.option("--stop", help="Sequences: stop before this frame index or time "
                                        "(12.5s).")(f)
        f = click.option("--start", help="Sequences: first frame index, or time in seconds "
                                         "for videos (12.5s).")(f)
        return click.option("--every", type=Count("a frame step", lo=1), default=1,
                            show_default=True, help="Sequences: keep every N-th frame.")(f)
    return decorate


def working_range_options(search: str = "") -> Callable:
    """``--min-distance`` and ``--max-distance`` (metres, :data:`DISTANCE`): the working range,
    default the run config's (measure, length, points, view). ``search`` says what the range
    is searched for, in the help."""
    from uwrange.pipeline.config import RunConfig

    lo, hi = RunConfig.min_distance_m, RunConfig.max_distance_m

    def decorate(f: Callable) -> Callable:
        f = click.option("--max-distance", type=DISTANCE,
                         help=f"Farthest working distance, m (default: the run config's, else "
                              f"{hi:g}).")(f)
        return click.option("--min-distance", type=DISTANCE,
                            help=f"Nearest working distance, m{search} (default: the run "
                                 f"config's, else {lo:g}).")(f)
    return decorate
