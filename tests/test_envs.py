"""The single Gymnasium envs: API checks, exact equivalences, rewards."""

from __future__ import annotations

import math
import os
import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.utils.env_checker import check_env

import twolink_gym as tg
from twolink_gym.envs import ENV_ENTRY_POINTS as ENV_IDS
from twolink_gym.envs import (
    REWARD_REFS,
    GainsEnv,
    ResidualEnv,
    TorqueEnv,
    measure_reward_refs,
    trajectory_for_seed,
)
from twolink_gym.envs.gain_ranges import GAIN_RANGE_FACTORS
from twolink_gym.trajectories import RandomSinusoid

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # check_env opens the "human" mode too
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

IDS = list(ENV_IDS)


def _run(env, actions, seed=0, options=None):
    """Reset with ``seed`` and step through ``actions``; everything each step returned."""
    out = [env.reset(seed=seed, options=options)]
    for a in actions:
        o, r, te, tr, info = env.step(a)
        out.append((o, r, te, tr, info))
        if te or tr:
            break
    return out


def _same(x, y) -> bool:
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (tuple, list)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    return np.array_equal(np.asarray(x), np.asarray(y))


# --- registration and the checkers ------------------------------------------------------------


@pytest.mark.parametrize("env_id", IDS)
def test_ids_register_on_import_and_by_module_prefix(env_id):
    cls = {"Gains": GainsEnv, "Residual": ResidualEnv, "Torque": TorqueEnv}
    want = cls[env_id.split("/")[1].split("-")[0]]
    assert isinstance(gym.make(env_id).unwrapped, want)
    assert isinstance(gym.make(f"twolink_gym:{env_id}").unwrapped, want)
    assert gym.spec(env_id).vector_entry_point is not None


@pytest.mark.parametrize("env_id", IDS)
def test_gymnasium_and_sb3_env_checkers_pass(env_id):
    # optional (the rl extra)
    from stable_baselines3.common.env_checker import check_env as sb3_check_env  # noqa: PLC0415

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any checker warning fails the test
        check_env(gym.make(env_id).unwrapped)
        sb3_check_env(gym.make(env_id).unwrapped)


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_episode_bit_for_bit(env_id):
    kw = {"scenario": "uncertain", "trajectory": "random", "duration": 0.5}
    rng = np.random.default_rng(5)
    env = gym.make(env_id, **kw)
    acts = rng.uniform(-0.3, 0.3, (60,) + env.action_space.shape)
    a, b = _run(env, acts, seed=42), _run(gym.make(env_id, **kw), acts, seed=42)
    assert a[-1][3]  # reached the truncation, so the metrics were compared too
    assert _same(a, b)
    c = _run(gym.make(env_id, **kw), acts, seed=43)
    assert not _same(a[0], c[0])  # another seed, another world


# --- exact equivalences (item 5) --------------------------------------------------------------


def test_residual_zero_actions_equal_simulate_bit_for_bit():
    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain")
    obs, info = env.reset(seed=1, options={"scenario_seed": 3})
    assert info["scenario_seed"] == 3
    u = env.unwrapped
    run = tg.simulate("ncsmc", scenario="uncertain", seed=3)
    layout = u.observation_layout
    i_q, i_dq = layout.names.index("q1_meas"), layout.names.index("dq1_meas")
    sq, sdq = layout.scales[i_q], layout.scales[i_dq]
    steps = 0
    while True:
        k = steps * u.decision_period  # the control step the observation comes before
        np.testing.assert_array_equal(obs[i_q:i_q + 2], (run.q_meas[k] / sq).astype(np.float32))
        np.testing.assert_array_equal(obs[i_dq:i_dq + 2],
                                      (run.dq_meas[k] / sdq).astype(np.float32))
        obs, r, te, tr, info = env.step(np.zeros(2, dtype=np.float32))
        steps += 1
        if te or tr:
            break
        if k + u.decision_period >= len(run.t):
            break
    assert tr and not te and steps == 1000
    rec = u.episode_record()
    for key in ("t", "q", "q_des", "tau"):
        np.testing.assert_array_equal(rec[key], getattr(run, key))
    assert info["metrics"].keys() == run.metrics.keys()
    assert _same(info["metrics"], run.metrics)


def test_gains_one_step_episode_gives_simulate_metrics():
    env = gym.make("twolink_gym/Gains-v0", decision_period=None)
    u = env.unwrapped
    a0 = u.action_from_gains(tg.Gains())
    assert np.array_equal(a0, np.zeros(10)) and u.gains_from_action(a0) == tg.Gains()
    env.reset(seed=0)
    _, r, te, tr, info = env.step(a0.astype(np.float32))
    assert tr and not te and np.isfinite(r)
    assert _same(info["metrics"], tg.simulate("ncsmc", gains=tg.Gains()).metrics)
    # another gain set inside the ranges: the env runs exactly gains_from_action(a)
    a = np.linspace(-0.9, 0.7, 10)
    env.reset(seed=0)
    _, _, _, _, info = env.step(a)
    assert _same(info["metrics"], tg.simulate("ncsmc", gains=u.gains_from_action(a)).metrics)


# --- the gains action --------------------------------------------------------------------------


@pytest.mark.parametrize("controller", list(GAIN_RANGE_FACTORS))
@pytest.mark.parametrize("shared", [False, True])
def test_gains_mapping_is_exact_inverse_and_reaches_the_kernel(controller, shared):
    env = GainsEnv(controller=controller, shared_gains=shared)
    rng = np.random.default_rng(0)
    n_tuned = len(GAIN_RANGE_FACTORS[controller])
    assert env.action_space.shape == (n_tuned * (1 if shared else 2),)
    for _ in range(5):
        a = rng.uniform(-1, 1, env.action_space.shape)
        g = env.gains_from_action(a)
        np.testing.assert_allclose(env.action_from_gains(g), a, rtol=0, atol=1e-12)
        g2 = env.gains_from_action(env.action_from_gains(g))
        for n in g.names():
            np.testing.assert_allclose(g2.per_joint(n), g.per_joint(n), rtol=1e-13)
    env.reset(seed=0)
    env.step(a)  # the last one: the kernel holds exactly the controller's packed gains
    want = tg.make_controller(controller, g).kernel_params()
    np.testing.assert_array_equal(env.simulator.cparams[0], want)
    for r in env.gain_ranges:  # the documented log-uniform map onto [c / r, c r]
        assert r.low == pytest.approx(r.center / GAIN_RANGE_FACTORS[controller][r.name])
        edge = env.gains_from_action(np.ones(env.action_space.shape))
        assert edge.per_joint(r.name)[0] == pytest.approx(r.high, rel=1e-14)
    assert np.all(env.action_from_gains(env.base_gains) == 0.0)


def test_base_gains_are_the_gains_of_action_zero_with_moved_ranges():
    """Gains-v0's `base_gains` (what a baseline policy and an agent's action 0 run) follow
    `gain_ranges`: the geometric centre of a moved range, the defaults elsewhere."""
    for env in (GainsEnv(gain_ranges={"k1": (100.0, 400.0)}),
                gym.make_vec("twolink_gym/Gains-v0", num_envs=2,
                             vectorization_mode="vector_entry_point",
                             gain_ranges={"k1": (100.0, 400.0)})):
        g = env.base_gains
        assert g.per_joint("k1") == pytest.approx([200.0, 200.0], rel=1e-14)
        assert g.per_joint("mu2").tolist() == [40.0, 40.0]
        assert g == env.gains_from_action(np.zeros(2 * len(env.gain_ranges)))


def test_gains_outside_ranges_and_bad_gains_raise():
    env = GainsEnv()
    with pytest.raises(ValueError, match="mu2"):
        env.action_from_gains(tg.Gains(mu2=200.0))
    with pytest.raises(ValueError, match="Gains"):
        env.action_from_gains(tg.SMCGains())
    with pytest.raises(ValueError, match="both joints"):
        GainsEnv(shared_gains=True).action_from_gains(tg.Gains(k1=(500.0, 600.0)))
    custom = GainsEnv(gain_ranges={"k1": (100.0, 400.0)})
    assert custom.gains_from_action(np.full(10, -1.0)).per_joint("k1")[0] == pytest.approx(100.0)
    with pytest.raises(ValueError, match="gain_ranges"):
        GainsEnv(gain_ranges={"k1": (0.0, 400.0)})
    with pytest.raises(ValueError, match="gain_ranges"):
        GainsEnv(gain_ranges={"lam": (1.0, 2.0)})
    with pytest.raises(ValueError, match="controller"):
        GainsEnv(controller="passive")


# --- input checks -----------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, name", [
    ({"bogus": 1}, "bogus"), ({"duration": -1.0}, "duration"), ({"duration": 0.01}, "duration"),
    ({"decision_period": 0}, "decision_period"), ({"decision_period": 2.5}, "decision_period"),
    ({"scenario": "mars"}, "scenario"), ({"trajectory": "zigzag"}, "trajectory"),
    ({"q0": [1.0, math.nan]}, "q0"), ({"reward_weights": {"track": -1}}, "track"),
    ({"reward_weights": {"speed": 1}}, "speed"), ({"preview": (0.0,)}, "preview"),
    ({"episode_metrics": "yes"}, "episode_metrics"),
    ({"reward_weights": {"chatter_norm": "l3"}}, "chatter_norm"),
])
@pytest.mark.parametrize("env_id", IDS)
def test_bad_keyword_arguments_raise_value_error_naming_them(env_id, kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id, kwargs, name", [
    ("twolink_gym/Residual-v0", {"residual_scale": 0.0}, "residual_scale"),
    ("twolink_gym/Residual-v0", {"action_filter_hz": -5.0}, "action_filter_hz"),
    ("twolink_gym/Residual-v0", {"controller": "lqr"}, "controller"),
    ("twolink_gym/Residual-v0", {"gains": tg.SMCGains()}, "gains"),
    ("twolink_gym/Gains-v0", {"shared_gains": 1}, "shared_gains"),
    ("twolink_gym/Gains-v0", {"residual_scale": 1.0}, "residual_scale"),
    ("twolink_gym/Torque-v0", {"torque_scale": -1.0}, "torque_scale"),
    ("twolink_gym/Torque-v0", {"controller": "ncsmc"}, "controller"),
])
def test_env_specific_bad_arguments(env_id, kwargs, name):
    with pytest.raises(ValueError, match=name):
        gym.make(env_id, **kwargs)


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_and_options_raise(env_id):
    env = gym.make(env_id).unwrapped
    with pytest.raises(ResetNeeded):
        env.step(env.action_space.sample())
    env.reset(seed=0)
    d = env.action_space.shape[0]
    for bad in (np.full(d, np.nan), np.full(d, 1.5), np.zeros(d + 1), "left"):
        with pytest.raises(ValueError, match="action"):
            env.step(bad)
    with pytest.raises(ValueError, match="colour"):
        env.reset(options={"colour": "red"})
    with pytest.raises(ValueError, match="scenario_seed"):
        env.reset(options={"scenario_seed": -1})
    with pytest.raises(ValueError, match="q0"):
        env.reset(options={"q0": [0.0, 0.0, 0.0]})


# --- divergence -------------------------------------------------------------------------------


def test_divergence_terminates_with_finite_penalty_and_no_nan():
    env = gym.make("twolink_gym/Gains-v0")
    u = env.unwrapped
    a = u.action_from_gains(tg.Gains(mu2=120.0))  # in range, unstable (gain_ranges docstring)
    out = _run(env, [a] * 600)
    _, r, te, tr, info = out[-1]
    assert te and not tr and len(out) - 1 < 500
    for step in out[1:]:
        assert np.all(np.isfinite(step[0])) and np.isfinite(step[1])
    run = tg.simulate("ncsmc", gains=tg.Gains(mu2=120.0))
    assert run.diverged and info["t"] == pytest.approx(run.diverged_at)
    assert info["diverged_reason"] == tg.STATUS_REASONS[info["status"]]
    left = u.max_steps * u.decision_period - len(run.t)
    assert info["r_penalty"] == pytest.approx(-u._engine.penalty * left / u.decision_period)
    assert r == pytest.approx(info["r_track"] + info["r_chatter"] + info["r_effort"]
                              + info["r_penalty"])
    assert _same(info["metrics"], run.metrics) and info["metrics"]["diverged"]
    # diverging never beats staying at the error bound: P is the tracking cost there
    refs = REWARD_REFS["paper"]
    assert u._engine.penalty == pytest.approx((math.pi / refs.error) ** 2)


def test_huge_torque_on_ideal_terminates_finitely():
    env = gym.make("twolink_gym/Torque-v0", scenario="ideal", torque_scale=1e4)
    out = _run(env, [np.ones(2, dtype=np.float32)] * 10)
    _, r, te, _, info = out[-1]
    assert te and np.isfinite(r) and np.all(np.isfinite(out[-1][0]))
    assert "diverged_reason" in info


# --- reward -----------------------------------------------------------------------------------


def test_reward_terms_average_one_at_the_baseline_and_sum_to_the_reward():
    env = gym.make("twolink_gym/Residual-v0")
    out = _run(env, [np.zeros(2, dtype=np.float32)] * 2000)
    infos = [s[4] for s in out[1:]]
    parts = {k: np.array([i[k] for i in infos]) for k in ("r_track", "r_chatter", "r_effort")}
    rewards = np.array([s[1] for s in out[1:]])
    np.testing.assert_allclose(sum(parts.values()), rewards, rtol=1e-15, atol=0)
    w = tg.envs.RewardWeights()
    # the references are the baseline's own, rounded to 7 digits
    assert -parts["r_track"].mean() / w.track == pytest.approx(1.0, rel=2e-6)
    assert -parts["r_chatter"].mean() / w.chatter == pytest.approx(1.0, rel=2e-6)
    assert -parts["r_effort"].mean() / w.effort == pytest.approx(1.0, rel=2e-6)
    share = {k: v.sum() / rewards.sum() for k, v in parts.items()}
    assert all(s > 0.1 for s in share.values())  # each term is a visible share


def test_chatter_term_l2_and_weights():
    w = {"track": 0.0, "chatter": 2.0, "effort": 0.0, "chatter_norm": "l2"}
    out = _run(gym.make("twolink_gym/Residual-v0", reward_weights=w),
               [np.zeros(2, dtype=np.float32)] * 2000)
    r = np.array([s[1] for s in out[1:]])
    assert np.all(np.array([s[4]["r_track"] for s in out[1:]]) == 0.0)
    assert -r.mean() == pytest.approx(2.0, rel=1e-3)  # dtau^2 / dtau2_ref averages 1


def test_reward_refs_are_the_measured_baseline():
    for name, refs in REWARD_REFS.items():
        got = measure_reward_refs(name)
        for f in ("error", "tv_rate", "dtau_sq", "torque"):
            assert getattr(got, f) == pytest.approx(getattr(refs, f), rel=1e-6), (name, f)


# --- worlds and trajectories per episode (item 4) ----------------------------------------------


def test_worlds_are_drawn_per_episode_without_rebuilding_the_simulator():
    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain").unwrapped
    sim = env.simulator
    _, i1 = env.reset(seed=7)
    plant1 = sim.plant[0].copy()
    _, i2 = env.reset()
    assert env.simulator is sim and i1["scenario_seed"] != i2["scenario_seed"]
    assert not np.array_equal(sim.plant[0], plant1)
    world = tg.get_scenario("uncertain").realize(i2["scenario_seed"])
    np.testing.assert_array_equal(sim.plant[0], world.plant_row())
    env.reset(options={"scenario_seed": 11})
    np.testing.assert_array_equal(
        sim.plant[0], tg.simulate("ncsmc", scenario="uncertain", seed=11,
                                  duration=0.5).scenario.plant_row())


def test_random_trajectory_is_a_function_of_the_scenario_seed():
    env = gym.make("twolink_gym/Gains-v0", trajectory="random").unwrapped
    _, i1 = env.reset(seed=3)
    t1 = env.trajectory
    _, i2 = env.reset()
    assert t1 != env.trajectory
    assert env.trajectory == trajectory_for_seed(RandomSinusoid(), i2["scenario_seed"])
    env.reset(options={"scenario_seed": i1["scenario_seed"]})
    assert env.trajectory == t1
    env.reset(options={"trajectory": "circle"})
    assert isinstance(env.trajectory, tg.CartesianCircle)
    env.reset()
    assert isinstance(env.trajectory, tg.Sinusoid)  # back to the family


def test_random_sinusoid_family_is_tracked_by_ncsmc():
    fam = RandomSinusoid()
    rng = np.random.default_rng(0)
    for _ in range(8):
        run = tg.simulate("ncsmc", trajectory=fam.sample(rng))
        assert not run.diverged and np.all(run.metrics["saturation_fraction"] == 0)
    a = fam.sample(np.random.default_rng(1))
    assert a == fam.sample(np.random.default_rng(1))
    with pytest.raises(ValueError, match="amplitude"):
        RandomSinusoid(amplitude=(0.5, 0.1))


# --- observation, other actions, settings, rendering -------------------------------------------


def test_observation_is_the_measured_state_scaled():
    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain").unwrapped
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.5, -0.5], dtype=np.float32))
    sim, lay = env.simulator, env.observation_layout
    assert lay.size == obs.shape[0] == 20 and len(set(lay.names)) == lay.size
    t = float(sim.time[0])
    qd, dqd, ddqd = sim.trajectories[0].evaluate(t)
    qd_ahead = sim.trajectories[0].evaluate(t + 0.1)[0]
    want = {"q1_meas": sim.q_meas[0, 0], "dq2_meas": sim.dq_meas[0, 1],
            "e1_meas": qd[0] - sim.q_meas[0, 0], "de2_meas": dqd[1] - sim.dq_meas[0, 1],
            "q2_d": qd[1], "dq1_d": dqd[0], "ddq2_d": ddqd[1],
            "q1_d_plus_100ms": qd_ahead[0] - qd[0],
            "tau1": env.episode_record()["tau"][-1, 0]}
    for name, value in want.items():
        i = lay.names.index(name)
        assert obs[i] == pytest.approx(value / lay.scales[i], rel=1e-6, abs=1e-7), name
    assert np.all(np.abs(obs) < 5)  # of order one on the baseline


def test_action_filter_is_zero_preserving_and_first_order():
    env = gym.make("twolink_gym/Residual-v0", action_filter_hz=5.0).unwrapped
    zero = _run(env, [np.zeros(2, dtype=np.float32)] * 2000)
    assert _same(zero[-1][4]["metrics"], tg.simulate("ncsmc").metrics)
    env.reset(seed=0)
    alpha = 1 - math.exp(-2 * math.pi * 5.0 * env.decision_period * env.control_period)
    for k in range(1, 4):
        env.step(np.ones(2, dtype=np.float32))
        np.testing.assert_allclose(env.simulator.residual[0], 5.0 * (1 - (1 - alpha) ** k),
                                   rtol=1e-14)


def test_torque_action_is_the_applied_torque():
    env = gym.make("twolink_gym/Torque-v0").unwrapped
    env.reset(seed=0)
    env.step(np.array([0.25, -0.5], dtype=np.float32))
    np.testing.assert_array_equal(env.episode_record()["tau"], np.tile([10.0, -20.0], (8, 1)))
    assert env.controller_name == "passive" and env.base_gains is None
    ideal = gym.make("twolink_gym/Torque-v0", scenario="ideal").unwrapped
    np.testing.assert_array_equal(ideal.torque_scale, [40.0, 40.0])


def test_residual_base_controller_and_gains_file(tmp_path):
    path = tmp_path / "g.json"
    tg.PDGains(Kp=80.0).save(path)
    env = gym.make("twolink_gym/Residual-v0", controller="pd", gains=str(path)).unwrapped
    assert env.controller_name == "pd" and env.base_gains == tg.PDGains(Kp=80.0)
    out = _run(env, [np.zeros(2, dtype=np.float32)] * 2000)
    assert _same(out[-1][4]["metrics"], tg.simulate("pd", gains=tg.PDGains(Kp=80.0)).metrics)


@pytest.mark.parametrize("cls", [GainsEnv, ResidualEnv, TorqueEnv])
def test_config_to_dict_rebuilds_the_same_env(cls):
    env = cls(scenario="uncertain", trajectory="random", duration=0.5, decision_period=4)
    twin = cls(**env.config.to_dict())
    acts = [env.action_space.sample() * 0.1 for _ in range(3)]
    assert _same(_run(env, acts, seed=9), _run(twin, acts, seed=9))
    assert env.observation_layout.to_dict()["names"][0] == "q1_meas"


def test_decision_period_rounds_the_episode_up_and_truncates():
    env = gym.make("twolink_gym/Residual-v0", decision_period=7, duration=0.5)
    out = _run(env, [np.zeros(2, dtype=np.float32)] * 100)
    assert out[-1][3] and len(out) - 1 == math.ceil(400 / 7)
    assert out[-1][4]["metrics"]["duration"] == pytest.approx(math.ceil(400 / 7) * 7 * 1.25e-3)


def test_render_rgb_array_frames():
    pytest.importorskip("twolink_gym.envs.rendering")
    env = gym.make("twolink_gym/Residual-v0", render_mode="rgb_array")
    env.reset(seed=0)
    env.step(np.zeros(2, dtype=np.float32))
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert env.metadata["render_fps"] == 100  # one frame per 10 ms decision
    env.close()
    with pytest.warns(UserWarning, match="render_mode"):  # gymnasium's warning, then ours
        with pytest.raises(ValueError, match="render_mode"):
            gym.make("twolink_gym/Residual-v0", render_mode="ascii")


def test_scenario_by_name_path_object_and_table(tmp_path):
    scen = tg.get_scenario("uncertain").replace(payload=0.1)
    path = tmp_path / "mine.toml"
    scen.save(path)
    envs = [ResidualEnv(scenario=s) for s in (scen, str(path), path)]
    envs.append(ResidualEnv(**envs[0].config.to_dict()))  # the scenario as a table
    firsts = [e.reset(seed=0, options={"scenario_seed": 2})[0] for e in envs]
    for e, o in zip(envs[1:], firsts[1:], strict=True):
        np.testing.assert_array_equal(e.simulator.plant[0], envs[0].simulator.plant[0])
        np.testing.assert_array_equal(o, firsts[0])
    np.testing.assert_array_equal(envs[0].simulator.plant[0],
                                  scen.realize(2).plant_row())


def test_episode_metrics_off_and_custom_preview():
    env = ResidualEnv(episode_metrics=False, preview=(0.02,), duration=0.2)
    assert env.observation_space.shape == (18,) and env._engine.ep.size == 6
    out = _run(env, [np.zeros(2, dtype=np.float32)] * 100)
    assert out[-1][3] and "metrics" not in out[-1][4]
    with pytest.raises(ValueError, match="episode_metrics"):
        env.episode_record()
