"""Calibrations from the field's other tools, read into a :class:`StereoCalibration`.

One module per format: ``dlt.py`` (DLTdv / Argus / StereoMorph coefficients), ``matlab.py``
(MATLAB ``stereoParameters`` as a ``.mat`` struct), ``kalibr.py`` (camchain YAML), ``ros.py``
(a ROS ``camera_info`` pair and OpenCV's ``intrinsics.yml`` / ``extrinsics.yml``: the
inverses of ``uwrange export``), ``fisheye.py`` (the equidistant lens carried into OpenCV's
rational model) and ``rig.py`` (what they share). :func:`import_calibration` picks the reader.
"""

from __future__ import annotations

import os
from pathlib import Path

from uwrange.calib.imports.rig import ImportedCalibration
from uwrange.errors import CalibrationFileError, InputError

__all__ = ["IMPORT_FORMATS", "ImportedCalibration", "import_calibration", "sniff_foreign",
           "read_foreign"]

#: ``uwrange import --from`` formats and the files each takes.
IMPORT_FORMATS = {"dlt": "a CSV of 11 rows, one column per camera",
                  "matlab": "a .mat file with toStruct(stereoParams)",
                  "kalibr": "a camchain YAML",
                  "ros": "left and right camera_info YAML (or a folder with left.yaml, right.yaml)",
                  "opencv": "intrinsics.yml and extrinsics.yml (or a folder holding them)"}
_PAIR_NAMES = {"ros": ("left.yaml", "right.yaml"), "opencv": ("intrinsics.yml", "extrinsics.yml")}


def _files(fmt: str, paths: list[Path]) -> list[Path]:
    if fmt in _PAIR_NAMES:
        if len(paths) == 1 and paths[0].is_dir():
            paths = [paths[0] / name for name in _PAIR_NAMES[fmt]]
        if len(paths) != 2:
            raise InputError(f"expected two files for --from {fmt} ({IMPORT_FORMATS[fmt]}), got "
                             f"{len(paths)}")
    elif len(paths) != 1:
        raise InputError(f"expected one file for --from {fmt} ({IMPORT_FORMATS[fmt]}), got "
                         f"{len(paths)}")
    return paths


def import_calibration(paths: list[str | os.PathLike] | str | os.PathLike, fmt: str, *,
                       image_size: tuple[int, int] | None = None, unit_m: float | None = None,
                       origin: str = "lower-left", cameras: tuple | None = None
                       ) -> ImportedCalibration:
    """Read another tool's calibration.

    Parameters
    ----------
    paths : path or list of paths
        The file(s) of :data:`IMPORT_FORMATS` ``[fmt]``.
    fmt : str
        A key of :data:`IMPORT_FORMATS`.
    image_size : tuple of int, optional
        ``(width, height)``; required by ``dlt`` and ``opencv``, checked against the file by
        the others.
    unit_m : float, optional
        Metres per length unit of the file (default: metres; MATLAB: its ``WorldUnits``).
    origin : str, optional
        ``dlt`` only: the pixel convention (:data:`~uwrange.calib.imports.dlt.DLT_ORIGINS`).
    cameras : tuple, optional
        ``dlt``: two 1-based columns; ``kalibr``: two camera keys (default cam0, cam1).

    Returns
    -------
    ImportedCalibration

    Raises
    ------
    InputError
        An unknown format, the wrong number of files, a bad image size.
    CalibrationFileError
        A file of the wrong kind or with missing fields (each reader's own message).
    """
    if fmt not in IMPORT_FORMATS:
        raise InputError(f"expected a format in {tuple(IMPORT_FORMATS)}, got {fmt!r}")
    items = [paths] if isinstance(paths, (str, os.PathLike)) else list(paths)
    files = _files(fmt, [Path(p) for p in items])
    if fmt == "dlt":
        from uwrange.calib.imports.dlt import read_dlt

        return read_dlt(files[0], image_size=image_size, origin=origin,
                        cameras=tuple(cameras or (1, 2)), unit_m=unit_m)
    if fmt == "matlab":
        from uwrange.calib.imports.matlab import read_matlab_stereo

        return read_matlab_stereo(files[0], image_size=image_size, unit_m=unit_m)
    if fmt == "kalibr":
        from uwrange.calib.imports.kalibr import read_kalibr_camchain

        if unit_m not in (None, 1.0):
            raise InputError("expected no --unit with --from kalibr (camchains are in metres)")
        return read_kalibr_camchain(files[0], image_size=image_size,
                                    cameras=tuple(cameras or ("cam0", "cam1")))
    from uwrange.calib.imports.ros import read_opencv_stereo, read_ros_camera_info

    reader = read_ros_camera_info if fmt == "ros" else read_opencv_stereo
    return reader(files[0], files[1], image_size=image_size, unit_m=unit_m)


def sniff_foreign(path: str | os.PathLike) -> str | None:
    """The format of a single-file foreign calibration that needs no options, else None:
    ``matlab`` for a ``.mat`` file, ``kalibr`` for a camchain YAML."""
    p = Path(path)
    if p.suffix.lower() == ".mat":
        return "matlab"
    try:
        head = p.read_bytes()[:4096].decode("utf-8", "replace")
    except OSError:
        return None
    from uwrange.calib.imports.kalibr import looks_like_camchain

    return "kalibr" if looks_like_camchain(head) else None


def read_foreign(path: str | os.PathLike) -> ImportedCalibration:
    """Read a single-file foreign calibration recognised by :func:`sniff_foreign`.

    Raises
    ------
    CalibrationFileError
        Not one of those formats.
    """
    fmt = sniff_foreign(path)
    if fmt is None:
        raise CalibrationFileError(f"expected a MATLAB .mat or a Kalibr camchain, got "
                                   f"{os.fsdecode(path)}")
    return import_calibration(path, fmt)
