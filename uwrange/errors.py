"""The uwrange error family.

Every error the library raises on bad input derives from :class:`UwrangeError`, so the
command line can turn it into one clean line with exit status ``exit_code`` (2 by default)
in exactly one place (:mod:`uwrange.cli`). Each subclass also derives from the matching
built-in (``ValueError`` or ``OSError``) so Python callers can catch what they expect.

Messages follow the pattern "expected X, got Y" and, where possible, say what to do.
"""

from __future__ import annotations

__all__ = [
    "UwrangeError",
    "InputError",
    "ImageError",
    "BoardNotFoundError",
    "CalibrationError",
    "CalibrationFileError",
    "ModelError",
    "NoTargetError",
    "DatasetError",
    "ConfigError",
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


class DatasetError(UwrangeError, ValueError):
    """A dataset folder has missing files or an unknown layout."""
