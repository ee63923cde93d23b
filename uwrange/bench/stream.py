"""Frames per second of a folder stream: uwrange's sequence path against the OpenCV glue.

One process runs both over the same frames: :func:`uwrange.pipeline.sequence.measure_sequence`
on the folders (read, rectify, segment, match, range and the JSON document of every pair),
and the glue script (:func:`uwrange.bench.speed.opencv_glue`: read, remap, one full-frame
SGBM, median Z = f B / d over each target's mask; the masks are uwrange's, given to the glue
for free). The passes alternate, ``repeats`` times each after one warm-up pair each, so a
busy machine slows them alike.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from uwrange.bench.options import Progress
from uwrange.bench.speed import _pair, opencv_glue
from uwrange.bench.truth import read_truth
from uwrange.errors import DatasetError
from uwrange.io.atomic import link_or_copy
from uwrange.io.images import read_image
from uwrange.io.sources import open_source
from uwrange.pipeline.carry import FULL_EVERY, FrameCarry
from uwrange.pipeline.request import MeasureRequest
from uwrange.pipeline.run import Pipeline
from uwrange.pipeline.sequence import measure_sequence

__all__ = ["stream_folder", "stream_speed", "stream_section", "is_sequence_folder",
           "sequence_stream", "format_sequence"]


def stream_folder(scenes: list[Path], n_frames: int, out: Path) -> list[str]:
    """Write ``out/left`` and ``out/right``: frame ``k`` is scene ``scenes[k % len(scenes)]``.

    Files are hard links where the file system allows, else copies.

    Returns
    -------
    list of str
        The scene name of each frame.

    Raises
    ------
    DatasetError
        No scenes, a scene folder without its pair, or ``n_frames < 1``.
    """
    if not scenes or n_frames < 1:
        raise DatasetError(f"expected at least one scene folder and one frame, got "
                           f"{len(scenes)} scenes and {n_frames} frames")
    pairs = []
    for folder in scenes:
        pair = _pair(folder)
        if pair is None:
            raise DatasetError(f"expected left.jpg and right.jpg (or .png) in {folder}, found none")
        pairs.append(pair)
    names = []
    for side in (0, 1):
        (out / ("left", "right")[side]).mkdir(parents=True, exist_ok=True)
    for k in range(n_frames):
        i = k % len(scenes)
        for side, src in enumerate(pairs[i]):
            dst = out / ("left", "right")[side] / f"f{k:04d}{src.suffix}"
            link_or_copy(src, dst)
        names.append(scenes[i].name)
    return names


def _uwrange_pass(pipeline: Pipeline, folder: Path, request: MeasureRequest, carry: FrameCarry
                  ) -> tuple[float, list[list[np.ndarray]], list[list[float]], list[float]]:
    """One streamed pass with ``carry`` (as ``uwrange measure`` runs it): wall seconds, each
    frame's target masks and rectified-axis depths, and each frame's first target's depth
    (physical left camera; NaN without one)."""
    # Read as `uwrange measure` reads a folder stream (the right images in grey).
    source = open_source(folder / "left", folder / "right", right_gray=not request.right_in_colour)
    masks, depths, first = [], [], []
    t0 = time.perf_counter()
    for r in measure_sequence(source, pipeline, request=request, on_error="stop", carry=carry):
        res = r.measurement.result
        masks.append(res.target_masks)
        # The glue's depth is along the rectified axis: ours on the same axis.
        depths.append([float(np.nanmedian(res.depth_m[m])) if m.any() else math.nan
                       for m in res.target_masks])
        first.append(res.targets[0].depth_m if res.targets else math.nan)
    return time.perf_counter() - t0, masks, depths, first


def _glue_pass(pipeline: Pipeline, folder: Path, masks: list[list[np.ndarray]]
               ) -> tuple[float, list[list[float]]]:
    """The glue script over the same frames (reading included): wall seconds, depths."""
    lefts = sorted((folder / "left").iterdir())
    rights = sorted((folder / "right").iterdir())
    depths = []
    t0 = time.perf_counter()
    for lp, rp, m in zip(lefts, rights, masks):
        depths.append(opencv_glue(read_image(lp), read_image(rp), pipeline, m)[0])
    return time.perf_counter() - t0, depths


def stream_speed(scenes: list[Path], pipeline: Pipeline, work: Path, *, n_frames: int = 48,
                 repeats: int = 1, request: MeasureRequest = MeasureRequest(),
                 progress: Progress | None = None) -> dict[str, Any]:
    """Frames per second of uwrange's sequence path and of the glue over one folder stream.

    Parameters
    ----------
    scenes : list of Path
        Scene folders (``left.jpg``/``right.jpg`` of the calibrated size), cycled to
        ``n_frames`` frames.
    pipeline : Pipeline
        Calibration, configuration and model, built once (as ``uwrange measure`` on a folder).
    work : Path
        A folder for the frame folders (a temporary sub-folder, removed afterwards).
    n_frames, repeats : int
        Frames of the stream; timed passes of each, alternating, after a warm-up pair each.
    request : MeasureRequest
        Where the targets come from (default: the model).

    Returns
    -------
    dict
        ``frames``, ``image_size``, ``uwrange_fps`` and ``glue_fps`` (frames over the median
        pass time), ``speedup`` (their ratio), per pass seconds, and the depth agreement:
        ``depth_rel_diff_vs_glue`` (per frame, the largest target's (ours - glue) / glue) with
        its ``max_abs`` and ``median_abs``, and ``frames_without_target``.

    Raises
    ------
    DatasetError
        See :func:`stream_folder`.
    """
    # A fresh folder of links, removed afterwards: nothing of the user's is replaced.
    work.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix="stream-", dir=work))
    try:
        names = stream_folder(scenes, n_frames, folder)
        first = _pair(scenes[0])
        left0 = read_image(first[0])
        # Warm-up: the model session, OpenCV's first-call costs, the page cache.
        warm = pipeline.measure_pair(left0, read_image(first[1]), request)
        opencv_glue(left0, read_image(first[1]), pipeline, warm.target_masks)
        ours_s, glue_s = [], []
        for k in range(repeats):
            if progress:
                progress(f"stream: {n_frames} frames, pass {k + 1}/{repeats}")
            t, masks, ours, _ = _uwrange_pass(pipeline, folder, request, FrameCarry())
            ours_s.append(t)
            t, glue = _glue_pass(pipeline, folder, masks)
            glue_s.append(t)
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    diffs = []
    for o, g in zip(ours, glue):
        # The largest target is the first (targets are sorted by area).
        diffs.append((o[0] - g[0]) / g[0] if o and g and g[0] else math.nan)
    finite = np.abs([d for d in diffs if math.isfinite(d)])
    ours_med, glue_med = float(np.median(ours_s)), float(np.median(glue_s))
    return {"frames": n_frames, "scenes": names,
            "image_size": [int(left0.shape[1]), int(left0.shape[0])], "repeats": repeats,
            "uwrange_s": ours_s, "glue_s": glue_s,
            "uwrange_fps": n_frames / ours_med, "glue_fps": n_frames / glue_med,
            "speedup": glue_med / ours_med,
            "depth_rel_diff_vs_glue": diffs,
            "depth_rel_diff_max_abs": float(finite.max()) if finite.size else math.nan,
            "depth_rel_diff_median_abs": float(np.median(finite)) if finite.size else math.nan,
            "frames_without_target": sum(not o for o in ours)}


def stream_section(root: Path, calib, config, work: Path, *, n_frames: int = 48, repeats: int = 1,
                   progress: Progress | None = None) -> dict[str, Any]:
    """The bench's ``stream`` item: the bundled water scenes (``root/scenes/water_*``) cycled
    to ``n_frames`` frames, with the in-water calibration ``calib`` and the bundled model
    (the truth masks when there is no model file: :func:`uwrange.bench.paper._source`).

    Raises
    ------
    DatasetError
        No water scene under ``root/scenes``.
    """
    from uwrange.bench.paper import _segmenter_or_none, _source

    scenes = sorted(d for d in (root / "scenes").glob("water_*") if _pair(d) is not None)
    if not scenes:
        raise DatasetError(f"expected water_* scene folders under {root / 'scenes'}, found none")
    segmenter = _segmenter_or_none(config)
    request = MeasureRequest(source=_source(scenes[0], segmenter))
    if segmenter is None:
        scenes = scenes[:1]  # one truth mask fits one scene only
    return stream_speed(scenes, Pipeline(calib, config, segmenter=segmenter), work,
                        n_frames=n_frames, repeats=repeats, request=request, progress=progress)


def format_stream(row: dict[str, Any]) -> list[str]:
    """The stream item's lines of the terminal report."""
    w, h = row["image_size"]
    return [f"\nStream: {row['frames']} frames from a folder ({w}x{h}), one process, median of "
            f"{row['repeats']} pass(es) after a warm-up pair",
            f"uwrange {row['uwrange_fps']:.2f} fps, OpenCV glue {row['glue_fps']:.2f} fps: "
            f"{row['speedup']:.2f}x; largest target's depth vs the glue: median "
            f"{100 * row['depth_rel_diff_median_abs']:.3f} %, max "
            f"{100 * row['depth_rel_diff_max_abs']:.3f} %, "
            f"{row['frames_without_target']} frame(s) without a target"]


def is_sequence_folder(root: Path) -> bool:
    """Is ``root`` a rendered sequence (``uwrange synth sequence``: ``left/``, ``right/`` and
    ``frames/`` with each frame's truth)?"""
    return all((root / d).is_dir() for d in ("left", "right", "frames"))


def sequence_stream(root: Path, pipeline: Pipeline, *, repeats: int = 1,
                    request: MeasureRequest = MeasureRequest(), full_every: int = FULL_EVERY,
                    progress: Progress | None = None) -> dict[str, Any]:
    """A rendered moving-target sequence streamed as one process, with the truth as referee.

    Three passes alternate ``repeats`` times after one warm-up pair each: uwrange with its
    carry-over between frames (``full_every``, the default; :mod:`uwrange.pipeline.carry`),
    uwrange with every frame on its own (``--full-every 1``), and the glue script over the same frames (given the own pass's
    masks). Each frame's depth (the first target's, physical left camera) is judged against
    the frame's truth (``frames/fNNNN/truth.json``: ``target.median_depth_m``) by the
    accuracy rule (:func:`uwrange.bench.speed_accuracy.judge`) against full-frame matching
    with the masks the own pass found: what the carry-over reuses answers for itself.

    Returns
    -------
    dict
        ``frames``, ``image_size``, ``repeats``, ``full_every``,
        per route (``carry``, ``own``, ``glue``) its pass seconds and frames per
        second in ``routes``, ``speedup`` (carry-over against the glue), and per route but
        the glue its counters, median |error| %, the rule per frame (``accuracy``),
        ``rule_passed`` and ``worst_difference_points``.

    Raises
    ------
    DatasetError
        A frame without its truth, or frame folders that do not match the stream.
    """
    from uwrange.bench.speed_accuracy import error_pct, judge

    frames = sorted(d for d in (root / "frames").iterdir() if d.is_dir())
    lefts = sorted((root / "left").iterdir())
    if not frames or len(frames) != len(lefts):
        raise DatasetError(f"expected one frames/ folder per left image in {root}, got "
                           f"{len(frames)} and {len(lefts)}: render it with uwrange synth sequence")
    truths = []
    for f in frames:
        if not (f / "truth.json").is_file():
            raise DatasetError(f"expected {f / 'truth.json'}: render the sequence with uwrange "
                               "synth sequence")
        truths.append(float(read_truth(f, require=("target.median_depth_m",))["target"]
                            ["median_depth_m"]))
    left0, right0 = read_image(lefts[0]), read_image(sorted((root / "right").iterdir())[0])
    warm = pipeline.measure_pair(left0, right0, request)
    opencv_glue(left0, right0, pipeline, warm.target_masks)
    settings = {"carry": full_every, "own": 1}
    seconds: dict[str, list[float]] = {k: [] for k in (*settings, "glue")}
    depths: dict[str, list[float]] = {}
    masks: dict[str, list[list[np.ndarray]]] = {}
    carries: dict[str, FrameCarry] = {}
    for k in range(repeats):
        if progress:
            progress(f"sequence: {len(frames)} frames, pass {k + 1}/{repeats}")
        for name, every in settings.items():
            carries[name] = FrameCarry(refresh_every=every)
            t, masks[name], _, depths[name] = _uwrange_pass(pipeline, root, request,
                                                            carries[name])
            seconds[name].append(t)
        seconds["glue"].append(_glue_pass(pipeline, root, masks["own"])[0])
    full = []
    for f, m in zip(frames, masks["own"]):
        res = pipeline.measure_full_frame(read_image(f / "left.jpg"), read_image(f / "right.jpg"),
                                          m, full_frame_plan=True)
        full.append(res.targets[0].depth_m if res.targets else math.nan)
    n = len(frames)
    med = {key: float(np.median(v)) for key, v in seconds.items()}
    routes: dict[str, Any] = {key: {"seconds": seconds[key], "fps": n / med[key]} for key in seconds}

    for name in settings:
        rows = [{"frame": k, **judge(error_pct(z, t), error_pct(zf, t), t)}
                for k, (z, zf, t) in enumerate(zip(depths[name], full, truths))]
        routes[name].update({
            "carry": carries[name].summary(), "accuracy": rows,
            "median_error_pct": float(np.nanmedian([r["fast_error_pct"] for r in rows])),
            "rule_passed": sum(r["passed"] for r in rows),
            "worst_difference_points": float(np.nanmax([r["difference_points"] for r in rows]))})
    return {"frames": n, "image_size": [int(left0.shape[1]), int(left0.shape[0])],
            "repeats": repeats, "full_every": full_every, "routes": routes,
            "full_frame_median_error_pct": float(np.nanmedian([error_pct(z, t) for z, t in
                                                                zip(full, truths)])),
            "speedup": med["glue"] / med["carry"]}


def format_sequence(row: dict[str, Any]) -> list[str]:
    """The sequence item's lines of the terminal report."""
    w, h = row["image_size"]
    r = row["routes"]
    glue = r["glue"]["fps"]
    labels = {"carry": f"carry-over (full path every {row['full_every']} frames)",
              "own": "every frame on its own"}
    lines = [f"\nSequence: {row['frames']} frames ({w}x{h}), one process, median of "
             f"{row['repeats']} pass(es) after a warm-up pair; OpenCV glue {glue:.2f} fps; "
             f"full frame |depth error| median {row['full_frame_median_error_pct']:.3f} %"]
    for key, label in labels.items():
        x = r[key]
        lines.append(f"  {label:<44} {x['fps']:6.2f} fps {x['fps'] / glue:5.2f}x the glue; "
                     f"|error| median {x['median_error_pct']:.3f} %, rule {x['rule_passed']} of "
                     f"{row['frames']} (worst {x['worst_difference_points']:+.3f} points); "
                     f"{x['carry']['carried_frames']} carried, {x['carry']['fallbacks']} "
                     "measured again")
    return lines
