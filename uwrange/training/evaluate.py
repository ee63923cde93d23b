"""Evaluate a segmenter on rendered target scenes with truth masks (``calib_data/scenes``).

For each scene folder (``left.jpg`` or ``left.png`` and ``target_mask.png``, as written by
:func:`uwrange.synth.bundle.write_scene`) the model's ``target`` mask of the left image is
compared with the truth mask: IoU, and the time of the segmenter stages. Needs no torch.

Command line::

    python -m uwrange.training.evaluate calib_data/scenes [--model M.onnx] [--target target]
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from uwrange.errors import DatasetError
from uwrange.io.images import read_image
from uwrange.segment.onnx import Segmenter

__all__ = ["SceneScore", "iou", "score_scenes", "main"]


@dataclass(frozen=True)
class SceneScore:
    """IoU of the predicted target mask against the truth for one scene."""

    name: str
    iou: float
    truth_fraction: float
    predicted_fraction: float
    total_ms: float


def iou(pred: np.ndarray, truth: np.ndarray) -> float:
    """Intersection over union ``|P & T| / |P | T|`` of boolean masks (1.0 when both empty)."""
    pred, truth = np.asarray(pred, bool), np.asarray(truth, bool)
    union = np.logical_or(pred, truth).sum()
    return 1.0 if union == 0 else float(np.logical_and(pred, truth).sum() / union)


def score_scenes(scenes_root: str | Path, segmenter: Segmenter, *, target: str = "target"
                 ) -> list[SceneScore]:
    """Score ``segmenter`` on every scene folder under ``scenes_root`` (sorted by name).

    Raises
    ------
    DatasetError
        No scene folder found, or a scene lacks its images.
    """
    root = Path(scenes_root)
    folders = sorted(p for p in root.iterdir() if (p / "target_mask.png").is_file()) if root.is_dir() else []
    if not folders:
        raise DatasetError(f"expected scene folders with target_mask.png under {root}, got none; "
                           "render them with `uwrange synth` / `make data`")
    scores = []
    for folder in folders:
        left = folder / "left.png" if (folder / "left.png").is_file() else folder / "left.jpg"
        image = read_image(left, what="a readable image", error=DatasetError)
        truth = read_image(folder / "target_mask.png", mode="gray", what="a readable image",
                           error=DatasetError) > 127
        res = segmenter.target_mask(image, target)
        scores.append(SceneScore(folder.name, iou(res.mask, truth), float(truth.mean()),
                                 float(res.mask.mean()), res.timing.total_ms))
    return scores


def main(argv: Sequence[str] | None = None) -> None:
    """Print the per-scene IoU table."""
    from uwrange.models import DEFAULT_MODEL_PATH

    p = argparse.ArgumentParser(description="IoU of a segmenter on rendered target scenes.")
    p.add_argument("scenes", type=Path)
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_PATH)
    p.add_argument("--target", default="target")
    args = p.parse_args(argv)
    scores = score_scenes(args.scenes, Segmenter(args.model), target=args.target)
    print(f"{'scene':<22} {'IoU':>6} {'truth %':>8} {'pred %':>7} {'ms':>6}")
    for s in scores:
        print(f"{s.name:<22} {s.iou:6.3f} {100 * s.truth_fraction:8.2f} {100 * s.predicted_fraction:7.2f} "
              f"{s.total_ms:6.1f}")
    print(f"min IoU {min(s.iou for s in scores):.3f}, mean {np.mean([s.iou for s in scores]):.3f}")


if __name__ == "__main__":
    main()
