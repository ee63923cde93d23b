"""How fast a segmenter runs: the median of timed ``Segmenter.target_mask`` calls.

Used by the model export (:mod:`uwrange.training.export`) and the int8 quantization
(:mod:`uwrange.training.quantize`) to record a model's speed in its card; needs no torch.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from uwrange.segment.card import ModelCard
from uwrange.segment.onnx import Segmenter
from uwrange.timing import median_and_spread

__all__ = ["measure_speed"]


def measure_speed(model_path: str | Path, card: ModelCard, *, image_size_wh: tuple[int, int] = (1280, 960),
                  repeats: int = 20, threads: int = 2, seed: int = 0) -> dict[str, float]:
    """Median segmenter time (pre, infer, post, total) on a random image, milliseconds.

    Runs :meth:`Segmenter.target_mask` (class 1) with the same session options as
    ``uwrange measure`` after two warm-up runs.

    Parameters
    ----------
    model_path : str or Path
        The ONNX model.
    card : ModelCard
        Its card.
    image_size_wh : tuple of int, optional
        Size ``(width, height)`` of the test image.
    repeats : int, optional
        Timed runs; medians are reported.
    threads : int, optional
        onnxruntime intra-op threads.
    seed : int, optional
        Seed of the random test image.

    Returns
    -------
    dict
        ``{"pre_ms", "infer_ms", "post_ms", "total_ms"}`` medians and ``"image_size"``.
    """
    seg = Segmenter(model_path, card, threads=threads)
    w, h = image_size_wh
    image = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    cls = card.classes[1]
    for _ in range(2):
        seg.target_mask(image, cls)
    runs = [seg.target_mask(image, cls).timing for _ in range(repeats)]
    out = {}
    for key in ("pre_ms", "infer_ms", "post_ms", "total_ms"):
        out[key] = round(float(median_and_spread([getattr(t, key) for t in runs]).median), 2)
    return out
