"""What the fault-run scripts share (not a test module): a folder sequence of one small scene.

``fault_jobs_kill.py`` and ``fault_dask.py`` measure N hard-linked copies of one rendered
160x120 pair, so that a run lasts long enough to be interrupted and every row is comparable.
"""
import os
import tempfile
from pathlib import Path

from uwrange.calib.file import write_calibration
from uwrange.synth.bundle import write_scene
from uwrange.synth.rig import default_rig
from uwrange.synth.scenes import PipeSceneSpec
from uwrange.synth.truth import truth_water_calibration


def sequence_folders(n_frames: int, prefix: str) -> tuple[Path, Path]:
    """``(root, calibration)``: ``root/left`` and ``root/right`` hold ``n_frames`` pairs."""
    root = Path(tempfile.mkdtemp(prefix=prefix))
    rig = default_rig((160, 120), medium_index=1.34)
    write_scene(root / "s", rig, PipeSceneSpec(0.8, "clear", seed=1), supersample=1)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    for side in ("left", "right"):
        (root / side).mkdir()
        for k in range(n_frames):
            os.link(root / "s" / f"{side}.jpg", root / side / f"f{k:04d}.jpg")
    return root, calib
