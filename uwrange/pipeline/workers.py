"""What a worker measures: one frame of a sequence, with a pipeline built once per process.

Shared by the in-process runner, the worker processes of ``--jobs`` and the Dask workers
(:mod:`uwrange.pipeline.sequence`, :mod:`uwrange.pipeline.distributed`): the picklable
:class:`PipelineSpec` each worker builds its :class:`~uwrange.pipeline.run.Pipeline` from
(once, :func:`pipeline_for`), the per-pair :class:`MeasureOptions`, and
:func:`measure_frame`, which turns a :class:`~uwrange.io.sources.Frame` into a
:class:`SequenceResult`.
"""

from __future__ import annotations

import hashlib
import pickle
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from uwrange.calib.model import StereoCalibration
from uwrange.errors import UwrangeError
from uwrange.io.sources import Frame
from uwrange.pipeline.carry import FrameCarry
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.report import result_document, write_measure_outputs
from uwrange.pipeline.result import Measurement, describe
from dataclasses import replace

from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline
from uwrange.timing import StageTimer

__all__ = ["MeasureOptions", "PipelineSpec", "SequenceResult", "measure_frame", "pipeline_for"]


@dataclass(frozen=True)
class PipelineSpec:
    """What a worker needs to build its own :class:`Pipeline` (picklable).

    Attributes
    ----------
    calibration : StereoCalibration or Path
    config : RunConfig
    needs_model : bool
        Build the model session at set-up (not on the first frame).
    """

    calibration: StereoCalibration | Path
    config: RunConfig
    needs_model: bool = False

    @classmethod
    def of(cls, pipeline: Pipeline, *, needs_model: bool = False) -> PipelineSpec:
        """The spec that rebuilds ``pipeline`` (its calibration file when it has one)."""
        return cls(pipeline.calibration_path or pipeline.calibration, pipeline.config, needs_model)

    @property
    def token(self) -> str:
        """A key that is equal for equal specs (to cache one pipeline per worker process)."""
        return hashlib.sha1(pickle.dumps(self)).hexdigest()

    def build(self) -> Pipeline:
        pipeline = Pipeline(self.calibration, self.config)
        if self.needs_model:
            _ = pipeline.segmenter  # set-up, not per-frame work
        return pipeline


#: One pipeline per spec in each worker process (processes and Dask workers alike).
_PIPELINES: dict[str, Pipeline] = {}


def pipeline_for(spec: PipelineSpec) -> Pipeline:
    """This process's pipeline for ``spec``, built on first use (calibration, maps, model)."""
    key = spec.token
    if key not in _PIPELINES:
        _PIPELINES[key] = spec.build()
    return _PIPELINES[key]


@dataclass(frozen=True)
class MeasureOptions:
    """Per-pair work of a sequence: the request measured on every pair, and where to write.

    ``frames_dir``: write each pair's output folder (:func:`write_measure_outputs`) as
    ``frames_dir/frame_NNNNNN`` (``--save-frames``).
    """

    request: MeasureRequest = MeasureRequest()
    frames_dir: Path | None = None

    @property
    def uses_model(self) -> bool:
        return self.request.uses_model


@dataclass(frozen=True)
class SequenceResult:
    """One pair of a sequence.

    Attributes
    ----------
    frame : int
        Frame index in the full sequence.
    time_s : float or None
        Video time of the frame.
    left, right : str
        Where the pair came from (image files, or the video file(s)).
    document : dict or None
        The single-pair JSON document (``docs/measure.md``) plus ``frame`` and ``time_s``;
        with smoothing each target also has ``depth_smoothed_m``, ``depth_smoothed_sigma_m``
        and ``track``, and the document has ``tracks``. None when the pair failed.
    measurement : Measurement or None
        The full result, when measured in this process (``jobs=1``).
    error : UwrangeError or None
        Why the pair could not be read or measured (its message names the frame).
    """

    frame: int
    time_s: float | None
    left: str
    right: str
    document: dict[str, Any] | None = None
    measurement: Measurement | None = None
    error: UwrangeError | None = None

    @property
    def targets(self) -> list[dict[str, Any]]:
        """The targets of the document (empty when the pair failed)."""
        return [] if self.document is None else self.document["targets"]


def measure_frame(pipeline: Pipeline, frame: Frame, options: MeasureOptions, *,
                  keep_measurement: bool = True, carry: FrameCarry | None = None
                  ) -> SequenceResult:
    """Measure one frame of a sequence; bad input becomes the result's ``error``.

    ``carry``: the stream's carry-over (:mod:`uwrange.pipeline.carry`), in-process streams
    only. Raises only on bugs: every :class:`UwrangeError` is caught and reported with the
    frame index and its files.
    """
    try:
        timer = StageTimer()
        request = options.request
        result = pipeline.measure_pair(frame.left, frame.right, request, timer=timer,
                                       carry=carry)
        if request.compare_full:
            result = replace(result, full_frame=pipeline.measure_full_frame(
                frame.left, frame.right, result.target_masks))
        m = describe(result, pipeline, left=frame.left_label, right=frame.right_label,
                     request=request)
        if options.frames_dir is not None:
            m = write_measure_outputs(m, Path(options.frames_dir) / f"frame_{frame.index:06d}")
    except UwrangeError as exc:
        error = type(exc)(f"frame {frame.index} ({frame.left_label}): {exc}")
        return SequenceResult(frame.index, frame.time_s, frame.left_label, frame.right_label,
                              error=error)
    doc = result_document(m)
    doc["frame"], doc["time_s"] = frame.index, frame.time_s
    return SequenceResult(frame.index, frame.time_s, frame.left_label, frame.right_label,
                          document=doc, measurement=m if keep_measurement else None)
