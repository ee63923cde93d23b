"""uwrange: underwater stereo ranging.

Public API re-exports only; no logic lives here. Typical use::

    from uwrange import Pipeline, RunConfig, measure
    pipe = Pipeline("water_calib.yaml", RunConfig(min_distance_m=0.3, max_distance_m=3.0))
    result = measure("left.png", "right.png", pipe)
    print(result.targets[0].depth_m, result.targets[0].uncertainty_m)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.2.0"

#: Public name -> module that defines it. Imported on first access (PEP 562), so that
#: ``import uwrange`` (and the CLI's start-up) loads neither OpenCV nor onnxruntime.
_EXPORTS: dict[str, str] = {
    **{name: "uwrange.errors" for name in (
        "UwrangeError", "InputError", "ConfigError", "ImageError", "BoardNotFoundError",
        "CalibrationError", "CalibrationFileError", "ModelError", "NoTargetError", "DatasetError")},
    "run_calibration": "uwrange.calib.run",
    "StereoCalibration": "uwrange.calib.model",
    "read_calibration": "uwrange.calib.file",
    "write_calibration": "uwrange.calib.file",
    "RunConfig": "uwrange.pipeline.config",
    "load_run_config": "uwrange.pipeline.config",
    "Pipeline": "uwrange.pipeline.run",
    "RoiSource": "uwrange.pipeline.run",
    "TargetSource": "uwrange.pipeline.request",
    "MeasureRequest": "uwrange.pipeline.request",
    "measure": "uwrange.pipeline.run",
    "measure_sequence": "uwrange.pipeline.sequence",
    "measure_length": "uwrange.points",
    "measure_points": "uwrange.points",
    "open_source": "uwrange.io.sources",
    "FlatPort": "uwrange.optics.refraction",
    "Segmenter": "uwrange.segment.onnx",
    "quan_fry_index": "uwrange.optics.water",
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str) -> Any:
    """Import a public name from its module on first use (PEP 562)."""
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'uwrange' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # for type checkers and IDEs only; never executed
    from uwrange.calib.file import read_calibration, write_calibration  # noqa: F401
    from uwrange.calib.model import StereoCalibration  # noqa: F401
    from uwrange.calib.run import run_calibration  # noqa: F401
    from uwrange.points import measure_length, measure_points  # noqa: F401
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
    from uwrange.optics.refraction import FlatPort  # noqa: F401
    from uwrange.optics.water import quan_fry_index  # noqa: F401
    from uwrange.pipeline.config import RunConfig, load_run_config  # noqa: F401
    from uwrange.io.sources import open_source  # noqa: F401
    from uwrange.pipeline.request import MeasureRequest, TargetSource  # noqa: F401
    from uwrange.pipeline.run import Pipeline, RoiSource, measure  # noqa: F401
    from uwrange.pipeline.sequence import measure_sequence  # noqa: F401
    from uwrange.segment.onnx import Segmenter  # noqa: F401
