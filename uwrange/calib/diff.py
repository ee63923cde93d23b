"""How far apart are two calibrations of one rig (before and after a campaign)?

The anchor is mrcal's projection difference (Kogan, ``mrcal-show-projection-diff``): for a grid
of pixels, unproject with calibration A to a point at a working distance, project that point
with calibration B, and map the pixel distance over the image. For a stereo rig the left
camera is the reference frame of both calibrations, so no transform between them needs to be
fitted (``fit="none"``, the default): the left map is the lens change alone, the right map
the right lens and the extrinsics together. ``fit="rotation"`` first takes out the best
common rotation of the rig (the rotation that best maps A's left rays onto B's, Kabsch), as
mrcal does, so that a change of the left principal point that a rotation would absorb does not
show. And the quantity ranging cares about: the depth that B gives the pixel pair that A
says a point at distance Z makes, relative to Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import rectify_points, unrectify_points
from uwrange.errors import InputError
from uwrange.optics.camera import closest_points_of_rays

__all__ = ["DIFF_FITS", "CalibrationDiff", "calibration_diff", "raw_pair_depth_m"]

#: ``fit`` values: no transform, or the best common rotation of the rig.
DIFF_FITS = ("none", "rotation")
_EZ = np.array([0.0, 0.0, 1.0])


def _rect(calib: StereoCalibration, side: str) -> tuple[np.ndarray, np.ndarray]:
    """The side's rectified projection ``P = K' [I | t]`` split: ``K'`` and ``t`` (the
    camera's place in the rectified left frame is ``-t``)."""
    P = calib.P1 if side == "left" else calib.P2
    Kp = np.asarray(P[:, :3], np.float64)
    return Kp, np.linalg.solve(Kp, np.asarray(P[:, 3], np.float64))


def _rays(calib: StereoCalibration, side: str, uv_px: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray]:
    """Origins and unit directions (N, 3), physical left camera frame, of raw pixels' rays in
    the working medium (the rectification's exact law, the virtual-centre shift included)."""
    p = rectify_points(uv_px, calib, side)
    Kp, t = _rect(calib, side)
    d = np.concatenate([p, np.ones((len(p), 1))], axis=1) @ np.linalg.inv(Kp).T
    d = d @ calib.R1                        # R1^T applied to row vectors
    o = np.broadcast_to(calib.R1.T @ -t - calib.centre_shift_m * _EZ, d.shape)
    return np.array(o), d / np.linalg.norm(d, axis=1, keepdims=True)


def _project(calib: StereoCalibration, side: str, X: np.ndarray) -> np.ndarray:
    """Raw pixels (N, 2) of points (N, 3) of the physical left frame (NaN where none)."""
    x = (X + calib.centre_shift_m * _EZ) @ calib.R1.T
    P = calib.P1 if side == "left" else calib.P2
    h = np.concatenate([x, np.ones((len(x), 1))], axis=1) @ np.asarray(P, np.float64).T
    with np.errstate(divide="ignore", invalid="ignore"):
        p = h[:, :2] / h[:, 2:3]
    p[~(h[:, 2] > 0)] = np.nan
    return unrectify_points(p, calib, side)


def _at_depth(o: np.ndarray, d: np.ndarray, z_m: float) -> np.ndarray:
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (z_m - o[:, 2]) / d[:, 2]
    return o + s[:, None] * d


def raw_pair_depth_m(calib: StereoCalibration, left_px: np.ndarray, right_px: np.ndarray
                     ) -> np.ndarray:
    """Depth (left camera z, m) of raw pixel pairs (N, 2): the closest point of their rays."""
    o1, d1 = _rays(calib, "left", left_px)
    o2, d2 = _rays(calib, "right", right_px)
    return closest_points_of_rays(o1, d1, o2, d2)[0][:, 2]


def _kabsch(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The rotation R minimising ``sum |b_i - R a_i|^2`` (unit vectors, rows)."""
    U, _, Vt = np.linalg.svd(a.T @ b)
    S = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)))])
    return Vt.T @ S @ U.T


@dataclass(frozen=True)
class CalibrationDiff:
    """The difference of two calibrations over the image.

    Attributes
    ----------
    distances_m : tuple of float
        Working distances Z (left camera z).
    grid_px : ndarray, shape (gh, gw, 2)
        The raw pixels compared.
    projection_px : dict
        ``{"left", "right"}`` -> ndarray (len(distances), gh, gw): ``|project_B(X) - p|`` for
        ``X`` the point at distance Z that A unprojects pixel ``p`` to; NaN where one has none.
    depth_rel : ndarray, shape (len(distances), gh, gw)
        ``Z_B / Z - 1`` for the left pixels' points at each distance.
    fit : str
        ``none`` or ``rotation``.
    rotation_deg : float
        Angle of the common rotation taken out (0 without).
    """

    distances_m: tuple
    grid_px: np.ndarray
    projection_px: dict
    depth_rel: np.ndarray
    fit: str
    rotation_deg: float

    def summary(self) -> dict:
        """Per distance: median and largest projection difference of each camera (px), median
        and largest |depth difference| (%), and the signed median depth difference (%)."""
        rows = []
        for k, z in enumerate(self.distances_m):
            row = {"distance_m": float(z)}
            for side in ("left", "right"):
                v = self.projection_px[side][k]
                v = v[np.isfinite(v)]
                row[f"{side}_median_px"] = float(np.median(v)) if v.size else float("nan")
                row[f"{side}_max_px"] = float(np.max(v)) if v.size else float("nan")
            dz = self.depth_rel[k][np.isfinite(self.depth_rel[k])] * 100.0
            row["depth_median_percent"] = float(np.median(dz)) if dz.size else float("nan")
            row["depth_max_abs_percent"] = float(np.max(np.abs(dz))) if dz.size else float("nan")
            rows.append(row)
        return {"fit": self.fit, "rotation_deg": self.rotation_deg, "distances": rows}


def calibration_diff(a: StereoCalibration, b: StereoCalibration, *,
                     distances_m=(0.5, 1.0, 2.0, 3.0), fit: str = "none",
                     grid: tuple[int, int] = (40, 30)) -> CalibrationDiff:
    """Projection and depth difference of calibration B against A (module docstring).

    Parameters
    ----------
    a, b : StereoCalibration
        Of one image size (before and after, or two tools' calibrations of one rig).
    distances_m : sequence of float
        Working distances, m, positive.
    fit : {"none", "rotation"}
    grid : tuple of int
        Grid points across and down the image.

    Returns
    -------
    CalibrationDiff

    Raises
    ------
    InputError
        Different image sizes, a distance that is not positive, an unknown fit.

    Notes
    -----
    With A's ray ``o + s d`` of pixel ``p`` and ``X = o + d (Z - o_z) / d_z``, the
    projection difference is ``|pi_B(R_c X) - p|`` (``R_c = I`` without a fit); the depth
    difference is ``z(B's rays of p_l, pi_A^{right}(X)) / Z - 1`` for left pixels ``p_l``,
    the rays' closest point (:func:`~uwrange.optics.camera.closest_points_of_rays`).
    """
    if fit not in DIFF_FITS:
        raise InputError(f"expected fit in {DIFF_FITS}, got {fit!r}")
    if tuple(a.image_size) != tuple(b.image_size):
        raise InputError(f"expected two calibrations of one image size, got "
                         f"{a.image_size[0]}x{a.image_size[1]} and "
                         f"{b.image_size[0]}x{b.image_size[1]} px")
    dist = tuple(float(z) for z in distances_m)
    if not dist or not all(math.isfinite(z) and z > 0 for z in dist):
        raise InputError(f"expected positive working distances in m, got {list(distances_m)}")
    w, h = a.image_size
    gw, gh = grid
    us, vs = np.meshgrid(np.linspace(0, w - 1, gw), np.linspace(0, h - 1, gh))
    uv = np.stack([us.ravel(), vs.ravel()], axis=1)
    Rc = np.eye(3)
    if fit == "rotation":
        _, da = _rays(a, "left", uv)
        _, db = _rays(b, "left", uv)
        ok = np.all(np.isfinite(da), axis=1) & np.all(np.isfinite(db), axis=1)
        Rc = _kabsch(da[ok], db[ok])
    angle = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(Rc) - 1) / 2))))
    proj = {"left": [], "right": []}
    depth = []
    rays = {side: _rays(a, side, uv) for side in ("left", "right")}
    for z in dist:
        for side in ("left", "right"):
            X = _at_depth(*rays[side], z)
            proj[side].append(np.linalg.norm(_project(b, side, X @ Rc.T) - uv,
                                             axis=1).reshape(gh, gw))
        X = _at_depth(*rays["left"], z)
        right_px = _project(a, "right", X)
        zb = np.full(len(uv), np.nan)
        ok = np.all(np.isfinite(right_px), axis=1)
        zb[ok] = raw_pair_depth_m(b, uv[ok], right_px[ok])
        depth.append((zb / z - 1.0).reshape(gh, gw))
    return CalibrationDiff(dist, uv.reshape(gh, gw, 2), {k: np.array(v) for k, v in proj.items()},
                           np.array(depth), fit, angle)
