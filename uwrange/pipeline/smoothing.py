"""Smoothing the depth of persistent targets over a sequence: a gated constant-velocity Kalman filter.

Each target that persists from frame to frame gets a *track*, a Kalman filter on its depth
``Z`` with state ``x = [Z, Zdot]`` (m, m/s) and the constant-velocity model (Bar-Shalom, Li &
Kirubarajan, *Estimation with Applications to Tracking and Navigation*, 2001, section 6.3.2,
"discrete white noise acceleration")::

    F = [[1, dt], [0, 1]]        G = [dt^2 / 2, dt]^T        Q = G G^T sigma_a^2
    H = [1, 0]                   R = sigma_z^2,  sigma_z = max(uncertainty_m, rel_floor Z)

A measurement joins a track only when its normalised innovation squared passes the gate,
``nu^2 / S <= chi2_1(p)`` with ``S = H P H^T + R`` (6.63 for p = 0.99): a wrong blob at
another depth starts its own track instead of dragging the real one; the real track coasts
on its prediction. A track that gets no measurement for ``max_misses`` frames in a row ends.
Association is by depth alone, greedy on the smallest gated distance.

The smoothed depth is reported *beside* the raw one (``depth_smoothed_m``), never instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from uwrange.errors import InputError

__all__ = ["CHI2_1DOF_99", "DepthTracker", "SmootherConfig", "TrackEstimate"]

#: The 99 % quantile of the chi-square distribution with one degree of freedom.
CHI2_1DOF_99 = 6.634896601021214


@dataclass(frozen=True)
class SmootherConfig:
    """Settings of :class:`DepthTracker`.

    Attributes
    ----------
    accel_sigma_mps2 : float
        Standard deviation of the unmodelled acceleration along the depth axis, m/s^2 (how
        fast the vehicle or target may change its approach speed).
    rel_floor : float
        Smallest measurement sigma as a fraction of depth: the per-frame uncertainty leaves
        out frame-to-frame effects (sensor noise moves the median disparity too); with a
        floor of 0.5 % a good track was split in 35-55 % of simulated approaches, with 1 %
        in none (``docs/sequences.md``).
    gate_chi2 : float
        Gate on ``nu^2 / S`` (chi-square, 1 degree of freedom; 6.63 = 99 %).
    max_misses : int
        Frames in a row without a measurement after which a track ends.
    frame_interval_s : float
        Time between frames when the source has no time stamps (images): 0.1 s (10 fps).
    initial_speed_sigma_mps : float
        Prior sigma of a new track's approach speed, m/s.
    """

    accel_sigma_mps2: float = 0.2
    rel_floor: float = 0.01
    gate_chi2: float = CHI2_1DOF_99
    max_misses: int = 3
    frame_interval_s: float = 0.1
    initial_speed_sigma_mps: float = 1.0

    def __post_init__(self) -> None:
        for name in ("accel_sigma_mps2", "rel_floor", "gate_chi2", "frame_interval_s",
                     "initial_speed_sigma_mps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise InputError(f"expected smoother {name} > 0, got {v!r}")
        if self.max_misses < 1:
            raise InputError(f"expected smoother max_misses >= 1, got {self.max_misses!r}")


@dataclass(frozen=True)
class TrackEstimate:
    """A track's estimate after a frame.

    Attributes
    ----------
    track : int
        Track id (from 1, in order of creation).
    depth_m, sigma_m : float
        Filtered depth and its one-sigma uncertainty (sqrt P[0, 0]).
    speed_mps : float
        Filtered depth rate (negative: approaching).
    updated : bool
        Whether a measurement joined the track in this frame (False: prediction only).
    target : int or None
        Index of the frame's target that joined it.
    """

    track: int
    depth_m: float
    sigma_m: float
    speed_mps: float
    updated: bool
    target: int | None


@dataclass
class _Track:
    id: int
    x: np.ndarray
    P: np.ndarray
    misses: int = 0


@dataclass
class DepthTracker:
    """Tracks of target depth over a sequence (module docstring); feed frames in time order."""

    config: SmootherConfig = field(default_factory=SmootherConfig)
    _tracks: list[_Track] = field(default_factory=list)
    _next_id: int = 1
    _last_time: float | None = None

    def _dt(self, time_s: float | None) -> float:
        if time_s is None or self._last_time is None:
            return self.config.frame_interval_s
        return max(time_s - self._last_time, 1e-6)

    def _predict(self, t: _Track, dt: float) -> None:
        F = np.array([[1.0, dt], [0.0, 1.0]])
        G = np.array([[dt * dt / 2.0], [dt]])
        t.x = F @ t.x
        t.P = F @ t.P @ F.T + (G @ G.T) * self.config.accel_sigma_mps2 ** 2

    def _sigma(self, depth_m: float, uncertainty_m: float) -> float:
        u = uncertainty_m if math.isfinite(uncertainty_m) else 0.0
        return max(u, self.config.rel_floor * abs(depth_m))

    def update(self, depths_m: list[float], uncertainties_m: list[float], *,
               time_s: float | None = None) -> tuple[list[TrackEstimate | None], list[TrackEstimate]]:
        """Add one frame's targets.

        Parameters
        ----------
        depths_m, uncertainties_m : list of float
            Raw depth and one-sigma uncertainty of each target of the frame; NaN depths
            (unreliable targets) join no track.
        time_s : float, optional
            Frame time (videos); without it frames are ``frame_interval_s`` apart.

        Returns
        -------
        per_target : list of TrackEstimate or None
            For each target, the estimate of the track it joined or started (None for NaN).
        tracks : list of TrackEstimate
            Every live track after this frame (coasting ones with ``updated=False``).
        """
        if len(depths_m) != len(uncertainties_m):
            raise InputError(f"expected one uncertainty per depth, got {len(depths_m)} depths "
                             f"and {len(uncertainties_m)} uncertainties")
        dt = self._dt(time_s)
        self._last_time = time_s
        for t in self._tracks:
            self._predict(t, dt)
        # Gated normalised innovations squared of every (track, target) pair.
        pairs = []
        for i, t in enumerate(self._tracks):
            for k, (z, u) in enumerate(zip(depths_m, uncertainties_m)):
                if not math.isfinite(z):
                    continue
                s = t.P[0, 0] + self._sigma(z, u) ** 2
                d2 = (z - t.x[0]) ** 2 / s
                if d2 <= self.config.gate_chi2:
                    pairs.append((d2, i, k))
        joined: dict[int, _Track] = {}  # target index -> the track it joins
        used: set[int] = set()
        for _, i, k in sorted(pairs):
            if i in used or k in joined:
                continue
            joined[k] = self._tracks[i]
            used.add(i)
        for k, t in joined.items():
            r = self._sigma(depths_m[k], uncertainties_m[k]) ** 2
            s = t.P[0, 0] + r
            gain = t.P[:, 0] / s
            t.x = t.x + gain * (depths_m[k] - t.x[0])
            # Joseph form: keeps P symmetric positive definite (Bar-Shalom 5.2.3-18).
            ikh = np.eye(2) - np.outer(gain, [1.0, 0.0])
            t.P = ikh @ t.P @ ikh.T + np.outer(gain, gain) * r
            t.misses = 0
        for i, t in enumerate(self._tracks):
            if i not in used:
                t.misses += 1
        self._tracks = [t for t in self._tracks if t.misses < self.config.max_misses]
        for k, (z, u) in enumerate(zip(depths_m, uncertainties_m)):
            if k in joined or not math.isfinite(z):
                continue
            sz = self._sigma(z, u)
            t = _Track(self._next_id, np.array([z, 0.0]),
                       np.diag([sz ** 2, self.config.initial_speed_sigma_mps ** 2]))
            self._next_id += 1
            self._tracks.append(t)
            joined[k] = t
        target_of = {t.id: k for k, t in joined.items()}
        per_target: list[TrackEstimate | None] = [None] * len(depths_m)
        estimates = []
        for t in self._tracks:
            k = target_of.get(t.id)
            est = TrackEstimate(t.id, float(t.x[0]), float(math.sqrt(t.P[0, 0])), float(t.x[1]),
                                k is not None, k)
            estimates.append(est)
            if k is not None:
                per_target[k] = est
        return per_target, estimates
