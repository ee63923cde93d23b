"""Every command's --help ends with examples, and every option an example uses exists.

The examples are what a newcomer copies first: an option renamed in the code but not in its
example would fail on the first try.
"""

import shlex

import click
import pytest

from uwrange.cli import COMMANDS, main


def _commands():
    for name in COMMANDS:
        cmd = main.get_command(click.Context(main), name)
        if isinstance(cmd, click.Group):
            yield name, cmd
            for sub_name, sub in cmd.commands.items():
                yield f"{name} {sub_name}", sub
        else:
            yield name, cmd


@pytest.mark.parametrize("name, command", list(_commands()), ids=lambda x: x if isinstance(x, str) else "")
def test_help_ends_with_examples_that_use_real_options(name, command):
    epilog = command.epilog or ""
    assert "Examples:" in epilog, f"uwrange {name} --help has no examples"
    lines = [ln.strip() for ln in epilog.splitlines() if ln.strip().startswith("uwrange ")]
    assert 1 <= len(lines) <= 3
    for line in lines:
        words = shlex.split(line)
        assert " ".join(words[1:1 + len(name.split())]) == name, line
        used = command
        if isinstance(command, click.Group):  # a group's examples name its subcommands
            used = command.commands[words[1 + len(name.split())]]
        known = {opt for p in used.params for opt in (*p.opts, *p.secondary_opts)}
        unknown = [w for w in words if w.startswith("-") and w not in known]
        assert not unknown, f"{line}: no such option {unknown}"
