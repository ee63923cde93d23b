"""What every importer shares: a pinhole rig made into a :class:`StereoCalibration`, sizes,
lengths and the checks of values read from another tool's file."""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from uwrange.calib.board import parse_length
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import RectifiedGeometry, stereo_rectify
from uwrange.errors import CalibrationFileError, InputError

__all__ = ["ImportedCalibration", "pinhole_rig", "rectified_rig", "parse_image_size",
           "parse_unit", "check_size", "check_principal_point", "matrix", "need_file"]


@dataclass(frozen=True)
class ImportedCalibration:
    """A calibration read from another tool's file, and what the reading had to decide.

    Attributes
    ----------
    calibration : StereoCalibration
    notes : tuple of str
        Conventions applied and approximations made (a dropped skew, a fitted lens model),
        each with its size, for the user to read.
    """

    calibration: StereoCalibration
    notes: tuple[str, ...] = field(default_factory=tuple)


def need_file(path: str | os.PathLike, what: str) -> Path:
    """``path`` as a Path when it is a file, else :class:`CalibrationFileError`."""
    p = Path(path)
    if not p.is_file():
        raise CalibrationFileError(f"expected {what} at {os.fsdecode(p)}, got no such file")
    return p


def matrix(value, shape: tuple[int, int], name: str, path: Path) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` (row-major), or a one-line refusal."""
    try:
        arr = np.asarray(value, np.float64)
    except (TypeError, ValueError) as exc:
        raise CalibrationFileError(f"expected numbers in {name} of {path.name}, got "
                                   f"{str(value)[:60]!r}") from exc
    if arr.size != shape[0] * shape[1]:
        raise CalibrationFileError(f"expected {shape[0] * shape[1]} numbers in {name} of "
                                   f"{path.name} ({shape[0]}x{shape[1]}), got {arr.size}")
    arr = arr.reshape(shape)
    if not np.all(np.isfinite(arr)):
        raise CalibrationFileError(f"expected finite numbers in {name} of {path.name}, got "
                                   f"{arr.ravel().tolist()}")
    return arr


def parse_image_size(text: str | None) -> tuple[int, int] | None:
    """``"1280x960"`` -> ``(1280, 960)`` (width, height); None stays None.

    Raises
    ------
    InputError
        Not ``WxH`` with two positive integers.
    """
    if text is None:
        return None
    m = re.fullmatch(r"\s*(\d+)\s*[xX*]\s*(\d+)\s*", str(text))
    if not m or int(m.group(1)) <= 0 or int(m.group(2)) <= 0:
        raise InputError(f"expected --image-size as WIDTHxHEIGHT in px (e.g. 1280x960), got "
                         f"{text!r}")
    return int(m.group(1)), int(m.group(2))


def parse_unit(text: str | None) -> float | None:
    """A file's length unit in metres: ``"mm"``, ``"m"``, ``"cm"`` or a length such as
    ``"24.5mm"`` (one unit of the file is 24.5 mm: a chessboard square); None stays None.

    Raises
    ------
    InputError
        From :func:`uwrange.calib.board.parse_length`.
    """
    if text is None:
        return None
    t = str(text).strip()
    return parse_length(f"1{t}" if re.fullmatch(r"[a-zA-Z]+", t) else t)


def check_size(file_size: tuple[int, int] | None, given: tuple[int, int] | None,
               path: Path) -> tuple[int, int]:
    """The image size: the file's, the user's (``--image-size``), which must agree.

    Raises
    ------
    InputError
        Neither gives one, or they differ.
    """
    if file_size is not None and given is not None and tuple(file_size) != tuple(given):
        raise InputError(f"expected --image-size to match the {file_size[0]}x{file_size[1]} px "
                         f"of {path.name}, got {given[0]}x{given[1]}; drop --image-size or "
                         "import the calibration of this resolution")
    size = file_size if file_size is not None else given
    if size is None:
        raise InputError(f"expected --image-size WIDTHxHEIGHT: {path.name} does not hold the "
                         "image size")
    return int(size[0]), int(size[1])


def check_principal_point(K: np.ndarray, size: tuple[int, int], name: str) -> None:
    """The principal point lies in the image (a wrong ``--image-size`` puts it outside).

    Raises
    ------
    InputError
        ``(cx, cy)`` outside ``[0, w] x [0, h]``.
    """
    w, h = size
    cx, cy = float(K[0, 2]), float(K[1, 2])
    if not (0.0 <= cx <= w and 0.0 <= cy <= h):
        raise InputError(f"expected the {name} principal point inside the {w}x{h} px image, got "
                         f"({cx:.1f}, {cy:.1f}); check --image-size (the resolution the "
                         "calibration was made at)")


def _calibration(K1, D1, K2, D2, R, T, size, source, rect) -> StereoCalibration:
    try:
        return StereoCalibration(K_left=K1, dist_left=D1, K_right=K2, dist_right=D2, R=R, T=T,
                                 image_size=size, medium="air", refraction_model="none",
                                 R1=rect[0], R2=rect[1], P1=rect[2], P2=rect[3], Q=rect[4],
                                 calibrated_in="air", doffs_px=rect[5], source=source)
    except InputError as exc:
        raise CalibrationFileError(f"expected a usable stereo calibration in {source}, got: "
                                   f"{exc}") from exc


def pinhole_rig(K1: np.ndarray, D1: np.ndarray, K2: np.ndarray, D2: np.ndarray, R: np.ndarray,
                T: np.ndarray, image_size: tuple[int, int], source: str) -> StereoCalibration:
    """A rig of two OpenCV pinhole cameras, rectified as ``uwrange calibrate`` does.

    Parameters
    ----------
    K1, D1, K2, D2 : ndarray
        Camera matrices (3, 3) and OpenCV distortion coefficients, 0-based pixel centres.
    R, T : ndarray
        ``x_right = R x_left + T``, T in metres.
    image_size : tuple of int
        ``(width, height)``.
    source : str
        What it came from (kept in the file).

    Returns
    -------
    StereoCalibration
        Model ``none`` in air, with :func:`~uwrange.calib.rectification.stereo_rectify`'s
        rectification.

    Raises
    ------
    CalibrationFileError
        Values that are not a calibration (a rotation that is not one, no baseline, ...).
    InputError
        A principal point outside the image (:func:`check_principal_point`).
    """
    for K, name in ((K1, "left"), (K2, "right")):
        check_principal_point(K, image_size, name)
    try:
        rect = stereo_rectify(K1, D1, K2, D2, R, T, image_size)
    except Exception as exc:  # cv2.error on degenerate input: one line
        raise CalibrationFileError(f"expected a rig OpenCV can rectify in {source}, got: "
                                   f"{' '.join(str(exc).split())[:160]}") from exc
    return _calibration(K1, D1, K2, D2, R, T, image_size, source, (*rect, 0.0))


def rectified_rig(K1: np.ndarray, D1: np.ndarray, K2: np.ndarray, D2: np.ndarray,
                  R1: np.ndarray, R2: np.ndarray, P1: np.ndarray, P2: np.ndarray,
                  image_size: tuple[int, int], source: str) -> StereoCalibration:
    """A rig given by its rectification (ROS camera_info, OpenCV extrinsics), kept as given.

    Notes
    -----
    With the rectified cameras ``P_i = K'_i [I | t_i]`` and ``x_rect,i = R_i x_i``, the right
    camera is ``x_right = R_2^T (R_1 x_left + t_2 - t_1)``: ``R = R_2^T R_1``,
    ``T = R_2^T K'_2^{-1} P_2[:, 3]`` (``t_1 = 0``). The disparity offset is
    ``doffs = c'_{x,2} - c'_{x,1}`` (0 for ``CALIB_ZERO_DISPARITY``) and ``Q`` is rebuilt from
    ``P_1, P_2`` (:meth:`RectifiedGeometry.to_q`), depth ``Z = f B / (d + doffs)``.

    Raises
    ------
    CalibrationFileError
        A left projection with a translation, rectified cameras of different focal lengths or
        rows, or values that are not a calibration.
    """
    for K, name in ((K1, "left"), (K2, "right")):
        check_principal_point(K, image_size, name)
    if np.any(np.abs(P1[:, 3]) > 1e-9 * max(1.0, abs(P1[0, 0]))):
        raise CalibrationFileError(f"expected the left rectified projection P1 = K' [I | 0] in "
                                   f"{source}, got a translation {P1[:, 3].tolist()}")
    f1, f2 = float(P1[0, 0]), float(P2[0, 0])
    if not (f1 > 0 and math.isclose(f1, f2, rel_tol=1e-9)
            and math.isclose(P1[1, 1], P2[1, 1], rel_tol=1e-9)
            and math.isclose(P1[1, 2], P2[1, 2], rel_tol=1e-9, abs_tol=1e-9)):
        raise CalibrationFileError(f"expected a horizontally rectified pair in {source} (P1 "
                                   f"and P2 of one focal length and one cy), got f {f1:g} / "
                                   f"{f2:g}, cy {P1[1, 2]:g} / {P2[1, 2]:g}")
    t2 = np.linalg.solve(P2[:, :3], P2[:, 3])
    R = R2.T @ R1
    T = R2.T @ t2
    doffs = float(P2[0, 2] - P1[0, 2])
    try:
        geometry = RectifiedGeometry(focal_px=f1, cx=float(P1[0, 2]), cy=float(P1[1, 2]),
                                     baseline_m=float(abs(t2[0])), doffs_px=doffs)
    except InputError as exc:
        raise CalibrationFileError(f"expected a usable rectified pair in {source}, got: {exc}"
                                   ) from exc
    return _calibration(K1, D1, K2, D2, R, T, image_size, source,
                        (R1, R2, P1, P2, geometry.to_q(), doffs))
