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

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import onnxruntime as ort
from onnxruntime.capi import onnxruntime_pybind11_state as _ort_state

from uwrange.errors import InputError, ModelError
from uwrange.segment.card import (
    _DTYPES,
    _UPSAMPLES,
    ModelCard,
    card_path_for,
    load_model_card,
)
from uwrange.segment.masks import (
    Segmentation,
    SegmentTiming,
    TargetMask,
    TargetScores,
    _resize_nearest,
    clean_mask,
    drop_weak_blobs,
)
from uwrange.timing import StageTimer

__all__ = ['Segmenter', 'image_to_tensor']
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
    """onnxruntime CPU session: ``threads`` intra-op threads, spinning off (docs/costs.md §4.1)."""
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
    # Spinning threads steal the cores SGBM runs on right after inference (docs/costs.md §4.1).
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
        The card or its YAML path (anywhere: the model's folder may be read-only); default:
        ``model_path`` with suffix ``.yaml`` (:func:`~uwrange.segment.card.card_path_for`).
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
        self.card = card if isinstance(card, ModelCard) else load_model_card(
            card_path_for(self.model_path, card))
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
            out = self._session.run([self._output_name], {self.card.input_name: tensor})[0]
        except _ORT_ERRORS as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ModelError(f"model {self.model_path} failed to run: {first}") from exc
        n, axis = len(self.card.classes), 1 if self.card.layout == "NCHW" else 3
        # A dynamic class axis is only known now: a mismatch would index the wrong class.
        if self.card.output_kind == "logits" and (out.ndim != 4 or out.shape[axis] != n):
            raise ModelError(
                f"model {self.model_path}: expected logits with {n} classes "
                f"({', '.join(self.card.classes)}) on axis {axis} ({self.card.layout}), got an "
                f"output of shape {tuple(out.shape)}; the card does not describe this model: fix "
                "its classes or pass the model's own card with --card")
        return out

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
        n = len(self.card.classes)
        if out.size and (out.min() < 0 or out.max() >= n):
            raise ModelError(f"model {self.model_path}: expected labels 0..{n - 1} "
                             f"({', '.join(self.card.classes)}), got {int(out.min())}.."
                             f"{int(out.max())}; the card does not describe this model: fix its "
                             "classes or pass the model's own card with --card")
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
        ids, output, mask, timer = self._segment(image_bgr, classes, min_area_px, largest_only)
        return TargetMask(mask=mask, class_ids=ids, timing=_timing(timer))

    def _segment(self, image_bgr: np.ndarray, classes: str | Sequence[str], min_area_px: int,
                 largest_only: bool) -> tuple[tuple[int, ...], np.ndarray, np.ndarray, StageTimer]:
        """Run the model and clean its mask: class ids, raw output, mask, the running timer.

        A caller with more post-processing times it under ``post`` again: stages add up.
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
        return ids, output, mask, timer

    def target_scores(
        self,
        image_bgr: np.ndarray,
        classes: str | Sequence[str],
        *,
        min_area_px: int = 0,
        largest_only: bool = False,
    ) -> TargetScores:
        """The cleaned target mask of :meth:`target_mask` and the target probability per pixel.

        Parameters
        ----------
        image_bgr : numpy.ndarray
            ``(H, W, 3)`` uint8 BGR image (``(H, W)`` grey is accepted).
        classes : str or sequence of str
            Target class names (a comma-separated string is split).
        min_area_px, largest_only
            As :meth:`target_mask`.

        Returns
        -------
        TargetScores
            ``mask`` exactly as :meth:`target_mask` returns it, and ``probability`` ``(H, W)``
            float32 in [0, 1].

        Raises
        ------
        InputError
            Unknown class name, invalid image or options.
        ModelError
            The model fails at run time.

        Notes
        -----
        For a logits model the probability is the softmax mass of the target classes,
        ``p_T = sum_{c in T} exp(z_c) / sum_c exp(z_c)``, computed at the model's resolution
        and bilinearly upsampled (the mask itself is not derived from it, so that it stays
        identical to :meth:`target_mask`). A label-map model has no scores: its probability
        is 1 inside its target label and 0 elsewhere.
        """
        ids, output, mask, timer = self._segment(image_bgr, classes, min_area_px, largest_only)
        height, width = mask.shape
        with timer.stage("post"):
            if self.card.output_kind == "labels":
                small = np.isin(self._labels_small(output), ids).astype(np.float32)
                probability = _resize_nearest(small, (width, height))
            else:
                scores = self._logits_chw(output).astype(np.float32)
                e = np.exp(scores - scores.max(axis=0, keepdims=True))  # stable softmax
                small = e[list(ids)].sum(axis=0) / e.sum(axis=0)
                probability = cv2.resize(small, (width, height), interpolation=cv2.INTER_LINEAR)
        return TargetScores(mask=mask, probability=np.clip(probability, 0.0, 1.0),
                            class_ids=ids, timing=_timing(timer))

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


def _timing(timer: StageTimer) -> SegmentTiming:
    ms = timer.timing_ms
    return SegmentTiming(pre_ms=ms["pre"], infer_ms=ms["infer"], post_ms=ms["post"])
