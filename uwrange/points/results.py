"""What a measured point and a measured length are, and their JSON documents.

Pixels are raw (distorted, refracted) image pixels, ``(u, v)`` with u right and v down;
points are in the physical left camera frame (x right, y down, z forward), metres. In JSON a
value that could not be computed (a point without a match) is ``null``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from uwrange.points.rules import Checks

__all__ = ["PointMeasurement", "LengthMeasurement", "point_to_json", "length_to_json",
           "POINT_KEYS", "LENGTH_KEYS"]


@dataclass(frozen=True, kw_only=True)
class PointMeasurement:
    """One 3D point from a left pixel and its right pixel (found or given).

    Attributes
    ----------
    left_uv, right_uv : tuple of float
        Raw pixels; ``right_uv`` NaN when no match was found.
    right_found : bool
        True when uwrange found the right point, False when it was given.
    xyz_m : tuple of float
        The closest point of the two rays, physical left camera frame (NaN when none).
    depth_m, range_m : float
        ``z`` and ``|xyz|``.
    miss_m : float
        Shortest distance between the two rays (EventMeasure's intersection RMS).
    match_score, ambiguity : float or None
        Normalised correlation of the found match and runner-up / peak (None if given).
    lr_error_px : float or None
        Left-right inconsistency of a found match, px (None if given).
    match_sigma_px : float or None
        One sigma of a found match along the epipolar line, raw right-image px (None if
        given; NaN when no match).
    epipolar_residual_px : float or None
        Given right point: its rectified row minus the left point's, in raw right-image
        pixels (the distance of the click from the epipolar line; None if found).
    xyz_cov_m2 : tuple of tuple of float
        3x3 covariance of ``xyz_m`` (:mod:`uwrange.points.precision`).
    uncertainty_m : float
        95 % half-width along the covariance's longest axis.
    uncertainty_confidence : float
        0.95.
    uncertainty_basis : str
        What the interval propagates: the calibration file's parameter covariance, or (a file
        without one) the depth error model's rules of thumb
        (:data:`uwrange.points.precision.UNCERTAINTY_FROM_COVARIANCE` / ``_ERROR_MODEL``).
    checks : Checks
    calibrated_depths : str or None
        Where the point's depth lies against the depths of the calibration's boards
        (:func:`uwrange.calib.volume.depth_position`): ``"inside"``, ``"nearer"`` or
        ``"farther"``; None when the file does not record them or there is no point.
        Informational: no rule rejects on it.
    """

    left_uv: tuple[float, float]
    right_uv: tuple[float, float]
    right_found: bool
    xyz_m: tuple[float, float, float]
    depth_m: float
    range_m: float
    miss_m: float
    match_score: float | None
    ambiguity: float | None
    epipolar_residual_px: float | None
    xyz_cov_m2: tuple[tuple[float, ...], ...]
    uncertainty_m: float
    checks: Checks
    lr_error_px: float | None = None
    match_sigma_px: float | None = None
    uncertainty_confidence: float = 0.95
    uncertainty_basis: str = ""
    calibrated_depths: str | None = None

    @property
    def measured(self) -> bool:
        """True when the point was triangulated (finite ``xyz_m``)."""
        return all(math.isfinite(v) for v in self.xyz_m)


@dataclass(frozen=True, kw_only=True)
class LengthMeasurement:
    """The distance between two measured points.

    Attributes
    ----------
    ends : tuple of PointMeasurement
        The "from" and the "to" end.
    length_m : float
        ``|xyz_to - xyz_from|`` (NaN when an end was not triangulated).
    length_uncertainty_m : float
        95 % half-width (:func:`uwrange.points.precision.length_sigma_m`).
    uncertainty_confidence : float
        0.95.
    uncertainty_basis : str
        As :class:`PointMeasurement`'s.
    direction_deg : float
        Angle of the length to the image plane, degrees: ``asin(|dz| / L)`` (0 = parallel).
    checks : Checks
        The ends' checks (prefixed "from end:" / "to end:") and the length's own.
    label : str or None
        A name given with it (a points file's label).
    """

    ends: tuple[PointMeasurement, PointMeasurement]
    length_m: float
    length_uncertainty_m: float
    uncertainty_confidence: float
    direction_deg: float
    checks: Checks
    label: str | None = None
    uncertainty_basis: str = ""


def _num(value):
    if value is None:
        return None
    value = float(value)
    return value if math.isfinite(value) else None


def _pair(values):
    return [_num(v) for v in values]


#: Keys of :func:`point_to_json`, in order.
POINT_KEYS = ("left_uv", "right_uv", "right_found", "xyz_m", "depth_m", "range_m", "miss_m",
              "match_score", "ambiguity", "lr_error_px", "match_sigma_px", "epipolar_residual_px",
              "xyz_cov_m2",
              "uncertainty_m", "uncertainty_confidence", "uncertainty_basis",
              "calibrated_depths", "checks")
#: Keys of :func:`length_to_json`, in order.
LENGTH_KEYS = ("label", "length_m", "length_uncertainty_m", "uncertainty_confidence",
               "uncertainty_basis", "direction_deg", "checks", "ends")


def _checks(c: Checks) -> dict:
    return {"accepted": bool(c.accepted), "reasons": list(c.reasons)}


def point_to_json(m: PointMeasurement) -> dict:
    """The JSON document of one point (keys :data:`POINT_KEYS`; NaN as null)."""
    return {
        "left_uv": _pair(m.left_uv), "right_uv": _pair(m.right_uv),
        "right_found": bool(m.right_found), "xyz_m": _pair(m.xyz_m),
        "depth_m": _num(m.depth_m), "range_m": _num(m.range_m), "miss_m": _num(m.miss_m),
        "match_score": _num(m.match_score), "ambiguity": _num(m.ambiguity),
        "lr_error_px": _num(m.lr_error_px), "match_sigma_px": _num(m.match_sigma_px),
        "epipolar_residual_px": _num(m.epipolar_residual_px),
        "xyz_cov_m2": [_pair(row) for row in m.xyz_cov_m2],
        "uncertainty_m": _num(m.uncertainty_m),
        "uncertainty_confidence": m.uncertainty_confidence,
        "uncertainty_basis": m.uncertainty_basis, "calibrated_depths": m.calibrated_depths,
        "checks": _checks(m.checks),
    }


def length_to_json(m: LengthMeasurement) -> dict:
    """The JSON document of one length (keys :data:`LENGTH_KEYS`; NaN as null)."""
    return {
        "label": m.label, "length_m": _num(m.length_m),
        "length_uncertainty_m": _num(m.length_uncertainty_m),
        "uncertainty_confidence": m.uncertainty_confidence,
        "uncertainty_basis": m.uncertainty_basis,
        "direction_deg": _num(m.direction_deg), "checks": _checks(m.checks),
        "ends": [point_to_json(e) for e in m.ends],
    }
