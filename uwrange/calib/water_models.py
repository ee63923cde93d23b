"""Derive an in-water calibration from an in-air one (``paraxial`` or ``radial`` model).

The in-air lens model (K, dist) and extrinsics (R, T) are kept; the file records the model,
the water index and the port, and carries the rectification of the effective in-water
cameras, so ``measure`` needs nothing else (docs/optics.md §1.5, §1.6, §6.1).
"""

from __future__ import annotations

from uwrange.calib.file import read_calibration, write_calibration
from uwrange.calib.model import StereoCalibration
from uwrange.calib.rectification import stereo_rectify
from uwrange.errors import InputError
from uwrange.optics.refraction import FlatPort, virtual_centre_shift_m
from uwrange.optics.water import (
    DEFAULT_WAVELENGTH_NM,
    quan_fry_index,
    water_index_from_preset,
)

__all__ = ["WATER_MODELS", "resolve_water_index", "require_air_calibration",
           "derive_water_calibration", "refract_file"]

#: Models that turn an air calibration into a water one.
WATER_MODELS = ("paraxial", "radial")


def resolve_water_index(*, water_index: float | None = None, salinity_psu: float | None = None,
                        temperature_c: float | None = None, wavelength_nm: float | None = None,
                        preset: str | None = None) -> float:
    """The water index from exactly one source: a number, S + T (+ lambda), or a preset.

    Parameters
    ----------
    water_index : float, optional
        n_w directly (1.30-1.40).
    salinity_psu, temperature_c, wavelength_nm : float, optional
        Quan & Fry (1995) inputs; lambda defaults to 540 nm (docs/optics.md §3.2).
    preset : str, optional
        A name of :data:`uwrange.optics.water.WATER_PRESETS` (``fresh``, ``sea``, ...).

    Returns
    -------
    float

    Raises
    ------
    InputError
        If none or more than one source is given, only one of S and T is given, or the index
        is outside 1.30-1.40.
    """
    by_formula = salinity_psu is not None or temperature_c is not None
    sources = sum([water_index is not None, by_formula, preset is not None])
    if sources != 1:
        raise InputError(f"expected exactly one of --water-index, --salinity/--temperature or "
                         f"--water, got {sources}")
    if water_index is not None:
        if not 1.30 <= float(water_index) <= 1.40:
            raise InputError(f"expected a water index in 1.30-1.40, got {water_index}")
        return float(water_index)
    if preset is not None:
        return water_index_from_preset(preset)
    if salinity_psu is None or temperature_c is None:
        raise InputError("expected both --salinity and --temperature, got only one")
    lam = DEFAULT_WAVELENGTH_NM if wavelength_nm is None else wavelength_nm
    return quan_fry_index(salinity_psu, temperature_c, lam)


def require_air_calibration(air: StereoCalibration) -> None:
    """Refuse a calibration that is not of the bare rig in air (the input of ``refract``).

    Raises
    ------
    InputError
        A pre-rectified file (its own message: it has no lens model at all), or one made in
        water or with a refraction model.
    """
    if air.prerectified:
        raise InputError("expected an in-air calibration of the lenses, got a pre-rectified "
                         "one (a Middlebury calib.txt: already rectified, no lens model to "
                         "carry into water); pass the file uwrange calibrate --medium air wrote")
    if air.calibrated_in != "air" or air.refraction_model != "none":
        raise InputError(f"expected an in-air calibration (model none), got one calibrated in "
                         f"{air.calibrated_in} with model {air.refraction_model!r}")


def derive_water_calibration(air: StereoCalibration, *, model: str, water_index: float,
                             port: FlatPort | None = None, use_centre_shift: bool = True,
                             alpha: float = 0.0) -> StereoCalibration:
    """An in-water calibration from an in-air one.

    Parameters
    ----------
    air : StereoCalibration
        Calibrated in air (``calibrated_in == "air"``, model ``none``).
    model : str
        ``"paraxial"`` (f_water = n_w f_air, the paper's rule) or ``"radial"`` (exact
        single-viewpoint law).
    water_index : float
        n_w.
    port : FlatPort, optional
        Port geometry; with ``radial`` and ``use_centre_shift`` it sets the virtual-centre
        shift ``Delta = (n_w - 1) d + (n_w/n_g - 1) t``.
    use_centre_shift : bool, optional
        Apply Delta (radial only).
    alpha : float, optional
        Rectification free scaling.

    Returns
    -------
    StereoCalibration
        ``medium="water"``, ``calibrated_in="air"``, the given model, rectification of the
        effective cameras.

    Raises
    ------
    InputError
        If the model is unknown or the calibration was not made in air.
    """
    if model not in WATER_MODELS:
        raise InputError(f"expected a refraction model in {WATER_MODELS}, got {model!r}")
    require_air_calibration(air)
    delta = 0.0
    if port is not None and model == "radial" and use_centre_shift:
        delta = virtual_centre_shift_m(port, water_index)
    R1, R2, P1, P2, Q = stereo_rectify(
        air.K_left, air.dist_left, air.K_right, air.dist_right, air.R, air.T, air.image_size,
        refraction_model=model, water_index=water_index, centre_shift_m=delta, alpha=alpha)
    return air.replace(
        medium="water", refraction_model=model, water_index=float(water_index),
        port_distance_m=None if port is None else port.distance_m,
        port_thickness_m=None if port is None else port.thickness_m,
        port_glass_index=None if port is None else port.glass_index,
        centre_shift_m=delta, R1=R1, R2=R2, P1=P1, P2=P2, Q=Q,
        epipolar_error_px=float("nan"),
        source=f"uwrange refract --model {model} (n_w = {water_index:.5f}) from: {air.source}")


def housed_air_calibration(air: StereoCalibration, port: FlatPort) -> StereoCalibration:
    """An in-air calibration of a housed camera, with the port's plate shift applied.

    In air a plane-parallel port bends no ray but shifts them: the virtual centre sits
    ``Delta_air = (1/n_g - 1) t`` from the lens (negative: in front; docs/optics.md §1.4 with
    n = 1). A calibration through the port cannot see this offset (it is degenerate with the
    board distance), so depth needs ``Z = f B / d - Delta_air``. Measured on the bundled air
    scenes: -1.2 % -> -0.2 % at 0.27 m (docs/benchmarks.md).

    Raises
    ------
    InputError
        If the calibration was not made in air with model ``none``.
    """
    require_air_calibration(air)
    return air.replace(
        centre_shift_m=virtual_centre_shift_m(port, 1.0), port_distance_m=port.distance_m,
        port_thickness_m=port.thickness_m, port_glass_index=port.glass_index,
        source=f"uwrange refract --medium air (port plate shift) from: {air.source}")


def refract_file(air_path, output_path, *, model: str, water_index: float | None = None,
                 salinity_psu: float | None = None, temperature_c: float | None = None,
                 wavelength_nm: float | None = None, preset: str | None = None,
                 port_distance_m: float | None = None, port_thickness_m: float | None = None,
                 glass_index: float = 1.52, use_centre_shift: bool = True,
                 medium: str = "water") -> StereoCalibration:
    """Read an air calibration file, derive the water model and write it (``uwrange refract``).

    With ``medium="air"`` the rig stays in air and only the port's plate shift is applied
    (:func:`housed_air_calibration`; the port is required, the water index is not used).

    Parameters
    ----------
    air_path, output_path : str or path-like
        Input (in-air) and output calibration files.
    model : str
        ``"paraxial"`` or ``"radial"``.
    water_index, salinity_psu, temperature_c, wavelength_nm, preset
        Exactly one source of n_w, see :func:`resolve_water_index`.
    port_distance_m, port_thickness_m : float, optional
        Flat port: distance from the entrance pupil to the glass, and glass thickness; give
        both or neither.
    glass_index : float, optional
        n_g of the port.
    use_centre_shift : bool, optional
        Apply the virtual-centre shift Delta (radial, with a port).

    Returns
    -------
    StereoCalibration
        What was written.

    Raises
    ------
    InputError
        For a bad option combination; CalibrationFileError for a bad input file.
    """
    if medium not in ("water", "air"):
        raise InputError(f"expected medium 'water' or 'air', got {medium!r}")
    if medium == "air":
        if port_distance_m is None or port_thickness_m is None:
            raise InputError("expected --port-distance and --glass-thickness with --medium air "
                             "(the plate shift is all that changes in air)")
        housed = housed_air_calibration(read_calibration(air_path),
                                        FlatPort(port_distance_m, port_thickness_m, glass_index))
        write_calibration(housed, output_path)
        return housed
    n_w = resolve_water_index(water_index=water_index, salinity_psu=salinity_psu,
                              temperature_c=temperature_c, wavelength_nm=wavelength_nm,
                              preset=preset)
    if (port_distance_m is None) != (port_thickness_m is None):
        raise InputError("expected both --port-distance and --glass-thickness, got only one")
    port = None if port_distance_m is None else FlatPort(port_distance_m, port_thickness_m,
                                                         glass_index)
    water = derive_water_calibration(read_calibration(air_path), model=model, water_index=n_w,
                                     port=port, use_centre_shift=use_centre_shift)
    write_calibration(water, output_path)
    return water
