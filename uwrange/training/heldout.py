"""Held-out report of a segmenter: every number a model is asked to show, in one run.

::

    python -m uwrange.training.heldout --model build/pre1/uwrange-pipe-deeplabv3p.onnx \\
        --real ../shared/data/real-underwater --suim ../shared/data/suim-samples

1. **Rendered test split** (:data:`TEST_SEED_OFFSET`, :data:`LAB_TEST_SEED_OFFSET`): seeds no
   training or validation split uses (training ``0 ..``, validation 1 000 000 and 1 500 000),
   so no model ever chose an epoch on them. IoU is dataset-level (sum of intersections over
   sum of unions, so a tiny target does not weigh as much as a large one) over the whole split
   and over each subset of :func:`uwrange.training.samples.scene_tags` (``far``,
   ``horizontal``, ``air``, ``turbid``, ``lab``), at the model's 320x240 input.
2. **calib_data scenes**: per-scene IoU at full resolution
   (:func:`uwrange.training.evaluate.score_scenes`).
3. **Real photographs**: on the held-out background photographs of
   :func:`uwrange.training.composite.split_backgrounds` (no pipe, pile, cable or ROV in any:
   every marked pixel is a false positive) the mean share marked and the count of photographs
   with more than 1 % marked; on SUIM (never trained on) the IoU of the man-made classes
   robots/instruments (RO, colour code 100) and wrecks (WR, 011) wherever present.
4. **Real stereo photographs without a target** (``--stereo``, the ``../shared/data`` folder):
   the left images of OpenCV's 13 chessboard pairs and of Middlebury 2006 Aloe, Baby and
   Bowling (an office, a person, plants, a board: no pipe in any). Per image what
   ``uwrange segment`` reports: the share marked, the blobs and their mean confidence; and how
   many images the model fires on (at least one blob). None of them is trained on.

The report is printed as Markdown and, with ``--json``, written as one JSON document.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uwrange.errors import DatasetError
from uwrange.io.atomic import atomic_write
from uwrange.io.images import read_image
from uwrange.segment.files import segment_files
from uwrange.segment.onnx import Segmenter
from uwrange.training.composite import find_backgrounds, split_backgrounds
from uwrange.training.evaluate import iou, score_scenes
from uwrange.training.samples import DATASET_VERSION, Sample, render_samples

__all__ = ["LAB_TEST_SEED_OFFSET", "SUIM_CLASSES", "TEST_SEED_OFFSET", "heldout_report",
           "real_photo_scores", "real_stereo_scores", "rendered_test_scores", "stereo_left_images",
           "suim_class_mask", "test_samples"]

#: First seed of the random-scene test split (never trained or validated on).
TEST_SEED_OFFSET = 3_000_000
#: First seed of the lab-scene test split.
LAB_TEST_SEED_OFFSET = 3_500_000
#: SUIM man-made classes scored: name -> (R, G, B) bits of the SUIM colour code.
SUIM_CLASSES = {"robot": (1, 0, 0), "wreck": (0, 1, 1)}
#: A real photograph with more than this share marked counts as a false detection.
FALSE_POSITIVE_SHARE = 0.01


def _dataset_iou(preds: Sequence[np.ndarray], truths: Sequence[np.ndarray]) -> float:
    inter = sum(int(np.logical_and(p, t).sum()) for p, t in zip(preds, truths))
    union = sum(int(np.logical_or(p, t).sum()) for p, t in zip(preds, truths))
    return 1.0 if union == 0 else inter / union


def test_samples(n_random: int, n_lab: int, *, workers: int = 2, cache: Path | None = None
                 ) -> list[Sample]:
    """The rendered test split (module docstring, 1.), from ``cache`` when it holds it.

    The cache file (``.npz``: images, labels, seeds and each sample's tags) is named by the
    generator version and the split's size, so a changed generator never reuses it.
    """
    path = None if cache is None else cache / (f"test-v{DATASET_VERSION}-{TEST_SEED_OFFSET}-"
                                               f"{n_random}-{LAB_TEST_SEED_OFFSET}-{n_lab}.npz")
    if path is not None and path.is_file():
        with np.load(path) as z:
            tags = json.loads(str(z["tags"]))
            return [Sample(im, lab, int(seed), tuple(t))
                    for im, lab, seed, t in zip(z["images"], z["labels"], z["seeds"], tags)]
    args = ([(TEST_SEED_OFFSET + i, (320, 240), None, "random") for i in range(n_random)]
            + [(LAB_TEST_SEED_OFFSET + i, (320, 240), None, "lab") for i in range(n_lab)])
    samples = render_samples(args, workers)
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_write(path) as fh:
            np.savez_compressed(fh, images=np.stack([s.image for s in samples]),
                                labels=np.stack([s.labels for s in samples]),
                                seeds=np.array([s.seed for s in samples], np.int64),
                                tags=np.array(json.dumps([list(s.tags) for s in samples])))
    return samples


def rendered_test_scores(segmenter: Segmenter, n_random: int, n_lab: int, *, workers: int = 2,
                         cache: Path | None = None) -> dict:
    """IoU on the rendered test split, overall and per subset (see the module docstring)."""
    samples = test_samples(n_random, n_lab, workers=workers, cache=cache)
    preds = [segmenter.target_mask(s.image, "target").mask for s in samples]
    truths = [s.labels == 1 for s in samples]
    subsets = {"all": list(range(len(samples)))}
    for i, s in enumerate(samples):
        for tag in s.tags:
            subsets.setdefault(tag, []).append(i)
    out = {}
    for name, idx in subsets.items():
        per_image = [iou(preds[i], truths[i]) for i in idx]
        out[name] = {"images": len(idx), "iou": round(_dataset_iou([preds[i] for i in idx],
                                                                   [truths[i] for i in idx]), 4),
                     "median_image_iou": round(float(np.median(per_image)), 4)}
    return out


def suim_class_mask(mask_bgr: np.ndarray, bits: tuple[int, int, int]) -> np.ndarray:
    """Pixels of one SUIM class: the mask's RGB thresholded at 128 equal to ``bits``."""
    b, g, r = (mask_bgr[:, :, i] >= 128 for i in range(3))
    want_r, want_g, want_b = (bool(x) for x in bits)
    return (r == want_r) & (g == want_g) & (b == want_b)


def real_photo_scores(segmenter: Segmenter, real_root: Path | None, suim_root: Path | None) -> dict:
    """False positives on held-out real photographs and IoU of SUIM's man-made classes."""
    out: dict = {}
    if real_root is not None:
        _, held_out = split_backgrounds(find_backgrounds(real_root), real_root)
        shares = [float(segmenter.target_mask(read_image(f, what="a photograph",
                                                          error=DatasetError), "target").mask.mean())
                  for f in held_out]
        out["negatives"] = {"photographs": len(shares),
                            "mean_marked_percent": round(100 * float(np.mean(shares)), 2),
                            "over_1_percent": int(sum(s > FALSE_POSITIVE_SHARE for s in shares))}
    if suim_root is not None:
        rows = []
        for image_path in sorted((suim_root / "images").glob("*.jpg")):
            mask = read_image(suim_root / "masks" / f"{image_path.stem}.png", what="a SUIM mask",
                              error=DatasetError)
            pred = segmenter.target_mask(read_image(image_path, what="a photograph",
                                                    error=DatasetError), "target").mask
            row = {"image": image_path.name, "marked_percent": round(100 * float(pred.mean()), 2)}
            for name, bits in SUIM_CLASSES.items():
                truth = suim_class_mask(mask, bits)
                if truth.mean() > 0.005:
                    row[f"{name}_iou"] = round(iou(pred, truth), 3)
            rows.append(row)
        out["suim"] = rows
    return out


def stereo_left_images(shared: Path) -> list[Path]:
    """The left images of the real stereo pairs without a target under ``shared`` (sorted:
    OpenCV's chessboard ``left*.jpg``, then Middlebury 2006 ``Aloe``, ``Baby``, ``Bowling``)."""
    files = sorted((shared / "opencv-stereo-chessboard").glob("left*.jpg"))
    files += [f for f in (shared / "middlebury2006" / s / "left.png"
                          for s in ("Aloe", "Baby", "Bowling")) if f.is_file()]
    return files


def real_stereo_scores(segmenter: Segmenter, shared: Path) -> dict:
    """What ``uwrange segment`` reports on :func:`stereo_left_images` (module docstring, 4).

    Raises
    ------
    DatasetError
        No such image under ``shared``.
    """
    files = stereo_left_images(shared)
    if not files:
        raise DatasetError(f"expected the OpenCV chessboard or Middlebury 2006 left images under "
                           f"{shared}, got none")
    rows = []
    # One file per call: Middlebury's left images share a name.
    for rep in (r for f in files for r in segment_files([f], segmenter, ["target"])):
        name = rep.image.parent.name if rep.image.name == "left.png" else rep.image.stem
        rows.append({"image": name, "marked_percent": round(100 * rep.target_fraction, 2),
                     "blobs": len(rep.blobs),
                     "confidences": [round(b.mean_confidence, 3) for b in rep.blobs]})
    conf = [c for r in rows for c in r["confidences"]]
    return {"images": len(rows), "fired": sum(r["blobs"] > 0 for r in rows),
            "mean_marked_percent": round(float(np.mean([r["marked_percent"] for r in rows])), 2),
            "blobs": len(conf),
            "mean_blob_confidence": round(float(np.mean(conf)), 3) if conf else None,
            "max_blob_confidence": round(float(np.max(conf)), 3) if conf else None,
            "per_image": rows}


def heldout_report(model: Path, *, scenes: Path | None, real_root: Path | None,
                   suim_root: Path | None, n_random: int, n_lab: int, workers: int = 2,
                   stereo_root: Path | None = None, cache: Path | None = None) -> dict:
    """Every held-out number of one model (see the module docstring)."""
    seg = Segmenter(model)
    report: dict = {"model": str(model),
                    "rendered_test": rendered_test_scores(seg, n_random, n_lab, workers=workers,
                                                          cache=cache)}
    if scenes is not None:
        report["calib_scenes"] = {s.name: round(s.iou, 4) for s in score_scenes(scenes, seg)}
    report |= real_photo_scores(seg, real_root, suim_root)
    if stereo_root is not None:
        report["stereo_negatives"] = real_stereo_scores(seg, stereo_root)
    return report


def _markdown(report: dict) -> str:
    lines = [f"## {report['model']}", "", "| rendered test subset | images | IoU | median image IoU |",
             "|---|---|---|---|"]
    for name, row in report["rendered_test"].items():
        lines.append(f"| {name} | {row['images']} | {row['iou']:.3f} | {row['median_image_iou']:.3f} |")
    if "calib_scenes" in report:
        sc = report["calib_scenes"]
        lines += ["", "calib_data scenes: " + ", ".join(f"{k} {v:.3f}" for k, v in sc.items())
                  + f" (min {min(sc.values()):.3f})"]
    if "negatives" in report:
        n = report["negatives"]
        lines += ["", f"held-out real photographs (no target): {n['mean_marked_percent']} % marked "
                      f"on average, {n['over_1_percent']} of {n['photographs']} over 1 %"]
    for row in report.get("suim", []):
        lines.append(f"- SUIM {row['image']}: " + ", ".join(f"{k} {v}" for k, v in row.items()
                                                            if k != "image"))
    if "stereo_negatives" in report:
        n = report["stereo_negatives"]
        lines += ["", f"real stereo left images (no target): fires on {n['fired']} of "
                      f"{n['images']}, {n['mean_marked_percent']} % marked on average, "
                      f"{n['blobs']} blobs, mean confidence {n['mean_blob_confidence']}, highest "
                      f"{n['max_blob_confidence']}"]
        lines += [f"- {r['image']}: {r['marked_percent']} %, {r['blobs']} blobs "
                  f"{r['confidences']}" for r in n["per_image"]]
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> None:
    """Command-line entry (see the module docstring)."""
    from uwrange.models import DEFAULT_MODEL_PATH

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", type=Path, default=DEFAULT_MODEL_PATH)
    p.add_argument("--scenes", type=Path, default=Path("calib_data/scenes"))
    p.add_argument("--real", type=Path, default=None, help="real-underwater folder (negatives)")
    p.add_argument("--suim", type=Path, default=None, help="suim-samples folder")
    p.add_argument("--random", type=int, default=400, help="random test scenes")
    p.add_argument("--lab", type=int, default=100, help="lab test scenes")
    p.add_argument("--stereo", type=Path, default=None,
                   help="../shared/data: the real stereo left images without a target")
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--json", type=Path, default=None, help="also write the report here")
    p.add_argument("--cache", type=Path, default=None,
                   help="keep the rendered test split here (a second model reuses it)")
    args = p.parse_args(argv)
    report = heldout_report(args.model, scenes=args.scenes, real_root=args.real,
                            suim_root=args.suim, n_random=args.random, n_lab=args.lab,
                            workers=args.workers, stereo_root=args.stereo, cache=args.cache)
    print(_markdown(report), flush=True)
    if args.json is not None:
        with atomic_write(args.json) as fh:
            fh.write(json.dumps(report, indent=2).encode("utf-8"))


if __name__ == "__main__":
    main()
