"""The true calibration of a rendered rig, as a :class:`~uwrange.calib.model.StereoCalibration`.

Used by tests and the bench to separate model error (refraction, matching) from calibration
error: ranging with the truth calibration + the exact refraction model leaves only what the
model and the matcher cannot represent.
"""

from __future__ import annotations

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.calib.water_models import derive_water_calibration
from uwrange.synth.rig import StereoRig

__all__ = ["truth_air_calibration", "truth_water_calibration"]


def truth_air_calibration(rig: StereoRig) -> StereoCalibration:
    """The rig's true in-air lens model and extrinsics, rectified (model ``none``)."""
    K1, D1, K2, D2 = rig.left.K, rig.left.dist, rig.right.K, rig.right.dist
    R, T = np.asarray(rig.R), np.asarray(rig.T)
    R1, R2, P1, P2, Q = stereo_rectify(K1, D1, K2, D2, R, T, rig.left.image_size,
                                       refraction_model="none", water_index=None)
    return StereoCalibration(K1, D1, K2, D2, R, T, tuple(rig.left.image_size), "air", "none",
                             R1, R2, P1, P2, Q, calibrated_in="air", source="synth truth")


def truth_water_calibration(rig: StereoRig, *, model: str = "radial",
                            use_centre_shift: bool = True) -> StereoCalibration:
    """The true air model carried into water with ``model`` (``radial`` or ``paraxial``)."""
    return derive_water_calibration(truth_air_calibration(rig), model=model,
                                    water_index=float(rig.medium_index), port=rig.port_left,
                                    use_centre_shift=use_centre_shift)
