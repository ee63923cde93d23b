"""The depth error model: its terms per calibration and the interval measure_target reports."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import RectifiedGeometry
from uwrange.calib.uncertainty import CONFIDENCE_95_Z, DepthErrorModel, error_model_for
from uwrange.errors import InputError
from uwrange.stereo.ranging import ONE_SIGMA, measure_target


def _calib(**kw) -> StereoCalibration:
    K = np.array([[1200.0, 0, 640], [0, 1200.0, 480], [0, 0, 1]])
    base = dict(K_left=K, K_right=K, dist_left=np.zeros(5), dist_right=np.zeros(5), R=np.eye(3),
                T=np.array([-0.06, 0, 0]), image_size=(1280, 960), medium="water",
                refraction_model="watercal", water_index=1.34, R1=np.eye(3), R2=np.eye(3),
                P1=np.hstack([K, np.zeros((3, 1))]),
                P2=np.hstack([K, np.array([[-72.0], [0], [0]])]), Q=np.eye(4),
                rms_px={"left": 0.1, "right": 0.1, "stereo": 0.12})
    base.update(kw)
    return StereoCalibration(**base)


def test_error_model_terms_follow_the_refraction_model():
    water = error_model_for(_calib())
    # pixel locking (0.1 px) and the stereo RMS (0.12 px) in quadrature
    assert water.disparity_bias_px == pytest.approx(math.hypot(0.1, 0.12))
    assert water.offset_m == 0.0015 and water.scale_rel == 0.001
    assert error_model_for(_calib(refraction_model="paraxial")).scale_rel == 0.02
    assert error_model_for(_calib(medium="air", refraction_model="none", water_index=None)
                           ).offset_m == 0.002
    nan_rms = error_model_for(_calib(rms_px={"stereo": float("nan")}))
    assert nan_rms.disparity_bias_px == pytest.approx(0.1)


def test_error_model_rejects_bad_values():
    with pytest.raises(InputError, match="scale_rel"):
        DepthErrorModel(scale_rel=-1.0)
    with pytest.raises(InputError, match="offset_m"):
        DepthErrorModel(offset_m=float("inf"))
    with pytest.raises(InputError, match="confidence"):
        DepthErrorModel(confidence=0.9)


def test_measure_target_interval_is_the_95_percent_budget():
    """A flat target at Z = 1 m (f = 1200 px, B = 0.06 m: d = 72 px) with no noise."""
    g = RectifiedGeometry(1200.0, 640.0, 480.0, 0.06)
    disp = np.full((100, 100), 72.0, np.float32)
    mask = np.zeros((100, 100), bool)
    mask[20:80, 20:80] = True
    plain = measure_target(disp, mask, g, disparity_noise_px=0.1)
    assert plain.uncertainty_confidence == ONE_SIGMA
    assert plain.uncertainty_m == pytest.approx(plain.disparity_noise_m)
    model = DepthErrorModel(disparity_bias_px=0.2, scale_rel=0.001, offset_m=0.002)
    m = measure_target(disp, mask, g, disparity_noise_px=0.1, error_model=model)
    # sigma^2 = noise^2 + (Z^2 / (f B) 0.2)^2 + (0.001 Z)^2 + 0.002^2 with Z = 1
    expected = CONFIDENCE_95_Z * math.sqrt(plain.disparity_noise_m ** 2 + (0.2 / 72) ** 2
                                           + 0.001 ** 2 + 0.002 ** 2)
    assert m.depth_m == pytest.approx(1.0)
    assert m.uncertainty_m == pytest.approx(expected, rel=1e-9)
    assert m.uncertainty_confidence == 0.95 and m.disparity_noise_m == plain.disparity_noise_m
    assert replace(model, offset_m=0.0).offset_m == 0.0


def test_calibration_budget_grows_with_distance_as_the_formula():
    from uwrange.calib.uncertainty import calibration_budget_m

    calib = _calib()  # f = 1200 px (P1), B = 72 / 1200 = 0.06 m, watercal: offset 1.5 mm
    e = error_model_for(calib)
    half = calibration_budget_m(calib, (0.5, 2.0))
    for z, u in zip((0.5, 2.0), half):
        sigma = math.sqrt((z * z / 72.0 * e.disparity_bias_px) ** 2 + (0.001 * z) ** 2 + 0.0015 ** 2)
        assert u == pytest.approx(CONFIDENCE_95_Z * sigma, rel=1e-9)
    assert half[1] > half[0]
    with pytest.raises(InputError, match="positive distances"):
        calibration_budget_m(calib, (0.0,))
    flat = _calib(P2=np.hstack([np.eye(3) * 1200.0, np.zeros((3, 1))]))
    with pytest.raises(InputError, match="baseline"):
        calibration_budget_m(flat)


def test_subpixel_refinement_lowers_the_pixel_locking_term():
    """With the Lucas-Kanade re-fit the locking term is SUBPIXEL_RESIDUAL_PX (0.05 px) instead
    of 0.1 px; the stereo RMS stays in quadrature."""
    from uwrange.calib.uncertainty import SUBPIXEL_RESIDUAL_PX

    refined = error_model_for(_calib(), subpixel=True)
    assert SUBPIXEL_RESIDUAL_PX == 0.05
    assert refined.disparity_bias_px == pytest.approx(math.hypot(0.05, 0.12))
    assert refined.disparity_bias_px < error_model_for(_calib()).disparity_bias_px


def test_calibration_budget_follows_measures_default_refit():
    """A calibration with its ports is re-fitted by default in measure (matcher.subpixel:
    auto), so its budget uses the 0.05 px locking term; the same without the port 0.1 px."""
    from uwrange.calib.uncertainty import calibration_budget_m

    calib = _calib()
    with_port = calib.replace(refraction_model="radial", port_distance_m=0.005)
    assert with_port.has_ports and not calib.has_ports
    for expected, c in ((error_model_for(calib), calib),
                        (error_model_for(with_port, subpixel=True), with_port)):
        (u,) = calibration_budget_m(c, (2.0,))
        bias = (2.0 + c.centre_shift_m) ** 2 / 72.0 * expected.disparity_bias_px
        want = CONFIDENCE_95_Z * math.sqrt(bias ** 2 + (2.0 * expected.scale_rel) ** 2 + expected.offset_m ** 2)
        assert u == pytest.approx(want, rel=1e-9)
    assert error_model_for(with_port, subpixel=True).disparity_bias_px < \
        error_model_for(with_port).disparity_bias_px
