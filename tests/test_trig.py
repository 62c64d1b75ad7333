"""The kernel's sine and cosine (twolink_gym.trig) against the C library's, through numpy."""

from __future__ import annotations

import numba
import numpy as np
import pytest

from twolink_gym import trig


@numba.njit(cache=True)
def _sincos_many(x):
    s = np.empty_like(x)
    c = np.empty_like(x)
    for i in range(x.size):
        s[i], c[i] = trig.sincos(x[i])
    return s, c


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.maximum(np.abs(want), np.finfo(float).tiny))


@pytest.mark.parametrize("limit", [np.pi / 4, 4.0, 100.0, 1e4])
def test_within_two_ulp_of_libm(limit):
    x = np.random.default_rng(0).uniform(-limit, limit, 400_000)
    s, c = _sincos_many(x)
    assert _ulps(s, np.sin(x)).max() <= 2.0
    assert _ulps(c, np.cos(x)).max() <= 2.0


def test_octant_edges_symmetry_and_specials():
    k = np.arange(-64, 65)
    x = np.concatenate([k * np.pi / 4, np.nextafter(k * np.pi / 4, np.inf),
                        np.nextafter(k * np.pi / 4, -np.inf), [0.0, -0.0, 1e-300, 5e-324]])
    s, c = _sincos_many(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=4.5e-16)
    np.testing.assert_allclose(c, np.cos(x), rtol=0, atol=4.5e-16)
    s_neg, c_neg = _sincos_many(-x)
    np.testing.assert_array_equal(s_neg, -s)  # odd
    np.testing.assert_array_equal(c_neg, c)  # even
    assert s[-1] == 5e-324 and s[-2] == 1e-300  # sin x = x for tiny x, to the last bit
    bad = np.array([np.nan, np.inf, -np.inf])
    s, c = _sincos_many(bad)
    assert np.isnan(s).all() and np.isnan(c).all()


def test_scalar_python_path_is_the_same_arithmetic():
    """Without numba (plain Python floats) the functions give the compiled results exactly."""
    x = np.random.default_rng(1).uniform(-20, 20, 200)
    s, c = _sincos_many(x)
    for xi, si, ci in zip(x, s, c, strict=True):
        assert trig.sin(float(xi)) == si and trig.cos(float(xi)) == ci


@numba.njit(cache=True)
def _sin_odd_many(x):
    s = np.empty_like(x)
    for i in range(x.size):
        s[i] = trig.sin_odd(x[i])
    return s


@pytest.mark.parametrize("limit", [np.pi / 2, 4.0, 100.0, 1e4])
def test_sin_odd_within_two_ulp_of_libm(limit):
    x = np.random.default_rng(2).uniform(-limit, limit, 400_000)
    assert _ulps(_sin_odd_many(x), np.sin(x)).max() <= 2.0


def test_sin_odd_at_the_reductions_edges_and_specials():
    """At and beside multiples of pi/2 (where k of the reduction steps at the odd ones), the
    tiny exact, NaN for NaN and inf."""
    k = np.arange(-64, 65)
    x = np.concatenate([k * np.pi / 2, np.nextafter(k * np.pi / 2, np.inf),
                        np.nextafter(k * np.pi / 2, -np.inf), [0.0, 1e-300, 5e-324]])
    s = _sin_odd_many(x)
    np.testing.assert_allclose(s, np.sin(x), rtol=0, atol=4.5e-16)
    assert s[-1] == 5e-324 and s[-2] == 1e-300
    assert np.isnan(_sin_odd_many(np.array([np.nan, np.inf, -np.inf]))).all()
    for xi, si in zip(x[:40], s[:40], strict=True):  # plain Python: the same arithmetic
        assert trig.sin_odd(float(xi)) == si
