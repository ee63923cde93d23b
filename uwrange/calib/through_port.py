"""The bare lenses from an air calibration shot *through* flat ports of known glass.

A housed camera that cannot be opened is calibrated in air through its port. The glass plate
does not bend a ray's direction in air, it shifts it sideways by

.. math::

    s(\\theta) = t \\left(\\tan\\theta - \\tan\\theta_g\\right)\\cos\\theta,
    \\qquad n_g \\sin\\theta_g = \\sin\\theta,

so the views are no longer single-viewpoint: the shift seen from a board at distance Z is an
image offset of about :math:`f\\,s(\\theta)/Z`, which plain Zhang absorbs into K and the
distortion as an average over the views' distances (docs/optics.md §2j). On the exact
corners of the bundled rig (8 mm glass) that gives fx 913.62 px for a true 914.0 (-0.04 %)
and k3 -0.010 for -0.012, with residuals of only 0.003 px: the plate cannot be seen in the
residuals of noisy corners, it has to be modelled from the known glass. Anything that then
adds the port again (``refract --model radial``, or ``calibrate --refractive --air-calib``)
counts the plate twice; on the bundled scenes route (b) read +0.39 % at the image corner
with the plain air calibration and +0.25 % with the plate taken out (docs/benchmarks.md;
the rest is that calibration's own focal-length error).

:func:`remove_port_plate` re-adjusts the views with the plate in the model: the same bundle
adjustment as the refractive calibration (:mod:`uwrange.calib.refractive`, an outer index of
1, where the port distance drops out), lenses, extrinsics and board poses free, the glass
thickness and index given, the ports aligned. The result is an ordinary air calibration
(model ``none``) of the bare lenses.
"""

from __future__ import annotations

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import epipolar_error_px, stereo_rectify
from uwrange.calib.refractive import (
    INTRINSIC_PARAMETERS,
    N_GLOBAL,
    PARAMETER_INDEX,
    AdjustmentProblem,
    adjust,
    lens_parameters,
    parameter_estimates,
    pnp_poses,
    reprojection_rms,
    rig_of,
)
from uwrange.calib.zhang import CalibrationResult, StereoViews
from uwrange.errors import InputError
from uwrange.optics.refraction import FlatPort

__all__ = ["remove_port_plate"]

#: Port distance used in the model, m: in air it drops out of the projection (any value).
_ANY_DISTANCE_M = 0.005


def remove_port_plate(result: CalibrationResult, *, glass_thickness_m: float,
                      glass_index: float = 1.52, alpha: float = 0.0
                      ) -> tuple[StereoCalibration, dict]:
    """Re-adjust a plain air calibration's views with the ports' glass plate in the model.

    Parameters
    ----------
    result : CalibrationResult
        A plain Zhang calibration in air (:func:`uwrange.calib.zhang.calibrate_views`) of
        views taken through the ports; its lenses and extrinsics start the adjustment and its
        views are adjusted.
    glass_thickness_m : float
        Port glass thickness t, m (both cameras; 0-100 mm).
    glass_index : float, optional
        n_g.
    alpha : float, optional
        Rectification free scaling.

    Returns
    -------
    calibration : StereoCalibration
        The same rig with the bare lenses and the re-adjusted extrinsics: model ``none``,
        calibrated in air, its RMS the adjustment's.
    estimates : dict
        ``{name: (value, std)}`` of the lens parameters (``fx_left`` ...) and ``rx`` ... ``Tz``.

    Raises
    ------
    InputError
        ``result`` is not an air calibration, or the thickness is out of range.
    CalibrationError
        A view's board pose cannot be found, or the adjustment does not converge.
    """
    start = result.calibration
    if start.calibrated_in != "air" or start.refraction_model != "none":
        raise InputError(f"expected an air calibration (model none) to take the port's plate "
                         f"out of, got one calibrated in {start.calibrated_in} with model "
                         f"{start.refraction_model!r}")
    if not 0.0 < glass_thickness_m <= 0.1:
        raise InputError(f"expected a glass thickness in (0, 100] mm, got "
                         f"{glass_thickness_m * 1e3:g} mm")
    views: StereoViews = result.views
    g = lens_parameters(start)
    g[PARAMETER_INDEX["n_w"]] = 1.0
    for side in ("left", "right"):
        g[PARAMETER_INDEX[f"d_{side}"]] = _ANY_DISTANCE_M
        g[PARAMETER_INDEX[f"t_{side}"]] = glass_thickness_m
    port = FlatPort(_ANY_DISTANCE_M, glass_thickness_m, glass_index)
    base = np.concatenate([g, pnp_poses(views, g, 1.0, port)])
    free = np.ones(base.size, bool)
    free[:N_GLOBAL] = False
    lens_and_pose = [f"{p}_{s}" for s in ("left", "right") for p in INTRINSIC_PARAMETERS] + [
        "rx", "ry", "rz", "Tx", "Ty", "Tz"]
    for name in lens_and_pose:
        free[PARAMETER_INDEX[name]] = True
    obs = tuple(np.stack([np.asarray(c, np.float64) for c in corners])
                for corners in (views.left_px, views.right_px))
    problem = AdjustmentProblem(views.board.object_points(np.float64), obs, float(glass_index), free,
                       base, np.zeros(len(views.names), bool))
    sol, cov = adjust(problem)
    full = problem.full(sol.x)
    estimates = {n: v for n, v in parameter_estimates(full, free, cov).items() if n in lens_and_pose}
    K1, D1, K2, D2, R, T = rig_of(full)
    R1, R2, P1, P2, Q = stereo_rectify(K1, D1, K2, D2, R, T, views.image_size,
                                       refraction_model="none", alpha=alpha)
    per_view, rms = reprojection_rms(problem.corner_residuals(sol.fun))
    # The bare lenses' covariance replaces the plain calibration's (lens_and_pose is named
    # as uwrange.calib.covariance.STEREO_PARAMETER_NAMES).
    pos = {int(i): k for k, i in enumerate(np.flatnonzero(free))}
    k = [pos[PARAMETER_INDEX[name]] for name in lens_and_pose]
    calib = start.replace(K_left=K1, dist_left=D1, K_right=K2, dist_right=D2, R=R, T=T,
                          R1=R1, R2=R2, P1=P1, P2=P2, Q=Q, rms_px=rms, per_view_rms_px=per_view,
                          parameter_names=tuple(lens_and_pose),
                          parameter_covariance=np.asarray(cov)[np.ix_(k, k)],
                          source=f"{start.source} through {glass_thickness_m * 1e3:g} mm ports "
                                 f"(n_g {glass_index:g}): plate removed")
    epi, _ = epipolar_error_px(list(views.left_px), list(views.right_px), calib)
    return calib.replace(epipolar_error_px=epi), estimates
