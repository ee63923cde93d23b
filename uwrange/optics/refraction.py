"""Flat-port refraction: exact vector-Snell ray tracing and the single-viewpoint radial law.

Pure numpy. A camera looks through a flat port (air | glass | outer medium). Rays are given in
the camera frame (x right, y down, z forward, centre of projection at the origin) and *after*
in-air undistortion, so refraction acts on ideal pinhole rays. The outer medium is water for
underwater use, or air (index 1) for a housing used in air, where the plate only shifts rays.

References
----------
docs/optics.md §1 (project note); T. Treibitz, Y. Schechner, C. Kunz, H. Singh, "Flat refractive
geometry", IEEE TPAMI 34(1), 2012; A. Agrawal, S. Ramalingam, Y. Taguchi, V. Chari, "A theory of
multi-layer flat refractive geometry", CVPR 2012.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from uwrange.errors import InputError

__all__ = [
    "FlatPort",
    "refract",
    "trace_to_water",
    "trace_rows",
    "project_to_air",
    "project_through_port",
    "port_normal_from_tilt",
    "tilt_from_port_normal",
    "air_from_water_dirs",
    "virtual_centre_shift_m",
    "radial_virtual_from_air",
    "radial_air_from_virtual",
    "radial_taylor_coefficients",
]


@dataclass(frozen=True)
class FlatPort:
    """A flat port (plane-parallel window) in front of a camera.

    Parameters
    ----------
    distance_m : float
        Distance d from the centre of projection (entrance pupil) to the inner glass surface,
        along the port normal, in metres (>= 0).
    thickness_m : float
        Glass thickness t in metres (>= 0).
    glass_index : float
        Refractive index n_g of the glass (1.52 glass, 1.49 acrylic, 1.77 sapphire).
    normal : tuple of float
        Port normal in the camera frame, pointing outwards (z > 0). ``(0, 0, 1)`` is an aligned
        port; a tilt alpha makes ``angle(normal, e_z) = alpha``. Normalised on construction.
    """

    distance_m: float
    thickness_m: float
    glass_index: float = 1.52
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    def __post_init__(self) -> None:
        if not np.isfinite(self.distance_m) or self.distance_m < 0:
            raise InputError(f"expected port distance >= 0 m, got {self.distance_m!r}")
        if not np.isfinite(self.thickness_m) or self.thickness_m < 0:
            raise InputError(f"expected glass thickness >= 0 m, got {self.thickness_m!r}")
        if not 1.0 <= self.glass_index <= 3.0:
            raise InputError(f"expected glass index in [1, 3], got {self.glass_index!r}")
        n = np.asarray(self.normal, dtype=np.float64)
        if n.shape != (3,) or not np.all(np.isfinite(n)) or n[2] <= 0:
            raise InputError(f"expected a port normal (nx, ny, nz) with nz > 0, got {self.normal!r}")
        object.__setattr__(self, "normal", tuple(float(v) for v in n / np.linalg.norm(n)))

    @property
    def normal_vec(self) -> np.ndarray:
        """Port normal as a unit vector, shape (3,)."""
        return np.asarray(self.normal, dtype=np.float64)

    @classmethod
    def tilted(cls, distance_m: float, thickness_m: float, glass_index: float = 1.52, *,
               tilt_x_rad: float = 0.0, tilt_y_rad: float = 0.0) -> "FlatPort":
        """Port whose normal is rotated by ``tilt_x_rad`` about x, then ``tilt_y_rad`` about y."""
        return cls(distance_m, thickness_m, glass_index,
                   tuple(port_normal_from_tilt(tilt_x_rad, tilt_y_rad)))


def refract(v: np.ndarray, normal: np.ndarray, n1: float, n2: float, *,
            strict: bool = True) -> np.ndarray:
    """Vector form of Snell's law for unit directions crossing a plane interface.

    Parameters
    ----------
    v : ndarray, shape (N, 3)
        Unit propagation directions in the first medium, with ``v . normal > 0``.
    normal : ndarray, shape (3,) or (N, 3)
        Unit interface normal oriented along the propagation (one per ray, or one for all).
    n1, n2 : float or ndarray (N,)
        Indices of the first and second medium.
    strict : bool, optional
        Total internal reflection is an error (True) or gives NaN directions (False).

    Returns
    -------
    ndarray, shape (N, 3)
        Unit directions in the second medium.

    Raises
    ------
    InputError
        ``strict`` and a ray is totally reflected.

    Notes
    -----
    ``w = eta v + (sqrt(1 - eta^2 (1 - c^2)) - eta c) n`` with ``eta = n1/n2`` and
    ``c = v . n``. Total internal reflection cannot occur for rays leaving air
    (docs/optics.md §1.2); it is reported as an error if it ever does.
    """
    eta = n1 / n2
    c = _dot(v, normal)
    k = 1.0 - eta * eta * (1.0 - c * c)
    if np.any(k < 0):
        if strict:
            raise InputError("total internal reflection: expected rays from the denser side to "
                             "stay inside the critical angle")
        k = np.where(k < 0, np.nan, k)
    scale = eta[:, None] if np.ndim(eta) else eta
    return scale * v + (np.sqrt(k) - eta * c)[:, None] * np.atleast_2d(normal)


def _dot(v: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Row-wise ``v . n`` for one normal (3,) or one per row (N, 3)."""
    return v @ normal if np.ndim(normal) == 1 else np.einsum("ij,ij->i", v, normal)


def trace_to_water(air_dirs: np.ndarray, port: FlatPort, outer_index: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Back-project pinhole rays through the port: air -> glass -> outer medium.

    Parameters
    ----------
    air_dirs : ndarray, shape (N, 3)
        Unit ray directions in the camera frame (after in-air undistortion), ``z > 0``.
    port : FlatPort
        The port geometry.
    outer_index : float
        Index n_w of the outer medium (water ~1.33-1.35; 1.0 for a housing in air).

    Returns
    -------
    origins : ndarray, shape (N, 3)
        Points where the rays leave the outer glass surface (m).
    dirs : ndarray, shape (N, 3)
        Unit directions in the outer medium.

    Raises
    ------
    InputError
        A ray does not point through the port, or is totally reflected.

    Notes
    -----
    ``P1 = d / (a.n) a``, ``g = refract(a, n, 1, n_g)``, ``P2 = P1 + t / (g.n) g``,
    ``w = refract(g, n, n_g, n_w)`` (docs/optics.md §1.2).
    """
    return _trace(np.asarray(air_dirs, dtype=np.float64), port.normal_vec, port.distance_m,
                  port.thickness_m, port.glass_index, outer_index, strict=True)


def trace_rows(air_dirs: np.ndarray, normal: np.ndarray, distance_m: np.ndarray,
               thickness_m: np.ndarray, glass_index: np.ndarray, outer_index: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`trace_to_water` with a port and an outer index of its own for every ray.

    Parameters
    ----------
    air_dirs, normal : ndarray, shape (N, 3)
        Unit air directions and each one's unit port normal.
    distance_m, thickness_m, glass_index, outer_index : ndarray, shape (N,)
        Each ray's port distance d, glass thickness t, glass index n_g and outer index n_w.

    Returns
    -------
    origins, dirs : ndarray, shape (N, 3)
        As :func:`trace_to_water`; NaN rows for rays with no way through their port (not
        pointing through it, or beyond its critical angle), where that function raises.
    """
    return _trace(np.asarray(air_dirs, dtype=np.float64), np.asarray(normal, np.float64),
                  np.asarray(distance_m, np.float64), np.asarray(thickness_m, np.float64),
                  np.asarray(glass_index, np.float64), np.asarray(outer_index, np.float64),
                  strict=False)


def _trace(a, n, d, t, n_g, n_w, *, strict: bool) -> tuple[np.ndarray, np.ndarray]:
    """The trace of :func:`trace_to_water` (its Notes), for scalars or one value per ray."""
    cos_a = _dot(a, n)
    if np.any(cos_a <= 0):
        if strict:
            raise InputError("expected rays pointing through the port (a . normal > 0)")
        cos_a = np.where(cos_a > 0, cos_a, np.nan)
    p1 = (d / cos_a)[:, None] * a
    g = refract(a, n, 1.0, n_g, strict=strict)
    p2 = p1 + (t / _dot(g, n))[:, None] * g
    w = refract(g, n, n_g, n_w, strict=strict)
    return p2, w


def _tan_from_sin(scale: float | np.ndarray, q: np.ndarray) -> np.ndarray:
    """T(a, q) = a q / sqrt(1 - a^2 q^2): tangent in a layer where sin = a q."""
    s = scale * q
    return s / np.sqrt(1.0 - s * s)


def _dtan_dq(scale: float | np.ndarray, q: np.ndarray) -> np.ndarray:
    s = scale * q
    return scale / (1.0 - s * s) ** 1.5


def project_to_air(points: np.ndarray, port: FlatPort, outer_index: float, *,
                   iterations: int = 50, tol: float = 1e-13) -> np.ndarray:
    """Forward projection: the in-air pinhole direction that images a 3D point through the port.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Points in the camera frame (m), in the outer medium beyond the port.
    port : FlatPort
        The port geometry.
    outer_index : float
        Index n_w of the outer medium.
    iterations : int, optional
        Maximum Newton iterations (converges in a few).
    tol : float, optional
        Convergence tolerance on ``q = sin(theta_w)``.

    Returns
    -------
    ndarray, shape (N, 3)
        Unit air directions ``a``; ``a[:, :2] / a[:, 2:]`` are normalised pinhole coordinates.

    Raises
    ------
    InputError
        If a point lies inside the housing (``n . X <= d + t``).

    Notes
    -----
    In the plane of the normal n and X, with ``z' = n.X``, ``rho = |X - z' n|`` and
    ``q = sin(theta_w)``, solve (docs/optics.md §1.3)

    ``F(q) = d T(n_w, q) + t T(n_w/n_g, q) + (z' - d - t) T(1, q) - rho = 0``,
    ``T(a, q) = a q / sqrt(1 - a^2 q^2)``.

    F is increasing and convex on ``[0, 1/n_w)``; Newton starts from the virtual-pinhole guess
    ``q0 = sin(atan(rho / (z' + Delta)))`` and is safeguarded by bisection brackets. Then
    ``a = sqrt(1 - n_w^2 q^2) n + n_w q e`` with ``e = (X - z' n) / rho``.
    """
    X = np.asarray(points, dtype=np.float64)
    if X.ndim != 2 or X.shape[1] != 3:
        raise InputError(f"expected points of shape (N, 3), got {X.shape}")
    if np.any(X @ port.normal_vec <= port.distance_m + port.thickness_m):
        raise InputError("expected points beyond the port's outer surface, got a point inside "
                         "the housing (too close to the camera)")
    return project_through_port(X, port.normal_vec, port.distance_m, port.thickness_m,
                                port.glass_index, outer_index, iterations=iterations, tol=tol)


def project_through_port(points: np.ndarray, normal: np.ndarray, distance_m: float,
                         thickness_m: float, glass_index: float, outer_index: float, *,
                         iterations: int = 50, tol: float = 1e-13) -> np.ndarray:
    """:func:`project_to_air` on raw port parameters, without :class:`FlatPort` validation.

    For optimisers (the refractive bundle adjustment, ``uwrange.calib.refractive``) that step
    through any parameter value, e.g. a port distance just below 0 or an unnormalised normal.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Points in the camera frame (m).
    normal : ndarray, shape (3,)
        Port normal (normalised here).
    distance_m, thickness_m, glass_index, outer_index : float
        d, t, n_g and n_w as in :class:`FlatPort` and :func:`project_to_air`.
    iterations, tol
        Newton settings, as in :func:`project_to_air`.

    Returns
    -------
    ndarray, shape (N, 3)
        Unit air directions; NaN rows for points inside the housing (``n . X <= d + t``).

    Notes
    -----
    Same equation and Newton iteration as :func:`project_to_air` (docs/optics.md §1.3).
    """
    X = np.asarray(points, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    d, t, ng, nw = float(distance_m), float(thickness_m), float(glass_index), float(outer_index)
    zp = X @ n
    water = zp - d - t
    inside = water <= 0
    lateral = X - zp[:, None] * n[None, :]
    rho = np.linalg.norm(lateral, axis=1)
    delta = (nw - 1.0) * d + (nw / ng - 1.0) * t
    q = np.sin(np.arctan2(rho, np.maximum(zp + delta, 1e-12)))
    q_hi = np.full_like(q, (1.0 - 1e-15) / max(nw, nw / ng, 1.0))
    q_lo = np.zeros_like(q)
    q = np.clip(q, q_lo, q_hi)
    water = np.where(inside, 1.0, water)
    for _ in range(iterations):
        f = d * _tan_from_sin(nw, q) + t * _tan_from_sin(nw / ng, q) + water * _tan_from_sin(1.0, q) - rho
        fp = d * _dtan_dq(nw, q) + t * _dtan_dq(nw / ng, q) + water * _dtan_dq(1.0, q)
        q_lo = np.where(f < 0, q, q_lo)
        q_hi = np.where(f > 0, q, q_hi)
        q_new = q - f / fp
        # Strict: a converged q equals its own bracket end (f rounds to +-0); bisecting then
        # would throw it away and fall back to slow bisection.
        outside = (q_new < q_lo) | (q_new > q_hi)
        q_new = np.where(outside, 0.5 * (q_lo + q_hi), q_new)
        step = np.max(np.abs(q_new - q)) if q.size else 0.0
        q = q_new
        if step < tol:
            break
    with np.errstate(invalid="ignore", divide="ignore"):
        e = np.where(rho[:, None] > 0, lateral / rho[:, None], 0.0)
    sin_a = nw * q
    a = np.sqrt(1.0 - sin_a * sin_a)[:, None] * n[None, :] + sin_a[:, None] * e
    a[inside] = np.nan
    return a


def port_normal_from_tilt(tilt_x_rad: float, tilt_y_rad: float) -> np.ndarray:
    """Unit port normal rotated by ``tilt_x_rad`` about x, then ``tilt_y_rad`` about y.

    ``n = (sin ty cos tx, -sin tx, cos ty cos tx)``, as :meth:`FlatPort.tilted`; the inverse is
    :func:`tilt_from_port_normal`.
    """
    cx, sx = np.cos(tilt_x_rad), np.sin(tilt_x_rad)
    cy, sy = np.cos(tilt_y_rad), np.sin(tilt_y_rad)
    return np.array([sy * cx, -sx, cy * cx])


def tilt_from_port_normal(normal: np.ndarray) -> tuple[float, float]:
    """``(tilt_x_rad, tilt_y_rad)`` of a port normal: ``tx = -asin(ny)``, ``ty = atan2(nx, nz)``."""
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    return float(-np.arcsin(np.clip(n[1], -1.0, 1.0))), float(np.arctan2(n[0], n[2]))


def air_from_water_dirs(water_dirs: np.ndarray, normal: np.ndarray,
                        outer_index: float) -> np.ndarray:
    """Inverse of the direction part of :func:`trace_to_water`: water direction -> air direction.

    Parameters
    ----------
    water_dirs : ndarray, shape (N, 3)
        Unit directions in the outer medium (camera frame), ``w . normal > 0``.
    normal : ndarray, shape (3,)
        Unit port normal.
    outer_index : float
        n_w.

    Returns
    -------
    ndarray, shape (N, 3)
        Unit air directions; NaN where no air ray leads there (beyond the critical angle
        ``sin theta_w >= 1/n_w`` about the normal, or pointing backwards).

    Notes
    -----
    Parallel layers: ``sin theta_a = n_w sin theta_w`` about the normal whatever the glass
    (docs/optics.md §1.2), so the air direction is ``refract(w, n, n_w, 1)``. For an aligned
    port this is the radial law of :func:`radial_air_from_virtual`; with a tilted normal it is
    the same law about the tilted axis.
    """
    w = np.asarray(water_dirs, dtype=np.float64)
    n = np.asarray(normal, dtype=np.float64)
    n = n / np.linalg.norm(n)
    eta = float(outer_index)
    c = w @ n
    k = 1.0 - eta * eta * (1.0 - c * c)
    bad = (k < 0) | (c <= 0) | ~np.isfinite(c)
    with np.errstate(invalid="ignore"):
        a = eta * w + (np.sqrt(np.where(bad, 0.0, k)) - eta * c)[:, None] * n[None, :]
    a[bad] = np.nan
    return a


def virtual_centre_shift_m(port: FlatPort, outer_index: float) -> float:
    """Paraxial offset Delta of the virtual centre behind the physical one (m).

    Notes
    -----
    ``Delta = (n_w - 1) d + (n_w / n_g - 1) t`` (docs/optics.md §1.4). Positive means behind the
    camera; depth from the physical centre is then ``Z = Z_virtual - Delta``.
    """
    nw = float(outer_index)
    return (nw - 1.0) * port.distance_m + (nw / port.glass_index - 1.0) * port.thickness_m


def _as_xy(xy: np.ndarray) -> np.ndarray:
    arr = np.asarray(xy, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise InputError(f"expected normalised coordinates of shape (N, 2), got {arr.shape}")
    return arr


def radial_virtual_from_air(xy_air: np.ndarray, water_index: float) -> np.ndarray:
    """Exact single-viewpoint law, air -> virtual normalised coordinates.

    Parameters
    ----------
    xy_air : ndarray, shape (N, 2)
        In-air normalised coordinates (``tan(theta_a)`` times the azimuth unit vector).
    water_index : float
        n_w.

    Returns
    -------
    ndarray, shape (N, 2)
        Normalised coordinates ``tan(theta_w)`` of the virtual pinhole camera whose focal is
        ``f_v = n_w f`` (pixel = ``K_v @ [x_v, 1]``, same principal point as in air).

    Notes
    -----
    From ``sin(theta_a) = n_w sin(theta_w)`` (docs/optics.md §1.2, §1.5):
    ``tan(theta_w) = tan(theta_a) / sqrt(n_w^2 + (n_w^2 - 1) tan^2(theta_a))``.
    Paraxially ``f_v tan(theta_w) = f tan(theta_a)``: the "x n_w" focal rule.
    """
    xa = _as_xy(xy_air)
    n2 = float(water_index) ** 2
    r2 = np.sum(xa * xa, axis=1, keepdims=True)
    return xa / np.sqrt(n2 + (n2 - 1.0) * r2)


def radial_air_from_virtual(xy_virtual: np.ndarray, water_index: float) -> np.ndarray:
    """Inverse of :func:`radial_virtual_from_air`: virtual -> in-air normalised coordinates.

    Parameters
    ----------
    xy_virtual : ndarray, shape (N, 2)
        Virtual normalised coordinates ``tan(theta_w)`` (``K_v^-1 p_v`` with ``f_v = n_w f``).
    water_index : float
        n_w.

    Returns
    -------
    ndarray, shape (N, 2)
        In-air normalised coordinates; NaN beyond the critical angle (no air ray maps there).

    Notes
    -----
    ``x_a = n_w x_v / sqrt(1 - (n_w^2 - 1) |x_v|^2)`` (docs/optics.md §1.5, remap table).
    """
    nw = float(water_index)
    u = _as_xy(xy_virtual)
    r2 = np.sum(u * u, axis=1, keepdims=True)
    with np.errstate(invalid="ignore"):
        denom = np.sqrt(1.0 - (nw * nw - 1.0) * r2)
    return np.where(denom > 0, nw * u / denom, np.nan)


def radial_taylor_coefficients(water_index: float) -> tuple[float, float, float]:
    """Taylor coefficients (k1, k2, k3) of the radial law in OpenCV's polynomial model.

    Notes
    -----
    In normalised coordinates of the virtual camera, ``x_d = x_u (1 - (n^2-1) r^2)^(-1/2)``, so
    ``k1 = (n^2-1)/2``, ``k2 = 3 (n^2-1)^2 / 8``, ``k3 = 5 (n^2-1)^3 / 16`` (docs/optics.md §1.5);
    0.3884, 0.2263, 0.1465 for n = 1.333.
    """
    m = float(water_index) ** 2 - 1.0
    return m / 2.0, 3.0 * m * m / 8.0, 5.0 * m**3 / 16.0
