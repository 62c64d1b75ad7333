"""Native Gymnasium vector envs: N arms in one BatchSimulator, one kernel call per step.

``GainsVectorEnv``, ``ResidualVectorEnv`` and ``TorqueVectorEnv`` take the same keyword
arguments as their single envs (``GainsEnv``, ... whose docstrings describe actions,
observations and rewards) plus ``num_envs``, ``autoreset_mode`` and ``max_episode_steps``;
``gym.make_vec(id, num_envs=N, vectorization_mode="vector_entry_point", **kwargs)`` builds them.
Arm i behaves exactly as a single env would: the same engine code, and its own random
generator, seeded with ``seed + i`` by ``reset(seed=seed)`` (Gymnasium's ``SyncVectorEnv``
convention), so the vector env's episodes equal N single envs' reset with seeds
``seed, seed + 1, ...``, step for step (tested).

Autoreset (``metadata["autoreset_mode"]``, https://farama.org/Vector-Autoreset-Mode):

- ``NEXT_STEP`` (default): the step after an arm's episode ends resets it, ignoring its action,
  with reward 0 and the reset's info (``scenario_seed``);
- ``SAME_STEP``: an arm whose episode ends is reset within the same step; its last observation
  and info are ``infos["final_obs"]`` (an object array) and ``infos["final_info"]`` (masked by
  ``infos["_final_obs"]``, ``infos["_final_info"]``), exactly as Gymnasium's vector envs do;
- ``DISABLED``: ended arms wait for ``reset(options={"reset_mask": mask})``.

``info`` follows the vector convention: a dict of arrays of length N with a boolean mask
``"_key"`` saying which arms have the key this step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, ClassVar, cast

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .. import layout as L
from ..errors import InputError
from ..metrics import min_samples
from ..rollout import STATUS_REASONS
from ..trajectories import RandomSinusoid, Trajectory
from ..validation import check_finite_array, check_int, check_seed
from ._base import (
    SCENARIO_SEED_HIGH,
    EngineAttributes,
    TwoLinkEnv,
    check_reset_options,
    render_fps_for,
    scenario_seed_option,
    trajectory_reset_option,
)
from .config import EnvConfig, trajectory_for_seed
from .engine import Engine
from .gains import GainsEnv, GainsMethods
from .observation import OBS_CLIP
from .rendering import ArmRenderer
from .residual import ResidualAction, ResidualEnv
from .torque import TorqueAction, TorqueEnv

__all__ = ["TwoLinkVectorEnv", "GainsVectorEnv", "ResidualVectorEnv", "TorqueVectorEnv"]

_STEP_KEYS = ("r_track", "r_chatter", "r_effort", "r_penalty", "t")


def _arm_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Arm ``i``'s entries of a vector info dict (as a single env's info)."""
    out: dict[str, Any] = {}
    for k, v in infos.items():
        if k.startswith("_"):
            continue
        m = infos.get(f"_{k}")
        if m is None or not m[i]:
            continue
        if isinstance(v, dict):
            out[k] = _arm_info(v, i)
        else:
            x = v[i]
            out[k] = x.item() if isinstance(x, np.generic) else x
    return out


class TwoLinkVectorEnv(EngineAttributes, VectorEnv):
    """Base of the native vector envs (module docstring)."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 50,
                                "autoreset_mode": AutoresetMode.NEXT_STEP}
    single_env_class: ClassVar[type[TwoLinkEnv]] = TwoLinkEnv  # type: ignore[type-abstract]  # subclasses set a concrete one

    def __init__(self, num_envs: int = 1, *,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 max_episode_steps: int | None = None, render_mode: str | None = None,
                 parallel: bool | None = None, **options: Any) -> None:
        n = check_int("num_envs", num_envs, low=1)
        try:
            mode = (autoreset_mode if isinstance(autoreset_mode, AutoresetMode)
                    else AutoresetMode(autoreset_mode))
        except ValueError:
            raise InputError(f"autoreset_mode must be one of "
                             f"{[m.value for m in AutoresetMode]} (or an AutoresetMode), got "
                             f"{autoreset_mode!r}") from None
        if render_mode is not None and render_mode != "rgb_array":
            raise InputError(f"render_mode must be None or 'rgb_array' for a vector env, got "
                             f"{render_mode!r}")
        self.config: EnvConfig = EnvConfig.build(self.single_env_class.kind, options)
        self._engine = eng = Engine(self.config, n, parallel=parallel)
        if max_episode_steps is not None:
            max_episode_steps = check_int("max_episode_steps", max_episode_steps, low=1)
            if min(max_episode_steps, eng.n_decisions) * eng.K < min_samples(eng.control_period):
                raise InputError(f"max_episode_steps must give episodes of at least "
                                 f"{min_samples(eng.control_period)} control steps (for the "
                                 f"metrics), got {max_episode_steps}")
        self.max_episode_steps = max_episode_steps
        self._amap = self.single_env_class.make_action_map(self.config, eng)
        self.num_envs = n
        self.autoreset_mode = mode
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "autoreset_mode": mode,
                         "render_fps": render_fps_for(eng)}
        self.single_action_space = self._amap.space
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP,
                                                       (eng.layout.size,), dtype=np.float32)
        self.observation_space = batch_space(self.single_observation_space, n)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._autoreset = np.zeros(n, dtype=np.bool_)
        self._ended = np.ones(n, dtype=np.bool_)  # no episode started yet
        self._steps = np.zeros(n, dtype=np.int64)
        self._scenario_seeds = np.zeros(n, dtype=np.int64)
        self._renderers: list[Any] = [None] * n

    # --- attributes the baselines and adapters use ----------------------------------------------

    @property
    def simulator(self) -> Any:
        """The :class:`~twolink_gym.BatchSimulator` of all N arms (read it only)."""
        return self._engine.sim

    @property
    def scenario_seeds(self) -> np.ndarray:
        """The seed each arm's current world was realised with, (N,)."""
        return self._scenario_seeds.copy()

    @property
    def trajectories(self) -> list[Trajectory]:
        """Each arm's current reference trajectory."""
        return list(self._engine.sim.trajectories)

    def arm_rng_states(self) -> list[dict[str, Any] | None]:
        """Each arm's episode generator state (``bit_generator.state``; None before the arm's
        first reset). Every world an arm draws comes from its generator, so saving these and
        :meth:`set_arm_rng_states` later continues the same stream of worlds (resumed
        training, ``agents/checkpoints.py``)."""
        return [None if g is None else dict(g.bit_generator.state) for g in self._rngs]

    def set_arm_rng_states(self, states: list[dict[str, Any] | None]) -> None:
        """Restore the generators of :meth:`arm_rng_states` (None leaves an arm's as it is);
        each arm's next unseeded reset draws the world the saved env would have drawn next."""
        if not isinstance(states, (list, tuple)) or len(states) != self.num_envs:
            raise InputError(f"states must be a list of {self.num_envs} generator states (one "
                             f"per arm), got {type(states).__name__} of length "
                             f"{len(states) if isinstance(states, (list, tuple)) else '?'}")
        for i, st in enumerate(states):
            if st is None:
                continue
            name = st.get("bit_generator") if isinstance(st, dict) else None
            if not isinstance(name, str) or not hasattr(np.random, name):
                raise InputError(f"states[{i}] is not a numpy bit generator state")
            g = np.random.Generator(getattr(np.random, name)())
            try:
                g.bit_generator.state = st
            except (TypeError, ValueError, KeyError) as exc:
                raise InputError(f"states[{i}] is not a valid {name} state ({exc})") from None
            self._rngs[i] = g

    def episode_record(self, i: int) -> dict[str, np.ndarray]:
        """Arm ``i``'s episode so far: ``t``, true ``q``, ``q_des``, ``tau`` per control step."""
        return self._engine.record(check_int("i", i, low=0, high=self.num_envs - 1))

    # --- reset -------------------------------------------------------------------------------

    def _rng(self, i: int) -> np.random.Generator:
        g = self._rngs[i]
        if g is None:
            g, _ = seeding.np_random(None)
            self._rngs[i] = g
        return g

    def _reset_arms(self, idx: np.ndarray, opts: dict[str, Any]) -> dict[str, Any]:
        """Reset arms ``idx``; returns the vector info of the reset (masked to ``idx``)."""
        n = self.num_envs
        cfg = self.config
        ks = opts.get("_seeds")
        trajs: list[Trajectory] = []
        seeds: list[int] = []
        for r, i in enumerate(idx):
            k = int(ks[r]) if ks is not None else int(self._rng(i).integers(SCENARIO_SEED_HIGH))
            seeds.append(k)
            if "_traj" in opts:
                trajs.append(opts["_traj"][r])
            elif isinstance(cfg.trajectory, RandomSinusoid):
                trajs.append(trajectory_for_seed(cfg.trajectory, k))
            else:
                trajs.append(cfg.trajectory)
        q0 = opts.get("_q0", cfg.q0)
        dq0 = opts.get("_dq0", cfg.dq0)
        eng = self._engine
        eng.reset_arms(idx, seeds, trajs, q0, dq0)
        self._amap.reset(eng, idx)
        self._scenario_seeds[idx] = seeds
        self._autoreset[idx] = False
        self._ended[idx] = False
        self._steps[idx] = 0
        mask = np.zeros(n, dtype=np.bool_)
        mask[idx] = True
        return {"scenario_seed": self._scenario_seeds.copy(), "_scenario_seed": mask}

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Reset all arms (or ``options["reset_mask"]``'s): worlds drawn from each arm's generator.

        ``seed``: an int seeds arm i with ``seed + i``; a list gives one seed (or None) per
        arm. ``options``: ``reset_mask`` (bool (N,)), ``scenario_seed`` (one int or N),
        ``trajectory`` (one or N), ``q0``/``dq0`` ((2,) or (N, 2)).
        """
        n = self.num_envs
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            seeds = [int(seed) + i for i in range(n)]
        elif isinstance(seed, Sequence) and len(seed) == n:
            seeds = list(seed)
        else:
            raise InputError(f"seed must be None, an int or a list of num_envs={n} seeds, got "
                             f"{seed!r}")
        opts = check_reset_options(options, extra=("reset_mask",))
        mask = opts.pop("reset_mask", None)
        if mask is None:
            idx = np.arange(n)
        else:
            if not (isinstance(mask, np.ndarray) and mask.dtype == np.bool_
                    and mask.shape == (n,) and mask.any()):
                raise InputError(f"options['reset_mask'] must be a bool numpy array of shape "
                                 f"({n},) with at least one True, got {mask!r}")
            idx = np.flatnonzero(mask)
        for i in idx:
            if seeds[i] is not None:
                self._rngs[i], _ = seeding.np_random(check_seed(f"seed (arm {i})", seeds[i],
                                                                allow_none=False))
        inner: dict[str, Any] = {}
        if "scenario_seed" in opts:
            inner["_seeds"] = self._per_arm_ints(opts["scenario_seed"], idx)
        if "trajectory" in opts:
            t = opts["trajectory"]
            tl = list(t) if isinstance(t, (list, tuple)) else [t] * n
            if len(tl) != n:
                raise InputError(f"options['trajectory'] must be one trajectory or {n}")
            inner["_traj"] = [trajectory_reset_option(tl[i]) for i in idx]
        for nm in ("q0", "dq0"):
            if nm in opts:
                arr = check_finite_array(f"options[{nm!r}]", opts[nm], (2,))
                if arr.shape == (n, 2):
                    arr = arr[idx]
                elif arr.shape != (2,):
                    raise InputError(f"options[{nm!r}] must have shape (2,) or ({n}, 2), got "
                                     f"{arr.shape}")
                inner[f"_{nm}"] = arr
        info = self._reset_arms(idx, inner)
        return self._engine.obs.copy(), info

    def _per_arm_ints(self, value: Any, idx: np.ndarray) -> list[int]:
        n = self.num_envs
        if isinstance(value, (Sequence, np.ndarray)) and not isinstance(value, str):
            vals = list(value)
            if len(vals) != n:
                raise InputError(f"options['scenario_seed'] must be one int or {n}, got "
                                 f"{len(vals)}")
            return [scenario_seed_option(vals[i]) for i in idx]
        k = scenario_seed_option(value)
        return [k] * len(idx)

    # --- step --------------------------------------------------------------------------------

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                          dict[str, Any]]:
        """Step all arms one decision period (module docstring for autoreset and infos)."""
        n = self.num_envs
        eng = self._engine
        mode = self.autoreset_mode
        if mode == AutoresetMode.NEXT_STEP:
            stepping = ~self._autoreset
            if (self._ended & stepping).any():
                raise ResetNeeded("call reset() before step()")
        else:
            stepping = np.ones(n, dtype=np.bool_)
            if self._ended.any():
                raise ResetNeeded("call reset() before step() (autoreset_mode DISABLED: reset "
                                  "ended arms with options={'reset_mask': mask})")
        a = self._amap.check(actions, n)
        self._amap.apply(eng, a)
        eng.active[:] = stepping
        eng.step()
        sim = eng.sim
        ok = sim.status == L.STATUS_OK
        terminated = stepping & ~ok
        self._steps += stepping
        full = eng.pos >= eng.n_total
        if self.max_episode_steps is not None:
            full |= self._steps >= self.max_episode_steps
        truncated = stepping & ok & full
        ended = terminated | truncated
        reward = np.where(stepping, eng.reward, 0.0)
        penalty = np.zeros(n)
        for i in np.flatnonzero(terminated):
            penalty[i] = -eng.penalty_for(int(i))
        reward += penalty
        terms = eng.terms
        infos: dict[str, Any] = {"r_track": terms[:, 0].copy(), "r_chatter": terms[:, 1].copy(),
                                 "r_effort": terms[:, 2].copy(), "r_penalty": penalty,
                                 "t": sim.tick * eng.dt}
        for k in _STEP_KEYS:
            infos[f"_{k}"] = stepping.copy()
        for i in np.flatnonzero(ended):
            self._add_info(infos, self._end_info(int(i)), int(i))
        obs = eng.obs
        if mode == AutoresetMode.NEXT_STEP:
            if self._autoreset.any():
                idx = np.flatnonzero(self._autoreset)
                self._merge(infos, self._reset_arms(idx, {}))
            self._autoreset = ended
        elif mode == AutoresetMode.SAME_STEP:
            if ended.any():
                idx = np.flatnonzero(ended)
                final = {"final_obs": np.full(n, None, dtype=object),
                         "_final_obs": ended.copy(),
                         "final_info": {}, "_final_info": ended.copy()}
                for i in idx:
                    final["final_obs"][i] = obs[i].copy()
                    self._add_info(final["final_info"], _arm_info(infos, int(i)), int(i))
                for k in list(infos):
                    if k.startswith("_"):
                        infos[k] = infos[k] & ~ended
                self._strip(infos)
                infos.update(final)
                self._merge(infos, self._reset_arms(idx, {}))
        else:
            self._ended |= ended
        return obs.copy(), reward, terminated, truncated, infos

    def _end_info(self, i: int) -> dict[str, Any]:
        eng = self._engine
        status = int(eng.sim.status[i])
        out: dict[str, Any] = {}
        if status != L.STATUS_OK:
            out["status"] = status
            out["diverged_reason"] = STATUS_REASONS.get(status, "unknown")
        if self.config.episode_metrics:  # as the single env: inf metrics however early it ended
            out["metrics"] = eng.metrics(i)
        return out

    @staticmethod
    def _strip(infos: dict[str, Any]) -> None:
        """Drop keys no arm has any more (their mask is all False)."""
        for k in [k for k in infos if not k.startswith("_")]:
            m = infos.get(f"_{k}")
            if m is not None and not m.any():
                del infos[k], infos[f"_{k}"]

    @staticmethod
    def _merge(infos: dict[str, Any], extra: dict[str, Any]) -> None:
        for k, v in extra.items():
            if k.startswith("_"):
                continue
            m = extra[f"_{k}"]
            if k in infos:
                infos[k] = np.where(m, v, infos[k])
                infos[f"_{k}"] = infos[f"_{k}"] | m
            else:
                infos[k], infos[f"_{k}"] = v, m

    # --- render and close --------------------------------------------------------------------

    def render(self) -> tuple[Any, ...] | None:
        """One rgb_array frame per arm (``render_mode="rgb_array"``), as SyncVectorEnv does."""
        if self.render_mode is None:
            gym.logger.warn("render() called without render_mode='rgb_array'")
            return None
        eng = self._engine
        sim = eng.sim
        frames = []
        for i in range(self.num_envs):
            if self._renderers[i] is None:
                lim = np.where(np.isfinite(sim.torque_limit[i]), sim.torque_limit[i],
                               eng.torque_scale)
                self._renderers[i] = ArmRenderer(sim.scenarios[i].arm, lim, "rgb_array",
                                                 self.metadata["render_fps"])
            t = float(sim.tick[i]) * eng.dt
            q_des = sim.trajectories[i].evaluate(t)[0]
            frames.append(self._renderers[i].render(sim.q[i], q_des, eng.last_tau[i].copy(), t))
        return tuple(frames)

    def close_extras(self, **kwargs: Any) -> None:
        for r in self._renderers:
            if r is not None:
                r.close()
        self._renderers = [None] * self.num_envs


class GainsVectorEnv(GainsMethods, TwoLinkVectorEnv):
    """N ``GainsEnv`` arms in one batched kernel call per step (see ``GainsEnv``)."""

    single_env_class = GainsEnv


class ResidualVectorEnv(TwoLinkVectorEnv):
    """N ``ResidualEnv`` arms in one batched kernel call per step (see ``ResidualEnv``)."""

    single_env_class = ResidualEnv

    @property
    def residual_scale(self) -> float:
        """N m of residual torque at action 1 (every arm)."""
        return cast(ResidualAction, self._amap).scale


class TorqueVectorEnv(TwoLinkVectorEnv):
    """N ``TorqueEnv`` arms in one batched kernel call per step (see ``TorqueEnv``)."""

    single_env_class = TorqueEnv

    @property
    def torque_scale(self) -> np.ndarray:
        """N m of torque at action 1, per joint (a copy)."""
        return cast(TorqueAction, self._amap).scale.copy()
