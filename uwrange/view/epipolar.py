"""The epipolar curve of a raw left pixel in the raw right image, over a working range.

A raw left pixel sees a ray; its images in the right camera lie on one row of the rectified
right image (the rectification makes it so for every refraction model the project reads). In
the *raw* right image, which the page shows, that row is a curve (lens distortion, the ports'
refraction): it is traced here by mapping points of the rectified row back to raw pixels by
the calibration's exact law (:func:`~uwrange.calib.rectification.unrectify_points`), over the
part of the row that ``measure`` and the point matcher search.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import Rectification, rectify_points, unrectify_points
from uwrange.errors import InputError
from uwrange.stereo.ranging import depth_from_disparity

__all__ = ["EpipolarCurve", "epipolar_curve"]

@dataclass(frozen=True)
class EpipolarCurve:
    """Where the match of one raw left pixel can be in the raw right image.

    Attributes
    ----------
    left_uv : tuple of float
        The raw left pixel, as given.
    rectified_left_uv : tuple of float
        Its position in the rectified left image; ``rectified_left_uv[1]`` is the rectified row.
    right_uv : ndarray, shape (N, 2)
        Raw right pixels along the curve, from the farthest depth to the nearest; only the
        points that fall inside the right image.
    depth_m : ndarray, shape (N,)
        The depth Z (physical left camera frame) that each point of the curve stands for.
    """

    left_uv: tuple[float, float]
    rectified_left_uv: tuple[float, float]
    right_uv: np.ndarray
    depth_m: np.ndarray

    def to_json(self) -> dict:
        """A plain dict for the page (lists of floats, rounded to 0.01 px and 0.1 mm)."""
        return {"left_uv": list(self.left_uv),
                "rectified_left_uv": [round(float(c), 3) for c in self.rectified_left_uv],
                "right_uv": np.round(self.right_uv, 2).tolist(),
                "depth_m": np.round(self.depth_m, 4).tolist()}


def epipolar_curve(calib: StereoCalibration, rect: Rectification, left_uv,
                   *, min_distance_m: float, max_distance_m: float,
                   samples: int = 256) -> EpipolarCurve:
    """Trace the epipolar curve of a raw left pixel in the raw right image.

    Parameters
    ----------
    calib : StereoCalibration
        The rig's calibration.
    rect : Rectification
        ``build_rectification(calib)`` (its rectified geometry: focal length, baseline, doffs).
    left_uv : sequence of 2 float
        Raw (distorted) left pixel ``(u, v)``.
    min_distance_m, max_distance_m : float
        The working range of depths Z, m; ``max_distance_m`` may be ``inf``.
    samples : int, optional
        Points along the curve (uniform in disparity, which is uniform in the image).

    Returns
    -------
    EpipolarCurve

    Raises
    ------
    InputError
        If ``left_uv`` is not two finite numbers inside the left image, or the range is not
        ``0 < min_distance_m < max_distance_m``.

    Notes
    -----
    With rectified focal length :math:`f` (px), baseline :math:`B` (m), ``doffs``
    :math:`d_o` (px) and virtual-centre shift :math:`\\Delta` (m), depth :math:`Z` has
    disparity :math:`d(Z) = f B / (Z + \\Delta) - d_o` (docs/conventions.md), so the match of
    the rectified left point :math:`(x_l, y_l)` is at :math:`(x_l - d, y_l)` in the rectified
    right image (:math:`x_l + d` when the calibration's right camera is on the left). Each such
    point is mapped to raw right pixels by
    :func:`~uwrange.calib.rectification.unrectify_points` (the inverse of the model's forward
    law); only points inside the rectified image, which the matcher searches, are kept.
    """
    u, v = _check_uv(left_uv, calib.image_size)
    if not (math.isfinite(min_distance_m) and 0 < min_distance_m < max_distance_m):
        raise InputError(f"expected 0 < min distance < max distance, got {min_distance_m} "
                         f"and {max_distance_m} m")
    g = rect.geometry
    xl, yl = rectify_points(np.array([[u, v]]), calib, "left")[0]
    fb = g.focal_px * g.baseline_m
    d_far = fb / (max_distance_m + g.centre_shift_m) - g.doffs_px if math.isfinite(
        max_distance_m) else -g.doffs_px
    d_near = fb / (min_distance_m + g.centre_shift_m) - g.doffs_px
    disparity = np.linspace(d_far, d_near, int(samples))
    depth = depth_from_disparity(disparity, focal_px=g.focal_px, baseline_m=g.baseline_m,
                                 doffs_px=g.doffs_px, centre_shift_m=g.centre_shift_m)
    sign = -1.0 if rect.right_is_left else 1.0
    xr = xl - sign * disparity
    w, h = calib.image_size
    # Only the rectified image is searched by the matcher: the curve shows that part.
    ok = np.isfinite(depth) & (xr >= 0) & (xr <= w - 1) & (0 <= yl <= h - 1)
    raw = unrectify_points(np.stack([xr[ok], np.full(int(ok.sum()), yl)], axis=1), calib,
                           "right")
    inside = np.all(np.isfinite(raw), axis=1) & (raw[:, 0] >= -0.5) & (raw[:, 0] <= w - 0.5) \
        & (raw[:, 1] >= -0.5) & (raw[:, 1] <= h - 0.5)
    depth = depth[ok]
    return EpipolarCurve(left_uv=(u, v), rectified_left_uv=(float(xl), float(yl)),
                         right_uv=raw[inside], depth_m=depth[inside])


def _check_uv(uv, image_size: tuple[int, int]) -> tuple[float, float]:
    try:
        u, v = (float(c) for c in uv)
    except (TypeError, ValueError):
        raise InputError(f"expected a pixel as two numbers (u, v), got {uv!r}") from None
    w, h = image_size
    if not (math.isfinite(u) and math.isfinite(v)) or not (
            -0.5 <= u <= w - 0.5 and -0.5 <= v <= h - 0.5):
        raise InputError(f"expected a pixel inside the {w}x{h} left image, got ({u:g}, {v:g})")
    return u, v
