"""The model card: how to feed a segmentation model and read its output (YAML beside the ONNX file).
"""

from __future__ import annotations

import math

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from uwrange.errors import InputError, ModelError
from uwrange.io.atomic import atomic_write

__all__ = ['CARD_FORMAT', 'CARD_FORMAT_VERSION', 'ModelCard', 'load_model_card', 'write_model_card', 'card_path_for']

CARD_FORMAT = "uwrange-model-card"
CARD_FORMAT_VERSION = 1

_LAYOUTS = ("NCHW", "NHWC")
_COLOR_ORDERS = ("rgb", "bgr")
_OUTPUT_KINDS = ("logits", "labels")
_DTYPES = {"float32": ("tensor(float)", np.float32), "uint8": ("tensor(uint8)", np.uint8)}
_UPSAMPLES = ("nearest", "bilinear")
_CARD_HELP = "see docs/segmentation.md for the model card format"


# --------------------------------------------------------------------------- model card


#: Largest model input side, px: a network input is a few hundred px; 8192 px a side as float32
#: RGB is already 800 MB (a card asking for 100000 px would allocate 120 GB).
MAX_INPUT_SIDE_PX = 8192

@dataclass(frozen=True)
class ModelCard:
    """What a segmentation model expects and returns (the parsed model card).

    Attributes
    ----------
    input_name : str
        Name of the ONNX graph input that takes the image.
    input_size : tuple of int
        Model input size ``(width, height)`` in pixels; images are resized to it.
    layout : {"NCHW", "NHWC"}
        Memory layout of the input tensor (and of logits output).
    color_order : {"rgb", "bgr"}
        Channel order the model was trained with.
    mean, std : tuple of float
        Per-channel normalisation on the 0-255 scale, in the model's colour order:
        ``x' = (x - mean) / std``.
    output_kind : {"logits", "labels"}
        ``logits``: per-class scores ``(1, C, h, w)`` (NCHW) or ``(1, h, w, C)`` (NHWC);
        ``labels``: an integer label map ``(1, h, w)`` or ``(h, w)``.
    output_name : str or None
        Name of the graph output to read; ``None`` takes the first output.
    dtype : {"float32", "uint8"}
        Input tensor element type; ``uint8`` inputs are fed raw (no normalisation).
    model_file : str or None
        The model file name, relative to the card's folder (used by :meth:`Segmenter.from_card`).
    min_blob_margin : float
        ``output.min_blob_margin`` (logits models only; 0 = off): a connected blob of the
        requested classes is dropped when its mean score margin (target logit minus the best
        other logit, a log-odds for two classes) is below this. Weak blobs are the typical
        false positives (a rock, a box); the bundled model's value is chosen on its
        validation splits (``docs/model-card.md``).
    classes : tuple of str
        Class names, index = label value.
    info : dict
        Free fields (training data, validation IoU, speed, size, license, ...).
    source : str
        Where the card came from (a path, or ``"<dict>"``), for error messages.
    """

    input_name: str
    input_size: tuple[int, int]
    layout: str
    color_order: str
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    output_kind: str
    classes: tuple[str, ...]
    output_name: str | None = None
    dtype: str = "float32"
    model_file: str | None = None
    min_blob_margin: float = 0.0
    info: Mapping[str, Any] = field(default_factory=dict)
    source: str = "<dict>"

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, source: str = "<dict>") -> ModelCard:
        """Build and validate a card from its YAML mapping.

        Parameters
        ----------
        data : mapping
            The parsed YAML (see ``docs/segmentation.md``).
        source : str, optional
            Where the mapping came from, used in error messages.

        Returns
        -------
        ModelCard

        Raises
        ------
        ModelError
            A required field is missing or has an invalid value (the message names it).
        """
        if not isinstance(data, Mapping):
            raise ModelError(
                f"model card {source}: expected a YAML mapping, got {type(data).__name__}; "
                f"{_CARD_HELP}"
            )
        inp = _section(data, "input", source)
        out = _section(data, "output", source)
        size = _field(inp, "input.size", source)
        if (
            not isinstance(size, Sequence)
            or len(size) != 2
            or not all(isinstance(v, int) and 0 < v <= MAX_INPUT_SIDE_PX for v in size)
        ):
            raise ModelError(
                f"model card {source}: expected input.size [width, height] of integers in 1.."
                f"{MAX_INPUT_SIDE_PX}, got {size!r}"
            )
        dtype = str(inp.get("dtype", "float32"))
        _choice(dtype, tuple(_DTYPES), "input.dtype", source)
        mean, std = _normalisation(inp, dtype, source)
        classes = _field(data, "classes", source)
        if (
            not isinstance(classes, Sequence)
            or isinstance(classes, str)
            or len(classes) < 2
            or not all(isinstance(c, str) and c for c in classes)
            or len(set(classes)) != len(classes)
        ):
            raise ModelError(
                f"model card {source}: expected classes as a list of at least 2 distinct "
                f"names, got {classes!r}"
            )
        output_name = out.get("name")
        min_blob_margin = out.get("min_blob_margin", 0.0)
        if isinstance(min_blob_margin, bool) or not isinstance(min_blob_margin, (int, float)) \
                or not 0.0 <= float(min_blob_margin) < float("inf"):
            raise ModelError(f"model card {source}: expected output.min_blob_margin as a number >= 0, "
                             f"got {min_blob_margin!r}")
        if min_blob_margin and out.get("kind") != "logits":
            raise ModelError(f"model card {source}: output.min_blob_margin needs output.kind logits "
                             f"(a label map has no scores), got kind {out.get('kind')!r}")
        known = {"format", "format_version", "model", "input", "output", "classes"}
        return cls(
            input_name=str(_field(inp, "input.name", source)),
            input_size=(int(size[0]), int(size[1])),
            layout=_choice(str(_field(inp, "input.layout", source)), _LAYOUTS, "input.layout", source),
            color_order=_choice(
                str(_field(inp, "input.color_order", source)).lower(),
                _COLOR_ORDERS,
                "input.color_order",
                source,
            ),
            mean=mean,
            std=std,
            dtype=dtype,
            output_kind=_choice(
                str(_field(out, "output.kind", source)), _OUTPUT_KINDS, "output.kind", source
            ),
            output_name=None if output_name is None else str(output_name),
            min_blob_margin=float(min_blob_margin),
            classes=tuple(classes),
            model_file=None if data.get("model") is None else str(data["model"]),
            info={k: v for k, v in data.items() if k not in known},
            source=source,
        )

    def to_dict(self) -> dict[str, Any]:
        """The card as a YAML-ready mapping (the inverse of :meth:`from_dict`)."""
        inp: dict[str, Any] = {
            "name": self.input_name,
            "size": list(self.input_size),
            "layout": self.layout,
            "color_order": self.color_order,
            "dtype": self.dtype,
        }
        if self.dtype == "float32":
            inp["normalization"] = {"mean": list(self.mean), "std": list(self.std)}
        out: dict[str, Any] = {"kind": self.output_kind}
        if self.output_name is not None:
            out["name"] = self.output_name
        if self.min_blob_margin:
            out["min_blob_margin"] = self.min_blob_margin
        head: dict[str, Any] = {"format": CARD_FORMAT, "format_version": CARD_FORMAT_VERSION}
        if self.model_file is not None:
            head["model"] = self.model_file
        return {
            **head,
            "input": inp,
            "output": out,
            "classes": list(self.classes),
            **dict(self.info),
        }

    def class_ids(self, classes: str | Sequence[str]) -> tuple[int, ...]:
        """Label values of the named classes.

        Parameters
        ----------
        classes : str or sequence of str
            One class name, a comma-separated list, or a sequence of names.

        Returns
        -------
        tuple of int
            The label value of each class, in the order given.

        Raises
        ------
        InputError
            No class given, or a name is not in the card (the message lists the classes).
        """
        names = [c.strip() for c in classes.split(",")] if isinstance(classes, str) else list(classes)
        names = [n for n in names if n]
        if not names:
            raise InputError(
                f"expected at least one target class, got none; available: {', '.join(self.classes)}"
            )
        unknown = [n for n in names if n not in self.classes]
        if unknown:
            raise InputError(
                f"unknown class {unknown[0]!r} for model card {self.source}: expected one of "
                f"{', '.join(self.classes)}"
            )
        return tuple(self.classes.index(n) for n in names)


def _section(data: Mapping[str, Any], key: str, source: str) -> Mapping[str, Any]:
    value = _field(data, key, source)
    if not isinstance(value, Mapping):
        raise ModelError(
            f"model card {source}: expected field {key!r} to be a mapping, got {value!r}; "
            f"{_CARD_HELP}"
        )
    return value


def _field(data: Mapping[str, Any], dotted: str, source: str) -> Any:
    key = dotted.rsplit(".", 1)[-1]
    if key not in data or data[key] is None:
        raise ModelError(f"model card {source}: missing field {dotted!r}; {_CARD_HELP}")
    return data[key]


def _choice(value: str, allowed: tuple[str, ...], name: str, source: str) -> str:
    if value not in allowed:
        raise ModelError(
            f"model card {source}: expected {name} one of {', '.join(allowed)}, got {value!r}"
        )
    return value


def _normalisation(
    inp: Mapping[str, Any], dtype: str, source: str
) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Per-channel (mean, std) on the 0-255 scale from ``mean/std`` or ``scale/offset``."""
    if dtype == "uint8":
        return (0.0, 0.0, 0.0), (1.0, 1.0, 1.0)
    norm = _section(inp, "input.normalization", source)

    def triple(name: str) -> tuple[float, float, float]:
        value = _field(norm, f"input.normalization.{name}", source)
        values = [value] * 3 if isinstance(value, (int, float)) else value
        if not isinstance(values, Sequence) or len(values) != 3:
            raise ModelError(
                f"model card {source}: expected input.normalization.{name} as one number or "
                f"3 numbers, got {value!r}"
            )
        try:
            out = tuple(float(v) for v in values)
        except (TypeError, ValueError) as exc:
            raise ModelError(
                f"model card {source}: expected numbers in input.normalization.{name}, got {value!r}"
            ) from exc
        if not all(math.isfinite(v) for v in out):
            raise ModelError(f"model card {source}: expected finite numbers in "
                             f"input.normalization.{name}, got {value!r}")
        return out  # type: ignore[return-value]

    if "mean" in norm or "std" in norm:
        mean, std = triple("mean"), triple("std")
    else:
        # x' = x * scale + offset  <=>  x' = (x - mean) / std with std = 1/scale, mean = -offset/scale
        scale, offset = triple("scale"), triple("offset")
        if any(s == 0 for s in scale):
            raise ModelError(f"model card {source}: expected non-zero normalization.scale, got {scale}")
        std = tuple(1.0 / s for s in scale)  # type: ignore[assignment]
        mean = tuple(-o / s for o, s in zip(offset, scale))  # type: ignore[assignment]
    if any(s <= 0 for s in std):
        raise ModelError(f"model card {source}: expected positive normalization std, got {std}")
    return mean, std


def card_path_for(model_path: str | Path, card_path: str | Path | None = None) -> Path:
    """The card of a model: ``card_path`` when given, else the model path with suffix ``.yaml``.

    An explicit card lets a model live in a read-only folder (a package, a shared mount) while
    its card, e.g. with a re-tuned ``min_blob_margin``, lives elsewhere (``--card``).

    Parameters
    ----------
    model_path : str or Path
        The ONNX model file.
    card_path : str or Path, optional
        An explicit card file (``--card``, the run config's ``card:``).

    Returns
    -------
    Path
    """
    return Path(card_path) if card_path is not None else Path(model_path).with_suffix(".yaml")


def load_model_card(path: str | Path) -> ModelCard:
    """Read and validate a model card YAML file.

    Parameters
    ----------
    path : str or Path
        The card file.

    Returns
    -------
    ModelCard

    Raises
    ------
    ModelError
        The file is missing, is not valid YAML, or a field is missing or invalid.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelError(
            f"model card not found: expected a YAML file at {path} (next to the model, same "
            f"name with .yaml, or name it with --card); {_CARD_HELP}"
        )
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ModelError(f"model card {path}: expected readable YAML, got {exc}".splitlines()[0]) from exc
    return ModelCard.from_dict(data, source=str(path))


def write_model_card(card: ModelCard, path: str | Path) -> Path:
    """Write a card as UTF-8 YAML atomically (:func:`~uwrange.io.atomic.atomic_write`).

    Parameters
    ----------
    card : ModelCard
        The card.
    path : str or Path
        Destination file.

    Returns
    -------
    Path
        The written path.

    Raises
    ------
    InputError
        If the file cannot be written.
    """
    path = Path(path)
    text = yaml.safe_dump(card.to_dict(), sort_keys=False, default_flow_style=None, width=100)
    with atomic_write(path) as handle:
        handle.write(text.encode("utf-8"))
    return path
