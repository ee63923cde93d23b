"""Pinhole camera with OpenCV lens distortion: pixels <-> normalised image coordinates.

Normalised coordinates are ``(x, y) = (X/Z, Y/Z)`` of an ideal (undistorted) pinhole ray in the
camera frame (x right, y down, z forward). All conversions go through this module so that the
convergence criteria of the iterative undistortion are set in exactly one place.
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["UNDISTORT_CRITERIA", "closest_points_of_rays", "pixels_to_normalised",
           "normalised_to_pixels", "normalised_to_rays"]

#: Criteria for ``cv2.undistortPoints`` (OpenCV 5 takes them as ``criteria=``). OpenCV's default of 5 iterations stops 0.1-0.2 px
#: short at the corners of strongly distorted (e.g. refracted) images (docs/optics.md §2b).
UNDISTORT_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 1e-12)


def _as_points(points: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"expected {name} of shape (N, 2), got {arr.shape}")
    return arr


def pixels_to_normalised(uv_px: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Undistort pixel coordinates to normalised pinhole coordinates.

    Parameters
    ----------
    uv_px : ndarray, shape (N, 2)
        Pixel coordinates ``(u, v)`` in the distorted image.
    K : ndarray, shape (3, 3)
        Camera matrix.
    dist : ndarray, shape (k,)
        OpenCV distortion coefficients (k1, k2, p1, p2[, k3[, k4, k5, k6]]).

    Returns
    -------
    ndarray, shape (N, 2)
        Normalised coordinates ``x = X/Z, y = Y/Z``.

    Notes
    -----
    Uses ``cv2.undistortPoints`` with the convergence criteria :data:`UNDISTORT_CRITERIA` (converged to about 1e-12
    px) rather than the fixed five iterations of ``cv2.undistortPoints``.
    """
    uv = _as_points(uv_px, "uv_px")
    if uv.shape[0] == 0:
        return uv.copy()
    out = cv2.undistortPoints(
        uv.reshape(-1, 1, 2), np.asarray(K, np.float64), np.asarray(dist, np.float64).ravel(),
        criteria=UNDISTORT_CRITERIA,
    )
    return out.reshape(-1, 2)


def normalised_to_pixels(xy: np.ndarray, K: np.ndarray, dist: np.ndarray) -> np.ndarray:
    """Distort and project normalised coordinates to pixels (``cv2.projectPoints``).

    Parameters
    ----------
    xy : ndarray, shape (N, 2)
        Normalised coordinates ``X/Z, Y/Z``.
    K, dist : ndarray
        Camera matrix (3, 3) and OpenCV distortion coefficients.

    Returns
    -------
    ndarray, shape (N, 2)
        Pixel coordinates ``(u, v)``.
    """
    pts = _as_points(xy, "xy")
    if pts.shape[0] == 0:
        return pts.copy()
    obj = np.concatenate([pts, np.ones((pts.shape[0], 1))], axis=1)
    uv, _ = cv2.projectPoints(
        obj.reshape(-1, 1, 3), np.zeros(3), np.zeros(3),
        np.asarray(K, np.float64), np.asarray(dist, np.float64).ravel(),
    )
    return uv.reshape(-1, 2)


def normalised_to_rays(xy: np.ndarray) -> np.ndarray:
    """Unit ray directions ``(x, y, 1) / |(x, y, 1)|`` for normalised coordinates, shape (N, 3)."""
    pts = _as_points(xy, "xy")
    rays = np.concatenate([pts, np.ones((pts.shape[0], 1))], axis=1)
    return rays / np.linalg.norm(rays, axis=1, keepdims=True)


def closest_points_of_rays(o1: np.ndarray, d1: np.ndarray, o2: np.ndarray, d2: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint of the shortest segment between rays ``o1 + s d1`` and ``o2 + t d2``.

    Parameters
    ----------
    o1, d1, o2, d2 : ndarray, shape (N, 3)
        Origins and unit directions.

    Returns
    -------
    points : ndarray, shape (N, 3)
        Midpoints; NaN for parallel rays.
    gap_m : ndarray, shape (N,)
        Length of the shortest segment (0 when the rays meet).

    Notes
    -----
    With ``w = o1 - o2``, ``b = d1.d2``, ``p = d1.w``, ``q = d2.w``:
    ``s = (b q - p) / (1 - b^2)``, ``t = (q - b p) / (1 - b^2)``.
    """
    w = o1 - o2
    b = np.einsum("ij,ij->i", d1, d2)
    p = np.einsum("ij,ij->i", d1, w)
    q = np.einsum("ij,ij->i", d2, w)
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(den > 1e-15, (b * q - p) / den, np.nan)
        t = np.where(den > 1e-15, (q - b * p) / den, np.nan)
    x1 = o1 + s[:, None] * d1
    x2 = o2 + t[:, None] * d2
    return 0.5 * (x1 + x2), np.linalg.norm(x1 - x2, axis=1)
