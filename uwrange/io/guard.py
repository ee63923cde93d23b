"""The one guard of every writer: an output never destroys an input or a file the run did not make.

Two rules, checked by the atomic writers (:mod:`uwrange.io.atomic`) before they create or
rename anything, so that every command inherits them:

1. **No output is an input of the same run.** An output file is compared with every input by
   its resolved path *and* by ``(st_dev, st_ino)``, so a hard link or a second name of the same
   file is caught too; a folder that would be replaced whole may not hold an input. This holds
   even with ``--force``: replacing what the run is reading is never what was asked.
2. **No writer replaces or removes a file it did not create in this run**, unless the user
   asked for it (``--force``; :func:`run` with ``force=True``).

A *run* is one command line (the commands' shared :func:`uwrange.cli.options.guarded`
wrapper runs each inside :func:`run`) or a ``with guard.run():`` block of a library caller. Outside a run the guard does nothing: a library call that names an existing file
replaces it, as :func:`open` does, because the caller asked for that path. Inputs are noted
where they enter: every path argument of a command, and every file the one image reader
(:mod:`uwrange.io.images`) and the calibration reader open.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field

from uwrange.errors import InputError

__all__ = ["run", "note_input", "note_inputs", "claim_file", "claim_folder",
           "may_replace", "forced", "inputs"]


@dataclass
class _Run:
    """What one run has read and written (resolved paths and file identities)."""

    force: bool = False
    input_paths: dict[str, str] = field(default_factory=dict)  # resolved -> as given
    input_ids: dict[tuple[int, int], str] = field(default_factory=dict)  # (dev, ino) -> as given
    created: set[str] = field(default_factory=set)  # resolved paths this run wrote
    folders: set[str] = field(default_factory=set)  # folders this run made whole


_lock = threading.Lock()
_current: _Run | None = None  # None: no run, the guard is off (library calls)


def _resolved(path: str | os.PathLike) -> str:
    return os.path.realpath(os.path.abspath(os.fspath(path)))


def _shown(path: str | os.PathLike) -> str:
    return os.fsdecode(os.fspath(path))


@contextmanager
def run(*, force: bool = False) -> Iterator[None]:
    """A run: ``with guard.run(): write_scene(...)`` (each command line is one).

    Parameters
    ----------
    force : bool, optional
        The user asked to replace existing outputs (``--force``). Inputs stay protected.

    Notes
    -----
    The previous state (another run, or none) is restored afterwards.
    """
    global _current
    with _lock:
        previous, _current = _current, _Run(force=bool(force))
    try:
        yield
    finally:
        with _lock:
            _current = previous


def forced() -> bool:
    """True when existing outputs may be replaced (``--force``, or no run)."""
    return _current is None or _current.force


def inputs() -> list[str]:
    """The inputs noted in the current run, as given (for messages and tests)."""
    return [] if _current is None else sorted(set(_current.input_paths.values()))


def note_input(path: str | os.PathLike) -> None:
    """Record ``path`` as an input of the current run (missing paths are ignored).

    A folder is recorded as itself (a folder output may not replace it); its files are
    recorded as they are read.
    """
    if _current is None:
        return
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return
    shown = _shown(path)
    with _lock:
        _current.input_paths[_resolved(path)] = shown
        _current.input_ids[(st.st_dev, st.st_ino)] = shown


def note_inputs(paths: Iterable[str | os.PathLike]) -> None:
    """:func:`note_input` for each path; for a folder, also each file directly inside it (a
    folder given as an input is read by its files: calibration views, a sequence's frames)."""
    for p in paths:
        note_input(p)
        if _current is not None and os.path.isdir(p):
            try:
                with os.scandir(p) as entries:
                    for entry in entries:
                        if entry.is_file():
                            note_input(entry.path)
            except OSError:  # unreadable: the command's own reader says so
                pass


def _input_named(path: str | os.PathLike) -> str | None:
    """The input that ``path`` is (same resolved name, or same device and inode), if any."""
    found = _current.input_paths.get(_resolved(path))
    if found is not None:
        return found
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return _current.input_ids.get((st.st_dev, st.st_ino))


def may_replace(path: str | os.PathLike) -> bool:
    """True if the existing ``path`` may be replaced: the run wrote it, ``--force``, or no run."""
    if _current is None or _current.force:
        return True
    resolved = _resolved(path)
    if resolved in _current.created:
        return True
    return any(resolved.startswith(f.rstrip(os.sep) + os.sep) for f in _current.folders)


def _refuse_input(path: str | os.PathLike, source: str) -> None:
    same = "" if _resolved(source) == _resolved(path) else f" (the same file as {source})"
    raise InputError(f"expected an output path that is not an input of this run, got "
                     f"{_shown(path)}{same}, which this run reads; choose another output "
                     "path (--force does not replace inputs)")


def claim_file(path: str | os.PathLike) -> None:
    """Check that the current run may write the file ``path``, and record it as its own.

    Parameters
    ----------
    path : str or path-like
        The final name of a file about to be written (not a temporary).

    Raises
    ------
    InputError
        ``path`` is an input of this run (``--force`` or not), or an existing file this run
        did not write and ``--force`` was not given.
    """
    if _current is None:
        return
    source = _input_named(path)
    if source is not None:
        _refuse_input(path, source)
    exists = os.path.lexists(path)
    if exists and not may_replace(path):
        raise InputError(f"expected a new output file, got the existing {_shown(path)}, which "
                         "this run did not write; add --force to replace it, or choose another "
                         "output path")
    with _lock:
        _current.created.add(_resolved(path))


def _has_entries(folder: str | os.PathLike) -> bool:
    with os.scandir(folder) as entries:
        return any(True for _ in entries)


def claim_folder(path: str | os.PathLike) -> None:
    """Check that the current run may replace the whole folder ``path``, and record it.

    Raises
    ------
    InputError
        ``path`` is, or holds, an input of this run; or it holds files this run did not write
        and ``--force`` was not given.
    """
    if _current is None:
        return
    root = _resolved(path)
    for resolved, shown in list(_current.input_paths.items()):
        if resolved == root or resolved.startswith(root.rstrip(os.sep) + os.sep):
            _refuse_input(path, shown)
    source = _input_named(path)
    if source is not None:
        _refuse_input(path, source)
    if os.path.isdir(path) and not os.path.islink(path) and _has_entries(path) \
            and not may_replace(path):
        raise InputError(f"expected an empty or new folder at {_shown(path)}, got one with "
                         "files this run did not write; add --force to replace it, or choose "
                         "another output folder")
    with _lock:
        _current.created.add(root)
        _current.folders.add(root)
