"""Dataset accuracy for ``uwrange bench``: match every sample of a dataset and score it.

:func:`evaluate_dataset` opens a dataset (:func:`uwrange.bench.datasets.open_dataset`), rectifies
raw pairs, matches the full frame and scores the disparity (EPE, D1-all, bad-1/2/3, median
|error|) and, where depth truth or a calibration exists, the depth (MAE, RMSE, iMAE, iRMSE,
SILog) on all valid pixels, on the non-occluded pixels when the dataset says which they are,
and inside the target when the sample has a target mask. The result is a
:class:`DatasetReport` (rows per sample, means, JSON, a terminal table).

The truth on the rectified grid comes from :mod:`uwrange.bench.rectified_truth`, the plain
OpenCV reference matcher from :mod:`uwrange.bench.reference` (:func:`harness_check` shows that
the bench adds no error to what OpenCV computes). Definitions, the truth conversion and
measured numbers are in ``docs/bench-datasets.md``.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from uwrange.bench.datasets import Dataset, StereoSample, open_dataset
from uwrange.bench.rectified_truth import disparity_range_from_truth, rectified_truth
from uwrange.bench.reference import direct_opencv_sgbm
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
)
from uwrange.errors import InputError
from uwrange.io.formats import to_jsonable
from uwrange.io.images import to_gray
from uwrange.stereo.matching import MatcherConfig, match_stereo
from uwrange.stereo.ranging import depth_from_disparity
from uwrange.timing import StageTimer

__all__ = [
    "REGIONS",
    "DEFAULT_MATCHER",
    "SampleResult",
    "DatasetReport",
    "HarnessRow",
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

Progress = Callable[[int, int, str], None]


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
