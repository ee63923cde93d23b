"""Depth error from the refractive calibration's parameter covariance, at one target point.

The refractive bundle adjustment (:mod:`uwrange.calib.refractive`) leaves the covariance
:math:`\\Sigma_\\theta` of its global parameters :math:`\\theta` (water index, each port's
distance, thickness and tilt, the stereo extrinsics and, when free, the lenses:
``StereoCalibration.parameter_names`` / ``parameter_covariance``). What that uncertainty
costs a measured target is first-order propagation through the exact triangulation:

.. math::

    \\sigma_{Z,cal}^2 = J\\,\\Sigma_\\theta\\,J^T, \\qquad
    J = \\frac{\\partial Z(\\mathbf{x}_l, \\mathbf{x}_r; \\theta)}{\\partial \\theta}

with the target's two **raw** pixels :math:`\\mathbf{x}_l, \\mathbf{x}_r` held fixed (they are
what the camera saw; the rectification is only the matcher's resampling). :math:`Z` traces
each raw pixel through its lens (``K``, distortion), its port (:func:`trace_rows`) and the
stereo pose, and takes the depth of the rays' closest points; :math:`J` is a central
difference per parameter (steps of :data:`_STEP_SIGMAS` standard deviations, so each step is
in the range the data constrain). This is what mrcal calls projection uncertainty, applied to
depth (Kogan, "mrcal: uncertainty", 2021), and it replaces the whole-calibration rules of
thumb of :mod:`uwrange.calib.uncertainty` (the stereo reprojection RMS as a disparity bias,
0.1 % of scale) for calibrations that carry a covariance.
"""

from __future__ import annotations

import operator

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.errors import InputError
from uwrange.calib.refractive import GLOBAL_PARAMETERS, INTRINSIC_PARAMETERS
from uwrange.optics.camera import closest_points_of_rays, normalised_to_rays, pixels_to_normalised
from uwrange.optics.refraction import (
    FlatPort,
    air_from_water_dirs,
    port_normal_from_tilt,
    tilt_from_port_normal,
    trace_rows,
)

__all__ = ["calibration_depth_sigma_m", "raw_depth_m", "raw_depth_sigma_m",
           "raw_pixels_of_rectified", "raw_points_jacobian"]

#: Central-difference step, in standard deviations of each parameter.
_STEP_SIGMAS = 0.5
_SIDES = ("left", "right")


def _values(calib: StereoCalibration) -> dict[str, float]:
    """The global parameters of the refractive adjustment (:data:`GLOBAL_PARAMETERS`), by
    name, from a calibration."""
    v = {"n_w": float(calib.water_index or 1.0)}
    if calib.port_left is not None:
        # The glass index is a parameter of the adjustment when given with a tolerance.
        v["n_g"] = float(calib.port_glass_index or calib.port_left.glass_index)
    rvec = cv2.Rodrigues(np.asarray(calib.R, np.float64))[0].ravel()
    v |= dict(zip(("rx", "ry", "rz"), map(float, rvec)))
    v |= dict(zip(("Tx", "Ty", "Tz"), map(float, np.asarray(calib.T, np.float64).ravel())))
    for side in _SIDES:
        port: FlatPort | None = getattr(calib, f"port_{side}")
        if port is not None:
            tx, ty = tilt_from_port_normal(port.normal_vec)
            v |= {f"d_{side}": port.distance_m, f"t_{side}": port.thickness_m,
                  f"tilt_x_{side}": float(tx), f"tilt_y_{side}": float(ty)}
        K = np.asarray(getattr(calib, f"K_{side}"), np.float64)
        dist = np.zeros(5)
        d = np.asarray(getattr(calib, f"dist_{side}"), np.float64).ravel()
        dist[:min(5, d.size)] = d[:5]
        for name, value in zip(INTRINSIC_PARAMETERS, (K[0, 0], K[1, 1], K[0, 2], K[1, 2], *dist)):
            v[f"{name}_{side}"] = float(value)
    return v


#: Per side, a getter of the lens parameters' values in :data:`INTRINSIC_PARAMETERS` order
#: (one C-level lookup of a parameter set instead of nine formatted keys: the Jacobian's
#: 60-odd sets go through it twice each).
_LENS_VALUES = {side: operator.itemgetter(*(f"{p}_{side}" for p in INTRINSIC_PARAMETERS))
                for side in _SIDES}


def _lens(lens: tuple[float, ...], side: str, calib: StereoCalibration
          ) -> tuple[np.ndarray, np.ndarray]:
    """Camera matrix and distortion of one side from its lens values (:data:`_LENS_VALUES`)."""
    g = dict(zip(INTRINSIC_PARAMETERS, lens))
    K = np.array([[g["fx"], 0.0, g["cx"]], [0.0, g["fy"], g["cy"]], [0.0, 0.0, 1.0]])
    d = np.asarray(getattr(calib, f"dist_{side}"), np.float64).ravel().copy()
    # The adjustment fits k1, k2, p1, p2, k3; further (rational) terms stay as calibrated.
    first = np.array([g["k1"], g["k2"], g["p1"], g["p2"], g["k3"]])
    d[:min(5, d.size)] = first[:min(5, d.size)]
    return K, d


def raw_pixels_of_rectified(calib: StereoCalibration, u_px: float, v_px: float,
                            disparity_px: float) -> tuple[np.ndarray, np.ndarray]:
    """The raw left and right pixels (2,) that a rectified match ``(u, v, d)`` came from.

    For the ``raytrace`` rectification a rectified ray is the water direction
    (:class:`uwrange.stereo.triangulate.RaytraceTriangulator`): back to the air ray through
    each port's normal, then through the lens (``cv2.projectPoints``).
    """
    out = []
    for side, u in (("left", u_px), ("right", u_px - disparity_px - calib.doffs_px)):
        R_rect, P = (calib.R1, calib.P1) if side == "left" else (calib.R2, calib.P2)
        h = np.linalg.inv(np.asarray(P, np.float64)[:, :3]) @ np.array([u, v_px, 1.0])
        w = np.asarray(R_rect, np.float64).T @ h
        w = w / np.linalg.norm(w)
        port: FlatPort = getattr(calib, f"port_{side}")
        a = air_from_water_dirs(w[None, :], port.normal_vec, float(calib.water_index))
        K = np.asarray(getattr(calib, f"K_{side}"), np.float64)
        D = np.asarray(getattr(calib, f"dist_{side}"), np.float64)
        px, _ = cv2.projectPoints(a.reshape(1, 1, 3), np.zeros(3), np.zeros(3), K, D)
        out.append(px.reshape(2))
    return out[0], out[1]


def raw_depth_m(calib: StereoCalibration, raw_left_px: np.ndarray, raw_right_px: np.ndarray
                ) -> float:
    """Depth of a match given by its raw pixels (2,), traced through lenses and ports, m."""
    return _depth(_values(calib), calib, np.asarray(raw_left_px, np.float64),
                  np.asarray(raw_right_px, np.float64))


def _depth(values: dict[str, float], calib: StereoCalibration, raw_left: np.ndarray,
           raw_right: np.ndarray) -> float:
    """Depth (left camera z) of the closest point of the two water rays of the raw pixels."""
    return float(_points(values, calib, raw_left.reshape(1, 2), raw_right.reshape(1, 2))[0, 2])


def _points(values: dict[str, float], calib: StereoCalibration, raw_left: np.ndarray,
            raw_right: np.ndarray) -> np.ndarray:
    """Closest points (N, 3) of the scene rays of raw pixel pairs (N, 2), left camera frame.

    Raises
    ------
    InputError
        A ray has no way through its port with these values (a port distance or glass
        thickness below 0, or beyond the critical angle).
    """
    points, ok = _points_of_sets([values], calib, raw_left, raw_right)
    if not ok[0]:
        raise InputError("expected rays through both ports, got none with these parameters "
                         "(a port distance or glass thickness below 0, or beyond the critical "
                         "angle)")
    return points[0]


def _points_of_sets(sets: list[dict[str, float]], calib: StereoCalibration,
                    raw_left: np.ndarray, raw_right: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Closest points (M, N, 3) of the scene rays of raw pixel pairs (N, 2) under each of M
    parameter sets, and which sets have every ray through the ports (M,) bool.

    All sets are traced at once (one array per quantity, a row per set and pixel): a set that
    moves one side's lens leaves the other side's rays, and every set not moving a lens the
    lens's, as they were (computed once per distinct lens).
    """
    m, n = len(sets), raw_left.shape[0]
    ok = np.ones(m, dtype=bool)
    rays = []
    for side, px in (("left", raw_left), ("right", raw_right)):
        lenses: dict[tuple, np.ndarray] = {}
        air = np.empty((m, n, 3))
        lens_of = _LENS_VALUES[side]
        for i, values in enumerate(sets):
            key = lens_of(values)
            if key not in lenses:
                K, D = _lens(key, side, calib)
                lenses[key] = normalised_to_rays(pixels_to_normalised(px.reshape(-1, 2), K, D))
            air[i] = lenses[key]
        if calib.port_left is None:
            # A pinhole calibration (in air, or in water: ``watercal``): the lens's rays are
            # the scene's, from the camera centre.
            rays.append((np.zeros_like(air), air))
            continue
        col = {k: np.array([v[f"{k}_{side}"] for v in sets])
               for k in ("d", "t", "tilt_x", "tilt_y")}
        n_g, n_w = (np.array([v[k] for v in sets]) for k in ("n_g", "n_w"))
        ok &= (col["d"] >= 0) & (col["t"] >= 0) & (n_g >= 1.0) & (n_g <= 3.0)
        normal = np.stack(port_normal_from_tilt(col["tilt_x"], col["tilt_y"]), axis=-1)
        each = lambda a: np.repeat(a, n, axis=0)  # noqa: E731 (one row per set and pixel)
        origins, dirs = trace_rows(air.reshape(-1, 3), each(normal), each(col["d"]),
                                   each(col["t"]), each(n_g), each(n_w))
        rays.append((origins.reshape(m, n, 3), dirs.reshape(m, n, 3)))
    (o1, d1), (o2, d2) = rays
    rotations: dict[tuple, np.ndarray] = {}  # most sets leave the rotation as it is
    for v in sets:
        key = (v["rx"], v["ry"], v["rz"])
        if key not in rotations:
            rotations[key] = cv2.Rodrigues(np.array(key))[0]
    R = np.stack([rotations[(v["rx"], v["ry"], v["rz"])] for v in sets])
    T = np.array([[v["Tx"], v["Ty"], v["Tz"]] for v in sets])
    # x_left = R^T (x_right - T), row by row: (x - T) @ R.
    o2 = np.einsum("mni,mij->mnj", o2 - T[:, None, :], R)
    d2 = np.einsum("mni,mij->mnj", d2, R)
    points = closest_points_of_rays(o1.reshape(-1, 3), d1.reshape(-1, 3), o2.reshape(-1, 3),
                                    d2.reshape(-1, 3))[0].reshape(m, n, 3)
    ok &= np.all(np.isfinite(points), axis=(1, 2))
    return points, ok


def raw_points_jacobian(calib: StereoCalibration, raw_left_px: np.ndarray,
                        raw_right_px: np.ndarray) -> np.ndarray:
    """Derivatives of triangulated points by the calibration's parameters, m per unit.

    Parameters
    ----------
    calib : StereoCalibration
        A ``raytrace`` calibration with its parameter covariance (checked by the callers).
    raw_left_px, raw_right_px : ndarray, shape (N, 2)
        Raw pixel pairs, held fixed.

    Returns
    -------
    ndarray, shape (N, 3, P)
        :math:`\\partial X / \\partial \\theta_k` by central differences of
        :data:`_STEP_SIGMAS` standard deviations (one-sided where a port distance or
        thickness would step below 0); 0 for parameters of zero variance. With it the
        covariance of any function of the points follows, e.g. a length's
        (:mod:`uwrange.points.precision`).
    """
    names = tuple(calib.parameter_names)
    cov = np.asarray(calib.parameter_covariance, np.float64)
    base = _values(calib)
    raw_l = np.asarray(raw_left_px, np.float64).reshape(-1, 2)
    raw_r = np.asarray(raw_right_px, np.float64).reshape(-1, 2)
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    jac = np.zeros((raw_l.shape[0], 3, len(names)))
    free = [i for i in range(len(names)) if std[i] > 0.0]
    steps = _STEP_SIGMAS * std
    sets = [base]
    for i in free:
        for sign in (1.0, -1.0):
            moved = dict(base)
            moved[names[i]] += sign * steps[i]
            sets.append(moved)
    points, ok = _points_of_sets(sets, calib, raw_l, raw_r)
    x0 = points[0]
    for k, i in enumerate(free):
        plus, minus = 1 + 2 * k, 2 + 2 * k
        h = steps[i]
        if ok[plus] and ok[minus]:
            jac[:, :, i] = (points[plus] - points[minus]) / (2 * h)
        elif ok[plus]:  # a port distance or thickness stepped below 0: one-sided
            jac[:, :, i] = (points[plus] - x0) / h
        elif ok[minus]:
            jac[:, :, i] = (points[minus] - x0) / -h
    return jac


def calibration_depth_sigma_m(calib: StereoCalibration, u_px: float, v_px: float,
                              disparity_px: float) -> float:
    """One-sigma depth error (m) that the calibration's covariance gives one rectified match.

    Parameters
    ----------
    calib : StereoCalibration
        A ``raytrace`` calibration with ``parameter_names`` and ``parameter_covariance``
        (``uwrange calibrate --refractive``).
    u_px, v_px, disparity_px : float
        The match in the rectified left image (the target's representative pixel).

    Returns
    -------
    float
        :math:`\\sqrt{J \\Sigma J^T}` (see the module docstring); NaN when a perturbed ray has
        no way through a port (beyond its critical angle).

    Raises
    ------
    InputError
        The calibration has no covariance, is not a ``raytrace`` one, or names a parameter
        this propagation does not know.
    """
    names = tuple(calib.parameter_names)
    cov = np.asarray(calib.parameter_covariance, np.float64)
    if calib.refraction_model != "raytrace" or not names or cov.shape != (len(names),) * 2:
        raise InputError("expected a raytrace calibration with its parameter covariance "
                         "(uwrange calibrate --refractive), got model "
                         f"{calib.refraction_model!r} with {len(names)} parameters")
    unknown = [n for n in names if n not in GLOBAL_PARAMETERS]
    if unknown:
        raise InputError(f"expected refractive adjustment parameters, got unknown "
                         f"{', '.join(unknown)}")
    return raw_depth_sigma_m(calib, *raw_pixels_of_rectified(calib, u_px, v_px, disparity_px))


def raw_depth_sigma_m(calib: StereoCalibration, raw_left_px: np.ndarray,
                      raw_right_px: np.ndarray) -> float:
    """:func:`calibration_depth_sigma_m` of a match given by its raw pixels (2,) (checked there)."""
    cov = np.asarray(calib.parameter_covariance, np.float64)
    jac = raw_points_jacobian(calib, raw_left_px, raw_right_px)[0, 2]
    var = float(jac @ cov @ jac)
    return float(np.sqrt(var)) if var >= 0 else float("nan")
