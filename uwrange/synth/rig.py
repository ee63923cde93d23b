"""Stereo rig of the renderer: cameras, flat ports, medium; pixel rays and point projection.

The renderer's world frame is the physical left camera frame (x right, y down, z forward).
The right camera follows OpenCV's convention ``x_right = R @ x_left + T``.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np

from uwrange.errors import InputError
from uwrange.optics.camera import (
    normalised_to_pixels,
    normalised_to_rays,
    pixels_to_normalised,
)
from uwrange.optics.refraction import FlatPort, project_to_air, trace_to_water

__all__ = ["CameraIntrinsics", "StereoRig", "default_rig", "rig_from_dict", "rig_from_spec",
           "read_rig_spec", "subpixel_offsets"]


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole camera with OpenCV distortion.

    Parameters
    ----------
    K : ndarray, shape (3, 3)
        Camera matrix (px).
    dist : ndarray, shape (5,)
        k1, k2, p1, p2, k3.
    image_size : tuple of int
        (width, height) in px.
    """

    K: np.ndarray
    dist: np.ndarray
    image_size: tuple[int, int]

    def to_dict(self) -> dict:
        return {"K": np.asarray(self.K).tolist(), "dist": np.asarray(self.dist).ravel().tolist(),
                "image_size": list(self.image_size)}

    def scaled(self, image_size: tuple[int, int]) -> "CameraIntrinsics":
        """Same optics resampled to another image size (focal and centre scale with width/height)."""
        sx = image_size[0] / self.image_size[0]
        sy = image_size[1] / self.image_size[1]
        K = np.array(self.K, dtype=np.float64)
        K[0, :] *= sx
        K[1, :] *= sy
        # (cx + 0.5) scales with the image, not cx: pixel centres are at integer coordinates.
        K[0, 2] = (self.K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * sy - 0.5
        return CameraIntrinsics(K, np.array(self.dist, dtype=np.float64), tuple(image_size))


#: The shortest baseline a rig may have (0.1 mm): below it no disparity can be measured.
MIN_BASELINE_M = 1e-4


@dataclass(frozen=True)
class StereoRig:
    """Two cameras behind flat ports (or bare, for ``ports=None``) in a medium of index n.

    Parameters
    ----------
    left, right : CameraIntrinsics
        In-air intrinsics of each camera.
    R : ndarray, shape (3, 3)
        Rotation, ``x_right = R @ x_left + T``.
    T : ndarray, shape (3,)
        Translation in metres.
    port_left, port_right : FlatPort or None
        Flat ports; None means no housing.
    medium_index : float
        Index of the medium outside the ports: 1.0 in air, n_w in water.
    """

    left: CameraIntrinsics
    right: CameraIntrinsics
    R: np.ndarray
    T: np.ndarray
    port_left: FlatPort | None
    port_right: FlatPort | None
    medium_index: float = 1.0
    name: str = field(default="rig")

    def __post_init__(self) -> None:
        if not 1.0 <= float(self.medium_index) <= 1.8:
            raise InputError(f"expected a medium index in [1.0, 1.8], got {self.medium_index!r}")
        R, T = np.asarray(self.R, float), np.asarray(self.T, float)
        if R.shape != (3, 3) or T.size != 3 or not (np.isfinite(R).all() and np.isfinite(T).all()):
            raise InputError(f"expected a finite 3x3 R and 3-vector T, got shapes {R.shape} and "
                             f"{T.shape}")
        if not np.linalg.norm(T) >= MIN_BASELINE_M:
            raise InputError(f"expected a baseline |T| of at least {MIN_BASELINE_M * 1e3:g} mm, "
                             f"got {np.linalg.norm(T) * 1e3:g} mm: two cameras at one place "
                             "see no disparity")

    @property
    def in_water(self) -> bool:
        return float(self.medium_index) > 1.0

    def camera(self, side: str) -> tuple[CameraIntrinsics, FlatPort | None, np.ndarray, np.ndarray]:
        """(intrinsics, port, R_cam_from_world, t_cam_from_world) for ``side`` 'left' or 'right'."""
        if side == "left":
            return self.left, self.port_left, np.eye(3), np.zeros(3)
        if side == "right":
            return self.right, self.port_right, np.asarray(self.R, float), np.asarray(self.T, float)
        raise InputError(f"expected side 'left' or 'right', got {side!r}")

    def in_medium(self, medium_index: float) -> "StereoRig":
        """The same rig in another medium (1.0 = air)."""
        return replace(self, medium_index=float(medium_index))

    def scaled(self, image_size: tuple[int, int]) -> "StereoRig":
        """The same rig with both cameras resampled to ``image_size`` (width, height)."""
        return replace(self, left=self.left.scaled(image_size), right=self.right.scaled(image_size))

    def world_rays(self, side: str, uv_px: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Rays in the world (left camera) frame for pixels of one camera.

        Parameters
        ----------
        side : {'left', 'right'}
        uv_px : ndarray, shape (N, 2)
            Pixel coordinates in the distorted image.

        Returns
        -------
        origins : ndarray, shape (N, 3)
            Start of the ray in the outer medium (on the port's outer surface), world frame (m).
        dirs : ndarray, shape (N, 3)
            Unit directions in the outer medium, world frame.
        air_len : ndarray, shape (N,)
            Length of the ray inside the housing (camera centre to outer port surface), m;
            the outer-medium path starts after it.
        """
        cam, port, R_cw, t_cw = self.camera(side)
        a = normalised_to_rays(pixels_to_normalised(uv_px, cam.K, cam.dist))
        if port is None:
            o, w = np.zeros_like(a), a
        else:
            o, w = trace_to_water(a, port, float(self.medium_index))
        # world = R_cw^T (x_cam - t_cw)
        o_w = (o - t_cw[None, :]) @ R_cw
        w_w = w @ R_cw
        return o_w, w_w, np.linalg.norm(o, axis=1)

    def project(self, side: str, points_world: np.ndarray) -> np.ndarray:
        """Exact pixel coordinates of world points (through the port and lens distortion).

        Parameters
        ----------
        side : {'left', 'right'}
        points_world : ndarray, shape (N, 3)

        Returns
        -------
        ndarray, shape (N, 2)
            Pixels (u, v); NaN for points behind the camera.
        """
        cam, port, R_cw, t_cw = self.camera(side)
        X = np.asarray(points_world, dtype=np.float64) @ R_cw.T + t_cw[None, :]
        out = np.full((X.shape[0], 2), np.nan)
        front = X[:, 2] > (0.0 if port is None else port.distance_m + port.thickness_m + 1e-6)
        if not np.any(front):
            return out
        if port is None:
            xy = X[front, :2] / X[front, 2:]
        else:
            a = project_to_air(X[front], port, float(self.medium_index))
            xy = a[:, :2] / a[:, 2:]
        out[front] = normalised_to_pixels(xy, cam.K, cam.dist)
        return out

    def camera_centre(self, side: str) -> np.ndarray:
        """Centre of projection of a camera in the world frame (m)."""
        _, _, R_cw, t_cw = self.camera(side)
        return -R_cw.T @ t_cw

    def to_dict(self) -> dict:
        def port_dict(p: FlatPort | None):
            if p is None:
                return None
            return {"distance_m": p.distance_m, "thickness_m": p.thickness_m,
                    "glass_index": p.glass_index, "normal": list(p.normal)}
        return {
            "name": self.name,
            "convention": "x_right = R @ x_left + T; metres; world frame = physical left camera",
            "left": self.left.to_dict(), "right": self.right.to_dict(),
            "R": np.asarray(self.R).tolist(), "T": np.asarray(self.T).ravel().tolist(),
            "port_left": port_dict(self.port_left), "port_right": port_dict(self.port_right),
            "medium_index": float(self.medium_index),
        }


def rig_from_dict(data: dict) -> StereoRig:
    """Rebuild a :class:`StereoRig` from :meth:`StereoRig.to_dict` (e.g. a truth.json ``rig``).

    Raises
    ------
    InputError
        A key is missing or malformed.
    """
    try:
        cams = [CameraIntrinsics(np.array(data[s]["K"], float), np.array(data[s]["dist"], float),
                                 tuple(int(v) for v in data[s]["image_size"])) for s in ("left", "right")]
        ports = [None if data[k] is None else FlatPort(
            data[k]["distance_m"], data[k]["thickness_m"], data[k]["glass_index"],
            tuple(data[k]["normal"])) for k in ("port_left", "port_right")]
        return StereoRig(cams[0], cams[1], np.array(data["R"], float), np.array(data["T"], float),
                         ports[0], ports[1], float(data["medium_index"]), name=str(data.get("name", "rig")))
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"expected a rig description with K, dist, R, T, ports and medium_index, "
                         f"got a malformed one ({exc})") from exc


def _rotation(rx: float, ry: float, rz: float) -> np.ndarray:
    return cv2.Rodrigues(np.array([rx, ry, rz], dtype=np.float64))[0]


def default_rig(image_size: tuple[int, int] = (1280, 960), *, medium_index: float = 1.0,
                with_ports: bool = True) -> StereoRig:
    """The bundled rig: an ROV stereo camera like the reference paper's, at ``image_size``.

    1280x960, about 70 deg horizontal field of view in air (fx = 914 px), 60 mm baseline, a
    small relative rotation (0.2-0.4 deg) and slightly different intrinsics per camera, mild
    barrel distortion, flat glass ports with d = 5 mm, t = 8 mm, n_g = 1.52.
    """
    base_size = (1280, 960)
    left = CameraIntrinsics(
        np.array([[914.0, 0.0, 643.5], [0.0, 913.2, 478.0], [0.0, 0.0, 1.0]]),
        np.array([-0.110, 0.062, 0.0004, -0.0003, -0.012]), base_size)
    right = CameraIntrinsics(
        np.array([[917.5, 0.0, 636.0], [0.0, 916.4, 484.5], [0.0, 0.0, 1.0]]),
        np.array([-0.105, 0.058, -0.0002, 0.0005, -0.010]), base_size)
    R = _rotation(0.0035, -0.0060, 0.0025)
    # Right camera 60 mm to the right: x_right = R x_left + T with T = -R C_right.
    C_right = np.array([0.0600, 0.0004, -0.0008])
    T = -R @ C_right
    port = FlatPort(0.005, 0.008, 1.52) if with_ports else None
    rig = StereoRig(left, right, R, T, port, port, float(medium_index), name="uwrange-default-1280x960")
    return rig if tuple(image_size) == base_size else rig.scaled(tuple(image_size))


#: Keys of a rig description (:func:`rig_from_spec`); ``right`` may override the lens keys.
RIG_SPEC_KEYS = ("name", "image_size", "focal_px", "principal_point", "distortion", "baseline_m",
                 "rotation_rad", "port_distance_m", "glass_thickness_m", "glass_index",
                 "water_index", "right")
_LENS_KEYS = ("focal_px", "principal_point", "distortion")
_DISTORTION_KEYS = ("k1", "k2", "p1", "p2", "k3")


def _spec_number(data: dict, key: str, default: float, lo: float, hi: float) -> float:
    value = data.get(key, default)
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise InputError(f"expected a number for rig key {key!r}, got {value!r}") from None
    if not (np.isfinite(value) and lo <= value <= hi):
        raise InputError(f"expected rig key {key!r} in [{lo:g}, {hi:g}], got {value!r}")
    return value


def _spec_numbers(data: dict, key: str, default, count: int) -> np.ndarray:
    value = data.get(key, default)
    value = [value] * count if np.isscalar(value) and count > 1 else value
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(count)
    except (TypeError, ValueError):
        raise InputError(f"expected {count} numbers for rig key {key!r}, got {value!r}") from None
    if not np.all(np.isfinite(arr)):
        raise InputError(f"expected finite numbers for rig key {key!r}, got {value!r}")
    return arr


def _spec_lens(data: dict, size: tuple[int, int]) -> CameraIntrinsics:
    fx, fy = _spec_numbers(data, "focal_px", None, 2)
    if not (fx > 0 and fy > 0):
        raise InputError(f"expected a positive focal_px, got {data.get('focal_px')!r}")
    cx, cy = _spec_numbers(data, "principal_point", [(size[0] - 1) / 2, (size[1] - 1) / 2], 2)
    dist = data.get("distortion", {}) or {}
    if not isinstance(dist, dict) or set(dist) - set(_DISTORTION_KEYS):
        raise InputError(f"expected distortion as a mapping of {', '.join(_DISTORTION_KEYS)}, "
                         f"got {dist!r}")
    D = np.array([_spec_number(dist, k, 0.0, -10.0, 10.0) for k in _DISTORTION_KEYS])
    return CameraIntrinsics(np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), D, size)


def rig_from_spec(data: dict) -> StereoRig:
    """A rig from a short description (the ``synth --rig`` file), in air, ports on.

    Parameters
    ----------
    data : dict
        ``focal_px`` (one number or ``[fx, fy]``, required), ``image_size`` ``[w, h]``
        (default 1280x960), ``principal_point`` ``[cx, cy]`` (default the image centre),
        ``distortion`` ``{k1, k2, k3, p1, p2}`` (default 0), ``baseline_m`` (default 0.06;
        the right camera at ``+x``), ``rotation_rad`` ``[rx, ry, rz]`` (Rodrigues vector of
        ``R``, default 0), ``port_distance_m`` (default 0.005), ``glass_thickness_m`` (default
        0.008), ``glass_index`` (default 1.52), ``water_index`` (default 1.34, the index of
        :meth:`StereoRig.in_medium` for water renders), ``name``, and ``right``: the lens keys
        of the right camera where they differ from the left's.

    Returns
    -------
    StereoRig
        ``medium_index`` 1.0; ``rig_water_index(data)`` gives the water.

    Raises
    ------
    InputError
        An unknown key, a missing focal length or a value out of range.
    """
    if not isinstance(data, dict):
        raise InputError(f"expected a rig description (a mapping), got {type(data).__name__}")
    unknown = set(data) - set(RIG_SPEC_KEYS)
    if unknown:
        raise InputError(f"expected rig keys from {', '.join(RIG_SPEC_KEYS)}, got "
                         f"{', '.join(sorted(unknown))}")
    if "focal_px" not in data:
        raise InputError("expected focal_px in the rig description, got none")
    w, h = (int(v) for v in _spec_numbers(data, "image_size", [1280, 960], 2))
    if w < 16 or h < 16:
        raise InputError(f"expected an image_size of at least 16x16 px, got {w}x{h}")
    left = _spec_lens(data, (w, h))
    right_over = data.get("right", {}) or {}
    if not isinstance(right_over, dict) or set(right_over) - set(_LENS_KEYS):
        raise InputError(f"expected right as a mapping of {', '.join(_LENS_KEYS)}, got "
                         f"{right_over!r}")
    right = _spec_lens({**{k: data[k] for k in _LENS_KEYS if k in data}, **right_over}, (w, h))
    baseline = _spec_number(data, "baseline_m", 0.06, MIN_BASELINE_M, 2.0)
    R = _rotation(*_spec_numbers(data, "rotation_rad", [0.0, 0.0, 0.0], 3))
    port = FlatPort(_spec_number(data, "port_distance_m", 0.005, 0.0, 0.2),
                    _spec_number(data, "glass_thickness_m", 0.008, 0.0, 0.1),
                    _spec_number(data, "glass_index", 1.52, 1.3, 2.0))
    rig_water_index(data)
    return StereoRig(left, right, R, -R @ np.array([baseline, 0.0, 0.0]), port, port, 1.0,
                     name=str(data.get("name", "rig")))


def rig_water_index(data: dict) -> float:
    """The ``water_index`` of a rig description (default 1.34, the bundled water)."""
    return _spec_number(data, "water_index", 1.34, 1.0, 1.8)


def read_rig_spec(path) -> tuple[StereoRig, float]:
    """``(rig in air, water index)`` of a rig description file (YAML or JSON).

    Raises
    ------
    InputError
        The file cannot be read or parsed, or :func:`rig_from_spec` refuses it.
    """
    import yaml

    try:
        data = yaml.safe_load(open(path, encoding="utf-8").read())
    except OSError as exc:
        raise InputError(f"expected a readable rig file, got {path}: {exc.strerror}") from None
    except yaml.YAMLError as exc:
        raise InputError(f"expected a YAML rig file, got one that does not parse: {path} "
                         f"({str(exc).splitlines()[0]})") from None
    return rig_from_spec(data), rig_water_index(data)


def subpixel_offsets(samples_per_axis: int) -> np.ndarray:
    """Regular ``s x s`` sub-pixel offsets in (-0.5, 0.5), shape (s*s, 2), for supersampling."""
    if samples_per_axis < 1:
        raise InputError(f"expected at least 1 sample per axis, got {samples_per_axis}")
    g = (np.arange(samples_per_axis) + 0.5) / samples_per_axis - 0.5
    gx, gy = np.meshgrid(g, g)
    return np.stack([gx.ravel(), gy.ravel()], axis=1)
