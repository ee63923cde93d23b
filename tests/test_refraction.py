"""Flat-port refraction: vector Snell, forward projection, the radial law (docs/optics.md §1)."""

import numpy as np
import pytest

from uwrange.errors import InputError
from uwrange.optics.camera import normalised_to_rays
from uwrange.optics.refraction import (
    FlatPort,
    project_to_air,
    radial_air_from_virtual,
    radial_taylor_coefficients,
    radial_virtual_from_air,
    refract,
    trace_rows,
    trace_to_water,
    virtual_centre_shift_m,
)

F_PX = 914.0  # focal of the bundled rig: converts normalised errors to pixels

PORTS = [FlatPort(0.005, 0.008, 1.52), FlatPort(0.0, 0.0), FlatPort(0.02, 0.01, 1.49),
         FlatPort.tilted(0.01, 0.01, 1.52, tilt_x_rad=np.deg2rad(1.0), tilt_y_rad=np.deg2rad(-2.0))]


@pytest.fixture(scope="module")
def air_rays():
    rng = np.random.default_rng(0)
    xy = rng.uniform(-0.75, 0.75, (2000, 2))  # up to ~47 deg off axis: beyond the 38 deg corner
    return xy, normalised_to_rays(xy)


@pytest.mark.parametrize("port", PORTS)
@pytest.mark.parametrize("n_water", [1.0, 1.333, 1.34])
def test_round_trip_trace_then_project(port, n_water, air_rays):
    xy, a = air_rays
    origins, dirs = trace_to_water(a, port, n_water)
    s = np.random.default_rng(1).uniform(0.2, 8.0, len(a))
    points = origins + s[:, None] * dirs
    back = project_to_air(points, port, n_water)
    err_px = F_PX * np.abs(back[:, :2] / back[:, 2:] - xy)
    # The issue asks for 1e-6 px; Newton converges to machine precision (~1e-12 px).
    assert err_px.max() < 1e-6


@pytest.mark.parametrize("port", PORTS)
def test_snell_sine_ratio(port, air_rays):
    _, a = air_rays
    n_w = 1.34
    _, w = trace_to_water(a, port, n_w)
    n = port.normal_vec
    sin_air = np.linalg.norm(np.cross(a, n), axis=1)
    sin_water = np.linalg.norm(np.cross(w, n), axis=1)
    sel = sin_air > 1e-3
    # Parallel layers: n_a sin(th_a) = n_w sin(th_w) exactly (glass drops out), to rounding.
    assert np.abs(sin_air[sel] / sin_water[sel] - n_w).max() < 1e-12
    # and the refracted ray stays in the plane of incidence
    coplanar = np.einsum("ij,ij->i", np.cross(a, n), w)
    assert np.abs(coplanar).max() < 1e-12


def test_refract_is_unit_and_identity_for_equal_indices(air_rays):
    _, a = air_rays
    n = np.array([0.0, 0.0, 1.0])
    w = refract(a, n, 1.0, 1.52)
    assert np.allclose(np.linalg.norm(w, axis=1), 1.0, atol=1e-14)
    assert np.allclose(refract(a, n, 1.3, 1.3), a, atol=1e-15)


def test_total_internal_reflection_raises():
    v = normalised_to_rays(np.array([[3.0, 0.0]]))  # 71.6 deg in the dense medium
    with pytest.raises(InputError, match="total internal reflection"):
        refract(v, np.array([0.0, 0.0, 1.0]), 1.5, 1.0)


def test_trace_rows_is_each_row_s_own_port_and_nan_where_it_has_no_way_through(air_rays):
    """Every ray with a port and water of its own: each block of rows equals
    trace_to_water with that block's port; a ray not pointing through its port and one
    beyond the critical angle (leaving glass into air at 71.6 deg) give NaN rows, not an
    error, while trace_to_water refuses both."""
    _, a = air_rays
    a = a[:300]
    ports, waters = PORTS[:3], (1.333, 1.34, 1.0)

    def stack(f):
        return np.concatenate([np.full(a.shape[0], f(p, w)) for p, w in zip(ports, waters)])

    normal = np.concatenate([np.repeat(p.normal_vec[None], a.shape[0], axis=0) for p in ports])
    o, w = trace_rows(np.concatenate([a] * 3), normal, stack(lambda p, w: p.distance_m),
                      stack(lambda p, w: p.thickness_m), stack(lambda p, w: p.glass_index),
                      stack(lambda p, w: w))
    for k, (port, water) in enumerate(zip(ports, waters)):
        o_k, w_k = trace_to_water(a, port, water)
        np.testing.assert_allclose(o[k * 300:(k + 1) * 300], o_k, atol=1e-15)
        np.testing.assert_allclose(w[k * 300:(k + 1) * 300], w_k, atol=1e-15)
    away = np.array([[0.0, 0.0, -1.0], [0.0, 0.0, 1.0]])
    o, w = trace_rows(away, np.array([[0.0, 0.0, 1.0]] * 2), np.full(2, 0.005),
                      np.full(2, 0.008), np.full(2, 1.52), np.full(2, 1.34))
    assert np.isnan(o[0]).all() and np.isfinite(o[1]).all()
    with pytest.raises(InputError, match="pointing through the port"):
        trace_to_water(away, FlatPort(0.005, 0.008), 1.34)
    steep = normalised_to_rays(np.array([[3.0, 0.0]]))
    assert np.isnan(refract(steep, np.array([0.0, 0.0, 1.0]), 1.5, 1.0, strict=False)).all()


@pytest.mark.parametrize("n_w", [1.333, 1.34])
def test_radial_law_equals_vector_snell_for_d0(n_w, air_rays):
    xy, a = air_rays
    _, w = trace_to_water(a, FlatPort(0.0, 0.0), n_w)
    exact = w[:, :2] / w[:, 2:]
    # Closed form vs traced direction: the issue asks for 1e-9 px.
    assert F_PX * np.abs(radial_virtual_from_air(xy, n_w) - exact).max() < 1e-9
    assert F_PX * np.abs(radial_air_from_virtual(exact, n_w) - xy).max() < 1e-9


def test_radial_directions_do_not_depend_on_port(air_rays):
    xy, a = air_rays
    _, w0 = trace_to_water(a, FlatPort(0.0, 0.0), 1.34)
    _, w1 = trace_to_water(a, FlatPort(0.02, 0.012, 1.77), 1.34)
    assert np.abs(w0 - w1).max() < 1e-13  # docs/optics.md §1.2: only the origin moves


def test_radial_beyond_critical_angle_is_nan():
    out = radial_air_from_virtual(np.array([[1.5, 0.0]]), 1.34)  # tan(56 deg) > critical
    assert np.all(np.isnan(out))


def test_paraxial_virtual_centre_shift_matches_table():
    # docs/optics.md §1.4 table: n_w 1.333, t 10 mm, d 10 mm -> Delta +2.100 mm; d 0 -> -1.230 mm
    assert virtual_centre_shift_m(FlatPort(0.010, 0.010, 1.52), 1.333) == pytest.approx(0.002100, abs=2e-6)
    assert virtual_centre_shift_m(FlatPort(0.0, 0.010, 1.52), 1.333) == pytest.approx(-0.001230, abs=2e-6)


def test_paraxial_axis_crossing_equals_delta():
    port = FlatPort(0.010, 0.010, 1.52)
    a = normalised_to_rays(np.array([[1e-4, 0.0]]))
    o, w = trace_to_water(a, port, 1.333)
    # back-extend the water ray to the optical axis (x = 0)
    s = -o[0, 0] / w[0, 0]
    z_axis = o[0, 2] + s * w[0, 2]
    assert -z_axis == pytest.approx(virtual_centre_shift_m(port, 1.333), abs=1e-8)


def test_taylor_coefficients():
    k1, k2, k3 = radial_taylor_coefficients(1.333)
    assert (k1, k2, k3) == pytest.approx((0.3884, 0.2263, 0.1465), abs=5e-5)  # docs/optics.md §1.5


@pytest.mark.parametrize("kwargs, match", [
    (dict(distance_m=-0.001, thickness_m=0.01), "port distance"),
    (dict(distance_m=0.0, thickness_m=-1.0), "glass thickness"),
    (dict(distance_m=0.0, thickness_m=0.01, glass_index=0.5), "glass index"),
    (dict(distance_m=0.0, thickness_m=0.01, normal=(0.0, 0.0, -1.0)), "normal"),
])
def test_bad_port(kwargs, match):
    with pytest.raises(InputError, match=match):
        FlatPort(**kwargs)


def test_project_inside_housing_and_bad_shapes():
    port = FlatPort(0.01, 0.01)
    with pytest.raises(InputError, match="inside the housing"):
        project_to_air(np.array([[0.0, 0.0, 0.015]]), port, 1.34)
    with pytest.raises(InputError, match="shape"):
        project_to_air(np.zeros((3, 2)), port, 1.34)
    with pytest.raises(InputError, match="through the port"):
        trace_to_water(np.array([[0.0, 0.0, -1.0]]), port, 1.34)
    with pytest.raises(InputError, match="shape"):
        radial_virtual_from_air(np.zeros((2, 3)), 1.34)
