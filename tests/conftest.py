"""Shared fixtures: paths to bundled and public data, skipping cleanly when absent."""

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CALIB_DATA = ROOT / "calib_data"
SHARED_DATA = ROOT.parent / "shared" / "data"


def require(path: Path) -> Path:
    """Skip the test when ``path`` does not exist (e.g. ../shared is absent in a user's clone)."""
    if not path.exists():
        pytest.skip(f"needs {path}")
    return path


@pytest.fixture(scope="session")
def calib_data() -> Path:
    return require(CALIB_DATA / "scenes")


def water_scene(root: Path, size=(320, 240)) -> dict:
    """A rendered water scene (pipe at 0.7 m, seed 2) in ``root/s`` and the rig's true
    calibration (radial model) in ``root/calib.yaml``: the small fixture of the CLI tests."""
    import json

    from uwrange.calib.file import write_calibration
    from uwrange.synth.bundle import write_scene
    from uwrange.synth.rig import default_rig
    from uwrange.synth.scenes import PipeSceneSpec
    from uwrange.synth.truth import truth_water_calibration

    rig = default_rig(size, medium_index=1.34)
    write_scene(root / "s", rig, PipeSceneSpec(0.7, "clear", seed=2), supersample=1)
    calib = write_calibration(truth_water_calibration(rig), root / "calib.yaml")
    truth = json.loads((root / "s" / "truth.json").read_text())["target"]
    d = root / "s"
    return {"dir": d, "left": d / "left.jpg", "right": d / "right.jpg",
            "mask": d / "target_mask.png", "calib": calib, "truth_m": truth["median_depth_m"],
            "root": root}


def truth_mask_depth(scene: Path, calib: Path) -> tuple[float, float]:
    """``uwrange measure`` of a rendered scene on its truth mask with ``calib``, through the
    CLI: ``(measured depth, truth median depth)`` in m."""
    import json

    from click.testing import CliRunner

    from uwrange.cli import main

    res = CliRunner().invoke(main, [
        "measure", str(scene / "left.jpg"), str(scene / "right.jpg"), "--calib", str(calib),
        "--mask", str(scene / "target_mask.png"), "--json", "--quiet",
        "--min-distance", "0.25", "--max-distance", "5"])
    assert res.exit_code == 0, res.output
    truth = json.loads((scene / "truth.json").read_text())["target"]["median_depth_m"]
    return json.loads(res.stdout)["targets"][0]["depth_m"], truth


def exact_views(board, truth: dict, noise_px: float = 0.0, seed: int = 0):
    """The exact projected corners of a rendered calibration set's ``truth.json`` (plus
    Gaussian noise of ``noise_px``) as :class:`~uwrange.calib.zhang.StereoViews`."""
    import numpy as np

    from uwrange.calib.zhang import StereoViews

    rng = np.random.default_rng(seed)
    left, right = [], []
    for view in truth["views"]:
        for out, key in ((left, "corners_left_px"), (right, "corners_right_px")):
            c = np.array(view[key], np.float64)
            out.append(c + rng.normal(0.0, noise_px, c.shape))
    n = len(left)
    return StereoViews(tuple(f"v{i:02d}" for i in range(n)), tuple(left), tuple(right),
                       ("exact",) * n, tuple(truth["rig"]["left"]["image_size"]), board)
