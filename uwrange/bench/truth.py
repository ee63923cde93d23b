"""Ground truth of rendered scenes and calibration sets: their ``truth.json``, read in one place.

``uwrange synth`` writes a ``truth.json`` next to every rendered scene and calibration set
(:mod:`uwrange.synth.bundle`): the rig (``rig``, :meth:`~uwrange.synth.rig.StereoRig.to_dict`),
the medium, and for scenes the target's truth depth. :func:`read_truth` is the one reader;
:func:`rig_from_truth` and :func:`truth_calibration` turn its ``rig`` record into the
renderer's rig and the rig's true calibration.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from uwrange.calib.model import StereoCalibration
from uwrange.errors import DatasetError, InputError
from uwrange.synth.rig import StereoRig, rig_from_dict
from uwrange.synth.truth import truth_air_calibration, truth_water_calibration

__all__ = ["TRUTH_FILE", "read_truth", "rig_from_truth", "truth_calibration", "scene_truth"]

#: File name of the truth record in a rendered scene or calibration set folder.
TRUTH_FILE = "truth.json"


def read_truth(folder_or_file: str | os.PathLike, *, require: Iterable[str] = ()) -> dict[str, Any]:
    """Read the ``truth.json`` of a rendered folder.

    Parameters
    ----------
    folder_or_file : str or path-like
        The scene / calibration set folder, or the ``truth.json`` itself.
    require : iterable of str, optional
        Keys that must be present; nested keys joined by dots (``"target.median_depth_m"``).

    Returns
    -------
    dict
        The parsed JSON object.

    Raises
    ------
    DatasetError
        If the file is missing or unreadable, is not a JSON object, or lacks a required key
        (the message names the file and the key).
    """
    path = Path(folder_or_file)
    if path.is_dir():
        path = path / TRUTH_FILE
    if not path.is_file():
        raise DatasetError(f"expected a {TRUTH_FILE} at {path}, got no such file; render the "
                           "folder with uwrange synth")
    try:
        truth = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise DatasetError(f"expected JSON in {path}, got {exc}") from exc
    if not isinstance(truth, dict):
        raise DatasetError(f"expected a JSON object in {path}, got a {type(truth).__name__}")
    for key in require:
        node: Any = truth
        for part in key.split("."):
            if not isinstance(node, dict) or part not in node:
                have = sorted(node) if isinstance(node, dict) else type(node).__name__
                raise DatasetError(f"expected key {key!r} in {path}, got {have} at {part!r}; "
                                   "re-render the folder with uwrange synth")
            node = node[part]
    return truth


def rig_from_truth(truth: dict[str, Any], *, source: str = TRUTH_FILE) -> StereoRig:
    """Rebuild the renderer's :class:`~uwrange.synth.rig.StereoRig` from a ``truth.json``.

    Parameters
    ----------
    truth : dict
        :func:`read_truth` of a rendered folder (``truth["rig"]`` as written by
        :meth:`StereoRig.to_dict`).
    source : str, optional
        Where it came from, for the error message.

    Returns
    -------
    StereoRig

    Raises
    ------
    DatasetError
        If the rig record is missing or malformed.
    """
    try:
        return rig_from_dict(truth["rig"])
    except (KeyError, TypeError, InputError) as exc:
        raise DatasetError(f"expected a rig record (left, right, R, T, ports, medium_index) in "
                           f"{source}, got an error at {exc!r}; re-render the scene with "
                           "uwrange synth") from exc


def truth_calibration(rig: StereoRig) -> StereoCalibration:
    """The rig's true calibration: model ``none`` in air, the ``radial`` model in water.

    Parameters
    ----------
    rig : StereoRig
        The rendered rig (``rig.medium_index`` 1.0 = air).

    Returns
    -------
    StereoCalibration
        :func:`~uwrange.synth.truth.truth_air_calibration` in air,
        :func:`~uwrange.synth.truth.truth_water_calibration` (radial, with the virtual-centre
        shift Delta of the port) in water.
    """
    return truth_water_calibration(rig, model="radial") if rig.in_water \
        else truth_air_calibration(rig)


def scene_truth(folder: Path) -> dict[str, Any]:
    """Name, medium, truth and nominal target distance (m) and water type of a bundled scene.

    Raises
    ------
    DatasetError
        From :func:`read_truth`: no ``truth.json``, or one without ``medium`` and the target's
        ``median_depth_m`` and ``nominal_distance_m``.
    """
    t = read_truth(folder, require=("medium", "target.median_depth_m",
                                    "target.nominal_distance_m"))
    return {"name": Path(folder).name, "medium": t["medium"],
            "truth_m": t["target"]["median_depth_m"],
            "nominal_m": t["target"]["nominal_distance_m"], "water_type": t.get("water_type")}


def _scene_truth_m(rows: list[dict], scene: str) -> float:
    return next(r["truth_m"] for r in rows if r["scene"] == scene)
