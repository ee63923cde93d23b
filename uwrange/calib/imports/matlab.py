"""MATLAB's stereo parameters (Computer Vision Toolbox) saved as a ``.mat`` file, in.

MATLAB objects cannot be read outside MATLAB; their plain-struct form can. Export with::

    s = toStruct(stereoParams);
    save('stereo.mat', 's');          % or save('stereo.mat', '-struct', 's'); not -v7.3

The struct layout read (``toStruct(stereoParameters)``):

``CameraParameters1``, ``CameraParameters2``
    ``toStruct(cameraParameters)`` each: ``IntrinsicMatrix`` (3x3, MATLAB's transposed
    ``[fx 0 0; s fy 0; cx cy 1]``) or ``K`` (``[fx s cx; 0 fy cy; 0 0 1]``, newer releases),
    ``RadialDistortion`` (1x2 or 1x3: k1 k2 [k3]), ``TangentialDistortion`` (1x2: p1 p2),
    ``ImageSize`` (``[rows cols]``).
``RotationOfCamera2`` (3x3), ``TranslationOfCamera2`` (1x3)
    MATLAB's row-vector convention ``[x2 y2 z2] = [x1 y1 z1] * R + t``: ``R = R_matlab^T``,
    ``T = t^T`` here.
``WorldUnits``
    ``'millimeters'`` (the Stereo Camera Calibrator's default), ``'centimeters'``,
    ``'meters'``, ``'inches'``; lengths are converted to metres.

MATLAB's pixels are 1-based (the centre of the top-left pixel is (1, 1)), OpenCV's 0-based:
``c_x = c_x^{MATLAB} - 1``, ``c_y = c_y^{MATLAB} - 1``; the distortion model is OpenCV's.
Skew is not modelled by OpenCV's undistortion: a non-zero one is refused.
"""

from __future__ import annotations

import os

import numpy as np

from uwrange.calib.imports.rig import (
    ImportedCalibration, check_size, matrix, need_file, pinhole_rig)
from uwrange.errors import CalibrationFileError

__all__ = ["read_matlab_stereo", "WORLD_UNITS_M"]

#: ``WorldUnits`` -> metres.
WORLD_UNITS_M = {"millimeters": 1e-3, "mm": 1e-3, "centimeters": 1e-2, "cm": 1e-2,
                 "meters": 1.0, "m": 1.0, "inches": 0.0254, "in": 0.0254}


def _field(obj, name):
    if isinstance(obj, dict):
        return obj.get(name)
    return getattr(obj, name, None)


def _fields(obj) -> list[str]:
    if isinstance(obj, dict):
        return [k for k in obj if not k.startswith("__")]
    return list(getattr(obj, "_fieldnames", []) or [])


def _find_stereo(doc: dict):
    if "CameraParameters1" in doc:
        return doc
    for key, value in doc.items():
        if not key.startswith("__") and _field(value, "CameraParameters1") is not None:
            return value
    return None


def _camera(s, name: str, p):
    cam = _field(s, name)
    if cam is None:
        raise CalibrationFileError(f"expected {name} in the MATLAB stereo parameters of "
                                   f"{p.name}, got none")
    if _field(cam, "K") is not None:
        K = matrix(_field(cam, "K"), (3, 3), f"{name}.K", p)
    elif _field(cam, "IntrinsicMatrix") is not None:
        K = matrix(_field(cam, "IntrinsicMatrix"), (3, 3), f"{name}.IntrinsicMatrix", p).T
    else:
        raise CalibrationFileError(f"expected IntrinsicMatrix or K in {name} of {p.name}, got "
                                   f"fields {', '.join(_fields(cam)[:8])}")
    if abs(K[0, 1]) > 0:
        raise CalibrationFileError(f"expected no skew in {name} of {p.name} (OpenCV's lens "
                                   f"model has none), got {K[0, 1]:g}; calibrate with "
                                   "EstimateSkew false")
    K = K.copy()
    K[0, 2] -= 1.0   # 1-based (MATLAB) -> 0-based (OpenCV) pixel centres
    K[1, 2] -= 1.0
    for key in ("RadialDistortion", "ImageSize"):
        if _field(cam, key) is None:
            raise CalibrationFileError(f"expected {key} in {name} of {p.name}, got none")
    radial = np.atleast_1d(np.asarray(_field(cam, "RadialDistortion"), np.float64)).ravel()
    if radial.size not in (2, 3):
        raise CalibrationFileError(f"expected 2 or 3 radial coefficients in {name} of {p.name}, "
                                   f"got {radial.size}")
    tangential = _field(cam, "TangentialDistortion")
    tang = np.zeros(2) if tangential is None else matrix(tangential, (1, 2),
                                                        f"{name}.TangentialDistortion", p).ravel()
    D = np.array([radial[0], radial[1], tang[0], tang[1], radial[2] if radial.size == 3 else 0.0])
    rows, cols = (int(v) for v in matrix(_field(cam, "ImageSize"), (1, 2), f"{name}.ImageSize",
                                         p).ravel())
    return K, D, (cols, rows)


def read_matlab_stereo(path: str | os.PathLike, *, image_size: tuple[int, int] | None = None,
                       unit_m: float | None = None) -> ImportedCalibration:
    """Read ``toStruct(stereoParams)`` from a ``.mat`` file (layout in the module docstring).

    Parameters
    ----------
    path : str or path-like
    image_size : tuple of int, optional
        Must equal ``ImageSize`` when given.
    unit_m : float, optional
        Metres per length unit; overrides ``WorldUnits``.

    Returns
    -------
    ImportedCalibration

    Raises
    ------
    CalibrationFileError
        Not a MATLAB file (or a v7.3 one), no stereo parameters struct, a field missing, a
        skew, unknown ``WorldUnits``, or two image sizes.
    InputError
        ``image_size`` other than the file's.
    """
    import scipy.io

    p = need_file(path, "a MATLAB .mat file")
    try:
        doc = scipy.io.loadmat(str(p), squeeze_me=True, struct_as_record=False)
    except NotImplementedError as exc:   # HDF5-based v7.3 files
        raise CalibrationFileError(f"expected a MATLAB .mat file of version 7 or older, got a "
                                   f"v7.3 (HDF5) file {p.name}; save it with save(..., '-v7')"
                                   ) from exc
    except (ValueError, TypeError, OSError) as exc:
        raise CalibrationFileError(f"expected a MATLAB .mat file, got {p.name} that scipy "
                                   "cannot read") from exc
    s = _find_stereo(doc)
    if s is None:
        raise CalibrationFileError(f"expected toStruct(stereoParams) (a struct with "
                                   f"CameraParameters1) in {p.name}, got variables "
                                   f"{', '.join(_fields(doc)[:8]) or 'none'}")
    K1, D1, size1 = _camera(s, "CameraParameters1", p)
    K2, D2, size2 = _camera(s, "CameraParameters2", p)
    if size1 != size2:
        raise CalibrationFileError(f"expected one ImageSize for both cameras in {p.name}, got "
                                   f"{size1} and {size2} (width, height)")
    size = check_size(size1, image_size, p)
    for key in ("RotationOfCamera2", "TranslationOfCamera2"):
        if _field(s, key) is None:
            raise CalibrationFileError(f"expected {key} in the stereo parameters of {p.name}, "
                                       "got none")
    notes = []
    if unit_m is None:
        units = str(_field(s, "WorldUnits") or "millimeters").strip().lower()
        if units not in WORLD_UNITS_M:
            raise CalibrationFileError(f"expected WorldUnits in {sorted(set(WORLD_UNITS_M))} in "
                                       f"{p.name}, got {units!r}; pass --unit")
        unit_m = WORLD_UNITS_M[units]
        notes.append(f"lengths in {units} (WorldUnits)")
    R = matrix(_field(s, "RotationOfCamera2"), (3, 3), "RotationOfCamera2", p).T
    T = matrix(_field(s, "TranslationOfCamera2"), (1, 3), "TranslationOfCamera2", p).ravel()
    notes.append("MATLAB's 1-based principal points moved to OpenCV's 0-based pixels (-1 px)")
    calib = pinhole_rig(K1, D1, K2, D2, R, T * unit_m, size, f"MATLAB stereoParameters {p.name}")
    return ImportedCalibration(calib, tuple(notes))
