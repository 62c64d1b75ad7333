"""Checks of :mod:`twolink_gym.sensing` against analytic responses (paper section 5.2).

The continuous prototype is H(s) = w0^2 / (s^2 + 2 zeta w0 s + w0^2). Its step response, poles
and frequency response are written here in closed form and compared with the discrete filter
that ``design_lowpass`` produces and ``biquad_step`` runs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from scipy import signal

from twolink_gym.sensing import (
    biquad_steady_state,
    biquad_step,
    design_lowpass,
    hall_resolution,
    quantize,
)

ZETA, OMEGA0, DT = 0.9, 30.0, 1e-3  # the paper's filter at the 1 kHz sensor rate

# (zeta, omega0, dt): the paper's filter, the current-loop filter of docs/design.md §2 at
# 20 kHz, light damping, critical and over-damping, a slow filter, a long period.
COMBOS = [
    (0.9, 30.0, 1e-3),
    (0.9, 3000.0, 5e-5),
    (0.3, 100.0, 1e-3),
    (1.0, 30.0, 1e-3),
    (2.0, 10.0, 1e-3),
    (0.05, 5.0, 1e-2),
    (0.7, 500.0, 1.25e-3),
    (0.9, 5000.0, 1e-2),
]


def run_biquad(coeffs, x, z=(0.0, 0.0)):
    """Run ``biquad_step`` over the sequence ``x``; return the outputs."""
    b0, b1, b2, a1, a2 = (float(c) for c in coeffs)
    z1, z2 = float(z[0]), float(z[1])
    y = np.empty(len(x))
    for k, xk in enumerate(x):
        y[k], z1, z2 = biquad_step(float(xk), z1, z2, b0, b1, b2, a1, a2)
    return y


def analytic_step(t, zeta, omega0):
    """Unit-step response of H(s) for any zeta > 0 (under-, critically or over-damped)."""
    t = np.asarray(t, dtype=float)
    if zeta < 1.0:
        wd = omega0 * math.sqrt(1.0 - zeta**2)
        return 1.0 - np.exp(-zeta * omega0 * t) * (
            np.cos(wd * t) + zeta / math.sqrt(1.0 - zeta**2) * np.sin(wd * t))
    if zeta == 1.0:
        return 1.0 - np.exp(-omega0 * t) * (1.0 + omega0 * t)
    r = omega0 * math.sqrt(zeta**2 - 1.0)
    s1, s2 = -zeta * omega0 + r, -zeta * omega0 - r  # both real, negative
    return 1.0 + (s2 * np.exp(s1 * t) - s1 * np.exp(s2 * t)) / (s1 - s2)


def continuous_H(w, zeta, omega0):
    s = 1j * np.asarray(w, dtype=float)
    return omega0**2 / (s**2 + 2.0 * zeta * omega0 * s + omega0**2)


def continuous_poles(zeta, omega0):
    return np.roots([1.0, 2.0 * zeta * omega0, omega0**2]).astype(complex)


def discrete_H(coeffs, w, dt):
    b0, b1, b2, a1, a2 = coeffs
    _, h = signal.freqz([b0, b1, b2], [1.0, a1, a2], worN=np.asarray(w, float) * dt)
    return h


def dc_gain(coeffs):
    b0, b1, b2, a1, a2 = coeffs
    return (b0 + b1 + b2) / (1.0 + a1 + a2)


def dc_tol(omega0, dt):
    """Round-off bound of the DC gain: 1 + a1 + a2 ~ (w0 dt)^2 is a cancellation of O(1) terms."""
    return 1e-13 + 1e-14 / (omega0 * dt) ** 2


# --- 1. ZOH: exact at the samples ---------------------------------------------------------------


def test_zoh_step_response_is_exact_at_the_samples():
    coeffs = design_lowpass(ZETA, OMEGA0, DT, "zoh")
    # Index convention. ZOH discretisation treats x[k] as the input held on [k dt, (k+1) dt)
    # and y[k] as the continuous output at the instant k dt. That output depends only on inputs
    # before k dt, i.e. on x[0..k-1]: the filter is strictly proper, b0 = 0. With the unit step
    # applied from t = 0 (x[k] = 1 for all k >= 0), y[k] must equal the continuous step response
    # at t = k dt -- y[0] = 0 (nothing has acted yet), y[1] = y(dt) = b1, ... -- with no shift.
    assert coeffs[0] == 0.0
    n = 1000  # 1 s: the whole transient (settling time ~ 4 / (zeta w0) = 0.15 s) and beyond
    y = run_biquad(coeffs, np.ones(n))
    t = np.arange(n) * DT
    np.testing.assert_allclose(y, analytic_step(t, ZETA, OMEGA0), rtol=0, atol=1e-12)
    assert y[0] == 0.0 and y[1] == pytest.approx(coeffs[1], rel=1e-15)
    # The step response overshoots (zeta < 1): the analytic peak is 1 + exp(-pi zeta/sqrt(1-z^2)).
    peak = 1.0 + math.exp(-math.pi * ZETA / math.sqrt(1.0 - ZETA**2))
    assert y.max() == pytest.approx(peak, abs=1e-5)


@pytest.mark.parametrize(("zeta", "omega0", "dt"), COMBOS)
def test_zoh_step_exact_for_other_filters(zeta, omega0, dt):
    coeffs = design_lowpass(zeta, omega0, dt, "zoh")
    assert abs(coeffs[0]) <= 1e-15
    n = min(3000, int(10.0 / (zeta * omega0 * dt)) + 10)  # about 10 time constants
    y = run_biquad(coeffs, np.ones(n))
    atol = 1e-12 + 1e-14 / (omega0 * dt) ** 2
    np.testing.assert_allclose(y, analytic_step(np.arange(n) * dt, zeta, omega0), rtol=0,
                               atol=atol)


def test_zoh_response_to_held_piecewise_constant_input_is_exact():
    """Exactness holds for any held input, not just a step: superpose shifted steps."""
    coeffs = design_lowpass(ZETA, OMEGA0, DT, "zoh")
    rng = np.random.default_rng(0)
    levels = rng.uniform(-2.0, 2.0, 6)
    switch = np.array([0, 40, 90, 200, 260, 400])  # sample indices where the input changes
    n = 600
    x = np.zeros(n)
    for lvl, k0 in zip(levels, switch, strict=True):
        x[k0:] = lvl
    y = run_biquad(coeffs, x)
    t = np.arange(n) * DT
    expect = np.zeros(n)
    prev = 0.0
    for lvl, k0 in zip(levels, switch, strict=True):
        expect += (lvl - prev) * np.where(t >= k0 * DT, analytic_step(t - k0 * DT, ZETA, OMEGA0),
                                          0.0)
        prev = lvl
    np.testing.assert_allclose(y, expect, rtol=0, atol=1e-11)


def test_zoh_poles_are_exp_of_continuous_poles():
    for zeta, omega0, dt in COMBOS:
        c = design_lowpass(zeta, omega0, dt, "zoh")
        got = np.sort_complex(np.roots([1.0, c[3], c[4]]).astype(complex))
        expect = np.sort_complex(np.exp(continuous_poles(zeta, omega0) * dt))
        np.testing.assert_allclose(got, expect, rtol=1e-7, atol=1e-12)


def test_zoh_magnitude_matches_continuous_at_low_frequency():
    coeffs = design_lowpass(ZETA, OMEGA0, DT, "zoh")
    for w, tol in ((0.1, 1e-6), (1.0, 1e-5), (5.0, 1e-4), (30.0, 1e-3)):
        hd = abs(discrete_H(coeffs, [w], DT)[0])
        hc = abs(continuous_H(w, ZETA, OMEGA0))
        assert hd == pytest.approx(hc, rel=tol), (w, hd, hc)
    # The hold adds about half a sample of delay: phase(Hd) ~ phase(Hc) - w dt / 2.
    w = 5.0
    dphi = np.angle(discrete_H(coeffs, [w], DT)[0]) - np.angle(continuous_H(w, ZETA, OMEGA0))
    assert dphi == pytest.approx(-w * DT / 2.0, rel=1e-2)


# --- 2. Tustin ----------------------------------------------------------------------------------


def test_tustin_dc_gain_and_step_response():
    coeffs = design_lowpass(ZETA, OMEGA0, DT, "tustin")
    assert dc_gain(coeffs) == pytest.approx(1.0, abs=dc_tol(OMEGA0, DT))
    n = 1000
    y = run_biquad(coeffs, np.ones(n))
    t = np.arange(n) * DT
    err = np.max(np.abs(y - analytic_step(t, ZETA, OMEGA0)))
    # The trapezoidal rule sees the step as a ramp over the first sample, i.e. roughly as a step
    # at -dt/2: the error is about max|y'| dt / 2, with max|y'| ~ 0.4 w0 = 12 /s here: ~6e-3.
    tf = np.linspace(0.0, 0.5, 50001)
    max_slope = np.max(np.gradient(analytic_step(tf, ZETA, OMEGA0), tf))
    assert err < 1.1 * max_slope * DT / 2.0 < 7e-3, (err, max_slope)
    # ... and it is mostly that half-sample shift: against y(t + dt/2) it is much smaller.
    err_shift = np.max(np.abs(y - analytic_step(t + DT / 2, ZETA, OMEGA0)))
    assert err_shift < 1e-3 and err_shift < err / 5, (err, err_shift)
    assert y[-1] == pytest.approx(1.0, abs=1e-10)


@pytest.mark.parametrize(("zeta", "omega0", "dt"), COMBOS[:3] + [(ZETA, OMEGA0, 1.25e-3)])
def test_tustin_frequency_response_is_the_warped_continuous_one(zeta, omega0, dt):
    coeffs = design_lowpass(zeta, omega0, dt, "tustin")
    w = np.array([5.0, 30.0, 0.5 * omega0, omega0, 3.0 * omega0])
    w = w[w < 0.9 * np.pi / dt]
    hd = discrete_H(coeffs, w, dt)
    w_warp = (2.0 / dt) * np.tan(w * dt / 2.0)  # the bilinear map of frequencies, exactly
    np.testing.assert_allclose(hd, continuous_H(w_warp, zeta, omega0), rtol=1e-9, atol=1e-12)
    # Against the unwarped continuous magnitude the error is the warping error, no more.
    hc = np.abs(continuous_H(w, zeta, omega0))
    warp_err = np.abs(np.abs(continuous_H(w_warp, zeta, omega0)) - hc)
    assert np.all(np.abs(np.abs(hd) - hc) <= warp_err + 1e-9)


def test_tustin_magnitude_at_5_and_30_rad_s():
    coeffs = design_lowpass(ZETA, OMEGA0, DT, "tustin")
    for w in (5.0, 30.0):
        hd = abs(discrete_H(coeffs, [w], DT)[0])
        hc = abs(continuous_H(w, ZETA, OMEGA0))
        # Warping w -> (2/dt) tan(w dt/2) shifts w by a relative (w dt)^2 / 12 (7.5e-5 at
        # 30 rad/s); |H| moves by at most about that much times d ln|H| / d ln w (< 2 here).
        assert hd == pytest.approx(hc, rel=2.0 * (w * DT) ** 2 / 12.0), (w, hd, hc)
    # At w0 the continuous magnitude is 1 / (2 zeta).
    assert abs(continuous_H(OMEGA0, ZETA, OMEGA0)) == pytest.approx(1.0 / (2.0 * ZETA))


def test_tustin_poles_are_bilinear_images():
    for zeta, omega0, dt in COMBOS:
        c = design_lowpass(zeta, omega0, dt, "tustin")
        got = np.sort_complex(np.roots([1.0, c[3], c[4]]).astype(complex))
        s = continuous_poles(zeta, omega0)
        expect = np.sort_complex((1.0 + s * dt / 2.0) / (1.0 - s * dt / 2.0))
        np.testing.assert_allclose(got, expect, rtol=1e-7, atol=1e-12)
        # Both zeros at z = -1 (the image of s = infinity).
        np.testing.assert_allclose(np.array(c[:3]) / c[0], [1.0, 2.0, 1.0], rtol=1e-9)


# --- 3. DC gain and stability over many designs -------------------------------------------------


@pytest.mark.parametrize("method", ["zoh", "tustin"])
@pytest.mark.parametrize(("zeta", "omega0", "dt"), COMBOS)
def test_unit_dc_gain_and_stable_poles(zeta, omega0, dt, method):
    c = design_lowpass(zeta, omega0, dt, method)
    assert c.shape == (5,) and c.dtype == np.float64
    assert dc_gain(c) == pytest.approx(1.0, abs=dc_tol(omega0, dt))
    assert np.all(np.abs(np.roots([1.0, c[3], c[4]])) < 1.0)


@settings(max_examples=150, deadline=None)
@given(
    zeta=st.floats(0.02, 5.0),
    log_w0=st.floats(0.0, math.log10(2e4)),
    log_dt=st.floats(-5.0, -1.5),
    method=st.sampled_from(["zoh", "tustin"]),
)
def test_dc_gain_and_stability_property(zeta, log_w0, log_dt, method):
    omega0, dt = 10.0**log_w0, 10.0**log_dt
    assume(omega0 * dt >= 1e-3)  # below this the coefficients cannot represent the DC gain
    c = design_lowpass(zeta, omega0, dt, method)
    assert np.all(np.isfinite(c))
    assert dc_gain(c) == pytest.approx(1.0, abs=dc_tol(omega0, dt))
    assert np.all(np.abs(np.roots([1.0, c[3], c[4]])) < 1.0)
    if method == "zoh":
        assert abs(c[0]) <= 1e-15


# --- 4. steady state ----------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["zoh", "tustin"])
@pytest.mark.parametrize(("zeta", "omega0", "dt"), COMBOS[:5])
@pytest.mark.parametrize("x", [1.0, -2.5, 0.0, 123.4])
def test_steady_state_start_stays_put(zeta, omega0, dt, method, x):
    c = design_lowpass(zeta, omega0, dt, method)
    z1, z2 = biquad_steady_state(c)
    y = run_biquad(c, np.full(5000, x), (x * z1, x * z2))
    # 1e-12 for the filters the simulator uses (w0 dt = 0.03 and 0.15). For slower designs the
    # coefficients' own DC-gain round-off (see dc_tol) sets the floor: the output settles at
    # dc_gain * x, e.g. 1 - 4.5e-12 for (zeta, w0, dt) = (2, 10, 1e-3).
    tol = 1e-12 if omega0 * dt >= 0.025 else 1e-12 + dc_tol(omega0, dt)
    np.testing.assert_allclose(y, x, rtol=0, atol=tol * max(1.0, abs(x)))
    # The state is a fixed point of one step.
    b0, b1, b2, a1, a2 = c
    y0, n1, n2 = biquad_step(x, x * z1, x * z2, b0, b1, b2, a1, a2)
    assert y0 == pytest.approx(x, abs=1e-14 * max(1.0, abs(x)))
    assert n1 == pytest.approx(x * z1, abs=1e-13 * max(1.0, abs(x)))
    assert n2 == pytest.approx(x * z2, abs=1e-13 * max(1.0, abs(x)))


def test_biquad_step_is_transposed_direct_form_ii():
    """Same output as scipy.signal.lfilter on a random input (an independent implementation)."""
    rng = np.random.default_rng(1)
    x = rng.normal(size=400)
    for method in ("zoh", "tustin"):
        c = design_lowpass(ZETA, OMEGA0, DT, method)
        expect = signal.lfilter(c[:3], [1.0, c[3], c[4]], x)
        np.testing.assert_allclose(run_biquad(c, x), expect, rtol=1e-12, atol=1e-13)


def test_biquad_step_is_elementwise():
    c = design_lowpass(ZETA, OMEGA0, DT)
    x = np.array([0.5, -1.0, 2.0])
    z1, z2 = np.array([0.1, 0.0, -0.3]), np.array([0.0, 0.2, 0.4])
    y, n1, n2 = biquad_step(x, z1, z2, *c)
    for i in range(3):
        yi, n1i, n2i = biquad_step(x[i], z1[i], z2[i], *c)
        assert (y[i], n1[i], n2[i]) == (yi, n1i, n2i)


# --- 5. quantisation ----------------------------------------------------------------------------


RES = hall_resolution(8, 100)


def test_hall_resolution_of_the_paper_actuator():
    assert RES == pytest.approx(2.0 * np.pi / 4800.0, rel=1e-15)
    assert RES == pytest.approx(1.309e-3, abs=1e-6)
    assert hall_resolution(1, 1) == pytest.approx(2.0 * np.pi / 6.0)


def test_quantize_on_grid_values_unchanged():
    k = np.arange(-5000, 5001)
    for res in (RES, 0.1, 1e-3, 0.25):
        grid = k * res
        np.testing.assert_array_equal(quantize(grid, res), grid)


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-1e3, 1e3, allow_nan=False), res=st.floats(1e-6, 1.0))
def test_quantize_error_within_half_step(x, res):
    qx = quantize(x, res)
    slack = 4.0 * np.spacing(max(abs(x), res))  # round-off of x / res and of res * k
    assert abs(qx - x) <= res / 2.0 + slack
    # The result is a grid point.
    k = qx / res
    assert abs(k - round(k)) <= 1e-9 * max(1.0, abs(k))


@settings(max_examples=300, deadline=None)
@given(x=st.floats(-1e3, 1e3), y=st.floats(-1e3, 1e3), res=st.floats(1e-6, 1.0))
def test_quantize_monotone(x, y, res):
    lo, hi = min(x, y), max(x, y)
    assert quantize(lo, res) <= quantize(hi, res)


def test_quantize_monotone_dense_sweep():
    x = np.linspace(-0.1, 0.1, 200001)
    assert np.all(np.diff(quantize(x, RES)) >= 0.0)


@pytest.mark.parametrize("res", [RES, 0.1, 0.5])
def test_quantize_steps_by_exactly_res_at_midpoints(res):
    k = np.arange(-50, 50)
    mid = (k + 0.5) * res
    eps = 1e-9 * res
    below, above = quantize(mid - eps, res), quantize(mid + eps, res)
    np.testing.assert_allclose(below, k * res, rtol=0, atol=1e-12 * res)
    np.testing.assert_allclose(above - below, res, rtol=1e-12)
    # Between midpoints nothing moves.
    np.testing.assert_array_equal(quantize(k * res + 0.3 * res, res),
                                  quantize(k * res - 0.3 * res, res))


@pytest.mark.parametrize("res", [0.0, -1.0])
def test_quantize_nonpositive_resolution_passes_through(res):
    x = np.array([-1.2345678, 0.0, 3.14159, 1e-9])
    np.testing.assert_array_equal(quantize(x, res), x)
    assert quantize(0.123, res) == 0.123


# --- 6. velocity quantum ------------------------------------------------------------------------


@pytest.mark.parametrize("v", [0.7, -2.3, 5.0, 1e-3])
def test_backward_difference_velocity_is_quantised(v):
    dt = 1e-3
    n = 20001  # T = 20 s
    t = np.arange(n) * dt
    qs = quantize(v * t, RES)
    vel = np.diff(qs) / dt
    quantum = RES / dt  # ~1.31 rad/s
    m = vel / quantum
    np.testing.assert_allclose(m, np.round(m), rtol=0, atol=1e-6)
    # Only the two neighbouring multiples of the quantum around v occur.
    assert set(np.unique(np.round(m)).astype(int)) <= {math.floor(v / quantum),
                                                       math.ceil(v / quantum)}
    # The mean over the window telescopes: |mean - v| <= res / T (the two end errors).
    T = (n - 1) * dt
    assert abs(vel.mean() - v) <= RES / T + 1e-12


# --- 7. bad input -------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"zeta": 0.0}, "zeta"),
        ({"zeta": -0.5}, "zeta"),
        ({"zeta": math.nan}, "zeta"),
        ({"omega0": math.nan}, "omega0"),
        ({"omega0": 0.0}, "omega0"),
        ({"omega0": math.inf}, "omega0"),
        ({"dt": 0.0}, "dt"),
        ({"dt": -1e-3}, "dt"),
        ({"dt": "fast"}, "dt"),
        ({"method": "euler"}, "method"),
        ({"method": None}, "method"),
    ],
)
def test_design_lowpass_bad_input(kwargs, name):
    args = {"zeta": ZETA, "omega0": OMEGA0, "dt": DT, "method": "zoh"} | kwargs
    with pytest.raises(ValueError, match=name):
        design_lowpass(**args)


@pytest.mark.parametrize(
    ("args", "name"),
    [((0, 100), "pole_pairs"), ((8, 0), "gear_ratio"), ((8, -1), "gear_ratio"),
     ((math.nan, 100), "pole_pairs"), ((8, math.inf), "gear_ratio")],
)
def test_hall_resolution_bad_input(args, name):
    with pytest.raises(ValueError, match=name):
        hall_resolution(*args)
