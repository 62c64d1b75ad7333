"""The envs' extras: the renderer, the stable-baselines3 adapter, the baseline policies, video.

Cheap by design: short episodes (0.5 s of simulated time unless a test needs the default 10 s),
few envs, one SB3 ``learn(200)`` smoke run.
"""

from __future__ import annotations

import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from gymnasium.wrappers import RecordVideo

import twolink_gym as tg
from twolink_gym.dynamics import forward_kinematics
from twolink_gym.envs import rendering as R
from twolink_gym.envs.policies import baseline_policy
from twolink_gym.envs.rendering import ArmRenderer

LIMIT = np.array([40.0, 40.0])


# --- helpers --------------------------------------------------------------------------------------


def _sb3():
    """The adapter module (the ``rl`` extra: skipped without stable-baselines3)."""
    pytest.importorskip("stable_baselines3")
    from agents import vec_env as sb3  # noqa: PLC0415  loads SB3 (optional)

    return sb3


def _dummy(fns):
    from stable_baselines3.common.vec_env import DummyVecEnv  # noqa: PLC0415  optional: rl extra

    return DummyVecEnv(fns)


def _pixel(r: ArmRenderer, xy) -> tuple[int, int]:
    """(row, col) of a point (x, y) [m] from the renderer's documented layout (y up)."""
    r0, c0 = r.origin
    return int(round(r0 - r.pixels_per_metre * xy[1])), int(round(c0 + r.pixels_per_metre * xy[0]))


def _colour(img, rc) -> tuple[int, ...]:
    return tuple(int(v) for v in img[rc[0], rc[1]])


def assert_same(a, b, path="info"):
    """Deep equality of nested dicts / lists / arrays / scalars (arrays: same values and shape)."""
    if isinstance(a, dict):
        assert isinstance(b, dict), path
        assert a.keys() == b.keys(), (path, sorted(a), sorted(b))
        for k in a:
            assert_same(a[k], b[k], f"{path}[{k!r}]")
    elif isinstance(a, (list, tuple)) and not isinstance(a, str):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert_same(x, y, f"{path}[{i}]")
    elif isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        x, y = np.asarray(a), np.asarray(b)
        assert x.shape == y.shape, (path, x.shape, y.shape)
        assert np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), path
    else:
        assert a == b or (a != a and b != b), (path, a, b)


def _compare_vec(a, b, actions, n_steps):
    """Step SB3 VecEnvs a and b with the same actions; everything SB3 sees must be equal."""
    oa, ob = a.reset(), b.reset()
    assert oa.dtype == ob.dtype and np.array_equal(oa, ob)
    assert_same(a.reset_infos, b.reset_infos, "reset_infos")
    dones_seen = 0
    for t in range(n_steps):
        act = actions(t)
        ra, rb = a.step(act), b.step(act)
        assert np.array_equal(ra[0], rb[0]) and ra[0].dtype == rb[0].dtype, t
        assert ra[1].dtype == rb[1].dtype and np.array_equal(ra[1], rb[1]), t
        assert ra[2].dtype == rb[2].dtype and np.array_equal(ra[2], rb[2]), t
        assert_same(ra[3], rb[3], f"infos at step {t}")
        assert_same(a.reset_infos, b.reset_infos, f"reset_infos at step {t}")
        dones_seen += int(ra[2].sum())
    return dones_seen


# --- renderer -------------------------------------------------------------------------------------


def test_renderer_frame_shape_dtype_and_fresh_arrays():
    r = ArmRenderer(tg.ArmParams(), LIMIT, "rgb_array", 50)
    f1 = r.render(np.array([0.3, 0.2]), np.array([0.4, 0.1]), np.array([1.0, -2.0]), 0.0)
    f2 = r.render(np.array([1.3, 0.2]), np.array([0.4, 0.1]), np.array([1.0, -2.0]), 0.01)
    assert f1.shape == (400, 400, 3) and f1.dtype == np.uint8
    assert f1 is not f2 and not np.array_equal(f1, f2)  # RecordVideo keeps every frame
    assert ArmRenderer(tg.ArmParams(), LIMIT, "rgb_array", 50, size=128).render(
        np.zeros(2), np.zeros(2), np.zeros(2), 0.0).shape == (128, 128, 3)
    r.close()


@pytest.mark.parametrize("q", [(0.0, 0.0), (np.pi / 2, 0.0), (1.2, -0.7), (-2.5, 1.9)])
def test_renderer_draws_the_arm_where_the_kinematics_say(q):
    arm = tg.ArmParams()
    r = ArmRenderer(arm, LIMIT, "rgb_array", 50)
    q = np.array(q)
    q_des = q + np.array([2.0, 0.0])  # the reference far away
    img = r.render(q, q_des, np.zeros(2), 0.0)
    tip = forward_kinematics(q, arm)
    elbow = np.array([arm.L1 * np.sin(q[0]), arm.L1 * np.cos(q[0])])
    assert _colour(img, _pixel(r, tip)) == R.LINK
    assert _colour(img, _pixel(r, 0.5 * (elbow + tip))) == R.LINK  # middle of link 2
    assert _colour(img, _pixel(r, 0.5 * elbow)) == R.LINK  # middle of link 1
    assert _colour(img, _pixel(r, elbow)) == R.JOINT
    # the point mirrored through the shoulder is empty (catches a sign error in x or y)
    assert _colour(img, _pixel(r, -tip)) == R.BACKGROUND
    # the desired tip: a ring around the reference's tip, empty in its middle
    dtip = forward_kinematics(q_des, arm)
    assert _colour(img, _pixel(r, dtip)) in (R.BACKGROUND, R.REFERENCE)
    ring = 0.5 * (r._ring[0] + r._ring[1]) / r.pixels_per_metre
    for ang in (0.0, 1.0, 2.0, 4.0):
        p = dtip + ring * np.array([np.cos(ang), np.sin(ang)])
        assert _colour(img, _pixel(r, p)) == R.TARGET


def test_renderer_directions_without_the_layout():
    """q = 0 points straight up the frame's centre column; q1 = +pi/2 points right."""
    r = ArmRenderer(tg.ArmParams(), LIMIT, "rgb_array", 50)
    up = r.render(np.zeros(2), np.zeros(2), np.zeros(2), 0.0)
    shoulder_row = int(r.origin[0])
    col = up[:shoulder_row - 20, 200]  # the centre column above the shoulder
    assert (col == R.LINK).all(axis=1).sum() > 100
    assert (up[shoulder_row + 20:340, :] == R.LINK).all(axis=2).sum() == 0  # nothing below
    right = r.render(np.array([np.pi / 2, 0.0]), np.array([np.pi / 2, 0.0]), np.zeros(2), 0.0)
    row = right[shoulder_row, 220:]
    assert (row == R.LINK).all(axis=1).sum() > 100
    assert (right[shoulder_row, :180] == R.LINK).all(axis=1).sum() == 0  # nothing on the left


def test_renderer_torque_bars_scaled_to_the_limit():
    r = ArmRenderer(tg.ArmParams(), np.array([40.0, 20.0]), "rgb_array", 50)
    img = r.render(np.zeros(2), np.zeros(2), np.array([20.0, -25.0]), 0.0)
    lo, hi = r._bar_cols
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo)
    row1 = int(np.mean(r._bar_rows[0]))
    row2 = int(np.mean(r._bar_rows[1]))
    # joint 1 at half its limit: blue to mid + half/2, track beyond, track on the left
    assert _colour(img, (row1, int(mid + 0.45 * half))) == R.BAR[0]
    assert _colour(img, (row1, int(mid + 0.55 * half))) == R.TRACK
    assert _colour(img, (row1, int(mid - 0.3 * half))) == R.TRACK
    # joint 2 beyond its 20 N m limit: full length to the left, drawn as saturated
    assert _colour(img, (row2, int(lo + 2))) == R.SATURATED
    assert _colour(img, (row2, int(mid + 0.3 * half))) == R.TRACK
    # infinite limit (ideal scenario): the documented 40 N m scale
    ri = ArmRenderer(tg.ArmParams(), np.array([np.inf, np.inf]), "rgb_array", 50)
    assert np.array_equal(ri.torque_scale, [R.DEFAULT_TORQUE_SCALE] * 2)
    img = ri.render(np.zeros(2), np.zeros(2), np.array([-10.0, 0.0]), 0.0)
    assert _colour(img, (row1, int(mid - 0.2 * half))) == R.BAR[0]
    assert _colour(img, (row1, int(mid - 0.3 * half))) == R.TRACK


def test_renderer_bad_input():
    arm = tg.ArmParams()
    with pytest.raises(ValueError, match="render_mode"):
        ArmRenderer(arm, LIMIT, "ansi", 50)
    with pytest.raises(ValueError, match="render_fps"):
        ArmRenderer(arm, LIMIT, "rgb_array", 0)
    with pytest.raises(ValueError, match="torque_limit"):
        ArmRenderer(arm, np.array([40.0, -1.0]), "rgb_array", 50)
    with pytest.raises(ValueError, match="torque_limit"):
        ArmRenderer(arm, np.array([40.0]), "rgb_array", 50)
    with pytest.raises(ValueError, match="arm"):
        ArmRenderer("paper", LIMIT, "rgb_array", 50)
    r = ArmRenderer(arm, LIMIT, "rgb_array", 50)
    with pytest.raises(ValueError, match="q"):
        r.render(np.array([np.nan, 0.0]), np.zeros(2), np.zeros(2), 0.0)
    with pytest.raises(ValueError, match="shape"):
        r.render(np.zeros(3), np.zeros(2), np.zeros(2), 0.0)


def test_renderer_human_mode_with_a_dummy_display(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    r = ArmRenderer(tg.ArmParams(), LIMIT, "human", 1000)
    for k in range(3):
        assert r.render(np.array([0.1 * k, 0.2]), np.zeros(2), np.ones(2), 0.01 * k) is None
    r.close()
    r.close()  # twice is fine


def test_env_human_render_mode_with_a_dummy_display(monkeypatch):
    pytest.importorskip("pygame")
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    env = gym.make("twolink_gym/Residual-v0", render_mode="human", duration=0.2)
    env.reset(seed=0)
    for _ in range(3):  # each step shows a frame (paced at render_fps = 100 here)
        env.step(np.zeros(2, dtype=np.float32))
    import pygame  # noqa: PLC0415  optional: render extra

    assert env.render() is None and pygame.display.get_surface().get_size() == (400, 400)
    env.close()
    assert not pygame.display.get_init()  # the window is closed with the env


def test_renderer_human_mode_without_pygame_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "pygame", None)  # import pygame -> ImportError
    with pytest.raises(gym.error.DependencyNotInstalled, match=r"twolink-gym\[render\]"):
        ArmRenderer(tg.ArmParams(), LIMIT, "human", 50)


# --- SB3 adapter on Gymnasium's Pendulum ----------------------------------------------------------


def _pendulums(n):
    # different episode lengths so that the envs finish at different steps
    return [(lambda i=i: gym.make("Pendulum-v1", max_episode_steps=4 + 3 * i)) for i in range(n)]


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_sb3_adapter_equals_dummy_vec_env_on_pendulum(mode):
    n = 3
    a = _sb3().SB3VecEnv(SyncVectorEnv(_pendulums(n), autoreset_mode=mode))
    b = _dummy(_pendulums(n))
    assert a.num_envs == n and a.observation_space == b.observation_space
    assert a.action_space == b.action_space
    assert a.seed(11) == b.seed(11) == [11, 12, 13]
    rng = np.random.default_rng(0)
    acts = rng.uniform(-2, 2, (40, n, 1)).astype(np.float32)
    dones = _compare_vec(a, b, lambda t: acts[t], 40)
    assert dones >= 8  # several episodes ended, in different envs
    # a later reset without seed() continues each env's own generator, as DummyVecEnv does
    assert np.array_equal(a.reset(), b.reset())
    assert a.get_attr("spec", indices=[1])[0].max_episode_steps == 7
    assert a.env_is_wrapped(gym.wrappers.TimeLimit) == b.env_is_wrapped(gym.wrappers.TimeLimit)
    a.set_attr("my_flag", 3, indices=[0, 2])
    assert a.get_attr("my_flag", indices=[0, 2]) == [3, 3]
    assert a.env_method("get_wrapper_attr", "my_flag", indices=2) == [3]
    a.close()
    b.close()


def test_sb3_adapter_options_and_bad_input():
    SB3VecEnv = _sb3().SB3VecEnv
    a = SB3VecEnv(SyncVectorEnv(_pendulums(2), autoreset_mode=AutoresetMode.SAME_STEP))
    a.set_options({"x_init": 0.5, "y_init": 0.5})
    a.seed(0)
    obs = a.reset()
    assert np.all(np.abs(obs[:, 2]) <= 0.5)  # Pendulum's reset option bounds the velocity
    a.set_options([{"x_init": 0.1}, {"x_init": 0.2}])
    with pytest.raises(ValueError, match="options"):
        a.reset()
    with pytest.raises(ValueError, match="indices"):
        a.get_attr("spec", indices=[5])
    sync = _sb3().make_sb3_vec_env("Pendulum-v1", n_envs=2, seed=4, vectorization_mode="sync")
    assert sync.venv.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert sync.reset().shape == (2, 3)
    sync.close()
    with pytest.raises(ValueError, match="n_envs"):
        _sb3().make_sb3_vec_env("Pendulum-v1", n_envs=0)
    with pytest.raises(ValueError, match="vector_env"):
        SB3VecEnv(_dummy(_pendulums(1)))
    with pytest.raises(ValueError, match="autoreset"):
        SB3VecEnv(SyncVectorEnv(_pendulums(1), autoreset_mode=AutoresetMode.DISABLED))
    a.close()


def test_unbatch_info_inverts_gymnasium_vector_infos():
    unbatch_info = _sb3().unbatch_info
    venv = SyncVectorEnv(_pendulums(3))
    infos: dict = {}
    singles = [{"a": 1.5, "b": np.arange(3.0), "nested": {"c": 7}},
               {"a": 2.5},
               {"b": np.zeros(3), "d": "text", "nested": {"e": True}}]
    for i, inf in enumerate(singles):
        infos = venv._add_info(infos, inf, i)
    for i, inf in enumerate(singles):
        assert_same(unbatch_info(infos, i), inf)
    venv.close()


# --- SB3 adapter on the twolink ids ---------------------------------------------------------------


def _twolink_singles(env_id, n, **kw):
    return [(lambda: gym.make(env_id, **kw)) for _ in range(n)]


def _twolink_vec(env_id, n, mode=AutoresetMode.SAME_STEP, **kw):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point",
                        autoreset_mode=mode, **kw)


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_sb3_adapter_equals_dummy_vec_env_on_torque_env(mode):
    """Episodes end at different steps: envs 1 and 2 spin the arm (terminated, overspeed),
    env 0 holds it (truncated at 0.3 s); terminal observations, infos with the episode's
    metrics, reset infos and the seeds of later episodes all agree."""
    sb3m = _sb3()
    kw = {"duration": 0.3, "scenario": "uncertain"}
    a = sb3m.SB3VecEnv(_twolink_vec("twolink_gym/Torque-v0", 3, mode, **kw))
    b = _dummy(_twolink_singles("twolink_gym/Torque-v0", 3, **kw))
    a.seed(21)
    b.seed(21)
    acts = np.array([[0.1, 0.0], [1.0, 1.0], [-1.0, -0.5]], dtype=np.float32)
    dones = _compare_vec(a, b, lambda t: acts, 70)
    assert dones >= 8
    a.close()
    b.close()


@pytest.mark.parametrize("env_id", ["twolink_gym/Gains-v0", "twolink_gym/Residual-v0"])
def test_sb3_adapter_equals_dummy_vec_env_on_gains_and_residual(env_id):
    sb3m = _sb3()
    kw = {"duration": 0.2, "scenario": "uncertain"}
    a = sb3m.make_sb3_vec_env(env_id, n_envs=2, seed=3, **kw)
    b = _dummy(_twolink_singles(env_id, 2, **kw))
    b.seed(3)
    rng = np.random.default_rng(1)
    acts = rng.uniform(-0.5, 0.5, (40, 2) + a.action_space.shape).astype(np.float32)
    assert _compare_vec(a, b, lambda t: acts[t], 40) >= 2
    assert a.get_attr("controller_name") == ["ncsmc", "ncsmc"]
    assert a.env_is_wrapped(gym.wrappers.TimeLimit) == [False, False]
    a.close()
    b.close()


def test_sb3_adapter_renders_tiled_frames():
    sb3m = _sb3()
    env = sb3m.make_sb3_vec_env("twolink_gym/Residual-v0", n_envs=2, seed=0, duration=0.2,
                                render_mode="rgb_array")
    env.reset()
    img = env.render()
    assert img.shape == (800, 400, 3) and img.dtype == np.uint8  # 2 frames, one above the other
    assert len(env.get_images()) == 2
    env.close()


def test_sb3_model_learns_through_the_adapter():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3 import PPO  # noqa: PLC0415  optional: rl extra

    env = _sb3().make_sb3_vec_env("twolink_gym/Residual-v0", n_envs=2, seed=0, duration=0.2)
    model = PPO("MlpPolicy", env, n_steps=32, batch_size=32, n_epochs=1, seed=0, device="cpu")
    model.learn(200)
    assert model.num_timesteps >= 200
    obs = env.reset()
    act, _ = model.predict(obs, deterministic=True)
    assert act.shape == (2, 2) and np.all(np.abs(act) <= 1.0)
    env.close()


# --- baseline policies ----------------------------------------------------------------------------


def _episode(env, policy, **reset_kw):
    """Run one episode with ``policy``; returns (sum of rewards, last info, steps)."""
    obs, _ = env.reset(**reset_kw)
    total, steps = 0.0, 0
    while True:
        act, state = policy.predict(obs)
        assert state is None
        obs, r, term, trunc, info = env.step(act)
        total += r
        steps += 1
        if term or trunc:
            return total, info, steps


def _assert_metrics_equal(m, ref):
    assert m.keys() == ref.keys()
    for k in ref:
        assert np.array_equal(np.asarray(m[k]), np.asarray(ref[k])), k


@pytest.mark.parametrize("name", ["ncsmc", "nsmc", "smc", "pd"])
def test_zero_residual_is_the_baseline_bit_for_bit(name):
    env = gym.make("twolink_gym/Residual-v0", controller=name, scenario="uncertain",
                   duration=1.0)
    pol = baseline_policy(env, name)
    assert np.array_equal(pol.action, np.zeros(2)) and pol.action.dtype == np.float32
    _, info, steps = _episode(env, pol, options={"scenario_seed": 5})
    ref = tg.simulate(name, scenario="uncertain", seed=5, duration=1.0)
    assert steps == 100 and not ref.diverged
    _assert_metrics_equal(info["metrics"], ref.metrics)


@pytest.mark.parametrize("name,gains", [("ncsmc", None), ("ncsmc", tg.Gains(mu2=60.0, k1=700.0)),
                                        ("smc", None), ("pd", tg.PDGains(Kp=150.0))])
def test_gains_policy_is_the_fixed_gains_run(name, gains):
    for dp in (None, 16):  # one action per episode, and the same action every 20 ms
        env = gym.make("twolink_gym/Gains-v0", controller=name, decision_period=dp,
                       duration=1.0)
        pol = baseline_policy(env, name, gains=gains)
        u = env.unwrapped
        expected = gains if gains is not None else u.base_gains
        # the action selects those gains (to rounding of exp(log)); the run is exactly the
        # run of the gains the action selects
        assert pol.action.dtype == np.float64  # applied at full precision
        chosen = u.gains_from_action(pol.action)
        np.testing.assert_allclose(chosen.as_array(), expected.as_array(), rtol=1e-12)
        _, info, steps = _episode(env, pol, options={"scenario_seed": 0})
        assert steps == (1 if dp is None else 50)
        ref = tg.simulate(name, gains=chosen, scenario="paper", duration=1.0)
        _assert_metrics_equal(info["metrics"], ref.metrics)
        if gains is None:  # the default gains are the range centres: action 0 exactly
            assert np.array_equal(pol.action, np.zeros_like(pol.action))
            _assert_metrics_equal(info["metrics"], tg.simulate(name, duration=1.0).metrics)


def test_policies_batch_over_vector_envs_and_score_with_sb3_evaluate_policy():
    pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.evaluation import evaluate_policy  # noqa: PLC0415  the rl extra

    venv = _twolink_vec("twolink_gym/Gains-v0", 3, duration=0.2)
    pol = baseline_policy(venv, "ncsmc")
    obs, _ = venv.reset(seed=0)
    act, state = pol.predict(obs)
    assert act.shape == (3, 10) and state is None
    assert pol.predict(obs[0])[0].shape == (10,)
    with pytest.raises(ValueError, match="observation"):
        pol.predict(obs[:, :5])
    venv.close()
    # one evaluation function for baselines and agents: SB3's evaluate_policy
    env = _sb3().make_sb3_vec_env("twolink_gym/Residual-v0", n_envs=2, seed=0, duration=0.2)
    pol = baseline_policy(env, "ncsmc")
    with pytest.warns(UserWarning, match="Monitor"):
        rewards, lengths = evaluate_policy(pol, env, n_eval_episodes=2, return_episode_rewards=True,
                                           warn=True)
    single = gym.make("twolink_gym/Residual-v0", duration=0.2)
    direct = []
    for s in (0, 1):  # make_sb3_vec_env(seed=0): env i's first episode is seeded 0 + i
        total, _, steps = _episode(single, pol, seed=s)
        direct.append(total)
    assert lengths == [20, 20]
    np.testing.assert_allclose(sorted(rewards), sorted(direct), rtol=1e-6)
    env.close()


def test_baseline_policy_refuses_what_makes_no_sense():
    gains_env = gym.make("twolink_gym/Gains-v0", duration=0.2)
    with pytest.raises(ValueError, match=r"controller='nsmc'"):
        baseline_policy(gains_env, "nsmc")
    with pytest.raises(ValueError, match="range"):
        baseline_policy(gains_env, "ncsmc", gains=tg.Gains(k1=1e5))
    with pytest.raises(ValueError, match="Gains"):
        baseline_policy(gains_env, "ncsmc", gains=tg.PDGains())
    res_env = gym.make("twolink_gym/Residual-v0", duration=0.2)
    with pytest.raises(ValueError, match="smc"):
        baseline_policy(res_env, "smc")
    with pytest.raises(ValueError, match="gains"):
        baseline_policy(res_env, "ncsmc", gains=tg.Gains(mu1=20.0))
    assert baseline_policy(res_env, "ncsmc", gains=tg.Gains()).gains == tg.Gains()
    with pytest.raises(ValueError, match="torques"):
        baseline_policy(gym.make("twolink_gym/Torque-v0", duration=0.2), "pd")
    with pytest.raises(ValueError, match="name"):
        baseline_policy(res_env, "lqr")
    with pytest.raises(ValueError, match="no gains"):
        baseline_policy(res_env, "passive")
    with pytest.raises(ValueError, match="env"):
        baseline_policy(gym.make("Pendulum-v1"), "ncsmc")


# --- video ----------------------------------------------------------------------------------------


def test_record_video_of_a_short_episode(tmp_path):
    pytest.importorskip("moviepy")
    env = gym.make("twolink_gym/Residual-v0", render_mode="rgb_array", duration=0.3)
    env = RecordVideo(env, str(tmp_path / "videos"), episode_trigger=lambda e: True,
                      name_prefix="arm", disable_logger=True)
    pol = baseline_policy(env, "ncsmc")
    _, _, steps = _episode(env, pol, seed=0)
    env.close()
    videos = list((tmp_path / "videos").glob("arm-episode-0.mp4"))
    assert steps == 30 and len(videos) == 1 and videos[0].stat().st_size > 1000
