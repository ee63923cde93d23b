"""Atomic outputs: a file (and a whole folder) appears complete or not at all.

The one place in uwrange that does temp-and-rename. Three shapes of writer:

- :func:`atomic_write` yields a binary handle (JSON, PLY, ``np.save`` to a handle, YAML text);
- :func:`atomic_path` yields a temporary *file name* for writers that only take a name
  (``cv2.FileStorage``, ``cv2.imwrite``), with the target's suffix, since those pick the
  format from it;
- :func:`atomic_folder` yields a temporary folder that is renamed into place whole (a
  rendered data set of many files).

All three put the temporary next to the target (same file system, so :func:`os.replace` is
atomic), remove it on any failure (Ctrl-C included) and leave an existing target untouched.
"""

from __future__ import annotations

import os
import secrets
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from uwrange.errors import InputError, UwrangeError

__all__ = ['atomic_write', 'atomic_path', 'atomic_folder']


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
    except UwrangeError:  # already a clean error (an ImageError is also an OSError)
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(
            f"expected to write {target}, got an OS error ({exc.strerror}); check free space "
            "and permissions"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _sibling(target: Path, kind: str, suffix: str = "") -> Path:
    """A hidden, random sibling name of ``target``: ``.<name>.<random>.<kind><suffix>``."""
    return target.with_name(f".{target.name}.{secrets.token_hex(4)}.{kind}{suffix}")


def _make_parent(target: Path) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(
            f"expected a writable output folder for {target}, got {exc.strerror}; choose another "
            "output folder"
        ) from exc


@contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary file name that is renamed onto ``path`` only if the block succeeds.

    For writers that take a file name, not a handle (``cv2.FileStorage``, ``cv2.imwrite``).

    Parameters
    ----------
    path : str or path-like
        Final file name; its folder is created if missing.

    Yields
    ------
    Path
        ``.<name>.<random>.tmp<suffix>`` in the same folder, not yet created. It keeps the
        target's last suffix (``.yaml``, ``.png``, ``.npy``) because OpenCV chooses the format
        from it and ``np.save`` appends ``.npy`` to a name without it.

    Raises
    ------
    InputError
        If the folder cannot be created, the block ends without having created the
        temporary file (a writer that failed silently), or the rename fails.

    Notes
    -----
    The file is not created in advance, so a writer that fails without raising (OpenCV
    returns ``False``) cannot leave an empty file to be renamed onto ``path``. On any exception
    inside the block the temporary file is removed, the exception is re-raised and an existing
    file at ``path`` is left untouched.
    """
    target = Path(path)
    _make_parent(target)
    tmp = _sibling(target, "tmp", target.suffix)
    try:
        yield tmp
        if not tmp.is_file():
            raise InputError(
                f"expected the writer to create {tmp} for {target}, got no file; check free "
                "space and permissions"
            )
        fd = os.open(tmp, os.O_RDONLY | getattr(os, "O_BINARY", 0))
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, target)
    except UwrangeError:  # already a clean error (an ImageError is also an OSError)
        tmp.unlink(missing_ok=True)
        raise
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(
            f"expected to write {target}, got an OS error ({exc.strerror}); check free space "
            "and permissions"
        ) from exc
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


@contextmanager
def atomic_folder(path: str | os.PathLike, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that is renamed onto ``path`` whole, only if the block succeeds.

    Parameters
    ----------
    path : str or path-like
        Final folder; its parent is created if missing.
    replace : bool, optional
        Replace an existing non-empty folder at ``path`` (it is removed only after the new one
        is complete). Without it such a folder is an error, raised before the block runs.

    Yields
    ------
    Path
        An empty ``.<name>.<random>.tmp`` folder next to ``path``, created with the usual
        permissions (``0o777`` minus the umask, like :func:`os.mkdir`).

    Raises
    ------
    InputError
        If ``path`` is a file, is a non-empty folder and ``replace`` is false, or a folder
        cannot be created or renamed.

    Notes
    -----
    With ``replace``, the old folder is first renamed aside (``.<name>.<random>.old``), the new
    one renamed in, then the old one deleted; if the second rename fails the old folder is put
    back. A failure inside the block removes the temporary folder and keeps the old one.
    """
    target = Path(path)

    def check_target() -> bool:
        """True if an (empty or, with ``replace``, any) folder is in the way."""
        if not target.exists() and not target.is_symlink():
            return False
        if not target.is_dir() or target.is_symlink():
            raise InputError(f"expected a folder (or nothing) at {target}, got a file; remove it "
                             "or choose another output folder")
        if not replace and any(target.iterdir()):
            raise InputError(f"expected an empty or new folder at {target}, got one with files; "
                             "remove it or choose another output folder")
        return True

    check_target()
    _make_parent(target)
    tmp = _sibling(target, "tmp")
    try:
        os.mkdir(tmp, 0o777)
    except OSError as exc:
        raise InputError(
            f"expected a writable output folder for {target}, got {exc.strerror}; choose another "
            "output folder"
        ) from exc
    try:
        yield tmp
        if check_target():
            old = _sibling(target, "old")
            os.replace(target, old)
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old, target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except UwrangeError:  # already a clean error (an ImageError is also an OSError)
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    except OSError as exc:
        shutil.rmtree(tmp, ignore_errors=True)
        raise InputError(
            f"expected to write the folder {target}, got an OS error ({exc.strerror}); check "
            "free space and permissions"
        ) from exc
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
