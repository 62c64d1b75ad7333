"""The native vector envs: one batched kernel call per step, N single envs'
episodes step for step, Gymnasium's autoreset modes and info conventions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.error import ResetNeeded
from gymnasium.vector import AutoresetMode

import twolink_gym as tg
from twolink_gym.envs import ENV_ENTRY_POINTS as ENV_IDS
from twolink_gym.envs import GainsVectorEnv, ResidualVectorEnv, TorqueVectorEnv

N = 3
KW = {"scenario": "uncertain", "trajectory": "random", "duration": 0.2}


def _make_vec(env_id, n=N, **kw):
    return gym.make_vec(env_id, num_envs=n, vectorization_mode="vector_entry_point", **kw)


def _eq(x, y) -> bool:
    if isinstance(x, dict):
        return x.keys() == y.keys() and all(_eq(x[k], y[k]) for k in x)
    return np.array_equal(np.asarray(x), np.asarray(y))


def _check_masks(infos: dict, n: int) -> None:
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        m = infos[f"_{k}"]
        assert m.dtype == np.bool_ and m.shape == (n,), k
        if isinstance(v, dict):
            _check_masks(v, n)
        else:
            assert len(v) == n, k


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_make_vec_gives_the_native_vector_env(env_id):
    venv = _make_vec(env_id)
    want = {"Gains": GainsVectorEnv, "Residual": ResidualVectorEnv, "Torque": TorqueVectorEnv}
    assert isinstance(venv, want[env_id.split("/")[1].split("-")[0]])
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.simulator.n_arms == N and venv.num_envs == N
    single = gym.make(env_id).unwrapped
    assert venv.single_action_space == single.action_space
    assert venv.single_observation_space == single.observation_space
    assert venv.action_space.shape == (N,) + single.action_space.shape
    assert venv.controller_name == single.controller_name
    assert venv.base_gains == single.base_gains


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_episodes_equal_n_single_envs_step_for_step(env_id, mode):
    venv = _make_vec(env_id, autoreset_mode=mode, **KW)
    assert venv.metadata["autoreset_mode"] == mode
    envs = [gym.make(env_id, **KW) for _ in range(N)]
    vo, vi = venv.reset(seed=10)
    single = [e.reset(seed=10 + i) for i, e in enumerate(envs)]
    np.testing.assert_array_equal(vo, np.stack([o for o, _ in single]))
    assert list(vi["scenario_seed"]) == [i["scenario_seed"] for _, i in single]
    rng = np.random.default_rng(0)
    pending = [False] * N
    ends = 0
    for step in range(75):
        a = rng.uniform(-0.5, 0.5, venv.action_space.shape).astype(np.float32)
        vo, vr, vte, vtr, vinf = venv.step(a)
        _check_masks(vinf, N)
        for i, e in enumerate(envs):
            if pending[i]:  # NEXT_STEP: this step resets arm i and ignores its action
                o, info = e.reset()
                r, te, tr = 0.0, False, False
                pending[i] = False
                assert vinf["_scenario_seed"][i] and vinf["scenario_seed"][i] == \
                    info["scenario_seed"]
                assert not vinf["_r_track"][i]
            else:
                o, r, te, tr, info = e.step(a[i])
                if te or tr:
                    ends += 1
                    if mode == AutoresetMode.NEXT_STEP:
                        pending[i] = True
                        got = {k: vinf[k][i] for k in ("r_track", "r_chatter", "r_effort")}
                        assert _eq(got, {k: info[k] for k in got})
                        assert _eq({k: v[i] for k, v in vinf["metrics"].items()
                                    if not k.startswith("_")}, info["metrics"])
                    else:
                        assert vinf["_final_obs"][i] and vinf["_final_info"][i]
                        np.testing.assert_array_equal(vinf["final_obs"][i], o)
                        fin = vinf["final_info"]
                        assert _eq({k: fin["metrics"][k][i] for k in info["metrics"]},
                                   info["metrics"])
                        assert fin["r_track"][i] == info["r_track"]
                        o, reset_info = e.reset()
                        assert vinf["scenario_seed"][i] == reset_info["scenario_seed"]
                        assert not vinf.get("_r_track", np.zeros(N, bool))[i]
                else:
                    assert vinf["_r_track"][i] and vinf["r_track"][i] == info["r_track"]
            np.testing.assert_array_equal(vo[i], o)
            assert (vr[i], vte[i], vtr[i]) == (r, te, tr), (step, i)
    assert ends >= 2 * N  # two episodes per arm went through their ends


def test_one_kernel_call_per_step_for_all_arms():
    venv = _make_vec("twolink_gym/Residual-v0", n=8)
    sim = venv.simulator
    calls = []
    orig = sim.step
    sim.step = lambda *a, **k: calls.append(a) or orig(*a, **k)
    venv.reset(seed=0)
    for _ in range(5):
        venv.step(np.zeros((8, 2), dtype=np.float32))
    assert len(calls) == 5 and all(c[0] == venv.decision_period for c in calls)
    assert venv.simulator is sim


def test_parallel_stepping_equals_serial_bit_for_bit():
    """Kernel and reward/observation pass spread over threads (more than 4 arms) give the very
    same episodes as one thread."""
    out = []
    for parallel in (True, False):
        venv = _make_vec("twolink_gym/Residual-v0", n=6, parallel=parallel, **KW)
        assert venv.simulator.parallel is parallel
        venv.reset(seed=4)
        rng = np.random.default_rng(0)
        steps = [venv.step(rng.uniform(-1, 1, (6, 2)).astype(np.float32))[:4]
                 for _ in range(30)]
        out.append(steps)
    for a, b in zip(*out, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


def test_one_arm_diverging_terminates_only_it_and_is_reset_next_step():
    venv = _make_vec("twolink_gym/Gains-v0")
    venv.reset(seed=0)
    a = np.zeros((N, 10))
    a[1] = venv.action_from_gains(tg.Gains(mu2=120.0))  # unstable (gain_ranges docstring)
    for _ in range(500):
        obs, r, te, tr, info = venv.step(a)
        assert np.all(np.isfinite(obs)) and np.all(np.isfinite(r))
        if te.any():
            break
    assert list(te) == [False, True, False] and not tr.any()
    assert info["_diverged_reason"][1] and not info["_status"][0]
    assert info["diverged_reason"][1] == tg.STATUS_REASONS[info["status"][1]]
    assert info["metrics"]["diverged"][1] and np.all(np.isinf(info["metrics"]["rms_error"][1]))
    assert r[1] < 100 * r[0] and info["r_penalty"][1] < 0 == info["r_penalty"][0]
    obs, r, te, tr, info = venv.step(a)
    assert r[1] == 0.0 and not te[1] and info["_scenario_seed"][1]
    assert not info["_scenario_seed"][0] and info["_r_track"][0]


def test_divergence_in_the_first_step_gives_the_same_info_as_the_single_env():
    """A 10 kN m torque on `ideal` loses the arm within the first decision period: the single
    env and the vector env both end the episode with inf metrics and the same reason."""
    kw = {"scenario": "ideal", "torque_scale": 1e4}
    env = gym.make("twolink_gym/Torque-v0", **kw).unwrapped
    env.reset(seed=0)
    _, r1, te1, _, info1 = env.step(np.ones(2, dtype=np.float32))
    venv = _make_vec("twolink_gym/Torque-v0", n=1, autoreset_mode=AutoresetMode.SAME_STEP, **kw)
    venv.reset(seed=0)
    _, r, te, _, infos = venv.step(np.ones((1, 2), dtype=np.float32))
    assert te1 and te[0] and info1["t"] < 0.02
    final = infos["final_info"]
    assert final["_metrics"][0] and np.all(np.isinf(final["metrics"]["tv_rate"][0]))
    assert np.all(np.isinf(info1["metrics"]["tv_rate"])) and info1["metrics"]["diverged"]
    assert final["diverged_reason"][0] == info1["diverged_reason"]
    assert r[0] == r1


def test_max_episode_steps_and_reset_mask_and_disabled_autoreset():
    venv = _make_vec("twolink_gym/Residual-v0", max_episode_steps=60,
                     autoreset_mode=AutoresetMode.DISABLED)
    venv.reset(seed=0)
    zeros = np.zeros((N, 2), dtype=np.float32)
    for _ in range(59):
        _, _, te, tr, _ = venv.step(zeros)
        assert not (te.any() or tr.any())
    _, _, te, tr, info = venv.step(zeros)
    assert tr.all() and not te.any()
    assert info["metrics"]["duration"][0] == pytest.approx(60 * 8 * 1.25e-3)
    with pytest.raises(ResetNeeded):
        venv.step(zeros)
    mask = np.array([True, False, True])
    obs, info = venv.reset(options={"reset_mask": mask, "scenario_seed": 5})
    assert list(info["_scenario_seed"]) == list(mask) and info["scenario_seed"][0] == 5
    with pytest.raises(ResetNeeded):
        venv.step(zeros)  # arm 1 still waits
    venv.reset(options={"reset_mask": ~mask})
    venv.step(zeros)


def test_vector_bad_input():
    with pytest.raises(ValueError, match="autoreset_mode"):
        _make_vec("twolink_gym/Residual-v0", autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        ResidualVectorEnv(num_envs=0)
    with pytest.raises(ValueError, match="bogus"):
        _make_vec("twolink_gym/Residual-v0", bogus=3)
    with pytest.raises(ValueError, match="episode_metrics"):  # a 37 GiB record
        ResidualVectorEnv(num_envs=1024, duration=1000.0)
    ResidualVectorEnv(num_envs=1024, duration=1000.0, episode_metrics=False)
    with pytest.raises(ValueError, match="max_episode_steps"):
        _make_vec("twolink_gym/Residual-v0", max_episode_steps=1)
    venv = _make_vec("twolink_gym/Residual-v0")
    with pytest.raises(ResetNeeded):
        venv.step(np.zeros((N, 2)))
    venv.reset(seed=0)
    for bad in (np.zeros(2), np.full((N, 2), np.nan), np.full((N, 2), 2.0)):
        with pytest.raises(ValueError, match="action"):
            venv.step(bad)
    with pytest.raises(ValueError, match="reset_mask"):
        venv.reset(options={"reset_mask": [True] * N})
    with pytest.raises(ValueError, match="seed"):
        venv.reset(seed=[1, 2])


def test_vector_rgb_array_render():
    pytest.importorskip("twolink_gym.envs.rendering")
    venv = _make_vec("twolink_gym/Torque-v0", render_mode="rgb_array")
    venv.reset(seed=0)
    frames = venv.render()
    assert len(frames) == N and all(f.dtype == np.uint8 and f.ndim == 3 for f in frames)
    venv.close()


def test_arm_rng_states_continue_the_stream_of_worlds():
    """Saving the arms' generators and restoring them in a new env replays the next worlds."""
    kw = dict(scenario="uncertain", trajectory="random", duration=0.2)
    a = ResidualVectorEnv(3, **kw)
    a.reset(seed=11)
    saved = a.arm_rng_states()
    assert all(isinstance(s, dict) for s in saved)
    a.reset()  # unseeded: every arm draws its next world from its generator
    nxt = (a.scenario_seeds, [t.to_dict() if hasattr(t, "to_dict") else repr(t)
                              for t in a.trajectories])
    b = ResidualVectorEnv(3, **kw)
    b.reset(seed=999)  # another stream ...
    b.set_arm_rng_states(saved)  # ... replaced by the saved one
    b.reset()
    assert np.array_equal(b.scenario_seeds, nxt[0])
    assert [t.to_dict() if hasattr(t, "to_dict") else repr(t) for t in b.trajectories] == nxt[1]
    c = ResidualVectorEnv(3, **kw)
    c.reset(seed=999)
    c.reset()
    assert not np.array_equal(c.scenario_seeds, nxt[0])  # the comparison can fail
    with pytest.raises(ValueError, match="states must be a list of 3"):
        b.set_arm_rng_states(saved[:2])
    with pytest.raises(ValueError, match=r"states\[1\] is not a numpy bit generator state"):
        b.set_arm_rng_states([None, {"bit_generator": "Nope"}, None])
    with pytest.raises(ValueError, match=r"states\[0\] is not a valid PCG64 state"):
        b.set_arm_rng_states([{"bit_generator": "PCG64", "state": 3}, None, None])
