"""What a depth error is made of beyond the measured disparity noise: the error model of a calibration.

A target's reported ``uncertainty_m`` is a 95 % interval half-width built from four
independent one-sigma terms (``docs/measure.md``, "The uncertainty"):

.. math::

    \\sigma_Z^2 = \\sigma_{noise}^2
        + \\left(\\frac{(Z + \\Delta)^2}{f B}\\,\\sigma_{bias}\\right)^2
        + (Z\\,\\sigma_{scale})^2 + \\sigma_{offset}^2,
    \\qquad u_{95} = 1.96\\,\\sigma_Z

* :math:`\\sigma_{noise}`: the disparity noise measured in the target and the sampling error
  of its median (``disparity_noise_m``, what ``uncertainty_m`` was before).
* :math:`\\sigma_{bias}`: disparity errors common to the whole target that no measurement in
  one pair can see: SGBM's sub-pixel "pixel locking" (0.1 px, measured on a synthetic pair:
  :data:`uwrange.stereo.matching.SUBPIXEL_FLOOR_PX`; 0.05 px after the re-fit of
  :mod:`uwrange.stereo.subpixel`) and the
  rectification's residual, taken as the calibration's stereo reprojection RMS.
* :math:`\\sigma_{scale}`: the calibration's scale error (focal length and baseline):
  0.06-0.1 % measured from the calibration's covariance on the bundled and OpenCV sets
  (``docs/calibration.md``), 0.1 % here; the paraxial model's own error (up to 2 % at the
  image centre, docs/optics.md §2c) where that model is used.
* :math:`\\sigma_{offset}`: what the refraction model leaves out, an offset along the axis:
  the flat port's virtual-centre shift that a pinhole calibrated in water cannot absorb
  (1.8 mm at 0.3 m for a 10 mm + 8 mm port; 1.5 mm measured), the plate shift of a housed
  camera calibrated in air without its port (-1.7 to -3.4 mm for 5-10 mm of glass,
  docs/optics.md §1.4: 2 mm), and 0.5 mm where the port is modelled.

The values were checked against the bundled rendered scenes and 12 rendered with new seeds
(``docs/benchmarks.md``): the truth lies inside the interval in 48 of 50 cases (96 %; the
misses: one turbid scene at 1.8 m), and the median half-width is 2.9 times the median error.
With the sub-pixel re-fit (``subpixel=True``) the locking term is 0.05 px (49 of 50, 3.05x).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from uwrange.calib.model import StereoCalibration
from uwrange.errors import InputError

__all__ = ["DepthErrorModel", "error_model_for", "CONFIDENCE_95_Z", "calibration_budget_m",
           "BUDGET_DISTANCES_M", "SUBPIXEL_RESIDUAL_PX", "stereo_rms_px"]

#: Two-sided 95 % quantile of the normal distribution.
CONFIDENCE_95_Z = 1.959964

#: SGBM's sub-pixel bias, px (as uwrange.stereo.matching.SUBPIXEL_FLOOR_PX, measured there).
_PIXEL_LOCKING_PX = 0.1

#: What is left of it after the Lucas-Kanade re-fit of :mod:`uwrange.stereo.subpixel`, px:
#: the median disparity of the bundled targets is then -0.055 to +0.036 px off the truth's on
#: the same pixels, RMS 0.04 px over 8 scenes (0.10-0.17 px before; docs/measure.md,
#: "Sub-pixel refinement").
SUBPIXEL_RESIDUAL_PX = 0.05


@dataclass(frozen=True)
class DepthErrorModel:
    """The systematic, one-sigma parts of a depth error (see the module).

    Attributes
    ----------
    disparity_bias_px : float
        Disparity error common to the target, px.
    scale_rel : float
        Relative scale error of depth (calibration, refraction model).
    offset_m : float
        Depth offset the model leaves out, m.
    confidence : float
        Level of the reported interval (0.95).
    propagate_from : StereoCalibration or None
        A refractive calibration whose parameter covariance is propagated to each target
        (:func:`uwrange.calib.propagation.calibration_depth_sigma_m`); its reprojection RMS
        and scale error are then not counted again in ``disparity_bias_px`` / ``scale_rel``.
    """

    disparity_bias_px: float = _PIXEL_LOCKING_PX
    scale_rel: float = 0.001
    offset_m: float = 0.0
    confidence: float = 0.95
    propagate_from: StereoCalibration | None = field(default=None, compare=False, repr=False)

    def calibration_sigma_m(self, u_px: float, v_px: float, disparity_px: float) -> float:
        """One sigma of depth from the propagated covariance at a rectified match (0 without)."""
        if self.propagate_from is None:
            return 0.0
        from uwrange.calib.propagation import calibration_depth_sigma_m

        return calibration_depth_sigma_m(self.propagate_from, u_px, v_px, disparity_px)

    def __post_init__(self) -> None:
        for name in ("disparity_bias_px", "scale_rel", "offset_m"):
            value = getattr(self, name)
            if not (value >= 0 and value < float("inf")):
                raise InputError(f"expected {name} >= 0 and finite, got {value}")
        if self.confidence != 0.95:
            raise InputError(f"expected confidence 0.95 (the only level implemented), got "
                             f"{self.confidence}")

    @property
    def quantile(self) -> float:
        """Factor from one sigma to the interval's half-width."""
        return CONFIDENCE_95_Z


def stereo_rms_px(calibration: StereoCalibration) -> float:
    """The calibration's stereo reprojection RMS, px; 0 where the file does not know it
    (missing or NaN, e.g. a foreign file)."""
    rms = float(calibration.rms_px.get("stereo", 0.0) or 0.0)
    return rms if rms >= 0 else 0.0


def error_model_for(calibration: StereoCalibration, *, subpixel: bool = False) -> DepthErrorModel:
    """The error model of a calibration, from its medium, refraction model and residuals.

    Parameters
    ----------
    calibration : StereoCalibration
    subpixel : bool, optional
        The disparities are re-fitted (:mod:`uwrange.stereo.subpixel`): the pixel-locking
        term is :data:`SUBPIXEL_RESIDUAL_PX` instead of 0.1 px.

    Returns
    -------
    DepthErrorModel
    """
    stereo_rms = stereo_rms_px(calibration)
    locking = SUBPIXEL_RESIDUAL_PX if subpixel else _PIXEL_LOCKING_PX
    model = calibration.refraction_model
    if (model == "raytrace" and not calibration.prerectified and calibration.parameter_names
            and calibration.port_left is not None):
        # The adjustment's covariance stands for the reprojection RMS and the scale error.
        return DepthErrorModel(disparity_bias_px=locking, scale_rel=0.0, offset_m=0.0005,
                               propagate_from=calibration)
    bias_px = (locking ** 2 + stereo_rms ** 2) ** 0.5
    scale_rel = 0.001
    if calibration.prerectified:
        offset_m = 0.0
    elif model == "watercal":
        offset_m = 0.0015
    elif model == "paraxial":
        offset_m, scale_rel = 0.0015, 0.02
    elif model in ("radial", "raytrace"):
        offset_m = 0.0005
    elif calibration.medium == "air" and calibration.centre_shift_m == 0.0:
        offset_m = 0.002  # a housed camera's plate shift, unknown to a plain air calibration
    else:
        offset_m = 0.0005
    return DepthErrorModel(disparity_bias_px=bias_px, scale_rel=scale_rel, offset_m=offset_m)


#: Distances of the depth-error budget that ``uwrange calibrate`` prints, m.
BUDGET_DISTANCES_M = (0.5, 1.0, 2.0, 3.0)


def calibration_budget_m(calibration: StereoCalibration,
                         distances_m: tuple[float, ...] = BUDGET_DISTANCES_M) -> list[float]:
    """What the calibration alone costs in depth: the 95 % half-width at each distance, m.

    The systematic terms of :func:`error_model_for` (disparity bias, scale, offset) at depth
    :math:`Z`, with :math:`f` and :math:`B` of the rectified pair (``P1``, ``P2``) and no
    measurement noise: a lower bound of what ``measure`` reports there with its defaults
    (mrcal's projection uncertainty plays this role for a pinhole). The pixel-locking part
    of the bias is that of ``measure``'s default: re-fitted (0.05 px) when the calibration
    has its ports (:attr:`~uwrange.calib.model.StereoCalibration.has_ports`), else 0.1 px.

    Raises
    ------
    InputError
        A distance that is not positive, or a calibration without a baseline.
    """
    e = error_model_for(calibration, subpixel=calibration.has_ports)
    focal = float(calibration.P1[0, 0])
    baseline = abs(float(calibration.P2[0, 3]) / float(calibration.P2[0, 0])) if calibration.P2[0, 0] else 0.0
    if not (focal > 0 and baseline > 0):
        raise InputError(f"expected a rectified pair with f > 0 and a baseline, got f = {focal}, "
                         f"B = {baseline}")
    out = []
    for z in distances_m:
        if not z > 0:
            raise InputError(f"expected positive distances, got {z}")
        bias = (z + calibration.centre_shift_m) ** 2 / (focal * baseline) * e.disparity_bias_px
        # On the optical axis: the rectified principal point, d = f B / (Z + Delta) - d_o.
        d_px = focal * baseline / (z + calibration.centre_shift_m) - calibration.doffs_px
        cal = e.calibration_sigma_m(float(calibration.P1[0, 2]), float(calibration.P1[1, 2]), d_px)
        out.append(e.quantile * (bias ** 2 + (z * e.scale_rel) ** 2 + e.offset_m ** 2
                                 + cal ** 2) ** 0.5)
    return out
