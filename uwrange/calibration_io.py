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
import tempfile
from dataclasses import dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np
import yaml

from uwrange.errors import CalibrationFileError, InputError

__all__ = [
    "FORMAT_VERSION",
    "DEFAULT_CALIBRATION_FILE",
    "REFRACTION_MODELS",
    "MEDIA",
    "StereoCalibration",
    "write_calibration",
    "read_calibration",
    "read_middlebury_calib",
    "write_ros_camera_info",
]

#: Version of the file layout written by :func:`write_calibration`.
FORMAT_VERSION = 1
#: File that ``uwrange calibrate`` writes and ``uwrange measure`` looks for by default.
DEFAULT_CALIBRATION_FILE = "uwrange_calib.yaml"
#: Refraction models: ``none`` (in air, or pass-through), ``watercal`` (calibrated in water),
#: ``paraxial`` (f x n_w), ``radial`` (exact single-viewpoint law), see refraction.md §6.1.
REFRACTION_MODELS = ("none", "watercal", "paraxial", "radial")
MEDIA = ("air", "water")

_MAGIC = "uwrange-stereo-calibration"
_MATRICES = {"K_left": (3, 3), "K_right": (3, 3), "R": (3, 3), "T": (3, 1),
             "R1": (3, 3), "R2": (3, 3), "P1": (3, 4), "P2": (3, 4), "Q": (4, 4)}


@dataclass(frozen=True)
class StereoCalibration:
    """A calibrated stereo rig, everything ``measure`` needs.

    Attributes
    ----------
    K_left, K_right : ndarray, shape (3, 3)
        Camera matrices of the lens model calibrated in ``calibrated_in`` (for ``paraxial`` and
        ``radial`` that is the in-air lens; the water model is applied on top).
    dist_left, dist_right : ndarray, shape (k,)
        OpenCV distortion coefficients (5: k1 k2 p1 p2 k3, or 8 with the rational model).
    R : ndarray, shape (3, 3)
        ``R_right_from_left``: ``x_right = R @ x_left + T``.
    T : ndarray, shape (3,)
        Translation in metres (``-R.T @ T`` is the right camera centre in the left frame).
    image_size : tuple of int
        ``(width, height)`` in px.
    medium : str
        Where the rig is used: ``"air"`` or ``"water"``.
    refraction_model : str
        One of :data:`REFRACTION_MODELS`.
    R1, R2, P1, P2, Q : ndarray
        Rectification of the effective (in-medium) cameras as ``cv2.stereoRectify`` returns it:
        shapes (3, 3), (3, 3), (3, 4), (3, 4), (4, 4).
    calibrated_in : str
        Medium of the board images that gave K, dist, R, T.
    water_index : float or None
        n_w used by the refraction model (or recorded for a water calibration).
    port_distance_m, port_thickness_m, port_glass_index : float or None
        Flat-port geometry, when known.
    centre_shift_m : float
        Virtual-centre shift Delta; depth from the physical camera is ``f_v B / d - Delta``.
    rms_px : dict
        ``{"left", "right", "stereo"}`` reprojection RMS in px (NaN when unknown).
    per_view_rms_px : ndarray, shape (V, 3)
        Per used view: left, right, stereo RMS in px.
    view_names : tuple of str
        Names of the used views, in the order of ``per_view_rms_px``.
    epipolar_error_px : float
        RMS vertical disparity of the board corners after rectification (NaN when unknown).
    doffs_px : float
        Disparity offset (Middlebury ``doffs``); 0 for our own rectification.
    prerectified : bool
        True when the images are already rectified (Middlebury): no remap is applied.
    source : str
        What made this calibration (for the record).
    """

    K_left: np.ndarray
    dist_left: np.ndarray
    K_right: np.ndarray
    dist_right: np.ndarray
    R: np.ndarray
    T: np.ndarray
    image_size: tuple[int, int]
    medium: str
    refraction_model: str
    R1: np.ndarray
    R2: np.ndarray
    P1: np.ndarray
    P2: np.ndarray
    Q: np.ndarray
    calibrated_in: str = "air"
    water_index: float | None = None
    port_distance_m: float | None = None
    port_thickness_m: float | None = None
    port_glass_index: float | None = None
    centre_shift_m: float = 0.0
    rms_px: dict = field(default_factory=lambda: {"left": np.nan, "right": np.nan,
                                                  "stereo": np.nan})
    per_view_rms_px: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    view_names: tuple[str, ...] = ()
    epipolar_error_px: float = float("nan")
    doffs_px: float = 0.0
    prerectified: bool = False
    source: str = ""

    def __post_init__(self) -> None:
        for name, shape in _MATRICES.items():
            arr = np.asarray(getattr(self, name), np.float64)
            if name == "T":
                arr = arr.reshape(-1)
                shape = (3,)
            if arr.shape != shape:
                raise InputError(f"expected {name} of shape {shape}, got {arr.shape}")
            object.__setattr__(self, name, arr)
        for name in ("dist_left", "dist_right"):
            arr = np.asarray(getattr(self, name), np.float64).reshape(-1)
            if arr.size not in (4, 5, 8, 12, 14):
                raise InputError(f"expected 4, 5, 8, 12 or 14 distortion coefficients in "
                                 f"{name}, got {arr.size}")
            object.__setattr__(self, name, arr)
        w, h = (int(v) for v in self.image_size)
        if w <= 0 or h <= 0:
            raise InputError(f"expected a positive image size (width, height), got {self.image_size}")
        object.__setattr__(self, "image_size", (w, h))
        if self.medium not in MEDIA or self.calibrated_in not in MEDIA:
            raise InputError(f"expected medium in {MEDIA}, got {self.medium!r}/{self.calibrated_in!r}")
        if self.refraction_model not in REFRACTION_MODELS:
            raise InputError(f"expected a refraction model in {REFRACTION_MODELS}, "
                             f"got {self.refraction_model!r}")
        if self.refraction_model in ("paraxial", "radial") and not self.water_index:
            raise InputError(f"expected a water index for the {self.refraction_model} model, got none")
        object.__setattr__(self, "per_view_rms_px",
                           np.asarray(self.per_view_rms_px, np.float64).reshape(-1, 3))
        object.__setattr__(self, "view_names", tuple(str(v) for v in self.view_names))

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres, ``|T|`` in metres."""
        return float(np.linalg.norm(self.T))

    @property
    def rectified_focal_px(self) -> float:
        """Focal length of the rectified (effective) cameras, ``P1[0, 0]`` in px."""
        return float(self.P1[0, 0])

    def replace(self, **changes) -> "StereoCalibration":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)


def _opt(value: float | None) -> float:
    return float("nan") if value is None else float(value)


def _from_opt(value: float) -> float | None:
    return None if not np.isfinite(value) else float(value)


def write_calibration(calib: StereoCalibration, path: str | os.PathLike) -> Path:
    """Write a calibration as OpenCV FileStorage YAML, atomically (temp file, then rename).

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
        If the name does not end in .yaml/.yml.
    """
    out = Path(path)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"expected a calibration file name ending in .yaml or .yml, got {out.name!r}")
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=".tmp.yaml", dir=out.parent)
    os.close(fd)
    try:
        fs = cv2.FileStorage(tmp_name, cv2.FILE_STORAGE_WRITE)
        fs.writeComment("uwrange stereo calibration; units: metres and pixels; "
                        "x_right = R x_left + T; image_size = [width, height]")
        fs.write("format", _MAGIC)
        fs.write("format_version", FORMAT_VERSION)
        fs.write("units", "metres")
        fs.write("source", calib.source)
        fs.write("image_width", calib.image_size[0])
        fs.write("image_height", calib.image_size[1])
        fs.write("medium", calib.medium)
        fs.write("calibrated_in", calib.calibrated_in)
        fs.write("refraction_model", calib.refraction_model)
        fs.write("water_index", _opt(calib.water_index))
        fs.write("port_distance_m", _opt(calib.port_distance_m))
        fs.write("port_thickness_m", _opt(calib.port_thickness_m))
        fs.write("port_glass_index", _opt(calib.port_glass_index))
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
            fs.write("", name)
        fs.endWriteStruct()
        fs.write("end_of_calibration", 1)
        fs.release()
        os.replace(tmp_name, out)
    finally:
        if os.path.exists(tmp_name):
            os.unlink(tmp_name)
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
        A uwrange YAML file, or a Middlebury ``calib.txt`` (recognised by its ``cam0=`` line).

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
    head = p.read_bytes()[:4096].decode("utf-8", "replace")
    if re.search(r"^\s*cam0\s*=", head, re.M):
        return read_middlebury_calib(p)
    try:
        fs = cv2.FileStorage(str(p), cv2.FILE_STORAGE_READ)
    except (cv2.error, SystemError) as exc:  # the parser's cv2.error may surface as SystemError
        raise CalibrationFileError(f"expected a readable OpenCV YAML calibration file, got a "
                                   f"parse error in {p} (truncated or edited?)") from exc
    try:
        if not fs.isOpened():
            raise CalibrationFileError(f"expected an OpenCV YAML calibration file, could not open {p}")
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
            )
        except InputError as exc:
            raise CalibrationFileError(f"expected consistent calibration values in {p}, got: {exc}"
                                       ) from exc
    finally:
        fs.release()
    return calib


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
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = target.with_name(f".{target.name}.tmp")
        tmp.write_text(yaml.safe_dump(_ros_info(name, calib, K, dist, Rr, P), sort_keys=False))
        os.replace(tmp, target)
        out.append(target)
    return out[0], out[1]
