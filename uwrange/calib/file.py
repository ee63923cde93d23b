"""The calibration file: the in-memory :class:`StereoCalibration` and its one file format.

This is the only module that knows the format. Files are OpenCV FileStorage YAML, so OpenCV
users read them directly::

    fs = cv2.FileStorage("uwrange_calib.yaml", cv2.FILE_STORAGE_READ)
    K_left = fs.getNode("K_left").mat()

Units are metres and pixels. Also here: export to ROS ``camera_info`` YAML and a reader for
Middlebury ``calib.txt`` (an already rectified pair with ``doffs``).
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.foreign import read_middlebury_calib
from uwrange.calib.model import StereoCalibration
from uwrange.errors import CalibrationFileError, InputError
from uwrange.optics.refraction import FlatPort
from uwrange.io import guard
from uwrange.io.atomic import atomic_path

__all__ = ['FORMAT_VERSION', 'DEFAULT_CALIBRATION_FILE', 'write_calibration', 'read_calibration']

#: Version of the file layout written by :func:`write_calibration`.
FORMAT_VERSION = 1
#: File that ``uwrange calibrate`` writes and ``uwrange measure`` looks for by default.
DEFAULT_CALIBRATION_FILE = "uwrange_calib.yaml"

_MAGIC = "uwrange-stereo-calibration"


def _opt(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _text(value: str) -> str:
    """``value`` as valid UTF-8 text: undecodable file-name bytes (lone surrogates, PEP 383)
    become ``\\udcXX`` (OpenCV's FileStorage crashes on them)."""
    return str(value).encode("utf-8", "backslashreplace").decode("utf-8")


def _from_opt(value: float) -> float | None:
    return None if not np.isfinite(value) else float(value)


def write_calibration(calib: StereoCalibration, path: str | os.PathLike) -> Path:
    """Write a calibration as OpenCV FileStorage YAML, atomically (:func:`~uwrange.io.atomic.atomic_path`).

    Parameters
    ----------
    calib : StereoCalibration
        What to write.
    path : str or path-like
        Output file; should end in ``.yaml`` or ``.yml``.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    InputError
        If the name does not end in .yaml/.yml, or the file cannot be written.
    """
    out = Path(path)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"expected a calibration file name ending in .yaml or .yml, got {out.name!r}")
    # cv2.FileStorage writes by name and picks YAML from the suffix: atomic_path keeps it.
    with atomic_path(out) as tmp:
        # Built in memory and written by Python: OpenCV never sees the file name, so any
        # name the OS accepts works (bytes that are not UTF-8 included).
        fs = cv2.FileStorage(".yaml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
        if not fs.isOpened():
            raise InputError(f"expected a writable calibration file at {out}, got OpenCV unable "
                             "to open it; check the folder's permissions")
        fs.writeComment("uwrange stereo calibration; units: metres and pixels; "
                        "x_right = R x_left + T; image_size = [width, height]")
        fs.write("format", _MAGIC)
        fs.write("format_version", FORMAT_VERSION)
        fs.write("units", "metres")
        fs.write("source", _text(calib.source))
        fs.write("image_width", calib.image_size[0])
        fs.write("image_height", calib.image_size[1])
        fs.write("medium", calib.medium)
        fs.write("calibrated_in", calib.calibrated_in)
        fs.write("refraction_model", calib.refraction_model)
        fs.write("water_index", _opt(calib.water_index))
        fs.write("port_distance_m", _opt(calib.port_distance_m))
        fs.write("port_thickness_m", _opt(calib.port_thickness_m))
        fs.write("port_glass_index", _opt(calib.port_glass_index))
        _write_ports_and_covariance(fs, calib)
        fs.write("centre_shift_m", float(calib.centre_shift_m))
        fs.write("doffs_px", float(calib.doffs_px))
        fs.write("prerectified", int(calib.prerectified))
        fs.write("K_left", calib.K_left)
        fs.write("dist_left", calib.dist_left.reshape(1, -1))
        fs.write("K_right", calib.K_right)
        fs.write("dist_right", calib.dist_right.reshape(1, -1))
        fs.write("R", calib.R)
        fs.write("T", calib.T.reshape(3, 1))
        for name in ("R1", "R2", "P1", "P2", "Q"):
            fs.write(name, getattr(calib, name))
        fs.write("baseline_m", calib.baseline_m)
        fs.write("rms_left_px", float(calib.rms_px["left"]))
        fs.write("rms_right_px", float(calib.rms_px["right"]))
        fs.write("rms_stereo_px", float(calib.rms_px["stereo"]))
        fs.write("epipolar_error_px", float(calib.epipolar_error_px))
        fs.writeComment("per used view: left, right, stereo RMS in px")
        fs.write("per_view_rms_px", calib.per_view_rms_px if len(calib.per_view_rms_px)
                 else np.zeros((0, 3)))
        fs.startWriteStruct("view_names", cv2.FileNode_SEQ)
        for name in calib.view_names:
            fs.write("", _text(name))
        fs.endWriteStruct()
        fs.write("end_of_calibration", 1)
        tmp.write_bytes(fs.releaseAndGetString().encode("utf-8"))
    return out


def _write_ports_and_covariance(fs: cv2.FileStorage, calib: StereoCalibration) -> None:
    # Optional keys (raytrace model; the boards' depths): files without them read as before.
    for side, port in (("left", calib.port_left), ("right", calib.port_right)):
        if port is not None:
            fs.writeComment(f"{side} port: distance d, thickness t (m), glass index, normal nx ny nz")
            fs.write(f"port_{side}", np.array([[port.distance_m, port.thickness_m,
                                                port.glass_index, *port.normal]]))
    if calib.parameter_names:
        fs.writeComment("covariance of the estimated parameters (SI units, angles in rad)")
        fs.startWriteStruct("parameter_names", cv2.FileNode_SEQ)
        for name in calib.parameter_names:
            fs.write("", name)
        fs.endWriteStruct()
        fs.write("parameter_covariance", calib.parameter_covariance)
    if calib.board_depth_m is not None:
        fs.writeComment("depths of the used views' board corners, left camera: near, far (m)")
        fs.write("board_depth_m", np.array([calib.board_depth_m], np.float64))


def _read_ports_and_covariance(fs: cv2.FileStorage) -> dict:
    out = {}
    for side in ("left", "right"):
        mat = fs.getNode(f"port_{side}").mat()
        if mat is not None:
            v = mat.ravel()
            out[f"port_{side}"] = FlatPort(float(v[0]), float(v[1]), float(v[2]),
                                           tuple(float(x) for x in v[3:6]))
    names = fs.getNode("parameter_names")
    if not names.empty():
        out["parameter_names"] = tuple(names.at(i).string() for i in range(names.size()))
        cov = fs.getNode("parameter_covariance").mat()
        out["parameter_covariance"] = np.zeros((0, 0)) if cov is None else cov
    depths = fs.getNode("board_depth_m").mat()
    if depths is not None and depths.size == 2:
        out["board_depth_m"] = (float(depths.ravel()[0]), float(depths.ravel()[1]))
    return out


def _node(fs: cv2.FileStorage, key: str, path: Path) -> cv2.FileNode:
    node = fs.getNode(key)
    if node.empty():
        raise CalibrationFileError(f"expected key {key!r} in calibration file {path}, got none; "
                                   "re-run uwrange calibrate to rewrite it")
    return node


def read_calibration(path: str | os.PathLike) -> StereoCalibration:
    """Read a calibration written by :func:`write_calibration`, or a Middlebury ``calib.txt``.

    Parameters
    ----------
    path : str or path-like
        A uwrange YAML file, a Middlebury ``calib.txt`` (recognised by its ``cam0=`` line), or
        one of the foreign files that need no options (:func:`uwrange.calib.imports.sniff_foreign`:
        a MATLAB ``.mat`` stereo parameters struct, a Kalibr camchain).

    Returns
    -------
    StereoCalibration

    Raises
    ------
    CalibrationFileError
        If the file is missing, unreadable, truncated, of another format or version, or lacks
        keys.
    """
    p = Path(path)
    if not p.is_file():
        raise CalibrationFileError(f"expected a calibration file at {p}, got no such file; "
                                   "run uwrange calibrate first or pass --calib")
    guard.note_input(p)
    head = p.read_bytes()[:4096].decode("utf-8", "replace")
    if re.search(r"^\s*cam0\s*=", head, re.M):
        return read_middlebury_calib(p)
    from uwrange.calib.imports import read_foreign, sniff_foreign

    if _MAGIC not in head and sniff_foreign(p) is not None:   # a .mat or a Kalibr camchain
        return read_foreign(p).calibration
    try:
        # Parsed from memory: OpenCV never sees the name (bytes that are not UTF-8 work).
        fs = cv2.FileStorage(p.read_bytes().decode("utf-8", "replace"),
                             cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as exc:  # the parser's cv2.error may surface as SystemError
        raise CalibrationFileError(f"expected a readable OpenCV YAML calibration file, got a "
                                   f"parse error in {p} (truncated or edited?)") from exc
    try:
        if not fs.isOpened():
            raise CalibrationFileError(f"expected an OpenCV YAML calibration file, could not open {p}")
        if not fs.root().isMap():  # getNode on a list or a scalar is an OpenCV assertion
            raise CalibrationFileError(f"expected a mapping of keys (format, K_left, ...) at the "
                                       f"top of calibration file {p}, got a list or a single "
                                       "value; re-run uwrange calibrate to rewrite it")
        fmt = fs.getNode("format")
        if fmt.empty() or fmt.string() != _MAGIC:
            raise CalibrationFileError(f"expected a uwrange calibration file ({_MAGIC}), got "
                                       f"{p} without that format tag")
        version = int(_node(fs, "format_version", p).real())
        if version != FORMAT_VERSION:
            raise CalibrationFileError(f"expected calibration format_version {FORMAT_VERSION}, got "
                                       f"{version} in {p}; re-run uwrange calibrate")
        if fs.getNode("end_of_calibration").empty():
            raise CalibrationFileError(f"expected a complete calibration file, got {p} truncated "
                                       "(no end_of_calibration key); re-run uwrange calibrate")
        mats = {}
        for key in ("K_left", "dist_left", "K_right", "dist_right", "R", "T",
                    "R1", "R2", "P1", "P2", "Q"):
            mat = _node(fs, key, p).mat()
            if mat is None:
                raise CalibrationFileError(f"expected a matrix under {key!r} in {p}, got none")
            mats[key] = mat
        names_node = _node(fs, "view_names", p)
        names = tuple(names_node.at(i).string() for i in range(names_node.size()))
        pv = fs.getNode("per_view_rms_px").mat()
        try:
            calib = StereoCalibration(
                **mats,
                image_size=(int(_node(fs, "image_width", p).real()),
                            int(_node(fs, "image_height", p).real())),
                medium=_node(fs, "medium", p).string(),
                calibrated_in=_node(fs, "calibrated_in", p).string(),
                refraction_model=_node(fs, "refraction_model", p).string(),
                water_index=_from_opt(_node(fs, "water_index", p).real()),
                port_distance_m=_from_opt(_node(fs, "port_distance_m", p).real()),
                port_thickness_m=_from_opt(_node(fs, "port_thickness_m", p).real()),
                port_glass_index=_from_opt(_node(fs, "port_glass_index", p).real()),
                centre_shift_m=_node(fs, "centre_shift_m", p).real(),
                doffs_px=_node(fs, "doffs_px", p).real(),
                prerectified=bool(int(_node(fs, "prerectified", p).real())),
                rms_px={"left": _node(fs, "rms_left_px", p).real(),
                        "right": _node(fs, "rms_right_px", p).real(),
                        "stereo": _node(fs, "rms_stereo_px", p).real()},
                per_view_rms_px=np.zeros((0, 3)) if pv is None else pv,
                view_names=names,
                epipolar_error_px=_node(fs, "epipolar_error_px", p).real(),
                source=fs.getNode("source").string(),
                **_read_ports_and_covariance(fs),
            )
        except InputError as exc:
            raise CalibrationFileError(f"expected consistent calibration values in {p}, got: {exc}"
                                       ) from exc
    finally:
        fs.release()
    return calib
