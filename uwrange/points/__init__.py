"""Points and lengths measured in a stereo pair: what stereo-video field users measure.

A left-image point's right match is found along the rectified epipolar line (or given), the
two rays are intersected exactly for the calibration's model, and each point and length
carries its 95 % interval and the field's acceptance rules (docs/lengths.md).
"""

from uwrange.points.api import StereoPoints, measure_length, measure_points
from uwrange.points.results import (
    LENGTH_KEYS,
    POINT_KEYS,
    LengthMeasurement,
    PointMeasurement,
    length_to_json,
    point_to_json,
)
from uwrange.points.rules import AcceptanceRules, Checks

__all__ = ["AcceptanceRules", "Checks", "PointMeasurement", "LengthMeasurement",
           "StereoPoints", "measure_points", "measure_length", "point_to_json",
           "length_to_json", "POINT_KEYS", "LENGTH_KEYS"]
