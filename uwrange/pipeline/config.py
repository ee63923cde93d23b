"""Run configuration of ``uwrange measure``: frozen dataclasses, loaded and validated from YAML.

Precedence (highest first): command-line flags, the YAML run config (``--config FILE``, else
``uwrange.yaml`` in the working directory), built-in defaults. The library never looks at the
working directory itself; :func:`find_run_config` does it when the CLI asks.

Example ``uwrange.yaml``::

    calibration: water_calib.yaml      # relative paths are relative to this file
    model: models/my-deeplab.onnx      # its card is models/my-deeplab.yaml, unless:
    card: cards/my-deeplab.yaml        # a card kept apart from the model (read-only model folder)
    target_classes: [target]
    min_distance_m: 0.3
    max_distance_m: 3.0
    raytrace: true                     # triangulate through the ports when the calibration has them
    matcher:
      mode: sgbm3way                   # sgbm3way | sgbm | hh | hh4 | bm
      block_size: 5
      margin_px: 16
      lr_check: true
      adaptive_range: true             # coarse per-target disparity range (faster)
      subpixel: auto                   # true/false; auto = with a calibration that has its ports
    segmentation:
      min_area_px: 400
      largest_only: false
      refine_mask: false               # check the model's masks by the coarse disparity
      object_test: true                # a model's blob must stand out of its surroundings in depth
      min_confidence: 0.97             # a model's blob less sure than this is not reliable
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import yaml

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.errors import ConfigError

__all__ = ["MatchOptions", "SegmentOptions", "RunConfig", "load_run_config", "find_run_config",
           "RUN_CONFIG_NAME", "resolve_calibration"]

#: The run config looked for in the working directory when ``--config`` is not given.
RUN_CONFIG_NAME = "uwrange.yaml"


@dataclass(frozen=True)
class MatchOptions:
    """Matcher settings (see :class:`uwrange.stereo.matching.MatcherConfig`)."""

    mode: str = "sgbm3way"
    block_size: int = 5
    #: Context around each target's box in its crop window, px; kept above the matcher's
    #: block and the re-fit's 7 px block (why 16: docs/matching.md, "Constants").
    margin_px: int = 16
    lr_check: bool = True
    #: Per-target disparity range from a coarse 1/4-size match, and shifted crops
    #: (docs/matching.md §2b).
    adaptive_range: bool = True
    #: Re-fit the disparities that set each target's median by a full-resolution 1-D
    #: Lucas-Kanade warp (:func:`uwrange.stereo.subpixel.refine_target`): removes SGBM's
    #: pixel locking (docs/measure.md, "Sub-pixel refinement"). None (``auto`` in YAML): on
    #: when the calibration has its ports (the exact-model path, where it was better on
    #: bundled and held-out scenes), off otherwise (with an in-water pinhole calibration it
    #: was not better end to end; docs/benchmarks.md).
    subpixel: bool | None = None


@dataclass(frozen=True)
class SegmentOptions:
    """Mask post-processing: drop components under ``min_area_px``; optionally keep the largest.

    ``refine_mask``: check the model's masks against the coarse disparity
    (:func:`uwrange.pipeline.refine.refine_mask`: merge blobs on one surface, drop leaks, grow
    partial masks). A user's ``--mask``/``--roi`` is refined only when the run asks for it
    itself (:attr:`uwrange.pipeline.request.TargetSource.check_by_geometry`).

    ``object_test``: a blob of the model is a reliable target only when the stereo pair says
    it is an object (:func:`uwrange.stereo.objectness.object_evidence`: its outline is a depth
    step against its surroundings, or it stands proud of them); a user's mask, box or pixel
    is the user's word and is not tested.

    ``min_confidence``: a blob of the model whose mean target probability is under this is
    measured but not reliable (0 turns it off). It applies where it was chosen, to the model
    run on the 1/4-size rectified image (the default per-target plan); the reference routes
    that segment the full-resolution image (``--full-frame``, a variant, ``adaptive_range:
    false``) report the confidence without the floor, because the same targets read lower
    there (how 0.97 was chosen and tested: docs/objectness.md, "In measure").
    """

    min_area_px: int = 400
    largest_only: bool = False
    refine_mask: bool = False
    object_test: bool = True
    min_confidence: float = 0.97

    def __post_init__(self) -> None:
        if not 0.0 <= self.min_confidence <= 1.0:
            raise ConfigError(f"expected segmentation.min_confidence in [0, 1] (a probability), "
                              f"got {self.min_confidence!r}")


@dataclass(frozen=True)
class RunConfig:
    """Everything ``measure`` needs besides the two images.

    Attributes
    ----------
    calibration : Path or None
        Calibration file (``uwrange calibrate`` output, or a Middlebury ``calib.txt``).
    model : Path or None
        ONNX segmentation model (card next to it); None = the bundled model.
    card : Path or None
        The model's card when it is not next to the model; None = beside the model.
    target_classes : tuple of str
        Classes of the model that are targets; empty = the model's default target class.
    min_distance_m, max_distance_m : float
        Working range: sets the disparity search range and the depth gate.
    raytrace : bool
        Triangulate the targets by exact ray tracing through each port when the calibration
        has them (:attr:`uwrange.calib.model.StereoCalibration.has_ports`); off: ``Z = f B / d - Delta``
        of the rectified pair.
    matcher : MatchOptions
    segmentation : SegmentOptions
    source : str
        Where the values came from (for the record).
    """

    calibration: Path | None = None
    model: Path | None = None
    card: Path | None = None
    target_classes: tuple[str, ...] = ()
    min_distance_m: float = 0.25
    max_distance_m: float = 5.0
    raytrace: bool = True
    matcher: MatchOptions = field(default_factory=MatchOptions)
    segmentation: SegmentOptions = field(default_factory=SegmentOptions)
    source: str = "defaults"

    def __post_init__(self) -> None:
        if not (0 < self.min_distance_m < self.max_distance_m):
            raise ConfigError(f"expected 0 < min_distance_m < max_distance_m, got "
                              f"{self.min_distance_m} and {self.max_distance_m}")
        if self.max_distance_m > 1000:
            raise ConfigError(f"expected max_distance_m <= 1000 m, got {self.max_distance_m}")

    def with_overrides(self, **values: Any) -> "RunConfig":
        """A copy with the non-None values replaced (flags override the file)."""
        top = {k: v for k, v in values.items() if v is not None and k not in ("matcher", "segmentation")}
        out = replace(self, **top)
        for group in ("matcher", "segmentation"):
            sub = values.get(group) or {}
            sub = {k: v for k, v in sub.items() if v is not None}
            if sub:
                out = replace(out, **{group: replace(getattr(out, group), **sub)})
        return out


#: Options that are true, false or ``auto`` (None: decided from the calibration).
_AUTO_BOOL = {"subpixel"}


def _typed(section: str, data: dict, cls) -> Any:
    known = {f.name: f for f in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"expected keys of {section!r} in {sorted(known)}, got unknown {unknown}")
    out = {}
    for name, value in data.items():
        default = getattr(cls(), name)
        if name in _AUTO_BOOL:
            if value == "auto":
                value = None
            elif not isinstance(value, bool):
                raise ConfigError(f"expected true/false/auto for {section}.{name}, got {value!r}")
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                raise ConfigError(f"expected true/false for {section}.{name}, got {value!r}")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"expected an integer for {section}.{name}, got {value!r}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or value != value:
                raise ConfigError(f"expected a number for {section}.{name}, got {value!r}")
            value = float(value)
        elif isinstance(default, str) and not isinstance(value, str):
            raise ConfigError(f"expected a string for {section}.{name}, got {value!r}")
        out[name] = value
    return cls(**out)


def load_run_config(path: str | Path) -> RunConfig:
    """Read and validate a YAML run config.

    Relative ``calibration``, ``model`` and ``card`` paths are resolved against the file's folder.

    Raises
    ------
    ConfigError
        The file is missing, not YAML, not a mapping, has unknown keys or wrong types.
    """
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ConfigError(f"expected a run config file, {path} does not exist") from exc
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ConfigError(f"expected a readable YAML run config, could not parse {path}: "
                          f"{str(exc).splitlines()[0]}") from exc
    data = {} if data is None else data
    if not isinstance(data, dict):
        raise ConfigError(f"expected a mapping at the top of {path}, got {type(data).__name__}")
    allowed = {"calibration", "model", "card", "target_classes", "min_distance_m", "max_distance_m",
               "raytrace", "matcher", "segmentation"}
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ConfigError(f"expected keys of {path.name} in {sorted(allowed)}, got unknown {unknown}")
    values: dict[str, Any] = {"source": str(path)}
    for key in ("calibration", "model", "card"):
        if data.get(key) is not None:
            if not isinstance(data[key], str):
                raise ConfigError(f"expected a path string for {key!r} in {path}, got {data[key]!r}")
            p = Path(data[key]).expanduser()
            values[key] = p if p.is_absolute() else (path.parent / p)
    classes = data.get("target_classes")
    if classes is not None:
        if isinstance(classes, str):
            classes = [c.strip() for c in classes.split(",") if c.strip()]
        if not isinstance(classes, list) or not all(isinstance(c, str) for c in classes):
            raise ConfigError(f"expected a list of class names for 'target_classes', got {classes!r}")
        values["target_classes"] = tuple(classes)
    for key in ("min_distance_m", "max_distance_m"):
        if key in data:
            if isinstance(data[key], bool) or not isinstance(data[key], (int, float)):
                raise ConfigError(f"expected a number in metres for {key!r}, got {data[key]!r}")
            values[key] = float(data[key])
    if "raytrace" in data:
        if not isinstance(data["raytrace"], bool):
            raise ConfigError(f"expected true/false for 'raytrace', got {data['raytrace']!r}")
        values["raytrace"] = data["raytrace"]
    for key, cls in (("matcher", MatchOptions), ("segmentation", SegmentOptions)):
        if key in data:
            if not isinstance(data[key], dict):
                raise ConfigError(f"expected a mapping for {key!r}, got {data[key]!r}")
            values[key] = _typed(key, data[key], cls)
    return RunConfig(**values)


def find_run_config(explicit: str | Path | None, working_dir: str | Path) -> RunConfig:
    """The run config from ``explicit``, else ``uwrange.yaml`` in ``working_dir``, else defaults."""
    if explicit is not None:
        return load_run_config(explicit)
    candidate = Path(working_dir) / RUN_CONFIG_NAME
    return load_run_config(candidate) if candidate.is_file() else RunConfig()


def resolve_calibration(explicit: str | Path | None, config_value: str | Path | None,
                        working_dir: str | Path) -> Path:
    """The calibration file to use: the explicit one, the run config's, else the default file.

    The search order is: ``explicit`` (given by the caller), ``config_value`` (the run
    config's ``calibration:``), then ``uwrange_calib.yaml`` in ``working_dir``.

    Raises
    ------
    ConfigError
        None of them is given and the default file does not exist.
    """
    for candidate in (explicit, config_value):
        if candidate is not None:
            return Path(candidate)
    default = Path(working_dir) / DEFAULT_CALIBRATION_FILE
    if default.is_file():
        return default
    raise ConfigError(
        f"expected a calibration: pass --calib FILE, set 'calibration:' in {RUN_CONFIG_NAME}, or run "
        f"'uwrange calibrate DIR --corners 10x7 --square 22mm --medium water' here to write "
        f"{DEFAULT_CALIBRATION_FILE}")
