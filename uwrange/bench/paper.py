"""The paper's Tables 3-4 on the bundled scenes: calibrations per medium, image variants, ROI vs full frame.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.options import Progress
from uwrange.bench.truth import TRUTH_FILE, read_truth, rig_from_truth, scene_truth
from uwrange.calib.board import BoardSpec
from uwrange.calib.model import StereoCalibration
from uwrange.calib.run import run_calibration
from uwrange.calib.water_models import derive_water_calibration, housed_air_calibration
from uwrange.errors import DatasetError
from uwrange.io.images import read_image
from uwrange.optics.refraction import FlatPort
from uwrange.pipeline.config import RunConfig
from uwrange.pipeline.request import MeasureRequest, TargetSource
from uwrange.pipeline.run import Pipeline
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

#: The paper's variants, in the column order of its Tables 3 and 4.
PAPER_VARIANTS = ("mixed", "generated", "target", "original")


def prepare_calibrations(root: Path, work_dir: Path, *, progress: Progress | None = None
                         ) -> tuple[dict[str, StereoCalibration], dict[str, Any]]:
    """Calibrate the bundled air and water sets and derive the water models from air.

    Returns the calibrations by row name and a summary (RMS, f ratio, baseline) for the report.
    The port (d, t, n_g) and water index given to the derived models are the datasheet values
    a user would know (here: the renderer's), not fitted.
    """
    board = BoardSpec(10, 7, 0.022)
    water_truth = read_truth(root / "water", require=("water_index", "rig.port_left"))
    n_w = float(water_truth["water_index"])
    p = water_truth["rig"]["port_left"]
    port = FlatPort(p["distance_m"], p["thickness_m"], p["glass_index"])
    results = {}
    for medium in ("air", "water"):
        if progress:
            progress(f"calibrating calib_data/{medium}")
        results[medium] = run_calibration(root / medium, board, output=work_dir / f"{medium}.yaml",
                                          medium=medium, water_index=n_w if medium == "water" else None,
                                          workers=2)
    air, water = results["air"].calibration, results["water"].calibration
    rig_water = rig_from_truth(water_truth, source=str(root / "water" / TRUTH_FILE))
    # A housing used in air still has its plate: rays are shifted, not bent, and the virtual
    # centre sits Delta_air = (1/n_g - 1) t in front of the lens (docs/optics.md §1.4, n_w = 1).
    truth_air = truth_air_calibration(rig_water.in_medium(1.0))
    calibs = {
        "air calibration": air,
        "air calibration + port shift": housed_air_calibration(air, port),
        "truth (air)": truth_air,
        "truth (air) + port shift": housed_air_calibration(truth_air, port),
        "in-water calibration (paper)": water,
        "air + paraxial": derive_water_calibration(air, model="paraxial", water_index=n_w),
        "air + radial": derive_water_calibration(air, model="radial", water_index=n_w, port=port,
                                                 use_centre_shift=False),
        "air + radial + shift": derive_water_calibration(air, model="radial", water_index=n_w,
                                                         port=port, use_centre_shift=True),
        "truth + radial + shift": truth_water_calibration(rig_water),
    }
    true_f = rig_water.left.K[0, 0]
    summary = {
        "water_index_true": n_w, "port": {"distance_m": port.distance_m, "thickness_m": port.thickness_m,
                                           "glass_index": port.glass_index},
        "air": {"rms_px": air.rms_px, "fx_left": float(air.K_left[0, 0]), "fx_left_true": float(true_f),
                "baseline_m": float(np.linalg.norm(air.T)), "views_used": len(air.view_names)},
        "water": {"rms_px": water.rms_px, "fx_left": float(water.K_left[0, 0]),
                  "baseline_m": float(np.linalg.norm(water.T)), "views_used": len(water.view_names),
                  "f_ratio_left": float(water.K_left[0, 0] / air.K_left[0, 0]),
                  "f_ratio_right": float(water.K_right[0, 0] / air.K_right[0, 0])},
        "baseline_true_m": float(np.linalg.norm(rig_water.camera_centre("right"))),
    }
    return calibs, summary


# ---------------------------------------------------------------------------- paper tables

def _segmenter_or_none(config: RunConfig):
    """The configured (or bundled) segmenter, or None when there is no model file."""
    from uwrange.errors import ModelError

    try:
        return Pipeline.load_segmenter(config)
    except ModelError:
        return None


def _source(folder: Path, segmenter) -> TargetSource:
    """The model when there is one, else the scene's truth mask (reported as roi_source)."""
    return TargetSource("model") if segmenter is not None else TargetSource(
        "mask", mask_path=folder / "target_mask.png")


def _row(scene: dict, model: str, variant: str, matching: str, result) -> dict[str, Any]:
    target = result.targets[0] if result.targets else None
    measured = target.depth_m if target is not None else math.nan
    return {"scene": scene["name"], "medium": scene["medium"], "truth_m": scene["truth_m"],
            "water_type": scene["water_type"],
            "nominal_m": scene["nominal_m"], "model": model, "variant": variant, "matching": matching,
            "measured_m": measured,
            "rel_error": (measured - scene["truth_m"]) / scene["truth_m"] if math.isfinite(measured) else math.nan,
            "uncertainty_m": target.uncertainty_m if target is not None else math.nan,
            "reliable": bool(target.reliable) if target is not None else False,
            "valid_fraction": target.valid_fraction if target is not None else 0.0,
            "time_ms": result.compute_ms, "timing_ms": dict(result.timing_ms)}


def paper_tables(root: Path, calibs: dict[str, StereoCalibration], config: RunConfig, *,
                 progress: Progress | None = None) -> list[dict[str, Any]]:
    """Rows of the paper's Tables 3 (air) and 4 (water), plus ROI and refraction-model rows."""
    scenes = sorted(p for p in (root / "scenes").iterdir() if (p / TRUTH_FILE).is_file())
    if not scenes:
        raise DatasetError(f"expected scene folders with truth.json in {root / 'scenes'}, got none")
    pipelines: dict[str, Pipeline] = {}
    segmenter = _segmenter_or_none(config)

    def pipe(name: str) -> Pipeline:
        if name not in pipelines:
            pipelines[name] = Pipeline(calibs[name], config, segmenter=segmenter)
        return pipelines[name]

    rows = []
    for folder in scenes:
        scene = scene_truth(folder)
        left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
        if progress:
            progress(f"paper table: {scene['name']}")
        paper_model = "air calibration" if scene["medium"] == "air" else "in-water calibration (paper)"
        p = pipe(paper_model)
        source = _source(folder, segmenter)
        # Without a model only the original variant can run (the others mask both images).
        for variant in PAPER_VARIANTS if segmenter is not None else ("original",):
            res = p.measure_pair(left, right, MeasureRequest(source=source, full_frame=True, variant=variant))
            rows.append(_row(scene, paper_model, variant, "full-frame", res))
        models = (["air calibration", "air calibration + port shift", "truth (air)",
                   "truth (air) + port shift"] if scene["medium"] == "air" else
                  ["in-water calibration (paper)", "air + paraxial", "air + radial",
                   "air + radial + shift", "truth + radial + shift"])
        # Our pipeline as a user runs it: the paper's calibration, segmentation, ROI matching.
        res = p.measure_pair(left, right, MeasureRequest(source=source))
        rows.append(_row(scene, paper_model, "original", "roi", res) | {"roi_source": source.kind.value})
        # The refraction models compared on the truth mask, so segmentation errors do not mix in.
        truth_mask = TargetSource("mask", mask_path=folder / "target_mask.png")
        for model in models:
            res = pipe(model).measure_pair(left, right, MeasureRequest(source=truth_mask))
            rows.append(_row(scene, model, "original", "roi-truth-mask", res) | {"roi_source": "truth mask"})
    return rows
