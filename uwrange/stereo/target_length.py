"""The length of a segmented target: its extreme points along the major axis and its width.

A pure function of a target mask and the per-pixel 3D points of the same frame (metres, NaN
where there is no depth): the 3D principal axis of the target's points, their extent along it
(the length, between the two extreme points) and their extent across it at the middle,
perpendicular to the line of sight (the width: a pipe's diameter). Nothing is read or written.

The extreme points are those of the visible surface: a target cut by the image border is
longer than what is seen, so its length is flagged ``lower_bound``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwrange.errors import InputError, NoTargetError

__all__ = ["TargetLength", "length_of_points", "target_length", "MIN_POINTS"]

#: Fewest valid 3D points of a target for an axis and a width.
MIN_POINTS = 20

Vec3 = tuple[float, float, float]
Pixel = tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class TargetLength:
    """The automatic length and width of one target.

    Attributes
    ----------
    length_m : float
        Extent of the target's points along its major axis.
    lower_bound : bool
        True when the mask touches the image border: the target may be longer than seen.
    ends_xyz_m : tuple of two (x, y, z)
        The extreme points along the axis (points of the target, in the points' frame).
    ends_px : tuple of two (u, v)
        Their pixels in the mask's frame.
    axis : (x, y, z)
        Unit major axis, from the first end to the second.
    width_m : float
        Extent across the axis, perpendicular to the line of sight, of the points within
        ``middle_band`` of the middle; NaN when that band holds fewer than two points.
    width_ends_xyz_m, width_ends_px : tuple of two
        The two points that span the width, and their pixels.
    points_used : int
        Valid points kept after the outlier rejection.
    """

    length_m: float
    lower_bound: bool
    ends_xyz_m: tuple[Vec3, Vec3]
    ends_px: tuple[Pixel, Pixel]
    axis: Vec3
    width_m: float
    width_ends_xyz_m: tuple[Vec3, Vec3]
    width_ends_px: tuple[Pixel, Pixel]
    points_used: int

    def to_json(self) -> dict:
        """The JSON record of ``measure``'s target (``target_length``)."""
        return {"length_m": self.length_m, "lower_bound": self.lower_bound,
                "ends_xyz_m": [list(p) for p in self.ends_xyz_m],
                "ends_px": [list(p) for p in self.ends_px], "axis": list(self.axis),
                "width_m": None if not np.isfinite(self.width_m) else self.width_m,
                "width_ends_xyz_m": [list(p) for p in self.width_ends_xyz_m],
                "width_ends_px": [list(p) for p in self.width_ends_px],
                "points_used": self.points_used}


#: The outlier thresholds (medians) are taken on at most this many of the points, evenly
#: strided (docs/matching.md, "Constants").
_MEDIAN_SAMPLES = 20_000


def _principal_axis(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The mean and the direction of largest spread: the top eigenvector of the 3x3 scatter
    matrix (the first right singular vector of the centred points, in one pass over them)."""
    centre = p.mean(axis=0)
    q = p - centre
    _, vectors = np.linalg.eigh(q.T @ q)
    return centre, vectors[:, -1]


def _median(values: np.ndarray) -> float:
    step = max(1, values.size // _MEDIAN_SAMPLES)
    return float(np.median(values[::step]))


def _tuple(v) -> tuple[float, ...]:
    return tuple(float(x) for x in v)


def target_length(mask: np.ndarray, points_m: np.ndarray, *, middle_band: float = 0.1,
                  outlier_k: float = 4.0, iterations: int = 3) -> TargetLength:
    """Length along the major axis and width across it at the middle of a segmented target.

    Parameters
    ----------
    mask : ndarray (H, W) bool
        The target's pixels.
    points_m : ndarray (H, W, 3) float
        3D point of each pixel in metres (camera frame, z forward), NaN where unknown; the
        same frame and size as ``mask``.
    middle_band : float, optional
        Width of the band around the middle, as a fraction of the length, whose points give
        the width.
    outlier_k : float, optional
        Points whose depth is more than ``outlier_k`` robust standard deviations
        (1.4826 x MAD) from the median depth are dropped first (a disparity from the
        background at the silhouette); then, for ``iterations`` rounds, those farther from the
        axis line than ``outlier_k`` times the median distance, and the axis refitted.
    iterations : int, optional
        Rounds of that rejection.

    Returns
    -------
    TargetLength

    Raises
    ------
    InputError
        ``mask`` and ``points_m`` do not have shapes (H, W) and (H, W, 3), or ``middle_band``
        is not in (0, 1].
    NoTargetError
        Fewer than :data:`MIN_POINTS` pixels of the mask have a finite 3D point.

    Notes
    -----
    With the kept points p_i, their mean c and the first right singular vector e1 of
    ``p_i - c`` (the direction of largest spread), s_i = (p_i - c) . e1; the length is
    ``max s - min s``. With the line of sight ``l = c / |c|``, the width direction is
    ``e2 = (e1 x l) / |e1 x l|`` and the width ``max t - min t`` for
    ``t_i = (p_i - c) . e2`` over the points with ``|s_i - s_mid| <= middle_band L / 2``.
    Pixels sample the silhouette inside the true outline, so on a noise-free surface both are
    short by about one pixel's footprint (measured in docs/lengths.md).
    """
    m = np.asarray(mask)
    pts = np.asarray(points_m, dtype=np.float64)
    if m.ndim != 2 or pts.shape != m.shape + (3,):
        raise InputError(f"expected a mask (H, W) and points (H, W, 3), got shapes {m.shape} "
                         f"and {pts.shape}")
    m = m.astype(bool)
    valid = m & np.all(np.isfinite(pts), axis=2)
    vs, us = np.nonzero(valid)
    touches = bool(m[0, :].any() or m[-1, :].any() or m[:, 0].any() or m[:, -1].any())
    return length_of_points(pts[valid], us, vs, lower_bound=touches, middle_band=middle_band,
                            outlier_k=outlier_k, iterations=iterations)


def length_of_points(points_m: np.ndarray, u_px: np.ndarray, v_px: np.ndarray, *,
                     lower_bound: bool, middle_band: float = 0.1, outlier_k: float = 4.0,
                     iterations: int = 3) -> TargetLength:
    """:func:`target_length` of a target's valid 3D points, given with their pixels.

    Parameters
    ----------
    points_m : ndarray (N, 3) float
        Finite 3D points, m.
    u_px, v_px : ndarray (N,)
        Their pixels (reported for the ends, in whatever frame they are given).
    lower_bound : bool
        Whether the target touches the image border.
    middle_band, outlier_k, iterations
        As for :func:`target_length`.

    Returns
    -------
    TargetLength
        Its ``ends_px`` and ``width_ends_px`` are among ``(u_px, v_px)``.

    Raises
    ------
    InputError
        A ``middle_band`` outside (0, 1].
    NoTargetError
        Fewer points than :data:`MIN_POINTS`.
    """
    if not 0.0 < middle_band <= 1.0:
        raise InputError(f"expected middle_band in (0, 1], got {middle_band!r}")
    p, us, vs = np.asarray(points_m, dtype=np.float64), np.asarray(u_px), np.asarray(v_px)
    if p.shape[0] < MIN_POINTS:
        raise NoTargetError(f"expected at least {MIN_POINTS} target pixels with a 3D point, "
                            f"got {p.shape[0]}")
    # First the points far off the target's depth (the background's disparity at the
    # silhouette would otherwise pull the first axis along the line of sight), then the ones
    # far off the axis line.
    z = p[:, 2]
    z_med = _median(z)
    z_mad = 1.4826 * _median(np.abs(z - z_med))
    keep = np.abs(z - z_med) <= outlier_k * max(z_mad, 1e-6)
    if keep.sum() < MIN_POINTS:
        keep = np.ones(p.shape[0], dtype=bool)
    centre, axis = _principal_axis(p[keep])
    for _ in range(iterations):
        q = p - centre
        along = q @ axis
        off_axis = np.sqrt(np.maximum(np.einsum("ij,ij->i", q, q) - along * along, 0.0))
        limit = outlier_k * max(_median(off_axis[keep]), 1e-9)
        new_keep = off_axis <= limit
        if new_keep.sum() < MIN_POINTS or np.array_equal(new_keep, keep):
            break
        keep = new_keep
        centre, axis = _principal_axis(p[keep])
    p, us, vs = p[keep], us[keep], vs[keep]
    s = (p - centre) @ axis
    lo, hi = int(np.argmin(s)), int(np.argmax(s))
    length = float(s[hi] - s[lo])
    line_of_sight = centre / np.linalg.norm(centre)
    across = np.cross(axis, line_of_sight)
    across /= np.linalg.norm(across)
    mid = 0.5 * (s[lo] + s[hi])
    band = np.flatnonzero(np.abs(s - mid) <= 0.5 * middle_band * length)
    if band.size >= 2:
        t = (p[band] - centre) @ across
        w_lo, w_hi = band[int(np.argmin(t))], band[int(np.argmax(t))]
        width = float(t.max() - t.min())
    else:
        w_lo = w_hi = lo
        width = float("nan")
    return TargetLength(
        length_m=length, lower_bound=bool(lower_bound),
        ends_xyz_m=(_tuple(p[lo]), _tuple(p[hi])),
        ends_px=((float(us[lo]), float(vs[lo])), (float(us[hi]), float(vs[hi]))),
        axis=_tuple(axis), width_m=width,
        width_ends_xyz_m=(_tuple(p[w_lo]), _tuple(p[w_hi])),
        width_ends_px=((float(us[w_lo]), float(vs[w_lo])), (float(us[w_hi]), float(vs[w_hi]))),
        points_used=int(p.shape[0]))
