"""Refractive stereo calibration in water: flat-port bundle adjustment (Pinax / Calibmar style).

From in-water board views and the in-air lens models (or, with a known water index, lens
models estimated jointly), estimate each camera's flat port (distance d, the normal's two tilt
angles, the glass thickness t when it is not given), the water index n_w when it is not
given, the stereo extrinsics and every board pose, by minimising the reprojection error of
the board corners through the *exact* flat-port projection
(:func:`uwrange.optics.refraction.project_through_port`, docs/optics.md §1.3):

``u = K distort(a(X; n, d, t, n_g, n_w))``,  ``X = R_cam (R_board x_board + t_board) + T_cam``.

``scipy.optimize.least_squares`` (trust region reflective, bounds on d, t, n_w and the tilts)
with a sparse Jacobian structure: a corner depends on its own board pose and on the global
parameters of its camera only. Standard deviations come from ``s^2 (J^T J)^-1`` with
``s^2 = |r|^2 / (m - p)``.

What the data can and cannot tell (docs/optics.md §1.4, §1.5, §6.3):

* **d and t trade off.** Paraxially only ``Delta = (n_w - 1) d + (n_w/n_g - 1) t`` is seen,
  and Delta itself is degenerate with the board distance; d and t are told apart only by the
  caustic (second order in the field angle). Give t (datasheet) and d is estimated; with t
  free as well, expect their correlation near -1 and large standard deviations.
* **n_w and the air focal length trade off** (``f_water = n_w f_air`` exactly on axis, and
  the lens polynomial absorbs most of the off-axis law): with intrinsics estimated in water,
  n_w must be given.
* **Port tilt and principal point** trade off when the intrinsics are free (a tilt moves the
  image by about ``n_w f (1 - 1/n_w) alpha``); with the air intrinsics fixed the tilt is seen
  through the asymmetric distortion it adds.
* The glass index n_g is not estimated (its effect is ``dDelta/dn_g``, far below the noise)
  unless it is given with a tolerance.

What the housing's datasheet says (port distance, glass thickness, glass index) and an air
calibration's lenses enter as priors with tolerances (:mod:`uwrange.calib.priors`): weighted
residuals, so their widths are in the stated standard deviations, and a quantity the views
do not determine is held at its prior (and the notes say so). The solve is staged: the port
distances, n_w, the extrinsics and the poses first with the lenses held (from several start
distances until one stays in the physical range), then everything free.

References
----------
T. Łuczyński, M. Pfingsthorn, A. Birk, "The Pinax-model for accurate and efficient refraction
correction of underwater cameras in flat-pane housings", Ocean Eng. 133, 2017; A. Jordt,
K. Köser, R. Koch, "Refractive 3D reconstruction on underwater images", Methods in
Oceanography 15-16, 2016.
"""

from __future__ import annotations

import dataclasses
import math
import os
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.board import DEFAULT_CORNER_REFINE
from uwrange.calib.covariance import LENS_PARAMETER_NAMES, fixed_lens_covariance, two_stage_covariance
from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.priors import UNDETERMINED_RATIO, HousingPriors
from uwrange.calib.rectification import epipolar_error_px, stereo_rectify
from uwrange.calib.volume import board_depth_line, board_depth_range_m
from uwrange.calib.zhang import (
    DEFAULT_PRUNE_K,
    StereoViews,
    _check_left_is_left,
    calibrate_views,
    detect_views,
    find_image_pairs,
    outlier_views,
)
from uwrange.errors import CalibrationError, InputError
from uwrange.optics.camera import normalised_to_pixels, pixels_to_normalised
from uwrange.optics.refraction import (
    FlatPort,
    port_normal_from_tilt,
    project_through_port,
    radial_taylor_coefficients,
    radial_virtual_from_air,
    virtual_centre_shift_m,
)

__all__ = ["RefractiveCalibrationResult", "calibrate_refractive", "run_refractive_calibration",
           "water_views_for_port_sd",
           "format_refractive_summary", "GLOBAL_PARAMETERS", "INTRINSIC_PARAMETERS",
           "PARAMETER_INDEX", "N_GLOBAL", "AdjustmentProblem", "adjust", "reprojection_rms",
           "parameter_estimates", "rig_of", "lens_parameters", "pnp_poses", "covariance",
           "view_noise_weights", "VIEW_WEIGHT_PASSES"]

_SIDES = ("left", "right")
#: Per-camera lens parameters of the adjustment (OpenCV's first five distortion terms).
INTRINSIC_PARAMETERS = ("fx", "fy", "cx", "cy", "k1", "k2", "p1", "p2", "k3")
#: The stereo extrinsics: Rodrigues of R (rad) and T (m).
EXTRINSIC_PARAMETERS = ("rx", "ry", "rz", "Tx", "Ty", "Tz")
#: Names of the global (non-pose) parameters, in the order of the full parameter vector.
GLOBAL_PARAMETERS = (
    ("n_w",)
    + tuple(f"{p}_{s}" for s in _SIDES for p in ("d", "t", "tilt_x", "tilt_y"))
    + EXTRINSIC_PARAMETERS
    + tuple(f"{p}_{s}" for s in _SIDES for p in INTRINSIC_PARAMETERS)
    + ("n_g",)
)
#: The public parameter layout: a global parameter's index in the full vector. The full vector
#: is the :data:`N_GLOBAL` globals, then 6 per view (rotation vector, translation: board to
#: left camera); which of them are free is one boolean mask (:attr:`AdjustmentProblem.free`).
PARAMETER_INDEX = {name: i for i, name in enumerate(GLOBAL_PARAMETERS)}
N_GLOBAL = len(GLOBAL_PARAMETERS)
#: Physical ranges (metres, rad), checked on the solution: outside them the views did not
#: constrain the parameter.
_BOUNDS = {"n_w": (1.30, 1.40), "d": (0.0, 0.2), "t": (0.0, 0.1), "tilt_x": (-0.35, 0.35),
           "tilt_y": (-0.35, 0.35), "n_g": (1.3, 2.0)}
#: Passes of per-view noise weighting after the plain adjustment (:func:`view_noise_weights`;
#: each re-estimates the weights from the last solution's residuals). 0: every corner alike.
VIEW_WEIGHT_PASSES = 1
#: A view's corner noise is taken as at least this, px: a view fitted (nearly) exactly would
#: otherwise take an unbounded weight.
_MIN_VIEW_NOISE_PX = 0.005
#: Correlations above this are reported as a trade-off the views cannot resolve.
CORRELATION_WARN = 0.95
#: Stated sd of a port distance above which the calibration warns that d is not determined
#: to 1 mm at 2 sd (the ranging can still hold: docs/refractive-calibration.md).
PORT_SD_WARN_M = 0.0005
#: Stated sd of a port distance above which the calibration is refused unless accepted
#: (``accept_loose_port``, ``--accept-loose-port``): d is then not determined to 1 mm even at
#: 1 sd, and the routes that end there miss it (docs/refractive-calibration.md, "Refused
#: where d is loose").
PORT_SD_REFUSE_M = 0.001
#: Stated sd of a glass thickness estimated freely (neither given nor a prior) above which
#: the views did not determine it and the calibration is refused, even inside the physical
#: range: a quarter of a typical port's 8 mm (what such solutions look like, measured:
#: docs/refractive-calibration.md, "Default again").
THICKNESS_SD_REFUSE_M = 0.002


def _physical(name: str, value: float) -> str:
    """A parameter value for a message: lengths in mm, angles in degrees, the index bare."""
    if name.startswith(("d_", "t_")):
        return f"{1000 * value:.1f} mm"
    if name.startswith("tilt_"):
        return f"{np.degrees(value):.1f} deg"
    return f"{value:.3f}"


def _rodrigues(rvecs: np.ndarray) -> np.ndarray:
    """Rotation matrices (V, 3, 3) of rotation vectors (V, 3), vectorised Rodrigues formula."""
    theta = np.linalg.norm(rvecs, axis=1)
    small = theta < 1e-12
    k = rvecs / np.where(small, 1.0, theta)[:, None]
    K = np.zeros((len(rvecs), 3, 3))
    K[:, 0, 1], K[:, 0, 2], K[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    K[:, 1, 0], K[:, 2, 0], K[:, 2, 1] = k[:, 2], -k[:, 1], k[:, 0]
    s, c = np.sin(theta)[:, None, None], np.cos(theta)[:, None, None]
    return np.eye(3)[None] + s * K + (1.0 - c) * (K @ K)


def _camera_matrix(g: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray]:
    fx, fy, cx, cy, *dist = (g[PARAMETER_INDEX[f"{p}_{side}"]] for p in INTRINSIC_PARAMETERS)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), np.array(dist)


@dataclass(frozen=True)
class AdjustmentProblem:
    """The refractive bundle adjustment as one value: its data and which parameters are free.

    Built by :func:`calibrate_refractive` and :mod:`uwrange.calib.through_port`; solved by
    :func:`adjust`. The layout of ``base`` and ``free`` is :data:`PARAMETER_INDEX`.
    """

    obj: np.ndarray                 # (N, 3) board corners, board frame
    obs: tuple[np.ndarray, ...]     # per side (V, N, 2) observed corners
    glass_index: float
    free: np.ndarray                # bool mask over the full vector
    base: np.ndarray                # full vector (globals then 6 per view)
    in_water: np.ndarray            # (V,) bool: board seen in water (else in air)
    bare_air: bool = False          # the air views were taken with the ports off
    # Priors (uwrange.calib.priors): full-vector indices, means and standard deviations,
    # weighted by the corners' noise prior_scale_px so that one prior weighs as one
    # observation of its sd.
    prior_index: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    prior_mean: np.ndarray = field(default_factory=lambda: np.zeros(0))
    prior_sd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    prior_scale_px: float = 0.1
    # Weight of each camera's corners in each view, (2, V) (:func:`view_noise_weights`):
    # a view's corners weighed by the inverse of their own noise; None: all alike.
    view_weight: np.ndarray | None = None

    @property
    def n_data(self) -> int:
        """Number of corner residuals (the priors' follow them)."""
        return 2 * self.n_views * self.obj.shape[0] * 2

    def glass(self, g: np.ndarray) -> float:
        """The glass index: the estimated one when free, else :attr:`glass_index`."""
        i = PARAMETER_INDEX["n_g"]
        return float(g[i]) if self.free[i] else self.glass_index

    @property
    def n_views(self) -> int:
        return int(self.in_water.size)

    def full(self, x: np.ndarray) -> np.ndarray:
        out = self.base.copy()
        out[self.free] = x
        return out

    def project(self, full: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted corners (V, N, 2) of the left and right cameras."""
        g = full[:N_GLOBAL]
        poses = full[N_GLOBAL:].reshape(self.n_views, 6)
        Rb = _rodrigues(poses[:, :3])
        X = np.einsum("vij,nj->vni", Rb, self.obj) + poses[:, None, 3:]
        X = X.reshape(-1, 3)
        R = _rodrigues(g[[PARAMETER_INDEX["rx"], PARAMETER_INDEX["ry"], PARAMETER_INDEX["rz"]]][None])[0]
        T = g[[PARAMETER_INDEX["Tx"], PARAMETER_INDEX["Ty"], PARAMETER_INDEX["Tz"]]]
        wet = np.repeat(self.in_water, self.obj.shape[0])
        out = []
        for side, Xc in (("left", X), ("right", X @ R.T + T)):
            normal = port_normal_from_tilt(g[PARAMETER_INDEX[f"tilt_x_{side}"]], g[PARAMETER_INDEX[f"tilt_y_{side}"]])
            a = np.empty_like(Xc)
            # Views in air see the same ports with an outer index of 1 (the plate only
            # shifts rays there, and d drops out), or no port at all (bare lenses).
            ported = [(wet, g[PARAMETER_INDEX["n_w"]])]
            if self.bare_air:
                a[~wet] = Xc[~wet]
            else:
                ported.append((~wet, 1.0))
            for rows, outer in ported:
                if rows.any():
                    a[rows] = project_through_port(Xc[rows], normal, g[PARAMETER_INDEX[f"d_{side}"]],
                                                   g[PARAMETER_INDEX[f"t_{side}"]], self.glass(g), outer)
            K, D = _camera_matrix(g, side)
            with np.errstate(invalid="ignore", divide="ignore"):
                xy = a[:, :2] / a[:, 2:3]
            bad = ~np.all(np.isfinite(xy), axis=1)
            # A corner behind the port's outer surface has no image: push it far off so that
            # the optimiser backs away, but keep the residual finite.
            xy[bad] = 10.0
            out.append(normalised_to_pixels(xy, K, D).reshape(self.n_views, -1, 2))
        return out[0], out[1]

    def residuals(self, x: np.ndarray) -> np.ndarray:
        full = self.full(x)
        pl, pr = self.project(full)
        prior = self.prior_scale_px * (full[self.prior_index] - self.prior_mean) / self.prior_sd
        corners = np.stack([pl - self.obs[0], pr - self.obs[1]])
        if self.view_weight is not None:
            corners = corners * self.view_weight[:, :, None, None]
        return np.concatenate([corners.ravel(), prior])

    def corner_residuals(self, fun: np.ndarray) -> np.ndarray:
        """The corners' residuals in pixels, unweighted, ``(2 cameras, V, N, 2)``, from a
        residual vector of :meth:`residuals` (an optimiser's ``fun``)."""
        res = np.asarray(fun)[:self.n_data].reshape(2, self.n_views, -1, 2)
        return res if self.view_weight is None else res / self.view_weight[:, :, None, None]

    def sparsity(self):
        from scipy.sparse import lil_matrix

        n_pts = self.obj.shape[0]
        per_view = 2 * n_pts
        m = 2 * self.n_views * per_view
        cols = np.flatnonzero(self.free)
        col_of = {int(c): i for i, c in enumerate(cols)}
        S = lil_matrix((m + self.prior_index.size, len(cols)), dtype=np.int8)
        for row, i in enumerate(self.prior_index):
            if int(i) in col_of:
                S[m + row, col_of[int(i)]] = 1
        for k, side in enumerate(_SIDES):
            ports = tuple(f"{p}_{side}" for p in ("d", "t", "tilt_x", "tilt_y"))
            uses = ["n_w", "n_g", *ports]
            uses += [f"{p}_{side}" for p in INTRINSIC_PARAMETERS]
            if side == "right":
                uses += ["rx", "ry", "rz", "Tx", "Ty", "Tz"]
            for v in range(self.n_views):
                r0 = (k * self.n_views + v) * per_view
                rows = slice(r0, r0 + per_view)
                # n_w acts on water views only; the ports on no bare-lens air view.
                dry = () if self.in_water[v] else ("n_w",) + (ports if self.bare_air else ())
                for u in uses:
                    if PARAMETER_INDEX[u] in col_of and u not in dry:
                        S[rows, col_of[PARAMETER_INDEX[u]]] = 1
                for j in range(6):
                    c = N_GLOBAL + 6 * v + j
                    if c in col_of:
                        S[rows, col_of[c]] = 1
        return S.tocsr()


@dataclass(frozen=True)
class RefractiveCalibrationResult:
    """A refractive calibration: the calibration file's content and its statistics.

    Attributes
    ----------
    calibration : StereoCalibration
        Model ``raytrace`` with each camera's port, the water index, the estimated (or fixed)
        lens models and extrinsics, the rectification of the effective cameras and the
        covariance of the global parameters (``parameter_names``, ``parameter_covariance``).
    estimates : dict
        ``{name: (value, std)}`` of every global parameter, ``std`` None when it was fixed
        (SI units; tilts in rad).
    correlations : dict
        ``{(a, b): rho}`` of free global parameter pairs with ``|rho| >= 0.95``.
    rms_px : dict
        Reprojection RMS, ``left``, ``right`` and ``stereo`` (both cameras), px.
    per_view_rms_px : ndarray, shape (V, 3)
    views : StereoViews
    board_rvecs, board_tvecs : ndarray, shape (V, 3)
        Board poses in the left camera frame (``x_left = R(rvec) X + tvec``).
    notes : tuple of str
        What was fixed and why, and which parameters the views cannot tell apart.
    iterations : int
        Function evaluations of the optimiser.
    """

    calibration: StereoCalibration
    estimates: dict
    correlations: dict
    rms_px: dict
    per_view_rms_px: np.ndarray
    views: StereoViews
    board_rvecs: np.ndarray
    board_tvecs: np.ndarray
    notes: tuple[str, ...] = ()
    iterations: int = 0
    warnings: tuple[str, ...] = field(default=())

    def summary(self, output: str | os.PathLike | None = None) -> dict:
        """JSON-ready summary: the ``calibrate --refractive --json`` document."""
        c = self.calibration

        def est(name):
            value, std = self.estimates[name]
            return {"value": float(value), "std": None if std is None else float(std)}

        ports = {}
        for side in _SIDES:
            ports[side] = {k: est(f"{k}_{side}") for k in ("d", "t", "tilt_x", "tilt_y")}
            for k in ("tilt_x", "tilt_y"):
                v = ports[side][k]
                ports[side][k + "_deg"] = {"value": float(np.degrees(v["value"])),
                                           "std": None if v["std"] is None else float(np.degrees(v["std"]))}
        return {
            "refraction_model": c.refraction_model,
            "views_used": len(self.views.names),
            "views_rejected": [{"view": r.name, "reason": r.reason} for r in self.views.rejected],
            "rms_px": {k: float(v) for k, v in self.rms_px.items()},
            "water_index": est("n_w"),
            "ports": ports,
            "glass_index": c.port_glass_index,
            "baseline_m": c.baseline_m,
            "left": {k: est(f"{k}_left") for k in INTRINSIC_PARAMETERS},
            "right": {k: est(f"{k}_right") for k in INTRINSIC_PARAMETERS},
            "epipolar_error_px": float(c.epipolar_error_px),
            "correlations": [{"a": a, "b": b, "rho": float(r)} for (a, b), r in
                             self.correlations.items()],
            "notes": list(self.notes),
            "warnings": list(self.warnings),
            "image_size": list(c.image_size),
            "output": None if output is None else str(output),
        }


def adjust(problem: AdjustmentProblem, *, loss: str = "linear", loss_scale_px: float = 0.3):
    """Solve ``problem`` from its base vector: the optimiser's result and ``s^2 (J^T J)^-1``.

    Raises
    ------
    CalibrationError
        The residuals at the end are not finite.
    """
    from scipy.optimize import least_squares

    # Unbounded: d is nearly degenerate with the board distances, and trf's bound scaling or
    # lsmr's default (inexact, regularised) steps creep for hundreds of iterations on it;
    # tight lsmr tolerances give Gauss-Newton steps that converge in a handful. The
    # physical ranges are checked afterwards.
    sol = least_squares(problem.residuals, problem.base[problem.free],
                        jac_sparsity=problem.sparsity(), method="trf", x_scale="jac",
                        ftol=1e-10, xtol=1e-10, gtol=1e-10, loss=loss, f_scale=loss_scale_px,
                        max_nfev=100, tr_options={"atol": 1e-14, "btol": 1e-14,
                                                  "maxiter": 5000, "regularize": False})
    if not np.all(np.isfinite(sol.fun)):
        raise CalibrationError("expected the refractive bundle adjustment to converge, got "
                               "non-finite residuals; check the views and the air calibration")
    return sol, covariance(problem, sol)


def covariance(problem: AdjustmentProblem, sol) -> np.ndarray:
    """``(J_d^T J_d / s^2 + J_p^T J_p / s_p^2)^-1`` over the free parameters.

    ``J_d`` is the corners' Jacobian, ``s^2 = |r_d|^2 / (m - p + P)`` their residual variance
    (``m`` corner residuals, ``p`` free parameters, ``P`` priors), ``J_p`` the priors' rows,
    whose weight ``s_p`` (:attr:`AdjustmentProblem.prior_scale_px`) makes them
    ``1/sd`` each: without priors this is ``s^2 (J^T J)^-1``.
    """
    m, p, n_prior = problem.n_data, sol.x.size, problem.prior_index.size
    r = sol.fun[:m]
    s2 = float(r @ r) / max(m - p + n_prior, 1)
    J = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    info = J[:m].T @ J[:m] / s2
    if n_prior:
        info += J[m:].T @ J[m:] / problem.prior_scale_px ** 2
    return np.linalg.pinv(info)


def reprojection_rms(res: np.ndarray) -> tuple[np.ndarray, dict]:
    """Per-view ``(left, right, stereo)`` RMS ``(V, 3)`` and the overall RMS of residuals
    ``res`` shaped ``(2 cameras, V views, N corners, 2)``, px."""
    per_cam = np.sqrt(np.mean(np.sum(res ** 2, axis=3), axis=2)).T          # (V, 2)
    per_view = np.column_stack([per_cam, np.sqrt(0.5 * (per_cam[:, 0] ** 2 + per_cam[:, 1] ** 2))])
    rms = {"left": float(np.sqrt(np.mean(np.sum(res[0] ** 2, axis=2)))),
           "right": float(np.sqrt(np.mean(np.sum(res[1] ** 2, axis=2)))),
           "stereo": float(np.sqrt(np.mean(np.sum(res ** 2, axis=3))))}
    return per_view, rms


def parameter_estimates(full: np.ndarray, free: np.ndarray, cov: np.ndarray) -> dict:
    """``{name: (value, std)}`` of every global parameter; ``std`` None where it was fixed."""
    pos = {int(i): k for k, i in enumerate(np.flatnonzero(free))}
    std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return {name: (float(full[i]), float(std[pos[i]]) if i in pos else None)
            for name, i in PARAMETER_INDEX.items()}


def rig_of(g: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(K1, D1, K2, D2, R, T)`` held by a global vector (5 distortion coefficients)."""
    (K1, D1), (K2, D2) = _camera_matrix(g, "left"), _camera_matrix(g, "right")
    R = cv2.Rodrigues(g[[PARAMETER_INDEX["rx"], PARAMETER_INDEX["ry"], PARAMETER_INDEX["rz"]]].reshape(3, 1))[0]
    return K1, D1, K2, D2, R, g[[PARAMETER_INDEX["Tx"], PARAMETER_INDEX["Ty"], PARAMETER_INDEX["Tz"]]]


def _bare_needs_air_views(air_views_bare: bool, air_views) -> None:
    """Refuse ``--air-views-bare`` without ``--air-views`` (before any corner is detected)."""
    if air_views_bare and air_views is None:
        raise InputError("expected --air-views with --air-views-bare (the folder of board pairs "
                         "taken with the ports off), got none")


def lens_parameters(calib: StereoCalibration) -> np.ndarray:
    """Global vector holding a calibration's lens models (first 5 coefficients) and R, T."""
    g = np.zeros(N_GLOBAL)
    for side, (K, D) in (("left", (calib.K_left, calib.dist_left)),
                         ("right", (calib.K_right, calib.dist_right))):
        d = np.zeros(5)
        d[:min(5, D.size)] = D[:5]
        for name, v in zip(INTRINSIC_PARAMETERS, [K[0, 0], K[1, 1], K[0, 2], K[1, 2], *d]):
            g[PARAMETER_INDEX[f"{name}_{side}"]] = v
    g[[PARAMETER_INDEX["rx"], PARAMETER_INDEX["ry"], PARAMETER_INDEX["rz"]]] = cv2.Rodrigues(calib.R)[0].ravel()
    g[[PARAMETER_INDEX["Tx"], PARAMETER_INDEX["Ty"], PARAMETER_INDEX["Tz"]]] = calib.T
    return g


#: Smallest spread (standard deviation) of a view's corners, px: a board seen as a point is
#: no view (and makes solvePnP and the adjustment fail without saying why).
_MIN_CORNER_SPREAD_PX = 1.0


def _check_corners(views: StereoViews) -> None:
    """Refuse corners the adjustment cannot use: non-finite, or collapsed to a point.

    Corner detection never gives either; a corrupted or hand-made view set does, and would
    end in scipy's "residuals are not finite" or an OpenCV assertion instead of a message.
    """
    for name, left, right in zip(views.names, views.left_px, views.right_px):
        for side, corners in (("left", left), ("right", right)):
            c = np.asarray(corners, np.float64).reshape(-1, 2)
            if not np.all(np.isfinite(c)):
                problem = "non-finite corners"
            elif float(np.max(np.std(c, axis=0))) < _MIN_CORNER_SPREAD_PX:
                problem = "corners collapsed to one point"
            else:
                continue
            raise CalibrationError(f"expected finite board corners spread over the board in "
                                   f"every view, got {problem} in the {side} image of view "
                                   f"{name}: detect the corners again or leave that view out")


def pnp_poses(views: StereoViews, g: np.ndarray, outer_index: float, port0: FlatPort
               ) -> np.ndarray:
    # PnP on the left corners mapped to the aligned-port virtual camera (the radial law),
    # then moved forward by Delta from the virtual to the physical centre.
    K, D = _camera_matrix(g, "left")
    obj = views.board.object_points(np.float64)
    delta = virtual_centre_shift_m(port0, outer_index)
    poses = []
    for uv in views.left_px:
        xv = radial_virtual_from_air(pixels_to_normalised(uv, K, D), outer_index)
        ok, rvec, tvec = cv2.solvePnP(obj, xv.reshape(-1, 1, 2), np.eye(3), None,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            raise CalibrationError("expected a board pose for every view, got a failed PnP; "
                                   "check the corner detection")
        poses.append(np.concatenate([rvec.ravel(), tvec.ravel() - [0.0, 0.0, delta]]))
    return np.concatenate(poses)


def _check_views_left_is_left(views: StereoViews, g: np.ndarray, outer_index: float,
                              port0: FlatPort) -> None:
    """Refuse swapped views before the adjustment (which would fit them as well, slowly).

    Each view's board pose in each camera (PnP through the aligned-port radial law, as
    :func:`pnp_poses`) gives the right camera's centre in the left frame,
    ``C = t_l - R_l R_r^T t_r``, taken as the median over the views and checked as the plain
    calibration checks its ``R, T`` (:func:`uwrange.calib.zhang._check_left_is_left`).
    """
    obj = views.board.object_points(np.float64)
    centres = []
    for corners in zip(views.left_px, views.right_px):
        poses = []
        for side, uv in zip(_SIDES, corners):
            K, D = _camera_matrix(g, side)
            xv = radial_virtual_from_air(pixels_to_normalised(uv, K, D), outer_index)
            ok, rvec, tvec = cv2.solvePnP(obj, xv.reshape(-1, 1, 2), np.eye(3), None,
                                          flags=cv2.SOLVEPNP_ITERATIVE)
            if not ok:
                break
            poses.append((cv2.Rodrigues(rvec)[0], tvec.reshape(3)))
        if len(poses) == 2:
            (R_l, t_l), (R_r, t_r) = poses
            # x_l = R_l X + t_l, x_r = R_r X + t_r: the right centre (x_r = 0) in the left frame.
            centres.append(t_l - R_l @ R_r.T @ t_r)
    if centres:
        _check_left_is_left(np.eye(3), -np.median(centres, axis=0))


def _init_from_water_zhang(views: StereoViews, n_w: float, port0: FlatPort
                           ) -> tuple[np.ndarray, np.ndarray]:
    # An in-water pinhole calibration gives K_w ~ n_w K_air and a distortion that holds the
    # refraction pincushion; divide both out (Taylor terms of the radial law, air radius
    # r_a = n_w r_v) for a starting air model.
    res = calibrate_views(views, medium="water", prune_k=None, min_views=3)
    c = res.calibration
    kr = radial_taylor_coefficients(n_w)
    g = np.zeros(N_GLOBAL)
    for side, (K, D) in (("left", (c.K_left, c.dist_left)), ("right", (c.K_right, c.dist_right))):
        k1 = (D[0] - kr[0]) / n_w ** 2
        k2 = (D[1] - kr[1]) / n_w ** 4
        k3 = (D[4] - kr[2]) / n_w ** 6
        vals = [K[0, 0] / n_w, K[1, 1] / n_w, K[0, 2], K[1, 2], k1, k2, D[2] / n_w, D[3] / n_w, k3]
        for name, v in zip(INTRINSIC_PARAMETERS, vals):
            g[PARAMETER_INDEX[f"{name}_{side}"]] = v
    g[[PARAMETER_INDEX["rx"], PARAMETER_INDEX["ry"], PARAMETER_INDEX["rz"]]] = cv2.Rodrigues(c.R)[0].ravel()
    g[[PARAMETER_INDEX["Tx"], PARAMETER_INDEX["Ty"], PARAMETER_INDEX["Tz"]]] = c.T
    delta = virtual_centre_shift_m(port0, n_w)
    poses = [np.concatenate([r, t - [0.0, 0.0, delta]]) for r, t in zip(res.board_rvecs,
                                                                         res.board_tvecs)]
    return g, np.concatenate(poses)


def _fixed_housing(housing: HousingPriors, glass_thickness_m: float | None,
                   glass_index: float) -> tuple[float | None, float]:
    """The fixed glass thickness and index, from ``housing`` where it holds them fixed.

    Raises
    ------
    InputError
        The thickness is given twice (``glass_thickness_m`` and a housing prior).
    """
    t = housing.glass_thickness
    if t is not None and glass_thickness_m is not None:
        raise InputError(f"expected the glass thickness once, got {glass_thickness_m * 1e3:g} mm "
                         f"and a housing prior of {t.value * 1e3:g} mm")
    if t is not None and t.fixed:
        glass_thickness_m = t.value
    if housing.glass_index is not None:
        glass_index = housing.glass_index.value
    return glass_thickness_m, float(glass_index)


def _prior_terms(housing: HousingPriors, air: StereoCalibration | None, air_lens_sd: dict | None,
                 free: np.ndarray, air_extrinsics_sd: dict | None = None) -> dict:
    """The prior rows (:class:`AdjustmentProblem` keywords) of the free parameters: the
    housing's toleranced values and, with ``air``, its lenses at ``air_lens_sd`` and its
    extrinsics at ``air_extrinsics_sd``."""
    rows = []
    for key, prior in (("d", housing.port_distance), ("t", housing.glass_thickness)):
        if prior is not None and not prior.fixed:
            rows += [(f"{key}_{side}", prior.value, prior.sd) for side in _SIDES]
    if housing.glass_index is not None and not housing.glass_index.fixed:
        rows.append(("n_g", housing.glass_index.value, housing.glass_index.sd))
    if air is not None:
        g = lens_parameters(air)
        rows += [(f"{p}_{side}", float(g[PARAMETER_INDEX[f"{p}_{side}"]]), float(air_lens_sd[p]))
                 for side in _SIDES for p in INTRINSIC_PARAMETERS]
        if air_extrinsics_sd is not None:
            rows += [(p, float(g[PARAMETER_INDEX[p]]), float(air_extrinsics_sd[p]))
                     for p in EXTRINSIC_PARAMETERS]
    rows = [r for r in rows if free[PARAMETER_INDEX[r[0]]]]
    if not rows:
        return {}
    return {"prior_index": np.array([PARAMETER_INDEX[n] for n, _, _ in rows]),
            "prior_mean": np.array([m for _, m, _ in rows], float),
            "prior_sd": np.array([sd for _, _, sd in rows], float)}


def _bound(i: int) -> tuple[float, float]:
    """Physical range (:data:`_BOUNDS`) of global parameter ``i``; unbounded if none."""
    name = GLOBAL_PARAMETERS[i]
    return _BOUNDS.get(name, _BOUNDS.get(name.rsplit("_", 1)[0], (-np.inf, np.inf)))


def _outside(full: np.ndarray, free: np.ndarray) -> list[int]:
    """Free global parameters outside their physical range (:data:`_BOUNDS`)."""
    return [int(i) for i in np.flatnonzero(free[:N_GLOBAL])
            if not _bound(int(i))[0] <= full[i] <= _bound(int(i))[1]]


def _staged_start(problem: AdjustmentProblem, starts_m: tuple[float, ...]
                  ) -> tuple[AdjustmentProblem, list[str]]:
    """First stage: the lenses, the glass and the tilts held, the port distances, n_w, the
    extrinsics and the poses adjusted, from each start distance until one ends inside the
    physical range. Returns the problem started from that solution (weighing its priors
    by that stage's corner noise) and a note.

    The lenses held, d is seen through the caustic without the lens' trade-offs, so this
    stage lands near the physical solution where a start at a wrong d lets the full
    adjustment wander (docs/refractive-calibration.md).
    """
    stage = problem.free.copy()
    held = [f"{p}_{s}" for s in _SIDES for p in INTRINSIC_PARAMETERS + ("t", "tilt_x", "tilt_y")]
    for name in held + ["n_g"]:
        stage[PARAMETER_INDEX[name]] = False
    if not any(stage[PARAMETER_INDEX[f"d_{s}"]] for s in _SIDES):
        return problem, []
    tried = []
    for d in starts_m:
        base = problem.base.copy()
        for side in _SIDES:
            if problem.free[PARAMETER_INDEX[f"d_{side}"]]:
                base[PARAMETER_INDEX[f"d_{side}"]] = d
        first = replace(problem, free=stage, base=base)
        sol, _ = adjust(first)
        full = first.full(sol.x)
        tried.append(d)
        if not _outside(full, stage):
            r = sol.fun[:first.n_data]
            s_px = float(np.sqrt(r @ r / max(r.size - sol.x.size, 1)))
            note = (f"staged solve: port distances and n_w first with the lenses held (start "
                    f"d {d * 1e3:g} mm" + (f", after {len(tried) - 1} start(s) that left the "
                                             f"physical range" if len(tried) > 1 else "") + ")")
            return replace(problem, base=full, prior_scale_px=max(s_px, 0.02)), [note]
    return problem, [f"staged solve: no start ({', '.join(f'{d * 1e3:g}' for d in tried)} mm) "
                     "stayed in the physical range with the lenses held; adjusted from the "
                     "first"]


def _held_out_rms(g: np.ndarray, views: StereoViews, glass_index: float, n_w: float) -> float:
    """Stereo RMS (px) of ``views`` reprojected with the global vector ``g``, only their
    board poses fitted."""
    port = FlatPort(0.5 * (g[PARAMETER_INDEX["d_left"]] + g[PARAMETER_INDEX["d_right"]]),
                    0.5 * (g[PARAMETER_INDEX["t_left"]] + g[PARAMETER_INDEX["t_right"]]),
                    glass_index)
    base = np.concatenate([g, pnp_poses(views, g, n_w, port)])
    free = np.zeros(base.size, bool)
    free[N_GLOBAL:] = True
    obs = tuple(np.stack([np.asarray(c, np.float64) for c in corners])
                for corners in (views.left_px, views.right_px))
    problem = AdjustmentProblem(views.board.object_points(np.float64), obs, glass_index, free,
                                base, np.ones(len(views.names), bool))
    sol, _ = adjust(problem)
    return reprojection_rms(problem.corner_residuals(sol.fun))[1]["stereo"]


def _prior_notes(problem: AdjustmentProblem, estimates: dict) -> list[str]:
    """Which toleranced quantities the views determined and which their prior held."""
    notes, lens = [], []
    for i, mean, sd in zip(problem.prior_index, problem.prior_mean, problem.prior_sd):
        name = GLOBAL_PARAMETERS[int(i)]
        value, std = estimates[name]
        if name.split("_")[0] in INTRINSIC_PARAMETERS:
            lens.append((std or 0.0) / sd)
            continue
        held = std is not None and std > UNDETERMINED_RATIO * sd
        notes.append(f"{name} {_physical(name, value)} +- {_physical(name, std or 0.0)} against "
                     f"its prior {_physical(name, mean)} +- {_physical(name, sd)}: "
                     + ("not determined by the views, held at its prior (its width is in the "
                        "standard deviations)" if held else "determined by the views"))
    if lens:
        notes.append(f"lens models re-fitted with the air calibration as a prior; the water "
                     f"views narrowed their tolerances to {min(lens):.2f}-{max(lens):.2f} of "
                     "the prior's")
    return notes


#: The water views that narrow d: tilted, near the corners, some farther (the measurement
#: behind it: docs/refractive-calibration.md, 28-view sets).
MORE_VIEWS_HINT = ("add water views tilted up to 45 degrees with the board near the image "
                   "corners, some farther away (to 1.5 m) so that it fits there")


def water_views_for_port_sd(n_views: int, sd_m: float, target_sd_m: float = PORT_SD_WARN_M
                            ) -> int:
    """The fewest water views like these that could state the port distance to ``target_sd_m``.

    Parameters
    ----------
    n_views : int
        Water views in the adjustment.
    sd_m : float
        The port distance's stated sd from them, m.
    target_sd_m : float, optional
        The sd wanted, m (:data:`PORT_SD_WARN_M`: 1 mm at 2 sd).

    Returns
    -------
    int
        :math:`\\lceil n\\,(s / s^*)^2 \\rceil`, at least ``n_views``.

    Notes
    -----
    A sd that fell as :math:`1 / \\sqrt{n}` would reach :math:`s^*` there; it falls more
    slowly (the lenses, the air views and the priors do not grow with the water views:
    28 -> 56 water views of one rendered rig took the joint routes' sd from 0.38 to 0.31 mm,
    not 0.27; docs/refractive-calibration.md), so this is a lower bound.
    """
    return max(int(n_views), math.ceil(n_views * (sd_m / target_sd_m) ** 2))


def _narrow_port_hint(*, air_views, air_views_bare: bool, housing: HousingPriors,
                      lens_prior: bool, n_water_views: int, d_sd_m: float) -> str:
    """What would determine the port distance better, for the loose-port warning and
    refusal: the inputs this run lacks, then more water views (how many at least)."""
    more = water_views_for_port_sd(n_water_views, d_sd_m)
    return (("" if air_views is not None and air_views_bare else
             "add board views in air with the ports off (--air-views DIR --air-views-bare); ")
            + ("" if housing.port_distance is not None else
               "give the housing's port distance with its tolerance (--port-distance "
               "10mm+-1mm); ")
            + ("hold the air calibration's lenses (--air-lenses exact) if it was made from "
               "bare-lens views; " if lens_prior else "")
            + MORE_VIEWS_HINT + f" (at least {more} water views like these in all for "
            f"+- {PORT_SD_WARN_M * 1e3:.1f} mm, against the {n_water_views} here)")


def _refusal(full: np.ndarray, outside: list[int], *, air, air_views, air_views_bare: bool,
             housing: HousingPriors, glass_thickness_m, water_index) -> str:
    """The message of a solution outside the physical range: what was wrong, and which input
    would make the adjustment work."""
    got = ", ".join(f"{GLOBAL_PARAMETERS[i]} = {_physical(GLOBAL_PARAMETERS[i], full[i])} "
                    f"(range {_physical(GLOBAL_PARAMETERS[i], _bound(i)[0])} to "
                    f"{_physical(GLOBAL_PARAMETERS[i], _bound(i)[1])})" for i in outside)
    fixes = []
    if water_index is not None:
        fixes.append(f"the given --water-index {water_index:g} may be wrong (leave it out to "
                     "estimate it)")
    if glass_thickness_m is None and housing.glass_thickness is None:
        fixes.append("give the glass thickness from the housing's datasheet "
                     "(--glass-thickness 8mm, or 8mm+-0.5mm): d and t are told apart only by "
                     "the caustic")
    if housing.port_distance is None:
        fixes.append("give the port distance with its tolerance (--port-distance 10mm+-3mm)")
    if air_views is None or not air_views_bare:
        fixes.append("add board views in air with the ports off (--air-views DIR "
                     "--air-views-bare): held or through-port lenses' small errors at the image "
                     "edges move d by millimetres")
    fixes.append(MORE_VIEWS_HINT)
    return (f"expected physical port and water values, got {got}; to make it work: "
            + "; ".join(fixes))


def _thickness_refusal(loose: dict, estimates: dict) -> str:
    """The message of a freely estimated glass thickness the views did not determine."""
    got = ", ".join(f"t_{side} {_physical('t_', v)} +- {_physical('t_', sd)}"
                    for side, (v, sd) in loose.items())
    d = ", ".join(f"d_{side} {_physical('d_', estimates[f'd_{side}'][0])} +- "
                  f"{_physical('d_', estimates[f'd_{side}'][1] or 0.0)}" for side in _SIDES)
    return (f"expected the views to determine the glass thickness, got {got} (1 sd; with it "
            f"{d}): d and t are told apart only by the caustic; give the thickness from the "
            "housing's datasheet (--glass-thickness 8mm, or 8mm+-0.5mm)")


def calibrate_refractive(views: StereoViews, *, air: StereoCalibration | None = None,
                         air_views: StereoViews | None = None, air_views_bare: bool = False,
                         water_index: float | None = None, glass_thickness_m: float | None = None,
                         glass_index: float = 1.52, estimate_tilt: bool = True,
                         estimate_extrinsics: bool = True, initial_distance_m: float = 0.010,
                         initial_thickness_m: float = 0.010, initial_water_index: float = 1.337,
                         loss: str = "linear", loss_scale_px: float = 0.3,
                         alpha: float = 0.0, source: str = "uwrange calibrate --refractive",
                         housing: HousingPriors | None = None, air_lens_sd: dict | None = None,
                         extra_starts_m: tuple[float, ...] = (0.003, 0.03),
                         held_out_every: int = 0,
                         prune_air_outliers: bool = True,
                         air_extrinsics_sd: dict | None = None,
                         accept_loose_port: bool = False,
                         view_weight_passes: int = VIEW_WEIGHT_PASSES
                         ) -> RefractiveCalibrationResult:
    """Estimate the flat ports (and n_w) of a stereo rig from in-water board views.

    Parameters
    ----------
    views : StereoViews
        In-water views (:func:`~uwrange.calib.zhang.detect_views`), board in both images.
    air : StereoCalibration, optional
        In-air calibration (model ``none``) of the same rig: its lens models are held fixed
        (their covariance, where the file has one, carried into every stated sd and the
        written covariance by :func:`~uwrange.calib.covariance.two_stage_covariance`) and
        its extrinsics start the search (unless ``air_views`` are given). Without either, the
        lens models are estimated jointly from the water views, started from an in-water
        Zhang calibration, and ``water_index`` is required.
    air_views : StereoViews, optional
        Board views of the same rig in air, *through the same ports* (the usual housed-camera
        air calibration), same board. Adjusted jointly with the water views, with the lens
        models free: the air views fix the focal lengths and the port's plate shift, so n_w
        and the lens are told apart and an air calibration's plate bias (an air calibration
        through the port is not single-viewpoint, docs/optics.md §2j) does not enter.
    air_views_bare : bool, optional
        The ``air_views`` were taken with the ports off (the bare lenses, before the housing):
        they are projected without a port, so they fix the lenses and the water views alone
        fix the ports. The lenses' uncertainty then enters the ports' covariance through the
        adjustment itself.
    water_index : float, optional
        n_w; estimated when None (needs ``air``).
    glass_thickness_m : float, optional
        Port thickness t (both cameras); estimated when None (then d and t trade off: see the
        module notes).
    glass_index : float, optional
        n_g (fixed).
    estimate_tilt : bool, optional
        Estimate each port normal's two tilt angles (else aligned ports).
    estimate_extrinsics : bool, optional
        Refine R, T in water (else keep the air calibration's; needs ``air``).
    initial_distance_m, initial_thickness_m, initial_water_index : float, optional
        Starting values of d (both cameras), t (when estimated) and n_w (when estimated).
    alpha : float, optional
        Rectification free scaling.
    source : str, optional
        Recorded in the calibration.
    housing : HousingPriors, optional
        The datasheet's port distance, glass thickness and glass index: each fixed (a
        :class:`~uwrange.calib.priors.Prior` without ``sd``) or a weighted prior
        (:mod:`uwrange.calib.priors`); a fixed thickness is ``glass_thickness_m``, a fixed
        index ``glass_index`` (give either, not both).
    air_lens_sd : dict, optional
        With ``air`` and no ``air_views``: the air calibration's lenses become priors of these
        standard deviations (``{"fx": px, ..., "k3": ...}``, keys of
        :data:`INTRINSIC_PARAMETERS`; e.g. :data:`~uwrange.calib.priors.DEFAULT_LENS_SD`)
        and are re-fitted with the water views, instead of held exact (None).
    extra_starts_m : tuple of float, optional
        Further port distances to start the first stage from when the first start ends
        outside the physical range.
    held_out_every : int, optional
        Leave every k-th water view out of the adjustment and reproject its corners with the
        result (only its board pose fitted): ``rms_px["held_out"]``, a note, and a warning
        when it is over twice the fit's (0: no check).
    air_extrinsics_sd : dict, optional
        With ``air_lens_sd``: the air calibration's extrinsics become priors too, of these
        standard deviations (``{"rx": rad, ..., "Tz": m}``, keys of
        :data:`EXTRINSIC_PARAMETERS`), instead of free in water.
    prune_air_outliers : bool, optional
        With ``air_views``: drop the air views that reproject far worse than the others
        (:func:`~uwrange.calib.zhang.outlier_views` on the joint fit's per-view RMS; their
        corners are most likely wrong) and adjust again without them, once, keeping at least
        3; a warning names what was dropped. False keeps every view and only warns.
    accept_loose_port : bool, optional
        Return a calibration whose port distance the views determine only to more than
        :data:`PORT_SD_REFUSE_M` (1 sd), with a warning, instead of refusing it. Such a d
        missed 1 mm on every rendered rig where it occurred (the air file as a lens prior,
        an air file of worse corners, water views alone), while its depths at the views'
        distances often held (docs/refractive-calibration.md, "Refused where d is loose").
    view_weight_passes : int, optional
        After the plain adjustment, this many re-solves with each camera's corners in each
        view weighted by the inverse of their own noise (:func:`view_noise_weights`); 0
        weighs every corner alike.

    Returns
    -------
    RefractiveCalibrationResult

    Raises
    ------
    InputError
        Water index missing without an air calibration, an air calibration that is not one,
        fixed extrinsics without one, or a value out of range.
    CalibrationError
        Fewer than 3 views, the optimiser failed, left and right look swapped (the right
        camera's centre left of the left one's), or the port distance's sd is over
        :data:`PORT_SD_REFUSE_M` without ``accept_loose_port``.
    """
    if air is not None and (air.calibrated_in != "air" or air.refraction_model != "none"
                            or air.prerectified):
        raise InputError(f"expected an in-air calibration (model none) for --air-calib, got one "
                         f"calibrated in {air.calibrated_in} with model {air.refraction_model!r}")
    if air is None and air_views is None and water_index is None:
        raise InputError("expected --water-index when neither --air-calib nor --air-views is "
                         "given: without the air lens model the water index and the focal "
                         "length are degenerate (f_water = n_w f_air)")
    if air_views is not None and (air_views.board.n_corners != views.board.n_corners
                                  or tuple(air_views.image_size) != tuple(views.image_size)):
        raise InputError(f"expected air views of the same board and image size, got "
                         f"{air_views.board.cols}x{air_views.board.rows} at {air_views.image_size} "
                         f"vs {views.board.cols}x{views.board.rows} at {views.image_size}")
    _bare_needs_air_views(air_views_bare, air_views)
    if air is None and not estimate_extrinsics:
        raise InputError("expected --air-calib to keep the air extrinsics fixed, got none")
    if water_index is not None and not 1.30 <= water_index <= 1.40:
        raise InputError(f"expected a water index in 1.30-1.40, got {water_index}")
    if glass_thickness_m is not None and not 0.0 <= glass_thickness_m <= 0.1:
        raise InputError(f"expected a glass thickness in 0-100 mm, got {glass_thickness_m} m")
    if len(views.names) < 3:
        raise CalibrationError(f"expected at least 3 in-water views with the board in both "
                               f"images, got {len(views.names)}; take more views")
    if air_lens_sd is not None and set(air_lens_sd) != set(INTRINSIC_PARAMETERS):
        raise InputError(f"expected lens tolerances for {', '.join(INTRINSIC_PARAMETERS)}, got "
                         f"{', '.join(sorted(air_lens_sd))}")
    if air_extrinsics_sd is not None and (air_lens_sd is None or air is None
                                          or set(air_extrinsics_sd) != set(EXTRINSIC_PARAMETERS)):
        raise InputError(f"expected extrinsic tolerances for {', '.join(EXTRINSIC_PARAMETERS)} "
                         f"with an air calibration and its lens tolerances, got "
                         f"{', '.join(sorted(air_extrinsics_sd)) or 'none'}"
                         + ("" if air_lens_sd is not None and air is not None
                            else " without them"))
    if air is not None and tuple(air.image_size) != tuple(views.image_size):
        raise InputError(f"expected the air calibration's image size {air.image_size}, got "
                         f"views of {views.image_size}")
    for set_views in (views,) if air_views is None else (views, air_views):
        _check_corners(set_views)
    held_out = None
    if held_out_every:
        if held_out_every < 2 or len(views.names) < 2 * held_out_every:
            raise InputError(f"expected a held-out step of at least 2 and at least twice as "
                             f"many views, got every {held_out_every} of {len(views.names)}")
        k = held_out_every
        held_out = views.subset([i for i in range(len(views.names)) if i % k == k - 1])
        views = views.subset([i for i in range(len(views.names)) if i % k != k - 1])
    housing = HousingPriors() if housing is None else housing
    glass_thickness_m, glass_index = _fixed_housing(housing, glass_thickness_m, glass_index)
    n_w0 = initial_water_index if water_index is None else float(water_index)
    t0 = initial_thickness_m if glass_thickness_m is None else float(glass_thickness_m)
    if housing.glass_thickness is not None and glass_thickness_m is None:
        t0 = housing.glass_thickness.value
    d0 = initial_distance_m if housing.port_distance is None else housing.port_distance.value
    port0 = FlatPort(d0, t0, glass_index)
    if air is None and air_views is not None:
        air = calibrate_views(air_views, medium="air", prune_k=None, min_views=3).calibration
        air_from_views = True
    else:
        air_from_views = False
    if air is not None:
        g = lens_parameters(air)
        _check_views_left_is_left(views, g, n_w0, port0)
        poses = pnp_poses(views, g, n_w0, port0)
    else:
        g, poses = _init_from_water_zhang(views, n_w0, port0)
    in_water = np.ones(len(views.names), bool)
    all_left, all_right = list(views.left_px), list(views.right_px)
    if air_views is not None:
        # A bare lens is the port of zero thickness in air: no shift, no plate.
        dry_port = FlatPort(port0.distance_m, 0.0, glass_index) if air_views_bare else port0
        poses = np.concatenate([poses, pnp_poses(air_views, g, 1.0, dry_port)])
        in_water = np.concatenate([in_water, np.zeros(len(air_views.names), bool)])
        all_left += list(air_views.left_px)
        all_right += list(air_views.right_px)
    lens_prior = air is not None and air_views is None and air_lens_sd is not None
    lenses_free = air is None or air_views is not None or lens_prior
    g[PARAMETER_INDEX["n_w"]] = n_w0
    g[PARAMETER_INDEX["n_g"]] = glass_index
    for side in _SIDES:
        g[PARAMETER_INDEX[f"d_{side}"]] = d0
        g[PARAMETER_INDEX[f"t_{side}"]] = t0
    base = np.concatenate([g, poses])
    free = np.ones(base.size, bool)
    fixed = {"n_g"} if housing.glass_index is None or housing.glass_index.fixed else set()
    if water_index is not None:
        fixed.add("n_w")
    for side in _SIDES:
        if glass_thickness_m is not None:
            fixed.add(f"t_{side}")
        if housing.port_distance is not None and housing.port_distance.fixed:
            fixed.add(f"d_{side}")
        if not estimate_tilt:
            fixed.update({f"tilt_x_{side}", f"tilt_y_{side}"})
        if not lenses_free:
            fixed.update(f"{p}_{side}" for p in INTRINSIC_PARAMETERS)
    if not estimate_extrinsics:
        fixed.update({"rx", "ry", "rz", "Tx", "Ty", "Tz"})
    for name in fixed:
        free[PARAMETER_INDEX[name]] = False
    priors = _prior_terms(housing, air if lens_prior else None, air_lens_sd, free,
                          air_extrinsics_sd)
    obs = tuple(np.stack([np.asarray(c, np.float64) for c in corners])
                for corners in (all_left, all_right))
    problem = AdjustmentProblem(views.board.object_points(np.float64), obs, float(glass_index), free,
                       base, in_water, bare_air=air_views_bare, **priors)
    problem, stage_notes = _staged_start(problem, (d0,) + tuple(extra_starts_m))
    problem, sol, cov = _adjust_reweighed(problem, bool(priors), loss, loss_scale_px)
    dropped = ""
    if air_views is not None and prune_air_outliers:
        res_air = problem.corner_residuals(sol.fun)[:, ~in_water]
        bad = _air_outliers(res_air)
        if bad.size and len(air_views.names) - bad.size >= 3:
            # Their wrong corners pull the lenses and so d (measured:
            # docs/refractive-calibration.md): adjust again from here without them.
            dropped = _air_outlier_text(air_views, res_air, bad, dropped=True)
            keep_air = np.ones(len(air_views.names), bool)
            keep_air[bad] = False
            keep = np.concatenate([in_water[in_water], keep_air])
            problem = _without_views(problem, sol.x, keep)
            in_water = in_water[keep]
            air_views = air_views.subset(np.flatnonzero(keep_air).tolist())
            problem, sol, cov = _adjust_reweighed(problem, bool(priors), loss, loss_scale_px)
    problem, sol, cov = _adjust_views_weighed(problem, sol, cov, bool(priors), loss,
                                              loss_scale_px, view_weight_passes)
    full = problem.full(sol.x)
    free_idx = np.flatnonzero(free)
    gfree = [i for i in free_idx if i < N_GLOBAL]
    pos = {int(i): k for k, i in enumerate(free_idx)}
    estimates = parameter_estimates(full, free, cov)
    gpos = [pos[i] for i in gfree]
    gcov = cov[np.ix_(gpos, gpos)]
    gnames = tuple(GLOBAL_PARAMETERS[i] for i in gfree)
    gstd = np.sqrt(np.maximum(np.diag(gcov), 1e-300))
    corr = gcov / np.outer(gstd, gstd)
    correlations = {}
    for a in range(len(gnames)):
        for b in range(a + 1, len(gnames)):
            if abs(corr[a, b]) >= CORRELATION_WARN:
                correlations[(gnames[a], gnames[b])] = float(corr[a, b])
    outside = _outside(full, free)
    if outside:
        raise CalibrationError(_refusal(full, outside, air=air, air_views=air_views,
                                        air_views_bare=air_views_bare, housing=housing,
                                        glass_thickness_m=glass_thickness_m,
                                        water_index=water_index))
    if not lenses_free:
        # The fixed lenses' own error, where the air file states it, goes into the file with
        # what the adjustment's parameters do to absorb it, and into every stated sd: the
        # refusals and warnings below judge the port by what the file will carry.
        gnames, gcov = _with_lens_covariance(problem, sol, cov, full, gfree, gnames, gcov, air)
        estimates = _stated_sd(estimates, gnames, gcov)
    if glass_thickness_m is None and housing.glass_thickness is None:
        loose_t = {side: estimates[f"t_{side}"] for side in _SIDES
                   if (estimates[f"t_{side}"][1] or 0.0) > THICKNESS_SD_REFUSE_M}
        if loose_t:
            raise CalibrationError(_thickness_refusal(loose_t, estimates))
    notes = _notes(None if air_from_views else air, air_views, water_index, glass_thickness_m,
                   estimate_tilt, estimate_extrinsics, correlations, air_views_bare=air_views_bare,
                   lens_prior=lens_prior, housing=housing)
    notes += stage_notes + _prior_notes(problem, estimates)
    # Residuals and the calibration.
    res_all = problem.corner_residuals(sol.fun)
    per_view, rms = reprojection_rms(res_all[:, in_water])
    air_outliers = ""
    if air_views is not None:
        rms["air_stereo"] = float(np.sqrt(np.mean(np.sum(res_all[:, ~in_water] ** 2, axis=3))))
        bad = _air_outliers(res_all[:, ~in_water])
        air_outliers = _air_outlier_text(air_views, res_all[:, ~in_water], bad) if bad.size else ""
    gfull = full[:N_GLOBAL]
    glass_index = problem.glass(gfull)
    ports = {side: FlatPort(float(gfull[PARAMETER_INDEX[f"d_{side}"]]), float(gfull[PARAMETER_INDEX[f"t_{side}"]]),
                            glass_index,
                            tuple(port_normal_from_tilt(gfull[PARAMETER_INDEX[f"tilt_x_{side}"]],
                                                        gfull[PARAMETER_INDEX[f"tilt_y_{side}"]])))
             for side in _SIDES}
    n_w = float(gfull[PARAMETER_INDEX["n_w"]])
    mean_port = FlatPort(0.5 * (ports["left"].distance_m + ports["right"].distance_m),
                         0.5 * (ports["left"].thickness_m + ports["right"].thickness_m), glass_index)
    delta = virtual_centre_shift_m(mean_port, n_w)
    K1, D1, K2, D2, R, T = rig_of(gfull)
    if not lenses_free:
        # Keep the air file's own coefficient count (e.g. rational) when the lenses were fixed.
        D1, D2 = air.dist_left.copy(), air.dist_right.copy()
    # Which camera is left, as the plain calibration checks (zhang.py): swapped images fit as
    # well and every depth is then wrong. Without an air calibration the in-water
    # Zhang start has already checked it; with --air-calib the adjustment starts from the air
    # extrinsics and this is the check.
    _check_left_is_left(R, T)
    R1, R2, P1, P2, Q = stereo_rectify(K1, D1, K2, D2, R, T, views.image_size,
                                       refraction_model="raytrace", water_index=n_w,
                                       centre_shift_m=delta, alpha=alpha)
    calib = StereoCalibration(
        K_left=K1, dist_left=D1, K_right=K2, dist_right=D2, R=R, T=T,
        image_size=views.image_size, medium="water", refraction_model="raytrace",
        R1=R1, R2=R2, P1=P1, P2=P2, Q=Q, calibrated_in="water", water_index=n_w,
        port_distance_m=mean_port.distance_m, port_thickness_m=mean_port.thickness_m,
        port_glass_index=glass_index, centre_shift_m=delta, rms_px=rms,
        per_view_rms_px=per_view, view_names=views.names, source=source,
        port_left=ports["left"], port_right=ports["right"], parameter_names=gnames,
        parameter_covariance=gcov)
    epi, _ = epipolar_error_px(list(views.left_px), list(views.right_px), calib)
    calib = calib.replace(epipolar_error_px=epi)
    warnings = list(views.warnings) + [w for w in (dropped, air_outliers) if w]
    if held_out is not None:
        rms["held_out"] = _held_out_rms(gfull, held_out, glass_index, n_w)
        notes.append(f"held-out check: {len(held_out.names)} water views left out of the "
                     f"adjustment reproject at {rms['held_out']:.3f} px RMS (the fit's "
                     f"{rms['stereo']:.3f} px)")
        if rms["held_out"] > 2.0 * rms["stereo"] + 0.05:
            warnings.append(f"the views left out reproject at {rms['held_out']:.2f} px against "
                            f"the fit's {rms['stereo']:.2f} px: the calibration does not "
                            "generalise; add views over the whole image")
    d_sd_m = max(estimates[f"d_{side}"][1] or 0.0 for side in _SIDES)
    if d_sd_m > PORT_SD_WARN_M:
        narrow = _narrow_port_hint(air_views=air_views, air_views_bare=air_views_bare,
                                   housing=housing, lens_prior=lens_prior,
                                   n_water_views=int(np.count_nonzero(in_water)),
                                   d_sd_m=d_sd_m)
        if d_sd_m > PORT_SD_REFUSE_M and not accept_loose_port:
            raise CalibrationError(
                f"expected the port distance determined to {PORT_SD_REFUSE_M * 1e3:.0f} mm "
                f"(1 sd), got +- {d_sd_m * 1e3:.2f} mm from these views; {narrow}; or write "
                "it anyway with --accept-loose-port (its depths can still hold at the views' "
                "distances, its port distance not)")
        warnings.append(f"the port distance is determined only to +- {d_sd_m * 1e3:.1f} mm "
                        f"(1 sd) by these views; to narrow it: {narrow}")
    if rms["stereo"] > 1.0:
        warnings.append(f"reprojection RMS {rms['stereo']:.2f} px is large for a flat-port model: "
                        "a term is missing (tilt not estimated?) or some corners are wrong")
    pose_arr = full[N_GLOBAL:].reshape(-1, 6)[in_water]
    calib = calib.replace(board_depth_m=board_depth_range_m(
        [views.object_points(k, np.float64) for k in range(len(views.names))],
        pose_arr[:, :3], pose_arr[:, 3:]))
    return RefractiveCalibrationResult(calib, estimates, correlations, rms, per_view, views,
                                       pose_arr[:, :3].copy(), pose_arr[:, 3:].copy(),
                                       tuple(notes), int(sol.nfev), tuple(warnings))


def _adjust_reweighed(problem: AdjustmentProblem, priors: bool, loss: str, loss_scale_px: float):
    """:func:`adjust`, then once more if the priors were weighed by a corner noise more than
    30 % off the fit's (the priors weigh by it). Returns ``(problem, sol, cov)``."""
    sol, cov = adjust(problem, loss=loss, loss_scale_px=loss_scale_px)
    s_px = float(np.sqrt(np.mean(sol.fun[:problem.n_data] ** 2)))
    if priors and abs(s_px / problem.prior_scale_px - 1.0) > 0.3:
        problem = replace(problem, base=problem.full(sol.x), prior_scale_px=s_px)
        sol, cov = adjust(problem, loss=loss, loss_scale_px=loss_scale_px)
    return problem, sol, cov


def view_noise_weights(res: np.ndarray) -> np.ndarray:
    """Weights of each camera's corners in each view from their residuals: ``s / s_cv``.

    Parameters
    ----------
    res : ndarray, shape (2, V, N, 2)
        The corners' residuals of an adjustment, px, unweighted
        (:meth:`AdjustmentProblem.corner_residuals`).

    Returns
    -------
    ndarray, shape (2, V)
        ``s / s_cv``: ``s_cv`` the RMS of camera c's residuals in view v (at least
        :data:`_MIN_VIEW_NOISE_PX`), ``s`` the RMS of all of them.

    Notes
    -----
    The plain adjustment takes every corner's error as the same normal noise. It is not: a
    far, tilted or blurred board is located worse than a near, square-on one, and a few such
    views then steer the port distance (measured: docs/refractive-calibration.md, "Each view
    weighed by its own corner noise"). Least squares is then best with each
    observation weighted by the inverse of its own standard deviation; the views' variances
    are estimated from their residuals (variance component estimation: Förstner, Z. Vermess.
    104, 1979; Koch, *Parameter Estimation and Hypothesis Testing in Linear Models*, 2nd ed.,
    §3.6). Each view has 4N corner coordinates and 6 pose parameters of its own, so its
    redundancy is close to 1 and is not corrected for. With the weights ``s / s_cv`` every
    weighted block has the RMS ``s``: the weighted residuals keep the corners' scale, which
    the priors (:attr:`AdjustmentProblem.prior_scale_px`) and :func:`covariance` use.
    """
    res = np.asarray(res, np.float64)
    s_cv = np.sqrt(np.mean(res ** 2, axis=(2, 3)))
    return float(np.sqrt(np.mean(res ** 2))) / np.maximum(s_cv, _MIN_VIEW_NOISE_PX)


def _adjust_views_weighed(problem: AdjustmentProblem, sol, cov, priors: bool, loss: str,
                          loss_scale_px: float, passes: int):
    """``passes`` re-solves of ``problem`` from ``sol``, each with the views weighed by the
    noise of the last solution's residuals (:func:`view_noise_weights`).
    Returns ``(problem, sol, cov)``."""
    for _ in range(passes):
        weight = view_noise_weights(problem.corner_residuals(sol.fun))
        problem = replace(problem, base=problem.full(sol.x), view_weight=weight)
        problem, sol, cov = _adjust_reweighed(problem, priors, loss, loss_scale_px)
    return problem, sol, cov


def _without_views(problem: AdjustmentProblem, x: np.ndarray, keep: np.ndarray
                   ) -> AdjustmentProblem:
    """``problem`` with only the views ``keep`` (bool, one per view), started from ``x``."""
    full = problem.full(x)
    poses = full[N_GLOBAL:].reshape(-1, 6)[keep].ravel()
    free_poses = problem.free[N_GLOBAL:].reshape(-1, 6)[keep].ravel()
    return replace(problem, obs=tuple(o[keep] for o in problem.obs),
                   base=np.concatenate([full[:N_GLOBAL], poses]),
                   free=np.concatenate([problem.free[:N_GLOBAL], free_poses]),
                   in_water=problem.in_water[keep],
                   view_weight=None if problem.view_weight is None
                   else problem.view_weight[:, keep])


def _air_outliers(res_air: np.ndarray) -> np.ndarray:
    """Indices of the air views that reproject far worse than the others: ``calibrate``'s
    outlier rule (:func:`~uwrange.calib.zhang.outlier_views`) on residuals ``(2, V, N, 2)``."""
    per_view, _ = reprojection_rms(res_air)
    return np.flatnonzero(outlier_views(tuple(per_view.T)))


def _air_outlier_text(air_views: StereoViews, res_air: np.ndarray, bad: np.ndarray, *,
                      dropped: bool = False) -> str:
    """The warning naming the air views ``bad`` with their RMS: dropped (and adjusted again
    without them), or kept, with what to do.

    In a joint fit the air views' corners fix the lenses and so the port distance: wrong
    corners there move d (measured: docs/refractive-calibration.md).
    """
    per_view, _ = reprojection_rms(res_air)
    worst = ", ".join(f"{air_views.names[i]} ({per_view[i, :2].max():.2f} px)" for i in bad)
    rule = (f"over {DEFAULT_PRUNE_K:g} x the median view's "
            f"{float(np.median(per_view[:, :2])):.2f} px in one camera")
    if dropped:
        return (f"dropped {bad.size} air view(s) that reprojected far worse than the others "
                f"({rule}): {worst}; their corners are most likely wrong and pulled the lenses "
                "and the port distance, so the adjustment was repeated without them "
                "(--keep-air-outliers keeps every air view)")
    return (f"air views reproject far worse than the others ({rule}): {worst}; their corners "
            "are most likely wrong and pull the lenses and the port distance: remove them from "
            "the --air-views folder and calibrate again")


def _with_lens_covariance(problem, sol, cov, full, gfree, gnames, gcov, air):
    """``gnames, gcov`` extended by the held lenses (:func:`two_stage_covariance`), or as they
    are where the air file carries no lens covariance."""
    lens = LENS_PARAMETER_NAMES
    cov_lens = fixed_lens_covariance(air, lens)
    if cov_lens is None:
        return gnames, gcov
    idx = np.array([PARAMETER_INDEX[n] for n in lens])
    mask = np.zeros(problem.free.size, bool)
    mask[idx] = True
    held = dataclasses.replace(problem, free=mask, base=full)
    x0 = full[idx]
    steps = 0.5 * np.sqrt(np.maximum(np.diag(cov_lens), 1e-30))   # half a sigma: the data's scale
    jac_lens = np.empty((sol.fun.size, idx.size))
    for k, h in enumerate(steps):
        dx = np.zeros(idx.size)
        dx[k] = h
        jac_lens[:, k] = (held.residuals(x0 + dx) - held.residuals(x0 - dx)) / (2 * h)
    jac = sol.jac.toarray() if hasattr(sol.jac, "toarray") else np.asarray(sol.jac)
    joint = two_stage_covariance(jac, cov, jac_lens, cov_lens)
    pos = {int(i): k for k, i in enumerate(np.flatnonzero(problem.free))}
    keep = [pos[i] for i in gfree] + list(range(jac.shape[1], jac.shape[1] + idx.size))
    return tuple(gnames) + lens, joint[np.ix_(keep, keep)]


def _stated_sd(estimates: dict, names: tuple[str, ...], cov: np.ndarray) -> dict:
    """``estimates`` with the sd of every estimated parameter in ``names`` from ``cov``.

    With the lenses held, ``cov`` is the two-stage covariance (:func:`_with_lens_covariance`):
    the adjustment's own sd plus what the air file's lens error moves the parameter by. Held
    parameters keep ``None``.
    """
    out = dict(estimates)
    for k, name in enumerate(names):
        value, sd = estimates[name]
        if sd is not None:
            out[name] = (value, float(np.sqrt(max(cov[k, k], 0.0))))
    return out


def _notes(air, air_views, water_index, thickness, estimate_tilt, estimate_extrinsics,
           correlations, *, air_views_bare=False, lens_prior=False, housing=None) -> list[str]:
    housing = HousingPriors() if housing is None else housing
    notes = []
    if air_views is not None:
        notes.append(f"lens models estimated jointly with {len(air_views.names)} air views "
                     + ("of the bare lenses (ports off)" if air_views_bare
                        else "through the same ports"))
    elif air is not None and lens_prior:
        notes.append("lens models (K, dist) started from the air calibration and re-fitted "
                     "with it as a prior (tolerances: the note below)")
    elif air is not None and fixed_lens_covariance(air, LENS_PARAMETER_NAMES) is not None:
        notes.append("lens models (K, dist) held at the air calibration's; the standard "
                     "deviations and the file carry its lens covariance (what its lens error "
                     "moves every parameter by)")
    elif air is not None:
        # Without a lens covariance the held lenses count as exact; the note says what that
        # hides (measured in docs/refractive-calibration.md).
        notes.append("lens models (K, dist) held at the air calibration's; it carries no lens "
                     "covariance, so the standard deviations take them as exact (a 0.1 % error "
                     "in f moves d by about 1 mm)")
    else:
        notes.append("lens models estimated in water with n_w fixed (n_w and f_air are "
                     "degenerate: f_water = n_w f_air)")
    if water_index is not None:
        notes.append(f"water index fixed at {water_index:.5f}")
    if thickness is not None:
        notes.append(f"glass thickness fixed at {thickness * 1e3:.2f} mm (d and t trade off "
                     "through Delta = (n_w-1) d + (n_w/n_g-1) t; only the caustic separates them)")
    elif housing.glass_thickness is None:
        notes.append("glass thickness estimated: d and t are told apart only by the caustic, "
                     "expect a strong d-t correlation; give --glass-thickness when known")
    if not estimate_tilt:
        notes.append("ports assumed aligned (tilt not estimated)")
    if not estimate_extrinsics:
        notes.append("extrinsics R, T fixed from the air calibration")
    if housing.glass_index is None or housing.glass_index.fixed:
        notes.append("glass index fixed (not observable)")
    for (a, b), rho in correlations.items():
        notes.append(f"{a} and {b} are strongly correlated (rho {rho:+.3f}): the views do not "
                     "separate them")
    return notes


def run_refractive_calibration(folder: str | os.PathLike, board, *, output: str | os.PathLike,
                               air_calib: str | os.PathLike | None = None,
                               air_views: str | os.PathLike | None = None,
                               air_views_bare: bool = False,
                               water_index: float | None = None,
                               glass_thickness_m: float | None = None, glass_index: float = 1.52,
                               left_glob: str = "left*", right_glob: str = "right*",
                               side_by_side: bool = False, frame_glob: str = "*",
                               estimate_tilt: bool = True,
                               progress: Callable[[int, int], None] | None = None,
                               workers: int = 1, housing: HousingPriors | None = None,
                               air_lens_sd: dict | None = None, held_out_every: int = 0,
                               prune_air_outliers: bool = True,
                               air_extrinsics_sd: dict | None = None,
                               corner_refine: str = DEFAULT_CORNER_REFINE,
                               accept_loose_port: bool = False
                               ) -> RefractiveCalibrationResult:
    """``uwrange calibrate DIR --medium water --refractive``: detect, adjust, write the file.

    Everything is computed before the file is written (atomically).

    Parameters
    ----------
    folder, board, left_glob, right_glob, side_by_side, frame_glob, progress, workers
        As :func:`uwrange.calib.run.run_calibration`.
    output : str or path-like
        Calibration file to write.
    air_calib : str or path-like, optional
        In-air calibration file of the rig (lens models held fixed).
    air_views : str or path-like, optional
        Folder of in-air board pairs through the same ports, same board and file patterns
        (adjusted jointly, lens models estimated; see :func:`calibrate_refractive`).
    air_views_bare : bool, optional
        The ``air_views`` were taken with the ports off (see :func:`calibrate_refractive`).
    water_index, glass_thickness_m, glass_index, estimate_tilt, housing, air_lens_sd
    held_out_every, prune_air_outliers, air_extrinsics_sd, accept_loose_port
        See :func:`calibrate_refractive`.
    corner_refine : str, optional
        ``"none"`` or ``"saddle"``, for the water and the air views
        (:func:`~uwrange.calib.board.detect_corners`).

    Returns
    -------
    RefractiveCalibrationResult
    """
    _bare_needs_air_views(air_views_bare, air_views)
    air = None if air_calib is None else read_calibration(air_calib)
    pairs = find_image_pairs(folder, left_glob=left_glob, right_glob=right_glob,
                             side_by_side=side_by_side, frame_glob=frame_glob)
    views = detect_views(pairs, board, progress=progress, workers=workers, refine=corner_refine)
    dry = None
    if air_views is not None:
        dry = detect_views(find_image_pairs(air_views, left_glob=left_glob, right_glob=right_glob,
                                            side_by_side=side_by_side, frame_glob=frame_glob),
                           board, progress=progress, workers=workers, refine=corner_refine)
    result = calibrate_refractive(
        views, air=air, air_views=dry, air_views_bare=air_views_bare, water_index=water_index,
        glass_thickness_m=glass_thickness_m,
        glass_index=glass_index, estimate_tilt=estimate_tilt, housing=housing,
        air_lens_sd=air_lens_sd, held_out_every=held_out_every,
        prune_air_outliers=prune_air_outliers, air_extrinsics_sd=air_extrinsics_sd,
        accept_loose_port=accept_loose_port,
        source=f"uwrange calibrate {Path(folder).name} --refractive "
               f"({board.cols}x{board.rows}, {board.square_m * 1e3:g} mm)")
    write_calibration(result.calibration, output)
    return result


def format_refractive_summary(result: RefractiveCalibrationResult) -> str:
    """Human-readable report: the estimates with their standard deviations, RMS and notes."""
    def pm(name, scale=1.0, unit="", fmt=".3f"):
        value, std = result.estimates[name]
        text = f"{value * scale:{fmt}}{unit}"
        return text + (" (fixed)" if std is None else f" +- {std * scale:{fmt}}{unit}")

    c = result.calibration
    lines = [f"refractive calibration: {len(result.views.names)} water views, model "
             f"{c.refraction_model}",
             f"reprojection RMS: left {result.rms_px['left']:.3f} / right "
             f"{result.rms_px['right']:.3f} / both {result.rms_px['stereo']:.3f} px"
             + (f"; air views {result.rms_px['air_stereo']:.3f} px"
                if "air_stereo" in result.rms_px else ""),
             f"water index n_w: {pm('n_w', fmt='.5f')}"]
    for side in _SIDES:
        lines.append(f"{side} port: d {pm(f'd_{side}', 1e3, ' mm', '.2f')}, t "
                     f"{pm(f't_{side}', 1e3, ' mm', '.2f')}, tilt x "
                     f"{pm(f'tilt_x_{side}', 180 / np.pi, ' deg')}, tilt y "
                     f"{pm(f'tilt_y_{side}', 180 / np.pi, ' deg')}")
    lines.append(f"baseline: {c.baseline_m * 1e3:.2f} mm (T = "
                 f"{', '.join(f'{v * 1e3:.2f}' for v in c.T)} mm)   glass index "
                 f"{c.port_glass_index:g} (fixed)   epipolar error {c.epipolar_error_px:.3f} px")
    if c.board_depth_m is not None:
        lines.append(board_depth_line(c))
    lines += [f"note: {n}" for n in result.notes]
    lines += [f"warning: {w}" for w in result.warnings]
    return "\n".join(lines)
