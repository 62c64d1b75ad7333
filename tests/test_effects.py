"""The loop's effects (docs/model.md, "The loop's effects"): each against its analytic or
independent expectation, the SIMD kernel against the scalar one, batch independence, and every
effect off giving the code before them bit for bit (``data/effects_off.json``)."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
from scipy import integrate, stats

import twolink_gym as tg
from agents.vec_env import make_sb3_vec_env
from tuning import Ensemble, ObjectiveConfig
from tuning.objective import Objective
from twolink_gym import _kernel as K
from twolink_gym import _scalar_kernel as S
from twolink_gym import layout as L
from twolink_gym.effects import hash32, normal_pair, stream_key
from twolink_gym.errors import InputError
from twolink_gym.riglog import log_from_rollout, read_log, write_log

OFF_REFERENCE = Path(__file__).parent / "data" / "effects_off.json"

# a bit of everything, for the tests that compare paths
ALL_ON = {"timing": {"delay_us": 1500},
          "sensing": {"angle_noise": 5e-4, "speed_noise": (0.05, 0.02)},
          "actuator": {"time_constant": (0.002, 0.004), "response_factor": 0.7,
                       "torque_noise": (0.5, 0.2), "ripple_amplitude": (0.3, 0.1),
                       "ripple_harmonic": 6.0, "ripple_phase": 0.4},
          "perturbation": {"times": [0.1, 0.3], "durations": [0.02, 0.0333],
                           "sizes": [[4.0, 0.0], -2.5]}}


def _scen(base="paper", **changes):
    return tg.get_scenario(base).replace(name="effects", **changes)


def _step_response(scen, n, residual=(1.0, 1.0)):
    """Passive controller, a constant residual from t = 0: the command is that constant."""
    sim = tg.BatchSimulator("passive", scen, n_arms=1, parallel=False)
    sim.reset()
    sim.set_residual(np.array([residual]))
    rec, _ = sim.step(n)
    return rec[0]


# --- the scenario fields ------------------------------------------------------------------------


def test_every_effect_is_off_by_default_and_explicit_zeros_are_the_same_world():
    paper = tg.get_scenario("paper")
    assert not paper.has_effects and not tg.get_scenario("uncertain").realize(3).has_effects
    zeros = _scen(timing={"delay_us": 0}, sensing={"angle_noise": 0.0, "speed_noise": 0.0},
                  actuator={"time_constant": 0.0, "response_factor": 1.0, "torque_noise": 0.0,
                            "ripple_amplitude": 0.0},
                  perturbation={"times": [], "durations": [], "sizes": []})
    assert not zeros.has_effects
    np.testing.assert_array_equal(zeros.plant_row(), paper.plant_row())
    assert _scen(**{k: v for k, v in ALL_ON.items() if k == "timing"}).has_effects


@pytest.mark.parametrize("changes, message", [
    ({"timing": {"delay_us": 100}}, "delay_us (100) must be a whole multiple"),
    ({"timing": {"delay_us": -250}}, "delay_us must be an integer >= 0"),
    ({"timing": {"delay_us": 2.5}}, "delay_us must be an integer"),
    ({"actuator": {"response_factor": 0.0}}, "response_factor must be"),
    ({"actuator": {"response_factor": 1.5}}, "response_factor must be"),
    ({"actuator": {"time_constant": -1e-3}}, "time_constant must be"),
    ({"actuator": {"torque_noise": (0.1, -0.1)}}, "torque_noise[1] must be"),
    ({"sensing": {"angle_noise": -1.0}}, "angle_noise must be"),
    ({"sensing": {"speed_noise": math.nan}}, "speed_noise must be"),
    ({"actuator": {"ripple_harmonic": -6}}, "ripple_harmonic must be"),
    ({"perturbation": {"times": [0.1], "durations": [], "sizes": [1.0]}},
     "durations must have one entry per pulse"),
    ({"perturbation": {"times": [0.1], "durations": [0.0], "sizes": [1.0]}},
     "durations[0] must be"),
    ({"perturbation": {"times": [-0.1], "durations": [0.1], "sizes": [1.0]}},
     "times[0] must be"),
    ({"perturbation": {"times": [0.1] * 9, "durations": [0.1] * 9, "sizes": [1.0] * 9}},
     "at most 8 pulses"),
    ({"perturbation": {"times": 0.1, "durations": [0.1], "sizes": [1.0]}},
     "times must be a list"),
])
def test_bad_values_raise_input_error_naming_the_field(changes, message):
    with pytest.raises(InputError) as exc:
        _scen(**changes)
    assert message in str(exc.value)


def test_a_toml_scenario_with_every_effect_round_trips(tmp_path):
    scen = _scen(**ALL_ON)
    path = tmp_path / "fx.toml"
    scen.save(path)
    back = tg.Scenario.load(path)
    assert back == scen
    np.testing.assert_array_equal(back.plant_row(), scen.plant_row())
    text = ('extends = "paper"\n[timing]\ndelay_us = 2500\n[perturbation]\ntimes = [1.0]\n'
            'durations = [0.1]\nsizes = [[5.0, -1.0]]\n')
    loaded = tg.Scenario.loads(text)
    assert loaded.timing.delay_us == 2500 and loaded.perturbation.sizes == ((5.0, -1.0),)
    with pytest.raises(InputError, match=r"timing.delay_us \(10\) must be a whole multiple"):
        tg.Scenario.loads('extends = "paper"\n[timing]\ndelay_us = 10\n')


# --- off: the code before the effects, bit for bit -----------------------------------------------


def _digest(a):
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def test_with_every_effect_off_the_kernels_give_the_recorded_bits():
    """The digests in data/effects_off.json were computed by the code before the effects
    (data/record_effects_off.py); both kernels (the current loop's scalar one too)."""
    ref = json.loads(OFF_REFERENCE.read_text())
    scenarios = {n: tg.get_scenario(n) for n in ("ideal", "paper", "uncertain")}
    scenarios["current_loop"] = tg.get_scenario("uncertain").replace(
        name="current_loop", actuator={"current_loop": True})
    assert len(ref["runs"]) == len(scenarios) * len(tg.CONTROLLERS)
    for sname, scen in scenarios.items():
        for ctrl in sorted(tg.CONTROLLERS):
            sim = tg.BatchSimulator(ctrl, scen, n_arms=2, seeds=[0, 1], parallel=False)
            sim.reset()
            rec, _ = sim.step(int(round(2.0 / sim.control_period)), record=True)
            want = ref["runs"][f"{sname}/{ctrl}"]
            assert _digest(rec[:, :, :17]) == want["record"], f"{sname}/{ctrl}"
            assert _digest(sim.x[:, :4]) == want["x"], f"{sname}/{ctrl}"
            assert _digest(sim.status.astype(np.float64)) == want["status"]
            ok = np.isfinite(rec[:, :, L.R_TAU])  # effects off: applied = commanded
            np.testing.assert_array_equal(rec[:, :, L.R_TAUA][ok], rec[:, :, L.R_TAU][ok])


def test_an_arm_without_effects_is_unchanged_beside_arms_with_them():
    """A block with effects takes the effects' path: an arm with none there is bit for bit
    the arm alone on the path without them."""
    scen = [tg.get_scenario("uncertain"), _scen("uncertain", **ALL_ON)] * 3
    big = tg.BatchSimulator("ncsmc", scen, seeds=[0, 1, 2, 3, 4, 5], parallel=False)
    big.reset()
    rec, _ = big.step(400)
    for i in (0, 2, 4):
        one = tg.BatchSimulator("ncsmc", "uncertain", n_arms=1, seeds=[i], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(400)[0][0], err_msg=f"arm {i}")


# --- the delay -------------------------------------------------------------------------------


@pytest.mark.parametrize("delay_us", [1250, 2500, 3750, 500, 1500])
def test_the_delay_shifts_the_applied_torque_by_exactly_delay_us(delay_us):
    """In closed loop (NCSMC): the plant gets, over a step's first tick, the command of
    ceil(delay / control period) steps before; zero before the first command arrives."""
    rec = tg.BatchSimulator("ncsmc", _scen(timing={"delay_us": delay_us}), n_arms=1,
                            parallel=False)
    rec.reset()
    r = rec.step(400)[0][0]
    shift = -(-delay_us // 1250)
    np.testing.assert_array_equal(r[shift:, L.R_TAUA:L.R_TAUA + 2],
                                  r[:-shift, L.R_TAU:L.R_TAU + 2])
    np.testing.assert_array_equal(r[:shift, L.R_TAUA:L.R_TAUA + 2], 0.0)
    assert np.ptp(r[:, L.R_TAU]) > 1.0  # the command moves: the shift is seen


def _ivp_final_state(scen, tau, delay, t_end):
    """The arm of ``scen`` from rest at q0 under zero torque until ``delay`` and ``tau`` after,
    integrated by scipy (DOP853), independent of the kernel's RK4 and its tick grid."""
    arm = scen.arm

    def f(_t, x, u):
        ddq = tg.dynamics.forward_dynamics(x[:2], x[2:], u, arm)
        return np.concatenate([x[2:], ddq])

    x0 = np.array([*Q0, 0.0, 0.0])
    first = integrate.solve_ivp(f, (0.0, delay), x0, args=(np.zeros(2),), method="DOP853",
                                rtol=1e-12, atol=1e-12)
    second = integrate.solve_ivp(f, (delay, t_end), first.y[:, -1], args=(np.asarray(tau),),
                                 method="DOP853", rtol=1e-12, atol=1e-12)
    return second.y[:, -1]


Q0 = (0.3, 0.5)


def test_the_delay_against_independent_physics():
    """The ideal arm without gravity, a torque step commanded at t = 0 and delayed by 3 plant
    ticks (750 us: not a whole control period): the kernel's final state matches an ODE solver
    told that the torque starts at 750 us, and not one told 500 or 1000 us."""
    tau = (0.2, -0.1)
    base = tg.get_scenario("ideal").replace(arm={"g": 0.0})
    scen = base.replace(timing={"delay_us": 750})
    sim = tg.BatchSimulator("passive", scen, n_arms=1, parallel=False)
    sim.reset(q0=Q0, dq0=(0.0, 0.0))
    sim.set_residual(np.array([tau]))
    sim.step(80)  # 0.1 s
    assert not sim.diverged[0]
    x = np.concatenate([sim.q[0], sim.dq[0]])
    err = np.max(np.abs(x - _ivp_final_state(base, tau, 750e-6, 0.1)))
    assert err < 1e-8
    for wrong in (500e-6, 1000e-6):  # one tick early or late is far outside that
        assert np.max(np.abs(x - _ivp_final_state(base, tau, wrong, 0.1))) > 100 * err + 1e-7


def test_simulate_log_keeps_the_torque_as_commanded(tmp_path):
    run = tg.simulate("ncsmc", scenario=_scen(timing={"delay_us": 2500}), duration=2.5)
    assert not np.array_equal(run.tau, run.tau_applied)
    path = write_log(tmp_path / "log.csv", log_from_rollout(run))
    np.testing.assert_array_equal(read_log(path).tau, run.tau)


# --- noise ---------------------------------------------------------------------------------


def test_the_counter_based_generator_is_a_pure_function_of_its_inputs():
    k0, k1 = stream_key(7)
    assert (k0, k1) == stream_key(7) and (k0, k1) != stream_key(8)
    assert 0 <= k0 < 2**32 and 0 <= k1 < 2**32
    assert hash32(0) != hash32(1) and hash32(2**32 - 1) < 2**32
    a = normal_pair(k0, k1, 12345, 0)
    assert a == normal_pair(float(k0), float(k1), 12345.0, 0)  # as the kernels call it
    assert a != normal_pair(k0, k1, 12346, 0) and a != normal_pair(k0, k1, 12345, 1)
    assert a != normal_pair(*stream_key(8), 12345, 0)


def test_the_normals_are_standard_and_independent():
    """50 000 pairs: mean, standard deviation, lag-1 and cross correlations within 5 sigma of
    their sampling error, and a Kolmogorov-Smirnov test against N(0, 1)."""
    n = 50_000
    k = stream_key(3)
    z = np.array([normal_pair(*k, c, 2) for c in range(n)])
    w = np.array([normal_pair(*k, c, 1)[0] for c in range(n)])
    se = 5.0 / math.sqrt(n)
    for col in (z[:, 0], z[:, 1], w):
        assert abs(col.mean()) < se
        assert abs(col.std() - 1.0) < 5.0 / math.sqrt(2 * n)
        assert abs(np.corrcoef(col[1:], col[:-1])[0, 1]) < se
        assert stats.kstest(col, "norm").pvalue > 1e-4
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < se
    assert abs(np.corrcoef(z[:, 0], w)[0, 1]) < se


SIGMA_Q, SIGMA_V, SIGMA_T = 1e-3, 0.02, 0.4


def _noisy_run(seed=0, n=8000):
    scen = _scen("paper", sensing={"mode": "exact", "angle_noise": SIGMA_Q,
                                   "speed_noise": SIGMA_V},
                 actuator={"torque_noise": SIGMA_T})
    sim = tg.BatchSimulator("ncsmc", scen, n_arms=1, seeds=[seed], parallel=False)
    sim.reset()
    return sim.step(n)[0][0]


@pytest.mark.parametrize("which", ["angle", "speed", "torque"])
def test_white_noise_has_the_asked_standard_deviation(which):
    """Exact sensing: the controller reads the true state plus the noise (from the first
    sample on); the applied torque is the command plus the torque noise. 8000 samples: the
    sample deviation within 5 of its standard errors (sigma / sqrt(2 n)), white at lag 1."""
    r = _noisy_run()[1:]
    col, sigma = {"angle": (L.R_QM, SIGMA_Q), "speed": (L.R_DQM, SIGMA_V),
                  "torque": (L.R_TAUA, SIGMA_T)}[which]
    ref = {"angle": L.R_Q, "speed": L.R_DQ, "torque": L.R_TAU}[which]
    noise = r[:, col:col + 2] - r[:, ref:ref + 2]
    n = noise.shape[0]
    for j in range(2):
        e = noise[:, j]
        assert abs(e.std() / sigma - 1.0) < 5.0 / math.sqrt(2 * n), (which, j, e.std())
        assert abs(e.mean()) < 5.0 * sigma / math.sqrt(n)
        assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 5.0 / math.sqrt(n)


def test_noise_is_seeded_same_seed_same_bits_other_seed_differs():
    a, b, c = _noisy_run(0, 400), _noisy_run(0, 400), _noisy_run(1, 400)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[1:, L.R_QM], c[1:, L.R_QM])


def test_angle_noise_enters_before_the_hall_quantisation():
    """Hall sensing: the sensed angle stays on the quantisation grid, and noise well below one
    quantum still moves it (it jitters the edges)."""
    scen = _scen(sensing={"angle_noise": 2e-4})
    res = scen.hall_resolution
    r = tg.BatchSimulator("ncsmc", scen, n_arms=1, parallel=False)
    r.reset()
    noisy = r.step(800)[0][0]
    clean = tg.simulate("ncsmc", scenario="paper", duration=1.0)
    steps = noisy[:, L.R_QM:L.R_QM + 2] / res
    np.testing.assert_allclose(steps, np.round(steps), atol=1e-6)
    assert not np.array_equal(noisy[:, L.R_QM], clean.q_meas[:, 0])


# --- the actuator's response ------------------------------------------------------------------


def test_the_lag_step_response_is_one_minus_exp():
    """A unit command from t = 0 through T = 4 ms: over each step's first plant tick the plant
    gets the mean of 1 - exp(-t/T) over that tick (integrated here by quadrature)."""
    T, h = 4e-3, 250e-6
    r = _step_response(_scen(actuator={"time_constant": (T, 2 * T)}), 40)
    for j, tj in enumerate((T, 2 * T)):
        t0 = np.arange(40) * 1250e-6
        want = [integrate.quad(lambda t, tj=tj: 1.0 - math.exp(-t / tj), a, a + h)[0] / h
                for a in t0]
        np.testing.assert_allclose(r[:, L.R_TAUA + j], want, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(r[:, L.R_TAU], 1.0)


def test_the_response_factor_is_geometric():
    r = _step_response(_scen(actuator={"response_factor": (0.3, 1.0)}), 30)
    k = np.arange(30)
    np.testing.assert_allclose(r[:, L.R_TAUA], 1.0 - 0.7 ** (k + 1), rtol=0, atol=1e-14)
    np.testing.assert_array_equal(r[:, L.R_TAUA + 1], 1.0)


def test_ripple_is_periodic_in_the_motor_angle():
    """Cogging A sin(n N q + phi): against numpy's sine of the recorded true angle, and one
    period of the motor angle (2 pi / n) apart the same torque."""
    A, n, phi = 0.3, 6.0, 0.4
    scen = _scen(actuator={"ripple_amplitude": A, "ripple_harmonic": n, "ripple_phase": phi})
    sim = tg.BatchSimulator("ncsmc", scen, n_arms=1, parallel=False)
    sim.reset()
    r = sim.step(800)[0][0]
    rip = r[:, L.R_TAUA:L.R_TAUA + 2] - r[:, L.R_TAU:L.R_TAU + 2]
    N = scen.actuator.gear_ratio
    np.testing.assert_allclose(rip, A * np.sin(n * N * r[:, L.R_Q:L.R_Q + 2] + phi), atol=1e-9)
    period = 2 * np.pi / (n * N)  # joint angle of one ripple period
    q = r[:, L.R_Q]
    np.testing.assert_allclose(A * np.sin(n * N * (q + period) + phi), rip[:, 0], atol=1e-9)
    assert np.ptp(q) > 10 * period and np.ptp(rip[:, 0]) > 1.9 * A  # many periods seen


def test_a_pulse_delivers_its_impulse():
    """Plant step = control period (ideal arm): the torque sums to size x duration although
    the pulse starts and ends off the grid; from rest without gravity a short pulse leaves
    dq = M(q0)^-1 J to first order in its duration."""
    t0, dur, size = 0.01013, 0.0203, (3.0, -2.0)
    base = tg.get_scenario("ideal").replace(arm={"g": 0.0}, timing={"plant_step_us": 1250})
    scen = base.replace(perturbation={"times": [t0], "durations": [dur], "sizes": [size]})
    r = _step_response(scen, 40, residual=(0.0, 0.0))
    np.testing.assert_allclose((r[:, L.R_TAUA:L.R_TAUA + 2] * 1250e-6).sum(axis=0),
                               np.array(size) * dur, rtol=1e-12)
    short = tg.get_scenario("ideal").replace(arm={"g": 0.0}, perturbation={
        "times": [0.0], "durations": [1e-4], "sizes": [size]})
    sim = tg.BatchSimulator("passive", short, n_arms=1, parallel=False)
    sim.reset(q0=Q0, dq0=(0.0, 0.0))
    sim.step(1)
    M = tg.dynamics.mass_matrix(np.array(Q0), short.arm)
    np.testing.assert_allclose(sim.dq[0], np.linalg.solve(M, np.array(size) * 1e-4),
                               rtol=1e-3)


# --- the kernels: SIMD = scalar, and independent of the batch --------------------------------


def _both_kernels(scen, ctrl, n_steps, residual=None, n_arms=3):
    a = tg.BatchSimulator(ctrl, scen, n_arms=n_arms, seeds=list(range(n_arms)), parallel=False)
    b = tg.BatchSimulator(ctrl, scen, n_arms=n_arms, seeds=list(range(n_arms)), parallel=False)
    a.reset()
    b.reset()
    if residual is not None:
        a.set_residual(residual)
        b.set_residual(residual)
    ra = np.full((n_arms, n_steps, L.N_REC), np.nan)
    rb = np.full_like(ra, np.nan)
    K.run_serial(n_steps, a.plant, a.model, a.cid, a.cparams, a.tkind, a.tparams, a.fcfg,
                 a.icfg, a.x, a.sens, a.cstate, a.tick, a.status, a.residual, a.fx, ra,
                 L.REC_FULL, a._done)
    S.run_serial(n_steps, b.plant, b.model, b.cid, b.cparams, b.tkind, b.tparams, b.fcfg,
                 b.icfg, b.x, b.sens, b.cstate, b.tick, b.status, b.residual, b.fx, rb,
                 L.REC_FULL, b._done)
    return ra, rb, a, b


@pytest.mark.parametrize("effect", [
    {"timing": {"delay_us": 1500}}, {"actuator": {"time_constant": 0.003}},
    {"actuator": {"response_factor": 0.4}}, {"actuator": {"torque_noise": 0.5}},
    {"perturbation": {"times": [0.05], "durations": [0.0101], "sizes": [[2.0, -1.0]]}},
    ALL_ON])
def test_simd_equals_scalar_on_the_applied_torque_exactly(effect):
    """Passive controller, a constant command: the effects on the torque do not depend on the
    state (except ripple), so both kernels give the same bits; the states agree within the
    1e-9 rad the kernels agree in (trig polynomials and FMA in the SIMD plant)."""
    scen = _scen(**effect) if effect is not ALL_ON else _scen(**{
        k: v for k, v in ALL_ON.items() if k != "sensing"} | {
        "actuator": ALL_ON["actuator"] | {"ripple_amplitude": 0.0}})
    res = np.array([[1.0, -0.5], [2.0, 0.3], [-1.0, 1.0]])
    ra, rb, a, b = _both_kernels(scen, "passive", 200, res)
    np.testing.assert_array_equal(ra[:, :, L.R_TAUA:], rb[:, :, L.R_TAUA:])
    np.testing.assert_array_equal(a.fx, b.fx)
    assert np.max(np.abs(ra[:, :, L.R_Q:L.R_Q + 2] - rb[:, :, L.R_Q:L.R_Q + 2])) < 1e-9


@pytest.mark.parametrize("effect", ["sensing", "ripple", "all"])
def test_simd_equals_scalar_in_closed_loop_with_noise_and_ripple(effect):
    """NCSMC on paper: the noise draws are the same in both kernels (the same function of
    seed, tick and channel); the runs agree within the kernels' 1e-9 rad."""
    changes = {"sensing": {"sensing": ALL_ON["sensing"]},
               "ripple": {"actuator": {"ripple_amplitude": 0.3, "ripple_harmonic": 6.0}},
               "all": ALL_ON}[effect]
    ra, rb, _, _ = _both_kernels(_scen(**changes), "ncsmc", 400)
    assert np.isfinite(ra).all() and np.isfinite(rb).all()
    assert np.max(np.abs(ra[:, :, L.R_Q:L.R_Q + 2] - rb[:, :, L.R_Q:L.R_Q + 2])) < 1e-9
    assert np.max(np.abs(ra[:, :, L.R_QM:L.R_QM + 2] - rb[:, :, L.R_QM:L.R_QM + 2])) < 1e-9


def test_the_current_loop_path_takes_the_delay_too():
    scen = _scen(actuator={"current_loop": True}, timing={"delay_us": 2500})
    sim = tg.BatchSimulator("ncsmc", scen, n_arms=1, parallel=False)
    sim.reset()
    r = sim.step(300)[0][0]
    np.testing.assert_array_equal(r[2:, L.R_TAUA:L.R_TAUA + 2], r[:-2, L.R_TAU:L.R_TAU + 2])
    plain = tg.simulate("ncsmc", scenario=_scen(actuator={"current_loop": True}),
                        duration=300 * 1.25e-3)
    assert not np.array_equal(r[:, L.R_Q], plain.q[:, 0])


@pytest.mark.parametrize("parallel", [False, True])
def test_a_batch_of_worlds_equals_each_world_alone_with_every_effect_on(parallel):
    """40 arms (a block of 32 and a remainder of 8), every effect on, on uncertain's worlds:
    each arm's record is bit for bit that of its world run alone; a world's noise depends on
    its seed only."""
    scen = _scen("uncertain", **ALL_ON)
    seeds = [9001 + 3 * i for i in range(40)]
    big = tg.BatchSimulator("ncsmc", scen, n_arms=40, seeds=seeds, parallel=parallel)
    big.reset()
    rec, _ = big.step(300)
    for i in (0, 1, 17, 31, 32, 39):
        one = tg.BatchSimulator("ncsmc", scen, n_arms=1, seeds=[seeds[i]], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(300)[0][0], err_msg=f"arm {i}")


def test_arms_reset_at_other_ticks_keep_their_effects_exact():
    scen = _scen("uncertain", **ALL_ON)
    sim = tg.BatchSimulator("ncsmc", scen, n_arms=4, seeds=[0, 1, 2, 3], parallel=False)
    sim.reset()
    sim.step(3)
    sim.reset(arms=[1, 3])
    rec, _ = sim.step(200)
    for i in (1, 3):
        one = tg.BatchSimulator("ncsmc", scen, n_arms=1, seeds=[i], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(200)[0][0], err_msg=f"arm {i}")


def _mixed_block(ctrl):
    """Nine arms in one block, each with its own delay (none to four control periods, some
    not a whole number of them), response, lag, noise and pulses (none, one, three)."""
    delays = [0, 250, 1250, 1500, 2500, 3750, 5000, 0, 1000]
    pulses = [None, {"times": [0.05], "durations": [0.01], "sizes": [[3.0, -1.0]]}, None,
              {"times": [0.02, 0.06, 0.1], "durations": [0.004, 0.01, 0.0333],
               "sizes": [[2.0, 0.0], [0.0, -2.0], 1.5]}]
    sim = tg.BatchSimulator(ctrl, "paper", n_arms=len(delays), seeds=list(range(9)),
                            parallel=False)
    worlds = []
    for i, d in enumerate(delays):
        changes = {"timing": {"delay_us": d}}
        if i % 2:
            changes["actuator"] = {"response_factor": 0.6, "time_constant": 0.002 * i,
                                   "torque_noise": 0.1 * i}
        if i % 3 == 0:
            changes["sensing"] = {"angle_noise": 2e-4 * (i + 1), "speed_noise": 0.01}
        if pulses[i % 4] is not None:
            changes["perturbation"] = pulses[i % 4]
        worlds.append(_scen(**changes))
        sim.set_world([i], scenarios=worlds[-1], seeds=i)
    return sim, worlds


def test_a_block_of_arms_with_different_delays_and_pulses_equals_each_alone_in_chunks():
    """Rings of different lengths (and arms without a delay) share a block; stepped in
    chunks of 7 control steps (the ring leaves and re-enters the block each time) and with
    two arms reset at other ticks, each arm's record equals its world run alone."""
    sim, worlds = _mixed_block("ncsmc")
    sim.reset()
    chunks = [sim.step(7)[0] for _ in range(30)]
    rec = np.concatenate(chunks, axis=1)
    for i, world in enumerate(worlds):
        one = tg.BatchSimulator("ncsmc", world, n_arms=1, seeds=[i], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(210)[0][0], err_msg=f"arm {i}")
    sim.reset(arms=[2, 5])
    rec = np.concatenate([sim.step(11)[0] for _ in range(10)], axis=1)
    for i in (2, 5):
        one = tg.BatchSimulator("ncsmc", worlds[i], n_arms=1, seeds=[i], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(110)[0][0], err_msg=f"arm {i}")


def test_simd_equals_scalar_with_different_delays_and_pulses_in_one_block():
    """The same mixed block in both kernels (passive, constant commands): the applied torque
    and the effects' state (lag, response, rings) bit for bit."""
    a, _ = _mixed_block("passive")
    b, _ = _mixed_block("passive")
    res = np.linspace(-2.0, 2.0, 18).reshape(9, 2)
    n = 160
    ra = np.full((9, n, L.N_REC), np.nan)
    rb = np.full_like(ra, np.nan)
    for sim, kernel, r in ((a, K, ra), (b, S, rb)):
        sim.reset()
        sim.set_residual(res)
        kernel.run_serial(n, sim.plant, sim.model, sim.cid, sim.cparams, sim.tkind, sim.tparams,
                          sim.fcfg, sim.icfg, sim.x, sim.sens, sim.cstate, sim.tick, sim.status,
                          sim.residual, sim.fx, r, L.REC_FULL, sim._done)
    np.testing.assert_array_equal(ra[:, :, L.R_TAUA:], rb[:, :, L.R_TAUA:])
    np.testing.assert_array_equal(a.fx, b.fx)


def test_set_world_gives_a_longer_delay_its_ring():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=2, parallel=False)
    long = _scen(timing={"delay_us": 5000})
    sim.set_world([1], scenarios=long, seeds=4)
    sim.reset()
    rec, _ = sim.step(100)
    one = tg.BatchSimulator("ncsmc", long, n_arms=1, seeds=[4], parallel=False)
    one.reset()
    np.testing.assert_array_equal(rec[1], one.step(100)[0][0])


# --- the fields reach the kernel through every entry point -----------------------------------


DELAYED = {"timing": {"delay_us": 2500}}


def test_evaluate_takes_the_effects():
    plain = tg.evaluate("ncsmc", scenario="paper", duration=1.0)
    late = tg.evaluate("ncsmc", scenario=_scen(**DELAYED), duration=1.0)
    one = tg.simulate("ncsmc", scenario=_scen(**DELAYED), duration=1.0)
    assert late.metrics["tv_rate"][0, 0, 0] != plain.metrics["tv_rate"][0, 0, 0]
    np.testing.assert_array_equal(late.metrics["rms_error"][0, 0], one.metrics["rms_error"])


def test_the_envs_take_the_effects():
    obs = []
    for scen in ("paper", _scen(**DELAYED)):
        env = gym.make("twolink_gym/Residual-v0", scenario=scen)
        env.reset(seed=0, options={"scenario_seed": 0})
        for _ in range(5):
            o, *_ = env.step(np.zeros(2, dtype=np.float32))
        obs.append(o)
        env.close()
    assert not np.array_equal(obs[0], obs[1])


def test_tune_takes_the_effects(tmp_path):
    path = tmp_path / "late.toml"
    _scen(**DELAYED).save(path)
    scores = []
    for s in ("paper", str(path)):
        obj = Objective("ncsmc", Ensemble(scenarios=(s,), n_seeds=1, holdout_seeds=1,
                                          duration=1.0), ObjectiveConfig())
        scores.append(obj.score([tg.Gains()])[0].tv_rate)
    assert np.all(np.isfinite(scores[0])) and not np.array_equal(scores[0], scores[1])


def test_train_takes_the_effects(tmp_path):
    """Training builds its environments with make_sb3_vec_env(**env_kwargs)."""
    path = tmp_path / "late.toml"
    _scen(**DELAYED).save(path)
    obs = []
    for s in ("paper", str(path)):
        venv = make_sb3_vec_env("twolink_gym/Residual-v0", 1, seed=0, scenario=s)
        try:
            venv.reset()
            for _ in range(5):
                o, *_ = venv.step(np.zeros((1, 2), dtype=np.float32))
            obs.append(o)
        finally:
            venv.close()
    assert not np.array_equal(obs[0], obs[1])
