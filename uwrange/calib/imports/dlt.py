"""DLT coefficients (DLTdv, Argus, StereoMorph) in: 11 per camera, decomposed into K, R, t.

The file: a CSV (commas or white space) of 11 rows and one column per camera, the
coefficients ``L1..L11`` of the direct linear transformation (Abdel-Aziz and Karara, 1971)

.. math::

    u = \\frac{L_1 X + L_2 Y + L_3 Z + L_4}{L_9 X + L_{10} Y + L_{11} Z + 1}, \\qquad
    v = \\frac{L_5 X + L_6 Y + L_7 Z + L_8}{L_9 X + L_{10} Y + L_{11} Z + 1}

for a point ``(X, Y, Z)`` of the calibration frame (its units, often metres or mm) and its
pixel ``(u, v)``, i.e. the projection matrix ``P = [[L1 L2 L3 L4], [L5 L6 L7 L8],
[L9 L10 L11 1]]``. The file holds neither the image size (``--image-size``) nor the pixel
convention (``origin``): DLTdv and Argus digitise with the origin at the *bottom*-left and
MATLAB's 1-based pixels; MATLAB-style tools that keep the top-left origin use ``upper-left``.
"""

from __future__ import annotations

import os
import re

import numpy as np

from uwrange.calib.imports.rig import (
    ImportedCalibration, check_size, need_file, pinhole_rig)
from uwrange.errors import CalibrationFileError, InputError

__all__ = ["DLT_ORIGINS", "MAX_SKEW_SHIFT_PX", "read_dlt", "decompose_projection",
           "dlt_matrix"]

#: Pixel conventions of DLT files: where (u, v) = (1, 1) or (0, 0) is and which way v runs.
DLT_ORIGINS = ("lower-left", "upper-left", "opencv")
#: A DLT camera has a skew that OpenCV's lens model does not; it is dropped when it moves no
#: pixel of the image by more than this (px), refused otherwise.
MAX_SKEW_SHIFT_PX = 0.5


def dlt_matrix(coefficients: np.ndarray) -> np.ndarray:
    """The 3x4 projection matrix of 11 DLT coefficients (``L12 = 1``)."""
    L = np.asarray(coefficients, np.float64).reshape(11)
    return np.array([L[0:4], L[4:8], [L[8], L[9], L[10], 1.0]])


def _pixel_convention(origin: str, height: int) -> np.ndarray:
    """``A`` with ``(u, v, 1)_OpenCV = A (u, v, 1)_file``."""
    if origin == "lower-left":       # 1-based, v up: v_file = H - v
        return np.array([[1.0, 0.0, -1.0], [0.0, -1.0, float(height)], [0.0, 0.0, 1.0]])
    if origin == "upper-left":       # 1-based, v down
        return np.array([[1.0, 0.0, -1.0], [0.0, 1.0, -1.0], [0.0, 0.0, 1.0]])
    if origin == "opencv":
        return np.eye(3)
    raise InputError(f"expected a DLT pixel origin in {DLT_ORIGINS}, got {origin!r}")


def decompose_projection(P: np.ndarray, *, mirror: bool = False
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``P = lambda K [R | t]`` by RQ decomposition: K upper triangular with a positive
    diagonal and ``K[2, 2] = 1``, R orthonormal, ``lambda > 0``.

    Parameters
    ----------
    P : ndarray, shape (3, 4)
    mirror : bool, optional
        Mirror the world's Z first (``P diag(1, 1, -1, 1)``): for a calibration frame of the
        other handedness than the cameras'.

    Returns
    -------
    K, R, t : ndarray
        (3, 3), (3, 3) and (3,); ``det R`` is the sign of ``det P[:, :3]``.

    Notes
    -----
    :func:`scipy.linalg.rq` gives ``M = U Q`` (U upper triangular, Q orthogonal); with
    ``S = diag(sign(diag U))``, ``M = (U S)(S Q)`` makes the diagonal positive. Then
    ``lambda = U[2, 2]``, ``K = U / lambda``, ``R = Q``, ``t = K^{-1} P[:, 3] / lambda``
    (Hartley and Zisserman, Multiple View Geometry, 2nd ed., §6.2.4). ``lambda > 0`` puts the
    calibration frame's origin in front of the camera, as ``L12 = +1`` implies.
    """
    from scipy.linalg import rq

    P = np.asarray(P, np.float64).reshape(3, 4)
    if mirror:
        P = P @ np.diag([1.0, 1.0, -1.0, 1.0])
    U, Q = rq(P[:, :3])
    S = np.diag(np.sign(np.diag(U)))
    U, Q = U @ S, S @ Q
    lam = U[2, 2]
    K = U / lam
    t = np.linalg.solve(K, P[:, 3]) / lam
    return K, Q, t


def _read_columns(p) -> np.ndarray:
    rows, header = [], False
    for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
        cells = [c for c in re.split(r"[,;\s]+", line.strip()) if c]
        if not cells:
            continue
        try:
            rows.append([float(c) for c in cells])
        except ValueError:
            if rows or header:   # one header line at most, and text only before the numbers
                raise CalibrationFileError(f"expected numbers in the DLT file {p.name}, got "
                                           f"{line.strip()[:40]!r}") from None
            header = True
    widths = {len(r) for r in rows}
    if len(rows) != 11 or len(widths) != 1:
        raise CalibrationFileError(
            f"expected 11 rows of DLT coefficients (one column per camera) in {p.name}, got "
            f"{len(rows)} rows" + ("" if len(widths) <= 1 else " of unequal length"))
    table = np.array(rows)
    if table.shape[1] < 2:
        raise CalibrationFileError(f"expected a column per camera (at least 2) in the DLT file "
                                   f"{p.name}, got {table.shape[1]}")
    if not np.all(np.isfinite(table)):
        raise CalibrationFileError(f"expected finite DLT coefficients in {p.name}, got NaN or inf")
    return table


def read_dlt(path: str | os.PathLike, *, image_size: tuple[int, int] | None,
             origin: str = "lower-left", cameras: tuple[int, int] = (1, 2),
             unit_m: float | None = None) -> ImportedCalibration:
    """Read two cameras of a DLT coefficient file as a distortion-free stereo calibration.

    Parameters
    ----------
    path : str or path-like
    image_size : tuple of int
        Required (a DLT file does not hold it).
    origin : {"lower-left", "upper-left", "opencv"}
        The file's pixel convention (:data:`DLT_ORIGINS`; module docstring).
    cameras : tuple of int
        The 1-based columns of the left and right cameras.
    unit_m : float, optional
        Metres per unit of the calibration frame; default 1 (metres).

    Returns
    -------
    ImportedCalibration
        Model ``none``, no distortion; the left camera is the reference frame.

    Raises
    ------
    CalibrationFileError
        Not 11 rows of numbers, a camera column missing, a camera matrix that is not a
        projection (rank), calibration frames of different handedness for the two cameras,
        or a skew that would move pixels by more than :data:`MAX_SKEW_SHIFT_PX`.
    InputError
        No ``image_size``, or one that does not hold a principal point.

    Notes
    -----
    Each ``P`` is mapped to OpenCV's pixels (``A P``) and decomposed
    (:func:`decompose_projection`); when ``det(A M) < 0`` for both cameras the calibration
    frame is left-handed and its Z is mirrored. Then ``R = R_r R_l^T``, ``T = t_r - R t_l``.
    """
    p = need_file(path, "a DLT coefficient file (CSV)")
    size = check_size(None, image_size, p)
    table = _read_columns(p)
    n = table.shape[1]
    if not (len(cameras) == 2 and all(1 <= c <= n for c in cameras) and cameras[0] != cameras[1]):
        raise InputError(f"expected two different camera columns in 1..{n} of {p.name}, got "
                         f"{cameras}")
    A = _pixel_convention(origin, size[1])
    Ps = [A @ dlt_matrix(table[:, c - 1]) for c in cameras]
    dets = [float(np.linalg.det(P[:, :3])) for P in Ps]
    if any(abs(d) < 1e-300 for d in dets) or any(
            np.linalg.matrix_rank(P[:, :3]) < 3 for P in Ps):
        raise CalibrationFileError(f"expected DLT coefficients of a projective camera in "
                                   f"{p.name}, got a singular 3x3 part")
    if (dets[0] > 0) != (dets[1] > 0):
        raise CalibrationFileError(f"expected both cameras of {p.name} to see one calibration "
                                   "frame, got frames of opposite handedness (check --origin "
                                   "and --cameras)")
    mirror = dets[0] < 0
    (K1, R1, t1), (K2, R2, t2) = (decompose_projection(P, mirror=mirror) for P in Ps)
    notes = [f"pixel origin {origin} mapped to OpenCV's (0-based, v down)"]
    if mirror:
        notes.append("the calibration frame is left-handed: its Z is mirrored (depths are not "
                     "affected)")
    if n > 2:
        notes.append(f"cameras {cameras[0]} and {cameras[1]} of {n} columns")
    h = size[1]
    for K, name in ((K1, "left"), (K2, "right")):
        shift = abs(K[0, 1]) * max(K[1, 2], h - K[1, 2]) / K[1, 1]
        if shift > MAX_SKEW_SHIFT_PX:
            raise CalibrationFileError(
                f"expected a {name} DLT camera without skew, got a skew of {K[0, 1]:.3g} that "
                f"moves pixels by up to {shift:.2f} px (more than {MAX_SKEW_SHIFT_PX} px): "
                "OpenCV's lens model has none; recalibrate with uwrange calibrate")
        if K[0, 1] != 0.0:
            notes.append(f"{name} skew {K[0, 1]:.3g} dropped (moves pixels by up to "
                         f"{shift:.3f} px)")
            K[0, 1] = 0.0
    R = R2 @ R1.T
    T = (t2 - R @ t1) * (1.0 if unit_m is None else unit_m)
    calib = pinhole_rig(K1, np.zeros(5), K2, np.zeros(5), R, T, size,
                        f"DLT coefficients {p.name} (columns {cameras[0]}, {cameras[1]})")
    return ImportedCalibration(calib, tuple(notes))
