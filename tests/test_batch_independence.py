"""A world's metrics do not depend on the worlds that share its batch (agents/episodes.py).

For every kind of policy -- an SB3 zip (the shipped SAC agent), a portable agent (its numpy
export), a baseline controller through the env, the batched kernel of ``twolink_gym.evaluate``
and a policy that only has ``predict`` -- a batch of N worlds gives each world the same bits
as N runs of one. Before the fix, the shipped zip's batch of worlds 9001-9003 differed from the
three runs alone by ~1 % of ``tv_rate`` over 10 s (torch's matrix product blocks a batch of
rows differently from one row: actions differ by up to ~2e-6, and the closed loop grows that).
"""

from __future__ import annotations

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.metrics import METRIC_KEYS

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

import torch

from agents.actor import row_forward
from agents.episodes import baseline_entry, make_env, row_actions, run_episodes
from agents.formats import load_agent
from agents.model_io import shipped_model
from agents.portable import shipped_portable

WORLDS = (9001, 9002, 9003)
DURATION = 3.0


def _same_bits(batch, alone, j):
    for key in METRIC_KEYS:
        assert np.array_equal(batch.metrics[key][j], alone.metrics[key][0]), key
    assert batch.returns[j] == alone.returns[0]
    for part in batch.parts:
        assert batch.parts[part][j] == alone.parts[part][0], part
    assert batch.diverged[j] == alone.diverged[0]


def _check(policy, env_id, kwargs):
    batch = run_episodes(policy, env_id, kwargs, WORLDS)
    for j, k in enumerate(WORLDS):
        _same_bits(batch, run_episodes(policy, env_id, kwargs, [k]), j)
    return batch


@pytest.fixture(scope="module")
def zip_agent():
    model, settings = load_agent(shipped_model())
    kwargs = dict(settings.env_kwargs, duration=DURATION)
    return model, settings.env_id, kwargs


def test_sb3_zip_batch_of_n_equals_n_runs_of_one(zip_agent):
    model, env_id, kwargs = zip_agent
    batch = _check(model, env_id, kwargs)
    assert np.all(np.isfinite(batch.metrics["tv_rate"]))


def test_portable_agent_batch_of_n_equals_n_runs_of_one():
    policy, settings = load_agent(shipped_portable())
    _check(policy, settings.env_id, dict(settings.env_kwargs, duration=DURATION))


def test_baseline_controller_batch_of_n_equals_n_runs_of_one(zip_agent):
    _, _, kwargs = zip_agent
    entry = baseline_entry("ncsmc", kwargs)
    _check(entry.policy, entry.env_id, entry.env_kwargs)


def test_kernel_evaluate_batch_of_n_equals_n_runs_of_one():
    gains = [tg.Gains(), tg.Gains(mu2=60.0)]
    batch = tg.evaluate("ncsmc", gains=gains, scenario="uncertain", seeds=WORLDS,
                        duration=DURATION)
    for g, gain in enumerate(gains):
        for j, k in enumerate(WORLDS):
            one = tg.evaluate("ncsmc", gains=[gain], scenario="uncertain", seeds=[k],
                              duration=DURATION)
            for key in METRIC_KEYS:
                assert np.array_equal(batch.metrics[key][g, j], one.metrics[key][0, 0]), key


class _BatchSized:
    """A policy whose action depends on its batch's size, as a batched BLAS product's last
    bits do (here plainly: the action shrinks by 1e-3 per other observation)."""

    def __init__(self, inner):
        self.inner = inner

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        action, _ = self.inner.predict(observation, deterministic=deterministic)
        return action * np.float32(1.0 - 1e-3 * (len(observation) - 1)), None


def test_a_policy_with_only_predict_is_asked_one_observation_at_a_time(zip_agent):
    model, env_id, kwargs = zip_agent
    wrapped = _BatchSized(model)
    batch = _check(wrapped, env_id, kwargs)
    # the wrapper alone is the model alone: its predict saw one observation at a time
    _same_bits(batch, run_episodes(model, env_id, kwargs, [WORLDS[0]]), 0)


def test_row_forward_is_sb3_predict_of_each_observation_alone(zip_agent):
    model, env_id, kwargs = zip_agent
    env = make_env(env_id, kwargs)
    obs = [env.reset(options={"scenario_seed": WORLDS[0]})[0]]
    for _ in range(200):
        action, _ = model.predict(obs[-1], deterministic=True)
        obs.append(env.step(action)[0])
    env.close()
    rows = np.stack(obs).astype(np.float32)
    torch.set_num_threads(1)
    alone = np.stack([model.predict(rows[r:r + 1], deterministic=True)[0][0]
                      for r in range(len(rows))])
    ours = row_forward(model)(rows)
    assert ours.dtype == np.float32 and np.array_equal(ours, alone)
    # and SB3's batch is not: the reason for all this (if torch ever blocks a batch as it
    # does one row, this fails and the row-at-a-time forward is no longer needed)
    batched = model.predict(rows, deterministic=True)[0]
    assert not np.array_equal(batched, alone)


def test_row_actions_picks_one_call_only_for_batch_invariant_policies(zip_agent):
    model, _, kwargs = zip_agent
    calls = []

    class Counting:
        batch_invariant = True

        def predict(self, observation, state=None, episode_start=None, deterministic=True):
            calls.append(len(observation))
            return np.zeros((len(observation), 2), np.float32), None

    act = row_actions(Counting())
    out = act(np.zeros((3, 20), np.float32), np.ones(3, bool))
    assert out.shape == (3, 2) and calls == [3]
    calls.clear()
    Counting.batch_invariant = False
    row_actions(Counting())(np.zeros((3, 20), np.float32), np.ones(3, bool))
    assert calls == [1, 1, 1]
