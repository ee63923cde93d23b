"""Refractive index of (sea) water: Quan & Fry (1995), presets and a pressure correction.

References
----------
X. Quan and E. S. Fry, "Empirical equation for the index of refraction of seawater",
Applied Optics 34(18):3477-3480, 1995. Valid for S = 0-35 PSU, T = 0-30 degC,
lambda = 400-700 nm, atmospheric pressure; the index is relative to air.
"""

from __future__ import annotations

from uwrange.errors import InputError

__all__ = [
    "quan_fry_index",
    "WATER_PRESETS",
    "water_index_from_preset",
    "pressure_corrected_index",
    "DEFAULT_WAVELENGTH_NM",
    "SALINITY_RANGE_PSU",
    "TEMPERATURE_RANGE_C",
    "WAVELENGTH_RANGE_NM",
]

#: The ranges where the Quan & Fry (1995) fit holds (salinity PSU, temperature degC, nm).
SALINITY_RANGE_PSU = (0.0, 40.0)
TEMPERATURE_RANGE_C = (-2.0, 35.0)
WAVELENGTH_RANGE_NM = (380.0, 750.0)

#: Luminance / green wavelength used to choose one index for grey-level matching (docs/optics.md §3.2).
DEFAULT_WAVELENGTH_NM = 540.0

#: name -> (salinity_psu, temperature_c, wavelength_nm)
WATER_PRESETS: dict[str, tuple[float, float, float]] = {
    "fresh": (0.0, 20.0, DEFAULT_WAVELENGTH_NM),
    "sea": (35.0, 20.0, DEFAULT_WAVELENGTH_NM),
    "baltic": (7.0, 10.0, DEFAULT_WAVELENGTH_NM),
    "cold-sea": (35.0, 4.0, DEFAULT_WAVELENGTH_NM),
}

_N = (1.31405, 1.779e-4, -1.05e-6, 1.6e-8, -2.02e-6, 15.868, 0.01155, -0.00423, -4382.0, 1.1455e6)

#: Approximate pressure coefficient, +1.5e-5 per bar (Waxler et al. 1964, via docs/optics.md §3.1).
PRESSURE_COEFF_PER_BAR = 1.5e-5


def quan_fry_index(salinity_psu: float, temperature_c: float,
                   wavelength_nm: float = DEFAULT_WAVELENGTH_NM) -> float:
    """Refractive index of sea water relative to air (Quan & Fry 1995).

    Parameters
    ----------
    salinity_psu : float
        Salinity S in PSU (per mille), 0-35 (up to 40 accepted, extrapolated).
    temperature_c : float
        Temperature T in degrees Celsius, 0-30 (-2 to 35 accepted, extrapolated).
    wavelength_nm : float, optional
        Vacuum wavelength lambda in nm, 400-700.

    Returns
    -------
    float
        n(S, T, lambda).

    Raises
    ------
    InputError
        If an argument is outside the accepted range.

    Notes
    -----
    .. math::

        n = n_0 + (n_1 + n_2 T + n_3 T^2) S + n_4 T^2 + (n_5 + n_6 S + n_7 T)/\\lambda
            + n_8/\\lambda^2 + n_9/\\lambda^3

    with n0 = 1.31405, n1 = 1.779e-4, n2 = -1.05e-6, n3 = 1.6e-8, n4 = -2.02e-6, n5 = 15.868,
    n6 = 0.01155, n7 = -0.00423, n8 = -4382, n9 = 1.1455e6. Fresh water at 20 degC and
    589.3 nm gives 1.3330.
    """
    s, t, lam = float(salinity_psu), float(temperature_c), float(wavelength_nm)
    if not SALINITY_RANGE_PSU[0] <= s <= SALINITY_RANGE_PSU[1]:
        raise InputError(f"expected salinity in 0-40 PSU, got {s:g}")
    if not TEMPERATURE_RANGE_C[0] <= t <= TEMPERATURE_RANGE_C[1]:
        raise InputError(f"expected water temperature in -2 to 35 degC, got {t:g}")
    if not WAVELENGTH_RANGE_NM[0] <= lam <= WAVELENGTH_RANGE_NM[1]:
        raise InputError(f"expected wavelength in 380-750 nm, got {lam:g}")
    n0, n1, n2, n3, n4, n5, n6, n7, n8, n9 = _N
    return (n0 + (n1 + n2 * t + n3 * t * t) * s + n4 * t * t
            + (n5 + n6 * s + n7 * t) / lam + n8 / lam**2 + n9 / lam**3)


def water_index_from_preset(name: str) -> float:
    """Index of a named water preset (see :data:`WATER_PRESETS`).

    Raises
    ------
    InputError
        If the preset name is unknown.
    """
    try:
        s, t, lam = WATER_PRESETS[name]
    except KeyError as exc:
        raise InputError(
            f"expected a water preset in {sorted(WATER_PRESETS)}, got {name!r}") from exc
    return quan_fry_index(s, t, lam)


def pressure_corrected_index(index: float, pressure_bar: float) -> float:
    """Add the approximate pressure term ``+1.5e-5 per bar`` (gauge pressure) to an index.

    About +0.0015 per 1000 m of depth (+0.11 % depth scale); approximate, see docs/optics.md §3.1.

    Raises
    ------
    InputError
        If the pressure is negative.
    """
    if pressure_bar < 0:
        raise InputError(f"expected a non-negative gauge pressure in bar, got {pressure_bar:g}")
    return float(index) + PRESSURE_COEFF_PER_BAR * float(pressure_bar)
