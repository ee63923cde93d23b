"""Calibrations in other tools' formats: Middlebury ``calib.txt`` in, ROS ``camera_info`` out.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np
import yaml

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import RectifiedGeometry
from uwrange.errors import CalibrationFileError, InputError
from uwrange.io.atomic import atomic_write

__all__ = ['read_middlebury_calib', 'prerectified_calibration', 'write_ros_camera_info',
           'EXPORT_FORMATS', 'CALIBRATION_JSON_FORMAT', 'ros_camera_info_documents',
           'export_calibration']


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
        :func:`prerectified_calibration` of ``cam0``, ``cam1`` and the baseline in metres, with
        ``doffs_px`` as the file gives it (``cx1 - cx0``); depth ``Z = f B / (d + doffs)``.

    Raises
    ------
    CalibrationFileError
        If the file is missing, a key is missing or malformed, or f or the baseline is not
        positive.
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
    try:
        return prerectified_calibration(K0, K1, baseline_m, size, doffs_px=doffs,
                                        source=f"Middlebury calib.txt {p.name}")
    except InputError as exc:
        raise CalibrationFileError(f"expected a usable rectified pair in Middlebury calib file "
                                   f"{p}, got: {exc}") from exc


def prerectified_calibration(K_left: np.ndarray, K_right: np.ndarray, baseline_m: float,
                             image_size: tuple[int, int], *, doffs_px: float | None = None,
                             source: str = "") -> StereoCalibration:
    """The calibration of an already rectified pair (Middlebury, KITTI): no remap is applied.

    Parameters
    ----------
    K_left, K_right : ndarray, shape (3, 3)
        Rectified camera matrices; ``K_left[0, 0]`` is the focal length f of both, px.
    baseline_m : float
        Baseline B, m, positive.
    image_size : tuple of int
        ``(width, height)``, px.
    doffs_px : float, optional
        Disparity offset as the dataset states it; default ``K_right[0, 2] - K_left[0, 2]``.
    source : str, optional
        What the calibration came from (for the record).

    Returns
    -------
    StereoCalibration
        ``prerectified=True``, ``P1 = [K_left | 0]``, ``P2 = [K_right | (-f B, 0, 0)]``,
        ``T = (-B, 0, 0)``, identity rotations, ``Q`` from :meth:`RectifiedGeometry.to_q`;
        depth ``Z = f B / (d + doffs)``.

    Raises
    ------
    InputError
        If f or B is not positive and finite, a matrix is not 3x3 or the size not positive.
    """
    K_left, K_right = np.asarray(K_left, np.float64), np.asarray(K_right, np.float64)
    if K_left.shape != (3, 3) or K_right.shape != (3, 3):
        raise InputError(f"expected 3x3 camera matrices, got {K_left.shape} and {K_right.shape}")
    doffs = float(K_right[0, 2] - K_left[0, 2]) if doffs_px is None else float(doffs_px)
    geometry = RectifiedGeometry(focal_px=float(K_left[0, 0]), cx=float(K_left[0, 2]),
                                 cy=float(K_left[1, 2]), baseline_m=baseline_m, doffs_px=doffs)
    f, b = geometry.focal_px, geometry.baseline_m
    P1 = np.hstack([K_left, np.zeros((3, 1))])
    P2 = np.hstack([K_right, np.array([[-f * b], [0.0], [0.0]])])
    return StereoCalibration(
        K_left=K_left, dist_left=np.zeros(5), K_right=K_right, dist_right=np.zeros(5),
        R=np.eye(3), T=np.array([-b, 0.0, 0.0]), image_size=image_size, medium="air",
        refraction_model="none", R1=np.eye(3), R2=np.eye(3), P1=P1, P2=P2, Q=geometry.to_q(),
        calibrated_in="air", doffs_px=doffs, prerectified=True, source=source)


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


# ------------------------------------------------------------------------------- export

#: ``uwrange export --to`` formats.
EXPORT_FORMATS = ("ros", "opencv", "middlebury", "json")
#: Format tag of the JSON export.
CALIBRATION_JSON_FORMAT = "uwrange-calibration-json/1"


def _pinhole_lenses(calib: StereoCalibration, what: str) -> tuple[tuple[np.ndarray, np.ndarray],
                                                                  tuple[np.ndarray, np.ndarray]]:
    """The (K, dist) pair per camera that OpenCV's undistort/rectify applies, or a refusal.

    ``none`` and ``watercal`` are stored as such; ``paraxial`` is ``K`` with the focal length
    times ``n_w`` and the same distortion (what uwrange's remap does); ``radial`` remaps each
    pixel through Snell's law, which no pinhole + polynomial model reproduces.
    """
    from uwrange.calib.rectification import paraxial_camera_matrix

    if calib.refraction_model == "radial":
        raise CalibrationFileError(
            f"expected a pinhole lens model for {what} export, got refraction model 'radial' "
            "(its remap follows Snell's law per pixel, not K + distortion); rectify with "
            "uwrange and export --to middlebury, or export the in-air calibration")
    if abs(calib.centre_shift_m) > 0.0:
        raise CalibrationFileError(
            f"expected no virtual-centre shift for {what} export, got Delta = "
            f"{1e3 * calib.centre_shift_m:.3f} mm (depth Z = f B / d - Delta has no place in "
            "that format); derive the calibration with --no-centre-shift or subtract Delta "
            "from the depths yourself")
    lenses = []
    for K, D in ((calib.K_left, calib.dist_left), (calib.K_right, calib.dist_right)):
        if calib.refraction_model == "paraxial":
            K = paraxial_camera_matrix(K, calib.water_index)
        lenses.append((np.asarray(K, np.float64), np.asarray(D, np.float64).reshape(-1)))
    return lenses[0], lenses[1]


def _ros_distortion(dist: np.ndarray) -> np.ndarray:
    """``dist`` as plumb_bob (5) or rational_polynomial (8) coefficients, or a refusal."""
    d = np.asarray(dist, np.float64).reshape(-1)
    if d.size > 8 and np.any(d[8:] != 0.0):
        raise CalibrationFileError(
            f"expected at most 8 distortion coefficients for ROS (plumb_bob: k1 k2 p1 p2 k3, "
            f"rational_polynomial: + k4 k5 k6), got {d.size} with non-zero thin-prism/tilt terms "
            f"{[float(v) for v in d[8:]]}; recalibrate with --distortion standard or rational")
    if d.size > 8:
        return d[:8]
    return np.pad(d, (0, 5 - d.size)) if d.size < 5 else d


def _yaml_matrix(a) -> dict:
    a = np.asarray(a, np.float64)
    return {"rows": int(a.shape[0]), "cols": int(a.shape[1]), "data": [float(v) for v in a.ravel()]}


def ros_camera_info_documents(calib: StereoCalibration) -> dict[str, dict]:
    """The left and right ROS ``camera_info`` documents of a calibration.

    Parameters
    ----------
    calib : StereoCalibration

    Returns
    -------
    dict
        ``{"left.yaml": {...}, "right.yaml": {...}}`` in the camera_calibration_parsers YAML
        layout: ``image_width``, ``image_height``, ``camera_name``, ``camera_matrix`` (K,
        3x3), ``distortion_model`` (``plumb_bob`` or ``rational_polynomial``),
        ``distortion_coefficients`` (D, 1x5 or 1x8), ``rectification_matrix`` (R, 3x3),
        ``projection_matrix`` (P, 3x4, the rectified camera: ``P_right[0, 3] = -f B``).

    Raises
    ------
    CalibrationFileError
        For a model ROS cannot express (``radial``, a centre shift Delta, more than 8
        non-zero distortion coefficients), with the reason.

    Notes
    -----
    ``stereo_image_proc`` computes depth as ``Z = -P_right[0, 3] / d = f B / d`` with the
    disparity d of the pair rectified by ``(K, D, R, P)``; for a Middlebury-style
    calibration (already rectified) K = P[:, :3], D = 0 and R = I.
    """
    (K1, D1), (K2, D2) = _pinhole_lenses(calib, "ROS")
    out = {}
    for name, K, D, R_rect, P in (("left", K1, D1, calib.R1, calib.P1),
                                  ("right", K2, D2, calib.R2, calib.P2)):
        d = _ros_distortion(D)
        out[f"{name}.yaml"] = {
            "image_width": int(calib.image_size[0]), "image_height": int(calib.image_size[1]),
            "camera_name": name, "camera_matrix": _yaml_matrix(K),
            "distortion_model": "rational_polynomial" if d.size == 8 else "plumb_bob",
            "distortion_coefficients": _yaml_matrix(d.reshape(1, -1)),
            "rectification_matrix": _yaml_matrix(R_rect), "projection_matrix": _yaml_matrix(P),
        }
    return out


def _opencv_documents(calib: StereoCalibration) -> dict[str, bytes]:
    import cv2

    (K1, D1), (K2, D2) = _pinhole_lenses(calib, "OpenCV")
    docs = {}
    for name, items in (("intrinsics.yml", (("M1", K1), ("D1", D1.reshape(1, -1)), ("M2", K2),
                                            ("D2", D2.reshape(1, -1)))),
                        ("extrinsics.yml", (("R", calib.R), ("T", calib.T.reshape(3, 1)),
                                            ("R1", calib.R1), ("R2", calib.R2), ("P1", calib.P1),
                                            ("P2", calib.P2), ("Q", calib.Q)))):
        fs = cv2.FileStorage(name, cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
        source = (calib.source or "uwrange").encode("utf-8", "backslashreplace").decode()
        fs.writeComment(f"uwrange export --to opencv ({source}); "
                        "units metres and pixels; x_right = R x_left + T")
        for key, value in items:
            fs.write(key, np.asarray(value, np.float64))
        docs[name] = fs.releaseAndGetString().encode("utf-8")
    return docs


def _middlebury_text(calib: StereoCalibration) -> str:
    if abs(calib.centre_shift_m) > 0.0:
        raise CalibrationFileError(
            f"expected no virtual-centre shift for Middlebury export, got Delta = "
            f"{1e3 * calib.centre_shift_m:.3f} mm (Z = f B / (d + doffs) has no Delta); derive "
            "the calibration with --no-centre-shift or subtract Delta from the depths yourself")
    P1, P2 = calib.P1, calib.P2
    baseline_m = float(-P2[0, 3] / P2[0, 0])

    def cam(P):
        v = [float(x) for x in (P[0, 0], P[0, 1], P[0, 2], P[1, 0], P[1, 1], P[1, 2])]
        return f"[{v[0]!r} {v[1]!r} {v[2]!r}; {v[3]!r} {v[4]!r} {v[5]!r}; 0 0 1]"

    return "\n".join([
        f"cam0={cam(P1)}", f"cam1={cam(P2)}", f"doffs={float(P2[0, 2] - P1[0, 2])!r}",
        f"baseline={1e3 * baseline_m!r}", f"width={calib.image_size[0]}",
        f"height={calib.image_size[1]}", ""])


def _json_document(calib: StereoCalibration) -> dict:
    from dataclasses import fields

    from uwrange.io.formats import provenance, to_jsonable

    body = {f.name: getattr(calib, f.name) for f in fields(calib)}
    body["image_size"] = list(calib.image_size)
    return {"format": CALIBRATION_JSON_FORMAT, "made_by": provenance(),
            "units": "metres, pixels; x_right = R x_left + T", "baseline_m": calib.baseline_m,
            **to_jsonable(body)}


def _check_output_dir(out_dir: Path) -> None:
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError(f"expected an output folder, got {out_dir} (a file); choose another -o")
    for parent in out_dir.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError(f"expected an output folder, got {out_dir} below the file "
                                 f"{parent}; choose another -o")
            break


def export_calibration(calib: StereoCalibration, to: str, out_dir: str | os.PathLike
                       ) -> list[Path]:
    """Write a calibration in another tool's format; all files or none.

    Parameters
    ----------
    calib : StereoCalibration
    to : {"ros", "opencv", "middlebury", "json"}
        ``ros``: ``left.yaml`` and ``right.yaml`` camera_info (see
        :func:`ros_camera_info_documents`); ``opencv``: ``intrinsics.yml`` (M1 D1 M2 D2) and
        ``extrinsics.yml`` (R T R1 R2 P1 P2 Q) as OpenCV's ``stereo_calib`` sample writes and
        ``stereo_match`` reads them; ``middlebury``: ``calib.txt`` of the *rectified* pair
        (images rectified by uwrange: ``cam0``/``cam1`` are P1/P2, ``baseline`` in mm,
        ``doffs`` = cx1 - cx0); ``json``: ``calibration.json``, every field of the
        calibration (any model) and ``format`` ``uwrange-calibration-json/1``.
    out_dir : str or path-like
        Folder (created).

    Returns
    -------
    list of Path

    Raises
    ------
    InputError
        For an unknown format or an output folder that is a file or lies below one.
    CalibrationFileError
        For a model the format cannot express (see :func:`ros_camera_info_documents`;
        ``opencv`` refuses the same; ``middlebury`` refuses only a centre shift).
    """
    from contextlib import ExitStack

    from uwrange.io.atomic import atomic_write

    if to not in EXPORT_FORMATS:
        raise InputError(f"expected an export format in {EXPORT_FORMATS}, got {to!r}")
    if to == "ros":
        files = {k: yaml.safe_dump(v, sort_keys=False).encode("utf-8")
                 for k, v in ros_camera_info_documents(calib).items()}
    elif to == "opencv":
        files = _opencv_documents(calib)
    elif to == "middlebury":
        files = {"calib.txt": _middlebury_text(calib).encode("utf-8")}
    else:
        import json

        files = {"calibration.json": (json.dumps(_json_document(calib), indent=2) + "\n"
                                      ).encode("utf-8")}
    out = Path(out_dir)
    _check_output_dir(out)
    with ExitStack() as stack:
        for name, data in files.items():
            stack.enter_context(atomic_write(out / name)).write(data)
    return [out / name for name in files]
