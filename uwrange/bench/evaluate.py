"""Dataset accuracy for ``uwrange bench``: match every sample of a dataset and score it.

:func:`evaluate_dataset` opens a dataset (:func:`uwrange.bench.datasets.open_dataset`), rectifies
raw pairs, matches the full frame and scores the disparity (EPE, D1-all, bad-1/2/3, median
|error|) and, where depth truth or a calibration exists, the depth (MAE, RMSE, iMAE, iRMSE,
SILog) on all valid pixels, on the non-occluded pixels when the dataset says which they are,
and inside the target when the sample has a target mask. The result is a
:class:`DatasetReport` (rows per sample, means, JSON, a terminal table).

The rendered layout stores truth depth on the *raw* left image; :func:`rectified_truth`
turns it into truth disparity and depth on the rectified left image (exact ray tracing
through the rig of ``truth.json``). :func:`direct_opencv_sgbm` is a reference matcher made of
plain OpenCV calls only, so a test (and :func:`harness_check`) can show that the bench adds
no error to what OpenCV computes. Definitions, the truth conversion and measured numbers are
in ``docs/bench-datasets.md``.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from uwrange.bench.datasets import Dataset, StereoSample, open_dataset
from uwrange.bench.metrics import (
    DepthMetrics,
    DisparityMetrics,
    depth_metrics,
    disparity_metrics,
)
from uwrange.bench.truth import TRUTH_FILE, rig_from_truth, truth_calibration
from uwrange.calib.file import read_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import (
    Rectification,
    build_rectification,
    map_mask_to_rectified,
    rectify_points,
)
from uwrange.errors import InputError
from uwrange.io.formats import to_jsonable
from uwrange.io.images import to_gray
from uwrange.stereo.matching import MatcherConfig, match_stereo
from uwrange.stereo.ranging import depth_from_disparity
from uwrange.synth.rig import StereoRig
from uwrange.timing import StageTimer

__all__ = [
    "REGIONS",
    "DEFAULT_MATCHER",
    "RectifiedTruth",
    "SampleResult",
    "DatasetReport",
    "HarnessRow",
    "sample_raw_depth",
    "rectified_truth",
    "disparity_range_from_truth",
    "direct_opencv_sgbm",
    "evaluate_sample",
    "evaluate_dataset",
    "harness_check",
]

#: Scored regions, in report order: all valid pixels, non-occluded pixels (when the dataset
#: has a mask), inside the target (when the sample has a target mask).
REGIONS = ("all", "nonocc", "target")

#: The bench's default matcher: OpenCV SGBM 3-way, block 5, OpenCV's own left-right check
#: (``disp12MaxDiff`` 1) and no second uwrange check, i.e. what a user of plain OpenCV gets.
#: The disparity range is chosen per sample (:func:`disparity_range_from_truth`).
DEFAULT_MATCHER = MatcherConfig(mode="sgbm3way", block_size=5, lr_check=False)

#: Largest relative jump of inverse depth inside a 2x2 raw neighbourhood that still counts as
#: one surface when the sample has no object ids (see :func:`sample_raw_depth`).
MAX_INVERSE_DEPTH_STEP = 0.02

_CV_SGBM_MODES = {"sgbm3way": cv2.STEREO_SGBM_MODE_SGBM_3WAY, "sgbm": cv2.STEREO_SGBM_MODE_SGBM,
                  "hh": cv2.STEREO_SGBM_MODE_HH, "hh4": cv2.STEREO_SGBM_MODE_HH4}

Progress = Callable[[int, int, str], None]


# --------------------------------------------------------------------------- rendered truth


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


def direct_opencv_sgbm(
    left: np.ndarray,
    right: np.ndarray,
    *,
    num_disparities: int,
    min_disparity: int = 0,
    block_size: int = 5,
    mode: str = "sgbm3way",
    p1: int | None = None,
    p2: int | None = None,
    uniqueness_ratio: int = 10,
    speckle_window_size: int = 100,
    speckle_range: int = 2,
    disp12_max_diff: int = 1,
    pre_filter_cap: int = 63,
) -> np.ndarray:
    """Reference disparity from plain OpenCV calls only (the harness check).

    Parameters
    ----------
    left, right : ndarray, shape (H, W) or (H, W, 3), uint8
        Rectified pair; colour is converted to grey with ``cv2.cvtColor``
        (:func:`uwrange.io.images.to_gray`).
    num_disparities, min_disparity, block_size : int
        ``cv2.StereoSGBM`` parameters.
    mode : str, optional
        ``sgbm3way``, ``sgbm``, ``hh`` or ``hh4``.
    p1, p2 : int, optional
        Penalties; default ``8 b^2`` and ``32 b^2`` (grey, OpenCV's recommendation).
    uniqueness_ratio, speckle_window_size, speckle_range, disp12_max_diff, pre_filter_cap : int
        ``cv2.StereoSGBM`` parameters.

    Returns
    -------
    ndarray of float32, shape (H, W)
        ``compute() / 16``, NaN where OpenCV marks the pixel invalid
        (``raw < 16 min_disparity``).

    Raises
    ------
    InputError
        If the mode is unknown, ``num_disparities`` is not a positive multiple of 16, or the
        images are not uint8 arrays of one shape.

    Notes
    -----
    Deliberately independent of :mod:`uwrange.stereo.matching` (it repeats the x16 conversion that
    :func:`uwrange.stereo.matching.fixed_point_to_px` owns), so that comparing the two shows the
    bench adds nothing to what OpenCV computes.
    """
    if mode not in _CV_SGBM_MODES:
        raise InputError(f"expected mode one of {sorted(_CV_SGBM_MODES)}, got {mode!r}")
    if num_disparities <= 0 or num_disparities % 16:
        raise InputError(f"expected num_disparities a positive multiple of 16, got "
                         f"{num_disparities}")
    images = []
    for name, image in (("left", left), ("right", right)):
        if not isinstance(image, np.ndarray) or image.dtype != np.uint8:
            raise InputError(f"expected the {name} image as a uint8 array, got "
                             f"{getattr(image, 'dtype', type(image).__name__)}")
        images.append(to_gray(image))
    if images[0].shape != images[1].shape:
        raise InputError(f"expected left and right of one shape, got {images[0].shape} and "
                         f"{images[1].shape}")
    sgbm = cv2.StereoSGBM.create(
        minDisparity=min_disparity, numDisparities=num_disparities, blockSize=block_size,
        P1=8 * block_size**2 if p1 is None else p1, P2=32 * block_size**2 if p2 is None else p2,
        disp12MaxDiff=disp12_max_diff, preFilterCap=pre_filter_cap,
        uniquenessRatio=uniqueness_ratio, speckleWindowSize=speckle_window_size,
        speckleRange=speckle_range, mode=_CV_SGBM_MODES[mode])
    raw = sgbm.compute(images[0], images[1])
    out = raw.astype(np.float32) / np.float32(16.0)
    out[raw < 16 * min_disparity] = np.nan
    return out


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SampleResult:
    """Scores of one sample.

    Attributes
    ----------
    name, layout : str
        Sample name and dataset layout.
    image_size : tuple of int
        ``(width, height)`` of the (rectified) pair, px.
    matcher : MatcherConfig
        The matcher that ran, with the disparity range used.
    disparity : dict of str to DisparityMetrics
        Per region of :data:`REGIONS` that the sample has.
    depth : dict of str to DepthMetrics
        Per region, when depth truth or a calibration is available; else empty.
    timing_ms : dict of str to float
        ``rectify`` (raw samples), ``truth`` (rendered), ``match``, ``score``, ``total``.
    truth : str
        Where the truth comes from, in words.
    model_gap_px : dict
        Rendered samples: :meth:`RectifiedTruth.model_gap_px` per region (``all``,
        ``target``), the size of the calibration model's error in px; else empty.
    """

    name: str
    layout: str
    image_size: tuple[int, int]
    matcher: MatcherConfig
    disparity: dict[str, DisparityMetrics]
    depth: dict[str, DepthMetrics]
    timing_ms: dict[str, float]
    truth: str
    model_gap_px: dict[str, dict[str, float]] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (NaN -> None)."""
        m = self.matcher
        return to_jsonable({
            "name": self.name, "layout": self.layout, "image_size": list(self.image_size),
            "matcher": {"mode": m.mode, "block_size": m.block_size,
                        "min_disparity": m.min_disparity, "num_disparities": m.num_disparities,
                        "lr_check": m.lr_check},
            "disparity": {k: v.as_dict() for k, v in self.disparity.items()},
            "depth": {k: v.as_dict() for k, v in self.depth.items()},
            "timing_ms": dict(self.timing_ms), "truth": self.truth,
            "model_gap_px": self.model_gap_px,
        })


def _mean_fields(rows: list[Any]) -> dict[str, float]:
    """Mean of every float field over rows (NaN ignored); counts summed."""
    if not rows:
        return {}
    out: dict[str, float] = {}
    for key, first in rows[0].as_dict().items():
        values = np.array([r.as_dict()[key] for r in rows], np.float64)
        if isinstance(first, int):
            out[key] = int(values.sum())
        else:
            finite = values[np.isfinite(values)]
            out[key] = float(finite.mean()) if finite.size else float("nan")
    return out


@dataclass(frozen=True)
class DatasetReport:
    """Accuracy of a matcher on one dataset.

    Attributes
    ----------
    root : str
        The dataset folder.
    layout : str
        Its layout.
    samples : tuple of SampleResult
        One row per sample, in dataset order.
    """

    root: str
    layout: str
    samples: tuple[SampleResult, ...]

    def mean_disparity(self, region: str = "all") -> dict[str, float]:
        """Per-metric mean over the samples that have ``region`` (each sample counts once).

        Returns
        -------
        dict
            Field of :class:`~uwrange.bench.metrics.DisparityMetrics` -> mean (NaN values skipped;
            ``n_valid`` and ``n_truth`` are summed); empty when no sample has the region.
        """
        return _mean_fields([s.disparity[region] for s in self.samples if region in s.disparity])

    def mean_depth(self, region: str = "all") -> dict[str, float]:
        """As :meth:`mean_disparity` for the depth metrics."""
        return _mean_fields([s.depth[region] for s in self.samples if region in s.depth])

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON types (NaN -> None): samples and means per region."""
        means = {r: {"disparity": self.mean_disparity(r), "depth": self.mean_depth(r)}
                 for r in REGIONS}
        return to_jsonable({
            "format": "uwrange-bench-datasets/1", "root": self.root, "layout": self.layout,
            "units": "disparity px; depth m; inverse depth 1/km; fractions in [0, 1]",
            "mean_over": "samples, each counted once",
            "samples": [s.to_dict() for s in self.samples],
            "mean": {r: v for r, v in means.items() if v["disparity"]},
        })

    def format_table(self) -> str:
        """A plain-text table for the terminal (fractions as percent, depth in mm).

        One line per sample and region, then the means; depth columns are ``-`` where the
        sample has no depth truth.
        """
        head = (f"{'sample':<22} {'region':<7} {'density':>7} {'EPE':>6} {'med':>6} "
                f"{'D1%':>6} {'bad1%':>6} {'bad2%':>6} {'bad3%':>6} {'MAEmm':>7} "
                f"{'RMSEmm':>7} {'iMAE':>6} {'iRMSE':>6} {'SILog':>6}")
        lines = [f"dataset {self.root} ({self.layout}, {len(self.samples)} samples)", head,
                 "-" * len(head)]

        def line(name: str, region: str, disp: dict, depth: dict) -> str:
            def num(value, scale=1.0, width=6, digits=2):
                if value is None or not np.isfinite(value):
                    return f"{'-':>{width}}"
                return f"{value * scale:>{width}.{digits}f}"

            text = (f"{name[:22]:<22} {region:<7} {num(disp.get('density'), 1, 7)} "
                    f"{num(disp.get('epe_px'))} {num(disp.get('median_abs_error_px'))} "
                    f"{num(disp.get('d1_all'), 100)} {num(disp.get('bad_1px'), 100)} "
                    f"{num(disp.get('bad_2px'), 100)} {num(disp.get('bad_3px'), 100)} ")
            text += (f"{num(depth.get('mae_m'), 1000, 7, 1)} "
                     f"{num(depth.get('rmse_m'), 1000, 7, 1)} "
                     f"{num(depth.get('imae_per_km'), 1, 6, 1)} "
                     f"{num(depth.get('irmse_per_km'), 1, 6, 1)} {num(depth.get('silog'))}")
            return text.rstrip()

        for s in self.samples:
            for region in REGIONS:
                if region in s.disparity:
                    depth = s.depth[region].as_dict() if region in s.depth else {}
                    lines.append(line(s.name, region, s.disparity[region].as_dict(), depth))
        lines.append("-" * len(head))
        for region in REGIONS:
            disp = self.mean_disparity(region)
            if disp:
                lines.append(line("mean", region, disp, self.mean_depth(region)))
        return "\n".join(lines)


# --------------------------------------------------------------------------- evaluation


def _as_calibration(calibration: StereoCalibration | str | os.PathLike | None
                    ) -> StereoCalibration | None:
    if calibration is None or isinstance(calibration, StereoCalibration):
        return calibration
    return read_calibration(calibration)


class _RectificationCache:
    """One remap table per calibration (building the radial tables takes seconds)."""

    def __init__(self) -> None:
        self._items: dict[str, tuple[StereoCalibration, Rectification]] = {}

    def get(self, key: str, make: Callable[[], StereoCalibration]
            ) -> tuple[StereoCalibration, Rectification]:
        if key not in self._items:
            calib = make()
            self._items[key] = (calib, build_rectification(calib))
        return self._items[key]


def _regions(sample_masks: dict[str, np.ndarray | None]) -> dict[str, np.ndarray | None]:
    return {"all": None, **{k: v for k, v in sample_masks.items() if v is not None}}


def evaluate_sample(
    sample: StereoSample,
    *,
    matcher: MatcherConfig | None = None,
    disparity_range: tuple[int, int] | None = None,
    calibration: StereoCalibration | None = None,
    _cache: _RectificationCache | None = None,
) -> SampleResult:
    """Match one sample full frame and score it (see :func:`evaluate_dataset`).

    Parameters
    ----------
    sample : StereoSample
        From :func:`uwrange.bench.datasets.open_dataset`.
    matcher : MatcherConfig, optional
        Matcher options; :data:`DEFAULT_MATCHER` when None.
    disparity_range : tuple of int, optional
        ``(min_disparity, num_disparities)``; None chooses it per sample
        (:func:`disparity_range_from_truth`).
    calibration : StereoCalibration, optional
        Rendered samples only: rectify with this instead of the rig's true calibration.

    Returns
    -------
    SampleResult

    Raises
    ------
    InputError
        A calibration given for a sample that is already rectified, images not of the
        calibration's size, or no truth to choose the disparity range from.
    DatasetError
        A rendered sample whose ``truth.json`` has no usable rig.
    """
    cache = _cache or _RectificationCache()
    timer = StageTimer()
    layout = sample.meta.get("layout", "")
    left, right = sample.left, sample.right
    target = sample.target_mask
    depth_truth = sample.depth_gt
    gap: dict[str, dict[str, float]] = {}
    if layout == "rendered":
        with timer.stage("rectify"):
            truth_file = sample.meta.get("files", {}).get("truth", TRUTH_FILE)
            rig = rig_from_truth(sample.meta.get("truth", {}), source=str(truth_file))
            if calibration is not None:
                calib, rect = cache.get(f"user:{id(calibration)}", lambda: calibration)
                how = f"calibration {calibration.source or 'given'}"
            else:
                key = json.dumps(rig.to_dict(), sort_keys=True)
                calib, rect = cache.get(key, lambda: truth_calibration(rig))
                how = f"true calibration (model {calib.refraction_model})"
            left, right = rect.rectify_pair(left, right)
            if target is not None:
                target = map_mask_to_rectified(target, rect)
        with timer.stage("truth"):
            truth = rectified_truth(sample.depth_gt, rig, calib, rect,
                                    object_ids=sample.meta.get("object_ids"))
        disparity_truth, depth_truth = truth.disparity_px, truth.depth_m
        gap = {"all": truth.model_gap_px()}
        if target is not None:
            gap["target"] = truth.model_gap_px(target)
        source = (f"depth.png traced through the rig of truth.json into the pair rectified "
                  f"with its {how}: correspondence disparity, rectified depth")
        geometry = rect.geometry
    else:
        if calibration is not None:
            raise InputError(f"expected a calibration only for raw (rendered) samples, got one "
                             f"for {sample.name!r} in the {layout} layout, which is already "
                             "rectified; leave calibration out")
        if sample.disparity_gt is None:
            raise InputError(f"expected truth disparity for sample {sample.name!r}, got none "
                             f"(files: {sorted(sample.meta.get('files', {}))})")
        disparity_truth = sample.disparity_gt
        geometry = None
        if sample.calibration is not None:
            geometry = build_rectification(sample.calibration).geometry
            if depth_truth is None:
                depth_truth = depth_from_disparity(
                    disparity_truth, focal_px=geometry.focal_px, baseline_m=geometry.baseline_m,
                    doffs_px=geometry.doffs_px, centre_shift_m=geometry.centre_shift_m)
        source = f"{layout} truth disparity as stored"
    config = matcher or DEFAULT_MATCHER
    low, num = disparity_range or disparity_range_from_truth(
        disparity_truth, ndisp=sample.meta.get("ndisp"), width=left.shape[1])
    config = replace(config, min_disparity=low, num_disparities=num)
    with timer.stage("match"):
        estimate = match_stereo(to_gray(left), to_gray(right), config).disparity_px
    with timer.stage("score"):
        regions = _regions({"nonocc": sample.nonoccluded_mask if layout != "rendered" else None,
                            "target": target})
        disparity = {k: disparity_metrics(estimate, disparity_truth, mask=m)
                     for k, m in regions.items()}
        depth: dict[str, DepthMetrics] = {}
        if geometry is not None and depth_truth is not None:
            depth_estimate = depth_from_disparity(
                estimate, focal_px=geometry.focal_px, baseline_m=geometry.baseline_m,
                doffs_px=geometry.doffs_px, centre_shift_m=geometry.centre_shift_m)
            depth = {k: depth_metrics(depth_estimate, depth_truth, mask=m)
                     for k, m in regions.items()}
    return SampleResult(sample.name, layout, (left.shape[1], left.shape[0]), config, disparity,
                        depth, timer.timing_ms, source, gap)


def _open(path_or_dataset: Dataset | str | os.PathLike) -> Dataset:
    if isinstance(path_or_dataset, Dataset):
        return path_or_dataset
    return open_dataset(path_or_dataset)


def evaluate_dataset(
    path_or_dataset: Dataset | str | os.PathLike,
    *,
    matcher: MatcherConfig | None = None,
    disparity_range: tuple[int, int] | None = None,
    calibration: StereoCalibration | str | os.PathLike | None = None,
    progress: Progress | None = None,
) -> DatasetReport:
    """Match every sample of a dataset on the full frame and score it against its truth.

    Parameters
    ----------
    path_or_dataset : Dataset or str or path-like
        An opened dataset or a folder in a layout of :data:`uwrange.bench.datasets.LAYOUTS`.
    matcher : MatcherConfig, optional
        Matcher options (:data:`DEFAULT_MATCHER`: SGBM 3-way, block 5). Its disparity range
        is replaced per sample unless ``disparity_range`` is given.
    disparity_range : tuple of int, optional
        ``(min_disparity, num_disparities)`` for every sample. None: ``(0, ndisp)`` where the
        dataset gives ``ndisp``, else from the largest truth disparity rounded up to 16
        (:func:`disparity_range_from_truth`).
    calibration : StereoCalibration or path, optional
        Rendered (raw) datasets only: rectify with this calibration (e.g. one estimated by
        ``uwrange calibrate``) instead of the true calibration of the rig in ``truth.json``
        (model ``none`` in air; ``radial`` with the virtual-centre shift in water).
    progress : callable, optional
        Called as ``progress(done, total, name)`` after each sample.

    Returns
    -------
    DatasetReport

    Raises
    ------
    DatasetError
        A missing folder, an unknown layout or a missing / unreadable file (the message names
        it), from :func:`uwrange.bench.datasets.open_dataset` and the sample loaders.
    InputError
        A calibration for a dataset that is already rectified, or a sample without truth.
    CalibrationFileError
        An unreadable calibration file.

    Notes
    -----
    Scored regions (:data:`REGIONS`): ``all`` valid truth pixels, ``nonocc`` (dataset's
    non-occluded mask), ``target`` (the sample's target mask, mapped into the rectified
    frame for raw samples). Metric definitions: ``docs/metrics.md``; holes in the estimate are
    reported as ``density``, not counted as errors. Depth metrics need depth truth (rendered)
    or a calibration (Middlebury 2014, KITTI: ``Z = f B / (d + doffs)`` for both truth and
    estimate). The truth conversion of rendered samples: :func:`rectified_truth`.
    """
    dataset = _open(path_or_dataset)
    calib = _as_calibration(calibration)
    if calib is not None and dataset.layout != "rendered":
        raise InputError(f"expected a calibration only for a rendered (raw) dataset, got one "
                         f"for the {dataset.layout} layout at {dataset.root}, whose pairs are "
                         "already rectified; leave calibration out")
    cache = _RectificationCache()
    rows = []
    for k, sample in enumerate(dataset, start=1):
        rows.append(evaluate_sample(sample, matcher=matcher, disparity_range=disparity_range,
                                    calibration=calib, _cache=cache))
        if progress is not None:
            progress(k, len(dataset), sample.name)
    return DatasetReport(str(dataset.root), dataset.layout, tuple(rows))


# --------------------------------------------------------------------------- harness check


@dataclass(frozen=True)
class HarnessRow:
    """The bench's SGBM against a direct OpenCV run with the same parameters, one sample.

    Attributes
    ----------
    name : str
    bench_median_px, direct_median_px : float
        Median |disparity error| on all valid truth pixels.
    bench_bad_2px, direct_bad_2px : float
        Fraction of valid pixels with |error| > 2 px.
    max_abs_difference_px : float
        Largest |bench - direct| disparity where both are valid (0 when identical).
    same_valid_pixels : bool
        Both marked exactly the same pixels invalid.
    """

    name: str
    bench_median_px: float
    direct_median_px: float
    bench_bad_2px: float
    direct_bad_2px: float
    max_abs_difference_px: float
    same_valid_pixels: bool


def harness_check(
    path_or_dataset: Dataset | str | os.PathLike,
    *,
    matcher: MatcherConfig | None = None,
    names: Iterable[str] | None = None,
) -> list[HarnessRow]:
    """Run the bench and :func:`direct_opencv_sgbm` on prerectified samples and compare.

    Parameters
    ----------
    path_or_dataset : Dataset or str or path-like
        A dataset whose pairs are already rectified (not the rendered layout).
    matcher : MatcherConfig, optional
        SGBM options (:data:`DEFAULT_MATCHER`); must have ``lr_check`` off, the direct run has
        only OpenCV's own check.
    names : iterable of str, optional
        Samples to check (all by default).

    Returns
    -------
    list of HarnessRow

    Raises
    ------
    InputError
        For the rendered layout, a BM matcher or ``lr_check`` on.

    Notes
    -----
    The direct side scores with plain NumPy (``median(|d - d*|)``, ``mean(|d - d*| > 2)``
    over pixels where both are finite and ``d* > 0``), not with :mod:`uwrange.bench.metrics`.
    """
    dataset = _open(path_or_dataset)
    config = matcher or DEFAULT_MATCHER
    if dataset.layout == "rendered" or config.mode == "bm" or config.lr_check:
        raise InputError(f"expected a prerectified dataset and an SGBM matcher without "
                         f"lr_check, got layout {dataset.layout}, mode {config.mode}, "
                         f"lr_check {config.lr_check}")
    wanted = set(dataset.names if names is None else names)
    rows = []
    for sample in dataset:
        if sample.name not in wanted:
            continue
        result = evaluate_sample(sample, matcher=config)
        m = result.matcher
        bench = match_stereo(to_gray(sample.left), to_gray(sample.right), m).disparity_px
        direct = direct_opencv_sgbm(
            sample.left, sample.right, num_disparities=m.num_disparities,
            min_disparity=m.min_disparity, block_size=m.block_size, mode=m.mode,
            p1=m.penalties(1)[0], p2=m.penalties(1)[1], uniqueness_ratio=m.uniqueness_ratio,
            speckle_window_size=m.speckle_window_size, speckle_range=m.speckle_range_px,
            disp12_max_diff=m.disp12_max_diff, pre_filter_cap=m.pre_filter_cap)
        truth = np.asarray(sample.disparity_gt, np.float64)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(direct) & np.isfinite(truth) & (truth > 0)
        err = np.abs(direct[ok] - truth[ok])
        both = np.isfinite(bench) & np.isfinite(direct)
        diff = float(np.max(np.abs(bench[both] - direct[both]))) if both.any() else float("nan")
        metrics = result.disparity["all"]
        rows.append(HarnessRow(sample.name, metrics.median_abs_error_px, float(np.median(err)),
                               metrics.bad_2px, float(np.mean(err > 2.0)), diff,
                               bool(np.array_equal(np.isfinite(bench), np.isfinite(direct)))))
    return rows
