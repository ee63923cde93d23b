"""Options and output helpers shared by the commands, defined once.

Parsing problems become :class:`click.BadParameter` (one line naming the option, exit status 2,
through :class:`uwrange.cli.UwrangeGroup`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import click

__all__ = ["json_option", "echo_json", "number_list", "parse_numbers", "name_list"]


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
        return parse_numbers(value, count, "--" + param.name.replace("_", "-"), integer=integer)

    return callback


def name_list(ctx: click.Context, param: click.Parameter, value: str | None) -> tuple[str, ...] | None:
    """A click callback: ``"a, b,,c"`` -> ``("a", "b", "c")``."""
    if value is None:
        return None
    return tuple(v.strip() for v in value.split(",") if v.strip())
