"""Stereo rectification, composed with lens undistortion and the flat-port refraction model.

For each refraction model of a :class:`~uwrange.calib.model.StereoCalibration` this module
computes, once per calibration, the remap tables that turn a raw image pair into a rectified
pinhole pair in the working medium (``cv2.remap`` with ``INTER_LINEAR``):

* ``none`` / ``watercal``: plain ``cv2.initUndistortRectifyMap`` with the stored K, dist;
* ``paraxial``: the same with ``fx, fy`` multiplied by ``n_w`` (docs/optics.md §6.1);
* ``radial``: the exact single-viewpoint law (docs/optics.md §1.5, "Remap table"): for each
  rectified pixel ``p``, ``x = R_rect^T K_rect^-1 p`` (renormalised to z = 1) is a virtual
  normalised coordinate, ``x_a = n_w x / sqrt(1 - (n_w^2 - 1)|x|^2)`` the in-air one, and
  ``K_air distort_air(x_a)`` the raw pixel. An optional virtual-centre shift ``Delta`` moves
  both virtual centres back along their axes; depth is then ``Z = f_v B / d - Delta``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.remap import remap
from uwrange.errors import CalibrationError, InputError
from uwrange.optics.camera import normalised_to_pixels, pixels_to_normalised
from uwrange.optics.refraction import (
    air_from_water_dirs,
    radial_air_from_virtual,
    radial_virtual_from_air,
    trace_to_water,
)

__all__ = [
    "RectifiedGeometry",
    "Rectification",
    "paraxial_camera_matrix",
    "fit_virtual_distortion",
    "stereo_rectify",
    "build_rectification",
    "rectify_points",
    "unrectify_points",
    "epipolar_error_px",
    "valid_area_fraction",
    "check_valid_area",
    "map_mask_to_rectified",
]


def paraxial_camera_matrix(K: np.ndarray, water_index: float) -> np.ndarray:
    """``K`` with ``fx`` and ``fy`` (and skew) multiplied by ``n_w``; principal point unchanged.

    Notes
    -----
    Through a flat port parallel to the sensor the paraxial focal length in water is exactly
    ``n_w f_air`` whatever the port distance and thickness (docs/optics.md §1.5).
    """
    K_w = np.array(K, np.float64, copy=True)
    K_w[0, 0] *= water_index
    K_w[0, 1] *= water_index
    K_w[1, 1] *= water_index
    return K_w


def _pixel_grid(image_size: tuple[int, int], step: int = 1) -> np.ndarray:
    w, h = image_size
    us, vs = np.meshgrid(np.arange(0, w, step, dtype=np.float64),
                         np.arange(0, h, step, dtype=np.float64))
    return np.stack([us.ravel(), vs.ravel()], axis=1)


def fit_virtual_distortion(K_air: np.ndarray, dist_air: np.ndarray,
                           image_size: tuple[int, int], water_index: float
                           ) -> tuple[np.ndarray, np.ndarray, float]:
    """Plain OpenCV model (K_v, D_v) of the in-water virtual camera of the radial law.

    Parameters
    ----------
    K_air, dist_air : ndarray
        In-air lens model, (3, 3) and (k,).
    image_size : tuple of int
        ``(width, height)``.
    water_index : float
        n_w.

    Returns
    -------
    K_v : ndarray, shape (3, 3)
        :func:`paraxial_camera_matrix` of ``K_air``.
    D_v : ndarray, shape (5,)
        k1, k2, p1, p2, k3 fitted by linear least squares over a grid of raw pixels.
    max_residual_px : float
        Largest reprojection difference of the fit against the exact law, px.

    Notes
    -----
    The distortion model is linear in its coefficients, ``x_d = x_u (1 + k1 r^2 + k2 r^4 +
    k3 r^6) + 2 p1 x y + p2 (r^2 + 2 x^2)`` (and the same for y), with ``x_u`` the virtual
    normalised coordinate of a raw pixel and ``x_d = K_v^-1 p`` its raw position in virtual
    units. For an ideal lens the fit reproduces the Taylor terms k1 = (n^2-1)/2, ...
    (docs/optics.md §1.5, §2b: residual about 0.01 px on 800x600). Used to choose the
    rectified field of view, and to export a plain OpenCV model; the remap tables use the
    exact law.
    """
    K_v = paraxial_camera_matrix(K_air, water_index)
    w, h = image_size
    step = max(1, min(w, h) // 40)
    uv = _pixel_grid(image_size, step)
    xv = radial_virtual_from_air(pixels_to_normalised(uv, K_air, dist_air), water_index)
    xd = pixels_to_normalised(uv, K_v, np.zeros(5))
    x, y = xv[:, 0], xv[:, 1]
    r2 = x * x + y * y
    ax = np.stack([x * r2, x * r2 ** 2, 2 * x * y, r2 + 2 * x * x, x * r2 ** 3], axis=1)
    ay = np.stack([y * r2, y * r2 ** 2, r2 + 2 * y * y, 2 * x * y, y * r2 ** 3], axis=1)
    A = np.concatenate([ax, ay])
    b = np.concatenate([xd[:, 0] - x, xd[:, 1] - y])
    coef, *_ = np.linalg.lstsq(A, b, rcond=None)
    D_v = np.asarray(coef, np.float64)     # columns above are ordered k1, k2, p1, p2, k3
    resid = normalised_to_pixels(xv, K_v, D_v) - uv
    return K_v, D_v, float(np.max(np.linalg.norm(resid, axis=1)))


def _effective_models(K_left, dist_left, K_right, dist_right, image_size, refraction_model,
                      water_index):
    if refraction_model in ("none", "watercal"):
        return (K_left, dist_left), (K_right, dist_right)
    if not water_index:
        raise InputError(f"expected a water index for the {refraction_model} model, got none")
    if refraction_model == "paraxial":
        return ((paraxial_camera_matrix(K_left, water_index), dist_left),
                (paraxial_camera_matrix(K_right, water_index), dist_right))
    if refraction_model in ("radial", "raytrace"):
        # raytrace: the aligned-port virtual camera only chooses the rectified field of view;
        # its remap tables follow each port's tilted normal (unrectify_points).
        left = fit_virtual_distortion(K_left, dist_left, image_size, water_index)[:2]
        right = fit_virtual_distortion(K_right, dist_right, image_size, water_index)[:2]
        return left, right
    raise InputError(f"expected a refraction model none/watercal/paraxial/radial, got "
                     f"{refraction_model!r}")


def stereo_rectify(K_left: np.ndarray, dist_left: np.ndarray, K_right: np.ndarray,
                   dist_right: np.ndarray, R: np.ndarray, T: np.ndarray,
                   image_size: tuple[int, int], *, refraction_model: str = "none",
                   water_index: float | None = None, centre_shift_m: float = 0.0,
                   alpha: float = 0.0) -> tuple[np.ndarray, ...]:
    """Rectification ``(R1, R2, P1, P2, Q)`` of the effective cameras of a refraction model.

    Parameters
    ----------
    K_left, dist_left, K_right, dist_right : ndarray
        Lens models as calibrated (in air for ``paraxial`` / ``radial``).
    R, T : ndarray
        ``x_right = R x_left + T`` (metres).
    image_size : tuple of int
        ``(width, height)``.
    refraction_model : str, optional
        ``none``, ``watercal``, ``paraxial`` or ``radial``.
    water_index : float, optional
        n_w (``paraxial`` and ``radial``).
    centre_shift_m : float, optional
        Virtual-centre shift Delta of both cameras (``radial`` only).
    alpha : float, optional
        ``cv2.stereoRectify`` free scaling: 0 keeps only valid pixels, 1 keeps all.

    Returns
    -------
    tuple of ndarray
        ``R1, R2`` (3, 3), ``P1, P2`` (3, 4), ``Q`` (4, 4); ``CALIB_ZERO_DISPARITY``.

    Notes
    -----
    Moving each camera centre back by Delta along its own optical axis changes the
    translation to ``T_v = T + Delta (e_z - R e_z)``, from ``x_v = x + Delta e_z`` in each
    camera frame (zero for a parallel rig).
    """
    (K1, D1), (K2, D2) = _effective_models(K_left, dist_left, K_right, dist_right, image_size,
                                           refraction_model, water_index)
    R = np.asarray(R, np.float64)
    T_v = np.asarray(T, np.float64).reshape(3)
    if centre_shift_m:
        ez = np.array([0.0, 0.0, 1.0])
        T_v = T_v + centre_shift_m * (ez - R @ ez)
    R1, R2, P1, P2, Q, _, _ = cv2.stereoRectify(
        np.asarray(K1, np.float64), np.asarray(D1, np.float64), np.asarray(K2, np.float64),
        np.asarray(D2, np.float64), tuple(image_size), R, T_v.reshape(3, 1),
        flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    return R1, R2, P1, P2, Q


@dataclass(frozen=True)
class RectifiedGeometry:
    """Geometry of a rectified stereo pair: the one type that ranging and rectification share.

    Built once per calibration by :func:`build_rectification` (``Rectification.geometry``) or
    by hand; :meth:`to_q` is the one builder of OpenCV's ``Q`` matrix.

    Attributes
    ----------
    focal_px : float
        Rectified focal length f, px (both axes).
    cx, cy : float
        Principal point of the rectified left camera, px.
    baseline_m : float
        Baseline B, m: a length, always positive (the sign of OpenCV's ``P2[0, 3]`` is
        normalised where the geometry is built, see :class:`Rectification`).
    doffs_px : float
        Principal point x of the right camera minus that of the left, px (Middlebury
        ``doffs``; 0 for pairs rectified with a common principal point).
    centre_shift_m : float
        Refraction virtual-centre shift Delta, m: the virtual camera centre lies Delta behind
        the physical one, and depths are reported from the physical camera.
    rectified_to_camera : tuple of float, optional
        Row-major 3x3 rotation taking rectified-frame points to the physical left camera
        frame, ``R1.T`` for ``R1`` of ``cv2.stereoRectify`` (``x_cam = R1^T x_rect``). None
        (pre-rectified pairs, e.g. Middlebury) keeps the rectified frame.

    Raises
    ------
    InputError
        ``focal_px`` or ``baseline_m`` not finite and positive, a value not finite, or
        ``rectified_to_camera`` not a rotation.
    """

    focal_px: float
    cx: float
    cy: float
    baseline_m: float
    doffs_px: float = 0.0
    centre_shift_m: float = 0.0
    rectified_to_camera: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        if self.rectified_to_camera is not None:
            rot = np.asarray(self.rectified_to_camera, dtype=np.float64)
            if (rot.size != 9 or not np.all(np.isfinite(rot))
                    or not np.allclose(rot.reshape(3, 3) @ rot.reshape(3, 3).T, np.eye(3), atol=1e-6)):
                raise InputError(f"expected a 3x3 rotation for rectified_to_camera, got {rot.tolist()}")
            object.__setattr__(self, "rectified_to_camera", tuple(float(v) for v in rot.ravel()))
        for name in ("focal_px", "cx", "cy", "baseline_m", "doffs_px", "centre_shift_m"):
            value = getattr(self, name)
            if not isinstance(value, (int, float, np.number)) or not math.isfinite(value):
                raise InputError(f"expected a finite number for {name}, got {value!r}")
            object.__setattr__(self, name, float(value))
        if self.focal_px <= 0 or self.baseline_m <= 0:
            raise InputError(
                f"expected focal_px > 0 and baseline_m > 0, got {self.focal_px} and "
                f"{self.baseline_m}"
            )

    @classmethod
    def from_q(cls, q: np.ndarray, *, centre_shift_m: float = 0.0) -> RectifiedGeometry:
        """Build from the 4x4 reprojection matrix ``Q`` of ``cv2.stereoRectify``.

        ``Q = [[1, 0, 0, -cx], [0, 1, 0, -cy], [0, 0, 0, f], [0, 0, -1/Tx, (cx - cx')/Tx]]``
        with ``Tx = -B``, so ``B = 1 / Q[3, 2]`` and ``doffs = cx' - cx = Q[3, 3] / Q[3, 2]``.

        Raises
        ------
        InputError
            ``q`` is not a finite 4x4 matrix of that form.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (4, 4) or not np.all(np.isfinite(q)) or q[3, 2] == 0:
            raise InputError(
                f"expected a finite 4x4 Q matrix from cv2.stereoRectify with Q[3, 2] != 0, "
                f"got shape {q.shape}"
            )
        return cls(
            focal_px=q[2, 3],
            cx=-q[0, 3],
            cy=-q[1, 3],
            baseline_m=1.0 / q[3, 2],
            doffs_px=q[3, 3] / q[3, 2],
            centre_shift_m=centre_shift_m,
        )

    def to_q(self) -> np.ndarray:
        """The 4x4 ``Q`` matrix (OpenCV convention) for ``cv2.reprojectImageTo3D``.

        It reproduces this geometry only for ``centre_shift_m == 0``.
        """
        b = self.baseline_m
        return np.array(
            [
                [1.0, 0.0, 0.0, -self.cx],
                [0.0, 1.0, 0.0, -self.cy],
                [0.0, 0.0, 0.0, self.focal_px],
                [0.0, 0.0, 1.0 / b, self.doffs_px / b],
            ]
        )


@dataclass(frozen=True)
class Rectification:
    """Remap tables and rectified geometry of one calibration.

    Attributes
    ----------
    map_left, map_right : tuple of ndarray or None
        ``(map_x, map_y)`` float32 (H, W) for ``cv2.remap``; None for prerectified input.
    image_size : tuple of int
        ``(width, height)`` of raw and rectified images.
    geometry : RectifiedGeometry
        Focal length f (in the working medium), principal point, baseline ``B = |P2[0, 3] /
        P2[0, 0]|``, ``doffs`` and Delta of the rectified pair, and the rotation ``R1^T`` back
        to the physical left camera. Depth from the physical camera is
        ``Z = f B / (d + doffs) - Delta``. ``focal_px``, ``baseline_m``,
        ``principal_point_px``, ``doffs_px``, ``centre_shift_m`` and ``Q`` read it.
    refraction_model : str
        The model the tables implement.
    right_is_left : bool
        True when the calibration's right camera lies to the left of its left camera
        (``P2[0, 3] > 0``: the images were swapped when calibrating). ``geometry.baseline_m``
        is the length all the same; disparities of such a pair are negative.
    """

    map_left: tuple[np.ndarray, np.ndarray] | None
    map_right: tuple[np.ndarray, np.ndarray] | None
    image_size: tuple[int, int]
    geometry: RectifiedGeometry
    refraction_model: str
    right_is_left: bool = False

    @property
    def focal_px(self) -> float:
        """Rectified focal length f, px (``geometry.focal_px``)."""
        return self.geometry.focal_px

    @property
    def baseline_m(self) -> float:
        """Rectified baseline B, m, positive (``geometry.baseline_m``)."""
        return self.geometry.baseline_m

    @property
    def principal_point_px(self) -> tuple[float, float]:
        """``(cx, cy)`` of the rectified left camera, px."""
        return (self.geometry.cx, self.geometry.cy)

    @property
    def doffs_px(self) -> float:
        """Disparity offset (Middlebury): ``Z = f B / (d + doffs)``."""
        return self.geometry.doffs_px

    @property
    def centre_shift_m(self) -> float:
        """Delta: depth from the physical camera is ``Z = f B / d - Delta``."""
        return self.geometry.centre_shift_m

    @property
    def Q(self) -> np.ndarray:
        """Disparity-to-depth matrix for ``cv2.reprojectImageTo3D``: ``geometry.to_q()``."""
        return self.geometry.to_q()

    def rectify_pair(self, left: np.ndarray, right: np.ndarray, *,
                     interpolation: int = cv2.INTER_LINEAR) -> tuple[np.ndarray, np.ndarray]:
        """Rectify a raw pair (H, W) or (H, W, C); returns the inputs for prerectified data.

        Raises
        ------
        InputError
            If an image is not of the calibrated size.
        """
        w, h = self.image_size
        for name, img in (("left", left), ("right", right)):
            if img.shape[:2] != (h, w):
                raise InputError(f"expected a {name} image of {w}x{h} px (the calibrated size), "
                                 f"got {img.shape[1]}x{img.shape[0]}")
        if self.map_left is None:
            return left, right
        return (remap(left, *self.map_left, interpolation),
                remap(right, *self.map_right, interpolation))


def _grid_maps(calib: StereoCalibration, side: str) -> tuple[np.ndarray, np.ndarray]:
    # Each rectified pixel's raw pixel by the model's exact law (unrectify_points); pixels
    # whose ray has no raw pixel (beyond the critical angle, behind) sample outside (-1e6).
    w, h = calib.image_size
    raw = unrectify_points(_pixel_grid(calib.image_size), calib, side)
    raw[~np.all(np.isfinite(raw), axis=1)] = -1.0e6
    maps = raw.astype(np.float32).reshape(h, w, 2)
    return maps[..., 0].copy(), maps[..., 1].copy()


def build_rectification(calib: StereoCalibration) -> Rectification:
    """Compute the remap tables of a calibration (once; reuse the result for every pair).

    Parameters
    ----------
    calib : StereoCalibration
        With R1, R2, P1, P2, Q from :func:`stereo_rectify` (or prerectified).

    Returns
    -------
    Rectification

    Raises
    ------
    InputError
        If the rectified focal length or baseline is not positive and finite, or ``R1`` is
        not a rotation.
    """
    size = calib.image_size
    P1, P2 = calib.P1, calib.P2
    model = calib.refraction_model
    if calib.prerectified:
        maps_l = maps_r = None
    elif model in ("radial", "raytrace"):
        maps_l, maps_r = _grid_maps(calib, "left"), _grid_maps(calib, "right")
    else:
        (K1, D1), (K2, D2) = _effective_models(calib.K_left, calib.dist_left, calib.K_right,
                                               calib.dist_right, size, model, calib.water_index)
        maps_l = cv2.initUndistortRectifyMap(K1, D1, calib.R1, P1, size, cv2.CV_32FC1)
        maps_r = cv2.initUndistortRectifyMap(K2, D2, calib.R2, P2, size, cv2.CV_32FC1)
    # P2[0, 3] = f Tx with Tx = -B for a right camera on the right (OpenCV); the sign is
    # normalised here, once, so that no caller takes abs() of the baseline.
    tx_m = float(P2[0, 3] / P2[0, 0])
    geometry = RectifiedGeometry(
        focal_px=float(P1[0, 0]), cx=float(P1[0, 2]), cy=float(P1[1, 2]), baseline_m=abs(tx_m),
        doffs_px=float(calib.doffs_px), centre_shift_m=float(calib.centre_shift_m),
        rectified_to_camera=tuple(np.asarray(calib.R1, np.float64).T.ravel()))
    return Rectification(map_left=maps_l, map_right=maps_r, image_size=size, geometry=geometry,
                         refraction_model=model, right_is_left=tx_m > 0)


def _camera(calib: StereoCalibration, side: str) -> tuple[np.ndarray, ...]:
    """``(K, dist, R_rect, P_rect)`` of one side of a calibration."""
    if side not in ("left", "right"):
        raise InputError(f"expected side 'left' or 'right', got {side!r}")
    if side == "left":
        return calib.K_left, calib.dist_left, calib.R1, calib.P1
    return calib.K_right, calib.dist_right, calib.R2, calib.P2


def rectify_points(uv_px: np.ndarray, calib: StereoCalibration, side: str) -> np.ndarray:
    """Map raw pixel coordinates (N, 2) of one camera into its rectified image.

    Parameters
    ----------
    uv_px : ndarray, shape (N, 2)
        Raw (distorted, refracted) pixel coordinates.
    calib : StereoCalibration
        The calibration and its refraction model.
    side : str
        ``"left"`` or ``"right"``.

    Returns
    -------
    ndarray, shape (N, 2)
        Rectified pixel coordinates; the exact forward law of each model.
    """
    K, D, R_rect, P_rect = _camera(calib, side)
    uv = np.asarray(uv_px, np.float64).reshape(-1, 2)
    if calib.prerectified:
        return uv.copy()
    model = calib.refraction_model
    if model == "paraxial":
        x = pixels_to_normalised(uv, paraxial_camera_matrix(K, calib.water_index), D)
    elif model == "radial":
        x = radial_virtual_from_air(pixels_to_normalised(uv, K, D), calib.water_index)
    elif model == "raytrace":
        port = calib.port_left if side == "left" else calib.port_right
        xa = pixels_to_normalised(uv, K, D)
        a = np.concatenate([xa, np.ones((xa.shape[0], 1))], axis=1)
        w = trace_to_water(a / np.linalg.norm(a, axis=1, keepdims=True), port, calib.water_index)[1]
        x = w[:, :2] / w[:, 2:3]
    else:
        x = pixels_to_normalised(uv, K, D)
    rays = np.concatenate([x, np.ones((x.shape[0], 1))], axis=1) @ R_rect.T
    p = rays @ P_rect[:, :3].T
    return p[:, :2] / p[:, 2:3]


def unrectify_points(uv_rect_px: np.ndarray, calib: StereoCalibration, side: str) -> np.ndarray:
    """Map rectified pixel coordinates (N, 2) of one camera back to its raw image.

    The inverse of :func:`rectify_points`: the rectified pixel's ray ``R_rect^T K'^{-1} p``
    (virtual for ``paraxial`` and ``radial``, in water for ``raytrace``) through the model's
    exact law into the lens (``radial``: :func:`radial_air_from_virtual`; ``raytrace``:
    :func:`air_from_water_dirs` about the camera's own port normal, docs/optics.md §1.2), then
    ``cv2.projectPoints`` with the lens's K and distortion.

    Parameters
    ----------
    uv_rect_px : ndarray, shape (N, 2)
    calib : StereoCalibration
    side : str
        ``"left"`` or ``"right"``.

    Returns
    -------
    ndarray, shape (N, 2)
        Raw pixel coordinates; NaN where the ray has none (behind the camera, beyond the
        critical angle).
    """
    K, D, R_rect, P_rect = _camera(calib, side)
    p = np.asarray(uv_rect_px, np.float64).reshape(-1, 2)
    if calib.prerectified:
        return p.copy()
    rays = np.concatenate([p, np.ones((p.shape[0], 1))], axis=1) @ np.linalg.inv(P_rect[:, :3]).T
    rays = rays @ np.asarray(R_rect)          # R_rect^T applied to row vectors
    model = calib.refraction_model
    with np.errstate(divide="ignore", invalid="ignore"):
        if model == "raytrace":
            port = calib.port_left if side == "left" else calib.port_right
            a = air_from_water_dirs(rays / np.linalg.norm(rays, axis=1, keepdims=True),
                                    port.normal_vec, calib.water_index)
            x = a[:, :2] / a[:, 2:3]
            x[~(a[:, 2] > 0)] = np.nan
        else:
            x = rays[:, :2] / rays[:, 2:3]
            x[~(rays[:, 2] > 0)] = np.nan
            if model == "radial":
                x = radial_air_from_virtual(x, calib.water_index)
            elif model == "paraxial":
                K = paraxial_camera_matrix(K, calib.water_index)
    out = np.full_like(x, np.nan)
    ok = np.all(np.isfinite(x), axis=1)
    out[ok] = normalised_to_pixels(x[ok], K, D)
    return out


def epipolar_error_px(left_corners: list[np.ndarray], right_corners: list[np.ndarray],
                      calib: StereoCalibration) -> tuple[float, float]:
    """Vertical disparity of matching corners after rectification.

    Parameters
    ----------
    left_corners, right_corners : list of ndarray, shape (N, 2)
        Raw corners of the same views, in the same order.
    calib : StereoCalibration

    Returns
    -------
    rms_px, max_px : float
        RMS and largest ``|v_left - v_right|`` (ROS: < 0.25 px acceptable, < 0.1 excellent).
    """
    dv = [rectify_points(l, calib, "left")[:, 1] - rectify_points(r, calib, "right")[:, 1]
          for l, r in zip(left_corners, right_corners)]
    if not dv:
        return float("nan"), float("nan")
    allv = np.concatenate(dv)
    return float(np.sqrt(np.mean(allv ** 2))), float(np.max(np.abs(allv)))


def valid_area_fraction(rect: Rectification) -> tuple[float, float]:
    """Fraction of rectified pixels that sample inside the raw image, (left, right)."""
    if rect.map_left is None:
        return 1.0, 1.0
    w, h = rect.image_size
    out = []
    for mx, my in (rect.map_left, rect.map_right):
        inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
        out.append(float(inside.mean()))
    return out[0], out[1]


def check_valid_area(rect: Rectification, *, min_fraction: float = 0.5) -> tuple[float, float]:
    """Raise when rectification keeps less than ``min_fraction`` of either image.

    Returns
    -------
    tuple of float
        The valid fractions (left, right) when they pass.

    Raises
    ------
    CalibrationError
        When a rectified image is mostly black: usually a wrong calibration (bad views,
        wrong pairing, swapped left/right) rather than a lens property.
    """
    fl, fr = valid_area_fraction(rect)
    if min(fl, fr) < min_fraction:
        raise CalibrationError(
            f"expected rectification to keep at least {min_fraction:.0%} of each image, got "
            f"{fl:.0%} (left) / {fr:.0%} (right); check that left and right are not swapped and "
            "re-run uwrange calibrate with more views covering the image")
    return fl, fr


def map_mask_to_rectified(mask: np.ndarray, rect: Rectification) -> np.ndarray:
    """Map a mask (H, W) drawn on the raw left image into the rectified left frame.

    Nearest-neighbour sampling keeps label values; pixels outside the raw image become 0.
    """
    m = np.asarray(mask)
    w, h = rect.image_size
    if m.shape[:2] != (h, w):
        raise InputError(f"expected a mask of {w}x{h} px, got {m.shape[1]}x{m.shape[0]}")
    if rect.map_left is None:
        return m.copy()
    src = m.astype(np.uint8) if m.dtype == bool else m
    out = cv2.remap(src, *rect.map_left, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=0)
    return out.astype(bool) if m.dtype == bool else out
