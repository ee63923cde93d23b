"""The self-describing measurement: a pair's result with everything needed to present it.

:class:`Measurement` bundles the :class:`~uwrange.pipeline.pair_result.PairResult` with its inputs, the
run configuration, the calibration, the model and every timing (set-up, per-pair stages and
writing), so that the JSON document, the text summary and the output files
(:mod:`uwrange.pipeline.report`) are built from it alone.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, replace
from pathlib import Path

from uwrange.calib.model import StereoCalibration
from uwrange.errors import NoTargetError
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.pair_result import PairResult
from uwrange.pipeline.request import MeasureRequest, SourceKind, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.run import measure as measure_pair_files

__all__ = ["Measurement", "measure_files", "describe"]


@dataclass(frozen=True)
class Measurement:
    """One measured pair and everything that describes it.

    Attributes
    ----------
    result : PairResult
        Targets, disparity, masks and per-stage timings (rectified left frame).
    left, right : str
        Where the images came from (paths as given).
    request : MeasureRequest
        What was asked: where the targets came from, the variant, the point, the full frame
        (also as the properties ``source``, ``variant`` and ``full_frame``).
    calibration : StereoCalibration
    calibration_path : Path or None
        The file it was read from (None when passed in memory).
    config : RunConfig
        Working range, matcher and segmentation options.
    model_path : Path or None
        The ONNX model, when the request used it.
    target_classes : tuple of str
        The classes asked for.
    setup_ms : float
        One-time set-up: calibration maps and model session (not per-pair work).
    write_ms : float or None
        Time spent writing the output folder, once written.
    output_dir : Path or None
        The output folder, once written.
    """

    result: PairResult
    left: str
    right: str
    request: MeasureRequest
    calibration: StereoCalibration
    calibration_path: Path | None
    config: RunConfig
    model_path: Path | None
    target_classes: tuple[str, ...]
    setup_ms: float
    write_ms: float | None = None
    output_dir: Path | None = None

    @property
    def source(self) -> TargetSource:
        return self.request.source

    @property
    def variant(self) -> str:
        return self.request.variant

    @property
    def full_frame(self) -> bool:
        return self.request.full_frame

    @property
    def timing_ms(self) -> dict[str, float]:
        """Per-pair stages, plus ``write`` once written; ``total`` is their sum (set-up apart)."""
        timing = dict(self.result.timing_ms)
        if self.write_ms is not None:
            timing["write"] = self.write_ms
            timing["total"] = timing.get("total", 0.0) + self.write_ms
        return timing

    def no_target_error(self) -> NoTargetError | None:
        """The error to report when nothing was found (None when there is a target or a point)."""
        if self.result.point is not None:
            return None
        targets = self.result.targets
        if targets:
            if any(t.valid_px for t in targets):
                return None
            lo, hi = self.config.min_distance_m, self.config.max_distance_m
            reasons = "; ".join(dict.fromkeys(t.reason for t in targets if t.reason))
            return NoTargetError(
                f"no target could be measured: {len(targets)} found, none with a valid "
                f"disparity ({reasons}); if they are nearer than {lo:g} m or farther than "
                f"{hi:g} m, set --min-distance/--max-distance to their distance, else check "
                "that the images are a left-right pair of this calibration")
        if self.source.kind is SourceKind.MODEL:
            return NoTargetError(f"no target of class {', '.join(self.target_classes)} found")
        min_area = self.config.segmentation.min_area_px
        if self.source.kind is SourceKind.BOX:
            _, _, bw, bh = self.source.box_xywh
            if bw * bh < min_area:
                return NoTargetError(
                    f"expected an --roi of at least {min_area} px (segmentation.min_area_px), "
                    f"got {bw}x{bh} = {bw * bh} px; draw a larger box")
        return NoTargetError(f"no target pixels in the --{self.source.kind} after rectification "
                             f"(none left in the rectified image, or every blob under "
                             f"{min_area} px)")

    def written(self, output_dir: Path, write_ms: float) -> Measurement:
        """This measurement, with its output folder and writing time recorded."""
        return replace(self, output_dir=Path(output_dir), write_ms=write_ms)


def measure_files(left: str | Path, right: str | Path, pipeline: Pipeline,
                  request: MeasureRequest = MeasureRequest()) -> Measurement:
    """Load a pair from files, measure it with ``pipeline`` and describe the result.

    See :func:`uwrange.pipeline.run.measure`; the model session (when the request uses it)
    is built before the pair is timed, and its cost is in ``setup_ms``.
    """
    if request.uses_model:
        _ = pipeline.segmenter  # set-up, not per-pair work
    result = measure_pair_files(left, right, pipeline, request)
    if _same_file(left, right):
        result = replace(result, warnings=(*result.warnings, (
            f"left and right are the same image ({left}): every disparity is 0, so no depth "
            "can be right; pass the right camera's image")))
    return describe(result, pipeline, left=left, right=right, request=request)


def _same_file(left: str | Path, right: str | Path) -> bool:
    """True if both names are one file, or two files of identical bytes."""
    try:
        if os.path.samefile(left, right):
            return True
        if os.path.getsize(left) != os.path.getsize(right):
            return False
        return Path(left).read_bytes() == Path(right).read_bytes()
    except OSError:
        return False


def describe(result: PairResult, pipeline: Pipeline, *, left: str | Path, right: str | Path,
             request: MeasureRequest = MeasureRequest()) -> Measurement:
    """The :class:`Measurement` of a pair measured with ``pipeline`` (e.g. by
    :meth:`Pipeline.measure_pair` on arrays from a video): ``left``/``right`` say where the
    images came from (paths, or the video files)."""
    return Measurement(
        result=result, left=str(left), right=str(right), request=request,
        calibration=pipeline.calibration, calibration_path=pipeline.calibration_path,
        config=pipeline.config, model_path=pipeline.model_path if request.uses_model else None,
        target_classes=pipeline.target_classes(), setup_ms=pipeline.setup_ms)
