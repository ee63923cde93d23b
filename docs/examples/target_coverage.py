"""Split a rendered scene's ranging error into the calibration's part and the pixels' part.

Usage (from the repository root; a scene of `uwrange synth scene|dataset`, a calibration):

    python docs/examples/target_coverage.py SCENE_DIR CALIB.yaml

`measure --mask target_mask.png` reports the median depth of the target pixels it could
match; the scene's truth is the median over the whole mask. With the calibration's ports
(`raytrace`), this traces every matched target pixel, compares it with the renderer's depth at
the same raw pixel (the per-pixel error: calibration and matcher), and takes the truth median
over the matched pixels only (the coverage error: which pixels are kept). Their sum is the
reported error (docs/refractive-calibration.md, "B at 0.3 m").
"""

import json
import sys
from pathlib import Path

import cv2
import numpy as np

from uwrange.io.images import read_image
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline


def main(scene, calib):
    scene = Path(scene)
    truth = json.loads((scene / "truth.json").read_text())
    depth = cv2.imread(str(scene / "depth.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    depth *= truth["depth_png_unit_m"]
    pipe = Pipeline(calib, RunConfig(min_distance_m=0.25, max_distance_m=3.5))
    if pipe.triangulator is None:
        sys.exit("expected a calibration with its ports (raytrace)")
    res = pipe.measure_pair(read_image(scene / "left.jpg"), read_image(scene / "right.jpg"),
                            MeasureRequest(source=TargetSource(
                                kind="mask", mask_path=scene / "target_mask.png")))
    target, mask, disp = res.targets[0], res.target_masks[0], res.disparity_px
    rows, cols = np.nonzero(mask & np.isfinite(disp))
    z = pipe.triangulator.points(cols.astype(float), rows.astype(float),
                                 disp[rows, cols].astype(float))[:, 2]
    # The renderer's depth at the raw pixel each rectified pixel samples.
    z_true = cv2.remap(depth, *pipe.rectification.map_left, cv2.INTER_NEAREST)[rows, cols]
    ok = np.isfinite(z) & (z_true > 0)
    z, z_true = z[ok], z_true[ok]
    whole = truth["target"]["median_depth_m"]
    print(f"reported  {100 * (target.depth_m / whole - 1):+.3f} % "
          f"({target.valid_px} of {target.target_px} target pixels matched)")
    print(f"per-pixel {100 * np.median(z / z_true - 1):+.3f} % (median of traced / true depth)")
    print(f"coverage  {100 * (np.median(z_true) / whole - 1):+.3f} % (true median of the matched "
          f"pixels against the whole mask's)")


if __name__ == "__main__":
    main(*sys.argv[1:])
