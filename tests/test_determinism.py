"""Determinism (the simulator and the envs): same seed, same result, bit for bit.

Each claim and the test that pins it (in this file unless a file is named):

==  =====================================================  ======================================
#   claim                                                  test
==  =====================================================  ======================================
1   ``Scenario.realize(seed)``: the same seed, the same    test_simulate.py::
    world                                                  test_realize_is_deterministic_per_seed
2   ``simulate``: the same seed, the same rollout (every   test_simulate_same_seed_same_rollout
    array and metric)
3   ... in two fresh processes too, one with 1 numba       test_fresh_processes_give_the_same_
    thread and another hash seed: the sha256 of a          digests
    simulate run, an env episode and an evaluate batch
    equal this process's
4   different seeds on ``uncertain``: different worlds     test_seeds_differ_on_uncertain_and_
    and rollouts (8 seeds, pairwise); on ``paper``         not_on_paper
    (nothing drawn) the seed changes nothing
5   ``BatchSimulator``: the same seeds, the same record    test_kernel.py::
                                                           test_seeds_reproducible_and_distinct
6   ``BatchSimulator``: any split into chunks, any record  test_chunked_stepping_equals_one_call
    mode per chunk, mixed controllers, an arm lost         (hypothesis, 15 examples); test_kernel
    inside a chunk, serial or parallel == one call         .py::test_chunked_stepping_equals_one_
                                                           shot (one arm, fixed split)
7   ``BatchSimulator``: resuming with new gains == a       test_batch.py::test_resume_from_saved_
    fresh run set up the same                              state_with_new_gains_is_bitwise
8   ``BatchSimulator``: parallel == serial                 test_kernel.py::
                                                           test_serial_equals_parallel_bitwise
9   ``evaluate``: parallel == serial for any block size;   test_evaluate_parallel_serial_and_
    == ``simulate`` per member                             blocks; test_properties.py::test_
                                                           evaluate_is_finite_or_flagged_and_
                                                           equals_simulate
10  envs: the same seed, the same episode (two fresh       test_envs.py::
    envs)                                                  test_same_seed_same_episode_bit_for_bit
11  envs: ``reset(seed)`` again on a used env replays      test_reset_seed_again_replays_the_
    the episodes; unseeded resets after it continue the    episode
    generator the same way
12  vector envs: ``reset(seed)`` again replays; parallel   test_vector_reset_seed_again_and_
    == serial for every env kind                           parallel_equals_serial; test_vector_
                                                           env.py::test_parallel_stepping_equals_
                                                           serial_bit_for_bit (Residual-v0)
13  vector env == N single envs                            test_properties.py::test_vector_env_
                                                           equals_single_envs; test_vector_env.py
==  =====================================================  ======================================

The tuning study and the first updates of a training run have their own tests
(test_tuning.py::test_same_seed_same_study_bit_for_bit, test_agents.py::
test_same_seed_same_model, test_agents_faults.py::test_same_seed_gives_bit_identical_first_updates).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import twolink_gym as tg
from twolink_gym import layout as L
from twolink_gym.envs import ENV_ENTRY_POINTS as ENV_IDS

ARRAYS = ("t", "q", "dq", "q_des", "dq_des", "tau", "q_meas", "dq_meas", "sliding")


def _same(x, y) -> bool:
    """Deep bitwise equality (dicts, sequences, arrays and scalars; NaN equals NaN)."""
    if isinstance(x, dict):
        return isinstance(y, dict) and x.keys() == y.keys() and all(_same(x[k], y[k]) for k in x)
    if isinstance(x, (tuple, list)):
        return len(x) == len(y) and all(_same(a, b) for a, b in zip(x, y, strict=True))
    a, b = np.asarray(x), np.asarray(y)
    return a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


# --- simulate -------------------------------------------------------------------------------------


@pytest.mark.parametrize("controller", ["ncsmc", "sta"])
def test_simulate_same_seed_same_rollout(controller):
    kw = dict(scenario="uncertain", seed=123, duration=1.0, trajectory="circle")
    a, b = tg.simulate(controller, **kw), tg.simulate(controller, **kw)
    for name in ARRAYS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert _same(a.metrics, b.metrics)
    assert a.scenario == b.scenario and a.diverged == b.diverged


def test_seeds_differ_on_uncertain_and_not_on_paper():
    seeds = range(8)
    runs = [tg.simulate("ncsmc", scenario="uncertain", seed=s, duration=0.5) for s in seeds]
    for i in seeds:
        for j in range(i):
            assert runs[i].scenario != runs[j].scenario, (i, j)
            assert not np.array_equal(runs[i].tau, runs[j].tau), (i, j)
            assert not np.array_equal(runs[i].metrics["rms_error"], runs[j].metrics["rms_error"])
    paper = [tg.simulate("ncsmc", scenario="paper", seed=s, duration=0.5) for s in (0, 1, 99)]
    for p in paper[1:]:
        assert np.array_equal(p.tau, paper[0].tau) and _same(p.metrics, paper[0].metrics)


# --- across processes -----------------------------------------------------------------------------

WORKLOAD = r'''
import hashlib, json
import numpy as np
import gymnasium as gym
import twolink_gym as tg

def _h(*arrays):
    d = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        d.update(str((a.dtype.str, a.shape)).encode())
        d.update(a.tobytes())
    return d.hexdigest()

def digests():
    run = tg.simulate("ncsmc", scenario="uncertain", seed=7, duration=1.0, trajectory="circle")
    out = {"simulate": _h(run.t, run.q, run.dq, run.tau, run.q_meas, run.dq_meas, run.sliding,
                          *[np.asarray(run.metrics[k]) for k in tg.METRIC_KEYS])}
    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain", trajectory="random",
                   duration=0.5)
    obs, info = env.reset(seed=3)
    rng = np.random.default_rng(0)
    parts, rewards = [obs], []
    while True:
        obs, r, te, tr, info = env.step(rng.uniform(-1, 1, 2).astype(np.float32))
        parts.append(obs)
        rewards.append(r)
        if te or tr:
            break
    rec = env.unwrapped.episode_record()
    out["env"] = _h(np.stack(parts), np.array(rewards), rec["q"], rec["tau"],
                    np.array([info["scenario_seed"] if "scenario_seed" in info else -1]))
    res = tg.evaluate("ncsmc", [tg.Gains(), tg.Gains(k1=300.0), tg.Gains(mu2=200.0)],
                      scenario="uncertain", seeds=[1, 2, 3], duration=0.5, parallel=True)
    out["evaluate"] = _h(res.diverged, res.status, *[res.metrics[k] for k in tg.METRIC_KEYS])
    return out

if __name__ == "__main__":
    print(json.dumps(digests()))
'''


def _digests_here() -> dict[str, str]:
    ns: dict = {"__name__": "workload"}
    exec(compile(WORKLOAD, "<workload>", "exec"), ns)
    return ns["digests"]()


def test_fresh_processes_give_the_same_digests():
    """Two fresh interpreters (two subprocesses in all): one with the default environment, one
    with ``NUMBA_NUM_THREADS=1`` and another ``PYTHONHASHSEED``; both print the same sha256 of
    the same simulate run, env episode and evaluate batch as this process computes."""
    here = _digests_here()
    envs = [dict(os.environ),
            dict(os.environ, NUMBA_NUM_THREADS="1", PYTHONHASHSEED="12345")]
    for env in envs:
        out = subprocess.run([sys.executable, "-c", WORKLOAD], env=env, capture_output=True,
                             text=True, timeout=300, check=False)
        assert out.returncode == 0, out.stderr
        got = json.loads(out.stdout.strip().splitlines()[-1])
        assert got == here, (env.get("NUMBA_NUM_THREADS"), got, here)
    assert len(set(here.values())) == 3


# --- BatchSimulator: chunks -----------------------------------------------------------------------

CHUNK_CONTROLLERS = [tg.NCSMC(), tg.NSMC(gains=tg.Gains(Kr=10.0)), tg.SuperTwisting(),
                     tg.NCSMC(gains=tg.Gains(mu2=200.0)),  # loses the arm in 0.2 s (overspeed)
                     tg.PDGravity(), tg.SMC()]
N_TOTAL = 400  # control steps (0.5 s)


def _batch(parallel: bool) -> tg.BatchSimulator:
    sim = tg.BatchSimulator(CHUNK_CONTROLLERS, "uncertain",
                            seeds=list(range(len(CHUNK_CONTROLLERS))), parallel=parallel)
    sim.reset()
    sim.set_residual(np.tile([0.5, -0.3], (len(CHUNK_CONTROLLERS), 1)))
    return sim


_ONE_CALL: dict[str, np.ndarray] = {}


def _one_call() -> dict[str, np.ndarray]:
    if not _ONE_CALL:
        sim = _batch(parallel=False)
        rec, done = sim.step(N_TOTAL)
        _ONE_CALL.update(rec=rec, done=done, **{a: getattr(sim, a).copy() for a in
                                               ("x", "sens", "cstate", "tick", "status")})
        assert sim.diverged[3] and not sim.diverged[[0, 1, 2, 4, 5]].any()
    return _ONE_CALL


@settings(max_examples=15, deadline=None, derandomize=True, database=None,
          suppress_health_check=[HealthCheck.too_slow])
@given(cuts=st.lists(st.integers(1, N_TOTAL - 1), max_size=6, unique=True),
       modes=st.lists(st.sampled_from(["full", "compact", False]), min_size=7, max_size=7),
       parallel=st.booleans())
def test_chunked_stepping_equals_one_call(cuts, modes, parallel):
    """400 control steps of six arms (four controller types, one arm lost mid-way) split at
    random points, each chunk recorded in a random mode, serial or parallel: the same record
    (where recorded), steps done and final state as one serial call."""
    ref = _one_call()
    sim = _batch(parallel)
    bounds = [0, *sorted(cuts), N_TOTAL]
    done_total = np.zeros(sim.n_arms, dtype=np.int64)
    for c, (lo, hi) in enumerate(zip(bounds[:-1], bounds[1:], strict=True)):
        rec, done = sim.step(hi - lo, record=modes[c])
        want = ref["rec"][:, lo:hi]
        if modes[c] == "full":
            assert _same(rec, want), (lo, hi)
        elif modes[c] == "compact":
            for rc, r in ((L.RC_Q, L.R_Q), (L.RC_QD, L.R_QD), (L.RC_TAU, L.R_TAU)):
                assert _same(rec[..., rc:rc + 2], want[..., r:r + 2]), (lo, hi)
        else:
            assert rec is None
        done_total += done
    assert np.array_equal(done_total, ref["done"])
    for a in ("x", "sens", "cstate", "tick", "status"):
        assert np.array_equal(getattr(sim, a), ref[a]), a


# --- evaluate -------------------------------------------------------------------------------------


def test_evaluate_parallel_serial_and_blocks():
    gains = [tg.Gains(), tg.Gains(k1=300.0, mu2=20.0), tg.Gains(mu2=200.0), tg.Gains(Kr=5.0)]
    kw = dict(scenario="uncertain", seeds=[0, 5, 9], duration=0.5)
    ref = tg.evaluate("ncsmc", gains, parallel=False, block=128, **kw)
    assert ref.diverged.any() and not ref.diverged.all()
    for parallel, block in ((True, 128), (True, 5), (False, 1), (True, 12)):
        res = tg.evaluate("ncsmc", gains, parallel=parallel, block=block, **kw)
        assert _same(res.metrics, ref.metrics), (parallel, block)
        assert np.array_equal(res.status, ref.status) and np.array_equal(res.diverged,
                                                                           ref.diverged)


# --- envs -----------------------------------------------------------------------------------------

ENV_KW = {"scenario": "uncertain", "trajectory": "random", "duration": 0.3}
KIND_KW = {"twolink_gym/Residual-v0": {"action_filter_hz": 5.0},  # state carried across steps
           "twolink_gym/Gains-v0": {"decision_period": 8}}


def _env_kw(env_id: str) -> dict:
    return {**ENV_KW, **KIND_KW.get(env_id, {})}


def _episodes(env, seed, actions, n_episodes, options=None):
    """``reset(seed=seed, options=options)`` then ``n_episodes`` episodes (later resets plain)."""
    out = [env.reset(seed=seed, options=options)]
    k = 0
    for e in range(n_episodes):
        if e:
            out.append(env.reset())
        while True:
            step = env.step(actions[k % len(actions)])
            k += 1
            out.append(step)
            if step[2] or step[3]:
                break
    return out


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_reset_seed_again_replays_the_episode(env_id):
    """The same env object, used for other episodes in between (bang-bang actions, one episode
    started off the reference and lost), then ``reset(seed)`` again: the same three episodes,
    info and metrics included, as in a fresh env."""
    env = gym.make(env_id, **_env_kw(env_id))
    rng = np.random.default_rng(1)
    acts = rng.uniform(-1, 1, (200,) + env.action_space.shape).astype(np.float32)
    first = _episodes(env, 42, acts, 3)
    bang = np.ones((50,) + env.action_space.shape, dtype=np.float32)
    other = _episodes(env, 7, bang, 2, {"q0": [3.5, 0.0]})  # other worlds, actions, start
    assert any(x[2] for x in other if len(x) == 5)  # one of them lost the arm
    again = _episodes(env, 42, acts, 3)
    assert _same(first, again)
    fresh = _episodes(gym.make(env_id, **_env_kw(env_id)), 42, acts, 3)
    assert _same(first, fresh)
    seeds = [x[1]["scenario_seed"] for x in first if len(x) == 2]
    assert len(set(seeds)) == 3  # the unseeded resets drew new worlds


@pytest.mark.parametrize("env_id", list(ENV_IDS))
def test_vector_reset_seed_again_and_parallel_equals_serial(env_id):
    def run(venv, seed):
        out = [venv.reset(seed=seed)]
        rng = np.random.default_rng(2)
        for _ in range(60):
            out.append(venv.step(rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32)))
        return out

    make = lambda parallel: gym.make_vec(  # noqa: E731
        env_id, num_envs=6, vectorization_mode="vector_entry_point", parallel=parallel,
        **_env_kw(env_id))
    serial, par = make(False), make(True)
    assert par.simulator.parallel and not serial.simulator.parallel
    a = run(serial, 5)
    run(serial, 11)
    assert _same(run(serial, 5), a)  # reset(seed) again on the used vector env
    assert _same(run(par, 5), a)  # numba's threads: the same episodes
