"""The parameter covariance of a Zhang stereo calibration, and a fixed lens's carried along.

A calibration file may carry the covariance :math:`\\Sigma_\\theta` of its parameters
(``StereoCalibration.parameter_names`` / ``parameter_covariance``; optional keys of the file).
The refractive bundle adjustment has always written one. This module gives the plain
(Zhang, ``cv2.stereoCalibrate``) calibration one as well, and lets a refractive calibration
that held its lenses fixed from an air calibration carry that air calibration's lens
covariance, so that the points' and lengths' intervals (:mod:`uwrange.points.precision`)
propagate what each file really knows.

Names, SI units and angles in radians as the refractive adjustment's
(:data:`uwrange.calib.refractive.GLOBAL_PARAMETERS`): ``fx_left, fy_left, cx_left, cy_left,
k1_left, k2_left, p1_left, p2_left, k3_left`` (px and unitless), the same ``_right``, the
right-from-left rotation vector ``rx, ry, rz`` (rad) and translation ``Tx, Ty, Tz`` (m).
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration

__all__ = ["stereo_covariance", "stereo_parameter_block", "STEREO_PARAMETER_NAMES",
           "LENS_PARAMETER_NAMES", "with_fixed_lens_covariance"]

#: One lens's parameters in the file's names (the five standard distortion coefficients).
_LENS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
#: The lens parameters of both cameras, as the refractive adjustment names them.
LENS_PARAMETER_NAMES = tuple(f"{p}_{s}" for s in ("left", "right") for p in _LENS)
#: What a Zhang stereo calibration's covariance is stored over.
STEREO_PARAMETER_NAMES = LENS_PARAMETER_NAMES + ("rx", "ry", "rz", "Tx", "Ty", "Tz")


def _project(obj, rvec, tvec, K, D) -> np.ndarray:
    return cv2.projectPoints(obj, np.asarray(rvec, float), np.asarray(tvec, float), K,
                             D)[0].reshape(-1, 2)


def stereo_covariance(calib: StereoCalibration, objects: list[np.ndarray],
                      left_px: list[np.ndarray], right_px: list[np.ndarray],
                      board_rvecs: list[np.ndarray], board_tvecs: list[np.ndarray]
                      ) -> tuple[np.ndarray, int, float]:
    """The covariance of a stereo calibration's joint solution, from its Jacobian.

    Parameters
    ----------
    calib : StereoCalibration
        The solution (K, dist, R, T of ``cv2.stereoCalibrate``).
    objects : list of ndarray, shape (N_k, 3)
        Each used view's board points, m.
    left_px, right_px : list of ndarray, shape (N_k, 2)
        Their detected corners in each camera, raw px.
    board_rvecs, board_tvecs : list of ndarray, shape (3,)
        Each view's board pose in the left camera frame (``x_left = R(rvec) X + tvec``).

    Returns
    -------
    cov : ndarray, shape (n, n)
        Over ``p`` = left lens (fx, fy, cx, cy, the file's distortion coefficients), right lens,
        the rotation vector, T, then 6 per view; NaN where ``J^T J`` is singular.
    n_lens : int
        Parameters per lens (4 + the number of distortion coefficients).
    sigma2_px2 : float
        The residual variance used, :math:`s^2`.

    Notes
    -----
    The stereo bundle adjustment minimises the squared residuals ``r(p)`` of both cameras'
    corners over ``p``, as ``cv2.stereoCalibrate`` does. With independent corner noise of
    variance :math:`s^2` the parameter covariance is (Gauss-Newton, as OpenCV's
    ``calibrateCameraExtended`` computes it for one camera)

    .. math::

        C = s^2 (J^T J)^{-1}, \\qquad s^2 = r^T r / (m - n),

    with :math:`J` the :math:`m \\times n` Jacobian (central differences, relative step
    1e-6). The covariance of any subset of the parameters is its block of :math:`C` (the board
    poses marginalised). Only valid near the optimum and for well-posed data. Reference:
    Hartley & Zisserman, Multiple View Geometry, 2nd ed., §5.2.3 (covariance of an ML estimate).
    """
    nd = calib.dist_left.size

    def lens(K, D):
        return np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], D])

    p0 = np.concatenate([lens(calib.K_left, calib.dist_left),
                         lens(calib.K_right, calib.dist_right),
                         cv2.Rodrigues(calib.R)[0].ravel(), calib.T,
                         np.concatenate([np.concatenate([np.ravel(r), np.ravel(t)])
                                         for r, t in zip(board_rvecs, board_tvecs)])])
    nl = 4 + nd
    det = np.concatenate([np.concatenate([np.asarray(a, float).reshape(-1, 2),
                                          np.asarray(b, float).reshape(-1, 2)])
                          for a, b in zip(left_px, right_px)]).ravel()

    def km(v):
        return np.array([[v[0], 0, v[2]], [0, v[1], v[3]], [0, 0, 1.0]]), v[4:4 + nd]

    def predict(q):
        K1, D1 = km(q[:nl])
        K2, D2 = km(q[nl:2 * nl])
        rR, T = q[2 * nl:2 * nl + 3], q[2 * nl + 3:2 * nl + 6]
        out = []
        for obj, pose in zip(objects, q[2 * nl + 6:].reshape(-1, 6)):
            r, t = pose[:3].reshape(3, 1), pose[3:].reshape(3, 1)
            r2, t2 = cv2.composeRT(r, t, rR.reshape(3, 1), T.reshape(3, 1))[:2]
            out.append(_project(obj, r, t, K1, D1))
            out.append(_project(obj, r2, t2, K2, D2))
        return np.concatenate(out).ravel()

    resid = det - predict(p0)
    m, n = resid.size, p0.size
    J = np.empty((m, n))
    for j in range(n):
        h = 1e-6 * max(abs(p0[j]), 1e-2)
        qp, qm = p0.copy(), p0.copy()
        qp[j] += h
        qm[j] -= h
        J[:, j] = (predict(qp) - predict(qm)) / (2 * h)
    s2 = float(resid @ resid) / max(m - n, 1)
    try:
        cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((n, n), np.nan)
    return cov, nl, s2


def stereo_parameter_block(cov: np.ndarray, n_lens: int) -> tuple[tuple[str, ...], np.ndarray]:
    """The file's part of :func:`stereo_covariance`: :data:`STEREO_PARAMETER_NAMES` and their block.

    The standard five distortion coefficients of each lens are kept; a rational model's
    ``k4, k5, k6`` are left out (the propagation traces them as calibrated). Returns empty
    names where the covariance is not finite (a degenerate calibration states none).
    """
    idx = [*range(9), *range(n_lens, n_lens + 9), *range(2 * n_lens, 2 * n_lens + 6)]
    block = np.asarray(cov, np.float64)[np.ix_(idx, idx)]
    if not np.all(np.isfinite(block)) or np.any(np.diag(block) < 0):
        return (), np.zeros((0, 0))
    return STEREO_PARAMETER_NAMES, 0.5 * (block + block.T)


def with_fixed_lens_covariance(calib: StereoCalibration, air: StereoCalibration
                               ) -> StereoCalibration:
    """A calibration that held ``air``'s lenses fixed, with their covariance carried along.

    Parameters
    ----------
    calib : StereoCalibration
        The refractive calibration: its covariance is over the adjusted parameters only.
    air : StereoCalibration
        The air calibration its lenses came from.

    Returns
    -------
    StereoCalibration
        ``calib`` with the air file's lens parameters (:data:`LENS_PARAMETER_NAMES`, where the
        air file has them and ``calib`` does not) appended to ``parameter_names`` and their
        block of the air covariance added block-diagonally; ``calib`` itself where the air
        file carries no covariance (then the lenses are taken as exact, as before).

    Notes
    -----
    Block-diagonal: the adjusted parameters' correlation with the lens errors is not known
    (the adjustment held the lenses fixed). Propagated at fixed adjusted parameters, a lens
    error moves every point as if the port could not absorb part of it, which it partly
    does: the interval errs on the wide side.
    """
    names = list(air.parameter_names)
    add = [n for n in LENS_PARAMETER_NAMES if n in names and n not in calib.parameter_names]
    if not add:
        return calib
    ia = [names.index(n) for n in add]
    lens_cov = np.asarray(air.parameter_covariance, np.float64)[np.ix_(ia, ia)]
    p = len(calib.parameter_names)
    cov = np.zeros((p + len(add),) * 2)
    cov[:p, :p] = calib.parameter_covariance
    cov[p:, p:] = lens_cov
    return calib.replace(parameter_names=tuple(calib.parameter_names) + tuple(add),
                         parameter_covariance=cov)
