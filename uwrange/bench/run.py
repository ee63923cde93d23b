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
- ``stream`` (only when asked for): a 48-frame folder stream of the water scenes through the
  sequence path and through the OpenCV glue, one process, frames per second
  (:mod:`uwrange.bench.stream`).
- ``datasets``: disparity and depth metrics on datasets with ground truth
  (:mod:`uwrange.bench.evaluate`).
- ``lengths`` (only when asked for): rendered known lengths measured by uwrange (left points
  only, and both given) and by the OpenCV glue, with the in-water and the refractive
  calibration (:mod:`uwrange.bench.lengths`).

The truth distance of a scene is the median truth depth Z over the truth target mask (physical
left camera); the measured one is the median depth of the largest segmented target.
"""

from __future__ import annotations

import math
import os
import platform
import subprocess
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from uwrange import __version__
from uwrange.bench.options import BenchOptions, Progress
from uwrange.bench.paper import PAPER_VARIANTS, paper_tables, prepare_calibrations
from uwrange.bench.speed import folder_speeds, scene_speeds, speed
from uwrange.bench.truth import _scene_truth_m
from uwrange.errors import DatasetError
from uwrange.pipeline.config import MatchOptions, RunConfig
from uwrange.pipeline.run import COMPUTE_STAGES, Pipeline
from uwrange.timing import median_and_spread

__all__ = ['run_bench', 'environment', 'format_report', 'write_plots', 'BENCH_FORMAT']

BENCH_FORMAT = "uwrange-bench/1"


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
    if options.scenes_calibration is not None:
        return _folder_bench(root, options, doc, progress)
    config = RunConfig(min_distance_m=options.min_distance_m, max_distance_m=options.max_distance_m,
                       matcher=MatchOptions())
    if bundled and ({"paper", "speed", "stream"} & set(options.sections)):
        calibs, summary = prepare_calibrations(root, work, progress=progress)
        doc["calibration"] = summary
        if "paper" in options.sections:
            doc["paper_tables"] = paper_tables(root, calibs, config, progress=progress)
        if "speed" in options.sections:
            doc["speed"] = speed(root, calibs["in-water calibration (paper)"], config, options,
                                 progress=progress)
            doc["speed"]["scenes"] = scene_speeds(
                # The air scenes are shot through the ports: the plate's shift belongs in their
                # calibration (docs/optics.md §1.4), as in Table 3's "+ port shift" column.
                root, {"water": calibs["in-water calibration (paper)"],
                       "air": calibs["air calibration + port shift"],
                       "refractive": refractive_calibration(root, work, progress=progress)},
                config, options.repeats, progress=progress)
        if "stream" in options.sections:
            from uwrange.bench.stream import stream_section

            doc["stream"] = stream_section(root, calibs["in-water calibration (paper)"], config,
                                           work, repeats=options.repeats, progress=progress)
    if "datasets" in options.sections:
        from uwrange.bench.evaluate import evaluate_dataset

        target = root / "scenes" if bundled else root
        if progress:
            progress(f"dataset accuracy: {target}")
        report = evaluate_dataset(target)
        doc["datasets"] = report.to_dict()
        doc["datasets_table"] = report.format_table()
    if "lengths" in options.sections:
        from uwrange.bench.lengths import lengths_calibrations, lengths_scenes, lengths_section

        if not bundled:
            raise DatasetError(f"expected a calib_data-like folder (air/, water/, scenes/) for "
                               f"the lengths section, got {root}")
        calibs = lengths_calibrations(root, work, progress=progress)
        doc["lengths"] = lengths_section(lengths_scenes(root, work, progress=progress), calibs,
                                         progress=progress)
    return doc


def refractive_calibration(root: Path, work: Path, *, progress: Progress | None = None):
    """The refractive calibration of ``root/water`` (``raytrace``, the lengths section's):
    ``work/water_refractive.yaml`` when an earlier run left it there, else calibrated now
    (:func:`uwrange.bench.lengths.lengths_calibrations`, a few minutes)."""
    from uwrange.calib.file import read_calibration

    path = work / "water_refractive.yaml"
    if path.is_file():
        return read_calibration(path)
    from uwrange.bench.lengths import lengths_calibrations

    return lengths_calibrations(root, work, progress=progress)["refractive (raytrace)"]


def _folder_bench(root: Path, options: BenchOptions, doc: dict[str, Any],
                  progress: Progress | None) -> dict[str, Any]:
    """``bench DIR --calib FILE``: every scene folder of DIR timed against the OpenCV glue."""
    from uwrange.calib.file import read_calibration

    config = RunConfig(min_distance_m=options.min_distance_m, max_distance_m=options.max_distance_m,
                       matcher=MatchOptions())
    calib = read_calibration(options.scenes_calibration)
    doc["options"]["calibration"] = str(options.scenes_calibration)
    from uwrange.bench.stream import is_sequence_folder, sequence_stream

    if is_sequence_folder(root):
        doc["sequence"] = sequence_stream(root, Pipeline(calib, config), repeats=options.repeats,
                                          progress=progress)
        return doc
    doc["speed"] = {"scenes_root": str(root),
                    "scenes_source": "target_mask.png" if options.use_masks else "bundled model",
                    "scenes": folder_speeds(root, calib, config, options.repeats,
                                            use_masks=options.use_masks, progress=progress)}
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
            times.append(f"{median_and_spread(t).median:.0f} ms")
        roi_t = [r["time_ms"] for r in rows if r["medium"] == medium and r["matching"] == "roi"
                 and r["model"] == sel[0]["model"]]
        lines.append(f"{'median time':<28}" + "".join(f"{t:>20}" for t in times)
                     + f"{(f'{median_and_spread(roi_t).median:.0f} ms' if roi_t else ''):>20}")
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
    if sp and sp.get("modes"):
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
        lines.append("(ROI total = rectify + segment + match + range; full = our rectify + full-frame "
                     "match with the mirrored left-right pass + range, same matcher and working range;"
                     " speed-up = against the plain OpenCV glue: rectify + one full-frame SGBM + "
                     "median)")
        lines.append("area sweep (3-way): target area -> matched area, match ms, speed-up")
        for r in sp["area_sweep"]:
            lines.append(f"  {100 * r['target_area_fraction']:5.1f}% -> {100 * r['matched_area_fraction']:5.1f}%"
                         f"  {r['match_ms']['median']:8.1f} ms  {r['speedup']:5.2f}x")
    if sp and sp.get("scenes"):
        lines += _scene_speed_table(sp)
    if doc.get("stream"):
        from uwrange.bench.stream import format_stream

        lines += format_stream(doc["stream"])
    if doc.get("sequence"):
        from uwrange.bench.stream import format_sequence

        lines += format_sequence(doc["sequence"])
    if doc.get("datasets_table"):
        lines.append("\nDataset accuracy (full-frame SGBM 3-way, truth calibration for rendered scenes)")
        lines.append(doc["datasets_table"])
    if doc.get("lengths"):
        from uwrange.bench.lengths import format_lengths

        lines += format_lengths(doc["lengths"])
    return "\n".join(lines)


def _scene_speed_table(sp: dict[str, Any]) -> list[str]:
    """The per-scene speed table with the accuracy rule beside it, and its summary lines."""
    lines = [f"\nEvery scene of {sp.get('scenes_root', 'calib_data/scenes')}, "
             f"{sp.get('scenes_source', 'bundled model')}, 3-way SGBM, compute ms (median): "
             "uwrange ROI vs the OpenCV glue; accuracy rule on the truth mask (|error| %)",
             f"{'scene':<20}{'calibration':<12}{'targets':>8}{'ROI':>9}{'glue':>9}{'speed-up':>10}"
             f"{'paired':>9}{'vs checked':>12}{'depth vs glue':>15}{'fast':>8}{'full':>8}"
             f"{'diff':>8}{'rule':>6}"]
    for r in sp["scenes"]:
        diff = r["depth_rel_diff_vs_glue"]
        acc = r.get("accuracy")
        rule = ("" if acc is None else f"{acc['fast_error_pct']:8.3f}{acc['full_error_pct']:8.3f}"
                f"{acc['difference_points']:+8.3f}{'pass' if acc['passed'] else 'FAIL':>6}")
        lines.append(f"{r['scene']:<20}{r.get('medium', ''):<12}{r['targets']:>8}"
                     f"{r['roi']['total']['median']:9.1f}"
                     f"{r['glue']['total']['median']:9.1f}{r['speedup_total']:9.2f}x"
                     f"{r.get('speedup_paired', math.nan):8.2f}x"
                     f"{r['speedup_vs_checked']:11.2f}x"
                     f"{(_fmt_pct(diff[0]) if diff else '   n/a'):>15}{rule}")
    for medium in dict.fromkeys(r.get("medium", "") for r in sp["scenes"]):
        sel = [r for r in sp["scenes"] if r.get("medium", "") == medium]
        ups = [r["speedup_total"] for r in sel]
        paired = [r["speedup_paired"] for r in sel if "speedup_paired" in r]
        judged = [r["accuracy"] for r in sel if r.get("accuracy")]
        lines.append(f"{medium or 'all'}: speed-up {min(ups):.2f}-{max(ups):.2f}x, median "
                     f"{median_and_spread(ups).median:.2f}x, >= 5x on {sum(u >= 5 for u in ups)} "
                     f"of {len(ups)}"
                     + (f" (paired: median {median_and_spread(paired).median:.2f}x, >= 5x on "
                        f"{sum(u >= 5 for u in paired)})" if paired else "")
                     + (f"; accuracy rule passed on {sum(a['passed'] for a in judged)} of "
                        f"{len(judged)}" if judged else ""))
    lines.append("(speed-up = the glue's median over ours; paired = the median of each "
                 "interleaved repeat's ratio, which a machine slowing down for a while moves less)")
    lines.append("(fast / full = |depth error| % vs the truth of the windowed path / full-frame "
                 "matching, same calibration, truth mask; diff in points; rule: diff <= 0.05 and "
                 "within 0.25 % to 1 m / 0.5 % to 3 m where the full frame is)")
    return lines


def write_plots(doc: dict[str, Any], out_dir: str | Path) -> list[Path]:
    """error_vs_distance.png, time_per_stage.png, area_vs_time.png, lengths_vs_distance.png,
    lengths_vs_angle.png (whatever sections exist)."""
    from uwrange.io.formats import write_png
    from uwrange.viz.charts import bar_chart, line_chart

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
    sp = doc.get("speed") or {}
    # The bundled speed section has every part; ``bench DIR --calib`` only the scene table.
    modes = sp.get("modes_truth_mask") or sp.get("modes")
    if modes:
        stages = list(COMPUTE_STAGES)
        groups, series = [], {s: [] for s in stages}
        for mode, m in modes.items():
            for kind in ("roi", "full_frame"):
                groups.append(f"{mode} {'ROI' if kind == 'roi' else 'full'}")
                for s in stages:
                    series[s].append(m[kind].get(s, {}).get("median", 0.0))
        written.append(write_png(out / "time_per_stage.png", bar_chart(
            groups, series, ylabel="ms",
            title=f"Time per stage, median ms ({sp['scene']}, "
                  f"{'truth mask' if sp.get('modes_truth_mask') else sp.get('roi_source', 'model')})")))
    if sp.get("scenes"):
        written.append(write_png(out / "time_per_stage_scenes.png", scene_stage_chart(sp["scenes"])))
    if sp.get("area_sweep"):
        sweep = sp["area_sweep"]
        written.append(write_png(out / "area_vs_time.png", line_chart(
            {"match (3-way)": ([100 * r["target_area_fraction"] for r in sweep],
                               [r["match_ms"]["median"] for r in sweep])},
            title="Match time vs target area", xlabel="target area (% of image)", ylabel="ms")))
    if doc.get("lengths"):
        from uwrange.bench.lengths import lengths_charts

        for name, image in lengths_charts(doc["lengths"]).items():
            written.append(write_png(out / f"{name}.png", image))
    return written


def scene_stage_chart(rows: list[dict[str, Any]]):
    """Stacked stage medians per bundled scene: uwrange's ROI path beside the OpenCV glue."""
    from uwrange.viz.charts import bar_chart

    groups, series = [], {s: [] for s in COMPUTE_STAGES}
    for r in rows:
        for kind, label in (("roi", "uwrange"), ("glue", "glue")):
            groups.append(f"{r['scene']} {label}")
            for s in COMPUTE_STAGES:
                series[s].append(r[kind].get(s, {}).get("median", 0.0))
    return bar_chart(groups, series, ylabel="ms", size_wh=(1400, 560),
                     title="Compute time per stage, median ms: uwrange ROI vs the OpenCV glue")
