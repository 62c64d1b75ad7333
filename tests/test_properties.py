"""Property-based tests: finite or flagged, evaluate == simulate, envs.

Each property is checked with hypothesis on a small, *derandomised* set of examples (the same
examples on every run and on CI; no example database), ``deadline=None`` (the first call of a
test may load numba's cache).

Property (test, examples per run):

1. ``simulate``, for any controller of ``CONTROLLERS``, any gains inside the documented ranges
   (``gain_ranges``: ``c / r .. c r`` per joint, bounds included), any seed >= 0, ``paper`` or
   ``uncertain``, any trajectory, 0.5-2 s, sometimes the NSMC options, a start off the
   reference and a metrics window: finite arrays and metrics, or flagged as lost with a reason
   and ``inf`` metrics, never NaN (``test_simulate_is_finite_or_flagged``, 60).
2. ``evaluate`` on a random batch (gain sets x seeds, block size, parallel or not): the same
   per member, and every member equal to ``simulate`` bit for bit (metrics, ``diverged``,
   reason) (``test_evaluate_is_finite_or_flagged_and_equals_simulate``, 25).
3. Envs under random action sequences (uniform, bang-bang on the bounds, corners held; large
   residual and torque scales, the unlimited ``ideal`` scenario, starts past the limits):
   finite observations inside the space, finite reward and parts, a finite hidden simulator
   state unless terminated (the observation's NaN-to-0 clip cannot hide one); a termination
   has a reason, a finite penalty <= 0 and ``inf`` metrics; a truncation finite metrics
   (``test_env_random_actions_finite_or_terminated``, 30).
   An episode whose action reproduces a fixed controller (zero residual, a held gains
   action, zero torque) equals ``simulate`` of it on the episode's world, bit for bit, lost
   arms included (``test_env_episode_with_a_held_baseline_action_equals_simulate``, 20).
4. The vector env equals N single envs step for step: random N, env, autoreset mode, seeds,
   settings and actions, episodes ended by divergence included
   (``test_vector_env_equals_single_envs``, 20).
5. ``simulate`` with any gains the validation accepts (1e-300 .. 1e308, far outside the
   documented ranges) on ``paper`` and the unlimited ``ideal``: finite or flagged, its arrays
   finite (``test_absurd_but_valid_gains_are_finite_or_flagged``, 40 + 2 explicit examples
   that failed before the kernel flagged a NaN torque command).
6. ``compute_metrics`` on finite signals of any magnitude: finite metrics with their
   invariants, a batch equal to its arms one by one bit for bit, or a ValueError naming the
   signal where float64 overflows, never NaN (``test_compute_metrics_is_finite_or_a_value_
   error``, 40).

Run time (`pytest -q tests/test_properties.py`, 2 cores, warm numba cache): 7-9 s alone, up to
19 s while other test runs shared the cores.
"""

from __future__ import annotations

import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from hypothesis import HealthCheck, event, example, given, settings
from hypothesis import strategies as st

import twolink_gym as tg
from twolink_gym.envs import ENV_ENTRY_POINTS as ENV_IDS
from twolink_gym.envs.gain_ranges import GAIN_RANGE_FACTORS, gain_ranges
from twolink_gym.envs.observation import OBS_CLIP
from twolink_gym.envs.reward import MAX_PENALTY, MAX_WEIGHT, MIN_REF

SETTINGS = dict(deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
CONTROLLER_NAMES = sorted(tg.CONTROLLERS)
SCENARIOS = ["paper", "uncertain"]
TRAJ = [None, *tg.TRAJECTORIES]
REASONS = set(tg.STATUS_REASONS.values())
PERIOD = 1.25e-3  # the control period of the built-in scenarios [s]


# --- strategies ---------------------------------------------------------------------------------


@st.composite
def gains_for(draw, controller: str):
    """A gain set of ``controller`` inside its documented ranges (None for ``passive``).

    Each tuned gain g = c r^a per joint, a in [-1, 1] (hypothesis favours the bounds), as the
    Gains-v0 action maps it (twolink_gym/envs/gain_ranges.py, docs/envs.md).
    """
    if controller not in GAIN_RANGE_FACTORS:
        assert tg.CONTROLLERS[controller].gains_type is None  # every gain set has its ranges
        return None
    gt = tg.CONTROLLERS[controller].gains_type
    a = st.floats(-1.0, 1.0, allow_nan=False)
    changes = {}
    for r in gain_ranges(controller):
        a1, a2 = draw(a), draw(a)
        changes[r.name] = (r.center * r.factor ** a1, r.center * r.factor ** a2)
    return gt().replace(**changes)


def _pair(bound: float):
    return st.tuples(st.floats(-bound, bound), st.floats(-bound, bound))


@st.composite
def run_case(draw):
    """Keyword arguments of ``simulate``: controller, gains, scenario, seed, duration, and
    sometimes a trajectory, the NSMC options, a start off the reference (up to 4 rad, 12 rad/s:
    past the scenario's limits) and a metrics window."""
    controller = draw(st.sampled_from(CONTROLLER_NAMES))
    duration = draw(st.floats(0.5, 2.0))
    case = dict(controller=controller, gains=draw(gains_for(controller)),
                scenario=draw(st.sampled_from(SCENARIOS)),
                seed=draw(st.integers(min_value=0, max_value=2**63 - 1)),
                duration=duration, trajectory=draw(st.sampled_from(TRAJ)),
                q0=draw(st.none() | _pair(4.0)), dq0=draw(st.none() | _pair(12.0)),
                t_start=draw(st.sampled_from([0.0, 0.1, duration / 2])))
    if controller in ("nsmc", "ncsmc"):
        case["alpha"] = draw(st.sampled_from([1.0, 0.5]) | st.floats(0.05, 1.0))
        case["switch_on"] = draw(st.sampled_from(["error", "surface"]))
    return case


SEEDS = st.integers(min_value=0, max_value=2**32)


# --- checks ---------------------------------------------------------------------------------------


def _check_metrics(m: dict, diverged: bool) -> None:
    assert m["diverged"] is bool(diverged)
    for k in tg.METRIC_KEYS:
        v = np.asarray(m[k], dtype=np.float64)
        assert not np.isnan(v).any(), k  # NaN never, flagged or not
        if diverged:
            assert np.isinf(v).all(), k
        else:
            assert np.isfinite(v).all(), k
    assert math.isfinite(m["duration"]) and math.isfinite(m["t_start"])


def _check_rollout(run: tg.Rollout, duration: float) -> None:
    arrays = ("t", "q", "dq", "q_des", "dq_des", "tau", "q_meas", "dq_meas", "sliding")
    for name in arrays:  # the arrays stop before a divergence: finite either way
        assert np.isfinite(getattr(run, name)).all(), name
    n_full = int(round(duration / PERIOD))
    if run.diverged:
        assert run.diverged_reason in REASONS
        assert run.diverged_at is not None and 0.0 <= run.diverged_at <= duration + 1e-9
        assert run.t.shape[0] <= n_full
        if run.t.size:  # it stopped within the control period after its last row
            assert run.t[-1] < run.diverged_at <= run.t[-1] + PERIOD + 1e-12
    else:
        assert run.diverged_reason is None and run.diverged_at is None
        assert run.t.shape[0] == n_full
    _check_metrics(run.metrics, run.diverged)


# --- simulate and evaluate ------------------------------------------------------------------------


@settings(max_examples=60, **SETTINGS)
@given(case=run_case())
def test_simulate_is_finite_or_flagged(case):
    run = tg.simulate(**case)
    _check_rollout(run, case["duration"])
    event(f"diverged: {run.diverged_reason}")


@settings(max_examples=25, **SETTINGS)
@given(data=st.data())
def test_evaluate_is_finite_or_flagged_and_equals_simulate(data):
    controller = data.draw(st.sampled_from(CONTROLLER_NAMES), "controller")
    n_gains = data.draw(st.integers(1, 3), "n_gains")
    gains = [data.draw(gains_for(controller), f"gains[{b}]") for b in range(n_gains)]
    seeds = data.draw(st.lists(SEEDS, min_size=1, max_size=3), "seeds")
    scenario = data.draw(st.sampled_from(SCENARIOS), "scenario")
    duration = data.draw(st.floats(0.5, 1.5), "duration")
    trajectory = data.draw(st.sampled_from(TRAJ), "trajectory")
    block = data.draw(st.integers(1, n_gains * len(seeds)), "block")
    parallel = data.draw(st.booleans(), "parallel")
    start = dict(q0=data.draw(st.none() | _pair(4.0), "q0"),
                 dq0=data.draw(st.none() | _pair(12.0), "dq0"),
                 t_start=data.draw(st.sampled_from([0.0, duration / 2]), "t_start"))
    ctrl = controller
    if controller in ("nsmc", "ncsmc"):
        ctrl = tg.make_controller(controller, alpha=data.draw(st.floats(0.05, 1.0), "alpha"),
                                  switch_on=data.draw(st.sampled_from(["error", "surface"]),
                                                      "switch_on"))
    res = tg.evaluate(ctrl, None if controller == "passive" else gains, scenario=scenario,
                      seeds=seeds, duration=duration, trajectory=trajectory, block=block,
                      parallel=parallel, **start)
    n_b = 1 if controller == "passive" else n_gains
    assert res.diverged.shape == (n_b, len(seeds)) == res.status.shape
    for b in range(n_b):
        for s, seed in enumerate(seeds):
            div = bool(res.diverged[b, s])
            assert div == (res.status[b, s] != 0)
            assert (res.reason(b, s) in REASONS) if div else res.reason(b, s) is None
            event(f"diverged: {res.reason(b, s)}")
            m = {k: res.metrics[k][b, s] for k in tg.METRIC_KEYS}
            for k, v in m.items():
                assert not np.isnan(v).any(), k
                assert (np.isinf(v).all() if div else np.isfinite(v).all()), k
            run = tg.simulate(ctrl, None if controller == "passive" else gains[b],
                              scenario=scenario, seed=seed, duration=duration,
                              trajectory=trajectory, **start)
            assert run.diverged is div and run.diverged_reason == res.reason(b, s)
            for k in tg.METRIC_KEYS:  # bit for bit
                np.testing.assert_array_equal(m[k], run.metrics[k], err_msg=f"{k} [{b}, {s}]")


@st.composite
def any_valid_gains(draw, controller: str):
    """Gains the validation accepts, far outside the documented ranges: log-uniform over
    1e-300 .. 1e308 per joint, its ends favoured (and zero where allowed)."""
    gt = tg.CONTROLLERS[controller].gains_type
    if gt is None:
        return None
    exp = st.sampled_from([-300.0, 0.0, 300.0, 308.0]) | st.floats(-300.0, 308.0)
    out = {}
    for name in gt.names():
        zero_ok = name not in gt._strict
        pick = st.sampled_from([0.0]) if zero_ok else st.nothing()
        out[name] = (draw(pick | exp.map(lambda x: 10.0 ** x)),
                     draw(pick | exp.map(lambda x: 10.0 ** x)))
    return gt(**out)


@st.composite
def absurd_case(draw):
    """(controller, gains, scenario, q0, the controller's arm model or None)."""
    controller = draw(st.sampled_from(CONTROLLER_NAMES))
    big = st.sampled_from([1e-300, 1e300]) | st.floats(-100.0, 100.0).map(lambda x: 10.0 ** x)
    model = draw(st.none() | st.builds(tg.ArmParams, L1=big, L2=big, m1=big, m2=big,
                                       g=st.sampled_from([0.0, 9.81, 1e300])))
    return (controller, draw(any_valid_gains(controller)),
            draw(st.sampled_from(["paper", "ideal"])), draw(st.none() | _pair(1.0)), model)


@settings(max_examples=40, **SETTINGS)
@given(case=absurd_case())
@example(case=("ncsmc", tg.Gains(k2=1e308), "paper", None, None))  # k2 de overflows: inf - inf
@example(case=("nsmc", tg.Gains(k1=1e308, k2=1e308), "ideal", (0.1, 0.1), None))
def test_absurd_but_valid_gains_are_finite_or_flagged(case):
    """Any gains the validation accepts (not only the documented ranges), and sometimes an
    absurd arm model for the controller, on ``paper`` and the unlimited ``ideal``: a finite run
    or a flagged one -- never a NaN torque silently
    clamped to the limit, a NaN sliding variable in the record, or an inf torque."""
    controller, gains, scenario, q0, model = case
    opts = {} if model is None or controller == "passive" else {"model": model}
    run = tg.simulate(controller, gains, scenario=scenario, duration=0.5, q0=q0, **opts)
    _check_rollout(run, 0.5)
    event(f"diverged: {run.diverged_reason}")


# --- metrics --------------------------------------------------------------------------------------


@st.composite
def signals(draw):
    """A batch (B, n, 2) of q, q_des, tau: smooth, noisy or bang-bang, of any finite scale."""
    b = draw(st.integers(1, 3))
    n = draw(st.integers(20, 200))  # the window (t >= 0.004 s: 4 samples fewer) holds >= 16
    rng = np.random.default_rng(draw(st.integers(0, 2**16)))
    out = []
    for _ in range(3):
        scale = 10.0 ** draw(st.sampled_from([-300.0, 0.0, 2.0, 150.0, 200.0, 308.0])
                             | st.floats(-10.0, 10.0))
        kind = draw(st.sampled_from(["noise", "bang", "sine", "const"]))
        k = np.arange(n)[None, :, None]
        x = {"noise": rng.standard_normal((b, n, 2)),
             "bang": np.where(rng.random((b, n, 2)) < 0.5, -1.0, 1.0),
             "sine": np.sin(0.1 * k + rng.uniform(0, 6, (b, 1, 2))) * np.ones((b, n, 2)),
             "const": np.ones((b, n, 2))}[kind]
        out.append(x * scale)
    return out


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
@settings(max_examples=40, **SETTINGS)
@given(sig=signals(), limit=st.sampled_from([None, 40.0, 1e300]),
       t_start=st.sampled_from([0.0, 0.004]))
def test_compute_metrics_is_finite_or_a_value_error(sig, limit, t_start):
    """``compute_metrics`` on finite signals of any magnitude: finite metrics with their
    invariants (rms <= max error, fractions in [0, 1], every metric >= 0), each arm of a batch
    equal to that arm alone, bit for bit -- or, where float64 overflows, a ValueError naming
    the signal; never NaN or inf (metrics.py docstring)."""
    q, q_des, tau = sig
    n = q.shape[1]
    t = np.arange(n) * PERIOD
    try:
        m = tg.compute_metrics(t, q, q_des, tau, tau_limit=limit, t_start=t_start)
    except ValueError as exc:
        msg = str(exc)
        event("ValueError")
        assert "overflow" in msg and any(nm in msg for nm in ("q", "q_des", "tau")), msg
        assert max(np.abs(x).max() for x in sig) > 1e100  # only for absurd magnitudes
        return
    event("finite")
    for k in tg.METRIC_KEYS:
        assert np.isfinite(m[k]).all() and (m[k] >= 0).all(), k
    assert (m["rms_error"] <= m["max_error"] * (1 + 1e-12)).all()
    assert (m["saturation_fraction"] <= 1).all()
    for i in range(q.shape[0]):
        one = tg.compute_metrics(t, q[i], q_des[i], tau[i], tau_limit=limit, t_start=t_start)
        for k in tg.METRIC_KEYS:
            assert np.array_equal(one[k], m[k][i]), (k, i)


# --- envs -----------------------------------------------------------------------------------------

ENV_KINDS = {eid.split("/")[1].split("-")[0]: eid for eid in ENV_IDS}


@st.composite
def env_case(draw):
    """An env id and its settings: scenario, trajectory, decision period and large scales."""
    kind = draw(st.sampled_from(sorted(ENV_KINDS)))
    kw = dict(scenario=draw(st.sampled_from([*SCENARIOS, "ideal"])),
              trajectory=draw(st.sampled_from([None, "random", "step", "circle"])),
              duration=draw(st.floats(0.2, 0.8)),
              decision_period=draw(st.sampled_from([1, 3, 8, 16, 50])))
    if kind == "Residual":
        kw["residual_scale"] = draw(st.sampled_from([0.5, 5.0, 40.0, 1e3, 1e6]))
        kw["action_filter_hz"] = draw(st.sampled_from([None, 5.0]))
    elif kind == "Torque":
        kw["torque_scale"] = draw(st.sampled_from([1.0, 40.0, 1e3, 1e6]))
    elif kind == "Gains":
        kw["controller"] = draw(st.sampled_from(sorted(GAIN_RANGE_FACTORS)))
        kw["shared_gains"] = draw(st.booleans())
    if draw(st.booleans()):  # the largest weights and smallest references accepted
        kw["reward_weights"] = dict(track=MAX_WEIGHT, chatter=MAX_WEIGHT, effort=MAX_WEIGHT,
                                    chatter_norm=draw(st.sampled_from(["l1", "l2"])),
                                    divergence_penalty=draw(st.sampled_from([None,
                                                                             MAX_PENALTY])))
    if draw(st.booleans()):
        kw["reward_refs"] = dict(error=MIN_REF, tv_rate=MIN_REF, dtau_sq=MIN_REF, torque=MIN_REF)
    return ENV_KINDS[kind], kw


ACTION_MODES = ("uniform", "bang", "edges", "constant")


def _actions(rng: np.random.Generator, mode: str, shape: tuple[int, ...], n: int) -> np.ndarray:
    """``n`` actions of ``shape`` in [-1, 1] (float32, as an agent sends them).

    ``uniform`` in the box; ``bang`` only -1 and +1; ``edges`` a mix of -1, 0, +1 and uniform;
    ``constant`` one corner held for the whole episode.
    """
    if mode == "uniform":
        a = rng.uniform(-1.0, 1.0, (n, *shape))
    elif mode == "bang":
        a = rng.choice([-1.0, 1.0], (n, *shape))
    elif mode == "edges":
        a = np.where(rng.random((n, *shape)) < 0.6, rng.choice([-1.0, 0.0, 1.0], (n, *shape)),
                     rng.uniform(-1.0, 1.0, (n, *shape)))
    else:
        a = np.broadcast_to(rng.choice([-1.0, 1.0], shape), (n, *shape))
    return np.clip(a, -1.0, 1.0).astype(np.float32)


def _check_step(env, obs, r, te, tr, info) -> None:
    u = env.unwrapped
    assert obs.dtype == np.float32 and obs.shape == u.observation_space.shape
    assert np.isfinite(obs).all() and np.all(np.abs(obs) <= OBS_CLIP)
    assert isinstance(r, float) and math.isfinite(r)
    parts = [info[k] for k in ("r_track", "r_chatter", "r_effort", "r_penalty")]
    assert all(math.isfinite(p) and p <= 0.0 for p in parts), parts
    assert math.isclose(r, sum(parts), rel_tol=1e-12, abs_tol=1e-12)
    if te:
        assert info["diverged_reason"] in REASONS and info["status"] != 0
        assert info["r_penalty"] <= 0.0
        _check_metrics(info["metrics"], diverged=True)
    else:
        # the observation clips and zeroes NaN, so check that nothing non-finite hides behind it
        sim = u.simulator
        assert np.isfinite(sim.x).all() and np.isfinite(sim.sens).all()
        assert np.isfinite(sim.cstate).all() and "diverged_reason" not in info
    if tr:
        assert not te
        _check_metrics(info["metrics"], diverged=False)


@settings(max_examples=30, **SETTINGS)
@given(case=env_case(), seed=SEEDS, mode=st.sampled_from(ACTION_MODES),
       action_seed=st.integers(0, 2**16),
       start=st.none() | st.fixed_dictionaries({"q0": _pair(4.0), "dq0": _pair(12.0)}))
def test_env_random_actions_finite_or_terminated(case, seed, mode, action_seed, start):
    """``start``: sometimes a start off the reference (reset options), past the limits too."""
    env_id, kw = case
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the env checker's warnings (bounds, dtypes) fail
        env = gym.make(env_id, **kw)
        obs, info = env.reset(seed=seed, options=start)
        assert np.isfinite(obs).all() and obs in env.observation_space
        n = env.unwrapped.max_steps
        acts = _actions(np.random.default_rng(action_seed), mode, env.action_space.shape, n)
        for k in range(n):
            obs, r, te, tr, info = env.step(acts[k])
            _check_step(env, obs, r, te, tr, info)
            if te or tr:
                break
        assert te or tr  # every episode ends within max_steps
        event(f"{env_id} " + ("terminated: " + info["diverged_reason"] if te else "truncated"))
        assert (te or k == n - 1)


@settings(max_examples=20, **SETTINGS)
@given(kind=st.sampled_from(sorted(ENV_KINDS)), data=st.data())
def test_env_episode_with_a_held_baseline_action_equals_simulate(kind, data):
    """An episode whose action reproduces a fixed controller -- Residual-v0 with zero residual
    on any compiled controller, Gains-v0 holding any action a (the gains ``gains_from_action
    (a)``), Torque-v0 with zero torque (``passive``) -- equals ``simulate`` of that controller
    on the episode's world (scenario seed, trajectory, start), bit for bit: the record ``t, q,
    q_des, tau`` and the metrics, whether the run ends by truncation or by losing the arm."""
    scenario = data.draw(st.sampled_from(SCENARIOS), "scenario")
    traj = data.draw(st.sampled_from([None, "circle", "step", "min_jerk"]), "trajectory")
    k_period = data.draw(st.sampled_from([1, 8, 16, 40]), "decision_period")
    n_dec = data.draw(st.integers(max(1, -(-16 // k_period)), 400 // k_period), "decisions")
    duration = n_dec * k_period * PERIOD  # whole decisions: the episode is simulate's run
    seed = data.draw(SEEDS, "scenario_seed")
    q0 = data.draw(st.none() | _pair(4.0), "q0")  # far off the reference: some arms lost
    kw = dict(scenario=scenario, trajectory=traj, decision_period=k_period, duration=duration)
    if kind == "Residual":
        controller = data.draw(st.sampled_from(CONTROLLER_NAMES), "controller")
        env = gym.make(ENV_KINDS[kind], controller=controller, **kw)
        action, gains = np.zeros(2, dtype=np.float32), None
    elif kind == "Gains":
        controller = data.draw(st.sampled_from(sorted(GAIN_RANGE_FACTORS)), "controller")
        env = gym.make(ENV_KINDS[kind], controller=controller, **kw)
        action = np.array(data.draw(st.lists(st.floats(-1.0, 1.0, width=32),
                                             min_size=env.action_space.shape[0],
                                             max_size=env.action_space.shape[0]), "action"),
                          dtype=np.float32)
        gains = env.unwrapped.gains_from_action(action)
    else:
        controller = "passive"
        env = gym.make(ENV_KINDS[kind], **kw)
        action, gains = np.zeros(2, dtype=np.float32), None
    env.reset(seed=0, options={"scenario_seed": seed, **({} if q0 is None else {"q0": q0})})
    while True:
        _, _, te, tr, info = env.step(action)
        if te or tr:
            break
    run = tg.simulate(controller, gains, scenario=scenario, seed=seed, duration=duration,
                      trajectory=traj, q0=q0)
    assert te == run.diverged
    rec = env.unwrapped.episode_record()
    for key in ("t", "q", "q_des", "tau"):
        assert np.array_equal(rec[key], getattr(run, key)), key
    assert _same(info["metrics"], run.metrics)
    event(f"{kind}: " + ("terminated" if te else "truncated"))


def _same(x, y) -> bool:
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    return np.array_equal(np.asarray(x), np.asarray(y))


@settings(max_examples=20, **SETTINGS)
@given(case=env_case(), n=st.integers(1, 4), seed=SEEDS,
       mode=st.sampled_from([AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP]),
       act_mode=st.sampled_from(ACTION_MODES), action_seed=st.integers(0, 2**16))
def test_vector_env_equals_single_envs(case, n, seed, mode, act_mode, action_seed):
    """Arm i of the vector env is the single env reset with seed + i, step for step, over two
    episodes or more: observations, rewards, flags, reward parts and end-of-episode metrics,
    bit for bit (a property version of tests/test_vector_env.py's fixed case)."""
    env_id, kw = case
    venv = gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode=mode, **kw)
    envs = [gym.make(env_id, **kw) for _ in range(n)]
    vo, vi = venv.reset(seed=seed)
    for i, e in enumerate(envs):
        o, info = e.reset(seed=seed + i)
        assert np.array_equal(vo[i], o) and vi["scenario_seed"][i] == info["scenario_seed"]
    steps = 2 * envs[0].unwrapped.max_steps + 2  # every arm through at least two episodes
    acts = _actions(np.random.default_rng(action_seed), act_mode, venv.action_space.shape, steps)
    pending = [False] * n
    terminations = 0
    for k in range(steps):
        vo, vr, vte, vtr, vinf = venv.step(acts[k])
        for i, e in enumerate(envs):
            if pending[i]:  # NEXT_STEP: this step resets arm i and ignores its action
                o, info = e.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
                assert vinf["scenario_seed"][i] == info["scenario_seed"]
            else:
                o, r, te, tr, info = e.step(acts[k][i])
                for key in ("r_track", "r_chatter", "r_effort", "r_penalty"):
                    src = vinf if mode == AutoresetMode.NEXT_STEP or not (te or tr) \
                        else vinf["final_info"]
                    assert src[key][i] == info[key], (k, i, key)
                if te or tr:
                    fin = vinf if mode == AutoresetMode.NEXT_STEP else vinf["final_info"]
                    assert _same({m: v[i] for m, v in fin["metrics"].items()
                                  if not m.startswith("_")}, info["metrics"]), (k, i)
                    if te:
                        assert fin["diverged_reason"][i] == info["diverged_reason"]
                    if mode == AutoresetMode.NEXT_STEP:
                        pending[i] = True
                    else:
                        assert np.array_equal(vinf["final_obs"][i], o)
                        o, reset_info = e.reset()
                        assert vinf["scenario_seed"][i] == reset_info["scenario_seed"]
            assert np.array_equal(vo[i], o), (k, i)
            assert (vr[i], bool(vte[i]), bool(vtr[i])) == (r, te, tr), (k, i)
            if te:
                terminations += 1
    event(f"{mode.value}: " + ("some arm diverged" if terminations else "no divergence"))
