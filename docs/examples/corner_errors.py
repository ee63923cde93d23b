"""Corner detectors against a rendered calibration set's truth corners.

Usage (from the repository root; a folder written by `uwrange synth calib` or
`synth dataset`, or one of links to such folders' images):

    python docs/examples/corner_errors.py FOLDER [COLSxROWS]

For every image, the truth corners are read from the `truth.json` beside the image file
(links are followed), and each detector's corners are put in the truth's order. Prints one
markdown row per detector: mean error (dx, dy), RMS over all images and over the images
where the detector is within 1 px everywhere, the slope of the radial error against the
radius from the image centre, and the slope of the error along the grid's second difference
(towards the larger squares of a tilted board). docs/refractive-calibration.md, "The common
lens error is the corner detector's", was measured this way.
"""

import json
import os
import sys
from pathlib import Path

import cv2
import numpy as np

from uwrange.calib.board import (
    SB_FLAGS,
    SUBPIX_CRITERIA,
    _classic,
    align_corner_order,
    parse_corners,
    refine_corners_saddle,
)


def truth_corners(image: Path) -> np.ndarray:
    real = Path(os.path.realpath(image))
    for view in json.loads((real.parent / "truth.json").read_text())["views"]:
        for side in ("left", "right"):
            if view[side] == real.name:
                return np.asarray(view[f"corners_{side}_px"], np.float64)
    raise KeyError(f"{real.name} is not in {real.parent / 'truth.json'}")


def detections(gray: np.ndarray, truth: np.ndarray, size: tuple[int, int]) -> dict:
    out = {}
    ok, sb = cv2.findChessboardCornersSB(gray, size, flags=SB_FLAGS)
    if ok:
        sb = align_corner_order(truth, sb.reshape(-1, 2).astype(np.float64))
        out["SB (default)"] = sb
        out["SB + cornerSubPix 11x11"] = cv2.cornerSubPix(
            gray, sb.reshape(-1, 1, 2).astype(np.float32), (5, 5), (-1, -1),
            SUBPIX_CRITERIA).reshape(-1, 2).astype(np.float64)
        out["SB + saddle fit"] = refine_corners_saddle(gray, sb, size)
    classic = _classic(gray, size)
    if classic is not None:
        out["classic + cornerSubPix"] = align_corner_order(truth, classic)
    return out


def second_difference(truth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    cols, rows = size
    g = truth.reshape(rows, cols, 2)
    lap = np.full_like(g, np.nan)
    lap[1:-1, 1:-1] = g[2:, 1:-1] + g[:-2, 1:-1] + g[1:-1, 2:] + g[1:-1, :-2] - 4 * g[1:-1, 1:-1]
    return lap.reshape(-1, 2)


def main(folder, corners="10x7"):
    size = parse_corners(corners)
    errors: dict[str, list] = {}
    for image in sorted(Path(folder).glob("*.jpg")) + sorted(Path(folder).glob("*.png")):
        gray = cv2.imread(str(image), cv2.IMREAD_GRAYSCALE)
        truth = truth_corners(image)
        for name, found in detections(gray, truth, size).items():
            errors.setdefault(name, []).append((found - truth, truth))
    centre = np.array([gray.shape[1] - 1, gray.shape[0] - 1]) / 2.0
    print("| corners from | images | mean dx / dy px | RMS px (all) | RMS px (images within 1 px) "
          "| radial px per 1000 px | towards the larger squares, px per px |")
    print("|---|---|---|---|---|---|---|")
    for name, rows in errors.items():
        e = np.concatenate([r[0] for r in rows])
        p = np.concatenate([r[1] for r in rows])
        good = np.concatenate([r[0] for r in rows if np.abs(r[0]).max() <= 1.0])
        d = p - centre
        radius = np.linalg.norm(d, axis=1)
        radial = np.sum(e * d / radius[:, None], axis=1)
        slope = np.linalg.lstsq(np.stack([np.ones_like(radius), radius / 1000.0], 1), radial,
                                rcond=None)[0][1]
        along, length = [], []
        for err, truth in rows:
            if np.abs(err).max() > 1.0:
                continue
            lap = second_difference(truth, size)
            ok = np.isfinite(lap[:, 0])
            n = np.linalg.norm(lap[ok], axis=1)
            along.append(np.sum(err[ok] * lap[ok], axis=1) / n)
            length.append(n)
        along, length = np.concatenate(along), np.concatenate(length)
        pull = float(np.sum(along * length) / np.sum(length * length))

        def rms(x):
            return float(np.sqrt(np.mean(np.sum(x ** 2, axis=1))))

        print(f"| {name} | {len(rows)} | {e[:, 0].mean():+.4f} / {e[:, 1].mean():+.4f} | "
              f"{rms(e):.3f} | {rms(good):.3f} | {slope:+.3f} | {pull:+.4f} |")


if __name__ == "__main__":
    main(*sys.argv[1:])
