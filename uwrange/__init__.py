"""uwrange: underwater stereo ranging.

Public API re-exports only; no logic lives here. Typical use::

    from uwrange import Pipeline, RunConfig, measure
    pipe = Pipeline("water_calib.yaml", RunConfig(min_distance_m=0.3, max_distance_m=3.0))
    result = measure("left.png", "right.png", pipe)
    print(result.targets[0].depth_m, result.targets[0].uncertainty_m)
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

from uwrange.calibration import run_calibration  # noqa: E402
from uwrange.calibration_io import StereoCalibration, read_calibration, write_calibration  # noqa: E402
from uwrange.config import RunConfig, load_run_config  # noqa: E402
from uwrange.pipeline import Pipeline, RoiSource, measure  # noqa: E402
from uwrange.refraction import FlatPort  # noqa: E402
from uwrange.segmentation import Segmenter  # noqa: E402
from uwrange.water import quan_fry_index  # noqa: E402

__all__ = [
    "__version__",
    "UwrangeError", "InputError", "ConfigError", "ImageError", "BoardNotFoundError",
    "CalibrationError", "CalibrationFileError", "ModelError", "NoTargetError", "DatasetError",
    "run_calibration", "StereoCalibration", "read_calibration", "write_calibration",
    "RunConfig", "load_run_config", "Pipeline", "RoiSource", "measure", "FlatPort", "Segmenter",
    "quan_fry_index",
]
