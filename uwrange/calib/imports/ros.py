"""The inverses of ``uwrange export --to ros`` and ``--to opencv``: a ROS ``camera_info``
pair and OpenCV's ``stereo_calib`` sample files (``intrinsics.yml``, ``extrinsics.yml``) in.

Both carry the rectification (R1 R2 P1 P2) as well as the lenses; it is kept as given, so a
pair rectified by ROS's ``stereo_image_proc`` or OpenCV's ``stereo_match`` and by uwrange is
the same pair (:func:`~uwrange.calib.imports.rig.rectified_rig`).
"""

from __future__ import annotations

import os

import cv2
import numpy as np
import yaml

from uwrange.calib.imports.fisheye import rational_from_equidistant
from uwrange.calib.imports.rig import (
    ImportedCalibration, check_size, matrix, need_file, rectified_rig)
from uwrange.errors import CalibrationFileError

__all__ = ["read_ros_camera_info", "read_opencv_stereo"]

_ROS_FIELDS = ("image_width", "image_height", "camera_matrix", "distortion_model",
               "distortion_coefficients", "rectification_matrix", "projection_matrix")


def _ros_matrix(doc: dict, key: str, shape, p) -> np.ndarray:
    node = doc[key]
    data = node.get("data") if isinstance(node, dict) else node
    return matrix(data, shape, key, p)


def _ros_camera(path, image_size, notes):
    p = need_file(path, "a ROS camera_info YAML")
    try:
        doc = yaml.safe_load(p.read_text(encoding="utf-8", errors="replace"))
    except yaml.YAMLError as exc:
        raise CalibrationFileError(f"expected a ROS camera_info YAML in {p.name}, got a YAML "
                                   "parse error") from exc
    if not isinstance(doc, dict):
        raise CalibrationFileError(f"expected a ROS camera_info mapping in {p.name}, got "
                                   f"{type(doc).__name__}")
    for key in _ROS_FIELDS:
        if key not in doc:
            raise CalibrationFileError(f"expected {key!r} in ROS camera_info {p.name}, got none")
    size = check_size((int(doc["image_width"]), int(doc["image_height"])), image_size, p)
    K = _ros_matrix(doc, "camera_matrix", (3, 3), p)
    node = doc["distortion_coefficients"]
    data = node.get("data") if isinstance(node, dict) else node
    d = matrix(data, (1, len(data) if isinstance(data, list) else 1), "distortion_coefficients",
               p).ravel()
    model = doc["distortion_model"]
    if model == "plumb_bob" and d.size == 5 or model == "rational_polynomial" and d.size == 8:
        D = d
    elif model == "equidistant" and d.size == 4:
        D, err = rational_from_equidistant(K, d, size, p.name)
        notes.append(f"{p.name}: equidistant lens carried into OpenCV's rational model "
                     f"(k1..k6), within {err:.1e} px over the image")
    else:
        raise CalibrationFileError(
            f"expected distortion_model plumb_bob (5 coefficients), rational_polynomial (8) or "
            f"equidistant (4) in {p.name}, got {model!r} with {d.size}")
    return (K, D, _ros_matrix(doc, "rectification_matrix", (3, 3), p),
            _ros_matrix(doc, "projection_matrix", (3, 4), p), size, p)


def read_ros_camera_info(left: str | os.PathLike, right: str | os.PathLike, *,
                         image_size: tuple[int, int] | None = None,
                         unit_m: float | None = None) -> ImportedCalibration:
    """Read a left and a right ROS ``camera_info`` YAML (camera_calibration_parsers layout).

    Parameters
    ----------
    left, right : str or path-like
        The two files (``uwrange export --to ros`` writes ``left.yaml`` and ``right.yaml``).
    image_size : tuple of int, optional
        Must equal the files' ``image_width`` x ``image_height`` when given.
    unit_m : float, optional
        Metres per length unit of the files (``P_right[0, 3] = -f B``); ROS uses metres.

    Returns
    -------
    ImportedCalibration

    Raises
    ------
    CalibrationFileError
        A field missing or malformed, an unknown distortion model, the two sizes differ, or
        the projections are not a rectified pair (:func:`rectified_rig`).
    InputError
        ``image_size`` other than the files'.
    """
    notes: list[str] = []
    K1, D1, R1, P1, size1, p1 = _ros_camera(left, image_size, notes)
    K2, D2, R2, P2, size2, p2 = _ros_camera(right, image_size, notes)
    if size1 != size2:
        raise CalibrationFileError(f"expected one image size in {p1.name} and {p2.name}, got "
                                   f"{size1} and {size2}")
    P2 = P2.copy()
    P2[:, 3] *= 1.0 if unit_m is None else unit_m
    calib = rectified_rig(K1, D1, K2, D2, R1, R2, P1, P2, size1,
                          f"ROS camera_info {p1.name} + {p2.name}")
    return ImportedCalibration(calib, tuple(notes))


def _storage(path, keys, what):
    p = need_file(path, what)
    try:
        fs = cv2.FileStorage(p.read_bytes().decode("utf-8", "replace"),
                             cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as exc:
        raise CalibrationFileError(f"expected {what}, got a parse error in {p.name}") from exc
    try:
        if not fs.isOpened() or not fs.root().isMap():
            raise CalibrationFileError(f"expected {what} (a mapping of {', '.join(keys)}), got "
                                       f"{p.name} without one")
        out = {}
        for key in keys:
            node = fs.getNode(key)
            # a scalar or text where a matrix belongs: OpenCV asserts instead of returning None
            mat = node.mat() if node.isMap() else None
            if mat is None:
                raise CalibrationFileError(f"expected a matrix {key!r} in {p.name} ({what}), "
                                           "got none")
            out[key] = np.asarray(mat, np.float64)
    finally:
        fs.release()
    return out, p


def read_opencv_stereo(intrinsics: str | os.PathLike, extrinsics: str | os.PathLike, *,
                       image_size: tuple[int, int] | None = None,
                       unit_m: float | None = None) -> ImportedCalibration:
    """Read OpenCV's ``stereo_calib`` sample output: ``intrinsics.yml`` and ``extrinsics.yml``.

    Parameters
    ----------
    intrinsics : str or path-like
        ``M1 D1 M2 D2`` (camera matrices and distortion rows).
    extrinsics : str or path-like
        ``R T R1 R2 P1 P2 Q``.
    image_size : tuple of int
        Required: the files do not hold it.
    unit_m : float, optional
        Metres per length unit of ``T`` (the sample's board square, or mm); default metres.

    Returns
    -------
    ImportedCalibration
        The rectification as stored (``stereo_match`` applies the same), ``Q`` rebuilt.

    Raises
    ------
    CalibrationFileError
        A matrix missing, or the stored ``R, T`` disagree with ``R1 R2 P1 P2`` (files of two
        runs).
    InputError
        No ``image_size``, or one that does not hold the principal points.
    """
    intr, pi = _storage(intrinsics, ("M1", "D1", "M2", "D2"), "OpenCV intrinsics.yml")
    ext, pe = _storage(extrinsics, ("R", "T", "R1", "R2", "P1", "P2"), "OpenCV extrinsics.yml")
    size = check_size(None, image_size, pi)
    scale = 1.0 if unit_m is None else unit_m
    P2 = ext["P2"].reshape(3, 4).copy()
    P2[:, 3] *= scale
    notes = []
    calib = rectified_rig(matrix(intr["M1"], (3, 3), "M1", pi), intr["D1"].ravel(),
                          matrix(intr["M2"], (3, 3), "M2", pi), intr["D2"].ravel(),
                          matrix(ext["R1"], (3, 3), "R1", pe), matrix(ext["R2"], (3, 3), "R2", pe),
                          matrix(ext["P1"], (3, 4), "P1", pe), P2, size,
                          f"OpenCV {pi.name} + {pe.name}")
    R, T = matrix(ext["R"], (3, 3), "R", pe), matrix(ext["T"], (3, 1), "T", pe).ravel() * scale
    rot = float(np.max(np.abs(calib.R - R)))
    off = float(np.linalg.norm(calib.T - T) / np.linalg.norm(T))
    if rot > 1e-6 or off > 1e-6:
        raise CalibrationFileError(f"expected R, T of {pe.name} to agree with its R1 R2 P1 P2, "
                                   f"got R off by {rot:.2g} and T by {off:.2%}: files of two "
                                   "runs?")
    if scale != 1.0:
        notes.append(f"lengths of {pe.name} scaled by {scale:g} m per unit")
    return ImportedCalibration(calib, tuple(notes))
