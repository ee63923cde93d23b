"""Analytic scene objects for the ray tracer: plane / rectangle, finite cylinder, sphere, box.

Every object answers two questions for a batch of rays (origins ``o`` and unit directions
``w``, shape (N, 3), world frame, metres):

- ``intersect(o, w) -> t`` : distance to the nearest hit in front (``t > 0``), ``inf`` on a miss;
- ``surface(p) -> (normal, uv)`` : outward unit normal and texture coordinates in metres at
  hit points ``p``, so textures have a physical scale.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from uwrange.errors import InputError

__all__ = ["SceneObject", "Plane", "Cylinder", "Sphere", "Box", "orthonormal_basis"]

_EPS = 1e-9


def orthonormal_basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``axis`` (unit) to a right-handed orthonormal basis."""
    a = np.asarray(axis, dtype=np.float64)
    helper = np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(a, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(a, e1)


def _unit(v, what: str) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(v)
    if v.shape != (3,) or not np.isfinite(n) or n == 0:
        raise InputError(f"expected a non-zero 3-vector for {what}, got {v!r}")
    return v / n


def _positive(value: float, what: str) -> float:
    if not np.isfinite(value) or value <= 0:
        raise InputError(f"expected {what} > 0, got {value!r}")
    return float(value)


@dataclass
class SceneObject:
    """Base: an object with an id (> 0), a material name and a target flag."""

    object_id: int
    material: str
    is_target: bool = field(default=False, kw_only=True)
    name: str = field(default="", kw_only=True)

    def intersect(self, o: np.ndarray, w: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def surface(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover
        raise NotImplementedError

    def bounding_sphere(self) -> tuple[np.ndarray, float] | None:
        """(centre, radius) enclosing the object, or None when unbounded (infinite plane)."""
        return None

    def describe(self) -> dict:
        out = {"id": self.object_id, "type": type(self).__name__.lower(), "material": self.material,
               "is_target": self.is_target, "name": self.name}
        for key, value in vars(self).items():
            if isinstance(value, np.ndarray):
                out[key] = value.tolist()
            elif key not in out and key not in ("object_id",) and isinstance(value, (int, float)):
                out[key] = value
        return out


@dataclass
class Plane(SceneObject):
    """A plane through ``point`` with ``normal``; finite rectangle when ``half_size`` is given.

    ``u_axis`` fixes the in-plane texture axes (u along it, v along ``normal x u_axis``).
    """

    point: np.ndarray = field(default_factory=lambda: np.zeros(3))
    normal: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, -1.0]))
    u_axis: np.ndarray | None = None
    half_size: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        self.point = np.asarray(self.point, dtype=np.float64)
        self.normal = _unit(self.normal, "plane normal")
        if self.u_axis is None:
            self.u_axis, _ = orthonormal_basis(self.normal)
        u = np.asarray(self.u_axis, dtype=np.float64)
        u = u - (u @ self.normal) * self.normal
        self.u_axis = _unit(u, "plane u axis")
        self.v_axis = np.cross(self.normal, self.u_axis)
        if self.half_size is not None:
            self.half_size = (_positive(self.half_size[0], "rectangle half width"),
                              _positive(self.half_size[1], "rectangle half height"))

    def intersect(self, o, w):
        denom = w @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((self.point - o) @ self.normal) / denom
        t = np.where((np.abs(denom) > _EPS) & (t > _EPS), t, np.inf)
        if self.half_size is not None:
            p = o + np.where(np.isfinite(t), t, 0.0)[:, None] * w - self.point
            inside = (np.abs(p @ self.u_axis) <= self.half_size[0]) & (np.abs(p @ self.v_axis) <= self.half_size[1])
            t = np.where(inside, t, np.inf)
        return t

    def bounding_sphere(self):
        if self.half_size is None:
            return None
        return self.point, float(np.hypot(*self.half_size))

    def surface(self, p):
        q = p - self.point
        uv = np.stack([q @ self.u_axis, q @ self.v_axis], axis=1)
        return np.broadcast_to(self.normal, p.shape).copy(), uv


@dataclass
class Cylinder(SceneObject):
    """A finite solid cylinder (pipe, pile leg) with flat end caps.

    ``centre`` is the middle of the axis, ``axis`` its direction, ``radius`` and ``length`` in m.
    Texture u runs around the circumference (arc length), v along the axis.
    """

    centre: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    axis: np.ndarray = field(default_factory=lambda: np.array([0.0, 1.0, 0.0]))
    radius: float = 0.05
    length: float = 1.0

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64)
        self.axis = _unit(self.axis, "cylinder axis")
        self.radius = _positive(self.radius, "cylinder radius")
        self.length = _positive(self.length, "cylinder length")
        self._e1, self._e2 = orthonormal_basis(self.axis)

    def intersect(self, o, w):
        a, h = self.axis, 0.5 * self.length
        oc = o - self.centre
        wa, oa = w @ a, oc @ a
        wp = w - wa[:, None] * a
        op = oc - oa[:, None] * a
        A = np.sum(wp * wp, axis=1)
        B = 2.0 * np.sum(wp * op, axis=1)
        C = np.sum(op * op, axis=1) - self.radius**2
        disc = B * B - 4 * A * C
        sq = np.sqrt(np.maximum(disc, 0.0))
        best = np.full(o.shape[0], np.inf)
        with np.errstate(divide="ignore", invalid="ignore"):
            for t in ((-B - sq) / (2 * A), (-B + sq) / (2 * A)):
                ok = (disc >= 0) & (A > _EPS) & (t > _EPS) & (np.abs(oa + t * wa) <= h)
                best = np.where(ok & (t < best), t, best)
            for cap in (-h, h):
                t = (cap - oa) / wa
                p = op + t[:, None] * wp
                ok = (np.abs(wa) > _EPS) & (t > _EPS) & (np.sum(p * p, axis=1) <= self.radius**2)
                best = np.where(ok & (t < best), t, best)
        return best

    def bounding_sphere(self):
        return self.centre, float(np.hypot(self.radius, 0.5 * self.length))

    def surface(self, p):
        q = p - self.centre
        s = q @ self.axis
        radial = q - s[:, None] * self.axis
        r = np.linalg.norm(radial, axis=1)
        on_cap = np.abs(np.abs(s) - 0.5 * self.length) < 1e-7 * max(1.0, self.length)
        on_cap &= r < self.radius * (1 - 1e-7)
        with np.errstate(invalid="ignore", divide="ignore"):
            n_side = radial / r[:, None]
        n_cap = np.sign(s)[:, None] * self.axis
        normal = np.where(on_cap[:, None], n_cap, n_side)
        angle = np.arctan2(radial @ self._e2, radial @ self._e1)
        uv = np.stack([angle * self.radius, s], axis=1)
        uv = np.where(on_cap[:, None], np.stack([radial @ self._e1, radial @ self._e2], axis=1), uv)
        return normal, uv


@dataclass
class Sphere(SceneObject):
    """A sphere (a rock, a buoy, a fish stand-in); texture uv = (longitude, latitude) arc lengths."""

    centre: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    radius: float = 0.1

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64)
        self.radius = _positive(self.radius, "sphere radius")

    def intersect(self, o, w):
        oc = o - self.centre
        b = np.sum(oc * w, axis=1)
        c = np.sum(oc * oc, axis=1) - self.radius**2
        disc = b * b - c
        sq = np.sqrt(np.maximum(disc, 0.0))
        t1, t2 = -b - sq, -b + sq
        t = np.where(t1 > _EPS, t1, np.where(t2 > _EPS, t2, np.inf))
        return np.where(disc >= 0, t, np.inf)

    def bounding_sphere(self):
        return self.centre, self.radius

    def surface(self, p):
        q = p - self.centre
        n = q / self.radius
        # Oblique planar projection: no seam (a longitude wrap would show one), mild stretch.
        uv = np.stack([q[:, 0] + 0.45 * q[:, 2], q[:, 1] - 0.35 * q[:, 2]], axis=1)
        return n, uv


@dataclass
class Box(SceneObject):
    """An oriented box (a subsea module, a crate): centre, rotation (columns = box axes), half sizes."""

    centre: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    half_sizes: np.ndarray = field(default_factory=lambda: np.array([0.1, 0.1, 0.1]))

    def __post_init__(self) -> None:
        self.centre = np.asarray(self.centre, dtype=np.float64)
        self.rotation = np.asarray(self.rotation, dtype=np.float64)
        self.half_sizes = np.asarray(self.half_sizes, dtype=np.float64)
        if np.any(~np.isfinite(self.half_sizes)) or np.any(self.half_sizes <= 0):
            raise InputError(f"expected box half sizes > 0, got {self.half_sizes.tolist()}")

    def intersect(self, o, w):
        lo = (o - self.centre) @ self.rotation
        lw = w @ self.rotation
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-self.half_sizes - lo) / lw
            t2 = (self.half_sizes - lo) / lw
        tmin = np.nanmax(np.minimum(t1, t2), axis=1)
        tmax = np.nanmin(np.maximum(t1, t2), axis=1)
        t = np.where(tmin > _EPS, tmin, tmax)
        return np.where((tmax >= tmin) & (t > _EPS), t, np.inf)

    def bounding_sphere(self):
        return self.centre, float(np.linalg.norm(self.half_sizes))

    def surface(self, p):
        lp = (p - self.centre) @ self.rotation
        rel = np.abs(lp) / self.half_sizes
        face = np.argmax(rel, axis=1)
        n_local = np.zeros_like(lp)
        n_local[np.arange(lp.shape[0]), face] = np.sign(lp[np.arange(lp.shape[0]), face])
        normal = n_local @ self.rotation.T
        # texture: the two coordinates of the face plane
        idx = np.array([[1, 2], [0, 2], [0, 1]])[face]
        uv = np.take_along_axis(lp, idx, axis=1)
        return normal, uv
