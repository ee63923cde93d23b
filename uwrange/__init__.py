"""uwrange: underwater stereo ranging.

Public API re-exports only; no logic lives here.
"""

from uwrange.errors import (  # noqa: F401
    BoardNotFoundError,
    CalibrationError,
    CalibrationFileError,
    ConfigError,
    DatasetError,
    ImageError,
    InputError,
    ModelError,
    NoTargetError,
    UwrangeError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "UwrangeError",
    "InputError",
    "ConfigError",
    "ImageError",
    "BoardNotFoundError",
    "CalibrationError",
    "CalibrationFileError",
    "ModelError",
    "NoTargetError",
    "DatasetError",
]
