"""The measurement list of ``uwrange view``: the output folder of ``uwrange length``/``points``.

The list lives in a folder with the files that ``uwrange length --out`` and ``uwrange points
--out`` write, through their own writers (:mod:`uwrange.points.files`): ``lengths.csv`` and
``lengths.jsonl``, ``points.csv`` and ``points.jsonl`` (a kind's files only once the list has
one of that kind, or when they were there). ``lengths.csv`` is a points file that ``uwrange
length --points`` reads again. Every change (a measurement made, relabelled, measured again,
deleted) rewrites the set through :func:`uwrange.io.atomic.atomic_update`, so a Ctrl-C, a
crash or a full disk leaves the previous complete files, never half of one, and the other
files of the folder (a ``length --out`` run's overlay and ``result.json``) are kept.

Reopening: the JSON Lines say, for each measurement, its frame, label, left pixels and which
right pixels the user placed (``right_found`` false); :meth:`MeasurementStore.saved` gives
them back so that the session measures them again on the same images (the same numbers with
the same calibration). ``view.json`` names those images; a folder of other images is refused
rather than measured again on the wrong ones.
"""

from __future__ import annotations

import copy
import json
import os
import threading
from dataclasses import dataclass
from pathlib import Path

from uwrange.errors import InputError

__all__ = ["MeasurementStore", "SavedMeasurement", "LIST_FILES", "SOURCE_FILE"]

#: kind -> (CSV, JSON Lines) in the folder, as ``uwrange length``/``points --out`` name them.
LIST_FILES = {"length": ("lengths.csv", "lengths.jsonl"), "point": ("points.csv", "points.jsonl")}
#: The view's own record of which images the list belongs to (so that a reopened folder is
#: not measured again on other images).
SOURCE_FILE = "view.json"


@dataclass(frozen=True)
class SavedMeasurement:
    """A measurement read back from the folder, to be measured again.

    Attributes
    ----------
    kind : str
        ``length`` or ``point``.
    frame : int
        Frame index in the sequence.
    label : str or None
    left : tuple of (u, v)
        Raw left pixels (one or two).
    right : tuple of (u, v) or None
        The right pixels the user placed; None where the matcher found them.
    """

    kind: str
    frame: int
    label: str | None
    left: tuple
    right: tuple


class MeasurementStore:
    """The measurements of one page, in memory and in the folder ``path``.

    Parameters
    ----------
    path : str or path-like
        The folder; its JSON Lines are read when they exist (the job is reopened).

    Raises
    ------
    InputError
        ``path`` is a file, or a JSON Lines file in it is not one ``uwrange length``/``points``
        wrote (a line that is not a JSON object with the ends' pixels).
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        if self.path.exists() and not self.path.is_dir():
            raise InputError(f"expected a folder (or nothing) for the measurements at "
                             f"{os.fsdecode(self.path)}, got a file; give a folder with --out")
        self._lock = threading.Lock()
        self._records: list[dict] = []
        self._next_id = 1
        self.source: dict | None = None
        self._kinds = {kind for kind, (csv, jsonl) in LIST_FILES.items()
                       if (self.path / csv).exists() or (self.path / jsonl).exists()}

    # ------------------------------------------------------------------ reading back
    def bind(self, source: dict) -> None:
        """Say which images the list is measured on (``left``, ``right``, ``side_by_side``);
        written to ``view.json`` with each save and checked by :meth:`saved`."""
        self.source = dict(source)

    def saved(self) -> list[SavedMeasurement]:
        """The measurements in the folder's JSON Lines, lengths first, in file order.

        Raises
        ------
        InputError
            A line that is not a measurement document; a ``view.json`` naming other images
            than :meth:`bind` did.
        """
        recorded = self.path / SOURCE_FILE
        if recorded.exists() and self.source is not None:
            try:
                before = json.loads(recorded.read_text(encoding="utf-8"))
            except (OSError, UnicodeDecodeError, ValueError):
                before = None
            if not isinstance(before, dict) or any(
                    before.get(k) != v for k, v in self.source.items()):
                shown = before if isinstance(before, dict) else "an unreadable view.json"
                raise InputError(f"expected the images the list in {os.fsdecode(self.path)} was "
                                 f"measured on ({shown}), got {self.source}; open those, or "
                                 "give another --out folder")
        out = []
        for kind, (_, jsonl) in LIST_FILES.items():
            path = self.path / jsonl
            if not path.exists():
                continue
            try:
                lines = path.read_text(encoding="utf-8").splitlines()
            except (OSError, UnicodeDecodeError) as exc:
                raise InputError(f"expected a readable UTF-8 JSON Lines file at "
                                 f"{os.fsdecode(path)}, got {exc}") from None
            for number, line in enumerate(lines, start=1):
                if line.strip():
                    out.append(_saved(kind, line, f"{os.fsdecode(path)} line {number}"))
        return out

    # ------------------------------------------------------------------ the list
    def records(self) -> list[dict]:
        """Copies of the records, in the order made, without the measurement objects."""
        with self._lock:
            return [_public(r) for r in self._records]

    def get(self, ident: int) -> dict:
        """A copy of record ``ident`` (with its ``measurement`` object).

        Raises
        ------
        InputError
            No such record.
        """
        with self._lock:
            return dict(self._find(ident))

    def _find(self, ident: int) -> dict:
        for record in self._records:
            if record["id"] == ident:
                return record
        raise InputError(f"expected the id of a measurement in the list, got {ident}")

    def add(self, record: dict, *, save: bool = True) -> dict:
        """Give ``record`` the next id, append it and save; returns its public copy.

        ``record`` holds ``frame``, ``kind``, ``label``, ``left``, ``right``, ``result`` (the
        JSON document) and ``measurement`` (the :class:`~uwrange.points.LengthMeasurement` or
        :class:`~uwrange.points.PointMeasurement`, for the CSV writer).
        """
        with self._lock:
            record = dict(record, id=self._next_id)
            if save:
                self._save(self._records + [record])
            self._records.append(record)
            self._next_id += 1
            return _public(record)

    def replace(self, ident: int, changes: dict) -> dict:
        """Update the fields of record ``ident`` and save; returns its public copy."""
        with self._lock:
            old = self._find(ident)
            new = dict(old, **changes)
            records = [new if r is old else r for r in self._records]
            self._save(records)
            self._records = records
            return _public(new)

    def delete(self, ident: int) -> None:
        """Remove record ``ident`` and save."""
        with self._lock:
            old = self._find(ident)
            kept = [r for r in self._records if r is not old]
            self._save(kept)
            self._records = kept

    def close(self) -> None:
        """Wait for a save in progress (Ctrl-C while a measurement is being written)."""
        with self._lock:
            pass

    def _save(self, records: list[dict]) -> None:
        # Written before the list in memory changes: a failed write changes nothing.
        from uwrange.io.atomic import atomic_update
        from uwrange.io.formats import write_json
        from uwrange.points import files

        lengths = [r for r in records if r["kind"] == "length"]
        points = [r for r in records if r["kind"] == "point"]
        kinds = self._kinds | {r["kind"] for r in records}
        with atomic_update(self.path, last=()) as tmp:
            if self.source is not None:
                write_json(tmp / SOURCE_FILE, self.source)
            if "length" in kinds:
                csv, jsonl = LIST_FILES["length"]
                files.write_lengths_csv(tmp / csv, [(r["frame"], r["measurement"]) for r in lengths])
                files.write_jsonl(tmp / jsonl, [_document(r) for r in lengths])
            if "point" in kinds:
                csv, jsonl = LIST_FILES["point"]
                files.write_points_csv(tmp / csv, [(r["frame"], r["label"], r["measurement"])
                                                   for r in points])
                files.write_jsonl(tmp / jsonl, [_document(r) for r in points])
        self._kinds = kinds


def _public(record: dict) -> dict:
    return copy.deepcopy({k: v for k, v in record.items() if k != "measurement"})


def _document(record: dict) -> dict:
    """A JSON Lines document as ``uwrange length``/``points`` write it."""
    if record["kind"] == "length":
        return {"frame": record["frame"], **record["result"]}
    return {"frame": record["frame"], "label": record["label"], **record["result"]}


def _saved(kind: str, line: str, where: str) -> SavedMeasurement:
    try:
        doc = json.loads(line)
        ends = doc["ends"] if kind == "length" else [doc]
        if len(ends) != (2 if kind == "length" else 1):
            raise ValueError
        left = tuple((float(e["left_uv"][0]), float(e["left_uv"][1])) for e in ends)
        right = tuple(None if e.get("right_found", True) else
                      (float(e["right_uv"][0]), float(e["right_uv"][1])) for e in ends)
        frame, label = int(doc.get("frame", 0)), doc.get("label")
        if label is not None and not isinstance(label, str):
            raise ValueError
    except (ValueError, TypeError, KeyError, IndexError):
        raise InputError(f"expected a {kind} document of uwrange {kind} (frame, ends with "
                         f"left_uv, right_uv, right_found) at {where}, got {line[:80]!r}"
                         ) from None
    return SavedMeasurement(kind=kind, frame=frame, label=label, left=left, right=right)
