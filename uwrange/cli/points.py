"""``uwrange length`` and ``uwrange points``: lengths and 3D points from left-image pixels.

Parse -> call -> print: the work is :func:`uwrange.points.measure_length` /
:func:`uwrange.points.measure_points`; points files are read and results written by
:mod:`uwrange.points.files`. Exit status 2 for bad input (a pixel outside the image or not
finite, a given right point off the epipolar line, a points file without one readable row),
1 when nothing could be measured (docs/lengths.md).
"""

from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

import click

from uwrange.calib.file import DEFAULT_CALIBRATION_FILE
from uwrange.cli.options import (
    Count,
    Quantity,
    echo_json,
    examples,
    guarded,
    json_option,
    number_list,
    offset_option,
    output_folder,
    resolve_offset,
    working_range_options,
)
from uwrange.errors import InputError, NoTargetError
from uwrange.points.files import POINTS_FILE_FORMATS
from uwrange.points.rules import AcceptanceRules

__all__ = ["length", "points"]

_R = AcceptanceRules()


def _limit(what: str, unit: str = "") -> Quantity:
    """A positive, finite threshold of the acceptance rules."""
    return Quantity(what, unit, 0.0, None, lo_open=True)


def _common(command):
    """The options ``length`` and ``points`` share (sources, calibration, range, rules, out)."""
    options = [
        click.argument("left", type=click.Path(path_type=Path)),
        click.argument("right", type=click.Path(path_type=Path), required=False),
        click.option("--calib", "calib", type=click.Path(path_type=Path),
                     help=f"Calibration file; default from the run config, else "
                          f"./{DEFAULT_CALIBRATION_FILE}."),
        click.option("--config", "config_path", type=click.Path(path_type=Path),
                     help="YAML run config (its calibration and working distances)."),
        working_range_options(": the right point is searched in this range"),
        click.option("--click-noise", type=Quantity("a click noise", "px", 0.0, 50.0),
                     default=0.5, show_default=True,
                     help="One sigma of a clicked pixel per coordinate, px."),
        click.option("--patch", "patch_px", type=Count("a patch side in px", lo=3, hi=255),
                     default=15, show_default=True,
                     help="Side of the correlation patch, px (odd)."),
        click.option("--max-range", type=_limit("a range limit (max_range_m)", "m"),
                     default=_R.max_range_m, show_default=True,
                     help="Reject beyond this range, m."),
        click.option("--max-miss", type=_limit("a ray miss limit (max_miss_m)", "m"),
                     default=_R.max_miss_m, show_default=True,
                     help="Reject when the rays miss by more, m (EventMeasure's RMS)."),
        click.option("--max-precision", type=_limit("a precision share (max_precision_ratio)"),
                     default=_R.max_precision_ratio,
                     show_default=True, help="Reject when the 95 % half-width exceeds this "
                                             "fraction of the length."),
        click.option("--max-direction", type=Quantity("a direction limit (max_direction_deg)",
                                                      "deg", 0.0, 90.0),
                     default=_R.max_direction_deg,
                     show_default=True, help="Reject a length steeper than this to the image "
                                             "plane, degrees."),
        click.option("--max-epipolar", type=_limit("an epipolar limit (max_epipolar_px)", "px"),
                     default=_R.max_epipolar_px, show_default=True,
                     help="A given right point at most this far off the epipolar line, px."),
        click.option("--max-ambiguity", type=Quantity("an ambiguity share (max_ambiguity)", "",
                                                      0.0, 1.0),
                     default=_R.max_ambiguity, show_default=True,
                     help="Reject a found match whose runner-up reaches this share of its peak."),
        click.option("--min-score", type=Quantity("a correlation score (min_match_score)", "",
                                                  -1.0, 1.0),
                     default=_R.min_match_score, show_default=True,
                     help="Reject a found match below this normalised correlation."),
        click.option("--max-match-sigma", type=_limit("a match sigma limit (max_match_sigma_px)",
                                                      "px"),
                     default=_R.max_match_sigma_px, show_default=True,
                     help="Reject a found match whose one-sigma along the epipolar line "
                          "exceeds this, raw px."),
        click.option("--frame", type=Count("a frame index", lo=0), default=0, show_default=True,
                     help="Pair of a sequence the --from/--to or --point pixels are in."),
        click.option("--side-by-side", is_flag=True,
                     help="LEFT's frames hold left|right halves; no RIGHT."),
        offset_option(),
        click.option("--out", "out_dir", type=click.Path(file_okay=False, path_type=Path),
                     callback=output_folder,
                     help="Write the overlay, CSV, JSON Lines and result.json here (other "
                          "files in it are kept)."),
        json_option(),
    ]
    for option in reversed(options):
        command = option(command)
    return command


def _rules(kw) -> AcceptanceRules:
    return AcceptanceRules(
        max_range_m=kw["max_range"], max_miss_m=kw["max_miss"],
        max_precision_ratio=kw["max_precision"], max_direction_deg=kw["max_direction"],
        max_epipolar_px=kw["max_epipolar"], max_ambiguity=kw["max_ambiguity"],
        min_match_score=kw["min_score"], max_match_sigma_px=kw["max_match_sigma"])


def _setup(kw):
    """Calibration, prepared tables, working range and the frame source."""
    from uwrange.calib.file import read_calibration
    from uwrange.io.sources import open_source
    from uwrange.pipeline.config import find_run_config, resolve_calibration
    from uwrange.points import StereoPoints

    cwd = Path.cwd()
    config = find_run_config(kw["config_path"], cwd)
    calib = read_calibration(resolve_calibration(kw["calib"], config.calibration, cwd))
    lo = kw["min_distance"] if kw["min_distance"] is not None else config.min_distance_m
    hi = kw["max_distance"] if kw["max_distance"] is not None else config.max_distance_m
    if not hi > lo:
        raise InputError(f"expected --max-distance > --min-distance, got {hi:g} <= {lo:g}")
    if kw["side_by_side"] == (kw["right"] is not None):
        raise InputError("expected LEFT RIGHT, or one LEFT with --side-by-side, got "
                         + ("both" if kw["side_by_side"] else "LEFT only"))
    source = open_source(kw["left"], kw["right"], side_by_side=kw["side_by_side"],
                         offset_frames=resolve_offset(kw["offset"], kw["left"], kw["right"]))
    return calib, StereoPoints(calib), (lo, hi), source


def _by_frame(rows, row_errors: list, kw, from_file: bool):
    """Set up, then the frames that rows ask for: ``(calib, prep, (lo, hi), frames)``.

    ``frames`` yields ``(index, left, right, rows)`` in the sequence's order; a frame that the
    sequence does not have is bad input for ``--frame`` and a reported row of a points file
    (appended to ``row_errors``, after the others).
    """
    for e in row_errors:
        _warn(f"points file {e}; skipped")
    calib, prep, working_range, source = _setup(kw)
    by_frame = defaultdict(list)
    for r in rows:
        by_frame[r.frame].append(r)
    if not from_file and (missing := set(by_frame) - set(source.indices())):
        raise InputError(f"expected --frame {min(missing)} in the sequence, got none")

    def frames():
        seen = set()
        for frame in source.frames(errors="raise"):
            if frame.index in by_frame:
                seen.add(frame.index)
                yield frame.index, frame.left, frame.right, by_frame[frame.index]
            if frame.index >= max(by_frame):
                break
        for f in sorted(set(by_frame) - seen):
            for r in by_frame[f]:
                msg = f"{r.where}: expected frame {f} in the sequence, got none"
                _warn(f"points file {msg}; skipped")
                row_errors.append(msg)

    return calib, prep, working_range, frames()


def _warn(message: str) -> None:
    click.echo(f"uwrange: warning: {message}", err=True)


def _note_calibrated_depths(calib, points) -> None:
    """One warning when measured points lie outside the depths the calibration's boards held
    (:mod:`uwrange.calib.volume`): the calibration is extrapolated there."""
    from uwrange.calib.volume import FARTHER, NEARER

    points = [p for p in points if p.calibrated_depths is not None]
    outside = [p.depth_m for p in points if p.calibrated_depths in (NEARER, FARTHER)]
    if not outside:
        return
    near, far = calib.board_depth_m
    advice = ("an in-water pinhole file's lengths drift with distance outside them (measured: "
              "docs/lengths-accuracy.md); calibrate with boards over the working range, or "
              "with --refractive" if calib.refraction_model == "watercal" else
              "calibrate with boards over the working range to measure there as well")
    _warn(f"{len(outside)} of {len(points)} measured points lie at {min(outside):.2f}-"
          f"{max(outside):.2f} m, outside the depths of the calibration's boards ({near:.2f}-"
          f"{far:.2f} m): the calibration is extrapolated there; {advice}")


def _length_label(m) -> str:
    name = f"{m.label}: " if m.label else ""
    if not math.isfinite(m.length_m):
        return f"{name}no length"
    text = f"{name}{m.length_m:.3f} m ±{1000 * m.length_uncertainty_m:.1f} mm"
    return text if m.checks.accepted else text + " (rejected)"


def _verdict(checks) -> str:
    return ": accepted" if checks.accepted else f": REJECTED ({'; '.join(checks.reasons)})"


def _length_line(frame: int, m) -> str:
    head = f"frame {frame}: " if frame else ""
    name = f"{m.label}: " if m.label else ""
    if not math.isfinite(m.length_m):
        return f"{head}{name}not measured: {'; '.join(m.checks.reasons)}"
    a, b = m.ends
    s = (f"{head}{name}length {1000 * m.length_m:.1f} mm ± {1000 * m.length_uncertainty_m:.1f} mm "
         f"(95 %), direction {m.direction_deg:.0f} deg, range {a.range_m:.2f}/{b.range_m:.2f} m, "
         f"miss {1000 * a.miss_m:.1f}/{1000 * b.miss_m:.1f} mm")
    return s + _verdict(m.checks)


def _point_line(frame: int, label, p) -> str:
    head = f"frame {frame}: " if frame else ""
    name = f"{label}: " if label else ""
    if not p.measured:
        return f"{head}{name}({p.left_uv[0]:g}, {p.left_uv[1]:g}) not measured: " \
               f"{'; '.join(p.checks.reasons)}"
    x, y, z = (1000 * c for c in p.xyz_m)
    s = (f"{head}{name}({p.left_uv[0]:g}, {p.left_uv[1]:g}) -> x {x:.1f} y {y:.1f} z {z:.1f} mm "
         f"± {1000 * p.uncertainty_m:.1f} mm (95 %), range {p.range_m:.3f} m, miss "
         f"{1000 * p.miss_m:.1f} mm")
    return s + _verdict(p.checks)


def _check_epipolar(ends, rules: AcceptanceRules) -> None:
    """A given right point off the epipolar line is bad input on the command line (exit 2)."""
    for p in ends:
        r = p.epipolar_residual_px
        if r is not None and abs(r) > rules.max_epipolar_px:
            raise InputError(f"expected the given right point ({p.right_uv[0]:g}, "
                             f"{p.right_uv[1]:g}) within {rules.max_epipolar_px:g} px of the "
                             f"epipolar line of ({p.left_uv[0]:g}, {p.left_uv[1]:g}), got "
                             f"{r:+.2f} px; click the same point in both images (or raise "
                             "--max-epipolar)")


def _write_outputs(out_dir: Path, kind: str, images: dict, rows, drawn, doc: dict) -> None:
    """Overlay PNG(s), CSV, JSON Lines and result.json into ``out_dir``, joined atomically."""
    from uwrange.io.atomic import atomic_update
    from uwrange.io.formats import write_json, write_png
    from uwrange.points import files
    from uwrange.viz.overlay import draw_lengths

    with atomic_update(out_dir) as tmp:
        single = len(images) == 1
        for frame, image in images.items():
            segs, labels, ok = drawn.get(frame, ([], [], []))
            name = "overlay.png" if single else f"overlay_{frame:06d}.png"
            write_png(tmp / name, draw_lengths(image, segs, labels, accepted=ok,
                                               title=f"uwrange {kind}"))
        if kind == "length":
            files.write_lengths_csv(tmp / "lengths.csv", rows)
            files.write_jsonl(tmp / "lengths.jsonl", doc["lengths"])
        else:
            files.write_points_csv(tmp / "points.csv", rows)
            files.write_jsonl(tmp / "points.jsonl", doc["points"])
        write_json(tmp / "result.json", doc)


@click.command("length", epilog=examples(
    "uwrange length left.jpg right.jpg --calib calib.yaml --from 609,284 --to 663,572",
    "uwrange length dive/left dive/right --calib calib.yaml --points fish.csv --out lengths/"))
@guarded()
@click.option("--from", "from_uv", callback=number_list(2),
              help="One end of the length, raw left pixel u,v.")
@click.option("--to", "to_uv", callback=number_list(2), help="The other end, raw left pixel u,v.")
@click.option("--from-right", "from_right", callback=number_list(2),
              help="The --from end in the right image (else found along the epipolar line).")
@click.option("--to-right", "to_right", callback=number_list(2),
              help="The --to end in the right image (else found).")
@click.option("--points", "points_file", type=click.Path(path_type=Path),
              help="A points file of many lengths: uwrange CSV (frame,label,from_u,from_v,to_u,"
                   "to_v[,from_right_u,...]), VIAME/DIVE CSV (head/tail keypoints), LabelMe "
                   "JSON (line shapes) or COCO keypoints JSON (skeleton edges).")
@click.option("--points-format", type=click.Choice(POINTS_FILE_FORMATS), default="auto",
              show_default=True, help="Format of --points.")
@click.option("--points-right", "points_right", type=click.Path(path_type=Path),
              help="With a VIAME/DIVE --points file (the left camera's): the right camera's "
                   "file of the same detections. A detection of the same track on the same "
                   "frame gives the right ends (head, tail); without one they are found.")
@_common
def length(from_uv, to_uv, from_right, to_right, points_file, points_format, points_right,
           **kw) -> None:
    """The length between two points of the left image of LEFT RIGHT, with its 95 % interval.

    The right-image points are found along the epipolar line unless given; the rays are
    intersected exactly for the calibration's model; the field's rules accept or reject.
    """
    from uwrange.points import length_to_json, measure_length
    from uwrange.points.files import LengthRow

    if (points_file is None) == (from_uv is None or to_uv is None):
        raise InputError("expected --from U,V and --to U,V, or --points FILE, got "
                         + ("both" if points_file is not None else "neither (or one end only)"))
    if points_file is not None and (from_right or to_right):
        raise InputError("expected --from-right/--to-right with --from/--to, got --points")
    if points_right is not None and points_file is None:
        raise InputError("expected --points-right with a VIAME/DIVE --points file, got "
                         "--from/--to: give the right ends with --from-right/--to-right")
    rules = _rules(kw)
    row_errors = []
    if points_file is not None:
        rows, row_errors = _length_file(points_file, points_format, points_right)
    else:
        rows = [LengthRow(0, kw["frame"], None, from_uv, to_uv, from_right, to_right)]
    calib, prep, (lo, hi), frames = _by_frame(rows, row_errors, kw, points_file is not None)
    results, docs, images, drawn = [], [], {}, {}
    for index, left, right, todo in frames:
        for r in todo:
            try:
                m = measure_length(left, right, calib, r.from_uv, r.to_uv,
                                   from_right_uv=r.from_right_uv, to_right_uv=r.to_right_uv,
                                   min_distance_m=lo, max_distance_m=hi,
                                   click_noise_px=kw["click_noise"], rules=rules, label=r.label,
                                   patch_px=kw["patch_px"], prepared=prep)
            except InputError as exc:
                if points_file is None:
                    raise
                _warn(f"points file {r.where}: {exc}; skipped")
                row_errors.append(f"{r.where}: {exc}")
                continue
            if points_file is None:
                _check_epipolar(m.ends, rules)
            results.append((index, m))
            docs.append({"frame": index, **length_to_json(m)})
            images.setdefault(index, left)
            segs, labels, ok = drawn.setdefault(index, ([], [], []))
            segs.append((m.ends[0].left_uv, m.ends[1].left_uv))
            labels.append(_length_label(m))
            ok.append(m.checks.accepted)
    doc = {"lengths": docs}
    if points_file is not None:
        doc["errors"] = [str(e) for e in row_errors]
    _note_calibrated_depths(calib, [e for _, m in results for e in m.ends])
    _finish("length", doc, docs, kw, images, results, drawn,
            [_length_line(f, m) for f, m in results],
            measured=any(math.isfinite(m.length_m) for _, m in results))


def _length_file(points_file: Path, points_format: str, points_right: Path | None):
    """The rows of a lengths points file and those that could not be read; with
    ``points_right`` (a VIAME/DIVE left file only) paired with the right camera's file."""
    from uwrange.points.files import pair_viame_right, read_length_rows

    rows, errors = read_length_rows(points_file, fmt=points_format)
    if points_right is None:
        return rows, errors
    if rows[0].track is None:
        raise InputError(f"expected --points-right with a VIAME/DIVE --points file (its "
                         f"detections are paired by track id), got {points_file} in another "
                         "format: give the right ends in its own columns")
    rows, right_errors, unpaired = pair_viame_right(rows, points_right)
    for e in unpaired:   # measured, with their right ends found
        _warn(f"points file {e}")
    return rows, errors + right_errors


def _finish(kind, doc, docs, kw, images, rows, drawn, lines, *, measured: bool) -> None:
    """Print, write ``--out``, and raise exit 1 when nothing was measured."""
    if not measured:
        reasons = "; ".join(r for d in docs for r in d["checks"]["reasons"]) or "no rows"
        raise NoTargetError(f"expected at least one measurable {kind}, got none ({reasons})")
    if kw["out_dir"] is not None:
        _write_outputs(kw["out_dir"], kind, images, rows, drawn, doc)
    if kw["as_json"]:
        echo_json(doc)
    else:
        for line in lines:
            click.echo(line)


@click.command("points", epilog=examples(
    "uwrange points left.jpg right.jpg --calib calib.yaml --point 609,284 --point 663,572",
    "uwrange points left.jpg right.jpg --calib calib.yaml --points marks.csv --json"))
@guarded()
@click.option("--point", "point_uv", multiple=True, help="A raw left pixel u,v (repeatable).")
@click.option("--right", "right_uv", multiple=True,
              help="Its raw right pixel u,v (repeatable, one per --point; else found).")
@click.option("--points", "points_file", type=click.Path(path_type=Path),
              help="A points file: CSV frame,label,u,v[,right_u,right_v], LabelMe JSON "
                   "(point shapes) or COCO keypoints JSON (visible keypoints).")
@_common
def points(point_uv, right_uv, points_file, **kw) -> None:
    """3D points (physical left camera frame) of left-image pixels of LEFT RIGHT."""
    from uwrange.cli.options import parse_numbers
    from uwrange.points import measure_points, point_to_json
    from uwrange.points.files import PointRow, read_point_rows

    if (points_file is None) == (not point_uv):
        raise InputError("expected --point U,V (repeatable) or --points FILE, got "
                         + ("both" if points_file is not None else "neither"))
    if right_uv and len(right_uv) != len(point_uv):
        raise InputError(f"expected one --right per --point ({len(point_uv)}), got "
                         f"{len(right_uv)}")
    rules = _rules(kw)
    row_errors = []
    if points_file is not None:
        rows, row_errors = read_point_rows(points_file)
    else:
        try:
            lefts = [parse_numbers(t, 2, "--point") for t in point_uv]
            rights = [parse_numbers(t, 2, "--right") for t in right_uv] or [None] * len(lefts)
        except click.BadParameter as exc:
            raise InputError(exc.message) from None
        rows = [PointRow(0, kw["frame"], None, a, b) for a, b in zip(lefts, rights)]
    calib, prep, (lo, hi), frames = _by_frame(rows, row_errors, kw, points_file is not None)
    results, docs, images, drawn = [], [], {}, {}
    for index, left, right, todo in frames:
        measured = []
        if points_file is None:
            measured = list(zip(todo, measure_points(
                left, right, calib, [r.uv for r in todo],
                right_uv=[r.right_uv or (math.nan, math.nan) for r in todo],
                min_distance_m=lo, max_distance_m=hi, click_noise_px=kw["click_noise"],
                rules=rules, patch_px=kw["patch_px"], prepared=prep)))
            _check_epipolar([p for _, p in measured], rules)
        else:
            for r in todo:
                try:
                    (p,) = measure_points(left, right, calib, [r.uv],
                                          right_uv=[r.right_uv or (math.nan, math.nan)],
                                          min_distance_m=lo, max_distance_m=hi,
                                          click_noise_px=kw["click_noise"], rules=rules,
                                          patch_px=kw["patch_px"], prepared=prep)
                except InputError as exc:
                    _warn(f"points file {r.where}: {exc}; skipped")
                    row_errors.append(f"{r.where}: {exc}")
                    continue
                measured.append((r, p))
        for r, p in measured:
            results.append((index, r.label, p))
            docs.append({"frame": index, "label": r.label, **point_to_json(p)})
            images.setdefault(index, left)
            segs, labels, ok = drawn.setdefault(index, ([], [], []))
            segs.append((p.left_uv, p.left_uv))
            labels.append((f"{r.label}: " if r.label else "")
                          + (f"z {p.depth_m:.3f} m ±{1000 * p.uncertainty_m:.1f} mm"
                             if p.measured else "no point"))
            ok.append(p.checks.accepted)
    doc = {"points": docs}
    if points_file is not None:
        doc["errors"] = [str(e) for e in row_errors]
    _note_calibrated_depths(calib, [p for _, _, p in results])
    _finish("point", doc, docs, kw, images, results, drawn,
            [_point_line(f, lab, p) for f, lab, p in results],
            measured=any(p.measured for _, _, p in results))
