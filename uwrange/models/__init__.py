"""The bundled segmentation model: ONNX file and model card (package data).

``DEFAULT_MODEL_PATH`` is what ``uwrange measure`` uses when no ``--model`` is given; its card
is ``DEFAULT_CARD_PATH`` (same name, ``.yaml``). How it was made: ``docs/model-card.md``.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["DEFAULT_MODEL_PATH", "DEFAULT_CARD_PATH", "DEFAULT_TARGET_CLASS"]

DEFAULT_MODEL_PATH = Path(__file__).resolve().with_name("uwrange-pipe-deeplabv3p.onnx")
DEFAULT_CARD_PATH = DEFAULT_MODEL_PATH.with_suffix(".yaml")
#: The class of the bundled model that ``measure`` ranges by default.
DEFAULT_TARGET_CLASS = "target"
