"""Quan & Fry (1995) index of sea water against the table in docs/optics.md §3.1."""

import pytest

from uwrange.errors import InputError
from uwrange.optics.water import (
    WATER_PRESETS,
    pressure_corrected_index,
    quan_fry_index,
    water_index_from_preset,
)


@pytest.mark.parametrize("s, t, lam, n", [
    (0.0, 0.0, 450.0, 1.34024), (0.0, 20.0, 589.3, 1.33300), (0.0, 30.0, 650.0, 1.33025),
    (35.0, 0.0, 450.0, 1.34737), (35.0, 20.0, 532.0, 1.34151), (35.0, 30.0, 650.0, 1.33650),
])
def test_table_values(s, t, lam, n):
    # the table is printed to 5 decimals: half a unit of the last digit
    assert quan_fry_index(s, t, lam) == pytest.approx(n, abs=5e-6)


def test_presets_and_pressure():
    assert set(WATER_PRESETS) >= {"fresh", "sea"}
    assert water_index_from_preset("sea") == pytest.approx(quan_fry_index(35, 20, 540))
    assert pressure_corrected_index(1.34, 100.0) == pytest.approx(1.3415)


@pytest.mark.parametrize("args, match", [((50, 20, 540), "salinity"), ((0, 60, 540), "temperature"),
                                         ((0, 20, 1000), "wavelength")])
def test_out_of_range(args, match):
    with pytest.raises(InputError, match=match):
        quan_fry_index(*args)


def test_bad_preset_and_pressure():
    with pytest.raises(InputError, match="preset"):
        water_index_from_preset("lake")
    with pytest.raises(InputError, match="pressure"):
        pressure_corrected_index(1.34, -1)
