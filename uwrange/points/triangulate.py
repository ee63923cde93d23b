"""Two matched pixels -> one 3D point: the closest point of the two rays, exact for each model.

Every pixel is first mapped into its camera's rectified image by the calibration's own exact
forward law (:func:`uwrange.calib.rectification.rectify_points`: undistortion, the radial law or
the trace through the port); a rectified pixel is then one ray:

* ``radial`` and ``raytrace``: the water ray traced through the camera's flat port
  (:class:`uwrange.stereo.triangulate.RaytraceTriangulator`, origin on the outer glass);
* ``none``, ``watercal``, ``paraxial`` and prerectified pairs: the pinhole ray of the rectified
  camera ``P``, from its centre, direction :math:`R_{rect}^T P_{3\\times3}^{-1} (u, v, 1)^T`.

Both rays are expressed in the physical left camera frame (x right, y down, z forward) and
the midpoint of their shortest connecting segment is the point; the segment's length is the
"miss" distance (EventMeasure's RMS of the intersection): 0 for an exact match, growing with a
vertical mismatch of the two pixels or a calibration that does not fit.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import rectify_points
from uwrange.errors import InputError
from uwrange.optics.camera import closest_points_of_rays
from uwrange.stereo.triangulate import RaytraceTriangulator

__all__ = ["PointTriangulator"]

#: Refraction models whose rays are traced through ports.
_TRACED = ("radial", "raytrace")


@dataclass(frozen=True)
class PointTriangulator:
    """Triangulate pixel pairs of one calibration (build once, call for any number of points).

    Parameters
    ----------
    calib : StereoCalibration
        Any model the project reads (``none``, ``watercal``, ``paraxial``, ``radial``,
        ``raytrace``, prerectified).

    Examples
    --------
    ``PointTriangulator(calib).from_raw(left_uv, right_uv)`` -> ``(xyz (N, 3), miss (N,))``.
    """

    calib: StereoCalibration
    _traced: RaytraceTriangulator | None = field(init=False, default=None, repr=False)

    def __post_init__(self) -> None:
        c = self.calib
        if not c.prerectified and c.refraction_model in _TRACED:
            object.__setattr__(self, "_traced", RaytraceTriangulator(c))

    def rectify(self, uv_px: np.ndarray, side: str) -> np.ndarray:
        """Raw pixels (N, 2) of camera ``side`` -> rectified pixels (N, 2) (the exact law)."""
        return rectify_points(np.asarray(uv_px, np.float64).reshape(-1, 2), self.calib, side)

    def from_rectified(self, left_px: np.ndarray, right_px: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Points (N, 3) and miss distances (N,) of rectified pixel pairs, metres.

        Parameters
        ----------
        left_px, right_px : ndarray, shape (N, 2)
            Rectified left and right pixels of the same scene points.

        Returns
        -------
        xyz_m : ndarray, shape (N, 3)
            Physical left camera frame; NaN where the rays do not meet in front of the rig
            (parallel, diverging, or no ray through a port).
        miss_m : ndarray, shape (N,)
            Shortest distance between the two rays.

        Raises
        ------
        InputError
            Arrays of other shapes.
        """
        lp = np.asarray(left_px, np.float64)
        rp = np.asarray(right_px, np.float64)
        if lp.ndim != 2 or lp.shape[1] != 2 or rp.shape != lp.shape:
            raise InputError(f"expected two (N, 2) arrays of rectified pixels, got {lp.shape} "
                             f"and {rp.shape}")
        c = self.calib
        if self._traced is not None:
            disparity = lp[:, 0] - rp[:, 0] - c.doffs_px
            xyz, miss = self._traced.points_and_gap(lp[:, 0], lp[:, 1], disparity, rp[:, 1])
        else:
            xyz, miss = self._pinhole(lp, rp)
        behind = ~(xyz[:, 2] > 0)
        xyz[behind] = np.nan
        miss = np.where(behind, np.nan, miss)
        return xyz, miss

    def from_raw(self, left_uv: np.ndarray, right_uv: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`from_rectified` of raw (distorted, refracted) pixel pairs (N, 2)."""
        return self.from_rectified(self.rectify(left_uv, "left"), self.rectify(right_uv, "right"))

    def _pinhole(self, lp: np.ndarray, rp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Closest points of the rectified cameras' pinhole rays (left frame)."""
        c = self.calib
        ones = np.ones((lp.shape[0], 1))
        dl = np.concatenate([lp, ones], axis=1) @ np.linalg.inv(c.P1[:, :3]).T @ c.R1
        dr = np.concatenate([rp, ones], axis=1) @ np.linalg.inv(c.P2[:, :3]).T @ c.R2
        dr = dr @ c.R                                   # right camera -> left: R^T d
        dl /= np.linalg.norm(dl, axis=1, keepdims=True)
        dr /= np.linalg.norm(dr, axis=1, keepdims=True)
        centre_right = -c.R.T @ c.T
        # P2 = K [I | t] of the rectified right camera; its centre is that camera's centre.
        origins_right = np.broadcast_to(centre_right, dr.shape)
        return closest_points_of_rays(np.zeros_like(dl), dl, origins_right, dr)
