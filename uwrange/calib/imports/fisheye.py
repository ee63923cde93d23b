"""The equidistant (fisheye) lens model of Kalibr ``equi`` and ROS ``equidistant``, carried
into OpenCV's rational model, which the rest of uwrange applies.

uwrange's lenses are OpenCV pinhole + polynomial distortion (k1 k2 p1 p2 k3, or the rational
k1..k6); every remap, undistortion and ray trace goes through them. An equidistant lens is
fitted by the rational model over the angles its image covers, and accepted when the fit
reproduces the equidistant projection to :data:`MAX_FIT_ERROR_PX` everywhere in the image.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from uwrange.errors import CalibrationFileError

__all__ = ["MAX_FIT_ERROR_PX", "rational_from_equidistant"]

#: Largest projection difference accepted between the equidistant lens and its rational fit,
#: px. A tenth of the 0.1 px that sub-pixel matching resolves (docs/imports.md): the fit then
#: adds nothing a measurement can see.
MAX_FIT_ERROR_PX = 0.01
#: Half-angles beyond this (deg) cannot be a pinhole model at all (tan -> infinity).
_MAX_HALF_ANGLE_DEG = 80.0


def _theta_d(theta: np.ndarray, k: np.ndarray) -> np.ndarray:
    t2 = theta * theta
    return theta * (1 + k[0] * t2 + k[1] * t2**2 + k[2] * t2**3 + k[3] * t2**4)


def _theta_of(theta_d: float, k: np.ndarray) -> float:
    """Invert ``theta_d(theta)`` by Newton from ``theta = theta_d``."""
    t = theta_d
    for _ in range(50):
        t2 = t * t
        f = _theta_d(np.array(t), k) - theta_d
        df = 1 + 3 * k[0] * t2 + 5 * k[1] * t2**2 + 7 * k[2] * t2**3 + 9 * k[3] * t2**4
        step = float(f) / float(df)
        t -= step
        if abs(step) < 1e-15:
            break
    return float(t)


def rational_from_equidistant(K: np.ndarray, k_equi: np.ndarray, image_size: tuple[int, int],
                              name: str) -> tuple[np.ndarray, float]:
    """OpenCV rational coefficients that reproduce an equidistant lens over its image.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera matrix (no skew).
    k_equi : ndarray, shape (4,)
        Equidistant coefficients k1..k4 (``cv2.fisheye``, Kalibr ``equi``).
    image_size : tuple of int
        ``(width, height)``.
    name : str
        The camera, for messages.

    Returns
    -------
    dist : ndarray, shape (8,)
        ``k1 k2 p1 p2 k3 k4 k5 k6`` (p1 = p2 = 0).
    max_error_px : float
        Largest projection difference over a grid of the image, measured with
        ``cv2.fisheye.projectPoints`` against ``cv2.projectPoints``.

    Raises
    ------
    CalibrationFileError
        The image reaches beyond 80 deg off axis, or the fit is off by more than
        :data:`MAX_FIT_ERROR_PX` somewhere in the image: a lens too wide for the pinhole
        models uwrange rectifies with.

    Notes
    -----
    Equidistant: :math:`\\theta = \\arctan r`, :math:`\\theta_d = \\theta (1 + k_1 \\theta^2 +
    k_2 \\theta^4 + k_3 \\theta^6 + k_4 \\theta^8)`, distorted point :math:`(\\theta_d / r) x`
    (Kannala and Brandt, PAMI 2006). Rational: :math:`x (1 + a_1 r^2 + a_2 r^4 + a_3 r^6) /
    (1 + b_1 r^2 + b_2 r^4 + b_3 r^6)`. With :math:`g(r) = \\theta_d / r`, the fit is linear
    in :math:`a, b` after multiplying out the denominator: :math:`g - 1 = a \\cdot (r^2, r^4,
    r^6) - g\\, b \\cdot (r^2, r^4, r^6)`, solved by least squares on angles from 0 to the
    farthest image corner (plus 2 %).
    """
    k = np.asarray(k_equi, np.float64).reshape(4)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    w, h = image_size
    corners = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], np.float64)
    theta_d_max = float(np.max(np.hypot((corners[:, 0] - cx) / fx, (corners[:, 1] - cy) / fy)))
    theta_max = 1.02 * _theta_of(theta_d_max, k)
    if not (0 < theta_max < math.radians(_MAX_HALF_ANGLE_DEG)):
        raise CalibrationFileError(
            f"expected the {name} equidistant lens to see less than {_MAX_HALF_ANGLE_DEG:g} deg "
            f"off axis, got {math.degrees(theta_max):.0f} deg at the image corners: too wide "
            "for the pinhole + rational model uwrange rectifies with")
    theta = np.linspace(1e-4, theta_max, 4000)
    r = np.tan(theta)
    g = _theta_d(theta, k) / r
    p = np.stack([r**2, r**4, r**6], axis=1)
    A = np.concatenate([p, -g[:, None] * p], axis=1)
    # Rows scaled by r: the error in the distorted point is r (g_fit - g), not g_fit - g.
    coef, *_ = np.linalg.lstsq(A * r[:, None], (g - 1) * r, rcond=None)
    a, b = coef[:3], coef[3:]
    dist = np.array([a[0], a[1], 0.0, 0.0, a[2], b[0], b[1], b[2]])
    # The fit checked by OpenCV itself: both models project the rays of a grid of the image.
    us, vs = np.meshgrid(np.linspace(0, w - 1, 41), np.linspace(0, h - 1, 31))
    raw = np.stack([us.ravel(), vs.ravel()], axis=1).reshape(-1, 1, 2)
    und = cv2.fisheye.undistortPoints(raw, K, k.reshape(1, 4),
                                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS,
                                                100, 1e-14)).reshape(-1, 2)
    obj = np.concatenate([und, np.ones((und.shape[0], 1))], axis=1).reshape(-1, 1, 3)
    zero = np.zeros(3)
    p_equi = cv2.fisheye.projectPoints(obj, zero, zero, K, k.reshape(1, 4))[0].reshape(-1, 2)
    p_rat = cv2.projectPoints(obj, zero, zero, K, dist)[0].reshape(-1, 2)
    err = float(np.max(np.linalg.norm(p_rat - p_equi, axis=1)))
    if not err <= MAX_FIT_ERROR_PX:
        raise CalibrationFileError(
            f"expected the {name} equidistant lens to be reproduced by OpenCV's rational model "
            f"within {MAX_FIT_ERROR_PX:g} px, got {err:.3f} px at worst in the image: too wide a "
            "lens for uwrange's pinhole models; calibrate it with uwrange calibrate --distortion "
            "rational instead")
    return dist, err
