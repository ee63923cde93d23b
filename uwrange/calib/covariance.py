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
           "LENS_PARAMETER_NAMES", "two_stage_covariance", "fixed_lens_covariance"]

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
                      board_rvecs: list[np.ndarray], board_tvecs: list[np.ndarray], *,
                      cluster_robust: bool = False) -> tuple[np.ndarray, int, float]:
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
    cluster_robust : bool, optional
        Scale ``cov`` by the views' design effect (see Notes), at least 1.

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
    poses marginalised).

    That assumes every corner's error independent of the others'. Corners of one view share
    its blur, lighting and perspective, and their errors are correlated; then the spread of
    the views' own scores :math:`g_v = J_v^T r_v` is what the data really carry, the
    cluster-robust (sandwich) covariance :math:`C_R = (J^T J)^{-1} \\frac{V}{V-1}
    \\sum_v g_v g_v^T (J^T J)^{-1}` over :math:`V` views (Liang & Zeger, Biometrika 73,
    1986). With few views :math:`C_R` is rank-deficient, so ``cluster_robust`` keeps
    :math:`C`'s shape and scales it by the design effect (Kish, Survey Sampling, 1965): the
    mean of :math:`C_{R,kk} / C_{kk}` over the lens and rig parameters, at least 1.

    Only valid near the optimum and for well-posed data. Reference:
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
        inv = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        return np.full((n, n), np.nan), nl, s2
    cov = s2 * inv
    if not cluster_robust:
        return cov, nl, s2
    # Each view's score J_v^T r_v; their spread is the information the views really give
    # when a view's corner errors are correlated (one blur, one lighting, one pose).
    sizes = [4 * np.asarray(a).reshape(-1, 2).shape[0] for a in left_px]
    bounds = np.cumsum([0, *sizes])
    scores = np.stack([J[a:b].T @ resid[a:b] for a, b in zip(bounds[:-1], bounds[1:])])
    g = scores.shape[0]
    robust = inv @ (scores.T @ scores * g / max(g - 1, 1)) @ inv
    rig = np.arange(2 * nl + 6)
    ratio = np.diag(robust)[rig] / np.maximum(np.diag(cov)[rig], 1e-300)
    return cov * max(1.0, float(np.mean(ratio))), nl, s2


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


def two_stage_covariance(jac_free: np.ndarray, cov_free: np.ndarray, jac_fixed: np.ndarray,
                         cov_fixed: np.ndarray) -> np.ndarray:
    """The joint covariance of an estimate made with some parameters held at uncertain values.

    Parameters
    ----------
    jac_free : ndarray, shape (m, p)
        The residuals' Jacobian by the estimated parameters at the solution.
    cov_free : ndarray, shape (p, p)
        Their covariance as the estimate states it (the held ones taken as exact).
    jac_fixed : ndarray, shape (m, q)
        The residuals' Jacobian by the held parameters, at the same solution.
    cov_fixed : ndarray, shape (q, q)
        The held parameters' own covariance (from where they came).

    Returns
    -------
    ndarray, shape (p + q, p + q)
        Over ``[free, fixed]``.

    Notes
    -----
    At the least-squares solution :math:`\\hat\\theta(\\lambda)` a change of the held
    :math:`\\lambda` moves the estimate by :math:`S = \\partial \\hat\\theta / \\partial \\lambda
    = -(J_\\theta^T J_\\theta)^{-1} J_\\theta^T J_\\lambda` (the adjustment absorbs what it
    can), so to first order

    .. math::

        \\mathrm{Cov}\\begin{pmatrix}\\hat\\theta\\\\ \\lambda\\end{pmatrix} =
        \\begin{pmatrix}\\Sigma_\\theta + S \\Sigma_\\lambda S^T & S \\Sigma_\\lambda\\\\
        \\Sigma_\\lambda S^T & \\Sigma_\\lambda\\end{pmatrix}

    (the two-step estimator's covariance, Murphy & Topel, J. Bus. Econ. Stat. 3, 1985).
    Propagated to a point through both, a lens error and the port's compensation of it
    partly cancel, as they do in the data.
    """
    A = np.asarray(jac_free, np.float64)
    S = -np.linalg.pinv(A.T @ A) @ (A.T @ np.asarray(jac_fixed, np.float64))
    cl = np.asarray(cov_fixed, np.float64)
    p, q = S.shape
    out = np.zeros((p + q, p + q))
    out[:p, :p] = np.asarray(cov_free, np.float64) + S @ cl @ S.T
    out[:p, p:] = S @ cl
    out[p:, :p] = (S @ cl).T
    out[p:, p:] = cl
    return 0.5 * (out + out.T)


def fixed_lens_covariance(air: StereoCalibration, names: tuple[str, ...]) -> np.ndarray | None:
    """The air file's covariance of ``names`` (lens parameters), or None where it has none."""
    have = list(air.parameter_names)
    if not names or not all(n in have for n in names):
        return None
    k = [have.index(n) for n in names]
    return np.asarray(air.parameter_covariance, np.float64)[np.ix_(k, k)]
