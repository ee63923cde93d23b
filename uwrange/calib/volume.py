"""The calibrated depths: how near and how far a calibration's boards were, and where a
measured point lies against them.

A calibration is fitted to board corners at the depths its views held; between them the fit
is what the views support, beyond them it is extrapolated. For a model that represents the
flat port exactly (``raytrace``) little changes there. For a pinhole calibrated in water
(``watercal``) the port's refraction is absorbed into the lens at the boards' depths only
(docs/optics.md §6.1), and its lengths drift with distance outside them (measured:
docs/lengths-accuracy.md, thirteenth round). Field practice states the same rule as "measure
inside the calibration volume" (SeaGIS CAL and EventMeasure; Shortis, "Calibration
techniques for accurate measurements by underwater camera systems", Sensors 15, 2015).

The range is the depth ``Z`` of every used corner in the left camera frame,

.. math::

    Z_{near} = \\min_{v, k} \\bigl(R(\\mathbf{r}_v) \\mathbf{X}_k + \\mathbf{t}_v\\bigr)_z, \\qquad
    Z_{far} = \\max_{v, k} (\\ldots)_z,

over views :math:`v` and board corners :math:`\\mathbf{X}_k`, from the board poses the
calibration solved for.
"""

from __future__ import annotations

import cv2
import numpy as np

from uwrange.errors import InputError

__all__ = ["board_depth_line", "board_depth_range_m", "depth_position", "INSIDE", "NEARER",
           "FARTHER"]

#: :func:`depth_position`'s answers.
INSIDE, NEARER, FARTHER = "inside", "nearer", "farther"


def board_depth_range_m(object_points: list[np.ndarray], rvecs, tvecs) -> tuple[float, float]:
    """``(near, far)`` depth of the board corners of the used views, left camera frame, m.

    Parameters
    ----------
    object_points : list of ndarray, shape (N_v, 3)
        Each view's board corners in the board frame, m.
    rvecs, tvecs : sequence of array_like, shape (3,)
        Each view's board pose, ``x_left = R(rvec) X + tvec`` (Rodrigues vector, m).

    Returns
    -------
    tuple of float

    Raises
    ------
    InputError
        No views, counts that differ, or no corner in front of the camera.
    """
    if not object_points or not (len(object_points) == len(rvecs) == len(tvecs)):
        raise InputError(f"expected one pose per view and at least one view, got "
                         f"{len(object_points)} views, {len(rvecs)} and {len(tvecs)} poses")
    depths = []
    for obj, r, t in zip(object_points, rvecs, tvecs):
        rot = cv2.Rodrigues(np.asarray(r, np.float64).reshape(3, 1))[0]
        xyz = np.asarray(obj, np.float64).reshape(-1, 3) @ rot.T + np.asarray(t, np.float64).reshape(3)
        depths.append(xyz[:, 2])
    z = np.concatenate(depths)
    z = z[np.isfinite(z) & (z > 0)]
    if z.size == 0:
        raise InputError("expected board corners in front of the camera, got none")
    return float(z.min()), float(z.max())


def depth_position(depth_m: float | None, board_depth_m: tuple[float, float] | None
                   ) -> str | None:
    """Where a depth lies against the calibrated depths: :data:`INSIDE`, :data:`NEARER`,
    :data:`FARTHER`, or None when either is unknown (no range in the file, no depth)."""
    if board_depth_m is None or depth_m is None or not np.isfinite(depth_m):
        return None
    near, far = board_depth_m
    if depth_m < near:
        return NEARER
    return FARTHER if depth_m > far else INSIDE


def board_depth_line(calib) -> str:
    """The calibration summary's line on its boards' depths (a file that records them)."""
    near, far = calib.board_depth_m
    return (f"boards at {near:.2f}-{far:.2f} m from the left camera: the depths this "
            "calibration was fitted at (measurements outside them are flagged)")
