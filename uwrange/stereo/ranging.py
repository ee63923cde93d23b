"""Disparity to depth, 3D points, per-target ranging statistics and their uncertainty.

Pixels and disparities are in the rectified left image (float px, NaN invalid, arrays
``(H, W)``). 3D points are computed in the rectified left camera frame (x right, y down,
z forward, metres) and, when the geometry carries the rectification rotation, reported in the
*physical* left camera frame: the frame a user points at the target, and the one the truth of
``calib_data`` is given in. The two share their origin but differ by the rotation ``R1``
(``cv2.stereoRectify``): for the bundled rig (0.8 deg) Z differs by 0.6 % at the image
corner, 0.0 % at the centre; ranges are the same in both. Depth ``Z`` (along the optical
axis) and range (Euclidean distance) are reported separately. The formulas and the
uncertainty model are explained in ``docs/matching.md``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import asdict, dataclass

import cv2
import numpy as np

import uwrange.order_stats as order_stats
from uwrange.calib.rectification import RectifiedGeometry
from uwrange.calib.uncertainty import DepthErrorModel
from uwrange.errors import InputError, NoTargetError
from uwrange.stereo.occlusion import half_occluded_px, median_level

__all__ = [
    "TargetMeasurement",
    "PointMeasurement",
    "depth_from_disparity",
    "depth_uncertainty_m",
    "points_from_disparity",
    "points_of_pixels",
    "target_points_m",
    "measure_target",
    "range_point",
]

# Standard error of the median of n normal samples is sqrt(pi/2) * sigma / sqrt(n).
_MEDIAN_SE_FACTOR = math.sqrt(math.pi / 2.0)
# 1.4826 * MAD estimates the standard deviation of a normal distribution.
_MAD_TO_SIGMA = 1.4826


#: Confidence of a one-sigma interval of a normal error.
ONE_SIGMA = 0.6827

#: Pixels sampled for a target's position, size and spread (its depth uses every pixel).
_STATS_SAMPLES = 40000


def _plain_dict(obj) -> dict:
    """A frozen dataclass as a dict of plain values (tuples as lists; NaN kept for the caller)."""
    return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(obj).items()}


@dataclass(frozen=True)
class TargetMeasurement:
    """Ranging statistics of one target (physical left camera frame, metres; see the module).

    Attributes
    ----------
    depth_m : float
        Median depth Z of the valid target pixels.
    range_m : float
        Euclidean distance to ``centroid_m``.
    nearest_m : float
        Range of the nearest target points (2nd percentile of the point ranges).
    centroid_m : tuple of float
        Median 3D point ``(X, Y, Z)`` (per-axis medians; ``Z == depth_m``).
    size_m : tuple of float
        Robust width and height ``(w, h)``: 2nd to 98th percentile of X and of Y.
    uncertainty_m : float
        Half-width of the interval around ``depth_m`` at ``uncertainty_confidence`` (0.95
        with an error model, the pipeline's case; one sigma of ``disparity_noise_m``
        without), see :func:`measure_target`.
    disparity_noise_px : float
        Disparity noise measured in the target.
    valid_fraction : float
        Valid pixels / target pixels.
    valid_px, target_px : int
        Pixels with a valid, gated disparity; pixels in the target mask.
    bbox : tuple of int
        ``(x, y, w, h)`` of the mask in the rectified left image.
    reliable : bool
        Enough valid pixels and a finite noise estimate.
    reason : str
        Why the measurement is unreliable; empty when reliable.
    disparity_noise_m : float
        One sigma of the depth from the disparity noise and the median's sampling alone.
    uncertainty_confidence : float
        Confidence level of ``uncertainty_m`` (0.6827: one sigma; 0.95).
    half_occluded_px : int
        Unmatched target pixels counted as beyond the median depth: the strip of a receding
        left flank that the right camera cannot see (:mod:`uwrange.stereo.occlusion`).
    """

    depth_m: float
    range_m: float
    nearest_m: float
    centroid_m: tuple[float, float, float]
    size_m: tuple[float, float]
    uncertainty_m: float
    disparity_noise_px: float
    valid_fraction: float
    valid_px: int
    target_px: int
    bbox: tuple[int, int, int, int]
    reliable: bool
    reason: str
    disparity_noise_m: float = math.nan
    uncertainty_confidence: float = ONE_SIGMA
    half_occluded_px: int = 0

    def to_dict(self) -> dict:
        """Plain Python types (lists for tuples, NaN kept), e.g. for JSON."""
        return _plain_dict(self)


@dataclass(frozen=True)
class PointMeasurement:
    """Range of one selected pixel (the neighbourhood median disparity).

    Attributes
    ----------
    u, v : float
        The pixel, rectified left image.
    disparity_px : float
        Median valid disparity in the neighbourhood.
    depth_m, range_m : float
        Depth Z and Euclidean range of the point.
    point_m : tuple of float
        ``(X, Y, Z)``.
    uncertainty_m : float
        One-sigma depth uncertainty from ``disparity_noise_px`` (NaN if not given).
    valid_px : int
        Valid pixels in the neighbourhood.
    """

    u: float
    v: float
    disparity_px: float
    depth_m: float
    range_m: float
    point_m: tuple[float, float, float]
    uncertainty_m: float
    valid_px: int

    def to_dict(self) -> dict:
        """Plain Python types (lists for tuples, NaN kept), e.g. for JSON."""
        return _plain_dict(self)


def depth_from_disparity(
    disp_px: np.ndarray | float,
    *,
    focal_px: float,
    baseline_m: float,
    doffs_px: float = 0.0,
    centre_shift_m: float = 0.0,
) -> np.ndarray:
    """Depth Z from disparity.

    Parameters
    ----------
    disp_px : numpy.ndarray or float
        Disparity, px, any shape; NaN invalid.
    focal_px : float
        Rectified focal length f, px.
    baseline_m : float
        Baseline B, m.
    doffs_px : float, optional
        Principal point offset :math:`d_o` (right minus left), px.
    centre_shift_m : float, optional
        Virtual-centre shift :math:`\\Delta`, m.

    Returns
    -------
    numpy.ndarray
        float64 depth, m, same shape; NaN where the disparity is NaN or
        :math:`d + d_o \\le 0` (a point at or beyond infinity).

    Notes
    -----
    :math:`Z = f B / (d + d_o) - \\Delta` (``docs/conventions.md``): the triangulated depth of
    the virtual pinhole pair, moved to the physical camera centre, which lies
    :math:`\\Delta` in front of the virtual one (``docs/optics.md`` §1.4).
    """
    d = np.asarray(disp_px, dtype=np.float64) + doffs_px
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(d > 0, focal_px * baseline_m / d, np.nan) - centre_shift_m
    return depth


def depth_uncertainty_m(
    depth_m: np.ndarray | float,
    *,
    focal_px: float,
    baseline_m: float,
    disparity_noise_px: float,
    centre_shift_m: float = 0.0,
) -> np.ndarray:
    """One-sigma depth error caused by a disparity error of ``disparity_noise_px``.

    Notes
    -----
    Differentiating :math:`Z = f B / d - \\Delta` gives
    :math:`\\sigma_Z = (Z + \\Delta)^2 \\sigma_d / (f B)`, with :math:`Z + \\Delta` the depth
    from the virtual centre, :math:`\\sigma_d` the disparity noise (px), f the focal length
    (px) and B the baseline (m).
    """
    virtual = np.asarray(depth_m, dtype=np.float64) + centre_shift_m
    return virtual**2 * disparity_noise_px / (focal_px * baseline_m)


def _point_components(
    u: np.ndarray, v: np.ndarray, disp_px: np.ndarray, geometry: RectifiedGeometry
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(X, Y, Z)`` arrays for pixels ``(u, v)`` with disparities ``disp_px`` (same shapes)."""
    g = geometry
    depth = depth_from_disparity(
        disp_px, focal_px=g.focal_px, baseline_m=g.baseline_m, doffs_px=g.doffs_px,
        centre_shift_m=g.centre_shift_m,
    )
    # Rays leave the virtual centre, which lies Delta behind the physical one.
    scale = (depth + g.centre_shift_m) / g.focal_px
    x, y, z = (u - g.cx) * scale, (v - g.cy) * scale, depth
    if g.rectified_to_camera is None:
        return x, y, z
    # x_cam = R x_rect for each point, written out per component: ``points @ R.T`` sends an
    # (N, 3) x (3, 3) product to multi-threaded BLAS, which costs ~60 ms for 150k points on
    # 2 busy cores against ~2 ms here (docs/costs.md).
    r = np.asarray(g.rectified_to_camera, dtype=np.float64).reshape(3, 3)
    return tuple(r[i, 0] * x + r[i, 1] * y + r[i, 2] * z for i in range(3))


def points_of_pixels(
    u: np.ndarray, v: np.ndarray, disp_px: np.ndarray, geometry: RectifiedGeometry
) -> np.ndarray:
    """``(..., 3)`` points, m, of rectified pixels ``(u, v)`` with disparities ``disp_px``
    (the frame of :func:`points_from_disparity`; NaN where a disparity is)."""
    return np.stack(_point_components(u, v, disp_px, geometry), axis=-1)


_points = points_of_pixels


def points_from_disparity(disp_px: np.ndarray, geometry: RectifiedGeometry) -> np.ndarray:
    """3D points of every pixel of a disparity map.

    Parameters
    ----------
    disp_px : numpy.ndarray
        ``(H, W)`` disparity, px, NaN invalid.
    geometry : RectifiedGeometry
        The rectified pair.

    Returns
    -------
    numpy.ndarray
        ``(H, W, 3)`` float64 ``(X, Y, Z)``, m, in the physical left camera frame when
        ``geometry.rectified_to_camera`` is set (else the rectified frame); NaN where the
        disparity is invalid.

    Raises
    ------
    InputError
        ``disp_px`` is not 2-D.

    Notes
    -----
    With :math:`Z_v = f B / (d + d_o)` the depth from the virtual centre,
    :math:`X = (u - c_x) Z_v / f`, :math:`Y = (v - c_y) Z_v / f`, :math:`Z = Z_v - \\Delta`
    (rectified frame), then :math:`x_{cam} = R_1^T x_{rect}`. For :math:`\\Delta = 0` and no
    rotation this equals ``cv2.reprojectImageTo3D(disp, geometry.to_q())``.
    """
    disp = np.asarray(disp_px, dtype=np.float64)
    if disp.ndim != 2:
        raise InputError(f"expected an (H, W) disparity map, got shape {disp.shape}")
    v, u = np.indices(disp.shape, dtype=np.float64)
    return _points(u, v, disp, geometry)


def target_points_m(disp_px: np.ndarray, mask: np.ndarray, geometry: RectifiedGeometry
                    ) -> tuple[np.ndarray, np.ndarray]:
    """3D points of the pixels of ``mask`` only (the frame of :func:`points_from_disparity`).

    Returns
    -------
    points : numpy.ndarray
        ``(N, 3)`` float64, m, in row-major pixel order; NaN where the disparity is invalid.
    pixels : tuple of numpy.ndarray
        ``(rows, cols)`` of the N pixels (to pick their colours).

    Raises
    ------
    InputError
        Shapes differ or the map is not 2-D.
    """
    disp = np.asarray(disp_px, dtype=np.float64)
    target = np.asarray(mask, dtype=bool)
    if disp.ndim != 2 or target.shape != disp.shape:
        raise InputError(f"expected an (H, W) disparity map and a mask of the same shape, got "
                         f"{disp.shape} and {target.shape}")
    rows, cols = np.nonzero(target)
    points = _points(cols.astype(np.float64), rows.astype(np.float64), disp[rows, cols], geometry)
    return points, (rows, cols)


def _check_mask(disp_px: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The target mask as a C-contiguous bool array, checked against the disparity map."""
    shape = np.shape(disp_px)
    mask = np.asarray(mask)
    if len(shape) != 2 or mask.shape != shape:
        raise InputError(
            f"expected an (H, W) disparity map and a mask of the same shape, got "
            f"{shape} and {mask.shape}"
        )
    mask = np.ascontiguousarray(mask, dtype=bool)
    if not mask.any():
        raise InputError("expected a non-empty target mask, got no target pixels")
    return mask


def _camera_depth_on_grid(disp_px: np.ndarray, x0: int, y0: int, geometry: RectifiedGeometry
                          ) -> np.ndarray:
    """Camera-frame depth Z (float32, m; NaN invalid) of every pixel of a block of the map.

    With :math:`Z_v = f B / (d + d_o)` and the rectified point
    :math:`Z_v ((u - c_x)/f, (v - c_y)/f, 1) - (0, 0, \\Delta)`, the camera frame's depth
    is :math:`Z = Z_v A(u, v) - r_{22} \\Delta` with
    :math:`A = r_{20} (u - c_x)/f + r_{21} (v - c_y)/f + r_{22}` (:math:`r` the rectified ->
    camera rotation): an affine function of the pixel, so the block costs a few float32
    array operations and no per-pixel coordinates (float32: 1e-7 relative, far below the
    matching's 1e-4).
    """
    g = geometry
    h, w = disp_px.shape
    # One float32 array worked in place: the block is up to a million pixels and each
    # temporary a pass over memory (the same values as with temporaries, bit for bit).
    with np.errstate(divide="ignore", invalid="ignore"):
        z = np.add(disp_px, np.float32(g.doffs_px), dtype=np.float32)
        z[~(z > 0)] = np.nan
        np.divide(np.float32(g.focal_px * g.baseline_m), z, out=z)
    if g.rectified_to_camera is None:
        z -= np.float32(g.centre_shift_m)
        return z
    r = np.asarray(g.rectified_to_camera, dtype=np.float64).reshape(3, 3)
    cols = (r[2, 0] / g.focal_px) * (np.arange(x0, x0 + w) - g.cx)
    rows = (r[2, 1] / g.focal_px) * (np.arange(y0, y0 + h) - g.cy) + r[2, 2]
    scale = np.empty((h, w), np.float32)
    np.add(rows[:, None], cols[None, :], out=scale, casting="same_kind")  # summed in float64
    z *= scale
    z -= np.float32(r[2, 2] * g.centre_shift_m)
    return z


def _gate(
    depth: np.ndarray, depth_gate_m: tuple[float, float] | None
) -> np.ndarray:
    if depth_gate_m is None:
        return np.isfinite(depth)
    low, high = depth_gate_m
    if not low < high:
        raise InputError(f"expected depth_gate_m (min, max) with min < max, got {depth_gate_m}")
    with np.errstate(invalid="ignore"):
        return (depth >= low) & (depth <= high)


def _unreliable_reason(
    valid_px: int, valid_fraction: float, noise_px: float, min_valid_px: int,
    min_valid_fraction: float,
) -> str:
    if valid_px < min_valid_px:
        return f"only {valid_px} valid target pixels (need {min_valid_px})"
    if valid_fraction < min_valid_fraction:
        return (
            f"only {100 * valid_fraction:.0f} % of target pixels have a valid disparity "
            f"(need {100 * min_valid_fraction:.0f} %)"
        )
    if not math.isfinite(noise_px):
        return "no disparity noise estimate (too few left-right checked pixels)"
    return ""


def measure_target(
    disp_px: np.ndarray,
    mask: np.ndarray,
    geometry: RectifiedGeometry,
    *,
    disparity_noise_px: float,
    min_valid_fraction: float = 0.6,
    min_valid_px: int = 50,
    depth_gate_m: tuple[float, float] | None = None,
    error_model: DepthErrorModel | None = None,
    triangulator=None,
    disparity_step_px: float | None = None,
    bbox: tuple[int, int, int, int] | None = None,
) -> TargetMeasurement:
    """Robust depth, range, position, size and uncertainty of one target.

    Parameters
    ----------
    disp_px : numpy.ndarray
        ``(H, W)`` disparity, px, NaN invalid (rectified left image).
    mask : numpy.ndarray
        ``(H, W)`` bool, the target's pixels.
    geometry : RectifiedGeometry
        The rectified pair.
    disparity_noise_px : float
        Per-pixel disparity noise :math:`\\sigma_d`, px, e.g. from
        :func:`uwrange.stereo.matching.estimate_disparity_noise_px`; NaN = unknown (the result is
        then marked unreliable and ``uncertainty_m`` is NaN).
    min_valid_fraction : float, optional
        Smallest valid / target pixel fraction for a reliable result. 0.6: the pixels that
        fail to match are not random but a band (the part of the target with no partner in
        the right image, a textureless patch), so below ~60 % the median describes a biased
        part of the target (docs/matching.md, "Constants").
    min_valid_px : int, optional
        Smallest number of valid pixels for a reliable result.
    depth_gate_m : tuple of float, optional
        ``(min, max)`` depth Z, m; pixels outside (background seen through the mask, gross
        mismatches) are not used. Usually the working range. Depths, centroid and size are
        in the frame of :func:`points_from_disparity`.
    error_model : DepthErrorModel, optional
        The calibration's systematic errors (:func:`uwrange.calib.uncertainty.error_model_for`):
        ``uncertainty_m`` is then the 95 % half-width of the whole error budget; without it,
        one sigma of the disparity noise and sampling alone.
    triangulator : RaytraceTriangulator, optional
        Exact ray triangulation through the ports (:mod:`uwrange.stereo.triangulate`):
        the pixels that set the median depth and the statistics' sample are triangulated
        by it instead of :math:`Z = f B / (d + d_o) - \\Delta` (see Notes).
    disparity_step_px : float, optional
        The step the disparities come in (SGBM: 1/16 px; None: continuous, e.g. re-fitted).
        With a step the depth is the median of the pixels' depths as intervals rather than
        points (:func:`interval_median`), so that it does not jump by a whole step when a
        few pixels change level (ignored with a ``triangulator``).
    bbox : tuple of int, optional
        The mask's bounding box ``(x, y, w, h)`` exactly as ``cv2.boundingRect`` gives it,
        when the caller has it (a pipeline's targets carry theirs): saves a pass over the
        whole mask. None: computed here.

    Returns
    -------
    TargetMeasurement
        With NaN statistics and ``reliable=False`` when no pixel is valid.

    Raises
    ------
    InputError
        Shapes differ, the mask is empty, the noise is negative, or the gate is not
        ``min < max``.

    Notes
    -----
    The depth is the median :math:`\\tilde Z` of the valid pixels' depths. Its one-sigma
    uncertainty combines the disparity noise, treated as fully correlated over the target
    (neighbouring SGBM disparities share block support and path costs, and calibration
    errors are common to all pixels, so averaging does not reduce it), with the sampling
    error of the median:

    .. math::

        \\sigma_Z = \\sqrt{\\left(\\frac{(\\tilde Z + \\Delta)^2 \\sigma_d}{f B}\\right)^2
            + \\left(\\sqrt{\\pi/2}\\,\\frac{1.4826\\,\\mathrm{MAD}(Z)}{\\sqrt{n}}\\right)^2}

    with f the focal length (px), B the baseline (m), :math:`\\Delta` the virtual-centre
    shift, :math:`\\sigma_d` the disparity noise (px), n the number of valid pixels and
    MAD the median absolute deviation of their depths. :math:`\\sqrt{\\pi/2}\\sigma/\\sqrt n`
    is the asymptotic standard error of the median of normal samples. That is
    ``disparity_noise_m``; with an ``error_model`` the systematic terms of
    :mod:`uwrange.calib.uncertainty` are added in quadrature and ``uncertainty_m`` is
    1.96 times the total (95 %).

    With a ``triangulator``, the single-viewpoint depths still gate the pixels and order
    them. A sample of 4000 pixels (position, size) is triangulated exactly first; its
    largest relative difference g between the two models sets a band of
    :math:`\\pm\\max(1\\,\\%, 2.5 g + 0.1\\,\\%)` around the median depth, whose pixels are
    triangulated too. A pixel farther from the median than the band stays on its side as
    long as the models differ by less than half the band (g: 0.01-0.04 % on a slanted plane
    seen through the bundled rig's ports, 0.5 % at 0.3 m with a refractive calibration's
    tilted ports), so the median is that of triangulating every pixel, at a fraction of the
    cost; where the band's pixels show a larger difference, every pixel is traced.
    """
    mask = _check_mask(disp_px, mask)
    if not (disparity_noise_px >= 0 or math.isnan(disparity_noise_px)):
        raise InputError(f"expected disparity_noise_px >= 0 or NaN, got {disparity_noise_px}")
    bbox = tuple(int(v) for v in (cv2.boundingRect(mask.view(np.uint8)) if bbox is None else bbox))
    # Work inside the target's box only: the mask is usually a small part of the image.
    x0, y0, bw, bh = bbox
    box = (slice(y0, y0 + bh), slice(x0, x0 + bw))
    in_target = mask[box]
    z_box = _camera_depth_on_grid(np.asarray(disp_px)[box], x0, y0, geometry)
    valid = in_target & _gate(z_box, depth_gate_m)
    z = z_box[valid]
    target_px, valid_px = int(np.count_nonzero(in_target)), int(z.size)
    valid_fraction = valid_px / target_px
    reason = _unreliable_reason(
        valid_px, valid_fraction, disparity_noise_px, min_valid_px, min_valid_fraction
    )
    if valid_px == 0:
        nan = math.nan
        return TargetMeasurement(
            nan, nan, nan, (nan, nan, nan), (nan, nan), nan, float(disparity_noise_px),
            0.0, 0, target_px, bbox, False, reason,
        )
    # The depth is the median of every target pixel: the valid ones, and the unmatched strip
    # of a receding left flank that only the left camera sees (counted as beyond the median:
    # stereo/occlusion.py). The other statistics (position, size, nearest point, spread) come
    # from about _STATS_SAMPLES evenly spread pixels: their sampling error is then below 0.1 %
    # of the target's extent, and a large near target costs no more than a small one. A
    # partition per statistic, no (N, 3) sorts.
    # d + d_o = f B / (Z + Delta): the affine depth of _camera_depth_on_grid, within 1 %.
    fb, shift = geometry.focal_px * geometry.baseline_m, geometry.centre_shift_m
    hidden = 0
    if valid_px < target_px:
        sub = z[::max(1, valid_px // _STATS_SAMPLES)]
        near, rough, far = (order_stats.quantile(sub, q) for q in (0.02, 0.5, 0.98))
        spread_px = fb / (near + shift) - fb / (far + shift)
        hidden = half_occluded_px(in_target, valid, z_box, float(rough), float(spread_px))
    level = median_level(valid_px, hidden)
    if triangulator is None:
        depth = _quantile(z, level)
        if disparity_step_px:
            # |dZ/dd| = Z_v^2 A / (f B) for the affine depth of _camera_depth_on_grid, with
            # Z_v A = Z + r22 Delta; A is within 1 % of 1, which a quantisation width can
            # ignore.
            def half(zs):
                return (0.5 * disparity_step_px / fb) * (zs + shift) ** 2

            depth = interval_median(z, half, depth, level=level)
        # A regular sub-grid of the box: evenly spread pixels, and no index array of every
        # pixel.
        step = max(1, math.ceil(math.sqrt(valid_px / _STATS_SAMPLES)))
        first = step // 2  # the sub-grid centred in each step x step cell: no half-step shift
        rows, cols = np.nonzero(valid[first::step, first::step])
        rows, cols = rows * step + first, cols * step + first
        if rows.size < min(valid_px, _STATS_SAMPLES // 4):
            # A sparse or striped mask the grid misses: every k-th valid pixel instead.
            rows, cols = np.nonzero(valid)
            k = max(1, rows.size // _STATS_SAMPLES)
            rows, cols = rows[::k], cols[::k]
        xs, ys, zs = _point_components(
            (cols + x0).astype(np.float64), (rows + y0).astype(np.float64),
            np.asarray(disp_px)[rows + y0, cols + x0].astype(np.float64), geometry)
    else:
        rows, cols = np.nonzero(valid)
        target_d = np.asarray(disp_px)[box][rows, cols].astype(np.float64)
        rows += y0
        cols += x0
        depth, (xs, ys, zs) = _triangulated_depth(triangulator, z, rows, cols, target_d,
                                                  level=level)
    centroid = np.array([order_stats.median(xs), order_stats.median(ys), depth])
    ranges = np.sqrt(xs * xs + ys * ys + zs * zs)
    low = np.array([order_stats.quantile(xs, 0.02), order_stats.quantile(ys, 0.02)])
    high = np.array([order_stats.quantile(xs, 0.98), order_stats.quantile(ys, 0.98)])
    mad = float(order_stats.median(np.abs(zs - depth)))
    sampling = _MEDIAN_SE_FACTOR * _MAD_TO_SIGMA * mad / math.sqrt(valid_px)
    noise = float(
        depth_uncertainty_m(
            depth, focal_px=geometry.focal_px, baseline_m=geometry.baseline_m,
            disparity_noise_px=disparity_noise_px, centre_shift_m=geometry.centre_shift_m,
        )
    )
    noise_m = math.hypot(noise, sampling)
    if error_model is None:
        uncertainty, confidence = noise_m, ONE_SIGMA
    else:
        e = error_model
        bias = float(depth_uncertainty_m(depth, focal_px=geometry.focal_px,
                                         baseline_m=geometry.baseline_m,
                                         disparity_noise_px=e.disparity_bias_px,
                                         centre_shift_m=geometry.centre_shift_m))
        cal = 0.0
        if e.propagate_from is not None:  # at the target's middle pixel and median disparity
            if triangulator is None:
                u_mid = float(order_stats.median(cols)) + x0
                v_mid = float(order_stats.median(rows)) + y0
                d_sample = np.asarray(disp_px)[box][rows, cols].astype(np.float64)
            else:  # every pixel, already in image coordinates (rows ascending: np.nonzero)
                u_mid, v_mid = order_stats.integer_median(cols), order_stats.sorted_median(rows)
                d_sample = target_d
            cal = e.calibration_sigma_m(u_mid, v_mid, float(order_stats.median(d_sample)))
            if not math.isfinite(cal):  # a perturbed ray found no way through a port
                cal = depth * DepthErrorModel().scale_rel
        sigma = math.sqrt(noise_m ** 2 + bias ** 2 + (depth * e.scale_rel) ** 2 + e.offset_m ** 2
                          + cal ** 2)
        uncertainty, confidence = e.quantile * sigma, e.confidence
    return TargetMeasurement(
        depth_m=depth,
        range_m=float(np.linalg.norm(centroid)),
        nearest_m=float(order_stats.quantile(ranges, 0.02)),
        centroid_m=tuple(float(c) for c in centroid),
        size_m=(float(high[0] - low[0]), float(high[1] - low[1])),
        uncertainty_m=uncertainty,
        disparity_noise_px=float(disparity_noise_px),
        valid_fraction=valid_fraction,
        valid_px=valid_px,
        target_px=target_px,
        bbox=bbox,
        reliable=not reason,
        reason=reason,
        disparity_noise_m=noise_m,
        uncertainty_confidence=confidence,
        half_occluded_px=hidden,
    )


def interval_median(values: np.ndarray, half_width: Callable[[np.ndarray], np.ndarray],
                    median: float | None = None, *, level: float = 0.5) -> float:
    """The median (or another quantile) of values each known only to within a half-width.

    Parameters
    ----------
    values : ndarray, shape (N,)
        The values (e.g. the depths of pixels whose disparities come in whole steps).
    half_width : callable
        The half-width h > 0 of each value, as a function of the values (evaluated only on
        those near the median): the true value is taken as uniform on
        :math:`[x_i - h_i, x_i + h_i]` (quantisation: the grouped-data model). It must
        vary slowly with the value (as a depth's quantisation width, :math:`\\propto Z^2`,
        does): no value beyond a few half-widths of the median may reach it.
    median : float, optional
        The ordinary ``level`` quantile of the values when the caller has it.
    level : float, optional
        The quantile level p in (0, 1); 0.5 is the median.

    Returns
    -------
    float
        m with :math:`\\sum_i F_i(m) = p N`, :math:`F_i` the uniform distribution
        function of value i: the p-quantile of the mixture.

    Notes
    -----
    The ordinary median of quantised values sits on a level and moves by a whole step when a
    few values change level; this one moves continuously. With :math:`\\tilde x` the
    ordinary median and H the largest half-width near it, the solution lies in
    :math:`[\\tilde x - 2H, \\tilde x + 2H]`, and only values within 3H of
    :math:`\\tilde x` contribute fractions there, so bisection runs on those alone (the
    median of grouped data, as in Kendall & Stuart, *The Advanced Theory of Statistics*, vol. 1).
    """
    x = np.asarray(values)  # float32 depths stay float32 for the selection (no copy)
    m0 = _quantile(x, level) if median is None else float(median)
    reach = 3.3 * float(half_width(np.array([m0]))[0])
    if not (reach > 0 and math.isfinite(reach)):
        return m0
    while True:
        near = np.abs(x - m0) < reach
        xs = x[near].astype(np.float64)
        hs = np.asarray(half_width(xs), np.float64)
        big = max(float(np.max(hs)) if hs.size else 0.0, reach / 3.3)
        if 3.0 * big <= reach:
            break
        reach = 3.3 * big  # a wider half-width near the median: take more values in
    below = int(np.count_nonzero(x <= m0 - reach))
    start = xs - hs
    inv_width = 0.5 / np.maximum(hs, 1e-12 * big)
    want = level * x.size - below
    lo, hi = m0 - 2.0 * big, m0 + 2.0 * big
    for _ in range(24):  # (4 H) / 2^24: far below any depth's precision
        mid = 0.5 * (lo + hi)
        if float(np.sum(np.clip((mid - start) * inv_width, 0.0, 1.0))) < want:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


#: Relative depth band around the median that :func:`measure_target` triangulates exactly.
RAYTRACE_BAND = 0.01

#: Pixels traced for a target's position, size and spread with a triangulator: the 2nd-98th
#: percentiles of 4000 samples are within about 0.3 % of the target's extent.
_RAYTRACE_SAMPLES = 4000


def _quantile(values: np.ndarray, level: float) -> float:
    """The ``level`` quantile (linear interpolation); the median at 0.5 (numpy's values,
    one selection each: :mod:`uwrange.order_stats`)."""
    return float(order_stats.median(values) if level == 0.5
                 else order_stats.quantile(values, level))


def _triangulated_depth(triangulator, z: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                        target_d: np.ndarray, *, level: float = 0.5):
    """Median depth (the ``level`` quantile) and the sample's ``(X, Y, Z)`` with the band and
    sample ray-traced.

    ``z``: single-viewpoint depths (float32) of the pixels ``rows``, ``cols`` (image
    coordinates) with disparities ``target_d``. The sample is traced first; its largest
    relative difference between the two models, g, sets the band's half-width
    ``max(RAYTRACE_BAND, 2.5 g + 0.001)``.
    """

    def trace(idx):
        pts = triangulator.points(cols[idx].astype(np.float64), rows[idx].astype(np.float64),
                                  target_d[idx])
        # A pixel whose rays have no air ray (NaN) keeps its single-viewpoint depth.
        return pts, np.where(np.isfinite(pts[:, 2]), pts[:, 2], z[idx])

    picked = np.arange(0, z.size, max(1, z.size // _RAYTRACE_SAMPLES))
    sample_pts, sample_z = trace(picked)
    finite = np.all(np.isfinite(sample_pts), axis=1)
    sample_out = sample_pts[finite] if finite.any() else sample_pts
    sample_out = (sample_out[:, 0], sample_out[:, 1], sample_out[:, 2])
    narrow = _narrow_band_median(trace, z, picked, sample_z, rows, cols, level=level)
    if narrow is not None:
        return narrow, sample_out
    z = z.astype(np.float64)
    centre = _quantile(z, level)
    exact = z.copy()
    exact[picked] = sample_z
    gap = float(np.max(np.abs(sample_z - z[picked]) / np.abs(z[picked])))
    half = max(RAYTRACE_BAND, 2.5 * gap + 0.001)
    band = np.setdiff1d(np.flatnonzero(np.abs(z - centre) <= half * abs(centre)), picked,
                        assume_unique=True)
    if band.size:
        _, exact[band] = trace(band)
        # The sample's gap is only an estimate: a band that shows a larger one is widened to
        # the whole target.
        if float(np.max(np.abs(exact[band] - z[band]) / np.abs(z[band]))) > 0.5 * half:
            rest = np.setdiff1d(np.arange(z.size), np.union1d(band, picked), assume_unique=True)
            if rest.size:
                _, exact[rest] = trace(rest)
    return _quantile(exact, level), sample_out


#: Smallest relative half-width of the narrow band of :func:`_narrow_band_median`.
_NARROW_BAND_MIN = 2e-4


def _narrow_band_median(trace, z: np.ndarray, picked: np.ndarray, sample_z: np.ndarray,
                        rows: np.ndarray, cols: np.ndarray, *, level: float = 0.5
                        ) -> float | None:
    """The exact median (``level`` quantile) from a narrow band around a predicted exact
    depth; None when the prediction is not good enough to decide it.

    The ratio of the exact to the single-viewpoint depth, :math:`r = Z_e / Z`, varies
    smoothly over the image and with depth (the ports bend rays by the same law everywhere).
    It is fitted on the traced sample by least squares in :math:`1, u, v, u^2, v^2, u v,
    1 / Z`, which predicts every pixel's exact depth :math:`\\hat Z_e = Z \\hat r`. With e the
    sample's largest relative residual, only the pixels within
    :math:`h = \\max(4 e, 2 \\cdot 10^{-4})` of the predicted median are traced; where every one
    of them is predicted within h / 2 (the check of the wide band), a pixel outside the band
    cannot cross the median, so the median is that of tracing every pixel.
    """
    ok = np.isfinite(sample_z) & np.isfinite(z[picked])
    if np.count_nonzero(ok) < 64 or z.size <= 4 * picked.size:
        return None
    scale = float(max(np.max(cols), np.max(rows), 1))

    def terms(u, v, depth):
        return [np.ones(u.size), u, v, u * u, v * v, u * v, 1.0 / depth]

    def model(u, v, depth, c):  # Horner form, element-wise: no (N, 7) product on BLAS
        return c[0] + u * (c[1] + c[3] * u + c[5] * v) + v * (c[2] + c[4] * v) + c[6] / depth

    sample = picked[ok]
    su, sv, sz = cols[sample] / scale, rows[sample] / scale, z[sample].astype(np.float64)
    ratio = sample_z[ok] / sz
    # The normal equations by element-wise sums: lstsq and matrix products go to
    # multi-threaded BLAS, which costs tens of ms on two busy cores (docs/costs.md).
    t = terms(su, sv, sz)
    normal = np.array([[float(np.sum(a * b)) for b in t] for a in t])
    try:
        coef = np.linalg.solve(normal, np.array([float(np.sum(a * ratio)) for a in t]))
    except np.linalg.LinAlgError:  # a degenerate sample (one row, one depth)
        return None
    residual = float(np.max(np.abs(model(su, sv, sz, coef) - ratio) / ratio))
    half = max(4.0 * residual, _NARROW_BAND_MIN)
    # Every pixel's prediction in float32 (z is): its 1e-7 rounding is far inside the band,
    # and the pixels that decide the median are traced in float64.
    inv_scale = np.float32(1.0 / scale)
    predicted = (z * model(cols.astype(np.float32) * inv_scale,
                           rows.astype(np.float32) * inv_scale, z,
                           coef.astype(np.float32))).astype(np.float64)
    predicted[picked] = sample_z
    centre = _quantile(predicted, level)
    band = np.setdiff1d(np.flatnonzero(np.abs(predicted - centre) <= half * abs(centre)), picked,
                        assume_unique=True)
    if not band.size:
        return None
    predicted_band = predicted[band]
    _, predicted[band] = trace(band)
    if float(np.max(np.abs(predicted[band] - predicted_band) / np.abs(predicted_band))) > 0.5 * half:
        return None
    return _quantile(predicted, level)


def range_point(
    disp_px: np.ndarray,
    u: float,
    v: float,
    geometry: RectifiedGeometry,
    *,
    radius_px: int = 2,
    disparity_noise_px: float = math.nan,
) -> PointMeasurement:
    """Range one selected pixel from the median disparity of its neighbourhood.

    Parameters
    ----------
    disp_px : numpy.ndarray
        ``(H, W)`` disparity, px, NaN invalid.
    u, v : float
        Column and row in the rectified left image.
    geometry : RectifiedGeometry
        The rectified pair.
    radius_px : int, optional
        Half size of the square neighbourhood (``2 * radius_px + 1`` px wide).
    disparity_noise_px : float, optional
        Disparity noise for ``uncertainty_m``.

    Returns
    -------
    PointMeasurement

    Raises
    ------
    InputError
        The map is not 2-D, ``(u, v)`` lies outside the image or ``radius_px < 0``.
    NoTargetError
        No valid disparity in the neighbourhood (textureless, occluded or not matched).
    """
    disp = np.asarray(disp_px, dtype=np.float64)
    if disp.ndim != 2:
        raise InputError(f"expected an (H, W) disparity map, got shape {disp.shape}")
    height, width = disp.shape
    if not (-0.5 <= u < width - 0.5 and -0.5 <= v < height - 0.5):
        raise InputError(
            f"expected a point inside the {width}x{height} rectified image, got (u, v) = "
            f"({u}, {v})"
        )
    if radius_px < 0:
        raise InputError(f"expected radius_px >= 0, got {radius_px}")
    col, row = int(round(u)), int(round(v))
    patch = disp[max(row - radius_px, 0): row + radius_px + 1,
                 max(col - radius_px, 0): col + radius_px + 1]
    values = patch[np.isfinite(patch) & (patch + geometry.doffs_px > 0)]
    if values.size == 0:
        raise NoTargetError(
            f"expected a valid disparity within {radius_px} px of (u, v) = ({u}, {v}), got "
            "none (textureless, occluded or outside the matched window); pick another point"
        )
    disparity = float(np.median(values))
    point = _points(np.array([u], float), np.array([v], float), np.array([disparity]), geometry)[0]
    uncertainty = float(
        depth_uncertainty_m(
            point[2], focal_px=geometry.focal_px, baseline_m=geometry.baseline_m,
            disparity_noise_px=disparity_noise_px, centre_shift_m=geometry.centre_shift_m,
        )
    )
    return PointMeasurement(
        u=float(u), v=float(v), disparity_px=disparity, depth_m=float(point[2]),
        range_m=float(np.linalg.norm(point)), point_m=tuple(float(c) for c in point),
        uncertainty_m=uncertainty, valid_px=int(values.size),
    )
