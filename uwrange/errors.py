"""The uwrange error family.

Every error the library raises on bad input derives from :class:`UwrangeError`, so the
command line can turn it into one clean line with exit status ``exit_code`` (2 by default)
in exactly one place (:mod:`uwrange.cli`). Each subclass also derives from the matching
built-in (``ValueError`` or ``OSError``) so Python callers can catch what they expect.

Messages follow the pattern "expected X, got Y" and, where possible, say what to do.

Exit statuses (``docs/errors.md``): 0 done, 1 ran but found nothing (:class:`NoTargetError`,
:class:`NoSignalError`),
2 bad input (every other :class:`UwrangeError`, click usage errors), 3 the environment failed
(:class:`EnvironmentFault`: disk full, read-only file system, no permission, out of memory,
standard output closed) or an internal error, 130 interrupted.
"""

from __future__ import annotations

import errno as _errno
import os as _os

__all__ = [
    "UwrangeError",
    "InputError",
    "ImageError",
    "BoardNotFoundError",
    "CalibrationError",
    "CalibrationFileError",
    "ModelError",
    "NoTargetError",
    "NoSignalError",
    "DatasetError",
    "ConfigError",
    "EnvironmentFault",
    "os_error",
]


class UwrangeError(Exception):
    """Base class of all uwrange errors; ``exit_code`` is what the CLI exits with."""

    exit_code: int = 2


class InputError(UwrangeError, ValueError):
    """An argument or option has an invalid value (shape, range, unit, ...)."""


class ConfigError(UwrangeError, ValueError):
    """A run configuration (YAML or options) is invalid or incomplete."""


class ImageError(UwrangeError, OSError):
    """An image file is missing, unreadable or has the wrong size."""


class BoardNotFoundError(UwrangeError, ValueError):
    """The calibration board was not detected where it was required."""


class CalibrationError(UwrangeError, ValueError):
    """Calibration could not be computed from the given views."""


class CalibrationFileError(UwrangeError, ValueError):
    """A calibration file is missing, truncated, of another version or lacks keys."""


class ModelError(UwrangeError, ValueError):
    """A segmentation model or its model card is missing, corrupt or inconsistent."""


class NoTargetError(UwrangeError):
    """No target of the requested class was found (exit status 1: a result, not misuse)."""

    exit_code = 1


class NoSignalError(UwrangeError):
    """Two streams share no signal to synchronise them by (exit status 1: a result, not misuse)."""

    exit_code = 1


class DatasetError(UwrangeError, ValueError):
    """A dataset folder has missing files or an unknown layout."""


class EnvironmentFault(UwrangeError, OSError):
    """The machine, not the input, stopped the run: disk full, read-only file system, no
    permission, out of memory, standard output closed (exit status 3)."""

    exit_code = 3


#: errno values that name a bad *choice of path* by the user (exit 2), not a fault of the
#: machine (exit 3).
_PATH_ERRNOS = frozenset(getattr(_errno, n) for n in
                         ("ENOTDIR", "EISDIR", "ENAMETOOLONG", "EEXIST", "ENOENT", "ELOOP")
                         if hasattr(_errno, n))
_ADVICE = {
    "ENOSPC": "free some space or write elsewhere",
    "EDQUOT": "free some space (disk quota) or write elsewhere",
    "EROFS": "the file system is read-only: write elsewhere",
    "EACCES": "check the permissions or write elsewhere",
    "EPERM": "check the permissions or write elsewhere",
    "EMFILE": "too many open files: raise the limit (ulimit -n)",
}


def os_error(exc: OSError, doing: str, path: str | _os.PathLike | None = None) -> UwrangeError:
    """The uwrange error for an :class:`OSError` met while ``doing`` something with ``path``.

    Parameters
    ----------
    exc : OSError
        What the OS said.
    doing : str
        A verb phrase: ``"writing"``, ``"reading"``, ``"creating the folder"``.
    path : str or path-like, optional
        The file concerned (any bytes; printed with :func:`os.fsdecode`).

    Returns
    -------
    UwrangeError
        :class:`InputError` when the path itself is wrong (not a folder, a folder, too
        long, missing), else :class:`EnvironmentFault`: one line, e.g. ``"no space left on
        device writing out/depth.png; free some space or write elsewhere"``.
    """
    what = (exc.strerror or type(exc).__name__).rstrip(".")
    what = what[:1].lower() + what[1:]
    where = f" {_os.fsdecode(path)}" if path is not None else ""
    name = _errno.errorcode.get(exc.errno or -1, "")
    if exc.errno in _PATH_ERRNOS:
        if exc.errno == _errno.EEXIST:
            what = "a file is in the way"
        return InputError(f"expected to write{where}, got {what}: not a writable output path; "
                          "choose another path")
    return EnvironmentFault(f"{what} {doing}{where}; "
                            f"{_ADVICE.get(name, 'check the disk and the path')}")
