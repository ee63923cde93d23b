"""Kalibr's camchain YAML (``kalibr_calibrate_cameras``' ``camchain-*.yaml``) in.

The layout read (Kalibr wiki, "Yaml formats")::

    cam0:
      camera_model: pinhole
      intrinsics: [fu, fv, pu, pv]
      distortion_model: radtan        # or equidistant
      distortion_coeffs: [k1, k2, r1, r2]   # equidistant: [k1, k2, k3, k4]
      resolution: [width, height]
    cam1:
      T_cn_cnm1: 4x4                  # cam0 -> cam1: x_cam1 = T x_cam0, metres
      ...

``cam0`` is the left camera, ``cam1`` the right (``--cameras`` picks two others of a longer
chain: the transforms between them are multiplied, ``T_cj_ci = T_cj_cj-1 ...
T_ci+1_ci``). Kalibr's pixel coordinates are 0-based with the origin at the top-left pixel's
centre, as OpenCV's.
"""

from __future__ import annotations

import os

import numpy as np
import yaml

from uwrange.calib.imports.fisheye import rational_from_equidistant
from uwrange.calib.imports.rig import (
    ImportedCalibration, check_size, matrix, need_file, pinhole_rig)
from uwrange.errors import CalibrationFileError

__all__ = ["read_kalibr_camchain", "looks_like_camchain"]


def looks_like_camchain(head: str) -> bool:
    """True when the start of a text file is a Kalibr camchain (``cam0:`` with a model)."""
    return "cam0:" in head and "camera_model" in head and "intrinsics" in head


def _load(p):
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8", errors="replace"))
    except yaml.YAMLError as exc:
        raise CalibrationFileError(f"expected a Kalibr camchain YAML in {p.name}, got a YAML "
                                   "parse error") from exc
    if not isinstance(doc, dict) or "cam0" not in doc:
        got = ("keys " + ", ".join(map(str, list(doc)[:5]))) if isinstance(doc, dict) \
            else type(doc).__name__
        raise CalibrationFileError(f"expected a Kalibr camchain (keys cam0, cam1) in {p.name}, "
                                   f"got {got}")
    return doc


def _camera(doc: dict, key: str, p, image_size, notes):
    cam = doc.get(key)
    if not isinstance(cam, dict):
        raise CalibrationFileError(f"expected a camera {key!r} in Kalibr camchain {p.name}, got "
                                   "none (a stereo import needs two cameras)")
    for field in ("camera_model", "intrinsics", "distortion_model", "distortion_coeffs",
                  "resolution"):
        if field not in cam:
            raise CalibrationFileError(f"expected {field!r} under {key} in Kalibr camchain "
                                       f"{p.name}, got none")
    if cam["camera_model"] != "pinhole":
        raise CalibrationFileError(f"expected camera_model pinhole under {key} in {p.name}, got "
                                   f"{cam['camera_model']!r} (omni and double-sphere models are "
                                   "not imported)")
    fu, fv, pu, pv = matrix(cam["intrinsics"], (1, 4), f"{key}.intrinsics", p).ravel()
    size = tuple(int(v) for v in matrix(cam["resolution"], (1, 2), f"{key}.resolution", p).ravel())
    size = check_size(size, image_size, p)
    K = np.array([[fu, 0.0, pu], [0.0, fv, pv], [0.0, 0.0, 1.0]])
    model = cam["distortion_model"]
    d = matrix(cam["distortion_coeffs"], (1, 4), f"{key}.distortion_coeffs", p).ravel()
    if model == "radtan":
        D = np.array([d[0], d[1], d[2], d[3], 0.0])
    elif model in ("equidistant", "equi"):
        D, err = rational_from_equidistant(K, d, size, key)
        notes.append(f"{key}: equidistant lens carried into OpenCV's rational model "
                     f"(k1..k6), within {err:.1e} px over the image")
    else:
        raise CalibrationFileError(f"expected distortion_model radtan or equidistant under {key} "
                                   f"in {p.name}, got {model!r}")
    return K, D, size, cam


def _chain(doc: dict, left: str, right: str, p) -> np.ndarray:
    """``T_right_left`` (4x4): the product of the ``T_cn_cnm1`` from ``left`` to ``right``."""
    try:
        i, j = int(left.removeprefix("cam")), int(right.removeprefix("cam"))
    except ValueError:
        raise CalibrationFileError(f"expected camera keys cam0, cam1, ... in {p.name}, got "
                                   f"{left!r} and {right!r}") from None
    if j <= i:
        raise CalibrationFileError(f"expected the right camera after the left one in the chain "
                                   f"of {p.name}, got {left} and {right}")
    M = np.eye(4)
    for k in range(i + 1, j + 1):
        cam = doc.get(f"cam{k}")
        if not isinstance(cam, dict) or "T_cn_cnm1" not in cam:
            raise CalibrationFileError(f"expected T_cn_cnm1 (the cam{k - 1} -> cam{k} transform) "
                                       f"under cam{k} in {p.name}, got none")
        step = matrix(cam["T_cn_cnm1"], (4, 4), f"cam{k}.T_cn_cnm1", p)
        if not np.allclose(step[3], [0, 0, 0, 1], atol=1e-9):
            raise CalibrationFileError(f"expected a rigid 4x4 transform in cam{k}.T_cn_cnm1 of "
                                       f"{p.name} (last row 0 0 0 1), got {step[3].tolist()}")
        M = step @ M
    return M


def read_kalibr_camchain(path: str | os.PathLike, *, image_size: tuple[int, int] | None = None,
                         cameras: tuple[str, str] = ("cam0", "cam1")) -> ImportedCalibration:
    """Read two cameras of a Kalibr camchain as a stereo calibration.

    Parameters
    ----------
    path : str or path-like
        ``camchain-*.yaml``.
    image_size : tuple of int, optional
        Must equal each camera's ``resolution`` when given.
    cameras : tuple of str
        Left and right camera keys (``camI``, ``camJ`` with J > I).

    Returns
    -------
    ImportedCalibration
        Model ``none``; ``R, T`` from the chain's ``T_cn_cnm1`` from left to right (metres).

    Raises
    ------
    CalibrationFileError
        Not a camchain, a camera or field missing, a model other than pinhole radtan /
        equidistant, an equidistant lens too wide for the rational model, or ``T_cn_cnm1``
        not a rigid transform.
    InputError
        ``image_size`` other than the file's.
    """
    p = need_file(path, "a Kalibr camchain YAML")
    doc = _load(p)
    notes: list[str] = []
    left, right = cameras
    K1, D1, size1, _ = _camera(doc, left, p, image_size, notes)
    K2, D2, size2, cam2 = _camera(doc, right, p, image_size, notes)
    if size1 != size2:
        raise CalibrationFileError(f"expected {left} and {right} of one resolution in {p.name}, "
                                   f"got {size1} and {size2}")
    M = _chain(doc, left, right, p)
    calib = pinhole_rig(K1, D1, K2, D2, M[:3, :3], M[:3, 3], size1,
                        f"Kalibr camchain {p.name} ({left}, {right})")
    return ImportedCalibration(calib, tuple(notes))
