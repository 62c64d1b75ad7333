"""ONE evaluation function for trained agents and baseline controllers alike: the episodes.

:func:`run_episodes` plays a policy -- anything with SB3's ``predict(obs, state,
episode_start, deterministic)``: an SB3 model or a :class:`twolink_gym.envs.policies
.BaselinePolicy` -- for one episode on each held-out world. A world is a ``scenario_seed``:
``reset(options={"scenario_seed": k})`` gives the world of ``simulate(..., seed=k)``. The
episodes run side by side in one unwrapped single env per seed, and the policy acts
deterministically at every decision step on each of them *as if it were alone*
(:func:`row_actions`): a world's metrics are the same bits whatever other worlds share the
call, so ``--seeds 9001-9003`` gives each world what ``--seeds 9001`` ... give one at a time.

Per episode it keeps the env's final ``info["metrics"]`` (equal to ``Rollout.metrics``: the
metrics of docs/design.md §5 per joint on the true angles, whole window t >= 0), the env return
and its parts (tracking, chattering, effort, divergence penalty; the reward of the
twolink envs), and, for one chosen seed, the episode's record at every control
step (true tracking error and applied torque) for the figure.

:func:`evaluate_policies` runs several :class:`PolicyEntry` (each on its own env) over the
same seeds; :mod:`agents.report` turns the result into tables, JSON and figures, and
:func:`agents.evaluate` (``twolink evaluate``) puts the two together.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from twolink_gym.envs.policies import baseline_policy
from twolink_gym.errors import InputError
from twolink_gym.metrics import METRIC_KEYS

from .actor import row_forward

__all__ = ["EpisodeResults", "PolicyEntry", "baseline_entry", "evaluate_policies",
           "make_env", "row_actions", "run_episodes", "COMMON_ENV_KEYS"]

COMMON_ENV_KEYS = ("scenario", "trajectory", "duration", "decision_period", "q0", "dq0",
                   "reward_weights", "reward_refs", "preview")
"""Env settings every twolink env shares (so a baseline can be run on an agent's world and
reward definition)."""

REWARD_PARTS = ("track", "chatter", "effort", "penalty")


def make_env(env_id: str, env_kwargs: dict[str, Any]) -> Any:
    """The unwrapped single env ``env_id`` with ``env_kwargs`` (episode metrics on): a
    twolink env (typed ``Any``: its own attributes such as ``observation_layout`` are used)."""
    kwargs = dict(env_kwargs)
    kwargs["episode_metrics"] = True
    return gym.make(env_id, disable_env_checker=True, **kwargs).unwrapped


@dataclass
class EpisodeResults:
    """One policy's episodes on ``seeds``.

    ``metrics[key]`` (S, 2) per seed and joint (inf where the episode diverged);
    ``returns`` (S,) the undiscounted env return; ``parts[name]`` (S,) its parts
    (:data:`REWARD_PARTS`, each <= 0; they sum to the return); ``diverged`` (S,) and
    ``reasons`` (S,) (None or the env's ``diverged_reason``); ``record``: the episode at every
    control step for ``record_seed`` (``t``, ``q``, ``q_des``, ``tau``, ``error`` = q_des - q),
    or None.
    """

    seeds: tuple[int, ...]
    metrics: dict[str, np.ndarray]
    returns: np.ndarray
    parts: dict[str, np.ndarray]
    diverged: np.ndarray
    reasons: list[str | None]
    steps: int
    record: dict[str, np.ndarray] | None = None
    record_seed: int | None = None

    def mean(self, key: str) -> np.ndarray:
        """Metric ``key`` per joint, averaged over the episodes (2,)."""
        return self.metrics[key].mean(axis=0)

    def overall(self, key: str) -> float:
        """Metric ``key`` averaged over episodes and joints."""
        return float(self.metrics[key].mean())


def row_actions(policy: Any) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The deterministic actions of ``policy`` for a batch of observations (n, obs_dim), each
    observation computed on its own, so that a world's episode is the same bits whatever
    other worlds share its batch.

    A matrix product of a batch (torch's or a BLAS's) picks its blocking, and so the order of
    its sums, from the number of rows: the same observation beside other ones gets an action
    that differs in its last bits (up to ~2e-6 for the shipped residual agent's torch actor,
    whose rows differ once the batch holds 2 or more), and in a closed loop that grows into
    another trajectory (about 1 % of ``tv_rate`` over 10 s). So:

    - a policy that says its batch cannot matter (``batch_invariant = True``: the baselines,
      a portable agent, whose numpy forward multiplies one row at a time) gets one call;
    - an SB3 model whose actor is a plain MLP (SAC, TD3, PPO with ``MlpPolicy``) runs its
      actor's layers on one observation at a time (:func:`agents.actor.row_forward`: the same
      float32 operations as its ``predict``): the action of ``predict`` on that observation
      alone, bit for bit, for about an eighth of a ``predict`` call;
    - any other policy is asked ``predict`` one observation at a time.

    The result is (n, act_dim); ``episode_start`` (n,) is passed on to ``predict``.
    """
    if getattr(policy, "batch_invariant", False) is True:
        def batch(obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
            actions, _ = policy.predict(obs, episode_start=starts, deterministic=True)
            return np.asarray(actions).reshape(len(obs), -1)
        return batch
    sb3 = sys.modules.get("stable_baselines3")
    if sb3 is not None and isinstance(policy, sb3.common.base_class.BaseAlgorithm):
        try:
            forward = row_forward(policy)
        except InputError:  # no plain MLP (gSDE, another features extractor): its predict
            pass
        else:
            return lambda obs, starts: forward(obs)

    def rows(obs: np.ndarray, starts: np.ndarray) -> np.ndarray:
        out = [np.asarray(policy.predict(obs[r:r + 1], episode_start=starts[r:r + 1],
                                         deterministic=True)[0]).reshape(-1)
               for r in range(len(obs))]
        return np.stack(out)
    return rows


@contextmanager
def one_torch_thread() -> Iterator[None]:
    """torch on one intra-op thread inside the block (if torch is loaded), restored after.

    A network's output depends in its last bits on how many threads split its sums; in a
    closed loop such a difference grows into another trajectory. So an agent is always
    evaluated on one thread, as training validates it (``train.torch_threads`` = 1): the same
    model gives the same numbers in ``twolink evaluate``, a notebook and the training curve."""
    torch = sys.modules.get("torch")
    if torch is None:
        yield
        return
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(n)


def run_episodes(policy: Any, env_id: str, env_kwargs: dict[str, Any], seeds: Sequence[int],
                 *, record_seed: int | None = None) -> EpisodeResults:
    """Play ``policy`` deterministically for one episode on every world in ``seeds``.

    At each decision step the episodes still running act on their observations, each as if
    alone (:func:`row_actions`), with torch on one thread (:func:`one_torch_thread`): a world's
    results do not depend on the other seeds. Diverged episodes end early (terminated); their
    metrics are inf and the reason is kept.
    """
    with one_torch_thread():
        return _run_episodes(policy, env_id, env_kwargs, seeds, record_seed)


def _run_episodes(policy: Any, env_id: str, env_kwargs: dict[str, Any], seeds: Sequence[int],
                  record_seed: int | None) -> EpisodeResults:
    seeds = tuple(int(s) for s in seeds)
    if not seeds:
        raise InputError("seeds must hold at least one seed")
    if record_seed is not None and record_seed not in seeds:
        raise InputError(f"record_seed must be one of the seeds {list(seeds)}, got {record_seed}")
    envs = [make_env(env_id, env_kwargs) for _ in seeds]
    try:
        n = len(seeds)
        obs = np.stack([env.reset(options={"scenario_seed": k})[0]
                        for env, k in zip(envs, seeds, strict=True)])
        running = np.ones(n, dtype=bool)
        returns = np.zeros(n)
        parts = {p: np.zeros(n) for p in REWARD_PARTS}
        metrics: list[dict[str, Any] | None] = [None] * n
        reasons: list[str | None] = [None] * n
        diverged = np.zeros(n, dtype=bool)
        record = None
        steps = 0
        episode_start = np.ones(n, dtype=bool)
        act = row_actions(policy)
        while running.any():
            idx = np.flatnonzero(running)
            actions = act(obs[idx], episode_start[idx])
            episode_start[:] = False
            steps += 1
            for r, i in enumerate(idx):
                o, rew, term, trunc, info = envs[i].step(actions[r])
                obs[i] = o
                returns[i] += rew
                parts["track"][i] += info["r_track"]
                parts["chatter"][i] += info["r_chatter"]
                parts["effort"][i] += info["r_effort"]
                parts["penalty"][i] += info["r_penalty"]
                if term or trunc:
                    running[i] = False
                    metrics[i] = info["metrics"]
                    diverged[i] = bool(term)
                    reasons[i] = info.get("diverged_reason") if term else None
                    if seeds[i] == record_seed:
                        rec = envs[i].episode_record()
                        rec["error"] = rec["q_des"] - rec["q"]
                        record = rec
        done = [m for m in metrics if m is not None]  # every episode ended: all set
        out = {k: np.stack([np.asarray(m[k], dtype=np.float64) for m in done])
               for k in METRIC_KEYS}
        return EpisodeResults(seeds=seeds, metrics=out, returns=returns, parts=parts,
                              diverged=diverged, reasons=reasons, steps=steps, record=record,
                              record_seed=record_seed)
    finally:
        for env in envs:
            env.close()


@dataclass
class PolicyEntry:
    """A policy to evaluate and the env it runs on.

    ``kind``: ``"agent"`` or ``"baseline"``; ``source``: where it came from (model path,
    gains file or ``"paper gains"``) for the tables.
    """

    name: str
    policy: Any
    env_id: str
    env_kwargs: dict[str, Any]
    kind: str = "agent"
    source: str = ""
    extra: dict[str, Any] = field(default_factory=dict)


def baseline_entry(name: str, common_kwargs: dict[str, Any], gains: Any = None,
                   label: str | None = None, source: str = "") -> PolicyEntry:
    """Baseline controller ``name`` (with ``gains``: a gain set, dict or file; None: the
    paper's / the controller's defaults) as the zero residual of a ``Residual-v0`` whose base
    is that controller. ``common_kwargs`` are the world and reward settings
    (:data:`COMMON_ENV_KEYS`) of the env the agents run on, so the baseline's episodes are
    ``simulate(name, gains, seed=k)`` bit for bit and its return is on the same reward."""
    kwargs = {k: v for k, v in common_kwargs.items() if k in COMMON_ENV_KEYS}
    kwargs["controller"] = name
    if gains is not None:
        kwargs["gains"] = gains if not hasattr(gains, "to_dict") else gains.to_dict()
    env = make_env("twolink_gym/Residual-v0", kwargs)
    try:
        policy = baseline_policy(env, name)
        kwargs["gains"] = env.base_gains.to_dict() if env.base_gains is not None else None
    finally:
        env.close()
    return PolicyEntry(name=label or name, policy=policy, env_id="twolink_gym/Residual-v0",
                       env_kwargs=kwargs, kind="baseline", source=source)


def evaluate_policies(entries: Sequence[PolicyEntry], seeds: Sequence[int], *,
                      record_seed: int | None = None) -> dict[str, EpisodeResults]:
    """Run every entry on the same ``seeds`` (names must be unique); results by name."""
    names = [e.name for e in entries]
    if len(set(names)) != len(names):
        raise InputError(f"policy names must be unique, got {names}")
    return {e.name: run_episodes(e.policy, e.env_id, e.env_kwargs, seeds,
                                 record_seed=record_seed) for e in entries}
