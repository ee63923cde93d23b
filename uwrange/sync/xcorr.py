"""Time offset of two multichannel signals: normalised cross-correlation, sub-frame peak.

Convention (the one of :mod:`uwrange.sync`): sample ``i`` of the left signal matches sample
``i + lag`` of the right one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import minimize_scalar

__all__ = ["Correlation", "correlate", "MIN_OVERLAP"]

#: Fewest overlapping samples a lag is scored on.
MIN_OVERLAP = 16
#: Lags this close to the peak count as the peak when the runner-up is sought.
_PEAK_HALF_WIDTH = 2


@dataclass(frozen=True)
class Correlation:
    """The best lag of two signals.

    Attributes
    ----------
    lag : float
        Sub-sample lag (``left[i] ~ right[i + lag]``).
    lag_int : int
        Integer lag of the highest normalised correlation.
    peak : float
        The normalised correlation at ``lag`` (-1..1).
    runner_up : float
        Highest correlation at least ``_PEAK_HALF_WIDTH + 1`` samples from the peak.
    lags : ndarray
        Integer lags scored.
    scores : ndarray
        Their correlation (NaN where the overlap was too short).
    """

    lag: float
    lag_int: int
    peak: float
    runner_up: float
    lags: np.ndarray
    scores: np.ndarray

    @property
    def confidence(self) -> float:
        """``peak - max(runner_up, 0)`` clipped to [0, 1]: high and unique peaks only.

        A peak of 0.9 with a runner-up of 0.3 gives 0.6; a flat correlation (periodic or no
        common signal) gives about 0.
        """
        if not np.isfinite(self.peak) or self.peak <= 0:
            return 0.0
        runner = self.runner_up if np.isfinite(self.runner_up) else 0.0
        return float(np.clip(self.peak - max(runner, 0.0), 0.0, 1.0))


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    """Mean over channels of the Pearson correlation of ``a`` and ``b`` (T, C)."""
    a = a - a.mean(axis=0)
    b = b - b.mean(axis=0)
    den = np.sqrt((a * a).sum(axis=0) * (b * b).sum(axis=0))
    ok = den > 1e-12
    if not ok.any():
        return float("nan")
    return float(np.mean((a * b).sum(axis=0)[ok] / den[ok]))


def _pairs(n_left: int, n_right: int, lag: int) -> tuple[int, int]:
    """Left sample range ``[i0, i1)`` whose partner ``i + lag`` is inside the right signal."""
    return max(0, -lag), min(n_left, n_right - lag)


def correlate(left: np.ndarray, right: np.ndarray, max_lag: int, *,
              min_overlap: int = MIN_OVERLAP) -> Correlation:
    """Score every integer lag in ``[-max_lag, max_lag]`` and refine the best below a sample.

    Parameters
    ----------
    left, right : ndarray, shape (T, C) or (T,)
        Signals sampled at one rate.
    max_lag : int
        Largest ``|lag|`` tried.
    min_overlap : int, optional
        Lags with fewer overlapping samples are not scored.

    Returns
    -------
    Correlation

    Notes
    -----
    The score of a lag is the mean over channels of the normalised cross-correlation (Pearson
    r) on the overlap, so a stream that is brighter or of other contrast scores the same. The
    sub-sample lag maximises the same score with the right signal interpolated by a cubic
    spline at ``i + lag`` (``lag`` within one sample of the integer peak, on the samples valid
    for all of them); for band-limited signals this is unbiased, where a parabola through
    three scores is biased towards the integer lag.
    """
    L = np.asarray(left, np.float64).reshape(len(left), -1)
    R = np.asarray(right, np.float64).reshape(len(right), -1)
    lags = np.arange(-int(max_lag), int(max_lag) + 1)
    scores = np.full(lags.size, np.nan)
    for k, lag in enumerate(lags):
        i0, i1 = _pairs(len(L), len(R), int(lag))
        if i1 - i0 >= min_overlap:
            scores[k] = _ncc(L[i0:i1], R[i0 + lag:i1 + lag])
    if not np.isfinite(scores).any():
        return Correlation(float("nan"), 0, float("nan"), float("nan"), lags, scores)
    best = int(np.nanargmax(scores))
    lag_int = int(lags[best])
    far = np.abs(lags - lag_int) > _PEAK_HALF_WIDTH
    runner = float(np.nanmax(scores[far])) if np.isfinite(scores[far]).any() else float("nan")
    lag, peak = _refine(L, R, lag_int, min_overlap)
    if not np.isfinite(peak) or peak < scores[best]:
        lag, peak = float(lag_int), float(scores[best])
    return Correlation(lag, lag_int, peak, runner, lags, scores)


def _refine(L: np.ndarray, R: np.ndarray, lag_int: int, min_overlap: int) -> tuple[float, float]:
    i0, i1 = _pairs(len(L), len(R), lag_int)
    i0, i1 = max(i0, 1 - lag_int), min(i1, len(R) - 2 - lag_int)  # i + lag +- 1 inside R
    if i1 - i0 < min_overlap:
        return float("nan"), float("nan")
    spline = CubicSpline(np.arange(len(R)), R, axis=0)
    idx = np.arange(i0, i1)
    target = L[i0:i1]

    def cost(lag: float) -> float:
        score = _ncc(target, spline(idx + lag))
        return 1.0 - score if np.isfinite(score) else 2.0

    res = minimize_scalar(cost, bounds=(lag_int - 1.0, lag_int + 1.0), method="bounded",
                          options={"xatol": 1e-4})
    return float(res.x), 1.0 - float(res.fun)
