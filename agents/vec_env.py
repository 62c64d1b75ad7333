"""A stable-baselines3 ``VecEnv`` over a Gymnasium ``VectorEnv`` (needs the ``rl`` extra).

stable-baselines3 does not accept a Gymnasium :class:`gymnasium.vector.VectorEnv`: its models
want SB3's own :class:`~stable_baselines3.common.vec_env.VecEnv`, which differs in four ways
(``stable_baselines3/common/vec_env/base_vec_env.py`` and ``dummy_vec_env.py``, 2.9):

- ``reset()``: Gymnasium returns ``(obs, infos)`` and takes seeds as arguments; SB3 returns
  ``obs`` only (infos in ``reset_infos``) and takes seeds from ``seed(s)`` beforehand (env i
  gets ``s + i``, at the next reset only).
- ``step(a)``: Gymnasium returns ``obs, rewards, terminated, truncated, infos`` with ``infos``
  one dict of arrays and ``_key`` masks; SB3 returns ``obs, rewards (float32), dones, infos``
  with ``infos`` a list of one dict per env.
- the end of an episode: Gymnasium in SAME_STEP mode resets at once and puts the last obs and
  info in ``infos["final_obs"]`` / ``infos["final_info"]`` (NEXT_STEP resets on the next
  ``step`` call); SB3 returns the reset obs, with the last one in
  ``infos[i]["terminal_observation"]`` and ``infos[i]["TimeLimit.truncated"] = truncated and
  not terminated`` (set at every step).
- attributes and methods: Gymnasium's sync vector env has ``get_attr``/``set_attr``/``call``
  for all envs; SB3 has ``get_attr``/``set_attr``/``env_method``/``env_is_wrapped`` with
  ``indices``.

:class:`SB3VecEnv` translates, step for step, so that a model trained through it sees exactly
what :class:`~stable_baselines3.common.vec_env.DummyVecEnv` over the same single envs would show
it (tests/test_env_extras.py checks this). Vector envs in SAME_STEP autoreset mode are
translated directly. In NEXT_STEP mode the adapter resets the finished envs itself with
``reset(options={"reset_mask": done})`` (Gymnasium 1.x's partial reset; the vector env must
support it), so they do not lose a step. DISABLED is refused.

Sub-envs' attributes and methods (``get_attr``, ``set_attr``, ``env_method``,
``env_is_wrapped``) are those of the sub-env objects when the vector env has them
(``SyncVectorEnv.envs``: exactly DummyVecEnv's behaviour), else go through the vector env's
``get_attr``/``set_attr``/``call`` for all envs at once (``AsyncVectorEnv``). A native vector
env that steps all its arms in one object (twolink-gym's ``GainsVectorEnv`` ...) has no
sub-env objects: then an attribute is the vector env's own, the same for every index,
``set_attr`` needs all indices, and ``env_method`` calls the vector env's method ONCE and
returns its result for every requested index.

Seeds and options for the next reset are kept by the adapter itself (:meth:`SB3VecEnv.seed`,
:meth:`SB3VecEnv.set_options`, :attr:`SB3VecEnv.pending_seeds`), with SB3's semantics, and
:meth:`SB3VecEnv.drop_pending_seeds` forgets the seeds not yet used (``twolink train --resume``:
SB3's ``load`` seeds the env, the resumed run continues each arm's own generator instead).

This module imports stable_baselines3 at its top (the ``rl`` extra); it lives in ``agents`` so
that the simulator package ``twolink_gym`` never imports stable-baselines3.
"""

from __future__ import annotations

from collections.abc import Sequence
from copy import deepcopy
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from stable_baselines3.common.env_util import is_wrapped
from stable_baselines3.common.vec_env.base_vec_env import (
    VecEnv,
    VecEnvIndices,
    VecEnvObs,
    VecEnvStepReturn,
)

from twolink_gym.errors import InputError

__all__ = ["SB3VecEnv", "make_sb3_vec_env", "unbatch_info"]


def unbatch_info(infos: dict[str, Any], i: int) -> dict[str, Any]:
    """Env ``i``'s info dict out of a Gymnasium vector ``infos`` (the inverse of
    ``VectorEnv._add_info``): keys whose ``_key`` mask is set for ``i``, recursing into nested
    dicts; arrays are copied so the result does not alias the vector env's buffers."""
    out: dict[str, Any] = {}
    for key, value in infos.items():
        if key.startswith("_") and key[1:] in infos:
            continue  # a mask
        mask = infos.get(f"_{key}")
        if mask is not None and not bool(mask[i]):
            continue
        if isinstance(value, dict):
            out[key] = unbatch_info(value, i)
        elif isinstance(value, np.ndarray) and value.ndim >= 1:
            item = value[i]
            out[key] = item.copy() if isinstance(item, np.ndarray) else item
        else:  # not batched (a vector env may add scalars for all envs)
            out[key] = deepcopy(value)
    return out


def _autoreset_mode(venv: VectorEnv) -> AutoresetMode:
    mode = venv.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
    if isinstance(mode, str):
        mode = AutoresetMode(mode)
    return mode


class SB3VecEnv(VecEnv):
    """A Gymnasium ``VectorEnv`` seen as a stable-baselines3 ``VecEnv`` (conventions above).

    Parameters
    ----------
    vector_env
        A :class:`gymnasium.vector.VectorEnv` (``gym.make_vec``, a native vector env, or
        ``SyncVectorEnv``) whose ``metadata["autoreset_mode"]`` is SAME_STEP or NEXT_STEP,
        with array (``Box``) observations.
        The adapter owns it: ``close()`` closes it.
    """

    def __init__(self, vector_env: VectorEnv) -> None:
        if not isinstance(vector_env, VectorEnv):
            raise InputError(f"vector_env must be a gymnasium.vector.VectorEnv, got "
                             f"{type(vector_env).__name__}")
        mode = _autoreset_mode(vector_env)
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise InputError(f"vector_env: autoreset mode must be SAME_STEP or NEXT_STEP, got "
                             f"{mode}")
        if not isinstance(vector_env.single_observation_space, gym.spaces.Box):
            raise InputError(f"vector_env: observation space must be a Box (array "
                             f"observations), got {vector_env.single_observation_space}")
        self.venv = vector_env
        self.autoreset_mode = mode
        self._actions: np.ndarray | None = None
        super().__init__(vector_env.num_envs, vector_env.single_observation_space,
                         vector_env.single_action_space)
        self.metadata = dict(vector_env.metadata)
        self.pending_seeds: list[int | None] = [None] * self.num_envs
        """The seeds of the next :meth:`reset` (env i's; None: continue its generator)."""
        self.pending_options: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        """The options of the next :meth:`reset` (one dict per env, ``{}``: none)."""

    # --- core API -----------------------------------------------------------------------------

    def _seed_arg(self) -> int | list[int | None] | None:
        seeds = list(self.pending_seeds)
        if all(s is None for s in seeds):
            return None
        first = seeds[0]
        if first is not None and seeds == [first + i for i in range(self.num_envs)]:
            return int(first)  # what VecEnv.seed() produces: one int for the vector env
        return seeds

    def _options_arg(self) -> dict[str, Any] | None:
        opts = self.pending_options
        if not any(opts):
            return None
        if any(o != opts[0] for o in opts[1:]):
            raise InputError("set_options: a Gymnasium vector env takes one options dict for all "
                             "its envs; got different options per env")
        return deepcopy(opts[0])

    def reset(self) -> VecEnvObs:
        """Reset every env (with the seeds of :meth:`seed` and the options of
        ``set_options``, used once) and return the observations; infos go to
        ``reset_infos``."""
        obs, infos = self.venv.reset(
            seed=self._seed_arg(),  # type: ignore[arg-type]  # Gymnasium takes a list too
            options=self._options_arg())
        self.reset_infos = [unbatch_info(infos, i) for i in range(self.num_envs)]
        self.drop_pending_seeds()
        self.pending_options = [{} for _ in range(self.num_envs)]
        self._actions = None
        return np.array(obs, copy=True)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait() called without step_async() after reset()")
        obs, rew, terminated, truncated, infos = self.venv.step(self._actions)
        self._actions = None
        obs = np.array(obs, copy=True)
        terminated = np.asarray(terminated, dtype=bool)
        truncated = np.asarray(truncated, dtype=bool)
        dones = terminated | truncated
        n = self.num_envs
        if self.autoreset_mode == AutoresetMode.SAME_STEP:
            final_obs = infos.get("final_obs", ())
            final_info = infos.get("final_info", {})
            out = []
            for i in range(n):
                if dones[i]:
                    info = unbatch_info(final_info, i)
                    info["terminal_observation"] = final_obs[i]
                    self.reset_infos[i] = unbatch_info(
                        {k: v for k, v in infos.items()
                         if k not in ("final_obs", "_final_obs", "final_info", "_final_info")},
                        i)
                else:
                    info = unbatch_info(infos, i)
                info["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
                out.append(info)
        else:  # NEXT_STEP: reset the finished envs now, as SB3 expects
            out = [unbatch_info(infos, i) for i in range(n)]
            if dones.any():
                new_obs, reset_infos = self.venv.reset(options={"reset_mask": dones.copy()})
                for i in map(int, np.flatnonzero(dones)):
                    out[i]["terminal_observation"] = obs[i].copy()
                    self.reset_infos[i] = unbatch_info(reset_infos, i)
                obs[dones] = np.asarray(new_obs)[dones]
            for i in range(n):
                out[i]["TimeLimit.truncated"] = bool(truncated[i] and not terminated[i])
        return obs, np.asarray(rew, dtype=np.float32).copy(), dones, out

    def close(self) -> None:
        self.venv.close()

    # --- attributes and methods ----------------------------------------------------------------

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            indices = range(self.num_envs)
        elif isinstance(indices, (int, np.integer)):
            indices = [int(indices)]
        idx = [int(i) for i in indices]
        for i in idx:
            if not 0 <= i < self.num_envs:
                raise InputError(f"indices must be in [0, {self.num_envs - 1}], got {i}")
        return idx

    def _sub_envs(self) -> list[gym.Env] | None:
        """The sub-env objects of a sync vector env (``venv.envs``), else None."""
        envs = getattr(self.venv, "envs", None)
        return list(envs) if isinstance(envs, (list, tuple)) else None

    def _calls(self) -> Any:
        """The vector env as one with ``get_attr``/``set_attr``/``call`` (:meth:`_has_call`)."""
        return self.venv

    def _has_call(self) -> bool:
        return all(callable(getattr(self.venv, m, None)) for m in ("get_attr", "set_attr",
                                                                   "call"))

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """Attribute ``attr_name`` of the envs at ``indices`` (see the module docstring)."""
        idx = self._indices(indices)
        envs = self._sub_envs()
        if envs is not None:  # as DummyVecEnv does
            return [envs[i].get_wrapper_attr(attr_name) for i in idx]
        if self._has_call():
            values = self._calls().get_attr(attr_name)
            return [values[i] for i in idx]
        value = getattr(self.venv, attr_name)
        return [value for _ in idx]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set ``attr_name`` on the envs at ``indices`` (all envs of a native vector env)."""
        idx = self._indices(indices)
        envs = self._sub_envs()
        if envs is not None:  # as DummyVecEnv does
            for i in idx:
                setattr(envs[i], attr_name, value)
            return
        if len(idx) != self.num_envs:
            raise InputError("set_attr: this vector env sets an attribute on all its envs at "
                             "once; indices must select all of them")
        if self._has_call():
            self._calls().set_attr(attr_name, value)
        else:
            setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """Call ``method_name`` of the envs at ``indices`` (see the module docstring)."""
        idx = self._indices(indices)
        envs = self._sub_envs()
        if envs is not None:  # as DummyVecEnv does
            return [envs[i].get_wrapper_attr(method_name)(*method_args, **method_kwargs)
                    for i in idx]
        if self._has_call():
            if len(idx) != self.num_envs:
                raise InputError("env_method: this vector env calls a method on all its envs at "
                                 "once; indices must select all of them")
            return list(self._calls().call(method_name, *method_args, **method_kwargs))
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """Whether each env is wrapped in ``wrapper_class`` (a native vector env: never)."""
        idx = self._indices(indices)
        envs = self._sub_envs()
        if envs is None:
            return [False for _ in idx]
        return [is_wrapped(envs[i], wrapper_class) for i in idx]

    def get_images(self) -> Sequence[np.ndarray | None]:
        """One rgb frame per env (from the vector env's ``render()``)."""
        if self.render_mode != "rgb_array":
            return [None for _ in range(self.num_envs)]
        frames: Any = self.venv.render()
        if frames is None:
            return [None for _ in range(self.num_envs)]
        if isinstance(frames, np.ndarray) and frames.ndim == 3:  # one frame for all
            return [frames]
        return list(frames)

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seeds for the next :meth:`reset`: env i gets ``seed + i`` (SB3's ``VecEnv.seed``:
        ``None`` draws the first seed from numpy's global generator). Returns them."""
        if seed is None:  # as SB3's VecEnv.seed: a fresh first seed, so that envs differ
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max,  # noqa: NPY002
                                         dtype=np.uint32))
        self.pending_seeds = [int(seed) + i for i in range(self.num_envs)]
        return list(self.pending_seeds)

    def drop_pending_seeds(self) -> None:
        """Forget the seeds given by :meth:`seed` and not yet used: the next :meth:`reset`
        continues each env's own generator (what :meth:`reset` does after using them)."""
        self.pending_seeds = [None] * self.num_envs

    def set_options(self, options: list[dict[str, Any]] | dict[str, Any] | None = None
                    ) -> None:
        """Options for the next :meth:`reset` (SB3's ``VecEnv.set_options``: one dict for all
        envs, or a list of one per env; a Gymnasium vector env takes one for all)."""
        if options is None:
            options = {}
        if isinstance(options, dict):
            self.pending_options = deepcopy([options] * self.num_envs)
        else:
            self.pending_options = deepcopy(list(options))


def make_sb3_vec_env(env_id: str, n_envs: int = 1, seed: int | None = None,
                     **env_kwargs: Any) -> SB3VecEnv:
    """``gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point",
    autoreset_mode=SAME_STEP, **env_kwargs)`` wrapped in :class:`SB3VecEnv`, seeded with
    ``seed`` for its first reset (env i gets ``seed + i``).

    For ids without a native vector env pass ``vectorization_mode="sync"`` in ``env_kwargs``
    (then Gymnasium's ``SyncVectorEnv`` is used with SAME_STEP autoreset)."""
    if isinstance(n_envs, bool) or not isinstance(n_envs, (int, np.integer)) or n_envs < 1:
        raise InputError(f"n_envs must be an integer >= 1, got {n_envs!r}")
    mode = env_kwargs.pop("vectorization_mode", "vector_entry_point")
    if mode == "vector_entry_point":
        venv = gym.make_vec(env_id, num_envs=int(n_envs), vectorization_mode=mode,
                            autoreset_mode=AutoresetMode.SAME_STEP, **env_kwargs)
    else:
        venv = gym.make_vec(env_id, num_envs=int(n_envs), vectorization_mode=mode,
                            vector_kwargs={"autoreset_mode": AutoresetMode.SAME_STEP},
                            **env_kwargs)
    env = SB3VecEnv(venv)
    if seed is not None:
        env.seed(seed)
    return env

