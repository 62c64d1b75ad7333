"""Physics and timing of the compiled rollout kernel (docs/design.md §1, §2 and §9).

These tests look through the public rollout layer (``simulate``, ``BatchSimulator``) at what the
kernel in :mod:`twolink_gym._kernel` does tick by tick (``tests/test_kernel_simd.py`` holds it to
the scalar kernel it replaced and checks that its lanes are independent):

- its RK4 conserves energy without friction (bare arm, and arm plus reflected rotor inertia),
  dissipates it with friction, is 4th order and agrees with an independent ODE solver;
- its events sit on the integer tick grid: record times, Hall sampling every 4 ticks,
  backward-difference velocity, the 1 kHz filter, and the torque held over 5 ticks (ZOH);
- saturation, chunked stepping, serial/parallel threads, seeds, divergence flags and the
  pure-Python (``NUMBA_DISABLE_JIT=1``) path behave as documented.

Several checks need the true state at *every* plant tick. The kernel only records at control
steps, so they run a second arm with ``control_period_us=250`` (a control step per tick): with
the passive controller (tau = 0 whatever the rate) the plant follows the very same trajectory,
bit for bit, which is asserted before it is used.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import twolink_gym as tg
from twolink_gym import dynamics
from twolink_gym import layout as L
from twolink_gym.sensing import biquad_steady_state, design_lowpass

TICK = 250e-6  # default plant step [s]
CTRL_TICKS = 5  # plant ticks per control step (1.25 ms)
SENS_TICKS = 4  # plant ticks per Hall sample (1 ms)

STATES = [
    ((0.3, -0.5), (1.0, -2.0)),  # near upright, thrown: whips round at up to ~45 rad/s
    ((2.0, 1.0), (0.0, 0.0)),  # released from rest below the horizontal
    ((-1.0, 2.5), (3.0, 1.0)),
]


def _scale(arm: tg.ArmParams) -> float:
    """Energy scale of the relative drift: (m1+m2) g L1 + m2 g L2 [J].

    The potential energy V = (m1+m2) g L1 cos q1 + m2 g L2 cos(q1+q2) has its zero at the pivot,
    so the total energy E can be zero or change sign along a perfectly good trajectory and
    |E(0)| is no scale at all. The amplitude of V -- its value with the arm straight up, half its
    full swing -- is the energy the arm trades between T and V and does not depend on q0.
    """
    return (arm.m1 + arm.m2) * arm.g * arm.L1 + arm.m2 * arm.g * arm.L2


def _free(scenario="ideal", **changes) -> tg.Scenario:
    """A scenario without the limits that stop a lost arm: these tests throw the arm about on
    purpose (passive swings, saturated torques) to check the physics."""
    return tg.get_scenario(scenario).replace(
        limits=dict(max_error=np.inf, max_speed=np.inf), **changes)


def _pair(v) -> tuple[float, float]:
    a = np.broadcast_to(np.asarray(v, dtype=np.float64), (2,))
    return float(a[0]), float(a[1])


def _run(controller, scenario, n, q0=None, dq0=None, seed=0):
    sim = tg.BatchSimulator(controller, scenario, seeds=seed, parallel=False)
    sim.reset(q0, dq0)
    rec, done = sim.step(n)
    assert done[0] == n
    return rec[0], sim


# --- 1. energy -------------------------------------------------------------------------------


@pytest.mark.parametrize("q0, dq0", STATES)
def test_energy_conserved_ideal_passive(q0, dq0):
    """Bare Appendix arm, tau = 0, 10 s at 250 us: relative drift of T + V well under 1e-6."""
    run = tg.simulate("passive", scenario=_free(), duration=10.0, q0=q0, dq0=dq0)
    assert not run.diverged and run.q.shape == (8000, 2)
    arm = run.scenario.arm
    e = dynamics.energy(run.q, run.dq, arm)
    assert np.ptp(run.q[:, 0]) > 1.0  # the arm really moves
    drift = np.max(np.abs(e - e[0])) / _scale(arm)
    assert drift < 1e-6, drift


@pytest.mark.parametrize("q0, dq0", STATES[:2])
def test_energy_conserved_with_rotor_inertia(q0, dq0):
    """Actuator on but frictionless, passive (the torque limit never acts): the conserved
    energy is the one with the reflected rotor inertia on the diagonal -- and only that one."""
    scen = _free("paper", actuator=dict(viscous=0.0, coulomb=0.0), sensing=dict(mode="exact"))
    run = tg.simulate("passive", scenario=scen, duration=10.0, q0=q0, dq0=dq0)
    assert not run.diverged
    arm = run.scenario.arm
    J = _pair(scen.actuator.rotor_inertia)
    assert J == (0.214, 0.214)
    e = dynamics.energy(run.q, run.dq, arm, rotor_inertia=J)
    assert np.max(np.abs(e - e[0])) / _scale(arm) < 1e-6
    # the bare-arm energy is not conserved on this plant: the rotor inertia is really in it
    e_bare = dynamics.energy(run.q, run.dq, arm)
    assert np.max(np.abs(e_bare - e_bare[0])) / _scale(arm) > 1e-3


def test_friction_dissipates_energy_monotonically():
    """Paper friction (viscous 0.3 N m s/rad, Coulomb 1 N m), passive: E never increases
    (beyond RK4 round-off, 1e-9 of the scale per control step) and most of it is lost."""
    scen = _free("paper")
    assert _pair(scen.actuator.viscous) == (0.3, 0.3) and _pair(scen.actuator.coulomb) == (1, 1)
    q0, dq0 = STATES[0]
    run = tg.simulate("passive", scenario=scen, duration=10.0, q0=q0, dq0=dq0)
    assert not run.diverged
    arm = run.scenario.arm
    e = dynamics.energy(run.q, run.dq, arm, rotor_inertia=_pair(scen.actuator.rotor_inertia))
    scale = _scale(arm)
    assert np.max(np.diff(e)) <= 1e-9 * scale
    assert e[-1] < e[0] - 1.5 * scale  # from near the top to near the bottom (V = -scale)


# --- 2. RK4 order and accuracy ------------------------------------------------------------------


def _passive_states(q0, dq0, plant_step_us, control_period_us, seconds=1.0):
    """True (q, dq) at every control step up to and including ``seconds``, shape (n+1, 4)."""
    scen = _free(timing=dict(plant_step_us=plant_step_us, control_period_us=control_period_us))
    n = round(seconds / (control_period_us * 1e-6))
    rec, sim = _run("passive", scen, n + 1, q0, dq0)
    assert sim.tick[0] == (n + 1) * control_period_us // plant_step_us
    return rec[:, L.R_Q:L.R_Q + 4]


def test_passive_trajectory_does_not_depend_on_control_rate():
    """The premise of the order test below (and of the tick-level views): with tau = 0, the
    plant at a 250 us step follows the same trajectory whether control runs every 1250 us or
    every 1000 us -- bit for bit at their common times (multiples of 5 ms)."""
    q0, dq0 = STATES[0]
    a = _passive_states(q0, dq0, 250, 1250)  # rows every 1.25 ms
    b = _passive_states(q0, dq0, 250, 1000)  # rows every 1 ms
    np.testing.assert_array_equal(a[::4], b[::5])


def test_rk4_is_fourth_order():
    """Halving the plant step divides the error by 2^4 = 16 (accepted 10-22).

    The brief's chain 250 -> 125 -> 62.5 us is impossible on the integer-microsecond grid, so
    the chain is 500 -> 250 -> 125 us under a 1000 us control period (all divide it; with
    tau = 0 the control rate does not matter, see above). The errors are estimated by
    self-convergence, |x_h - x_h/2| / |x_h/2 - x_h/4|, taken as the maximum over the whole 1 s
    trajectory (q and dq): an error at one instant can pass through zero by chance.
    """
    for q0, dq0 in STATES:
        x500, x250, x125 = (_passive_states(q0, dq0, h, 1000) for h in (500, 250, 125))
        d1 = np.max(np.abs(x500 - x250))
        d2 = np.max(np.abs(x250 - x125))
        assert 1e-13 < d2 < d1
        assert 10.0 < d1 / d2 < 22.0, (q0, dq0, d1 / d2)


@pytest.mark.parametrize("q0, dq0", STATES)
def test_rk4_matches_solve_ivp(q0, dq0):
    """The kernel at its default 250 us step against scipy's DOP853 (rtol = atol = 1e-12) on
    the public ``forward_dynamics``: the angles agree to 1e-8 rad at t = 1 s."""
    arm = tg.ArmParams()

    def rhs(_t, y):
        return np.concatenate([y[2:], dynamics.forward_dynamics(y[:2], y[2:], (0.0, 0.0), arm)])

    ref = solve_ivp(rhs, (0.0, 1.0), np.concatenate([q0, dq0]), method="DOP853", rtol=1e-12,
                    atol=1e-12).y[:, -1]
    x = _passive_states(q0, dq0, 250, 1250)[-1]  # row 800: t = 1 s
    np.testing.assert_allclose(x[:2], ref[:2], rtol=0, atol=1e-8)
    np.testing.assert_allclose(x[2:], ref[2:], rtol=0, atol=1e-7)


# --- 3. the tick grid: record times, Hall sampling, velocity, filter, ZOH ----------------------


def test_record_times_on_integer_tick_grid():
    """rec[:, R_T] = (5 k) * 250e-6 bitwise: computed from the integer tick, never summed."""
    n = 8000
    rec, sim = _run("ncsmc", "paper", n)
    assert sim.fcfg[L.F_DT] == TICK
    expected = (np.arange(n) * CTRL_TICKS) * TICK
    np.testing.assert_array_equal(rec[:, L.R_T], expected)
    # an accumulated clock would not be equal to it (so the check above can tell them apart)
    assert not np.array_equal(np.cumsum(np.full(n, 1.25e-3)) - 1.25e-3, expected)
    assert sim.tick[0] == n * CTRL_TICKS


HALL_Q0, HALL_DQ0 = (0.3, -0.5), (8.0, -6.0)  # thrown hard: velocities of many quanta


def _hall_runs(scen, q0=HALL_Q0, dq0=HALL_DQ0, n=800):
    """Passive runs at 1250 us control and at 250 us control (a record row per tick)."""
    slow, _ = _run("passive", scen, n, q0, dq0)
    fast_scen = scen.replace(timing=dict(control_period_us=250))
    fast, _ = _run("passive", fast_scen, n * CTRL_TICKS, q0, dq0)
    # the plant is the same at the common ticks (the passive torque is zero at any rate) ...
    np.testing.assert_array_equal(fast[::CTRL_TICKS, L.R_Q:L.R_Q + 4], slow[:, L.R_Q:L.R_Q + 4])
    # ... and so is what the 1 kHz sensor reports (it does not depend on the control rate)
    np.testing.assert_array_equal(fast[::CTRL_TICKS, L.R_QM:L.R_QM + 4],
                                  slow[:, L.R_QM:L.R_QM + 4])
    return slow, fast


def _quantize(x, res):
    return res * np.floor(x / res + 0.5)


def _sensor_ticks(n):
    """Tick of the last Hall sample at or before each control step k = 0..n-1."""
    return SENS_TICKS * ((np.arange(n) * CTRL_TICKS) // SENS_TICKS)


def test_hall_angle_is_quantised_true_angle_at_last_sample():
    """q_meas at t_k = quantise(true q at tick 4 floor(5k/4)), the Hall resolution 2 pi/4800."""
    scen = tg.get_scenario("paper")
    res = scen.hall_resolution
    assert res == pytest.approx(2 * np.pi / (6 * 8 * 100), rel=1e-15)
    slow, fast = _hall_runs(scen)
    q_true = fast[:, L.R_Q:L.R_Q + 2]  # row m = tick m
    ticks = _sensor_ticks(slow.shape[0])
    expected = _quantize(q_true[ticks], res)
    q_meas = slow[:, L.R_QM:L.R_QM + 2]
    np.testing.assert_array_equal(q_meas, expected)
    # non-trivial: many distinct Hall states, and sample-and-hold really lags the true angle
    assert np.unique(q_meas[:, 0]).size > 100
    assert not np.array_equal(q_meas, _quantize(slow[:, L.R_Q:L.R_Q + 2], res))


def test_unfiltered_velocity_is_backward_difference():
    """Filter off: dq_meas = (Q(q at the last sample) - Q(q one sample earlier)) / 1 ms
    exactly, an integer multiple of the velocity quantum res / 1 ms."""
    scen = tg.get_scenario("paper").replace(sensing=dict(filter_velocity=False))
    res, ts = scen.hall_resolution, 1e-3
    q0, dq0 = np.array(HALL_Q0), np.array(HALL_DQ0)
    slow, fast = _hall_runs(scen, q0, dq0)
    q_true = fast[:, L.R_Q:L.R_Q + 2]
    ticks = _sensor_ticks(slow.shape[0])
    prev = np.where(ticks[:, None] >= SENS_TICKS, _quantize(q_true[np.maximum(ticks - 4, 0)], res),
                    _quantize(q0 - dq0 * ts, res))  # before the first sample: steady motion
    expected = (_quantize(q_true[ticks], res) - prev) / ts
    dq_meas = slow[:, L.R_DQM:L.R_DQM + 2]
    np.testing.assert_array_equal(dq_meas, expected)
    quanta = dq_meas * ts / res
    np.testing.assert_allclose(quanta, np.round(quanta), rtol=0, atol=1e-6)
    assert np.unique(np.round(quanta[:, 0])).size > 5


def test_filtered_velocity_is_biquad_of_backward_difference():
    """Filter on: dq_meas = the zeta 0.9 / 30 rad/s biquad (ZOH design at 1 ms) run over the
    raw backward differences, one sample per ms, started at rest on the first difference."""
    scen = tg.get_scenario("paper")
    s = scen.sensing
    assert s.filter_velocity and (s.filter_zeta, s.filter_omega0) == (0.9, 30.0)
    res, ts = scen.hall_resolution, 1e-3
    q0, dq0 = np.array(HALL_Q0), np.array(HALL_DQ0)
    slow, fast = _hall_runs(scen, q0, dq0)
    q_true = fast[:, L.R_Q:L.R_Q + 2]
    n_samples = fast.shape[0] // SENS_TICKS  # samples m = 0 .. at ticks 4 m
    qq = _quantize(q_true[::SENS_TICKS][:n_samples], res)
    raw = np.empty_like(qq)
    raw[0] = (qq[0] - _quantize(q0 - dq0 * ts, res)) / ts
    raw[1:] = np.diff(qq, axis=0) / ts
    b0, b1, b2, a1, a2 = design_lowpass(s.filter_zeta, s.filter_omega0, ts, s.discretization)
    z1u, z2u = biquad_steady_state((b0, b1, b2, a1, a2))
    y = np.empty_like(raw)
    y[0] = raw[0]
    z1, z2 = z1u * raw[0], z2u * raw[0]
    for m in range(1, n_samples):
        x = raw[m]
        y[m] = b0 * x + z1
        z1, z2 = b1 * x - a1 * y[m] + z2, b2 * x - a2 * y[m]
    expected = y[_sensor_ticks(slow.shape[0]) // SENS_TICKS]
    dq_meas = slow[:, L.R_DQM:L.R_DQM + 2]
    np.testing.assert_allclose(dq_meas, expected, rtol=0, atol=1e-12)
    # the filter does something: the result is far from the raw differences
    assert np.max(np.abs(dq_meas - raw[_sensor_ticks(slow.shape[0]) // SENS_TICKS])) > 1.0


def test_torque_is_held_over_the_control_period():
    """ZOH: the torque recorded at t_k drives the plant over exactly the 5 ticks that follow.

    NCSMC runs on the paper rig; its recorded torques are then replayed, tick by tick, as the
    residual of a passive arm controlled every 250 us. The plant must follow the NCSMC run bit
    for bit: any delay, interpolation or different hold would show.
    """
    n = 400
    ref, _ = _run("ncsmc", "paper", n)
    tau = ref[:, L.R_TAU:L.R_TAU + 2]
    assert np.max(np.abs(np.diff(tau, axis=0))) > 1.0  # a torque that really changes
    sim = tg.BatchSimulator("passive", tg.get_scenario("paper").replace(
        timing=dict(control_period_us=250)), parallel=False)
    sim.reset()
    states = np.empty((n, 4))
    for k in range(n):
        states[k] = np.concatenate([sim.q[0], sim.dq[0]])
        sim.set_residual(tau[k])
        for _ in range(CTRL_TICKS):
            rec, done = sim.step(1)
            assert done[0] == 1
            np.testing.assert_array_equal(rec[0, 0, L.R_TAU:L.R_TAU + 2], tau[k])
    np.testing.assert_array_equal(states, ref[:, L.R_Q:L.R_Q + 4])


# --- 4. saturation ----------------------------------------------------------------------------


def test_huge_residual_saturates_at_the_limit():
    sim = tg.BatchSimulator("ncsmc", _free("paper"), parallel=False)
    sim.reset()
    sim.set_residual([1000.0, -1000.0])
    rec, done = sim.step(100)
    assert done[0] == 100
    tau = rec[0, :, L.R_TAU:L.R_TAU + 2]
    assert np.all(tau[:, 0] == 40.0) and np.all(tau[:, 1] == -40.0)


def test_per_joint_torque_limits():
    scen = tg.get_scenario("paper").replace(actuator=dict(torque_limit=(30.0, 20.0)))
    sim = tg.BatchSimulator("ncsmc", scen, parallel=False)
    sim.reset()
    sim.set_residual([-1000.0, 1000.0])
    rec, _ = sim.step(50)
    tau = rec[0, :, L.R_TAU:L.R_TAU + 2]
    assert np.all(tau[:, 0] == -30.0) and np.all(tau[:, 1] == 20.0)


def test_residual_is_added_before_the_limit_and_unlimited_without_actuator():
    """Ideal scenario (no limit): the first torque is the law's plus the residual."""
    base, _ = _run("ncsmc", "ideal", 1)
    sim = tg.BatchSimulator("ncsmc", "ideal", parallel=False)
    sim.reset()
    sim.set_residual([1000.0, -250.0])
    rec, _ = sim.step(1)
    d = rec[0, 0, L.R_TAU:L.R_TAU + 2] - base[0, L.R_TAU:L.R_TAU + 2]
    np.testing.assert_allclose(d, [1000.0, -250.0], rtol=0, atol=1e-10)


# --- 5. chunks, threads, seeds -----------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["paper", "uncertain"])
def test_chunked_stepping_equals_one_shot(scenario):
    """State saved between calls is all there is: 800 steps at once == 1 + 7 + 64 + 128 + 600."""
    one = tg.BatchSimulator("ncsmc", scenario, seeds=3, parallel=False)
    one.reset()
    one.set_residual([0.5, -0.3])
    rec_one, done = one.step(800)
    assert done[0] == 800
    many = tg.BatchSimulator("ncsmc", scenario, seeds=3, parallel=False)
    many.reset()
    many.set_residual([0.5, -0.3])
    parts = []
    for c in (1, 7, 64, 128, 600):
        r, d = many.step(c)
        assert d[0] == c
        parts.append(r)
    np.testing.assert_array_equal(np.concatenate(parts, axis=1), rec_one)
    for attr in ("x", "sens", "cstate", "tick"):
        np.testing.assert_array_equal(getattr(many, attr), getattr(one, attr))


def _six_arms(parallel):
    ctrls = [
        tg.NCSMC(),
        tg.NCSMC(gains=tg.Gains(k1=300.0, k2=30.0)),
        tg.NCSMC(gains=tg.Gains(k1=(600.0, 400.0), mu1=(10.0, 0.0))),
        tg.NSMC(gains=tg.Gains(Kr=10.0)),
        tg.SuperTwisting(),
        tg.SMC(gains=tg.SMCGains(lam=15.0)),
    ]
    sim = tg.BatchSimulator(ctrls, "uncertain", seeds=[0, 1, 2, 3, 4, 5], parallel=parallel)
    sim.reset()
    rec, done = sim.step(800)
    return sim, rec, done


def test_serial_equals_parallel_bitwise():
    ser, rec_s, done_s = _six_arms(False)
    par, rec_p, done_p = _six_arms(True)
    assert not ser.parallel and par.parallel
    np.testing.assert_array_equal(done_s, 800)
    np.testing.assert_array_equal(done_p, done_s)
    np.testing.assert_array_equal(rec_p, rec_s)
    for attr in ("x", "sens", "cstate", "tick", "status"):
        np.testing.assert_array_equal(getattr(par, attr), getattr(ser, attr))
    # six genuinely different arms
    assert len({rec_s[i, -1, L.R_Q] for i in range(6)}) == 6


def test_seeds_reproducible_and_distinct():
    def run(seed):
        sim = tg.BatchSimulator("ncsmc", "uncertain", seeds=seed, parallel=False)
        sim.reset()
        return sim.plant[0].copy(), sim.step(400)[0][0]

    p3, r3 = run(3)
    p3b, r3b = run(3)
    p4, r4 = run(4)
    np.testing.assert_array_equal(p3, p3b)
    np.testing.assert_array_equal(r3, r3b)
    assert not np.array_equal(p3, p4)
    assert not np.array_equal(r3[:, L.R_Q:L.R_Q + 2], r4[:, L.R_Q:L.R_Q + 2])


# --- 6. divergence ----------------------------------------------------------------------------

BARE_HALL = tg.get_scenario("paper").replace(actuator=dict(enabled=False))


@pytest.mark.parametrize("controller, gains, scenario, duration", [
    # the paper's NSMC behind the velocity filter without the actuator's inertia (docs/design.md §2)
    ("nsmc", None, BARE_HALL, 3.0),
    # absurd gains with exact sensing: the 800 Hz loop is unstable at once
    ("ncsmc", tg.Gains(k2=1e6), "ideal", 1.0),
])
def test_divergence_is_flagged_not_nan(controller, gains, scenario, duration):
    run = tg.simulate(controller, gains, scenario=scenario, duration=duration)
    assert run.diverged is True
    assert isinstance(run.diverged_at, float)
    assert 0.0 < run.diverged_at <= duration
    n = run.t.shape[0]
    assert 1 <= n < round(duration / 1.25e-3)
    # the arrays stop at the last control step before the divergence
    assert run.t[-1] < run.diverged_at <= run.t[-1] + 1.25e-3 + 1e-12
    for name in ("t", "q", "dq", "q_des", "dq_des", "tau", "q_meas", "dq_meas", "sliding"):
        arr = getattr(run, name)
        assert arr.shape[0] == n, name
        assert np.all(np.isfinite(arr)), name
    for key in tg.METRIC_KEYS:
        m = run.metrics[key]
        assert m.shape == (2,) and np.all(np.isinf(m)) and not np.any(np.isnan(m)), key
    assert run.metrics["diverged"] is True


def test_batch_divergence_stops_only_that_arm():
    n = 2400  # 3 s; the NSMC arm diverges near 2.2 s
    ctrls = ["nsmc", "ncsmc", "smc"]
    sim = tg.BatchSimulator(ctrls, BARE_HALL, parallel=False)
    sim.reset()
    rec, done = sim.step(n)
    np.testing.assert_array_equal(sim.diverged, [True, False, False])
    assert 0 < done[0] < n and done[1] == n and done[2] == n
    assert np.all(np.isfinite(rec[0, :done[0]]))
    assert np.all(np.isnan(rec[0, done[0]:]))
    for i in (1, 2):  # the other arms are exactly what they are alone
        alone, _ = _run(ctrls[i], BARE_HALL, n)
        np.testing.assert_array_equal(rec[i], alone)
    # a diverged arm takes no further steps; its clock stops
    t_stop = sim.time[0]
    rec2, done2 = sim.step(10)
    np.testing.assert_array_equal(done2, [0, 10, 10])
    assert np.all(np.isnan(rec2[0])) and np.all(np.isfinite(rec2[1:]))
    assert sim.time[0] == t_stop


# --- 7. the pure-Python path --------------------------------------------------------------------

_PURE = """
import json, sys
import twolink_gym as tg
from twolink_gym import _kernel
assert not hasattr(_kernel.run_serial, "py_func"), "the kernel was compiled"
run = tg.simulate("ncsmc", scenario="paper", duration=0.05)
json.dump({"tau": run.tau.tolist(), "q": run.q.tolist()}, open(sys.argv[1], "w"))
"""


def test_pure_python_path_matches_compiled(tmp_path):
    """``NUMBA_DISABLE_JIT=1`` runs the same functions as plain Python (about 1000x slower).

    The compiled plant step may fuse a*b+c into one multiply-add (``fastmath={"contract"}``,
    twolink_gym.jit), plain Python rounds twice, so the two differ in the last bits (observed on
    numba 0.68 / x86-64: about 1e-15); the controller and the sensing are not fused. The test
    asks 1e-9 N m and 1e-12 rad.
    """
    out = tmp_path / "pure.json"
    env = {**os.environ, "NUMBA_DISABLE_JIT": "1"}
    subprocess.run([sys.executable, "-c", _PURE, str(out)], env=env, check=True, timeout=120)
    pure = json.loads(out.read_text())
    run = tg.simulate("ncsmc", scenario="paper", duration=0.05)
    tau, q = np.array(pure["tau"]), np.array(pure["q"])
    assert tau.shape == run.tau.shape == (40, 2)
    assert np.max(np.abs(run.tau)) > 1.0
    np.testing.assert_allclose(tau, run.tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(q, run.q, rtol=0, atol=1e-12)
