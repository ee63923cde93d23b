"""Points files in (uwrange CSV, VIAME/DIVE CSV, LabelMe JSON, COCO keypoints JSON), results
files out (CSV, JSON Lines).

Read:

* **uwrange CSV** (lengths): a header row with ``frame,label,from_u,from_v,to_u,to_v`` and
  optionally ``from_right_u,from_right_v,to_right_u,to_right_v`` (an empty cell: found by
  matching). ``frame`` is the pair's index in the sequence (0 for one pair; empty = 0).
* **uwrange CSV** (points): ``frame,label,u,v`` and optionally ``right_u,right_v``.
* **LabelMe JSON** (lengths or points, one image: frame 0): each ``line`` (or two-point
  ``linestrip``) shape is a length, each ``point`` shape a point, labelled with its label;
  other shapes (polygons, boxes) are not lengths and are passed over.
* **VIAME / DIVE CSV** (lengths): the detection CSV of VIAME and its web annotator DIVE, lines
  ``track_id,image_or_video_id,frame_id,tl_x,tl_y,br_x,br_y,confidence,length,species,
  confidence,...,(kp) head X Y,(kp) tail X Y``; each detection with both a head and a tail
  keypoint is one length (label ``track_id:species``); ``#`` lines are comments. With the
  right camera's file of the same detections (:func:`pair_viame_right`) each length takes
  its right ends from the right camera's detection of the same track on the same frame.
* **COCO keypoints JSON** (lengths or points): a document with ``images``, ``annotations``
  and ``categories`` (COCO's person-keypoints format, as CVAT, Label Studio and
  Roboflow export it). Each annotation's ``keypoints`` is ``[x1, y1, v1, x2, y2, v2, ...]``
  in the order of its category's ``keypoints`` names, with the visibility ``v`` (0: not
  labelled, 1: labelled but not visible, 2: visible). Lengths: each edge of the category's
  ``skeleton`` (1-based keypoint pairs; a category of exactly two keypoints and no skeleton:
  the pair), labelled ``annotation_id:category:from-to``; points: each labelled keypoint,
  ``annotation_id:category:name``. An end that is not labelled or not visible (v < 2) is a
  bad row: a guessed position has no right-image match. ``frame`` is the image's index in
  ``images`` ordered by ``id`` (one image: frame 0). Coordinates are taken as pixel indices
  (pixel centres at integers), as Detectron2 reads COCO keypoints.

A row that cannot be read is reported (:class:`RowError`, with its line number) and the
others are read: one typo must not cost a dive's measurements. A file that is no points file
at all (no known header, nothing readable) is an :class:`~uwrange.errors.InputError`.

Write: :func:`write_lengths_csv`, :func:`write_points_csv` and :func:`write_jsonl`, each
file whole or not at all (:func:`uwrange.io.atomic.atomic_write`).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import re
from dataclasses import dataclass, replace
from pathlib import Path

from uwrange.errors import InputError
from uwrange.io.atomic import atomic_write
from uwrange.points.results import LengthMeasurement, PointMeasurement

__all__ = ["POINTS_FILE_FORMATS", "LengthRow", "PointRow", "RowError", "pair_viame_right",
           "read_length_rows", "read_point_rows", "write_lengths_csv", "write_points_csv",
           "write_jsonl", "LENGTH_CSV_COLUMNS", "POINT_CSV_COLUMNS"]

#: Formats of :func:`read_length_rows`.
POINTS_FILE_FORMATS = ("auto", "csv", "viame", "labelme", "coco")

_LENGTH_REQUIRED = ("frame", "label", "from_u", "from_v", "to_u", "to_v")
_LENGTH_RIGHT = ("from_right_u", "from_right_v", "to_right_u", "to_right_v")
_POINT_REQUIRED = ("frame", "label", "u", "v")
_POINT_RIGHT = ("right_u", "right_v")
_VIAME_KP = re.compile(r"^\(kp\)\s+(head|tail)\s+(\S+)\s+(\S+)\s*$")


@dataclass(frozen=True)
class LengthRow:
    """One length asked for by a points file.

    Attributes
    ----------
    line : int
        Line of the file (1-based), for messages.
    frame : int
        Pair index in the sequence.
    label : str or None
    from_uv, to_uv : tuple of float
        Raw left pixels.
    from_right_uv, to_right_uv : tuple of float or None
        Raw right pixels when given.
    unit : str
        What :attr:`line` counts (``line``, ``shape``, ``annotation``).
    track : str or None
        The VIAME/DIVE track id (what pairs the detection with the right camera's).
    """

    line: int
    frame: int
    label: str | None
    from_uv: tuple[float, float]
    to_uv: tuple[float, float]
    from_right_uv: tuple[float, float] | None = None
    to_right_uv: tuple[float, float] | None = None
    unit: str = "line"
    track: str | None = None

    @property
    def where(self) -> str:
        """Where in the file, for messages: ``line 3`` (CSV) or ``shape 2`` (LabelMe)."""
        return f"{self.unit} {self.line}"


@dataclass(frozen=True)
class PointRow:
    """One point asked for by a points file (as :class:`LengthRow`, one end)."""

    line: int
    frame: int
    label: str | None
    uv: tuple[float, float]
    right_uv: tuple[float, float] | None = None
    unit: str = "line"

    @property
    def where(self) -> str:
        """As :attr:`LengthRow.where`."""
        return f"{self.unit} {self.line}"


@dataclass(frozen=True)
class RowError:
    """A row that could not be read: its line and why (one sentence)."""

    line: int
    message: str
    unit: str = "line"

    def __str__(self) -> str:
        return f"{self.unit} {self.line}: {self.message}"


def _read_text(path: str | os.PathLike) -> str:
    p = Path(path)
    if not p.is_file():
        raise InputError(f"expected a points file at {os.fsdecode(p)}, got "
                         + ("a folder" if p.is_dir() else "nothing there"))
    data = p.read_bytes()      # an OS failure here (permissions, I/O) is exit 3 in the CLI
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise InputError(f"expected a UTF-8 text points file at {os.fsdecode(p)}, got bytes that "
                         f"are not text (at byte {exc.start})") from exc


def _number(text: str, column: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a number in column {column}, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"expected a finite number in column {column}, got {text!r}")
    return value


def _frame(text: str) -> int:
    text = text.strip()
    if not text:
        return 0
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"expected a frame index (an integer >= 0), got {text!r}") from None
    if not (value >= 0 and value == int(value)):
        raise ValueError(f"expected a frame index (an integer >= 0), got {text!r}")
    return int(value)


def _pair(row: dict, cu: str, cv: str) -> tuple[float, float]:
    return (_number(row[cu] or "", cu), _number(row[cv] or "", cv))


def _optional_pair(row: dict, cu: str, cv: str) -> tuple[float, float] | None:
    u, v = (row.get(cu) or "").strip(), (row.get(cv) or "").strip()
    if not u and not v:
        return None
    if not u or not v:
        raise ValueError(f"expected both {cu} and {cv} or neither, got one")
    return (_number(u, cu), _number(v, cv))


def _csv_rows(text: str, required: tuple[str, ...], path) -> tuple[list[dict], list[int]]:
    reader = csv.DictReader(io.StringIO(text))
    header = [h.strip() for h in (reader.fieldnames or [])]
    missing = [c for c in required if c not in header]
    if missing:
        raise InputError(f"expected a points CSV with the columns {','.join(required)} at "
                         f"{os.fsdecode(path)}, got header {','.join(header) or '(none)'}; "
                         f"missing {', '.join(missing)}")
    reader.fieldnames = header
    rows, lines = [], []
    for row in reader:
        if not any((v or "").strip() for k, v in row.items() if k is not None):
            continue
        rows.append(row)
        lines.append(reader.line_num)
    return rows, lines


def _looks_viame(text: str) -> bool:
    for line in text.splitlines():
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        return not s.lower().startswith("frame") and "(kp)" in text
    return False


def read_length_rows(path: str | os.PathLike, *, fmt: str = "auto"
                     ) -> tuple[list[LengthRow], list[RowError]]:
    """The lengths a points file asks for, and the rows that could not be read.

    Parameters
    ----------
    path : str or path-like
    fmt : {"auto", "csv", "viame", "labelme", "coco"}, optional
        ``auto``: COCO for a JSON object with ``annotations``, LabelMe for another JSON
        object; VIAME/DIVE when the first data line is not a uwrange header and the file
        holds ``(kp)`` keypoints; else the uwrange CSV.

    Returns
    -------
    rows : list of LengthRow
    errors : list of RowError

    Raises
    ------
    InputError
        An unknown format, a file that cannot be read, a CSV without the required columns,
        or a file with no readable row.
    """
    if fmt not in POINTS_FILE_FORMATS:
        raise InputError(f"expected a points file format in {POINTS_FILE_FORMATS}, got {fmt!r}")
    text = _read_text(path)
    if fmt == "coco" or (fmt == "auto" and _looks_coco(text)):
        rows, errors = _coco_rows(text, path, "line")
    elif fmt == "labelme" or (fmt == "auto" and _looks_json(text)):
        rows, errors = _labelme_rows(text, path, "line")
    elif fmt == "viame" or (fmt == "auto" and _looks_viame(text)):
        rows, errors = _viame_rows(text)
    else:
        rows, errors = _uwrange_length_rows(text, path)
    if not rows:
        detail = f" ({errors[0]})" if errors else ""
        raise InputError(f"expected at least one readable length in {os.fsdecode(path)}, got "
                         f"none{detail}")
    return rows, errors


def _uwrange_length_rows(text: str, path) -> tuple[list[LengthRow], list[RowError]]:
    rows, lines = _csv_rows(text, _LENGTH_REQUIRED, path)
    out, errors = [], []
    for row, line in zip(rows, lines):
        try:
            out.append(LengthRow(
                line=line, frame=_frame(row.get("frame") or ""),
                label=(row.get("label") or "").strip() or None,
                from_uv=_pair(row, "from_u", "from_v"), to_uv=_pair(row, "to_u", "to_v"),
                from_right_uv=_optional_pair(row, "from_right_u", "from_right_v"),
                to_right_uv=_optional_pair(row, "to_right_u", "to_right_v")))
        except ValueError as exc:
            errors.append(RowError(line, str(exc)))
    return out, errors


def _viame_rows(text: str) -> tuple[list[LengthRow], list[RowError]]:
    out, errors = [], []
    for line_no, cells in enumerate(csv.reader(io.StringIO(text)), start=1):
        if not cells or not "".join(cells).strip() or cells[0].lstrip().startswith("#"):
            continue
        try:
            if len(cells) < 10:
                raise ValueError(f"expected at least 10 columns of a VIAME detection, got "
                                 f"{len(cells)}")
            frame = _frame(cells[2])
            kps = {}
            for c in cells[9:]:
                m = _VIAME_KP.match(c.strip())
                if m:
                    kps[m.group(1)] = (_number(m.group(2), f"(kp) {m.group(1)}"),
                                       _number(m.group(3), f"(kp) {m.group(1)}"))
            if "head" not in kps or "tail" not in kps:
                raise ValueError("expected a (kp) head and a (kp) tail keypoint, got "
                                 + (", ".join(f"(kp) {k}" for k in kps) or "none"))
            track, species = cells[0].strip(), cells[9].strip()
            label = f"{track}:{species}" if species else track
            out.append(LengthRow(line=line_no, frame=frame, label=label, from_uv=kps["head"],
                                 to_uv=kps["tail"], track=track))
        except ValueError as exc:
            errors.append(RowError(line_no, str(exc)))
    return out, errors


def pair_viame_right(rows: list[LengthRow], right_path: str | os.PathLike
                     ) -> tuple[list[LengthRow], list[RowError], list[RowError]]:
    """The lengths of a VIAME/DIVE left-camera file with their right ends from the right
    camera's file.

    VIAME writes the two detections of one fish in a stereo pair with the same track id in
    the two cameras' CSVs (its ``measure_objects`` process pairs them and gives both the same
    id). A left detection whose track the right file has on the same frame takes that
    detection's head and tail as its right ends (``from_right_uv`` = head, ``to_right_uv`` =
    tail); one without keeps its right ends to be found along the epipolar line.

    Parameters
    ----------
    rows : list of LengthRow
        From :func:`read_length_rows` of the left camera's VIAME/DIVE file.
    right_path : str or path-like
        The right camera's VIAME/DIVE CSV.

    Returns
    -------
    rows : list of LengthRow
        ``rows``, paired where the right file has the track.
    errors : list of RowError
        What is not measured: the right file's unreadable lines and its detections that have
        no left one (``right line N``).
    unpaired : list of RowError
        Tracks that either file has more than once on one frame: not paired (which of them
        would be a guess), so those lengths are measured with their right ends found.

    Raises
    ------
    InputError
        A right file that cannot be read or has no readable detection.
    """
    text = _read_text(right_path)
    right, bad = _viame_rows(text)
    if not right:
        detail = f" ({bad[0]})" if bad else ""
        raise InputError(f"expected at least one readable detection with a head and a tail "
                         f"in the right camera's file {os.fsdecode(right_path)}, got none{detail}")
    errors = [RowError(e.line, e.message, "right line") for e in bad]
    unpaired: list[RowError] = []

    def once(found: list[LengthRow], side: str, unit: str) -> dict:
        keys: dict = {}
        for r in found:
            keys.setdefault((r.frame, r.track), []).append(r)
        for (frame, track), same in keys.items():
            if len(same) > 1:
                unpaired.append(RowError(same[0].line, f"expected one detection of track "
                                         f"{track} on frame {frame} in the {side} camera's "
                                         f"file, got {len(same)} (lines "
                                         f"{', '.join(str(r.line) for r in same)}): not "
                                         "paired, the right ends are found", unit))
        return {k: v[0] for k, v in keys.items() if len(v) == 1}

    lefts, rights = once(rows, "left", "line"), once(right, "right", "right line")
    on_left = {(r.frame, r.track) for r in rows}
    errors += [RowError(r.line, f"expected the left camera's file to have track {key[1]} on "
                                f"frame {key[0]}, got none", "right line")
               for key, r in rights.items() if key not in on_left]
    out = [replace(r, from_right_uv=rights[k].from_uv, to_right_uv=rights[k].to_uv)
           if (k := (r.frame, r.track)) in lefts and k in rights else r for r in rows]
    return out, errors, unpaired


def read_point_rows(path: str | os.PathLike) -> tuple[list[PointRow], list[RowError]]:
    """The points of a uwrange points CSV (``frame,label,u,v[,right_u,right_v]``), a LabelMe
    JSON (its ``point`` shapes) or a COCO keypoints JSON (its labelled keypoints).

    Raises
    ------
    InputError
        As :func:`read_length_rows`.
    """
    text = _read_text(path)
    if _looks_json(text):
        coco = _looks_coco(text)
        out, errors = (_coco_rows if coco else _labelme_rows)(text, path, "point")
        if not out:
            detail = f" ({errors[0]})" if errors else ""
            raise InputError(f"expected at least one {'keypoint' if coco else 'point shape'} "
                             f"in {os.fsdecode(path)}, got none{detail}")
        return out, errors
    rows, lines = _csv_rows(text, _POINT_REQUIRED, path)
    out, errors = [], []
    for row, line in zip(rows, lines):
        try:
            out.append(PointRow(line=line, frame=_frame(row.get("frame") or ""),
                                label=(row.get("label") or "").strip() or None,
                                uv=_pair(row, "u", "v"),
                                right_uv=_optional_pair(row, "right_u", "right_v")))
        except ValueError as exc:
            errors.append(RowError(line, str(exc)))
    if not out:
        detail = f" ({errors[0]})" if errors else ""
        raise InputError(f"expected at least one readable point in {os.fsdecode(path)}, got "
                         f"none{detail}")
    return out, errors


def _looks_json(text: str) -> bool:
    return text.lstrip().startswith("{")


def _looks_coco(text: str) -> bool:
    if not _looks_json(text):
        return False
    try:
        doc = json.loads(text)
    except json.JSONDecodeError:
        return False
    return isinstance(doc, dict) and "annotations" in doc


def _json_document(text: str, path, what: str):
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"expected a {what} JSON document at {os.fsdecode(path)}, got invalid "
                         f"JSON ({exc.msg} at line {exc.lineno})") from None


def _coco_categories(doc: dict, path) -> dict:
    """``{id: (name, keypoint names, skeleton edges (0-based))}`` of a COCO document."""
    cats = doc.get("categories")
    if not isinstance(cats, list):
        raise InputError(f"expected a COCO keypoints JSON with a 'categories' list at "
                         f"{os.fsdecode(path)}, got {type(cats).__name__}")
    out = {}
    for c in cats:
        if not isinstance(c, dict) or not isinstance(c.get("keypoints"), list):
            continue            # a category without keypoints (boxes, masks) has no lengths
        names = [str(k) for k in c["keypoints"]]
        skeleton = c.get("skeleton") or ([[1, 2]] if len(names) == 2 else [])
        edges = []
        for e in skeleton:
            if (isinstance(e, list) and len(e) == 2 and all(isinstance(k, int) for k in e)
                    and all(1 <= k <= len(names) for k in e)):
                edges.append((e[0] - 1, e[1] - 1))
        out[c.get("id")] = (str(c.get("name") or c.get("id")), names, edges)
    return out


def _coco_rows(text: str, path, kind: str) -> tuple[list, list[RowError]]:
    """Skeleton edges as :class:`LengthRow` (``kind="line"``) or labelled keypoints as
    :class:`PointRow` of a COCO keypoints document; numbered by annotation (from 1)."""
    doc = _json_document(text, path, "COCO keypoints")
    anns = doc.get("annotations") if isinstance(doc, dict) else None
    if not isinstance(anns, list):
        raise InputError(f"expected a COCO keypoints JSON with an 'annotations' list at "
                         f"{os.fsdecode(path)}, got another document")
    cats = _coco_categories(doc, path)
    images = doc.get("images") if isinstance(doc.get("images"), list) else []
    ids = sorted({im.get("id") for im in images if isinstance(im, dict)},
                 key=lambda x: (str(type(x)), x))
    frames = {image_id: k for k, image_id in enumerate(ids)}
    out, errors = [], []
    for k, ann in enumerate(anns, start=1):
        if not isinstance(ann, dict):
            errors.append(RowError(k, f"expected an annotation object, got "
                                      f"{type(ann).__name__}", "annotation"))
            continue
        cat = cats.get(ann.get("category_id"))
        if cat is None or "keypoints" not in ann:
            continue            # a box or mask annotation, or one of another category
        name, kp_names, edges = cat
        try:
            frame = _coco_frame(ann.get("image_id"), frames)
            kps = ann["keypoints"]
            if not (isinstance(kps, list) and len(kps) == 3 * len(kp_names)):
                raise ValueError(f"expected {3 * len(kp_names)} keypoint values (x, y, v for "
                                 f"{', '.join(kp_names)}), got "
                                 f"{len(kps) if isinstance(kps, list) else type(kps).__name__}")
            uv, vis = [], []
            for j, kp in enumerate(kp_names):
                x, y, v = kps[3 * j:3 * j + 3]
                uv.append((_number(str(x), f"{kp} x"), _number(str(y), f"{kp} y")))
                vis.append(v)
        except ValueError as exc:
            errors.append(RowError(k, str(exc), "annotation"))
            continue
        prefix = f"{ann.get('id', k)}:{name}"
        if kind == "line":
            if not edges:
                errors.append(RowError(k, f"expected a skeleton (or two keypoints) in category "
                                          f"{name!r}, got {len(kp_names)} keypoints and none",
                                       "annotation"))
            for a, b in edges:
                hidden = [kp_names[j] for j in (a, b) if vis[j] != 2]
                if hidden:
                    errors.append(RowError(k, f"expected visible keypoints (v = 2), got "
                                              f"{', '.join(hidden)} with v = "
                                              f"{', '.join(str(vis[kp_names.index(h)]) for h in hidden)}",
                                           "annotation"))
                    continue
                out.append(LengthRow(line=k, frame=frame,
                                     label=f"{prefix}:{kp_names[a]}-{kp_names[b]}",
                                     from_uv=uv[a], to_uv=uv[b], unit="annotation"))
        else:
            for j, kp in enumerate(kp_names):
                if vis[j] == 0:
                    continue    # not labelled: not asked for
                if vis[j] != 2:
                    errors.append(RowError(k, f"expected keypoint {kp} visible (v = 2), got "
                                              f"v = {vis[j]}", "annotation"))
                    continue
                out.append(PointRow(line=k, frame=frame, label=f"{prefix}:{kp}", uv=uv[j],
                                    unit="annotation"))
    return out, errors


def _coco_frame(image_id, frames: dict) -> int:
    if not frames:
        return 0
    if image_id not in frames:
        raise ValueError(f"expected an image_id of the document's images, got {image_id!r}")
    return frames[image_id]


def _labelme_rows(text: str, path, kind: str) -> tuple[list, list[RowError]]:
    """``line`` shapes as :class:`LengthRow` (``kind="line"``) or ``point`` shapes as
    :class:`PointRow` of a LabelMe document; numbered by shape (from 1)."""
    doc = _json_document(text, path, "LabelMe")
    shapes = doc.get("shapes") if isinstance(doc, dict) else None
    if not isinstance(shapes, list):
        raise InputError(f"expected a LabelMe JSON with a 'shapes' list at {os.fsdecode(path)}, "
                         "got another document")
    wanted = ("line", "linestrip") if kind == "line" else ("point",)
    count = 2 if kind == "line" else 1
    out, errors = [], []
    for k, shape in enumerate(shapes, start=1):
        if not isinstance(shape, dict) or shape.get("shape_type", "polygon") not in wanted:
            continue
        label = str(shape.get("label") or "").strip() or None
        try:
            pts = shape.get("points")
            if not (isinstance(pts, list) and len(pts) == count):
                raise ValueError(f"expected a {kind} of {count} point(s), got "
                                 f"{len(pts) if isinstance(pts, list) else 'none'}")
            uv = [(_number(str(p[0]), "x"), _number(str(p[1]), "y")) for p in pts]
        except (ValueError, TypeError, IndexError) as exc:
            errors.append(RowError(k, str(exc) if isinstance(exc, ValueError)
                                   else "expected points as [x, y] pairs", "shape"))
            continue
        if kind == "line":
            out.append(LengthRow(line=k, frame=0, label=label, from_uv=uv[0], to_uv=uv[1],
                                 unit="shape"))
        else:
            out.append(PointRow(line=k, frame=0, label=label, uv=uv[0], unit="shape"))
    return out, errors


def _cell(value) -> str:
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return "" if not math.isfinite(value) else f"{value:.9g}"
    return str(value)


_END = ("u", "v", "right_u", "right_v", "right_found", "x_m", "y_m", "z_m", "range_m",
        "miss_m", "match_score", "ambiguity", "epipolar_residual_px", "uncertainty_m")
#: Columns of :func:`write_points_csv` (added columns go at the end: scripts read by name or
#: by position).
POINT_CSV_COLUMNS = ("frame", "label", *_END, "accepted", "reasons", "calibrated_depths")
#: Columns of :func:`write_lengths_csv` (the same rule).
LENGTH_CSV_COLUMNS = ("frame", "label", "length_m", "length_uncertainty_m", "direction_deg",
                      "accepted", "reasons", *(f"from_{c}" for c in _END),
                      *(f"to_{c}" for c in _END), "from_calibrated_depths",
                      "to_calibrated_depths")


def _end_cells(p: PointMeasurement) -> list[str]:
    return [_cell(x) for x in (*p.left_uv, *p.right_uv, p.right_found, *p.xyz_m, p.range_m,
                               p.miss_m, p.match_score, p.ambiguity, p.epipolar_residual_px,
                               p.uncertainty_m)]


def _write_csv(path: str | os.PathLike, columns, rows: list[list[str]]) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    w.writerows(rows)
    with atomic_write(path) as f:
        f.write(buf.getvalue().encode("utf-8"))
    return Path(path)


def write_lengths_csv(path: str | os.PathLike,
                      results: list[tuple[int, LengthMeasurement]]) -> Path:
    """One row per length (:data:`LENGTH_CSV_COLUMNS`), ``(frame, length)`` pairs; atomic."""
    rows = [[str(frame), _cell(m.label), _cell(m.length_m), _cell(m.length_uncertainty_m),
             _cell(m.direction_deg), _cell(m.checks.accepted), "; ".join(m.checks.reasons),
             *_end_cells(m.ends[0]), *_end_cells(m.ends[1]),
             _cell(m.ends[0].calibrated_depths), _cell(m.ends[1].calibrated_depths)]
            for frame, m in results]
    return _write_csv(path, LENGTH_CSV_COLUMNS, rows)


def write_points_csv(path: str | os.PathLike,
                     results: list[tuple[int, str | None, PointMeasurement]]) -> Path:
    """One row per point (:data:`POINT_CSV_COLUMNS`), ``(frame, label, point)``; atomic."""
    rows = [[str(frame), _cell(label), *_end_cells(p), _cell(p.checks.accepted),
             "; ".join(p.checks.reasons), _cell(p.calibrated_depths)]
            for frame, label, p in results]
    return _write_csv(path, POINT_CSV_COLUMNS, rows)


def write_jsonl(path: str | os.PathLike, documents: list[dict]) -> Path:
    """One JSON document per line (NaN already as null), written atomically."""
    text = "".join(json.dumps(d, allow_nan=False) + "\n" for d in documents)
    with atomic_write(path) as f:
        f.write(text.encode("utf-8"))
    return Path(path)
