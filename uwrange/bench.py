"""``uwrange bench``: speed and accuracy against ground truth; the paper's Tables 3-4 reproduced.

Sections (each a plain dict in the report, JSON-ready):

- ``environment``: CPU, cores, library versions, git commit (every number depends on them).
- ``calibration``: the bundled air and water sets calibrated as a user would (``uwrange
  calibrate``), and the water models derived from the air calibration.
- ``paper_tables``: for each scene of ``calib_data/scenes`` and image variant (mixed, generated,
  target map, original: full-frame matching, as the paper did), the measured distance, relative
  error and time; plus our ROI pipeline and the refraction models as extra rows.
- ``speed``: per-stage medians (and IQR) over repeats after a warm-up, ROI vs full frame, per
  matcher mode, and match time vs target area fraction; ratios are computed within one run.
- ``datasets``: disparity and depth metrics on datasets with ground truth
  (:mod:`uwrange.bench_datasets`).

The truth distance of a scene is the median truth depth Z over the truth target mask (physical
left camera); the measured one is the median depth of the largest segmented target.
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange import __version__
from uwrange.board import BoardSpec
from uwrange.calibration import run_calibration
from uwrange.calibration_io import StereoCalibration
from uwrange.config import MatchOptions, RunConfig
from uwrange.errors import DatasetError
from uwrange.matching import match_stereo
from uwrange.pipeline import COMPUTE_STAGES, Pipeline, RoiSource, read_image
from uwrange.refract_models import derive_water_calibration, housed_air_calibration
from uwrange.refraction import FlatPort
from uwrange.roi import area_fraction, crop_window, merge_windows
from uwrange.synth.rig import rig_from_dict
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration
from uwrange.timing import median_and_spread

__all__ = ["BenchOptions", "run_bench", "environment", "format_report", "write_plots",
           "BENCH_FORMAT"]

BENCH_FORMAT = "uwrange-bench/1"
Progress = Callable[[str], None]

#: The paper's variants, in the column order of its Tables 3 and 4.
PAPER_VARIANTS = ("mixed", "generated", "target", "original")


@dataclass(frozen=True)
class BenchOptions:
    """What to run.

    repeats : timed runs per configuration (after one warm-up); medians are reported.
    modes : matcher modes of the speed section.
    speed_scene : scene of the speed section (1280x960).
    sections : subset of ('paper', 'speed', 'datasets').
    """

    repeats: int = 3
    modes: tuple[str, ...] = ("sgbm3way", "sgbm", "bm")
    speed_scene: str = "water_0.80"
    min_distance_m: float = 0.25
    max_distance_m: float = 5.0
    sections: tuple[str, ...] = ("paper", "speed", "datasets")


def environment() -> dict[str, Any]:
    """Machine and library versions (timings are meaningless without them)."""
    import onnxruntime

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:
        pass
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                                cwd=Path(__file__).parent, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {"uwrange": __version__, "git_commit": commit, "python": platform.python_version(),
            "platform": platform.platform(), "cpu": cpu, "cores": os.cpu_count(),
            "opencv": cv2.__version__, "numpy": np.__version__, "onnxruntime": onnxruntime.__version__,
            "opencv_threads": cv2.getNumThreads()}


# ---------------------------------------------------------------------------- calibrations

def _truth(folder: Path) -> dict:
    path = folder / "truth.json"
    if not path.is_file():
        raise DatasetError(f"expected a truth.json in {folder} (a calib_data set), got none")
    return json.loads(path.read_text())


def prepare_calibrations(root: Path, work_dir: Path, *, progress: Progress | None = None
                         ) -> tuple[dict[str, StereoCalibration], dict[str, Any]]:
    """Calibrate the bundled air and water sets and derive the water models from air.

    Returns the calibrations by row name and a summary (RMS, f ratio, baseline) for the report.
    The port (d, t, n_g) and water index given to the derived models are the datasheet values
    a user would know (here: the renderer's), not fitted.
    """
    board = BoardSpec(10, 7, 0.022)
    water_truth = _truth(root / "water")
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
    rig_water = rig_from_dict(water_truth["rig"])
    # A housing used in air still has its plate: rays are shifted, not bent, and the virtual
    # centre sits Delta_air = (1/n_g - 1) t in front of the lens (refraction.md §1.4, n_w = 1).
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


def _source(folder: Path, segmenter) -> RoiSource:
    """The model when there is one, else the scene's truth mask (reported as roi_source)."""
    return RoiSource("model") if segmenter is not None else RoiSource(
        "mask", mask_path=folder / "target_mask.png")


def _scene_truth(folder: Path) -> dict:
    t = _truth(folder)
    return {"name": folder.name, "medium": t["medium"], "truth_m": t["target"]["median_depth_m"],
            "nominal_m": t["target"]["nominal_distance_m"], "water_type": t.get("water_type")}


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
    scenes = sorted(p for p in (root / "scenes").iterdir() if (p / "truth.json").is_file())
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
        scene = _scene_truth(folder)
        left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
        if progress:
            progress(f"paper table: {scene['name']}")
        paper_model = "air calibration" if scene["medium"] == "air" else "in-water calibration (paper)"
        p = pipe(paper_model)
        source = _source(folder, segmenter)
        # Without a model only the original variant can run (the others mask both images).
        for variant in PAPER_VARIANTS if segmenter is not None else ("original",):
            res = p.measure_pair(left, right, source=source, full_frame=True, variant=variant)
            rows.append(_row(scene, paper_model, variant, "full-frame", res))
        models = (["air calibration", "air calibration + port shift", "truth (air)",
                   "truth (air) + port shift"] if scene["medium"] == "air" else
                  ["in-water calibration (paper)", "air + paraxial", "air + radial",
                   "air + radial + shift", "truth + radial + shift"])
        # Our pipeline as a user runs it: the paper's calibration, segmentation, ROI matching.
        res = p.measure_pair(left, right, source=source)
        rows.append(_row(scene, paper_model, "original", "roi", res) | {"roi_source": source.kind})
        # The refraction models compared on the truth mask, so segmentation errors do not mix in.
        truth_mask = RoiSource("mask", mask_path=folder / "target_mask.png")
        for model in models:
            res = pipe(model).measure_pair(left, right, source=truth_mask)
            rows.append(_row(scene, model, "original", "roi-truth-mask", res) | {"roi_source": "truth mask"})
    return rows


# ---------------------------------------------------------------------------- speed

def _spread_dict(samples: list[float]) -> dict[str, float]:
    s = median_and_spread(samples)
    return {"median": s.median, "iqr": s.iqr, "min": s.min, "max": s.max, "n": s.n}


def _stage_medians(runs: list[dict[str, float]]) -> dict[str, dict[str, float]]:
    keys = [k for k in runs[0] if k != "load"]
    return {k: _spread_dict([r.get(k, 0.0) for r in runs]) for k in keys}


def speed(root: Path, calib: StereoCalibration, config: RunConfig, options: BenchOptions, *,
          progress: Progress | None = None) -> dict[str, Any]:
    """ROI vs full-frame per-stage medians per matcher mode, and match time vs area fraction."""
    folder = root / "scenes" / options.speed_scene
    if not (folder / "left.jpg").is_file():
        raise DatasetError(f"expected the speed scene at {folder}, got no left.jpg")
    left, right = read_image(folder / "left.jpg"), read_image(folder / "right.jpg")
    segmenter = _segmenter_or_none(config)
    out: dict[str, Any] = {"scene": options.speed_scene, "image_size": list(calib.image_size),
                           "repeats": options.repeats, "modes": {},
                           "roi_source": "model" if segmenter is not None else "truth mask"}
    for mode in options.modes:
        if progress:
            progress(f"speed: {mode}")
        cfg = replace(config, matcher=replace(config.matcher, mode=mode))
        p = Pipeline(calib, cfg, segmenter=segmenter)
        out["modes"][mode] = _speed_of(p, left, right, _source(folder, segmenter), options.repeats)
        # The same with the truth target mask: the pipeline's speed without the segmenter's
        # false positives (each extra blob adds a window).
        out.setdefault("modes_truth_mask", {})[mode] = _speed_of(
            p, left, right, RoiSource("mask", mask_path=folder / "target_mask.png"), options.repeats)
    out["area_sweep"] = area_sweep(left, right, calib, config, repeats=options.repeats)
    return out


def _speed_of(p: Pipeline, left: np.ndarray, right: np.ndarray, source: RoiSource,
              repeats: int) -> dict[str, Any]:
    """Median stage times of the ROI pipeline and of full-frame matching (same masks)."""
    roi_runs, full_runs, fraction = [], [], math.nan
    for k in range(repeats + 1):  # the first run is the warm-up
        roi = p.measure_pair(left, right, source=source)
        full = p.measure_full_frame(left, right, roi.target_masks)
        fraction = p.windows_fraction(roi)
        if k:
            roi_runs.append(dict(roi.timing_ms))
            full_runs.append(dict(full.timing_ms))
    roi_med, full_med = _stage_medians(roi_runs), _stage_medians(full_runs)
    return {"roi": roi_med, "full_frame": full_med, "matched_area_fraction": fraction,
            "targets": len(roi.targets), "num_disparities": p.matcher.num_disparities,
            "speedup_total": full_med["total"]["median"] / roi_med["total"]["median"],
            "speedup_match": full_med["match"]["median"] / roi_med["match"]["median"]}


def area_sweep(left: np.ndarray, right: np.ndarray, calib: StereoCalibration, config: RunConfig, *,
               repeats: int, fractions=(0.02, 0.05, 0.1, 0.25, 0.5, 1.0)) -> list[dict[str, Any]]:
    """Match time of a centred target box of each area fraction (3-way SGBM), vs full frame."""
    p = Pipeline(calib, config)
    rl, rr = p.rectification.rectify_pair(left, right)
    gl, gr = cv2.cvtColor(rl, cv2.COLOR_BGR2GRAY), cv2.cvtColor(rr, cv2.COLOR_BGR2GRAY)
    w, h = calib.image_size
    rows = []
    for frac in fractions:
        bw, bh = max(8, int(w * math.sqrt(frac))), max(8, int(h * math.sqrt(frac)))
        box = ((w - bw) // 2, (h - bh) // 2, bw, bh)
        windows = None if frac >= 1.0 else merge_windows([crop_window(
            box, image_size_wh=(w, h), min_disparity=p.matcher.min_disparity,
            num_disparities=p.matcher.num_disparities, margin_px=config.matcher.margin_px)])
        times = []
        for k in range(repeats + 1):
            t0 = cv2.getTickCount()
            match_stereo(gl, gr, p.matcher, windows=windows)
            if k:
                times.append(1000.0 * (cv2.getTickCount() - t0) / cv2.getTickFrequency())
        rows.append({"target_area_fraction": frac,
                     "matched_area_fraction": 1.0 if windows is None else area_fraction(windows, (w, h)),
                     "match_ms": _spread_dict(times)})
    full = rows[-1]["match_ms"]["median"]
    for r in rows:
        r["speedup"] = full / r["match_ms"]["median"]
    return rows


# ---------------------------------------------------------------------------- driver

def run_bench(root: str | Path, *, work_dir: str | Path, options: BenchOptions = BenchOptions(),
              progress: Progress | None = None) -> dict[str, Any]:
    """Run the bench on a ``calib_data``-like folder (``air/``, ``water/``, ``scenes/``), or only
    dataset accuracy on any other dataset folder.

    Raises
    ------
    DatasetError
        Missing files or an unknown layout (the message names the file).
    """
    root, work = Path(root), Path(work_dir)
    work.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {"format": BENCH_FORMAT, "environment": environment(), "root": str(root),
                           "options": {"repeats": options.repeats, "modes": list(options.modes),
                                       "working_range_m": [options.min_distance_m, options.max_distance_m]}}
    bundled = all((root / d).is_dir() for d in ("air", "water", "scenes"))
    config = RunConfig(min_distance_m=options.min_distance_m, max_distance_m=options.max_distance_m,
                       matcher=MatchOptions())
    if bundled and ({"paper", "speed"} & set(options.sections)):
        calibs, summary = prepare_calibrations(root, work, progress=progress)
        doc["calibration"] = summary
        if "paper" in options.sections:
            doc["paper_tables"] = paper_tables(root, calibs, config, progress=progress)
        if "speed" in options.sections:
            doc["speed"] = speed(root, calibs["in-water calibration (paper)"], config, options,
                                 progress=progress)
    if "datasets" in options.sections:
        from uwrange.bench_datasets import evaluate_dataset

        target = root / "scenes" if bundled else root
        if progress:
            progress(f"dataset accuracy: {target}")
        report = evaluate_dataset(target)
        doc["datasets"] = report.to_dict()
        doc["datasets_table"] = report.format_table()
    return doc


# ---------------------------------------------------------------------------- presenting

def _fmt_pct(x: float) -> str:
    return "   n/a" if not math.isfinite(x) else f"{100 * x:+6.2f}%"


def format_report(doc: dict[str, Any]) -> str:
    """Terminal tables: the paper's layout, model comparison, speed and area sweep."""
    lines = [f"uwrange bench  ({doc['environment']['cpu']}, {doc['environment']['cores']} cores, "
             f"OpenCV {doc['environment']['opencv']}, commit {doc['environment']['git_commit']})"]
    cal = doc.get("calibration")
    if cal:
        a, w = cal["air"], cal["water"]
        lines.append(f"calibration: air RMS {a['rms_px']['stereo']:.3f} px, fx {a['fx_left']:.2f} "
                     f"(true {a['fx_left_true']:.2f}), B {1000 * a['baseline_m']:.2f} mm "
                     f"(true {1000 * cal['baseline_true_m']:.2f}); water RMS {w['rms_px']['stereo']:.3f} px, "
                     f"f_water/f_air {w['f_ratio_left']:.4f} / {w['f_ratio_right']:.4f} "
                     f"(n_w {cal['water_index_true']}), B {1000 * w['baseline_m']:.2f} mm")
    rows = doc.get("paper_tables") or []
    for medium, title in (("air", "Table 3 (air)"), ("water", "Table 4 (water)")):
        sel = [r for r in rows if r["medium"] == medium and r["matching"] == "full-frame"]
        if not sel:
            continue
        lines.append(f"\n{title}: measured distance (m) and relative error, full-frame SGBM, "
                     "paper's calibration method")
        lines.append(f"{'scene':<20}{'truth':>8}" + "".join(f"{v:>20}" for v in PAPER_VARIANTS) + f"{'uwrange ROI':>20}")
        for scene in sorted({r["scene"] for r in sel}, key=lambda s: (_scene_truth_m(rows, s), s)):
            cells = []
            for v in PAPER_VARIANTS:
                r = next(r for r in sel if r["scene"] == scene and r["variant"] == v)
                cells.append(f"{r['measured_m']:8.4f} {_fmt_pct(r['rel_error'])}{'' if r['reliable'] else '*':1}")
            roi = next((r for r in rows if r["scene"] == scene and r["matching"] == "roi"
                        and r["model"] == sel[0]["model"]), None)
            cells.append("" if roi is None else f"{roi['measured_m']:8.4f} {_fmt_pct(roi['rel_error'])}")
            lines.append(f"{scene:<20}{_scene_truth_m(rows, scene):8.4f}" + "".join(f"{c:>20}" for c in cells))
        times = []
        for v in PAPER_VARIANTS:
            t = [r["time_ms"] for r in sel if r["variant"] == v]
            times.append(f"{np.median(t):.0f} ms")
        roi_t = [r["time_ms"] for r in rows if r["medium"] == medium and r["matching"] == "roi"
                 and r["model"] == sel[0]["model"]]
        lines.append(f"{'median time':<28}" + "".join(f"{t:>20}" for t in times)
                     + f"{(f'{np.median(roi_t):.0f} ms' if roi_t else ''):>20}")
        lines.append("(* = flagged unreliable by uwrange)")
    roi_rows = [r for r in rows if r["matching"] == "roi-truth-mask"]
    if roi_rows:
        lines.append("\nRefraction models (ROI pipeline on the truth target mask): relative error of "
                     "the target distance")
        models = list(dict.fromkeys(r["model"] for r in roi_rows))
        lines.append(f"{'scene':<20}" + "".join(f"{m[:22]:>24}" for m in models))
        for scene in sorted({r["scene"] for r in roi_rows}, key=lambda s: (_scene_truth_m(rows, s), s)):
            cells = []
            for m in models:
                r = next((r for r in roi_rows if r["scene"] == scene and r["model"] == m), None)
                cells.append("" if r is None else _fmt_pct(r["rel_error"]))
            lines.append(f"{scene:<20}" + "".join(f"{c:>24}" for c in cells))
    sp = doc.get("speed")
    if sp:
        lines.append(f"\nSpeed on {sp['scene']} ({sp['image_size'][0]}x{sp['image_size'][1]}), "
                     f"median of {sp['repeats']} after a warm-up (ms)")
        lines.append(f"{'mode':<10}{'targets':<14}{'ROI total':>10}{'match':>8}{'segment':>9}"
                     f"{'full total':>11}{'match':>8}{'speed-up':>10}{'match x':>9}{'area':>7}")
        for key, label in (("modes", f"{sp.get('roi_source', 'model')}"), ("modes_truth_mask", "truth mask")):
            for mode, m in sp.get(key, {}).items():
                lines.append(
                    f"{mode:<10}{label + ' (' + str(m.get('targets', '?')) + ')':<14}"
                    f"{m['roi']['total']['median']:10.1f}{m['roi']['match']['median']:8.1f}"
                    f"{m['roi'].get('segment', {}).get('median', math.nan):9.1f}"
                    f"{m['full_frame']['total']['median']:11.1f}{m['full_frame']['match']['median']:8.1f}"
                    f"{m['speedup_total']:9.2f}x{m['speedup_match']:8.2f}x"
                    f"{100 * m['matched_area_fraction']:6.1f}%")
        lines.append("(ROI total = rectify + segment + match + range; full = rectify + full-frame "
                     "match + range, same matcher and working range)")
        lines.append("area sweep (3-way): target area -> matched area, match ms, speed-up")
        for r in sp["area_sweep"]:
            lines.append(f"  {100 * r['target_area_fraction']:5.1f}% -> {100 * r['matched_area_fraction']:5.1f}%"
                         f"  {r['match_ms']['median']:8.1f} ms  {r['speedup']:5.2f}x")
    if doc.get("datasets_table"):
        lines.append("\nDataset accuracy (full-frame SGBM 3-way, truth calibration for rendered scenes)")
        lines.append(doc["datasets_table"])
    return "\n".join(lines)


def _scene_truth_m(rows: list[dict], scene: str) -> float:
    return next(r["truth_m"] for r in rows if r["scene"] == scene)


def write_plots(doc: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """error_vs_distance.png, time_per_stage.png, area_vs_time.png (whatever sections exist)."""
    from uwrange.outputs import write_png
    from uwrange.plots import bar_chart, line_chart

    out = Path(out_dir)
    written = []
    rows = doc.get("paper_tables") or []
    roi_rows = [r for r in rows if r["matching"] == "roi-truth-mask"]
    for medium in ("water", "air"):
        sel_rows = [r for r in roi_rows if r["medium"] == medium]
        if not sel_rows:
            continue
        series = {}
        for m in dict.fromkeys(r["model"] for r in sel_rows):
            sel = sorted((r for r in sel_rows if r["model"] == m and "turbid" not in r["scene"]
                          and "corner" not in r["scene"]), key=lambda r: r["truth_m"])
            series[m] = ([r["truth_m"] for r in sel], [100 * r["rel_error"] for r in sel])
        written.append(write_png(out / f"error_vs_distance_{medium}.png", line_chart(
            series, title=f"Relative error of the target distance, {medium} (truth mask)",
            xlabel="true distance (m)", ylabel="error (%)", zero_line=True, size_wh=(1000, 520))))
    sp = doc.get("speed")
    if sp:
        stages = list(COMPUTE_STAGES)
        groups, series = [], {s: [] for s in stages}
        modes = sp.get("modes_truth_mask") or sp["modes"]
        for mode, m in modes.items():
            for kind in ("roi", "full_frame"):
                groups.append(f"{mode} {'ROI' if kind == 'roi' else 'full'}")
                for s in stages:
                    series[s].append(m[kind].get(s, {}).get("median", 0.0))
        written.append(write_png(out / "time_per_stage.png", bar_chart(
            groups, series, ylabel="ms",
            title=f"Time per stage, median ms ({sp['scene']}, "
                  f"{'truth mask' if sp.get('modes_truth_mask') else sp.get('roi_source', 'model')})")))
        sweep = sp["area_sweep"]
        written.append(write_png(out / "area_vs_time.png", line_chart(
            {"match (3-way)": ([100 * r["target_area_fraction"] for r in sweep],
                               [r["match_ms"]["median"] for r in sweep])},
            title="Match time vs target area", xlabel="target area (% of image)", ylabel="ms")))
    return written
