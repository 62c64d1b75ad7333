"""Logs as rigs write them (tests/rig_writer.py: the project's arm under a PD whose updates are
sometimes 1.5-2.5 periods late, a clock 45 ppm fast, gaps, the hanging zero, extra columns),
read by ``twolink_gym.riglog.read_log`` (``twolink_gym.logtime``):

- what the writer injected is what the reader reports: late and early rows, gaps, segments,
  dropped segments, ignored columns, the zero conversion;
- the estimated period is the truth within its standard error, which is the one the jitter
  implies;
- on the grid, the conditioned angles are within the interpolation error bound of the true
  angles, the torque is the mean of the torque the rig held, and replaying the arm with it stays
  within the bound of the zero-order-hold error (which sampling the torque instead breaks);
- a regular log (drift only) is kept bit for bit; what cannot be fitted is refused in one line.
"""

from __future__ import annotations

import math
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from twolink_gym.dynamics import gravity, potential_energy
from twolink_gym.errors import InputError
from twolink_gym.identify.timebase import segment_notes
from twolink_gym.logtime import GAP_PERIODS, MAX_JITTER, hold_mean, interpolate
from twolink_gym.riglog import read_log

TESTS = Path(__file__).resolve().parent
sys.path.insert(0, str(TESTS))
try:
    import rig_writer as W
finally:
    sys.path.remove(str(TESTS))

CLIPPED_STD = 0.98658  # std of a unit normal clipped at +-3 (the writer's jitter)


def _read(run: W.RigRun, path: Path, **kw):
    return read_log(run.write_csv(path), **kw)


@pytest.fixture(scope="module")
def timer(tmp_path_factory):
    """A timer-driven loop: 10 s, 14 late rows, 2 us jitter, extra columns."""
    run = W.run_rig(W.RigSpec(duration=10.0, late=14, jitter=2e-6, extra_columns=True,
                              seed=11))
    return run, _read(run, tmp_path_factory.mktemp("timer") / "log.csv")


@pytest.fixture(scope="module")
def gaps(tmp_path_factory):
    """Two gaps: segments of 4 s, 6 s and 1.5 s (too short); q1 from the hanging position."""
    run = W.run_rig(W.RigSpec(duration=12.0, late=10, gaps=((4.0, 0.3), (10.3, 0.2)),
                              zero="down", seed=12))
    return run, _read(run, tmp_path_factory.mktemp("gaps") / "log.csv", zero="down")


def _true_ratio(run: W.RigRun) -> np.ndarray:
    """The logged steps in true periods."""
    return np.diff(run.instants) / run.spec.period


# --- what was injected is what is reported -----------------------------------------------------

def test_late_and_early_rows_and_extra_columns_are_reported(timer):
    run, log = timer
    c = log.conditioning
    ratio = _true_ratio(run)
    assert len(run.late_rows) == run.spec.late
    assert c.late_rows == run.late_rows
    assert c.early_rows == tuple(int(i) + 2 for i in np.flatnonzero(ratio < 1 - MAX_JITTER))
    np.testing.assert_allclose(c.late_steps, ratio[np.array(run.late_rows) - 2], rtol=1e-6)
    assert all(1.5 - 1e-9 <= s <= 2.5 + 1e-9 for s in c.late_steps)
    assert c.gaps == () and c.dropped == () and c.resampled == (True,)
    assert c.segments == ((1, len(run.instants)),) and log.segments() == (log,)
    assert c.ignored_columns == ("loop", "current1", "current2")
    assert "ignored column(s) ['loop', 'current1', 'current2']" in log.notes
    assert f"{run.spec.late} late" in " ".join(log.notes)
    # one grid row per period over the rows' span, and no room for another
    t = run.columns["t"]
    np.testing.assert_allclose(np.diff(log.t), c.period, rtol=1e-9)
    assert log.t[0] >= t[0] - 1e-6 * c.period and log.t[-1] <= t[-1] + 1e-6 * c.period
    assert log.t[0] - c.period < t[0] and log.t[-1] + c.period > t[-1]


def test_gaps_cut_segments_and_the_short_one_is_dropped(gaps):
    run, log = gaps
    c = log.conditioning
    P = run.spec.log_period
    assert c.late_rows == run.late_rows
    assert tuple(r for r, _ in c.gaps) == run.gap_rows and len(run.gap_rows) == 2
    for (_, length), (_, glen) in zip(c.gaps, run.spec.gaps, strict=True):
        assert glen <= length <= glen + GAP_PERIODS * P  # the gap plus at most a late step
    g1, g2 = run.gap_rows
    n = len(run.instants)
    assert c.segments == ((1, g1 - 1), (g1, g2 - 1)) and c.dropped == ((g2, n),)
    parts = log.segments()
    assert len(parts) == 2 and log.t.tobytes() == parts[1].t.tobytes()  # the longest: 6 s
    for part, seconds in zip(parts, (4.0, 6.0), strict=True):
        assert abs(len(part) * P - seconds) < 4 * P
        np.testing.assert_allclose(np.diff(part.t), c.period, rtol=1e-9)
        assert part.conditioning is c
    assert parts[0].t[-1] < run.log_time(4.0) <= run.log_time(4.3) <= parts[1].t[0]
    text = " ".join(log.notes)
    assert "2 gap(s)" in text and "1 dropped" in text and "data rows " + f"{g1}-{g2 - 1}" in text
    assert "segments" in " ".join(segment_notes(log))


def test_the_hanging_zero_is_turned_into_the_upward_one(gaps, tmp_path):
    """q1_up = q1_down + pi (docs/design.md §1: up is 0, hanging is pi, same sense); q2 and
    the speeds unchanged; the file's q1 read with the upward zero is off by pi."""
    run, log = gaps
    assert log.conditioning.zero == "down" and "hanging position" in log.conditioning.conversions[0]
    q_true, _ = run.state_at(log.t)
    # the angles the rig measured, on the grid: the true ones within the interpolation error
    assert np.max(np.abs(log.q - q_true)) < 1e-5
    assert abs(np.median(log.q[:, 0]) - np.pi / 2) < 1.0  # the arm works near horizontal
    ref, _ = W.reference(log.t)
    np.testing.assert_allclose(log.q_des, ref, atol=1e-6)
    # a regular log in the hanging zero: q2 and the speeds are the file's, bit for bit
    reg = W.run_rig(replace(run.spec, late=0, gaps=(), duration=3.0))
    down = _read(reg, tmp_path / "down.csv", zero="down")
    up = read_log(tmp_path / "down.csv")
    assert down.conditioning.resampled == (False,)
    assert down.q[:, 1].tobytes() == reg.columns["q2"].tobytes()
    assert down.dq_meas[:, 0].tobytes() == reg.columns["dq1_meas"].tobytes()
    np.testing.assert_allclose(down.q, reg.state_at(reg.columns["t"])[0], atol=1e-12)
    np.testing.assert_allclose(np.mod(up.q[:, 0] - down.q[:, 0], 2 * np.pi), np.pi, atol=1e-12)
    # the hanging pose read with zero="down" is where gravity vanishes and V is least
    hanging = np.array([np.pi, 0.0])
    assert np.allclose(gravity(hanging), 0.0, atol=1e-12)
    grid = np.stack(np.meshgrid(np.linspace(-np.pi, np.pi, 41), np.linspace(-np.pi, np.pi, 41)),
                    -1).reshape(-1, 2)
    assert potential_energy(hanging) <= potential_energy(grid).min() + 1e-12


def test_a_regular_log_with_a_drifting_clock_is_kept_bit_for_bit(tmp_path):
    run = W.run_rig(W.RigSpec(duration=3.0, late=0, seed=13))
    log = _read(run, tmp_path / "regular.csv")
    c = log.conditioning
    assert c.regular and c.resampled == (False,) and log.notes == ()
    for col, arr in (("t", log.t), ("q1", log.q[:, 0]), ("tau2", log.tau[:, 1]),
                     ("q2_des", log.q_des[:, 1])):
        assert arr.tobytes() == run.columns[col].tobytes(), col
    assert abs(c.period / run.spec.log_period - 1) < 1e-9
    assert c.drift_ppm == pytest.approx(run.spec.clock_ppm, abs=1e-3)
    assert c.nominal_period == pytest.approx(run.spec.period, rel=1e-12)


# --- the period ----------------------------------------------------------------------------------

def _sxx(run: W.RigRun) -> float:
    """sum over runs of regular rows of (i - mean i)^2: the line fit's design (truth's steps)."""
    regular = np.abs(_true_ratio(run) - 1) <= MAX_JITTER
    total, start = 0.0, None
    for k, ok in enumerate(np.r_[regular, False]):
        if ok and start is None:
            start = k
        elif not ok and start is not None:
            m = k - start + 1  # rows in the run
            total += m * (m * m - 1) / 12.0
            start = None
    return total


def test_the_period_of_a_timer_loop_is_within_its_standard_error(timer):
    """Independent jitter of the instants: the line fit; its standard error is the one the
    jitter implies, sigma / sqrt(sum (i - i_r)^2) (the catch-up rows after late ones aside),
    and the truth is within 5 of them."""
    run, log = timer
    c = log.conditioning
    assert c.period_model == "instants"
    se = CLIPPED_STD * run.spec.jitter * (1 + run.spec.clock_ppm * 1e-6) / math.sqrt(_sxx(run))
    assert 0.7 < c.period_stderr / se < 1.4
    assert abs(c.period - run.spec.log_period) < 5 * se
    assert abs(c.drift_ppm - run.spec.clock_ppm) < 5 * se / run.spec.period * 1e6
    assert se / run.spec.period * 1e6 < 0.5  # tight: under a ppm


def test_the_period_of_a_sleeping_loop_and_of_a_jitter_free_one(tmp_path):
    """A loop that sleeps a period after each row: independent steps, the mean step, standard
    error sigma / sqrt(steps). Without jitter: the truth to round-off."""
    run = W.run_rig(W.RigSpec(duration=6.0, late=6, schedule="sleep", jitter=3e-6, seed=14))
    c = _read(run, tmp_path / "sleep.csv").conditioning
    assert c.period_model == "steps" and c.late_rows == run.late_rows and c.early_rows == ()
    steps = int(np.count_nonzero(np.abs(_true_ratio(run) - 1) <= MAX_JITTER))
    se = CLIPPED_STD * run.spec.jitter / math.sqrt(steps)
    assert 0.7 < c.period_stderr / se < 1.4
    assert abs(c.period - run.spec.log_period) < 5 * se
    exact = W.run_rig(W.RigSpec(duration=4.0, late=8, seed=15))
    c = _read(exact, tmp_path / "exact.csv").conditioning
    assert c.late_rows == exact.late_rows
    assert abs(c.period / exact.spec.log_period - 1) < 1e-9


# --- the conditioned signals against the truth ---------------------------------------------------

def _cubic_bound(t: np.ndarray, grid: np.ndarray, ddq_max: float) -> np.ndarray:
    """Per grid instant, the error bound of the 4-point interpolation (logtime.interpolate) of a
    function with |f''| <= ddq_max: (1 + L) H^2 / 16 ddq_max, with L the sum of |Lagrange
    weights| (the interpolant reproduces lines; the best line on the stencil's span H is within
    H^2 |f''| / 16)."""
    i = np.searchsorted(t, grid, side="right") - 1
    lo = np.clip(i - 1, 0, t.size - 4)
    nodes = t[lo[:, None] + np.arange(4)]
    w = np.ones((grid.size, 4))
    for j in range(4):
        for k in range(4):
            if k != j:
                w[:, j] *= (grid - nodes[:, k]) / (nodes[:, j] - nodes[:, k])
    span = nodes[:, 3] - nodes[:, 0]
    return (1.0 + np.abs(w).sum(axis=1)) * span ** 2 / 16.0 * ddq_max


def test_the_angles_on_the_grid_are_within_the_interpolation_bound(timer):
    run, log = timer
    t = run.columns["t"]
    q_true, _ = run.state_at(log.t)
    err = np.abs(log.q - q_true).max(axis=1)
    ddq_max = run.node_ddq_max / (1 + run.spec.clock_ppm * 1e-6) ** 2  # per log-clock s^2
    bound = _cubic_bound(t, log.t, ddq_max)
    assert np.all(err <= bound + 1e-12), float(np.max(err - bound))
    # the rows' own instants: exact; and the cubic beats the line through two rows
    q_rows = np.column_stack([run.columns["q1"], run.columns["q2"]])
    assert np.max(np.abs(interpolate(t, q_rows, t[5:-5]) - q_rows[5:-5])) < 1e-12
    lin = interpolate(t, q_rows, log.t, "linear")
    assert np.sqrt(np.mean((log.q - q_true) ** 2)) < 0.1 * np.sqrt(np.mean((lin - q_true) ** 2))


def _held_mean(run: W.RigRun, grid: np.ndarray, period: float) -> np.ndarray:
    """The rig's held torque averaged over each grid step [g, g + period), from the writer's
    update instants and torques (true time), step by step."""
    s = run.true_time(grid)
    ps = period / (1 + run.spec.clock_ppm * 1e-6)
    ut, tau = run.update_times, run.update_tau
    out = np.empty((grid.size, 2))
    for k, a in enumerate(s):
        b = a + ps
        i0 = max(int(np.searchsorted(ut, a, side="right")) - 1, 0)
        i1 = int(np.searchsorted(ut, b, side="left"))
        edges = np.clip(np.r_[ut[i0:i1], b], a, b)
        out[k] = (np.diff(edges)[:, None] * tau[i0:i1]).sum(axis=0) / ps
    return out


def test_the_torque_on_the_grid_carries_the_held_torque_impulse(timer):
    run, log = timer
    exact = _held_mean(run, log.t, log.conditioning.period)
    assert np.max(np.abs(log.tau - exact)) < 1e-9 * W.LIMIT
    assert np.max(np.abs(log.tau - exact)) < 1e-3 * np.max(np.abs(np.diff(log.tau, axis=0)))


def _kick(run: W.RigRun, grid: np.ndarray, period: float) -> np.ndarray:
    """Per grid step, |int_0^P (P - s) (tau(s) - mean tau) ds| (N m s^2, max over the joints):
    the position error M^-1 times it that holding the mean over the step leaves at its end
    (the velocity error, M^-1 int (tau - mean), is zero)."""
    s0 = run.true_time(grid)
    ps = period / (1 + run.spec.clock_ppm * 1e-6)
    ut, tau = run.update_times, run.update_tau
    mean = _held_mean(run, grid, period)
    out = np.empty(grid.size)
    for k, a in enumerate(s0):
        b = a + ps
        i0 = max(int(np.searchsorted(ut, a, side="right")) - 1, 0)
        i1 = int(np.searchsorted(ut, b, side="left"))
        edges = np.clip(np.r_[ut[i0:i1], b], a, b) - a
        w = np.diff(edges)
        moment = w * (ps - edges[:-1] - 0.5 * w)  # int over the piece of (P - s) ds
        out[k] = np.max(np.abs((moment[:, None] * (tau[i0:i1] - mean[k])).sum(axis=0)))
    return out


def test_replaying_the_conditioned_torque_stays_within_the_hold_error(timer):
    """Open-loop replays of 0.1 s from the true state, under the conditioned torque held over
    each grid step, stay within the error the hold leaves: per step a position kick of at most
    |int (P - s)(tau - mean) ds| / J_min (M + diag J >= J_min), carried over the window by at
    most cosh(lambda T) with lambda^2 = max|dG/dq| / J_min (the arm's fastest falling rate);
    twice that, for the second-order terms the bound leaves out. The torque sampled at the grid
    instants instead breaks the bound by far."""
    run, log = timer
    arm, P = W.ARM, log.conditioning.period
    rows = int(round(0.1 / P))
    starts = np.arange(0, len(log) - rows - 1, rows)
    j_min = min(run.spec.rotor_inertia)
    dg = (arm.m1 + arm.m2) * arm.g * arm.L1 + 3 * arm.m2 * arm.g * arm.L2
    growth = math.cosh(math.sqrt(dg / j_min) * rows * P)
    kick = _kick(run, log.t, P)
    bound = np.array([2 * growth * kick[k:k + rows].sum() / j_min for k in starts]) + 1e-9
    q_true, _ = run.state_at(log.t)
    idx = starts[:, None] + np.arange(rows + 1)[None, :]
    err = np.abs(W.replay(run, log.t, log.tau, starts, rows) - q_true[idx]).max(axis=(1, 2))
    assert np.all(err <= bound), (err / bound).max()
    assert err.max() > 0.01 * bound.max()  # the bound is not vacuous
    t = run.columns["t"]
    tau_rows = np.column_stack([run.columns["tau1"], run.columns["tau2"]])
    sampled = hold_mean(t, tau_rows, log.t, P, "sample")
    err_s = np.abs(W.replay(run, log.t, sampled, starts, rows) - q_true[idx]).max(axis=(1, 2))
    assert np.any(err_s > 10 * bound)


# --- refusals ------------------------------------------------------------------------------------

def _one_line(exc: pytest.ExceptionInfo, path: Path) -> str:
    msg = str(exc.value)
    assert isinstance(exc.value, InputError) and "\n" not in msg
    assert msg.startswith(f"LOG: {str(path)!r}")
    return msg


def test_what_cannot_be_fitted_is_refused_in_one_line(tmp_path):
    run = W.run_rig(W.RigSpec(duration=3.0, late=3, seed=16, zero="down"))
    cols = run.columns

    def write(name: str, **change) -> Path:
        out = W.RigRun(**{**vars(run), "columns": {**cols, **change}})
        return out.write_csv(tmp_path / name)

    t = cols["t"].copy()
    t[[40, 41]] = t[[41, 40]]
    p = write("back.csv", t=t)
    with pytest.raises(InputError) as exc:
        read_log(p, zero="down")
    assert "column 't' must be strictly increasing; data row 42" in _one_line(exc, p)
    q2 = cols["q2"].copy()
    q2[99] = np.nan
    p = write("nan.csv", q2=q2)
    with pytest.raises(InputError) as exc:
        read_log(p)
    assert "data row 100, column 'q2' is nan" in _one_line(exc, p)
    p = write("deg.csv", q1=np.degrees(cols["q1"]))
    with pytest.raises(InputError) as exc:
        read_log(p, zero="down")
    assert "column 'q1', data row 1" in _one_line(exc, p) and "degrees" in str(exc.value)
    # gaps every 1.5 s: nothing long enough to fit
    p = write("gaps.csv", t=cols["t"] + 0.05 * np.floor((cols["t"] - cols["t"][0]) / 1.5))
    with pytest.raises(InputError) as exc:
        read_log(p)
    assert "gaps" in _one_line(exc, p) and "the fit needs one of at least 2 s" in str(exc.value)
    with pytest.raises(InputError, match=r"zero must be one of \['up', 'down'\], got 'left'"):
        read_log(p, zero="left")
