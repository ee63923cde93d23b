"""The in-memory stereo calibration: :class:`StereoCalibration`, everything ``measure`` needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from uwrange.errors import InputError
from uwrange.optics.refraction import FlatPort

__all__ = ['REFRACTION_MODELS', 'MEDIA', 'StereoCalibration']
#: Refraction models: ``none`` (in air, or pass-through), ``watercal`` (calibrated in water),
#: ``paraxial`` (f x n_w), ``radial`` (exact single-viewpoint law), ``raytrace`` (each camera's
#: own flat port, tilt included, rays traced through it: calib/refractive.py), docs/optics.md §6.1.
REFRACTION_MODELS = ("none", "watercal", "paraxial", "radial", "raytrace")
MEDIA = ("air", "water")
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
    port_left, port_right : FlatPort or None
        Each camera's own port (distance, thickness, glass index, tilted normal), required by
        ``raytrace``; None otherwise.
    parameter_names : tuple of str
        Names of the estimated parameters whose covariance is stored (``raytrace`` from the
        refractive bundle adjustment: ``n_w``, ``d_left``, ``tilt_x_left``, ...; SI units,
        angles in rad).
    parameter_covariance : ndarray, shape (P, P)
        Their covariance, ``s^2 (J^T J)^-1`` (empty when unknown).
    board_depth_m : tuple of float or None
        ``(near, far)``: the smallest and largest depth of the used views' board corners in
        the left camera frame, m (:mod:`uwrange.calib.volume`); None when unknown (files made
        before, or by other tools).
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
    port_left: FlatPort | None = None
    port_right: FlatPort | None = None
    parameter_names: tuple[str, ...] = ()
    parameter_covariance: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    board_depth_m: tuple[float, float] | None = None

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
        if self.refraction_model in ("paraxial", "radial", "raytrace") and not self.water_index:
            raise InputError(f"expected a water index for the {self.refraction_model} model, got none")
        if self.refraction_model == "raytrace" and (self.port_left is None or self.port_right is None):
            raise InputError("expected a port for each camera with the raytrace model, got none; "
                             "run uwrange calibrate --refractive")
        names = tuple(str(v) for v in self.parameter_names)
        cov = np.asarray(self.parameter_covariance, np.float64)
        if cov.shape != (len(names), len(names)):
            raise InputError(f"expected a {len(names)}x{len(names)} parameter covariance, got "
                             f"shape {cov.shape}")
        object.__setattr__(self, "parameter_names", names)
        object.__setattr__(self, "parameter_covariance", cov)
        object.__setattr__(self, "per_view_rms_px",
                           np.asarray(self.per_view_rms_px, np.float64).reshape(-1, 3))
        object.__setattr__(self, "view_names", tuple(str(v) for v in self.view_names))
        if self.board_depth_m is not None:
            near, far = (float(v) for v in self.board_depth_m)
            if not (np.isfinite(near) and np.isfinite(far) and 0 < near <= far):
                raise InputError(f"expected board depths 0 < near <= far in m, got "
                                 f"{self.board_depth_m}")
            object.__setattr__(self, "board_depth_m", (near, far))
        _check_physical(self)

    @property
    def baseline_m(self) -> float:
        """Distance between the two camera centres, ``|T|`` in metres."""
        return float(np.linalg.norm(self.T))

    @property
    def has_ports(self) -> bool:
        """Does the calibration carry flat-port geometry to triangulate through?

        ``raytrace`` (each camera's port, from the refractive calibration) or ``radial`` with a
        port (``uwrange refract --model radial --port-distance ...``); not prerectified.
        ``measure`` then ray-traces its targets and re-fits their disparities by default.
        """
        if self.prerectified:
            return False
        if self.refraction_model == "raytrace":
            return self.port_left is not None and self.port_right is not None
        return self.refraction_model == "radial" and self.port_distance_m is not None

    @property
    def rectified_focal_px(self) -> float:
        """Focal length of the rectified (effective) cameras, ``P1[0, 0]`` in px."""
        return float(self.P1[0, 0])

    def replace(self, **changes) -> "StereoCalibration":
        """A copy with some fields changed (``dataclasses.replace``)."""
        return replace(self, **changes)


#: Largest image side a calibration may describe, px (the largest camera sensors are ~14000 px
#: wide); a larger value is a corrupt file, and remap tables for it would not fit in memory.
MAX_IMAGE_SIDE_PX = 20000
#: Tolerance of ``|R^T R - I|`` (largest element) for a rotation read from a file: the files
#: store 16 significant digits, cv2.Rodrigues gives 1e-15; an edited matrix is off by far more.
ROTATION_TOL = 1e-6
#: Physical range of a water refractive index: 1.0 (vacuum / air) to 1.6 (no natural water,
#: fresh 1.33 - sea 1.34; docs/refraction.md); 13.4 is a typo for 1.34.
WATER_INDEX_RANGE = (1.0, 1.6)


def _check_physical(c: "StereoCalibration") -> None:
    """The values of a calibration are physical: finite, focal lengths positive, rotations
    orthonormal with det +1, a baseline, a bounded image size and water index.

    Raises
    ------
    InputError
        The first value that is not; the message names it and what it should be.
    """
    redo = "re-run uwrange calibrate (the file was edited or is corrupt)"
    for name in (*_MATRICES, "dist_left", "dist_right"):
        arr = getattr(c, name)
        if not np.all(np.isfinite(arr)):
            raise InputError(f"expected finite numbers in {name}, got {arr.ravel().tolist()}; "
                             f"{redo}")
    w, h = c.image_size
    if max(w, h) > MAX_IMAGE_SIDE_PX:
        raise InputError(f"expected an image size of at most {MAX_IMAGE_SIDE_PX} px a side, got "
                         f"{w}x{h}; {redo}")
    for name in ("K_left", "K_right"):
        K = getattr(c, name)
        if not (K[0, 0] > 0 and K[1, 1] > 0):
            raise InputError(f"expected positive focal lengths fx, fy in {name}, got "
                             f"{K[0, 0]:g}, {K[1, 1]:g}; {redo}")
    if not c.P1[0, 0] > 0:
        raise InputError(f"expected a positive rectified focal length P1[0, 0], got "
                         f"{c.P1[0, 0]:g}; {redo}")
    for name in ("R", "R1", "R2"):
        M = getattr(c, name)
        off = float(np.max(np.abs(M.T @ M - np.eye(3))))
        det = float(np.linalg.det(M))
        if off > ROTATION_TOL or det < 0:
            raise InputError(f"expected {name} to be a rotation (R^T R = I within "
                             f"{ROTATION_TOL:g}, det = +1), got max |R^T R - I| = {off:.3g} and "
                             f"det = {det:.3g}; {redo}")
    if not float(np.linalg.norm(c.T)) > 0:
        raise InputError(f"expected a non-zero baseline (T), got {c.T.tolist()}; {redo}")
    lo, hi = WATER_INDEX_RANGE
    if c.water_index is not None and not (lo <= c.water_index <= hi):
        raise InputError(f"expected a water index between {lo} and {hi} (fresh water 1.333, sea "
                         f"water about 1.34), got {c.water_index:g}; check the value (a missing "
                         "decimal point?)")
