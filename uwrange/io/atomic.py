"""Atomic outputs: a file (and a whole folder) appears complete or not at all.
"""

from __future__ import annotations

import os
import secrets
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from uwrange.errors import InputError

__all__ = ['atomic_write']


@contextmanager
def atomic_write(path: str | os.PathLike) -> Iterator[IO[bytes]]:
    """Open a binary file that appears at ``path`` only if the ``with`` block succeeds.

    Parameters
    ----------
    path : str or path-like
        Final file name; its folder is created if missing.

    Yields
    ------
    file object
        Opened for binary writing on a temporary file ``.<name>.<random>.tmp`` in the same
        folder (same file system, so the final :func:`os.replace` is atomic).

    Raises
    ------
    InputError
        If the folder cannot be created or the file cannot be written (permissions, a file
        where a folder is expected, disk full).

    Notes
    -----
    On any exception inside the block the temporary file is removed, the exception is
    re-raised and an existing file at ``path`` is left untouched.
    """
    target = Path(path)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        # 0o666 minus the umask, like open(); mkstemp would make the file private (0o600).
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise InputError(
            f"expected a writable output path, got {target} ({exc.strerror}); choose another "
            "output folder"
        ) from exc
    try:
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(
            f"expected to write {target}, got an OS error ({exc.strerror}); check free space "
            "and permissions"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
