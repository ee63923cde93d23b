"""Atomic outputs: a file (and a whole folder) appears complete or not at all.

The one place in uwrange that does temp-and-rename. Three shapes of writer:

- :func:`atomic_write` yields a binary handle (JSON, PLY, ``np.save`` to a handle, YAML text);
- :func:`atomic_path` yields a temporary *file name* for writers that only take a name
  (``cv2.FileStorage``, ``cv2.imwrite``), with the target's suffix, since those pick the
  format from it;
- :func:`atomic_folder` yields a temporary folder that is renamed into place whole (a
  rendered data set of many files);
- :func:`atomic_update` yields a temporary folder whose files join an output folder together
  (``measure --out``): other files already there are kept, a lock keeps a second run out.

All four put the temporary next to the target (same file system, so :func:`os.replace` is
atomic), remove it on any failure (Ctrl-C included) and leave an existing target untouched.
Each asks the run's guard (:mod:`uwrange.io.guard`) first: no output replaces an input of
the same run, nor a file the run did not write unless ``--force`` was given.
"""

from __future__ import annotations

import os
import secrets
import shutil
import signal
import socket
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO

from uwrange.errors import InputError, UwrangeError, os_error
from uwrange.io import guard

__all__ = ['atomic_write', 'atomic_path', 'atomic_folder', 'atomic_update', 'link_or_copy']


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
        If the path is wrong (a file where a folder is expected, a name too long), is an input
        of this run, or is an existing file this run did not write (without ``--force``;
        :func:`uwrange.io.guard.claim_file`).
    EnvironmentFault
        If the machine refuses the write (disk full, read-only file system, permissions):
        ``"no space left on device writing out/x.png; ..."`` (exit status 3).

    Notes
    -----
    On any exception inside the block the temporary file is removed, the exception is
    re-raised and an existing file at ``path`` is left untouched.
    """
    target = Path(path)
    guard.claim_file(target)
    tmp = target.with_name(f".{target.name}.{secrets.token_hex(4)}.tmp")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        # 0o666 minus the umask, like open(); mkstemp would make the file private (0o600).
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666)
    except OSError as exc:
        raise os_error(exc, "creating", target) from exc
    with _removed_on_failure(tmp, target, "writing"):
        with os.fdopen(fd, "wb") as handle:
            yield handle
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, target)



@contextmanager
def _removed_on_failure(tmp: Path, target: Path, doing: str) -> Iterator[None]:
    """Remove the temporary file or folder ``tmp`` when the block fails, and turn an OS error
    into one clean error about ``target`` (:func:`uwrange.errors.os_error`)."""
    try:
        yield
    except BaseException as exc:
        if tmp.is_dir() and not tmp.is_symlink():
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and not isinstance(exc, UwrangeError):
            raise os_error(exc, doing, target) from exc
        raise  # already a clean error (an ImageError is also an OSError), or not an OS error


def _sibling(target: Path, kind: str, suffix: str = "") -> Path:
    """A hidden, random sibling name of ``target``: ``.<name>.<random>.<kind><suffix>``."""
    return target.with_name(f".{target.name}.{secrets.token_hex(4)}.{kind}{suffix}")


def _make_parent(target: Path) -> None:
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        err = os_error(exc, "creating the folder", target.parent)
        if isinstance(err, InputError):  # a file in the way, a name too long: the user's path
            err = InputError(f"expected a writable output folder for {os.fsdecode(target)}, got "
                             f"{(exc.strerror or 'an error').lower()} creating "
                             f"{os.fsdecode(target.parent)}; choose another output folder")
        raise err from exc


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
        If the path is wrong, is an input of this run or an existing file this run did not
        write (without ``--force``), or the block ends without having created the temporary
        file (a writer that failed silently).
    EnvironmentFault
        If the machine refuses the write or the rename (disk full, read-only, permissions).

    Notes
    -----
    The file is not created in advance, so a writer that fails without raising (OpenCV
    returns ``False``) cannot leave an empty file to be renamed onto ``path``. On any exception
    inside the block the temporary file is removed, the exception is re-raised and an existing
    file at ``path`` is left untouched.
    """
    target = Path(path)
    guard.claim_file(target)
    _make_parent(target)
    tmp = _sibling(target, "tmp", target.suffix)
    with _removed_on_failure(tmp, target, "writing"):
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


@contextmanager
def atomic_folder(path: str | os.PathLike, *, replace: bool = False) -> Iterator[Path]:
    """Yield a temporary folder that is renamed onto ``path`` whole, only if the block succeeds.

    Parameters
    ----------
    path : str or path-like
        Final folder; its parent is created if missing.
    replace : bool, optional
        Replace an existing non-empty folder at ``path`` (it is removed only after the new one
        is complete), when the run's guard allows it too: this run wrote it, or ``--force``
        (:func:`uwrange.io.guard.claim_folder`). Without it such a folder is an error, raised
        before the block runs.

    Yields
    ------
    Path
        An empty ``.<name>.<random>.tmp`` folder next to ``path``, created with the usual
        permissions (``0o777`` minus the umask, like :func:`os.mkdir`).

    Raises
    ------
    InputError
        If ``path`` is a file, is or holds an input of this run, is a non-empty folder the
        run may not replace, or a folder cannot be created or renamed.

    Notes
    -----
    When replacing, the old folder is first renamed aside (``.<name>.<random>.old``), the new
    one renamed in, then the old one deleted; if the second rename fails the old folder is put
    back. A failure inside the block removes the temporary folder and keeps the old one.
    """
    target = Path(path)

    def check_target() -> bool:
        """True if a folder the run may replace is in the way."""
        if not target.exists() and not target.is_symlink():
            return False
        if not target.is_dir() or target.is_symlink():
            raise InputError(f"expected a folder (or nothing) at {target}, got a file; remove it "
                             "or choose another output folder")
        if not replace and any(target.iterdir()):
            raise InputError(f"expected an empty or new folder at {target}, got one with files; "
                             "remove it or choose another output folder")
        guard.claim_folder(target)
        return True

    if not check_target():
        guard.claim_folder(target)
    _make_parent(target)
    tmp = _sibling(target, "tmp")
    try:
        os.mkdir(tmp, 0o777)
    except OSError as exc:
        raise os_error(exc, "creating a folder next to", target) from exc
    with _removed_on_failure(tmp, target, "writing the folder"):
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


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):  # someone else's process, or cannot tell: alive
        return True
    return True


def _take_lock(lock: Path, target: Path) -> None:
    """Create ``lock`` exclusively (``O_EXCL``), taking over one left by a dead process."""
    me = f"{socket.gethostname()} {os.getpid()}\n".encode()
    for _ in range(2):
        try:
            fd = os.open(lock, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        except FileExistsError:
            try:
                host, pid = lock.read_text(errors="replace").split()
                stale = host == socket.gethostname() and not _pid_alive(int(pid))
            except (OSError, ValueError):
                stale = False
            if not stale:
                raise InputError(
                    f"expected no other run writing into {os.fsdecode(target)}, got its lock "
                    f"{os.fsdecode(lock)}; wait for that run to finish, choose another --out "
                    "folder, or remove the lock if no uwrange run is active") from None
            lock.unlink(missing_ok=True)  # its process is gone (killed): take the folder over
            continue
        except OSError as exc:
            raise os_error(exc, "creating the lock", lock) from exc
        with os.fdopen(fd, "wb") as handle:
            handle.write(me)
        return
    raise InputError(f"expected to lock {os.fsdecode(target)}, got {os.fsdecode(lock)} "
                     "re-created by another run; try again")


class _SignalsHeld:
    """Hold SIGINT and SIGTERM while a few renames run, so that a set is never half moved.

    The signals are delivered (and act) as soon as the block ends. Only the main thread of a
    POSIX process can do this; elsewhere the renames run unprotected (they take microseconds).
    """

    def __enter__(self):
        self._held = (hasattr(signal, "pthread_sigmask")
                      and threading.current_thread() is threading.main_thread())
        if self._held:
            self._old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT, signal.SIGTERM})
        return self

    def __exit__(self, *exc):
        if self._held:
            signal.pthread_sigmask(signal.SIG_SETMASK, self._old)
        return False


def _claim_into(src: Path, dst: Path) -> None:
    """Ask the guard for every file that moving ``src`` into ``dst`` would create or replace,
    before anything moves (a refusal leaves ``dst`` as it was)."""
    for entry in src.iterdir():
        dest = dst / entry.name
        if entry.is_dir() and not entry.is_symlink() and dest.is_dir():
            _claim_into(entry, dest)
        elif entry.is_dir() and not entry.is_symlink():
            guard.claim_folder(dest)
        else:
            guard.claim_file(dest)


def _move_into(src: Path, dst: Path, last: tuple[str, ...]) -> None:
    """Move every entry of ``src`` into the existing folder ``dst``; names in ``last`` last."""
    entries = sorted(src.iterdir(), key=lambda e: (e.name in last, last.index(e.name)
                                                   if e.name in last else 0, e.name))
    for entry in entries:
        dest = dst / entry.name
        if entry.is_dir() and not entry.is_symlink() and dest.is_dir():
            _move_into(entry, dest, last)
            continue
        if dest.is_dir() and not dest.is_symlink():
            raise InputError(f"expected to write the file {os.fsdecode(dest)}, got a folder of "
                             "that name; remove it or choose another output folder")
        os.replace(entry, dest)


@contextmanager
def atomic_update(path: str | os.PathLike, *, last: tuple[str, ...] = ("result.json",)
                  ) -> Iterator[Path]:
    """Yield a temporary folder whose files join the folder ``path`` together, or not at all.

    Parameters
    ----------
    path : str or path-like
        The output folder (created if missing). Files already in it that the block does not
        write are kept: the user asked for these outputs, not for the folder to be emptied.
    last : tuple of str, optional
        Names moved in after all others (``result.json``: its presence means the set is
        complete).

    Yields
    ------
    Path
        An empty ``.<name>.<random>.tmp`` folder next to ``path`` to write every file into.

    Raises
    ------
    InputError
        ``path`` is a file, another run holds its lock ``.<name>.lock`` (next to it), or a
        file of the set would replace an input of this run, or an existing file this run did
        not write (without ``--force``; :mod:`uwrange.io.guard`).
    EnvironmentFault
        The disk is full, the file system read-only, ... (through the writers, or moving).

    Notes
    -----
    A new or empty folder is replaced by the temporary one in one :func:`os.rename`. Into a
    folder with files, each file is moved with :func:`os.replace` (atomic per file) while
    SIGINT and SIGTERM are held, ``last`` at the end. The lock is made with ``O_EXCL`` and
    records host and pid, so that one left by a killed run (SIGKILL, power loss) is taken
    over instead of blocking the folder forever. On any failure (Ctrl-C included) the
    temporary folder is removed and ``path`` is as it was.
    """
    target = Path(path)
    if not target.name:  # "." or "/": name the lock and the temporary after the real folder
        target = Path(os.path.abspath(target))
    if target.exists() and not target.is_dir():
        raise InputError(f"expected a folder (or nothing) at {os.fsdecode(target)}, got a file; "
                         "remove it or choose another output folder")
    _make_parent(target)
    lock = target.with_name(f".{target.name}.lock")
    _take_lock(lock, target)
    try:
        tmp = _sibling(target, "tmp")
        try:
            os.mkdir(tmp, 0o777)
        except OSError as exc:
            raise os_error(exc, "creating a folder next to", target) from exc
        try:
            yield tmp
            _claim_into(tmp, target)
            with _SignalsHeld():
                if not target.exists():
                    os.rename(tmp, target)
                elif not any(target.iterdir()):
                    os.rename(tmp, target)  # POSIX renames a folder onto an empty one
                else:
                    _move_into(tmp, target, tuple(last))
                    os.rmdir(tmp)
        except UwrangeError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            # messages name the final file, not the temporary folder the user never sees
            text = str(exc).replace(os.fsdecode(tmp), os.fsdecode(target))
            raise type(exc)(text) from exc
        except OSError as exc:
            shutil.rmtree(tmp, ignore_errors=True)
            where = os.fsdecode(exc.filename or target).replace(os.fsdecode(tmp),
                                                                 os.fsdecode(target))
            raise os_error(exc, "writing", where) from exc
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    finally:
        lock.unlink(missing_ok=True)


def link_or_copy(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    """``dst`` as a hard link to ``src`` where the file system allows one, else a copy (a
    folder of frames made from files that already exist, without doubling the disk used)."""
    try:
        os.link(src, dst)
    except OSError:
        shutil.copyfile(src, dst)
