"""The 95 % interval of a triangulated point and of a length, first-order propagation.

A point :math:`X = F(\\mathbf{p}_l, \\mathbf{p}_r)` of its two rectified pixels
(:class:`~uwrange.points.triangulate.PointTriangulator`) has the covariance

.. math::

    C_X = C_{loc} + (\\sigma_b^2 + \\sigma_e^2)\\, j_d j_d^T + s^2 X X^T + o^2 e_z e_z^T
          + J_\\theta \\Sigma_\\theta J_\\theta^T

* :math:`C_{loc}`, the localisation of its pixels. A clicked pixel has ``click_noise_px``
  (one sigma per coordinate) in its raw image, carried into the rectified image by the
  Jacobian :math:`A = \\partial p_{rect} / \\partial p_{raw}` of the exact forward law. With
  :math:`J_l, J_r = \\partial X / \\partial p_l, \\partial X / \\partial p_r`:
  a given right point gives :math:`J_l \\Sigma_l J_l^T + J_r \\Sigma_r J_r^T`; a found
  right point follows the clicked left one on the surface (the same disparity), so the click
  moves both, :math:`(J_l + J_r) \\Sigma_l (J_l + J_r)^T`, and the match adds its own
  covariance :math:`J_r \\Sigma_m J_r^T` (:class:`~uwrange.points.finder.RightMatch`).
* The depth error model's systematic terms (:func:`uwrange.calib.uncertainty.error_model_for`,
  the same as ``measure``'s): a disparity bias :math:`\\sigma_b` common to the pair (the
  calibration's rectification residual; the matcher's sub-pixel floor is in
  :math:`\\Sigma_m` already), with :math:`j_d = \\partial X / \\partial d`; a scale error
  :math:`s`; an offset :math:`o` along the axis.
* Where the calibration file carries its parameter covariance :math:`\\Sigma_\\theta` (the
  refractive adjustment's, with the fixed air lenses' where that file had one; a Zhang
  calibration's, :mod:`uwrange.calib.covariance`), :math:`J_\\theta = \\partial X /
  \\partial \\theta` (:func:`uwrange.calib.propagation.raw_points_jacobian`); the scale rule
  of thumb is then dropped (the covariance stands for it), the model's offset stays, and so
  does the bias of a pinhole model (``none``, ``watercal``): its rectification residual
  stands for the refraction it cannot represent, which no parameter covariance holds
  (measured: docs/lengths-accuracy.md). For ``raytrace`` the common bias is dropped and
  each end keeps a disparity error of its own, :data:`RAYTRACE_OWN_PER_RMS` times the
  file's stereo RMS (:func:`has_covariance`).
* A pinhole calibrated in water (``watercal``, with its covariance) splits that residual
  :math:`r` (the stereo RMS) in two: the refraction it cannot represent changes across the
  image, so the two ends of a length see disparity errors that are partly common,
  :math:`\\sigma_b = k_b r`, and partly their own, :math:`\\sigma_e = k_e r`, independent
  between the ends (:data:`WATERCAL_COMMON_PER_RMS`, :data:`WATERCAL_OWN_PER_RMS`). The common
  part scales a length; the own parts reach it through each end's line of sight, so they
  grow with the length's angle to the image plane, as the measured errors do. Nearer than
  the boards' middle depth :math:`Z_b` (the harmonic mean of the nearest and farthest, where
  the file records them: :attr:`~uwrange.calib.model.StereoCalibration.board_depth_m`) the own
  part grows as :math:`\\sigma_e = k_e r \\, Z_b / Z`: the rays of a flat port miss a single
  viewpoint by a fixed offset, whose image grows as 1/Z, and the pinhole absorbed it at the
  boards' depths only (:func:`near_range_factor`).

A length :math:`L = |X_1 - X_2|` with :math:`g = (X_1 - X_2) / L`: the ends' localisation is
independent, the systematic terms are common to both ends (an offset moves both alike and
cancels; the scale scales the length; the bias and the calibration act through
:math:`g^T (j_1 - j_2)`):

.. math::

    \\sigma_L^2 = g^T (C_{loc,1} + C_{loc,2}) g + \\sigma_b^2 (g^T (j_{d,1} - j_{d,2}))^2
        + \\sigma_e^2 ((g^T j_{d,1})^2 + (g^T j_{d,2})^2)
        + (s L)^2 + g^T (J_{\\theta,1} - J_{\\theta,2}) \\Sigma_\\theta (\\ldots)^T g

and the 95 % half-width is :math:`1.96\\,\\sigma` (normal errors). Reference: JCGM 100:2008
(GUM) §5.1, the law of propagation of uncertainty; mrcal's projection uncertainty for the
calibration term.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.propagation import raw_points_jacobian
from uwrange.calib.refractive import GLOBAL_PARAMETERS
from uwrange.calib.uncertainty import (
    CONFIDENCE_95_Z,
    SUBPIXEL_RESIDUAL_PX,
    error_model_for,
    stereo_rms_px,
)
from uwrange.points.triangulate import PointTriangulator

__all__ = ["PointPrecision", "point_precision", "length_sigma_m", "half_width_m",
           "has_covariance", "near_range_factor", "UNCERTAINTY_FROM_COVARIANCE",
           "UNCERTAINTY_FROM_ERROR_MODEL", "WATERCAL_COMMON_PER_RMS", "WATERCAL_OWN_PER_RMS"]

#: ``uncertainty_basis`` of a result whose calibration file carries its covariance.
UNCERTAINTY_FROM_COVARIANCE = "calibration covariance"
#: ... and of one whose file does not (the depth error model's rules of thumb).
UNCERTAINTY_FROM_ERROR_MODEL = "error model (no covariance in the calibration file)"

#: An in-water pinhole's disparity error common to the two ends of a length, and each end's
#: own, in units of the file's stereo RMS (the residual at the boards' distances, which
#: measures how far the pinhole is from the port's refraction). Maximum-likelihood fit to
#: the errors of rendered lengths with both ends given, calibrated with the default
#: (saddle-point) corners (docs/lengths-accuracy.md: a file made with the detector's corners
#: has a larger RMS and gets wider intervals than it needs).
WATERCAL_COMMON_PER_RMS = 0.18
WATERCAL_OWN_PER_RMS = 0.68
#: The same two parts for a refractive (``raytrace``) file, in units of its stereo RMS: what
#: its adjustment's covariance does not hold (the corners' own systematic error, which no
#: view-to-view scatter shows). The same fit.
RAYTRACE_COMMON_PER_RMS = 0.0
RAYTRACE_OWN_PER_RMS = 0.30

#: Step of the numerical Jacobians, px (the triangulation is smooth at this scale).
_STEP_PX = 0.05


@dataclass(frozen=True)
class PointPrecision:
    """The parts of a point's covariance that a length needs (one point).

    Attributes
    ----------
    cov_m2 : ndarray, shape (3, 3)
        Total covariance :math:`C_X`.
    loc_cov_m2 : ndarray, shape (3, 3)
        Localisation part :math:`C_{loc}`.
    bias_dir_m : ndarray, shape (3,)
        :math:`\\sigma_b j_d`, the common disparity bias's effect.
    own_dir_m : ndarray, shape (3,)
        :math:`\\sigma_e j_d`, the point's own disparity error (zero but for ``watercal``).
    calib_jac : ndarray, shape (3, P)
        :math:`J_\\theta` (P = 0 without a covariance in the file).
    scale_rel, offset_m : float
        :math:`s` and :math:`o`.
    """

    cov_m2: np.ndarray
    loc_cov_m2: np.ndarray
    bias_dir_m: np.ndarray
    calib_jac: np.ndarray
    scale_rel: float
    offset_m: float
    own_dir_m: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _jacobian_rect(tri: PointTriangulator, lp: np.ndarray, rp: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``dX/dp_l`` and ``dX/dp_r`` (N, 3, 2) by central differences of the rectified pixels."""
    n = lp.shape[0]
    steps = []
    for which in range(2):
        for axis in range(2):
            for sign in (1.0, -1.0):
                l2, r2 = lp.copy(), rp.copy()
                (l2 if which == 0 else r2)[:, axis] += sign * _STEP_PX
                steps.append((l2, r2))
    L = np.concatenate([s[0] for s in steps])
    R = np.concatenate([s[1] for s in steps])
    X = tri.from_rectified(L, R)[0].reshape(8, n, 3)
    d = (X[0::2] - X[1::2]) / (2 * _STEP_PX)                   # (4, N, 3)
    jl = np.stack([d[0], d[1]], axis=-1)
    jr = np.stack([d[2], d[3]], axis=-1)
    return jl, jr


def _raw_to_rect(tri: PointTriangulator, raw: np.ndarray, side: str) -> np.ndarray:
    """``dp_rect/dp_raw`` (N, 2, 2) of one camera's exact forward law."""
    n = raw.shape[0]
    pts = []
    for axis in range(2):
        for sign in (1.0, -1.0):
            q = raw.copy()
            q[:, axis] += sign * _STEP_PX
            pts.append(q)
    P = tri.rectify(np.concatenate(pts), side).reshape(4, n, 2)
    d = (P[0::2] - P[1::2]) / (2 * _STEP_PX)                   # (2, N, 2)
    return np.stack([d[0], d[1]], axis=-1)


def point_precision(tri: PointTriangulator, raw_left: np.ndarray, rect_left: np.ndarray,
                    raw_right: np.ndarray, rect_right: np.ndarray, xyz_m: np.ndarray,
                    found: np.ndarray, match_cov_px2: np.ndarray, click_noise_px: float
                    ) -> list[PointPrecision]:
    """The covariance of each triangulated point (see the module).

    Parameters
    ----------
    tri : PointTriangulator
    raw_left, rect_left, raw_right, rect_right : ndarray, shape (N, 2)
        The pixels, raw and rectified.
    xyz_m : ndarray, shape (N, 3)
        The points (NaN rows give NaN covariances).
    found : ndarray of bool, shape (N,)
        True where the right point was found by matching.
    match_cov_px2 : ndarray, shape (N, 2, 2)
        The matches' covariance, rectified px^2 (ignored where not found).
    click_noise_px : float
        One sigma of a clicked pixel per coordinate, raw px.

    Returns
    -------
    list of PointPrecision
    """
    calib: StereoCalibration = tri.calib
    n = xyz_m.shape[0]
    jl, jr = _jacobian_rect(tri, rect_left, rect_right)
    al = _raw_to_rect(tri, raw_left, "left")
    ar = _raw_to_rect(tri, raw_right, "right")
    c2 = click_noise_px ** 2
    model = error_model_for(calib, subpixel=True)
    bias_px = max(model.disparity_bias_px ** 2 - SUBPIXEL_RESIDUAL_PX ** 2, 0.0) ** 0.5
    scale_rel = model.scale_rel
    own_px = 0.0
    cal_jac = np.zeros((n, 3, 0))
    if has_covariance(calib):
        cal_jac = raw_points_jacobian(calib, raw_left, raw_right)
        # The covariance stands for the scale error; the model's offset (what it leaves out)
        # stays, and so does a pinhole model's rectification residual: the refraction it
        # cannot represent (docs/lengths-accuracy.md).
        scale_rel = 0.0
        if calib.refraction_model == "raytrace":
            rms_px = stereo_rms_px(calib)
            own_px = RAYTRACE_OWN_PER_RMS * rms_px
            bias_px = RAYTRACE_COMMON_PER_RMS * rms_px
        elif calib.refraction_model == "watercal":
            own_px = WATERCAL_OWN_PER_RMS * bias_px
            bias_px = WATERCAL_COMMON_PER_RMS * bias_px
    cov_theta = np.asarray(calib.parameter_covariance) if cal_jac.shape[2] else np.zeros((0, 0))
    out = []
    ez = np.array([0.0, 0.0, 1.0])
    for i in range(n):
        sl = c2 * al[i] @ al[i].T
        if found[i]:
            j = jl[i] + jr[i]
            loc = j @ sl @ j.T + jr[i] @ match_cov_px2[i] @ jr[i].T
        else:
            sr = c2 * ar[i] @ ar[i].T
            loc = jl[i] @ sl @ jl[i].T + jr[i] @ sr @ jr[i].T
        bias = -jr[i][:, 0] * bias_px             # a right pixel moved by +1 is d - 1
        own = -jr[i][:, 0] * own_px
        if own_px and calib.refraction_model == "watercal":
            own = own * near_range_factor(float(xyz_m[i][2]), calib.board_depth_m)
        x = xyz_m[i]
        cal = cal_jac[i] @ cov_theta @ cal_jac[i].T if cal_jac.shape[2] else np.zeros((3, 3))
        cov = loc + np.outer(bias, bias) + np.outer(own, own) + scale_rel ** 2 * np.outer(x, x) \
            + model.offset_m ** 2 * np.outer(ez, ez) + cal
        out.append(PointPrecision(cov, loc, bias, cal_jac[i], scale_rel, model.offset_m, own))
    return out


def near_range_factor(depth_m: float, board_depth_m: tuple[float, float] | None) -> float:
    """How much an in-water pinhole's own disparity error grows at a depth nearer than its
    boards' middle depth: :math:`\\max(1, Z_b / Z)`, :math:`Z_b = 2 / (1 / Z_{near} + 1 /
    Z_{far})` (see the module); 1 when the file does not record the boards' depths.

    What it changes, measured on held-out rendered lengths: docs/lengths-accuracy.md
    (thirteenth round).
    """
    if board_depth_m is None or not depth_m > 0:
        return 1.0
    near, far = board_depth_m
    return max(1.0, 2.0 / (1.0 / near + 1.0 / far) / depth_m)


def has_covariance(calib: StereoCalibration) -> bool:
    """True when the intervals propagate the calibration file's own parameter covariance.

    A refractive (``raytrace``) file's (its adjustment; the fixed lenses' where the air file
    had one, :func:`uwrange.calib.covariance.with_fixed_lens_covariance`) and a Zhang file's
    (``none``, ``watercal``: :func:`uwrange.calib.covariance.stereo_covariance`). Files
    without one (made before, or by other tools) get the error model's rules of thumb.
    """
    names = calib.parameter_names
    if calib.prerectified or not names or not set(names) <= set(GLOBAL_PARAMETERS):
        return False
    if calib.refraction_model == "raytrace":
        return calib.port_left is not None
    return calib.refraction_model in ("none", "watercal")


def length_sigma_m(a: PointPrecision, b: PointPrecision, xyz_a: np.ndarray, xyz_b: np.ndarray,
                   cov_theta: np.ndarray) -> float:
    """One sigma of the length between two points (see the module), m."""
    diff = np.asarray(xyz_a, np.float64) - np.asarray(xyz_b, np.float64)
    length = float(np.linalg.norm(diff))
    if not length > 0:
        return float("nan")
    g = diff / length
    var = g @ (a.loc_cov_m2 + b.loc_cov_m2) @ g
    var += float(g @ (a.bias_dir_m - b.bias_dir_m)) ** 2
    var += float(g @ a.own_dir_m) ** 2 + float(g @ b.own_dir_m) ** 2
    var += (a.scale_rel * length) ** 2
    if a.calib_jac.shape[1]:
        jg = g @ (a.calib_jac - b.calib_jac)
        var += float(jg @ cov_theta @ jg)
    return float(np.sqrt(max(var, 0.0)))


def half_width_m(sigma_m: float) -> float:
    """The 95 % half-width of a normal error of one sigma ``sigma_m``."""
    return CONFIDENCE_95_Z * sigma_m
