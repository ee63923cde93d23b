"""Ground truth of a bundled scene: its ``truth.json``.
"""

from __future__ import annotations

import json
from pathlib import Path

from uwrange.errors import DatasetError

# ---------------------------------------------------------------------------- calibrations

def _truth(folder: Path) -> dict:
    path = folder / "truth.json"
    if not path.is_file():
        raise DatasetError(f"expected a truth.json in {folder} (a calib_data set), got none")
    return json.loads(path.read_text())


def _scene_truth(folder: Path) -> dict:
    t = _truth(folder)
    return {"name": folder.name, "medium": t["medium"], "truth_m": t["target"]["median_depth_m"],
            "nominal_m": t["target"]["nominal_distance_m"], "water_type": t.get("water_type")}


def _scene_truth_m(rows: list[dict], scene: str) -> float:
    return next(r["truth_m"] for r in rows if r["scene"] == scene)
