"""Truth on the rectified grid: a rendered sample's raw-image depth turned into disparity and depth.

The rendered layout stores truth depth on the *raw* left image; :func:`rectified_truth` turns
it into truth disparity and depth on the rectified left image (exact ray tracing through the
rig of ``truth.json``); :func:`disparity_range_from_truth` is the search range a sample needs.
Definitions and measured numbers: ``docs/bench-datasets.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import (
    Rectification,
    rectify_points,
)
from uwrange.errors import InputError
from uwrange.synth.rig import StereoRig

__all__ = ["MAX_INVERSE_DEPTH_STEP", "RectifiedTruth", "sample_raw_depth", "rectified_truth",
           "disparity_range_from_truth"]

#: Largest relative jump of inverse depth inside a 2x2 raw neighbourhood that still counts as
#: one surface when the sample has no object ids (see :func:`sample_raw_depth`).
MAX_INVERSE_DEPTH_STEP = 0.02


def sample_raw_depth(
    depth_m: np.ndarray,
    map_x: np.ndarray,
    map_y: np.ndarray,
    *,
    object_ids: np.ndarray | None = None,
) -> np.ndarray:
    """Truth depth at fractional raw-image positions (one per rectified pixel).

    Parameters
    ----------
    depth_m : ndarray, shape (H, W)
        Raw truth depth Z, metres, NaN = no hit (as read from ``depth.png``).
    map_x, map_y : ndarray, shape (H', W')
        Raw positions (u, v) in px to sample, e.g. the left rectification map.
    object_ids : ndarray of int, shape (H, W), optional
        Object id per raw pixel (``ids.png``).

    Returns
    -------
    ndarray of float64, shape (H', W')
        Depth in metres; NaN where the position is outside the raw image or its 2x2
        neighbourhood is not one surface.

    Raises
    ------
    InputError
        If the arrays are not 2-D, the maps differ in shape, or ``object_ids`` differs in
        shape from ``depth_m``.

    Notes
    -----
    Inverse depth ``1/Z`` is interpolated bilinearly between the four raw pixel centres around
    ``(u, v)``: on a plane seen by a pinhole, ``1/Z`` is an affine function of the image
    coordinates, so the interpolation is exact there and second order elsewhere. The four
    pixels count as one surface when they carry the same object id, or, without ids, when
    their inverse depths differ by at most :data:`MAX_INVERSE_DEPTH_STEP` (relative). Across
    an object boundary the truth is therefore unknown (NaN) in a band of about one raw pixel:
    the truth there depends on where inside the pixel the edge lies.
    """
    depth = np.asarray(depth_m, np.float64)
    mx, my = np.asarray(map_x, np.float64), np.asarray(map_y, np.float64)
    if depth.ndim != 2 or mx.ndim != 2 or mx.shape != my.shape:
        raise InputError(f"expected a (H, W) depth and two maps of one (H, W) shape, got "
                         f"{depth.shape}, {mx.shape} and {my.shape}")
    if object_ids is not None and np.shape(object_ids) != depth.shape:
        raise InputError(f"expected object ids of the depth's shape {depth.shape}, got "
                         f"{np.shape(object_ids)}")
    h, w = depth.shape
    with np.errstate(invalid="ignore"):
        inside = (mx >= 0) & (mx <= w - 1) & (my >= 0) & (my <= h - 1)
    x0 = np.clip(np.floor(np.where(inside, mx, 0)), 0, w - 2).astype(np.intp)
    y0 = np.clip(np.floor(np.where(inside, my, 0)), 0, h - 2).astype(np.intp)
    fx, fy = np.where(inside, mx - x0, 0.0), np.where(inside, my - y0, 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = np.where(depth > 0, 1.0 / depth, np.nan)
    corners = [(y0, x0), (y0, x0 + 1), (y0 + 1, x0), (y0 + 1, x0 + 1)]
    values = np.stack([inverse[c] for c in corners])
    same = inside & np.all(np.isfinite(values), axis=0)
    if object_ids is not None:
        ids = np.asarray(object_ids)
        first = ids[corners[0]]
        same &= np.all(np.stack([ids[c] == first for c in corners[1:]]), axis=0)
    else:
        with np.errstate(invalid="ignore"):
            spread = np.nanmax(values, axis=0) / np.nanmin(values, axis=0) - 1.0
        same &= spread <= MAX_INVERSE_DEPTH_STEP
    weights = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy])
    with np.errstate(invalid="ignore", divide="ignore"):
        out = 1.0 / np.sum(weights * np.where(np.isfinite(values), values, 0.0), axis=0)
    out[~same] = np.nan
    return out


@dataclass(frozen=True)
class RectifiedTruth:
    """Truth of a rendered sample on the rectified left image, all maps ``(H, W)`` float64.

    Attributes
    ----------
    disparity_px : ndarray
        True correspondence: ``u - u_right`` with ``u_right`` the rectified right-image column
        where the exact right projection of the surface point lands, px; NaN = unknown.
    model_disparity_px : ndarray
        ``f B / Z_v - doffs``: the disparity for which the calibration's ranging formula
        returns the true depth (``Z_v`` the depth in the virtual rectified camera), px.
    depth_m : ndarray
        True depth Z along the rectified left axis, from the physical camera centre, m.
    vertical_disparity_px : ndarray
        ``v - v_right`` of the true correspondence, px (0 for an exact rectification).
    """

    disparity_px: np.ndarray
    model_disparity_px: np.ndarray
    depth_m: np.ndarray
    vertical_disparity_px: np.ndarray

    def model_gap_px(self, mask: np.ndarray | None = None) -> dict[str, float]:
        """Statistics of ``|model_disparity_px - disparity_px|`` (optionally in a mask).

        Returns
        -------
        dict
            ``median``, ``p95`` and ``max`` of the absolute gap, px, and ``max_vertical`` of
            ``|vertical_disparity_px|``; NaN when no pixel has both.
        """
        gap = np.abs(self.model_disparity_px - self.disparity_px)
        ok = np.isfinite(gap) if mask is None else np.isfinite(gap) & np.asarray(mask, bool)
        if not ok.any():
            return {k: float("nan") for k in ("median", "p95", "max", "max_vertical")}
        return {"median": float(np.median(gap[ok])), "p95": float(np.percentile(gap[ok], 95)),
                "max": float(gap[ok].max()),
                "max_vertical": float(np.abs(self.vertical_disparity_px[ok]).max())}


def rectified_truth(
    depth_raw_m: np.ndarray,
    rig: StereoRig,
    calibration: StereoCalibration,
    rectification: Rectification,
    *,
    object_ids: np.ndarray | None = None,
) -> RectifiedTruth:
    """Truth disparity and depth on the rectified left image of a rendered raw pair.

    Parameters
    ----------
    depth_raw_m : ndarray, shape (H, W)
        Truth depth Z in the physical (unrectified) left camera frame, m, NaN = no hit.
    rig : StereoRig
        The rig that rendered the pair (:func:`~uwrange.bench.truth.rig_from_truth`).
    calibration : StereoCalibration
        The calibration used to rectify (the truth one or an estimated one).
    rectification : Rectification
        :func:`~uwrange.calib.rectification.build_rectification` of ``calibration``.
    object_ids : ndarray, shape (H, W), optional
        Raw object ids (``ids.png``), to keep interpolation inside one surface.

    Returns
    -------
    RectifiedTruth

    Raises
    ------
    InputError
        If the calibration is prerectified, or the depth is not of the calibrated size.

    Notes
    -----
    For each rectified left pixel ``p = (u, v)``:

    1. ``(u_r, v_r) = map_left(p)`` is the raw pixel it samples (the remap table), and
       ``Z*`` the raw truth depth there (:func:`sample_raw_depth`).
    2. The rig's exact left ray through ``(u_r, v_r)`` (lens distortion, port, water:
       :meth:`StereoRig.world_rays`), ``o + s w``, is cut at depth ``Z*``:
       ``s = (Z* - o_z) / w_z``, giving the surface point ``P`` (physical left frame).
    3. ``X = R1 P`` in the rectified frame; the depth truth is ``Z = X_z``. The virtual
       camera lies ``Delta`` (virtual-centre shift of the calibration) behind the physical
       one along its own axis, so ``Z_v = (R1 (P + Delta e_z))_z`` and the model disparity is
       ``f B / Z_v - doffs`` with the rectified focal length ``f`` and baseline ``B``.
    4. The correspondence disparity projects ``P`` into the raw right image exactly
       (:meth:`StereoRig.project`) and rectifies that position
       (:func:`~uwrange.calib.rectification.rectify_points`): ``d = u - u_right``.

    Both are exact up to the depth sampling of step 1. They differ by what the calibration's
    model cannot represent (for a flat port with ``d, t > 0`` the viewpoint moves with the
    field angle, docs/optics.md §1.4; a wrong calibration adds its own error):
    :meth:`RectifiedTruth.model_gap_px` measures it. Disparity metrics use the
    correspondence (the matcher's error alone); depth metrics then contain the model error.
    """
    if rectification.map_left is None or calibration.prerectified:
        raise InputError("expected a calibration of raw images (with remap tables) for a "
                         "rendered sample, got a prerectified one")
    map_x, map_y = rectification.map_left
    depth = np.asarray(depth_raw_m, np.float64)
    if depth.shape != map_x.shape:
        raise InputError(f"expected a raw depth of the calibrated size {map_x.shape[1]}x"
                         f"{map_x.shape[0]}, got {depth.shape[1]}x{depth.shape[0]}")
    z_raw = sample_raw_depth(depth, map_x, map_y, object_ids=object_ids)
    shape = z_raw.shape
    disparity, model = np.full(shape, np.nan), np.full(shape, np.nan)
    depth_rect, vertical = np.full(shape, np.nan), np.full(shape, np.nan)
    ok = np.isfinite(z_raw)
    if ok.any():
        uv_raw = np.stack([map_x[ok], map_y[ok]], axis=1).astype(np.float64)
        origins, dirs, _ = rig.world_rays("left", uv_raw)
        points = origins + dirs * ((z_raw[ok] - origins[:, 2]) / dirs[:, 2])[:, None]
        R1 = np.asarray(calibration.R1, np.float64)
        x_rect = points @ R1.T
        z_virtual = x_rect[:, 2] + rectification.centre_shift_m * R1[2, 2]
        depth_rect[ok] = x_rect[:, 2]
        fb = rectification.focal_px * rectification.baseline_m
        model[ok] = fb / z_virtual - rectification.doffs_px
        uv_right = rig.project("right", points)
        seen = np.all(np.isfinite(uv_right), axis=1)
        right_rect = np.full_like(uv_right, np.nan)
        right_rect[seen] = rectify_points(uv_right[seen], calibration, "right")
        rows, cols = np.nonzero(ok)
        disparity[ok] = cols - right_rect[:, 0]
        vertical[ok] = rows - right_rect[:, 1]
    return RectifiedTruth(disparity, model, depth_rect, vertical)


# --------------------------------------------------------------------------- matching


def disparity_range_from_truth(truth_px: np.ndarray, *, ndisp: int | None = None,
                               width: int | None = None) -> tuple[int, int]:
    """Default disparity search range ``(min_disparity, num_disparities)`` of a sample.

    Parameters
    ----------
    truth_px : ndarray, shape (H, W)
        Truth disparity, px, NaN = unknown.
    ndisp : int, optional
        The dataset's own bound (Middlebury ``calib.txt`` ``ndisp``): used when given.
    width : int, optional
        Image width, px: the range is capped so that OpenCV still evaluates some columns.

    Returns
    -------
    tuple of int
        ``(0, N)`` with ``N = 16 ceil(ndisp / 16)``, or else ``N = 16 ceil((ceil(d_max) + 1)
        / 16)`` with ``d_max`` the largest truth disparity (so ``d_max`` is inside the range).

    Raises
    ------
    InputError
        If no truth disparity is finite and positive and no ``ndisp`` is given.
    """
    if ndisp is not None and ndisp > 0:
        num = 16 * math.ceil(ndisp / 16)
    else:
        finite = np.asarray(truth_px, np.float64)
        finite = finite[np.isfinite(finite) & (finite > 0)]
        if finite.size == 0:
            raise InputError("expected some finite positive truth disparity to choose the "
                             "search range, got none; pass disparity_range=(min, num)")
        num = 16 * math.ceil((math.ceil(float(finite.max())) + 1) / 16)
    if width is not None:
        num = max(16, min(num, 16 * ((width - 16) // 16)))
    return 0, int(num)
