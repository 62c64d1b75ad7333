"""Baseline policies with stable-baselines3's ``predict`` API, so that one evaluation function
scores the paper's controllers and trained agents alike.

A baseline is the compiled controller itself, run by the env's own kernel; the policy only
has to give the action that leaves it alone:

- ``Residual-v0`` whose base controller is X (gains: the env's ``base_gains``): baseline X is
  the zero residual at every step (Residual-v0 with zero actions is ``simulate(X, gains=...)``
  bit for bit).
- ``Gains-v0`` with ``controller=X``: baseline X with gains G (default: the env's
  ``base_gains``) is the constant action ``action_from_gains(G)``; G must lie in the env's
  ranges (``ValueError`` otherwise).

Names: ``"ncsmc"``, ``"nsmc"``, ``"smc"``, ``"pd"`` (PD + gravity), and any other compiled
controller with gains (``"blsmc"``, ``"sta"``). A baseline makes sense on an env only when the
env runs that controller: NSMC on an NCSMC env is not an NCSMC gain set (its mu1 = mu2 = 0 lies
outside Gains-v0's log-uniform ranges), so ask for ``Gains-v0(controller="nsmc")`` or
``Residual-v0(controller="nsmc")`` instead; :func:`baseline_policy` raises ``ValueError`` with
that advice. ``Torque-v0`` has no baseline action (its action replaces the controller).

Policies are stateless: ``predict(obs)`` takes one observation (obs_dim,) or a batch
(n_envs, obs_dim) and returns ``(action, None)``, the action of shape (act_dim,) or
(n_envs, act_dim); ``state``, ``episode_start`` and ``deterministic`` are accepted and ignored,
as SB3's ``evaluate_policy`` passes them. The zero residual is float32 (the action space's
dtype). A gains action is float64, which the envs apply at full precision, so the run has the
gains asked for to ~1e-13 relative; cast it to float32 for a member of the float32 action space
(``Box.contains`` refuses float64 arrays), at the cost of rounding the gains by up to ~2e-7
relative (exp of a rounded log).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from gymnasium.vector import VectorEnv

from ..controllers import CONTROLLERS
from ..errors import InputError
from ..params import GainSet
from .gains import GainsEnv
from .residual import ResidualEnv
from .torque import TorqueEnv
from .vector import GainsVectorEnv, ResidualVectorEnv, TorqueVectorEnv

__all__ = ["BASELINES", "BaselinePolicy", "baseline_policy"]

BASELINES = ("ncsmc", "nsmc", "smc", "pd")
"""The env baselines: the paper's three sliding-mode controllers and PD + gravity (every
other compiled controller with gains works the same way). Not ``reproduce``'s extra
controllers (``twolink_gym.reproduce.EXTRA_CONTROLLERS``)."""


class BaselinePolicy:
    """A constant action with SB3's ``predict`` signature (see the module docstring).

    ``action`` is one env's action (act_dim,); ``observation_shape`` one env's observation
    shape. ``name``, ``gains`` and ``env_id`` say which baseline this is (for logs and saved
    results).
    """

    batch_invariant: ClassVar[bool] = True
    """An observation's action does not depend on the rest of its batch (it is constant)."""

    def __init__(self, action: np.ndarray, observation_shape: tuple[int, ...], *, name: str,
                 gains: GainSet | None, env_id: str | None) -> None:
        action = np.asarray(action)
        if action.ndim != 1 or not np.all(np.isfinite(action)):
            raise InputError(f"action must be a finite 1-d array, got {action!r}")
        self.action = action.copy()
        self.action.setflags(write=False)
        self.observation_shape = tuple(int(s) for s in observation_shape)
        self.name = name
        self.gains = gains
        self.env_id = env_id

    def __repr__(self) -> str:
        return (f"BaselinePolicy(name={self.name!r}, gains={self.gains!r}, env_id="
                f"{self.env_id!r}, action={self.action.tolist()!r})")

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The action for one observation (obs_dim,) or a batch (n_envs, obs_dim), and None."""
        obs = np.asarray(observation)
        shape = self.observation_shape
        if obs.shape == shape:
            return self.action.copy(), None
        if obs.ndim == len(shape) + 1 and obs.shape[1:] == shape:
            return np.tile(self.action, (obs.shape[0], 1)), None
        raise InputError(f"observation must have shape {shape} or (n_envs, *{shape}), got "
                         f"{obs.shape}")


_SINGLE_ENVS: tuple[type, ...] = (GainsEnv, ResidualEnv, TorqueEnv)
_VECTOR_ENVS: tuple[type, ...] = (GainsVectorEnv, ResidualVectorEnv, TorqueVectorEnv)


def _core(env: Any) -> Any:
    """The object holding the env's configuration: an unwrapped single env or a native
    vector env (through gym wrappers, Gymnasium sync vector envs, SB3 VecEnvs)."""
    single, vector = _SINGLE_ENVS, _VECTOR_ENVS
    if isinstance(env, gym.Env):
        u = env.unwrapped
        if isinstance(u, single):
            return u
    elif isinstance(env, VectorEnv):
        vu = env.unwrapped if hasattr(env, "unwrapped") else env
        if isinstance(vu, vector):
            return vu
        subs = getattr(vu, "envs", None)
        if subs:
            return _core(subs[0])
    else:
        inner = getattr(env, "venv", None)  # SB3VecEnv or an SB3 VecEnvWrapper
        if inner is not None:
            return _core(inner)
        subs = getattr(env, "envs", None)  # SB3 DummyVecEnv
        if subs:
            return _core(subs[0])
    raise InputError(f"env must be a twolink_gym env (Gains-v0, Residual-v0, Torque-v0, their "
                     f"vector envs, or a Gymnasium/SB3 vector env of them), got "
                     f"{type(env).__name__}")


def _spaces(u: Any) -> tuple[Any, Any]:
    """One env's (observation space, action space) of a single or a native vector env."""
    if isinstance(u, VectorEnv):
        return u.single_observation_space, u.single_action_space
    return u.observation_space, u.action_space


def _gains_for(name: str, gains: Any) -> GainSet | None:
    """``gains`` as a gain set of controller ``name`` (None stays None); a path is loaded."""
    if gains is None:
        return None
    gt = CONTROLLERS[name].gains_type
    if gt is None:  # baseline_policy refuses those names first
        raise InputError(f"name: controller {name!r} has no gains")
    if isinstance(gains, (str, Path)):
        return gt.load(gains)
    if isinstance(gains, dict):
        return gt.from_dict(gains)
    if not isinstance(gains, gt):
        raise InputError(f"gains for baseline {name!r} must be a {gt.__name__} (or a dict or a "
                         f"gains file), got {type(gains).__name__}")
    return gains


def baseline_policy(env: Any, name: str = "ncsmc", gains: Any = None) -> BaselinePolicy:
    """The baseline ``name`` (with ``gains``, default the env's) as a policy for ``env``.

    ``env`` is a twolink_gym env (wrapped or not), its native vector env, or a Gymnasium / SB3
    vector env of them. Raises ``ValueError`` when the baseline does not make sense on that env
    (the table in the module docstring): Torque-v0, a controller other than the env's, gains
    of another type, or gains outside Gains-v0's ranges.
    """
    if not isinstance(name, str) or name.lower() not in CONTROLLERS:
        raise InputError(f"name must be one of {sorted(CONTROLLERS)}, got {name!r}")
    name = name.lower()
    if CONTROLLERS[name].gains_type is None:
        raise InputError(f"name: controller {name!r} has no gains and is no baseline; choose "
                         f"one of {sorted(n for n, c in CONTROLLERS.items() if c.gains_type)}")
    u = _core(env)
    obs_space, act_space = _spaces(u)
    env_id = getattr(getattr(u, "spec", None), "id", None) or type(u).__name__
    own = str(u.controller_name).lower()
    g = _gains_for(name, gains)
    if isinstance(u, (ResidualEnv, ResidualVectorEnv)):
        if name != own:
            raise InputError(f"name: this Residual-v0 adds to {own!r}; its zero residual is the "
                             f"{own!r} baseline, not {name!r}. Use gym.make(\"twolink_gym/"
                             f"Residual-v0\", controller={name!r}) for that baseline")
        if g is not None and g != u.base_gains:
            raise InputError(f"gains: this Residual-v0 runs {own!r} with {u.base_gains}; for "
                             f"other gains make it with gains=...")
        action = np.zeros(act_space.shape, dtype=act_space.dtype)
        return BaselinePolicy(action, obs_space.shape, name=name, gains=u.base_gains,
                              env_id=env_id)
    if isinstance(u, (GainsEnv, GainsVectorEnv)):
        if name != own:
            hint = (" (NSMC is NCSMC with mu1 = mu2 = 0, outside the log-uniform mu ranges)"
                    if (name, own) == ("nsmc", "ncsmc") else "")
            raise InputError(f"name: this Gains-v0 tunes {own!r}; there is no {name!r} gains "
                             f"action{hint}. Use gym.make(\"twolink_gym/Gains-v0\", "
                             f"controller={name!r}) or Residual-v0 with controller={name!r}")
        g = u.base_gains if g is None else g
        try:  # float64: the envs apply it at full precision (float32 would round the gains)
            action = np.asarray(u.action_from_gains(g), dtype=np.float64)
        except ValueError as exc:
            raise InputError(f"gains: {g} is not reachable by this Gains-v0's actions: {exc}"
                             ) from exc
        return BaselinePolicy(action, obs_space.shape, name=name, gains=g, env_id=env_id)
    raise InputError(f"env: {env_id} takes torques as actions; a controller is no constant "
                     f"action there. Use Residual-v0 (zero residual) or Gains-v0 for baselines")

