"""Calibrations in other tools' formats: Middlebury ``calib.txt`` in, ROS ``camera_info`` out.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import yaml

from uwrange.calib.model import StereoCalibration
from uwrange.errors import CalibrationFileError
from uwrange.io.atomic import atomic_write

__all__ = ['read_middlebury_calib', 'write_ros_camera_info']


def read_middlebury_calib(path: str | os.PathLike) -> StereoCalibration:
    """Read a Middlebury 2014-style ``calib.txt`` as an already rectified calibration.

    Parameters
    ----------
    path : str or path-like
        File with ``cam0=[f 0 cx; 0 f cy; 0 0 1]``, ``cam1=[...]``, ``doffs=``, ``baseline=``
        (mm), ``width=``, ``height=``.

    Returns
    -------
    StereoCalibration
        ``prerectified=True``, ``doffs_px = cx1 - cx0`` as given, baseline in metres,
        ``T = (-B, 0, 0)``, identity rotations; depth ``Z = f B / (d + doffs)``.

    Raises
    ------
    CalibrationFileError
        If the file is missing or a key is missing or malformed.
    """
    p = Path(path)
    if not p.is_file():
        raise CalibrationFileError(f"expected a Middlebury calib.txt at {p}, got no such file")
    values: dict[str, str] = {}
    for line in p.read_text(encoding="utf-8", errors="replace").splitlines():
        if "=" in line:
            key, _, val = line.partition("=")
            values[key.strip()] = val.strip()

    def need(key: str) -> str:
        if key not in values:
            raise CalibrationFileError(f"expected key {key!r} in Middlebury calib file {p}, got none")
        return values[key]

    def matrix(key: str) -> np.ndarray:
        nums = re.findall(r"[-+]?[0-9]*\.?[0-9]+(?:[eE][-+]?\d+)?", need(key))
        if len(nums) != 9:
            raise CalibrationFileError(f"expected 9 numbers in {key} of {p}, got {len(nums)}")
        return np.array(nums, np.float64).reshape(3, 3)

    try:
        K0, K1 = matrix("cam0"), matrix("cam1")
        doffs = float(need("doffs"))
        baseline_m = float(need("baseline")) * 1e-3
        size = (int(float(need("width"))), int(float(need("height"))))
    except ValueError as exc:
        raise CalibrationFileError(f"expected numbers in Middlebury calib file {p}, got: {exc}") from exc
    f = K0[0, 0]
    P1 = np.hstack([K0, np.zeros((3, 1))])
    P2 = np.hstack([K1, np.array([[-f * baseline_m], [0.0], [0.0]])])
    # Q maps (u, v, d, 1) to (X, Y, Z, W) with Z/W = f B / (d + doffs) (OpenCV's Q convention).
    Q = np.array([[1, 0, 0, -K0[0, 2]], [0, 1, 0, -K0[1, 2]], [0, 0, 0, f],
                  [0, 0, 1 / baseline_m, doffs / baseline_m]], np.float64)
    return StereoCalibration(
        K_left=K0, dist_left=np.zeros(5), K_right=K1, dist_right=np.zeros(5),
        R=np.eye(3), T=np.array([-baseline_m, 0.0, 0.0]), image_size=size,
        medium="air", refraction_model="none", R1=np.eye(3), R2=np.eye(3), P1=P1, P2=P2, Q=Q,
        calibrated_in="air", doffs_px=doffs, prerectified=True,
        source=f"Middlebury calib.txt {p.name}",
    )


def _ros_info(name: str, calib: StereoCalibration, K, dist, R_rect, P) -> dict:
    model = "rational_polynomial" if dist.size >= 8 else "plumb_bob"
    d = dist[:8] if dist.size >= 8 else np.pad(dist, (0, max(0, 5 - dist.size)))[:5]

    def m(a):
        a = np.asarray(a, np.float64)
        return {"rows": int(a.shape[0]), "cols": int(a.shape[1]),
                "data": [float(v) for v in a.ravel()]}

    return {
        "image_width": calib.image_size[0], "image_height": calib.image_size[1],
        "camera_name": name, "camera_matrix": m(K), "distortion_model": model,
        "distortion_coefficients": m(d.reshape(1, -1)), "rectification_matrix": m(R_rect),
        "projection_matrix": m(P),
    }


def write_ros_camera_info(calib: StereoCalibration, left_path: str | os.PathLike,
                          right_path: str | os.PathLike) -> tuple[Path, Path]:
    """Export left and right ROS ``camera_info`` YAML files (camera_calibration_parsers layout).

    Only ``none`` and ``watercal`` calibrations are plain OpenCV pinhole models that ROS
    applies as stored; ``paraxial`` and ``radial`` need uwrange's remap tables.

    Returns
    -------
    tuple of Path
        The left and right files written.

    Raises
    ------
    CalibrationFileError
        For a ``paraxial`` or ``radial`` calibration.
    """
    if calib.refraction_model not in ("none", "watercal"):
        raise CalibrationFileError(
            f"expected a none or watercal calibration for ROS export, got "
            f"{calib.refraction_model!r} (needs uwrange's refraction remap); export the air file")
    K_l, K_r = calib.K_left, calib.K_right
    out = []
    for name, path, K, dist, Rr, P in (
            ("left", left_path, K_l, calib.dist_left, calib.R1, calib.P1),
            ("right", right_path, K_r, calib.dist_right, calib.R2, calib.P2)):
        target = Path(path)
        text = yaml.safe_dump(_ros_info(name, calib, K, dist, Rr, P), sort_keys=False)
        with atomic_write(target) as handle:
            handle.write(text.encode("utf-8"))
        out.append(target)
    return out[0], out[1]
