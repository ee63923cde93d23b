"""Exact medians and quantiles of large 1-D arrays by one selection each.

``np.median`` partitions an even-sized float array at two positions and ``np.quantile`` at
four (both ends, for its bounds and NaN check, and the two neighbours of the virtual
index), which on the 10^5-10^6 pixels of a near target is most of the call, and a pair
makes several (docs/benchmarks.md, "Repeated work taken out of the ranging"). Here one ``np.partition`` at the lower neighbour is followed by a reduction
(``min`` of the part above it, ``max`` for the NaN check), which gives the same order
statistics, and the interpolation is numpy's own formula in the array's dtype, so the
results equal numpy's to the bit (``tests/test_order_stats.py``).

References
----------
R. J. Hyndman and Y. Fan, "Sample quantiles in statistical packages", The American
Statistician 50(4), 1996 (definition 7, numpy's ``linear``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["integer_median", "median", "quantile", "sorted_median"]


def _neighbours(values: np.ndarray, k: int) -> tuple[np.generic, np.generic]:
    """The k-th and (k+1)-th smallest of ``values`` (the k-th twice at the end)."""
    part = np.partition(values, k)
    upper = part[k] if k + 1 >= part.size else np.min(part[k + 1:])
    return part[k], upper


def _checked(values: np.ndarray) -> np.ndarray:
    x = np.asarray(values)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"expected a non-empty 1-D array, got shape {x.shape}")
    return x


def median(values: np.ndarray) -> np.generic:
    """``np.median`` of a non-empty 1-D array, the same value to the bit.

    The mean of the two middle values for an even size, computed as ``np.mean`` does (sum,
    then divide by 2, in the array's floating dtype); NaN when any value is NaN.

    Raises
    ------
    ValueError
        The array is not 1-D or is empty.
    """
    x = _checked(values)
    if x.dtype.kind == "f" and np.isnan(np.max(x)):
        return x.dtype.type(np.nan)
    n = x.size
    out = x.dtype.type if x.dtype.kind == "f" else np.float64
    if n % 2:
        return out(np.partition(x, n // 2)[n // 2])
    low, high = _neighbours(x, n // 2 - 1)
    return out((out(low) + out(high)) / out(2))


def quantile(values: np.ndarray, level: float) -> np.generic:
    """``np.quantile(values, level)`` (method ``linear``) of a non-empty 1-D float array,
    the same value to the bit.

    With the virtual index :math:`i = (n - 1) q`, :math:`j = \\lfloor i \\rfloor` and
    :math:`g = i - j`, the result is :math:`x_{(j)} + g (x_{(j+1)} - x_{(j)})`, evaluated
    from the upper neighbour (:math:`x_{(j+1)} - (1 - g)(x_{(j+1)} - x_{(j)})`) when
    :math:`g \\ge 0.5`, as numpy's ``_lerp`` does; NaN when any value is NaN.

    Raises
    ------
    ValueError
        The array is not 1-D, is empty or is not of a floating dtype, or ``level`` is
        outside [0, 1].
    """
    x = _checked(values)
    if x.dtype.kind != "f":
        raise ValueError(f"expected a floating array, got dtype {x.dtype}")
    if not 0.0 <= level <= 1.0:
        raise ValueError(f"expected a quantile level in [0, 1], got {level}")
    if np.isnan(np.max(x)):
        return x.dtype.type(np.nan)
    n = x.size
    virtual = (n - 1) * float(level)
    if virtual >= n - 1:  # numpy takes the largest value there
        return np.max(x)
    j = int(np.floor(virtual))
    gamma = virtual - j
    low, high = _neighbours(x, j)
    diff = high - low
    if gamma >= 0.5:
        return high - diff * (1 - gamma)
    return low + diff * gamma


def sorted_median(values: np.ndarray) -> float:
    """``np.median`` of values already in ascending order (the rows of ``np.nonzero``)."""
    n = values.size
    return float(values[n // 2]) if n % 2 else 0.5 * (float(values[n // 2 - 1])
                                                       + float(values[n // 2]))


def integer_median(values: np.ndarray) -> float:
    """``np.median`` of non-negative integers (pixel columns) by counting, without a sort.

    The k-th smallest value is where the cumulative count first exceeds k: exact, and
    O(N + max) instead of a partition's O(N) with a larger constant.
    """
    n = values.size
    cum = np.cumsum(np.bincount(values))
    upper = int(np.searchsorted(cum, n // 2, side="right"))
    if n % 2:
        return float(upper)
    return 0.5 * (float(np.searchsorted(cum, n // 2 - 1, side="right")) + upper)
