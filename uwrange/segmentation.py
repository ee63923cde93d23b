"""ONNX semantic segmenter: model card, onnxruntime session, mask post-processing, targets.

A segmentation model is an ONNX file plus a **model card** (YAML, by default next to the
model with the suffix ``.yaml``) that says how to feed it and how to read its output: input
name, input size ``(width, height)``, layout (``NCHW``/``NHWC``), colour order, normalisation,
output kind (logits or label map) and class names. The card is checked against the ONNX graph
when the session is opened, so a card that does not fit its model fails at once with a clear
message instead of producing garbage masks. The card format is documented in
``docs/segmentation.md``.

Images in are BGR ``uint8`` arrays ``(H, W, 3)`` (OpenCV order); label maps and masks out are
``(H, W)`` arrays at the size of the input image.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort
import yaml
from onnxruntime.capi import onnxruntime_pybind11_state as _ort_state

from uwrange.errors import InputError, ModelError
from uwrange.timing import StageTimer

__all__ = [
    "CARD_FORMAT",
    "CARD_FORMAT_VERSION",
    "ModelCard",
    "load_model_card",
    "write_model_card",
    "card_path_for",
    "SegmentTiming",
    "Segmentation",
    "TargetMask",
    "Target",
    "Segmenter",
    "image_to_tensor",
    "clean_mask",
    "split_targets",
    "drop_weak_blobs",
]

CARD_FORMAT = "uwrange-model-card"
CARD_FORMAT_VERSION = 1

_LAYOUTS = ("NCHW", "NHWC")
_COLOR_ORDERS = ("rgb", "bgr")
_OUTPUT_KINDS = ("logits", "labels")
_DTYPES = {"float32": ("tensor(float)", np.float32), "uint8": ("tensor(uint8)", np.uint8)}
_UPSAMPLES = ("nearest", "bilinear")
# onnxruntime raises its own exception classes (not subclasses of RuntimeError); list them.
_ORT_ERRORS = (
    _ort_state.Fail,
    _ort_state.InvalidArgument,
    _ort_state.InvalidGraph,
    _ort_state.InvalidProtobuf,
    _ort_state.NoSuchFile,
    _ort_state.NotImplemented,
    _ort_state.RuntimeException,
    _ort_state.EPFail,
)
_CARD_HELP = "see docs/segmentation.md for the model card format"


# --------------------------------------------------------------------------- model card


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
            or not all(isinstance(v, int) and v > 0 for v in size)
        ):
            raise ModelError(
                f"model card {source}: expected input.size [width, height] of positive "
                f"integers, got {size!r}"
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
            return tuple(float(v) for v in values)  # type: ignore[return-value]
        except (TypeError, ValueError) as exc:
            raise ModelError(
                f"model card {source}: expected numbers in input.normalization.{name}, got {value!r}"
            ) from exc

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


def card_path_for(model_path: str | Path) -> Path:
    """Default card path of a model: the model path with suffix ``.yaml``."""
    return Path(model_path).with_suffix(".yaml")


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
            f"name with .yaml); {_CARD_HELP}"
        )
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
        raise ModelError(f"model card {path}: expected readable YAML, got {exc}".splitlines()[0]) from exc
    return ModelCard.from_dict(data, source=str(path))


def write_model_card(card: ModelCard, path: str | Path) -> Path:
    """Write a card as YAML atomically (temporary file, then rename).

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
    """
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    text = yaml.safe_dump(card.to_dict(), sort_keys=False, default_flow_style=None, width=100)
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    return path


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SegmentTiming:
    """Wall time of the three segmentation stages, milliseconds."""

    pre_ms: float
    infer_ms: float
    post_ms: float

    @property
    def total_ms(self) -> float:
        """Sum of the three stages."""
        return self.pre_ms + self.infer_ms + self.post_ms

    def as_dict(self) -> dict[str, float]:
        """``{"pre": ..., "infer": ..., "post": ..., "total": ...}`` in milliseconds."""
        return {"pre": self.pre_ms, "infer": self.infer_ms, "post": self.post_ms, "total": self.total_ms}


@dataclass(frozen=True)
class Segmentation:
    """A label map ``(H, W)`` int32 at image size, and how long it took."""

    labels: np.ndarray
    timing: SegmentTiming


@dataclass(frozen=True)
class TargetMask:
    """A boolean target mask ``(H, W)`` at image size, the label values it covers, timing."""

    mask: np.ndarray
    class_ids: tuple[int, ...]
    timing: SegmentTiming


@dataclass(frozen=True)
class Target:
    """One connected target region.

    Attributes
    ----------
    id : int
        1-based index, targets ordered by decreasing area.
    mask : numpy.ndarray
        ``(H, W)`` bool, this component only.
    bbox : tuple of int
        ``(x, y, w, h)`` in pixels of the image the mask belongs to.
    area_px : int
        Number of pixels in the component.
    """

    id: int
    mask: np.ndarray
    bbox: tuple[int, int, int, int]
    area_px: int


# --------------------------------------------------------------------------- mask tools


def _check_mask(mask: np.ndarray) -> np.ndarray:
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.size == 0:
        raise InputError(f"expected a 2-D (H, W) mask, got shape {mask.shape}")
    return mask.astype(bool, copy=False)


def _check_mask_and_area(mask: np.ndarray, min_area_px: int) -> np.ndarray:
    mask = _check_mask(mask)
    if min_area_px < 0:
        raise InputError(f"expected min_area_px >= 0, got {min_area_px}")
    return mask


def _components(mask: np.ndarray) -> tuple[int, np.ndarray, np.ndarray]:
    """8-connected components of a bool mask (label 0 = background)."""
    return cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)[:3]


def clean_mask(mask: np.ndarray, *, min_area_px: int = 0, largest_only: bool = False) -> np.ndarray:
    """Remove small blobs from a mask and optionally keep only its largest component.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` mask (non-zero = target).
    min_area_px : int, optional
        Components (8-connected) with fewer pixels are removed.
    largest_only : bool, optional
        Keep only the largest remaining component.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.

    Raises
    ------
    InputError
        The mask is not 2-D or ``min_area_px`` is negative.
    """
    mask = _check_mask_and_area(mask, min_area_px)
    if min_area_px <= 1 and not largest_only:
        return mask.copy()
    count, labels, stats = _components(mask)
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = areas >= min_area_px
    if largest_only and keep.any():
        best = int(np.argmax(np.where(keep, areas, -1)))
        keep = np.zeros_like(keep)
        keep[best] = True
    lut = np.concatenate([[False], keep])
    return lut[labels]


def split_targets(mask: np.ndarray, *, min_area_px: int = 1) -> list[Target]:
    """Split a mask into connected targets (8-connectivity), largest first.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` mask (non-zero = target).
    min_area_px : int, optional
        Components with fewer pixels are dropped.

    Returns
    -------
    list of Target
        Ordered by decreasing ``area_px`` (ties: left-most bounding box first), ids 1..n.

    Raises
    ------
    InputError
        The mask is not 2-D or ``min_area_px`` is negative.
    """
    mask = _check_mask_and_area(mask, min_area_px)
    count, labels, stats = _components(mask)
    order = sorted(
        (i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= min_area_px),
        key=lambda i: (-int(stats[i, cv2.CC_STAT_AREA]), int(stats[i, cv2.CC_STAT_LEFT])),
    )
    targets = []
    for rank, i in enumerate(order, start=1):
        x, y, w, h, area = (int(v) for v in stats[i, :5])
        targets.append(Target(id=rank, mask=labels == i, bbox=(x, y, w, h), area_px=area))
    return targets


# --------------------------------------------------------------------------- segmenter


def image_to_tensor(image_bgr: np.ndarray, card: ModelCard) -> np.ndarray:
    """Turn an image into the input tensor a card describes (the segmenter's pre-processing).

    Parameters
    ----------
    image_bgr : numpy.ndarray
        ``(H, W, 3)`` uint8 BGR image; ``(H, W)`` or ``(H, W, 1)`` grey is accepted.
    card : ModelCard
        The model card.

    Returns
    -------
    numpy.ndarray
        ``(1, 3, h, w)`` (NCHW) or ``(1, h, w, 3)`` (NHWC), float32 or uint8, where
        ``(w, h) = card.input_size``.

    Raises
    ------
    InputError
        The image is not a uint8 colour or grey image.

    Notes
    -----
    Resize to ``card.input_size`` (area averaging when shrinking, bilinear when enlarging),
    reorder BGR to the card's colour order, normalise ``x' = (x - mean) / std`` per channel
    (float32 models only), transpose to the layout and add the batch axis. Training code uses
    this same function so that training and inference see identical tensors.
    """
    image = np.asarray(image_bgr)
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim == 2 and image.dtype == np.uint8 and image.size:
        image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8 or image.size == 0:
        raise InputError(
            f"expected a BGR uint8 image of shape (H, W, 3), got {image.dtype} {image.shape}"
        )
    order = [2, 1, 0] if card.color_order == "rgb" else [0, 1, 2]
    small = _resize_image(image, card.input_size)[:, :, order]
    if card.dtype == "uint8":
        tensor = np.ascontiguousarray(small)
    else:
        scale = 1.0 / np.asarray(card.std, np.float32)
        offset = -np.asarray(card.mean, np.float32) * scale
        tensor = small.astype(np.float32) * scale + offset
    if card.layout == "NCHW":
        tensor = tensor.transpose(2, 0, 1)
    return np.ascontiguousarray(tensor[None])


def _session(model_path: Path, *, threads: int) -> ort.InferenceSession:
    """onnxruntime CPU session: ``threads`` intra-op threads, spinning off (baselines.md)."""
    if not model_path.is_file():
        raise ModelError(
            f"model file not found: expected an ONNX file at {model_path}; pass --model or "
            f"train/export one (docs/segmentation.md)"
        )
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    # Spinning threads steal the cores SGBM runs on right after inference (baselines.md).
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")
    so.add_session_config_entry("session.inter_op.allow_spinning", "0")
    so.log_severity_level = 3
    try:
        return ort.InferenceSession(str(model_path), sess_options=so, providers=["CPUExecutionProvider"])
    except _ORT_ERRORS as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ModelError(
            f"model file {model_path}: expected a valid ONNX model, got an unreadable or corrupt "
            f"file ({first})"
        ) from exc


def _static(dim: Any) -> int | None:
    return dim if isinstance(dim, int) and dim > 0 else None


class Segmenter:
    """Run an ONNX segmentation model described by a model card.

    Parameters
    ----------
    model_path : str or Path
        The ONNX model file.
    card : ModelCard, str or Path, optional
        The card or its YAML path; default: ``model_path`` with suffix ``.yaml``.
    upsample : {"bilinear", "nearest"}, optional
        How the model-resolution output is brought to image size: ``bilinear`` interpolates
        logits (smooth edges), ``nearest`` upsamples the label map (cheaper). Label-map models
        always use ``nearest``.
    threads : int, optional
        onnxruntime intra-op threads (default 2, the cores of the reference machine).

    Raises
    ------
    ModelError
        Model or card missing/corrupt, or the card does not match the graph's input/output.
    InputError
        ``upsample`` or ``threads`` is invalid.

    Notes
    -----
    Pre-processing: resize to ``input_size`` (area averaging when shrinking, bilinear
    when enlarging), reorder channels, ``x' = (x - mean) / std`` per channel, transpose to
    the card's layout, add the batch axis. Post-processing: ``argmax`` over classes and
    upsampling to the image size.
    """

    def __init__(
        self,
        model_path: str | Path,
        card: ModelCard | str | Path | None = None,
        *,
        upsample: str = "bilinear",
        threads: int = 2,
    ) -> None:
        if upsample not in _UPSAMPLES:
            raise InputError(f"expected upsample one of {', '.join(_UPSAMPLES)}, got {upsample!r}")
        if not isinstance(threads, int) or threads < 1:
            raise InputError(f"expected threads >= 1, got {threads!r}")
        self.model_path = Path(model_path)
        if card is None:
            card = card_path_for(self.model_path)
        self.card = card if isinstance(card, ModelCard) else load_model_card(card)
        self.upsample = upsample
        self._session = _session(self.model_path, threads=threads)
        self._output_name = self._check_graph()

    @classmethod
    def from_card(cls, card_path: str | Path, **options: Any) -> Segmenter:
        """Open the model a card describes.

        The model file is the card's ``model`` field (relative to the card's folder), else the
        card path with suffix ``.onnx``. ``options`` go to :class:`Segmenter`.

        Raises
        ------
        ModelError
            As :class:`Segmenter`.
        """
        card = load_model_card(card_path)
        card_path = Path(card_path)
        if card.model_file:
            model_path = card_path.parent / card.model_file
        else:
            model_path = card_path.with_suffix(".onnx")
        return cls(model_path, card, **options)

    # ---------------------------------------------------------------- graph check

    def _check_graph(self) -> str:
        c, src = self.card, self.card.source
        inputs = {i.name: i for i in self._session.get_inputs()}
        if c.input_name not in inputs:
            raise ModelError(
                f"model card {src} does not match {self.model_path}: expected input "
                f"{c.input_name!r}, the graph has {', '.join(inputs)}"
            )
        node = inputs[c.input_name]
        w, h = c.input_size
        expected = [1, 3, h, w] if c.layout == "NCHW" else [1, h, w, 3]
        shape = list(node.shape)
        if len(shape) != 4 or any(
            _static(g) is not None and g != e for g, e in zip(shape, expected)
        ):
            raise ModelError(
                f"model card {src} does not match {self.model_path}: expected input "
                f"{c.input_name!r} of shape {expected} ({c.layout}, size {w}x{h}), the graph has {shape}"
            )
        want_type = _DTYPES[c.dtype][0]
        if node.type != want_type:
            raise ModelError(
                f"model card {src} does not match {self.model_path}: expected input type "
                f"{want_type} (dtype {c.dtype}), the graph has {node.type}"
            )
        outputs = {o.name: o for o in self._session.get_outputs()}
        name = c.output_name if c.output_name is not None else next(iter(outputs))
        if name not in outputs:
            raise ModelError(
                f"model card {src} does not match {self.model_path}: expected output "
                f"{name!r}, the graph has {', '.join(outputs)}"
            )
        oshape = list(outputs[name].shape)
        n_classes = len(c.classes)
        if c.output_kind == "logits":
            axis = 1 if c.layout == "NCHW" else 3
            ok = len(oshape) == 4 and _static(oshape[axis]) in (None, n_classes)
            what = f"logits of rank 4 with {n_classes} classes on axis {axis} ({c.layout})"
        else:
            ok = len(oshape) in (2, 3) or (len(oshape) == 4 and 1 in (oshape[1], oshape[3]))
            what = "a label map (1, h, w)"
        if not ok:
            raise ModelError(
                f"model card {src} does not match {self.model_path}: expected output {name!r} "
                f"to be {what}, the graph has shape {oshape}"
            )
        return name

    # ---------------------------------------------------------------- stages

    def _preprocess(self, image_bgr: np.ndarray) -> np.ndarray:
        return image_to_tensor(image_bgr, self.card)

    def _infer(self, tensor: np.ndarray) -> np.ndarray:
        try:
            return self._session.run([self._output_name], {self.card.input_name: tensor})[0]
        except _ORT_ERRORS as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ModelError(f"model {self.model_path} failed to run: {first}") from exc

    def _logits_hwc(self, output: np.ndarray) -> np.ndarray:
        """Logits as contiguous ``(h, w, C)`` float32."""
        out = output[0]
        if self.card.layout == "NCHW":
            out = out.transpose(1, 2, 0)
        return np.ascontiguousarray(out, dtype=np.float32)

    def _logits_chw(self, output: np.ndarray) -> np.ndarray:
        """Logits as a ``(C, h, w)`` view (no copy for NCHW models)."""
        out = output[0]
        return out if self.card.layout == "NCHW" else out.transpose(2, 0, 1)

    def _labels_small(self, output: np.ndarray) -> np.ndarray:
        """Model-resolution label map ``(h, w)`` int32 from a label-map output."""
        out = np.asarray(output)
        if out.ndim == 4:  # (1, 1, h, w) or (1, h, w, 1)
            out = out[0, 0] if out.shape[1] == 1 else out[0, :, :, 0]
        elif out.ndim == 3:
            out = out[0]
        return out.astype(np.int32)

    def segment(self, image_bgr: np.ndarray) -> Segmentation:
        """Label map of an image.

        Parameters
        ----------
        image_bgr : numpy.ndarray
            ``(H, W, 3)`` uint8 BGR image (``(H, W)`` grey is accepted).

        Returns
        -------
        Segmentation
            ``labels`` ``(H, W)`` int32 (index into ``card.classes``) and the stage timing.

        Raises
        ------
        InputError
            The image is not ``(H, W, 3)`` uint8.
        ModelError
            The model fails at run time.
        """
        timer = StageTimer()
        with timer.stage("pre"):
            tensor = self._preprocess(image_bgr)
            height, width = np.asarray(image_bgr).shape[:2]
        with timer.stage("infer"):
            output = self._infer(tensor)
        with timer.stage("post"):
            labels = self._labels_full(output, (width, height))
        return Segmentation(labels=labels, timing=_timing(timer))

    def _labels_full(self, output: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
        """Label map ``(H, W)`` int32 at image size ``size_wh`` = (width, height)."""
        width, height = size_wh
        if self.card.output_kind == "labels":
            labels = _resize_nearest(self._labels_small(output), (width, height))
        else:
            logits = self._logits_hwc(output)
            if self.upsample == "bilinear":
                logits = cv2.resize(logits, (width, height), interpolation=cv2.INTER_LINEAR)
                labels = np.argmax(logits.reshape(height, width, -1), axis=2).astype(np.int32)
            else:
                labels = _resize_nearest(np.argmax(logits, axis=2).astype(np.int32), (width, height))
        return labels

    def target_mask(
        self,
        image_bgr: np.ndarray,
        classes: str | Sequence[str],
        *,
        min_area_px: int = 0,
        largest_only: bool = False,
    ) -> TargetMask:
        """Boolean mask of the pixels of the given classes, cleaned.

        Parameters
        ----------
        image_bgr : numpy.ndarray
            ``(H, W, 3)`` uint8 BGR image (``(H, W)`` grey is accepted).
        classes : str or sequence of str
            Target class names (a comma-separated string is split).
        min_area_px : int, optional
            Remove components smaller than this (pixels at image size).
        largest_only : bool, optional
            Keep only the largest component.

        Returns
        -------
        TargetMask
            ``mask`` ``(H, W)`` bool, the class ids, stage timing (post includes cleaning).

        Raises
        ------
        InputError
            Unknown class name, invalid image or options.
        ModelError
            The model fails at run time.

        Notes
        -----
        With ``upsample="bilinear"`` and a logits model the score margin
        ``m = max_{c in T} z_c - max_{c not in T} z_c`` (``z``: logits, ``T``: target classes)
        is computed at model resolution, bilinearly upsampled and thresholded at ``m > 0``.
        For a two-class model this equals upsampling the logits and taking the argmax
        (interpolation is linear); with more classes it is a close, much cheaper stand-in.
        """
        ids = self.card.class_ids(classes)
        if min_area_px < 0:
            raise InputError(f"expected min_area_px >= 0, got {min_area_px}")
        timer = StageTimer()
        with timer.stage("pre"):
            tensor = self._preprocess(image_bgr)
            height, width = np.asarray(image_bgr).shape[:2]
        with timer.stage("infer"):
            output = self._infer(tensor)
        with timer.stage("post"):
            mask = self._mask_full(output, ids, (width, height))
            mask = clean_mask(mask, min_area_px=min_area_px, largest_only=largest_only)
        return TargetMask(mask=mask, class_ids=ids, timing=_timing(timer))

    def _mask_full(self, output: np.ndarray, ids: tuple[int, ...], size_wh: tuple[int, int]) -> np.ndarray:
        """Bool mask ``(H, W)`` of the classes ``ids`` at image size ``size_wh``."""
        width, height = size_wh
        if self.card.output_kind == "labels":
            small = np.isin(self._labels_small(output), ids)
            mask = _resize_nearest(small.astype(np.uint8), (width, height)).astype(bool)
        else:
            scores = self._logits_chw(output)
            is_target = np.zeros(scores.shape[0], bool)
            is_target[list(ids)] = True
            if is_target.all():
                mask = np.ones((height, width), bool)
            else:
                margin = scores[is_target].max(axis=0) - scores[~is_target].max(axis=0)
                margin = margin.astype(np.float32, copy=False)
                if self.upsample == "bilinear":
                    mask = cv2.resize(margin, (width, height), interpolation=cv2.INTER_LINEAR) > 0
                    if self.card.min_blob_margin > 0:
                        # Blobs are judged at the model's resolution (1/16 of the pixels of a
                        # 1280x960 image: about 1 ms instead of 25), and the kept ones widened by
                        # one model pixel, which covers the bilinear spread of their borders.
                        keep = drop_weak_blobs(margin > 0, margin, self.card.min_blob_margin)
                        keep = cv2.dilate(keep.astype(np.uint8), np.ones((3, 3), np.uint8))
                        mask &= _resize_nearest(keep, (width, height)).astype(bool)
                else:
                    small = drop_weak_blobs(margin > 0, margin, self.card.min_blob_margin)
                    mask = _resize_nearest(small.astype(np.uint8), (width, height)).astype(bool)
        return mask


def drop_weak_blobs(mask: np.ndarray, margin: np.ndarray, min_mean_margin: float) -> np.ndarray:
    """Keep the 8-connected blobs of ``mask`` whose mean ``margin`` is at least ``min_mean_margin``.

    Parameters
    ----------
    mask : numpy.ndarray
        ``(H, W)`` bool.
    margin : numpy.ndarray
        ``(H, W)`` float score margin (target minus best other logit).
    min_mean_margin : float
        Threshold on each blob's mean margin; ``0`` returns ``mask`` unchanged.

    Returns
    -------
    numpy.ndarray
        ``(H, W)`` bool.
    """
    if min_mean_margin <= 0:
        return mask
    n, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    if n <= 1:
        return mask
    sums = np.bincount(labels.ravel(), weights=margin.ravel(), minlength=n)
    counts = np.bincount(labels.ravel(), minlength=n)
    keep = sums / np.maximum(counts, 1) >= min_mean_margin
    keep[0] = False  # label 0 is the background
    return keep[labels]


def _resize_image(image: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Resize an image to ``size_wh`` = (width, height): area averaging when shrinking.

    OpenCV's area interpolation has a fast path for integer factors, so a large shrink is
    done as an integer-factor step (exact box filter) followed by the remaining area resize:
    2.7 ms instead of 7.3 ms for 1280x960 -> 257x257 on the reference machine.
    """
    w, h = size_wh
    height, width = image.shape[:2]
    if (width, height) == (w, h):
        return image
    if w >= width or h >= height:
        return cv2.resize(image, (w, h), interpolation=cv2.INTER_LINEAR)
    k = min(width // w, height // h)
    while k >= 2 and (width % k or height % k):
        k -= 1
    if k >= 2:
        image = cv2.resize(image, (width // k, height // k), interpolation=cv2.INTER_AREA)
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA)


def _resize_nearest(labels: np.ndarray, size_wh: tuple[int, int]) -> np.ndarray:
    """Nearest-neighbour resize of a small integer map to ``size_wh`` = (width, height)."""
    if labels.shape[::-1] == tuple(size_wh):
        return labels
    if labels.dtype == np.int32 and labels.max(initial=0) < 256 and labels.min(initial=0) >= 0:
        return cv2.resize(labels.astype(np.uint8), size_wh, interpolation=cv2.INTER_NEAREST).astype(np.int32)
    return cv2.resize(labels, size_wh, interpolation=cv2.INTER_NEAREST)


def _timing(timer: StageTimer) -> SegmentTiming:
    ms = timer.timing_ms
    return SegmentTiming(pre_ms=ms["pre"], infer_ms=ms["infer"], post_ms=ms["post"])
