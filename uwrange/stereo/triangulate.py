"""Exact ray triangulation through each camera's flat port (the ``raytrace`` model).

Disparity still comes from the rectified images (the remap tables of
:mod:`uwrange.calib.rectification`, approximately epipolar); each matched pair of rectified
pixels is then mapped back to its in-air ray in both cameras, traced through its own port
into the water (origin on the outer glass surface, direction by vector Snell) and the two
rays are intersected (closest point, midpoint). Nothing is single-viewpoint here: the
virtual-centre shift and the caustic (docs/optics.md §1.4, §6.2) do not enter, and any port
distance, thickness and tilt is exact. Vectorised over the pixels given (a target's pixels).

A rectified pixel ``p`` of camera c corresponds to the water direction
``w = normalise(R_c^T K_rect^-1 p)`` (the remap tables are built from it) and so to the air
direction ``a = refract(w, n_c, n_w, 1)`` (:func:`~uwrange.optics.refraction.air_from_water_dirs`);
mapping to the raw pixel ``K distort(a)`` and back would return the same ``a``, so the raw
pixel is skipped.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.errors import InputError
from uwrange.optics.camera import closest_points_of_rays
from uwrange.optics.refraction import FlatPort

__all__ = ["RaytraceTriangulator", "closest_points_of_rays"]


def _closest_points_components(o1, d1, o2, d2):
    """:func:`closest_points_of_rays` on ``(x, y, z)`` component tuples: midpoints, gaps."""
    w = [a - b for a, b in zip(o1, o2)]
    b = d1[0] * d2[0] + d1[1] * d2[1] + d1[2] * d2[2]
    p = d1[0] * w[0] + d1[1] * w[1] + d1[2] * w[2]
    q = d2[0] * w[0] + d2[1] * w[1] + d2[2] * w[2]
    den = 1.0 - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        ok = den > 1e-15
        s = np.where(ok, (b * q - p) / np.where(ok, den, 1.0), np.nan)
        t = np.where(ok, (q - b * p) / np.where(ok, den, 1.0), np.nan)
    x1 = [o + s * d for o, d in zip(o1, d1)]
    x2 = [o + t * d for o, d in zip(o2, d2)]
    gap = np.sqrt(sum((a - c) ** 2 for a, c in zip(x1, x2)))
    return tuple(0.5 * (a + c) for a, c in zip(x1, x2)), gap


@dataclass(frozen=True)
class RaytraceTriangulator:
    """Triangulate rectified matches through both ports; build once per calibration.

    Parameters
    ----------
    calib : StereoCalibration
        Model ``raytrace`` (each camera's port) or ``radial`` (the shared aligned port of
        ``port_distance_m``, ``port_thickness_m``, ``port_glass_index``; d = t = 0 when the
        file has none).

    Raises
    ------
    InputError
        For another refraction model or a prerectified calibration.

    Examples
    --------
    Points for a target's pixels ``(u, v)`` of the rectified left image with disparities
    ``d``: ``RaytraceTriangulator(calib).points(u, v, d)`` (N, 3), in the physical left
    camera frame, as :func:`uwrange.stereo.ranging.points_from_disparity` returns them.
    """

    calib: StereoCalibration

    def __post_init__(self) -> None:
        c = self.calib
        if c.prerectified or c.refraction_model not in ("raytrace", "radial"):
            raise InputError(f"expected a raytrace or radial calibration for ray triangulation, "
                             f"got model {c.refraction_model!r}"
                             + (" (prerectified)" if c.prerectified else ""))

    def _ports(self) -> tuple[FlatPort, FlatPort]:
        c = self.calib
        if c.refraction_model == "raytrace":
            return c.port_left, c.port_right
        port = FlatPort(c.port_distance_m or 0.0, c.port_thickness_m or 0.0,
                        c.port_glass_index or 1.52)
        return port, port

    def _rays(self, u: np.ndarray, v: np.ndarray, side: str) -> tuple[tuple, tuple]:
        """Water rays of rectified pixels ``(u, v)`` of one camera, in that camera's frame.

        Component arrays throughout (``(x, y, z)`` tuples of (N,) arrays), no (N, 3) matrix
        products: those go to multi-threaded BLAS, ~60 ms per 150k points on 2 busy cores
        (docs/costs.md), against a few ms here. The water direction is the rectified ray
        itself (parallel layers: the port moves the origin only, docs/optics.md §1.2); the
        origin is where the in-air ray ``a = refract(w, n, n_w, 1)`` leaves the glass:
        ``P2 = (d / a.n) a + (t / g.n) g`` with ``g = refract(a, n, 1, n_g)``. NaN where no
        air ray leads there.
        """
        c = self.calib
        R_rect, P = (c.R1, c.P1) if side == "left" else (c.R2, c.P2)
        port = self._ports()[0 if side == "left" else 1]
        m = np.linalg.inv(np.asarray(P, np.float64)[:, :3])
        h = [m[i, 0] * u + m[i, 1] * v + m[i, 2] for i in range(3)]
        R = np.asarray(R_rect, np.float64)
        w = [R[0, i] * h[0] + R[1, i] * h[1] + R[2, i] * h[2] for i in range(3)]  # R^T h
        norm = np.sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2])
        w = [x / norm for x in w]
        n = port.normal_vec
        eta = float(c.water_index)
        cos_w = n[0] * w[0] + n[1] * w[1] + n[2] * w[2]
        k = 1.0 - eta * eta * (1.0 - cos_w * cos_w)
        with np.errstate(invalid="ignore"):
            bad = ~(k >= 0) | ~(cos_w > 0)
            lam = np.sqrt(np.where(bad, 0.0, k)) - eta * cos_w
            a = [eta * w[i] + lam * n[i] for i in range(3)]
            cos_a = n[0] * a[0] + n[1] * a[1] + n[2] * a[2]
            eg = 1.0 / port.glass_index
            lam_g = np.sqrt(1.0 - eg * eg * (1.0 - cos_a * cos_a)) - eg * cos_a
            g = [eg * a[i] + lam_g * n[i] for i in range(3)]
            cos_g = n[0] * g[0] + n[1] * g[1] + n[2] * g[2]
            s_a, s_g = port.distance_m / cos_a, port.thickness_m / cos_g
            origin = [np.where(bad, np.nan, s_a * a[i] + s_g * g[i]) for i in range(3)]
        direction = [np.where(bad, np.nan, x) for x in w]
        return tuple(origin), tuple(direction)

    def points_and_gap(self, u_px: np.ndarray, v_px: np.ndarray, disparity_px: np.ndarray,
                       v_right_px: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """3D points (N, 3) in the physical left camera frame, and the rays' gap (N,), m.

        Parameters
        ----------
        u_px, v_px : ndarray, shape (N,)
            Pixels of the rectified left image.
        disparity_px : ndarray, shape (N,)
            Their disparities ``u_left - u_right`` (rectified), NaN invalid.
        v_right_px : ndarray, shape (N,), optional
            Rows of the matches in the rectified right image; the left rows by default (what
            a row-wise matcher assumes).

        Returns
        -------
        points : ndarray, shape (N, 3)
            NaN where the disparity is invalid or not positive, or a ray has no air ray.
        gap_m : ndarray, shape (N,)
            Shortest distance between the two water rays: the matching's vertical error and
            the rectification's single-viewpoint approximation show here (0 for an exact
            match).
        """
        u = np.asarray(u_px, np.float64).ravel()
        v = np.asarray(v_px, np.float64).ravel()
        disp = np.asarray(disparity_px, np.float64).ravel()
        vr = v if v_right_px is None else np.asarray(v_right_px, np.float64).ravel()
        if not u.shape == v.shape == disp.shape == vr.shape:
            raise InputError(f"expected u, v and disparity of one length, got {u.shape}, "
                             f"{v.shape}, {disp.shape}")
        c = self.calib
        sign = -1.0 if c.P2[0, 3] > 0 else 1.0      # right camera left of the left one
        good = np.isfinite(disp) & (sign * disp > 0)
        pts = np.full((u.size, 3), np.nan)
        gap = np.full(u.size, np.nan)
        if not good.any():
            return pts, gap
        ol, dl = self._rays(u[good], v[good], "left")
        orr, dr = self._rays(u[good] - disp[good] - c.doffs_px, vr[good], "right")
        # Right camera frame -> left: x_left = R^T (x_right - T).
        R, T = np.asarray(c.R, np.float64), np.asarray(c.T, np.float64).ravel()
        orr = [x - T[i] for i, x in enumerate(orr)]
        o2 = [R[0, i] * orr[0] + R[1, i] * orr[1] + R[2, i] * orr[2] for i in range(3)]
        d2 = [R[0, i] * dr[0] + R[1, i] * dr[1] + R[2, i] * dr[2] for i in range(3)]
        p, g = _closest_points_components(ol, dl, o2, d2)
        pts[good] = np.column_stack(p)
        gap[good] = g
        return pts, gap

    def points(self, u_px: np.ndarray, v_px: np.ndarray, disparity_px: np.ndarray
               ) -> np.ndarray:
        """:meth:`points_and_gap` without the gap: (N, 3) points, physical left camera frame."""
        return self.points_and_gap(u_px, v_px, disparity_px)[0]
