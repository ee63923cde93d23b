"""uwrange.order_stats: numpy's medians and quantiles, to the bit, with one selection each."""

import numpy as np
import pytest

from uwrange import order_stats


def _arrays(seed: int):
    """Float32 and float64 arrays of odd and even sizes, with ties, whole numbers and spans
    from 1e-3 to 300 (depths, disparities, pixel coordinates)."""
    rng = np.random.default_rng(seed)
    for trial in range(400):
        n = int(rng.integers(1, 3000))
        x = rng.random(n) * rng.choice([1e-3, 1.0, 300.0]) + rng.choice([0.0, 0.3, -5.0])
        if trial % 5 == 0:
            x = np.round(x * 16) / 16  # SGBM's 1/16 px steps: many ties
        if trial % 7 == 0:
            x = np.floor(x)
        yield x.astype(np.float32 if trial % 2 else np.float64)


@pytest.mark.parametrize("seed", [0, 1])
def test_median_and_quantile_equal_numpys_to_the_bit(seed):
    levels = [0.0, 0.02, 0.3, 0.4999, 0.5, 0.5001, 0.75, 0.98, 1.0]
    for x in _arrays(seed):
        got, want = order_stats.median(x), np.median(x)
        assert got == want and type(got) is type(want), (x.size, x.dtype)
        for q in levels:
            got, want = order_stats.quantile(x, q), np.quantile(x, q)
            assert got == want and type(got) is type(want), (x.size, x.dtype, q)


def test_median_of_integers_is_a_float_as_numpys():
    rng = np.random.default_rng(2)
    for n in (1, 2, 999, 1000):
        x = rng.integers(0, 1280, n)
        got, want = order_stats.median(x), np.median(x)
        assert got == want and type(got) is type(want)


def test_nan_anywhere_gives_nan_as_numpy():
    x = np.linspace(0.0, 1.0, 11)
    x[4] = np.nan
    assert np.isnan(order_stats.median(x)) and np.isnan(order_stats.quantile(x, 0.3))
    assert np.isnan(order_stats.median(x.astype(np.float32)))


def test_inputs_are_not_modified():
    x = np.array([3.0, 1.0, 2.0, 5.0])
    order_stats.median(x)
    order_stats.quantile(x, 0.4)
    assert x.tolist() == [3.0, 1.0, 2.0, 5.0]


@pytest.mark.parametrize("values", [np.zeros(0), np.zeros((2, 2))])
def test_empty_or_two_dimensional_arrays_are_refused(values):
    with pytest.raises(ValueError, match="non-empty 1-D"):
        order_stats.median(values)
    with pytest.raises(ValueError, match="non-empty 1-D"):
        order_stats.quantile(values, 0.5)


def test_quantile_refuses_integers_and_levels_outside_0_1():
    with pytest.raises(ValueError, match="floating"):
        order_stats.quantile(np.arange(5), 0.5)
    for level in (-0.1, 1.5):
        with pytest.raises(ValueError, match=r"in \[0, 1\]"):
            order_stats.quantile(np.arange(5.0), level)


def test_the_representative_pixels_medians_equal_numpys():
    """The traced branch's middle pixel: rows in np.nonzero order (ascending) and columns by
    counting give np.median's values exactly, for odd and even counts."""
    rng = np.random.default_rng(4)
    for n in (1, 2, 3, 10, 999, 40_000, 40_001):
        mask = np.zeros((960, 1280), bool)
        mask.ravel()[rng.choice(mask.size, n, replace=False)] = True
        rows, cols = np.nonzero(mask)
        assert order_stats.sorted_median(rows) == np.median(rows)
        assert order_stats.integer_median(cols) == np.median(cols)
