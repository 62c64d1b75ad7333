"""Tests of twolink_gym.metrics on signals whose metrics are known in closed form."""

from __future__ import annotations

import csv
import io
import json
import math

import numpy as np
import pytest
from scipy import signal

from twolink_gym.metrics import (
    METRIC_KEYS,
    METRIC_UNITS,
    compute_metrics,
    metrics_table,
    metrics_to_jsonable,
)

FS = 800.0  # controller rate [Hz]
DT = 1.0 / FS


def times(duration: float, dt: float = DT) -> np.ndarray:
    return np.arange(round(duration / dt)) * dt


def joints(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Stack two per-joint signals of shape (..., n) into (..., n, 2)."""
    return np.stack([a, b], axis=-1)


def zeros_like_t(t: np.ndarray) -> np.ndarray:
    return np.zeros((t.size, 2))


# ----------------------------------------------------------------------------- output contract


def test_output_keys_shapes_and_dtype():
    t = times(1.0)
    rng = np.random.default_rng(1)
    q, qd, tau = (rng.standard_normal((4, t.size, 2)) for _ in range(3))
    m = compute_metrics(t, q, qd, tau, tau_limit=1.0)
    assert list(m) == [*METRIC_KEYS, "t_start", "duration"]
    assert set(METRIC_UNITS) == set(METRIC_KEYS)
    for key in METRIC_KEYS:
        assert isinstance(m[key], np.ndarray)
        assert m[key].shape == (4, 2)
        assert m[key].dtype == np.float64
        assert np.all(np.isfinite(m[key]))
    assert isinstance(m["t_start"], float) and isinstance(m["duration"], float)
    assert m["t_start"] == 0.0
    assert m["duration"] == pytest.approx(1.0, rel=1e-12)


def test_single_arm_gives_shape_2():
    t = times(0.5)
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), zeros_like_t(t))
    for key in METRIC_KEYS:
        assert m[key].shape == (2,)
        np.testing.assert_array_equal(m[key], 0.0)


# ----------------------------------------------------------------------------- tracking error


def test_rms_and_max_error_of_sines_over_whole_periods():
    t = times(2.0)  # 5 Hz and 10 Hz: whole periods, peaks on samples (40 and 20 per quarter)
    a1, a2 = 0.3, 0.02
    e = joints(a1 * np.sin(2 * np.pi * 5 * t), a2 * np.cos(2 * np.pi * 10 * t))
    q = joints(0.1 * t, -0.5 + 0 * t)  # arbitrary true trajectory; q_des = q + e
    m = compute_metrics(t, q, q + e, zeros_like_t(t))
    np.testing.assert_allclose(m["rms_error"], [a1 / math.sqrt(2), a2 / math.sqrt(2)], rtol=1e-12)
    np.testing.assert_allclose(m["max_error"], [a1, a2], rtol=1e-12)


def test_error_is_sign_independent_and_uses_difference():
    t = times(1.0)
    q = joints(np.full(t.size, 2.0), np.full(t.size, -1.0))
    qd = joints(np.full(t.size, 2.5), np.full(t.size, -3.0))
    m = compute_metrics(t, q, qd, zeros_like_t(t))
    np.testing.assert_allclose(m["rms_error"], [0.5, 2.0], rtol=1e-12)
    np.testing.assert_allclose(m["max_error"], [0.5, 2.0], rtol=1e-12)


# ----------------------------------------------------------------------------- total variation


def square_wave(n: int, m: int, a: float) -> np.ndarray:
    """+a for m samples, then -a for m samples, ...; it switches n // m - 1 times if m | n."""
    return a * np.where((np.arange(n) // m) % 2 == 0, 1.0, -1.0)


def test_tv_rate_of_square_wave_is_exact():
    t = times(2.0)
    n = t.size
    tau = joints(square_wave(n, 8, 1.5), square_wave(n, 1, 0.25))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    T = n * DT
    expected = [2 * 1.5 * (n // 8 - 1) / T, 2 * 0.25 * (n - 1) / T]
    np.testing.assert_allclose(m["tv_rate"], expected, rtol=1e-12)


def test_tv_rate_of_slow_sine_is_4a_per_period():
    t = times(4.0)  # 4 periods of 1 Hz; the peaks fall on samples 200, 600, ...
    a = 2.0
    tau = joints(a * np.sin(2 * np.pi * t), np.zeros_like(t))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    # 4a per period, minus the last step that the record stops short of (t ends at 4 - dt).
    variation = 4 * a * 4 - a * math.sin(2 * np.pi * DT)
    np.testing.assert_allclose(m["tv_rate"], [variation / 4.0, 0.0], rtol=1e-12, atol=0.0)


def test_tv_rate_divides_by_window_duration_n_dt():
    t = times(0.1)  # 80 samples, a single step of height 3 in the middle
    tau = joints(np.where(np.arange(t.size) < 40, 0.0, 3.0), np.zeros(t.size))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    assert m["tv_rate"][0] == pytest.approx(3.0 / (80 * DT), rel=1e-12)


# ----------------------------------------------------------------------------- high-frequency RMS


def test_hf_rms_of_slow_sine_is_small():
    t = times(4.0)
    a = 2.0
    tau = joints(a * np.sin(2 * np.pi * t), a * np.cos(2 * np.pi * t))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    # The 1 Hz sine passes the 10 Hz low-pass; only the edge transient of sosfiltfilt's short
    # default padding remains (< 1 % of the amplitude over 4 s), versus a / sqrt(2) unfiltered.
    assert np.all(m["hf_rms"] < 0.01 * a)


def test_hf_rms_of_sines_at_and_above_the_cutoff_matches_the_closed_form():
    # sosfiltfilt applies the 4th-order Butterworth twice, with gain |H(f)|^2 =
    # 1 / (1 + (tan(pi f dt) / tan(pi fc dt))^8) (bilinear transform, prewarped at fc), so a
    # sine a sin(2 pi f t) leaves tau - lowpass(tau) = a (1 - |H|^2) sin(...): hf_rms =
    # a (1 - |H|^2) / sqrt(2). At f = fc, |H|^2 = 1/2 exactly: hf_rms = a / (2 sqrt 2).
    t = times(4.0)
    a, fc = 2.0, 10.0

    def expected(f: float) -> float:
        h2 = 1.0 / (1.0 + (math.tan(math.pi * f * DT) / math.tan(math.pi * fc * DT)) ** 8)
        return a * (1.0 - h2) / math.sqrt(2.0)

    assert expected(fc) == pytest.approx(a / (2 * math.sqrt(2)), rel=1e-12)
    for f1, f2 in ((10.0, 20.0), (15.0, 40.0)):
        tau = joints(a * np.sin(2 * np.pi * f1 * t), a * np.sin(2 * np.pi * f2 * t))
        m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
        # only the filter's edge transients differ from the steady state: < 0.3 % over 4 s
        np.testing.assert_allclose(m["hf_rms"], [expected(f1), expected(f2)], rtol=3e-3)


def test_hf_rms_of_constant_is_zero():
    t = times(1.0)
    tau = joints(np.full(t.size, 7.0), np.full(t.size, -2.0))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    np.testing.assert_allclose(m["hf_rms"], 0.0, atol=1e-9)


def test_hf_rms_picks_out_100hz_component():
    t = times(4.0)
    b1, b2 = 0.3, 1.2
    slow = 5.0 * np.sin(2 * np.pi * 1.0 * t)
    tau = joints(slow + b1 * np.sin(2 * np.pi * 100 * t), slow + b2 * np.sin(2 * np.pi * 100 * t))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    np.testing.assert_allclose(m["hf_rms"], [b1 / math.sqrt(2), b2 / math.sqrt(2)], rtol=0.02)


def test_hf_rms_of_sample_rate_chatter():
    t = times(2.0)
    k = np.arange(t.size)
    a1, a2 = 0.8, 0.4
    slow = 3.0 * np.sin(2 * np.pi * 0.5 * t)
    chatter_400hz = a1 * (-1.0) ** k  # switches every sample: Nyquist chatter at 800 Hz
    chatter_200hz = square_wave(t.size, 2, a2)  # switches every 2 samples
    tau = joints(slow + chatter_400hz, slow + chatter_200hz)
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    np.testing.assert_allclose(m["hf_rms"], [a1, a2], rtol=0.02)


def test_cutoff_hz_is_used():
    t = times(4.0)
    tau = joints(np.sin(2 * np.pi * 100 * t), np.cos(2 * np.pi * 2 * t))
    low = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)  # 10 Hz
    high = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau, cutoff_hz=300.0)
    very_low = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau, cutoff_hz=1.0)
    assert low["hf_rms"][0] == pytest.approx(1 / math.sqrt(2), rel=0.02)
    assert high["hf_rms"][0] < 0.02  # 100 Hz now passes the low-pass
    assert low["hf_rms"][1] < 0.02  # 2 Hz passes a 10 Hz low-pass...
    assert very_low["hf_rms"][1] == pytest.approx(1 / math.sqrt(2), rel=0.02)  # ...not a 1 Hz one


# ----------------------------------------------------------------------------- saturation


def test_saturation_fraction_exact_pattern():
    t = times(2.0)
    n = t.size
    lim = (3.0, 5.0)
    k = np.arange(n)
    tau1 = np.full(n, 0.5 * lim[0])
    tau1[k % 5 == 0] = lim[0]
    tau1[k % 5 == 1] = -lim[0] * (1 - 1e-12)  # rounding just below the limit still counts
    tau1[k % 5 == 2] = 0.999 * lim[0]  # clearly inside: does not count
    tau2 = np.full(n, lim[1])
    tau2[: n // 4] = 0.0
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), joints(tau1, tau2), tau_limit=lim)
    np.testing.assert_allclose(m["saturation_fraction"], [2 / 5, 3 / 4], rtol=1e-12)
    # A scalar limit applies to both joints; above every sample nothing saturates.
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), joints(tau1, tau2), tau_limit=5.0)
    np.testing.assert_allclose(m["saturation_fraction"], [0.0, 3 / 4], rtol=1e-12)


def test_saturation_fraction_of_clipped_sine():
    t = times(4.0)
    lim, amp = 2.0, 3.0
    tau = np.clip(amp * np.sin(2 * np.pi * t), -lim, lim)
    m = compute_metrics(
        t, zeros_like_t(t), zeros_like_t(t), joints(tau, 0.5 * tau), tau_limit=lim
    )
    expected = 1.0 - (2.0 / np.pi) * math.asin(lim / amp)  # time spent with |amp sin| >= lim
    assert m["saturation_fraction"][0] == pytest.approx(expected, abs=2.0 / 800)
    assert m["saturation_fraction"][1] == 0.0


def test_saturation_fraction_zero_without_limit():
    t = times(1.0)
    tau = joints(np.full(t.size, 1e3), np.full(t.size, -1e3))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    np.testing.assert_array_equal(m["saturation_fraction"], [0.0, 0.0])


def test_saturation_fraction_per_arm_limits():
    t = times(1.0)
    tau = np.broadcast_to(joints(np.full(t.size, 2.0), np.full(t.size, 4.0)), (3, t.size, 2))
    limits = np.array([[1.0], [3.0], [5.0]])  # per arm, both joints
    m = compute_metrics(t, np.zeros_like(tau), np.zeros_like(tau), tau, tau_limit=limits)
    np.testing.assert_array_equal(m["saturation_fraction"], [[1, 1], [0, 1], [0, 0]])
    per_arm_joint = np.array([[2.0, 9.0], [9.0, 4.0], [9.0, 9.0]])
    m = compute_metrics(t, np.zeros_like(tau), np.zeros_like(tau), tau, tau_limit=per_arm_joint)
    np.testing.assert_array_equal(m["saturation_fraction"], [[1, 0], [0, 1], [0, 0]])


# ----------------------------------------------------------------------------- energy, RMS torque


def test_control_energy_and_rms_torque_of_constant():
    t = times(2.5)
    c1, c2 = 3.0, -0.5
    tau = joints(np.full(t.size, c1), np.full(t.size, c2))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    T = t.size * DT
    np.testing.assert_allclose(m["control_energy"], [c1**2 * T, c2**2 * T], rtol=1e-12)
    np.testing.assert_allclose(m["rms_torque"], [abs(c1), abs(c2)], rtol=1e-12)


def test_control_energy_of_sine_and_other_sample_rate():
    dt = 1e-3
    t = times(3.0, dt)
    a = 2.0
    tau = joints(a * np.sin(2 * np.pi * 2 * t), np.zeros(t.size))
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau)
    np.testing.assert_allclose(m["control_energy"], [a**2 / 2 * 3.0, 0.0], rtol=1e-12, atol=0)
    assert m["duration"] == pytest.approx(3.0, rel=1e-12)


# ----------------------------------------------------------------------------- window


def test_t_start_leaves_out_transient():
    t = times(3.0)
    n = t.size
    before = t < 1.0
    rng = np.random.default_rng(7)
    c, a = 2.0, 0.1
    tau = joints(np.full(n, c), np.full(n, -c))
    tau[before] = 1e6 * rng.standard_normal((before.sum(), 2))  # huge chatter in the transient
    e = joints(a * np.sin(2 * np.pi * 5 * t), np.zeros(n))
    e[before] = 50.0
    q = zeros_like_t(t)
    m = compute_metrics(t, q, e, tau, t_start=1.0, tau_limit=(c, 10 * c))

    n_w = int((~before).sum())
    T = n_w * DT
    assert m["t_start"] == pytest.approx(1.0, abs=1e-12)
    assert m["duration"] == pytest.approx(2.0, rel=1e-12)
    np.testing.assert_allclose(m["rms_error"], [a / math.sqrt(2), 0.0], rtol=1e-12, atol=0)
    np.testing.assert_allclose(m["max_error"], [a, 0.0], rtol=1e-12, atol=0)
    np.testing.assert_array_equal(m["tv_rate"], [0.0, 0.0])
    np.testing.assert_allclose(m["hf_rms"], 0.0, atol=1e-9)
    np.testing.assert_allclose(m["control_energy"], [c**2 * T, c**2 * T], rtol=1e-12)
    np.testing.assert_allclose(m["saturation_fraction"], [1.0, 0.0])
    # Without the window the transient dominates.
    whole = compute_metrics(t, q, e, tau)
    assert np.all(whole["tv_rate"] > 1e6) and np.all(whole["max_error"][0] == 50.0)


def test_t_start_ignores_nonfinite_samples_before_the_window():
    t = times(1.0)
    tau = joints(np.full(t.size, 1.0), np.full(t.size, 1.0))
    tau[:10] = np.nan
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), tau, t_start=10.5 * DT)
    np.testing.assert_allclose(m["rms_torque"], 1.0, rtol=1e-12)
    assert m["t_start"] == pytest.approx(11 * DT, rel=1e-12)


def test_t_start_tolerates_rounding_in_t():
    t = times(1.0)
    k = 400
    m = compute_metrics(
        t, zeros_like_t(t), zeros_like_t(t), zeros_like_t(t), t_start=t[k] * (1 + 1e-13)
    )
    assert m["t_start"] == t[k]
    assert m["duration"] == pytest.approx((t.size - k) * DT, rel=1e-12)


def test_window_start_offset_time_axis():
    t = 100.0 + times(1.0)  # a record that does not start at 0; t_start = 0 keeps all
    m = compute_metrics(t, zeros_like_t(t), zeros_like_t(t), zeros_like_t(t))
    assert m["t_start"] == 100.0
    assert m["duration"] == pytest.approx(1.0, rel=1e-9)


def test_minimum_window_is_16_samples():
    t = times(1.0)
    z = zeros_like_t(t)
    m = compute_metrics(t, z, z, z, t_start=t[-16])
    assert m["duration"] == pytest.approx(16 * DT, rel=1e-12)
    with pytest.raises(ValueError, match="t_start"):
        compute_metrics(t, z, z, z, t_start=t[-15])


# ----------------------------------------------------------------------------- batching


def single_and_batch(rng: np.random.Generator, batch: tuple[int, ...], n: int):
    q = rng.standard_normal(batch + (n, 2))
    qd = q + 0.1 * rng.standard_normal(batch + (n, 2))
    tau = np.cumsum(rng.standard_normal(batch + (n, 2)), axis=-2)
    return q, qd, tau


def test_batch_equals_stacked_single_results():
    t = times(1.0)
    rng = np.random.default_rng(3)
    q, qd, tau = single_and_batch(rng, (3,), t.size)
    lim = np.array([[5.0, 6.0], [7.0, 8.0], [9.0, 10.0]])
    kw = {"t_start": 0.2, "cutoff_hz": 15.0}
    batch = compute_metrics(t, q, qd, tau, tau_limit=lim, **kw)
    singles = [compute_metrics(t, q[i], qd[i], tau[i], tau_limit=lim[i], **kw) for i in range(3)]
    for key in METRIC_KEYS:
        stacked = np.stack([s[key] for s in singles])
        np.testing.assert_allclose(batch[key], stacked, rtol=1e-12, atol=1e-12, err_msg=key)
    assert batch["t_start"] == singles[0]["t_start"]
    assert batch["duration"] == singles[0]["duration"]
    assert np.any(batch["saturation_fraction"] > 0)  # the limits are exercised


def test_batch_larger_than_one_block_and_two_batch_axes():
    t = times(2.0)  # 1600 samples: blocks of 40 arms, so 100 arms span three blocks
    rng = np.random.default_rng(4)
    q, qd, tau = single_and_batch(rng, (4, 25), t.size)
    batch = compute_metrics(t, q, qd, tau, tau_limit=20.0)
    assert batch["hf_rms"].shape == (4, 25, 2)
    for i, j in [(0, 0), (1, 14), (1, 15), (3, 24)]:
        single = compute_metrics(t, q[i, j], qd[i, j], tau[i, j], tau_limit=20.0)
        for key in METRIC_KEYS:
            np.testing.assert_allclose(batch[key][i, j], single[key], rtol=1e-12, atol=1e-12)


def test_shared_desired_trajectory_broadcasts():
    t = times(1.0)
    rng = np.random.default_rng(5)
    q = rng.standard_normal((3, t.size, 2))
    qd = np.sin(2 * np.pi * t)[:, None] * np.ones(2)  # (n, 2), shared by every arm
    tau = rng.standard_normal((1, t.size, 2))  # (1, n, 2), shared too
    m = compute_metrics(t, q, qd, tau)
    for key in METRIC_KEYS:
        assert m[key].shape == (3, 2)
    for i in range(3):
        single = compute_metrics(t, q[i], qd, tau[0])
        for key in METRIC_KEYS:
            np.testing.assert_allclose(m[key][i], single[key], rtol=1e-12, atol=1e-12)


def test_large_batch_shapes():
    """A tuner-sized batch (speed is measured in benchmarks/, not asserted here)."""
    t = times(2.0)
    rng = np.random.default_rng(6)
    q = rng.standard_normal((300, t.size, 2))
    tau = rng.standard_normal((300, t.size, 2))
    m = compute_metrics(t, q, 0.0 * q, tau, tau_limit=2.0)
    assert m["tv_rate"].shape == (300, 2)
    single = compute_metrics(t, q[123], 0.0 * q[123], tau[123], tau_limit=2.0)
    for key in METRIC_KEYS:
        np.testing.assert_allclose(m[key][123], single[key], rtol=1e-12, atol=1e-12)


# ----------------------------------------------------------------------------- input errors


@pytest.fixture
def record():
    t = times(1.0)
    z = zeros_like_t(t)
    return t, z, z.copy(), z.copy()


@pytest.mark.parametrize("name", ["q", "q_des", "tau"])
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_nonfinite_sample_in_window_names_argument(record, name, bad):
    t, q, qd, tau = record
    args = {"q": q, "q_des": qd, "tau": tau}
    args[name][500, 1] = bad
    with pytest.raises(ValueError, match=rf"^{name} contains NaN or inf"):
        compute_metrics(t, **args)


def test_nonfinite_in_later_block_of_batch_is_caught():
    t = times(1.0)
    tau = np.zeros((200, t.size, 2))
    tau[-1, -1, 0] = np.nan
    with pytest.raises(ValueError, match="tau"):
        compute_metrics(t, np.zeros_like(tau), np.zeros_like(tau), tau)


def test_nonuniform_t_raises(record):
    t, q, qd, tau = record
    t2 = t.copy()
    t2[300:] += 1e-6  # one step 0.08 % too long
    with pytest.raises(ValueError, match="t must be uniformly spaced"):
        compute_metrics(t2, q, qd, tau)
    t3 = t.copy()
    t3[300] = t3[299]
    with pytest.raises(ValueError, match="t must be strictly increasing"):
        compute_metrics(t3, q, qd, tau)
    t4 = t.copy()
    t4[5] = np.nan
    with pytest.raises(ValueError, match="^t must contain only finite"):
        compute_metrics(t4, q, qd, tau)


def test_t_uniform_to_rounding_is_accepted(record):
    _, q, qd, tau = record
    t = np.cumsum(np.full(q.shape[0], DT)) - DT  # accumulated rounding
    m = compute_metrics(t, q, qd, tau)
    assert m["duration"] == pytest.approx(q.shape[0] * DT, rel=1e-9)


def test_t_shape_errors(record):
    _, q, qd, tau = record
    with pytest.raises(ValueError, match="t must be a 1-D"):
        compute_metrics(np.zeros((800, 1)), q, qd, tau)
    with pytest.raises(ValueError, match="t must hold at least 2"):
        compute_metrics([0.0], q[:1], qd[:1], tau[:1])
    t = times(10 * DT)
    with pytest.raises(ValueError, match="t holds only 10 samples"):
        compute_metrics(t, q[:10], qd[:10], tau[:10])


@pytest.mark.parametrize("name", ["q", "q_des", "tau"])
def test_mismatched_shapes_name_argument(record, name):
    t, q, qd, tau = record
    args = {"q": q, "q_des": qd, "tau": tau}
    wrong_n = dict(args, **{name: args[name][:-1]})
    with pytest.raises(ValueError, match=rf"^{name} must have shape \(\.\.\., n, 2\)"):
        compute_metrics(t, **wrong_n)
    three_joints = dict(args, **{name: np.zeros((t.size, 3))})
    with pytest.raises(ValueError, match=rf"^{name} must have shape"):
        compute_metrics(t, **three_joints)
    one_d = dict(args, **{name: np.zeros(t.size)})
    with pytest.raises(ValueError, match=rf"^{name} must have shape"):
        compute_metrics(t, **one_d)


def test_batch_axes_that_do_not_broadcast_raise(record):
    t = record[0]
    with pytest.raises(ValueError, match="q .*q_des .*tau .*do not broadcast"):
        compute_metrics(
            t, np.zeros((2, t.size, 2)), np.zeros((3, t.size, 2)), np.zeros((t.size, 2))
        )


@pytest.mark.parametrize("t_start", [-1e-3, -1.0, np.nan, np.inf])
def test_bad_t_start_raises(record, t_start):
    with pytest.raises(ValueError, match="t_start"):
        compute_metrics(*record, t_start=t_start)


def test_window_too_short_raises_with_minimum(record):
    t = record[0]
    with pytest.raises(ValueError, match=r"t_start = 0.995 s leaves 4 samples.*at least 16"):
        compute_metrics(*record, t_start=0.995)
    with pytest.raises(ValueError, match="t_start"):
        compute_metrics(*record, t_start=t[-1] + 1.0)  # empty window


@pytest.mark.parametrize(
    "tau_limit", [0.0, -1.0, (1.0, 0.0), (2.0, -3.0), np.nan, (1.0, 2.0, 3.0), "1"]
)
def test_bad_tau_limit_raises(record, tau_limit):
    with pytest.raises(ValueError, match="tau_limit"):
        compute_metrics(*record, tau_limit=tau_limit)


def test_bad_per_arm_tau_limit_raises():
    t = times(1.0)
    z = np.zeros((3, t.size, 2))
    with pytest.raises(ValueError, match="tau_limit must be > 0"):
        compute_metrics(t, z, z, z, tau_limit=np.array([[1.0, 1.0], [1.0, 0.0], [1.0, 1.0]]))
    with pytest.raises(ValueError, match="tau_limit of shape .* does not broadcast"):
        compute_metrics(t, z, z, z, tau_limit=np.ones((4, 2)))


@pytest.mark.parametrize("cutoff_hz", [0.0, -5.0, 400.0, 1000.0, np.nan])
def test_bad_cutoff_raises(record, cutoff_hz):
    with pytest.raises(ValueError, match="cutoff_hz"):
        compute_metrics(*record, cutoff_hz=cutoff_hz)


# ----------------------------------------------------------------------------- table and JSON


def two_controllers():
    t = times(2.0)
    z = zeros_like_t(t)
    smooth = joints(np.sin(2 * np.pi * t), 2 * np.sin(2 * np.pi * t))
    chatter = smooth + joints(square_wave(t.size, 1, 0.5), square_wave(t.size, 2, 0.25))
    e = joints(0.01 * np.sin(2 * np.pi * 5 * t), np.zeros(t.size))
    return {
        "NSMC": compute_metrics(t, z, e, chatter, tau_limit=3.0, t_start=0.5),
        "NCSMC": compute_metrics(t, z, e, smooth, tau_limit=3.0, t_start=0.5),
    }


def test_metrics_table_markdown():
    rows = two_controllers()
    text = metrics_table(rows)
    lines = text.splitlines()
    header = [c.strip() for c in lines[0].strip("|").split("|")]
    assert header == ["controller", "joint"] + [f"{k} [{METRIC_UNITS[k]}]" for k in METRIC_KEYS]
    assert "tv_rate [N·m/s]" in lines[0] and "rms_error [rad]" in lines[0]
    body = [line for line in lines[2:] if line.startswith("|")]
    assert len(body) == 4  # (controller, joint) rows
    first = [c.strip() for c in body[0].strip("|").split("|")]
    assert first[:2] == ["NSMC", "1"]
    idx = 2 + METRIC_KEYS.index("tv_rate")
    assert float(first[idx]) == pytest.approx(float(rows["NSMC"]["tv_rate"][0]), rel=1e-3)
    assert "Window: t ≥ 0.5 s, duration 1.5 s." in text


def test_metrics_table_csv_round_trips():
    rows = two_controllers()
    keys = ("tv_rate", "hf_rms")
    text = metrics_table(rows, keys=keys, fmt="csv")
    table = list(csv.reader(io.StringIO(text)))
    assert table[0] == [
        "controller",
        "joint",
        "tv_rate [N m/s]",
        "hf_rms [N m]",
        "t_start [s]",
        "duration [s]",
    ]
    assert len(table) == 5
    for row in table[1:]:
        name, j = row[0], int(row[1]) - 1
        assert float(row[2]) == rows[name]["tv_rate"][j]
        assert float(row[3]) == rows[name]["hf_rms"][j]
        assert float(row[4]) == rows[name]["t_start"]
        assert float(row[5]) == rows[name]["duration"]


def test_metrics_table_errors():
    rows = two_controllers()
    with pytest.raises(ValueError, match="fmt"):
        metrics_table(rows, fmt="latex")
    with pytest.raises(ValueError, match="keys"):
        metrics_table(rows, keys=("rms_error", "speed"))
    with pytest.raises(ValueError, match="rows"):
        metrics_table({})
    t = times(1.0)
    z = np.zeros((2, t.size, 2))
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        metrics_table({"batch": compute_metrics(t, z, z, z)})


def test_metrics_to_jsonable():
    rows = two_controllers()
    back = json.loads(json.dumps(metrics_to_jsonable(rows)))
    for name, m in rows.items():
        for key in METRIC_KEYS:
            assert back[name][key] == m[key].tolist()
        assert back[name]["t_start"] == m["t_start"]
        assert back[name]["duration"] == m["duration"]
    single = metrics_to_jsonable(rows["NSMC"])
    assert isinstance(single["rms_error"], list) and isinstance(single["rms_error"][0], float)


def test_compiled_reduction_matches_numpy_and_scipy_sosfiltfilt():
    """The one-pass compiled reduction against the definitions written with numpy and scipy."""
    rng = np.random.default_rng(5)
    n, dt = 3000, 1.25e-3
    t = np.arange(n) * dt
    q = rng.normal(size=(7, n, 2)).cumsum(axis=1) * 1e-3
    qd = q + rng.normal(scale=1e-2, size=q.shape)
    tau = rng.normal(scale=5.0, size=q.shape) + np.sin(2 * np.pi * 3 * t)[None, :, None]
    for k0 in (0, 500):
        m = compute_metrics(t, q, qd, tau, tau_limit=9.0, t_start=k0 * dt)
        e = (qd - q)[:, k0:]
        tw = tau[:, k0:]
        sos = signal.butter(4, 10.0, fs=1 / dt, output="sos")
        hf = tw - signal.sosfiltfilt(sos, tw, axis=1)
        want = {
            "rms_error": np.sqrt((e ** 2).mean(axis=1)),
            "max_error": np.abs(e).max(axis=1),
            "tv_rate": np.abs(np.diff(tw, axis=1)).sum(axis=1) / ((n - k0) * dt),
            "hf_rms": np.sqrt((hf ** 2).mean(axis=1)),
            "saturation_fraction": (np.abs(tw) >= 9.0 * (1 - 1e-9)).mean(axis=1),
            "control_energy": (tw ** 2).sum(axis=1) * dt,
            "rms_torque": np.sqrt((tw ** 2).mean(axis=1)),
        }
        for key, value in want.items():
            np.testing.assert_allclose(m[key], value, rtol=1e-12, atol=0, err_msg=key)
