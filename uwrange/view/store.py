"""The measurement list of ``uwrange view``, saved whole after every change, atomically.

Each change (a measurement made, relabelled, measured again, deleted) rewrites the file
through :mod:`uwrange.io.atomic`, so a Ctrl-C, a crash or a full disk leaves the previous
complete list, never half of one. The file is the points file that ``uwrange length
--points`` reads and writes (:mod:`uwrange.points.files`), so a job can be reopened here or
measured again from the command line.
"""

from __future__ import annotations

import copy
import threading
from pathlib import Path

from uwrange.errors import InputError

__all__ = ["MeasurementStore"]


class MeasurementStore:
    """The measurements of one page, in memory and in ``path``.

    Parameters
    ----------
    path : str or path-like
        The list's file; read when it exists (the job is reopened), written after each change.

    Raises
    ------
    InputError
        An existing file that is not a points file this reads.
    """

    def __init__(self, path) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._records: list[dict] = _read(self.path) if self.path.exists() else []
        self._next_id = 1 + max((r["id"] for r in self._records), default=0)

    def records(self) -> list[dict]:
        """Copies of the records, in the order made."""
        with self._lock:
            return copy.deepcopy(self._records)

    def get(self, ident: int) -> dict:
        """A copy of record ``ident``.

        Raises
        ------
        InputError
            No such record.
        """
        with self._lock:
            return copy.deepcopy(self._find(ident))

    def _find(self, ident: int) -> dict:
        for record in self._records:
            if record["id"] == ident:
                return record
        raise InputError(f"expected the id of a measurement in the list, got {ident}")

    def add(self, record: dict) -> dict:
        """Give ``record`` the next id, append it and save; returns a copy."""
        with self._lock:
            record = dict(copy.deepcopy(record), id=self._next_id)
            self._save(self._records + [record])
            self._records.append(record)
            self._next_id += 1
            return copy.deepcopy(record)

    def replace(self, ident: int, changes: dict) -> dict:
        """Update the fields of record ``ident`` and save; returns a copy."""
        with self._lock:
            old = self._find(ident)
            new = dict(old, **copy.deepcopy(changes))
            self._save([new if r is old else r for r in self._records])
            self._records = [new if r is old else r for r in self._records]
            return copy.deepcopy(new)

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
        _write(self.path, records)


def _read(path: Path) -> list[dict]:
    import json
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _write(path: Path, records: list[dict]) -> None:
    import json

    from uwrange.io.atomic import atomic_write
    with atomic_write(path) as f:
        for r in records:
            f.write((json.dumps(r) + "\n").encode())
