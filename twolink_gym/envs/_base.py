"""The single-env base class and the action maps' common checks.

:class:`TwoLinkEnv` is the ``gymnasium.Env`` API (reset, step, render) over an
:class:`~twolink_gym.envs.engine.Engine` of one arm; the subclasses in ``gains.py``,
``residual.py`` and ``torque.py`` only choose the action map (what an action does to the
simulator). The vector envs (``vector.py``) use the same engine and action maps with N arms.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping
from typing import Any, ClassVar, cast

import gymnasium as gym
import numpy as np
from gymnasium.error import ResetNeeded

from .. import layout as L
from ..errors import InputError
from ..jit import njit
from ..params import GainSet
from ..rollout import STATUS_REASONS
from ..trajectories import RandomSinusoid, Trajectory
from ..validation import check_finite_array, check_seed
from .config import EnvConfig, trajectory_for_seed, trajectory_option
from .engine import Engine
from .observation import OBS_CLIP, ObservationLayout
from .rendering import ArmRenderer  # pure numpy; pygame is imported only for "human"

__all__ = ["ActionMap", "EngineAttributes", "TwoLinkEnv", "SCENARIO_SEED_HIGH", "RESET_OPTIONS",
           "check_reset_options"]

SCENARIO_SEED_HIGH = 2**31
"""Scenario seeds are drawn uniformly from [0, SCENARIO_SEED_HIGH)."""

RESET_OPTIONS = ("scenario_seed", "trajectory", "q0", "dq0")
"""Keys ``reset(options=...)`` accepts."""


@njit
def _in_unit_box(a):
    """True when every entry of the 1-d ``a`` is in [-1, 1] (False for NaN)."""
    for v in a:
        if not (-1.0 <= v <= 1.0):
            return False
    return True


class ActionMap(abc.ABC):
    """What an action does to the simulator: a Box in [-1, 1]^d and how it is applied."""

    space: gym.spaces.Box

    def __init__(self, dim: int) -> None:
        self.dim = dim
        self.space = gym.spaces.Box(-1.0, 1.0, (dim,), dtype=np.float32)

    def check(self, action: Any, n: int | None = None) -> np.ndarray:
        """``action`` as float64 (n, d) (``n=None``: one action of shape (d,)), else ValueError.

        Finite and inside [-1, 1]; float64 actions are used at full precision.
        """
        try:
            a = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"action must be a numeric array of shape {self._shape(n)}, got "
                             f"{type(action).__name__}") from None
        if a.shape != self._shape(n):
            raise InputError(f"action must have shape {self._shape(n)}, got {a.shape}")
        if not _in_unit_box(a.reshape(-1)):
            if not np.isfinite(a).all():
                raise InputError("action must be finite (no NaN or inf), inside [-1, 1]")
            raise InputError(f"action must lie inside the action space [-1, 1]^{self.dim}, got "
                             f"values up to {np.abs(a).max():g} in magnitude")
        return a.reshape(-1, self.dim)

    def _shape(self, n: int | None) -> tuple[int, ...]:
        return (self.dim,) if n is None else (n, self.dim)

    @abc.abstractmethod
    def apply(self, engine: Engine, a: np.ndarray) -> None:
        """Put the actions ``a`` (N, d) of all arms into the simulator."""

    def reset(self, engine: Engine, idx: np.ndarray) -> None:  # noqa: B027 (optional hook)
        """Arms ``idx`` start a new episode (filters, held values); nothing by default."""


def check_reset_options(options: Mapping[str, Any] | None, extra: tuple[str, ...] = ()
                        ) -> dict[str, Any]:
    """Validate ``reset(options=...)``: unknown keys and bad values raise ValueError."""
    if options is None:
        return {}
    if not isinstance(options, Mapping):
        raise InputError(f"options must be a dict, got {type(options).__name__}")
    bad = sorted(set(options) - set(RESET_OPTIONS) - set(extra))
    if bad:
        raise InputError(f"options: unknown key(s) {bad}; allowed: "
                         f"{sorted(RESET_OPTIONS + extra)}")
    return dict(options)


def scenario_seed_option(value: Any) -> int:
    seed = check_seed("options['scenario_seed']", value, allow_none=False)
    return cast(int, seed)  # allow_none=False: never None


def trajectory_reset_option(value: Any) -> Trajectory:
    t = trajectory_option("options['trajectory']", value)
    if isinstance(t, RandomSinusoid):
        raise InputError("options['trajectory'] must be one trajectory, not a random family "
                         "(give the family as the env's trajectory= instead)")
    return t


def state_option(name: str, value: Any) -> np.ndarray:
    arr = check_finite_array(f"options[{name!r}]", value, (2,))
    if arr.shape != (2,):
        raise InputError(f"options[{name!r}] must have shape (2,), got {arr.shape}")
    return arr


def render_fps_for(engine: Engine) -> int:
    """One frame per decision step, in real time (at least 1 frame per second)."""
    return max(1, round(1.0 / (engine.K * engine.control_period)))


class EngineAttributes:
    """Attributes of an env's engine that baselines, adapters and agents read, the same on the
    single envs and the vector envs."""

    _engine: Engine
    _amap: ActionMap

    @property
    def engine(self) -> Engine:
        """The batched :class:`~twolink_gym.envs.engine.Engine` under the env (its simulator,
        episode state and last outputs); for profiling and inspection, read it only."""
        return self._engine

    @property
    def action_map(self) -> ActionMap:
        """The env's :class:`ActionMap`: its action Box, ``check`` and ``apply``."""
        return self._amap

    @property
    def controller_name(self) -> str:
        """Name of the compiled controller the simulator runs (``"passive"`` for Torque-v0)."""
        return self._engine.base_controller.name

    @property
    def base_gains(self) -> GainSet | None:
        """The controller's gains at action zero (None for Torque-v0)."""
        return getattr(self._engine.base_controller, "gains", None)

    @property
    def observation_layout(self) -> ObservationLayout:
        """Names, scales and meanings of the observation's entries."""
        return self._engine.layout

    @property
    def control_period(self) -> float:
        """Control period [s] (1.25 ms on the built-in scenarios)."""
        return self._engine.control_period

    @property
    def decision_period(self) -> int:
        """Control steps per env step (the whole episode with ``decision_period=None``)."""
        return self._engine.K


class TwoLinkEnv(EngineAttributes, gym.Env, abc.ABC):
    """Base of GainsEnv, ResidualEnv and TorqueEnv (their docstrings describe them)."""

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"], "render_fps": 50}
    kind: ClassVar[str] = ""

    def __init__(self, render_mode: str | None = None, **options: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise InputError(f"render_mode must be None or one of "
                             f"{self.metadata['render_modes']}, got {render_mode!r}")
        self.config: EnvConfig = EnvConfig.build(self.kind, options)
        self._engine = Engine(self.config, 1, parallel=False)
        self._amap = self.make_action_map(self.config, self._engine)
        self.action_space = self._amap.space
        n_obs = self._engine.layout.size
        self.observation_space = gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (n_obs,), dtype=np.float32)
        self.render_mode = render_mode
        self.metadata = {**type(self).metadata, "render_fps": render_fps_for(self._engine)}
        self._renderer: Any = None
        self._needs_reset = True
        self._scenario_seed: int | None = None

    # --- hooks of the subclasses ---------------------------------------------------------------

    @classmethod
    @abc.abstractmethod
    def make_action_map(cls, cfg: EnvConfig, engine: Engine) -> ActionMap:
        """The env's action map (its Box and how an action reaches the simulator)."""

    # --- public attributes ---------------------------------------------------------------------

    @property
    def simulator(self) -> Any:
        """The :class:`~twolink_gym.BatchSimulator` (one arm) under the env (read it only)."""
        return self._engine.sim

    @property
    def max_steps(self) -> int:
        """Env steps in an episode that does not diverge (then it is truncated)."""
        return self._engine.n_decisions

    @property
    def scenario_seed(self) -> int | None:
        """The seed this episode's world was realised with."""
        return self._scenario_seed

    @property
    def trajectory(self) -> Trajectory:
        """This episode's reference trajectory."""
        return self._engine.sim.trajectories[0]

    def episode_record(self) -> dict[str, np.ndarray]:
        """The episode so far at every control step: ``t``, true ``q``, ``q_des``, ``tau``."""
        return self._engine.record(0)

    # --- the gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode in a world drawn from ``np_random`` (see the class docstring).

        ``seed``: None or an integer in [0, 2**63) (``ValueError`` otherwise).
        """
        super().reset(seed=check_seed("seed", seed))
        opts = check_reset_options(options)
        if "scenario_seed" in opts:
            k = scenario_seed_option(opts["scenario_seed"])
        else:
            k = int(self.np_random.integers(SCENARIO_SEED_HIGH))
        cfg = self.config
        if "trajectory" in opts:
            traj = trajectory_reset_option(opts["trajectory"])
        elif isinstance(cfg.trajectory, RandomSinusoid):
            traj = trajectory_for_seed(cfg.trajectory, k)
        else:
            traj = cfg.trajectory
        q0 = state_option("q0", opts["q0"]) if "q0" in opts else cfg.q0
        dq0 = state_option("dq0", opts["dq0"]) if "dq0" in opts else cfg.dq0
        idx = np.zeros(1, dtype=np.int64)
        self._engine.reset_arms(idx, [k], [traj], q0, dq0)
        self._amap.reset(self._engine, idx)
        self._scenario_seed = k
        self._needs_reset = False
        if self.render_mode == "human":
            self.render()
        return self._engine.obs[0].copy(), {"scenario_seed": k}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for one decision period; see the class docstring for the outputs."""
        if self._needs_reset:
            raise ResetNeeded("call reset() before step(), and again after an episode ends")
        eng = self._engine
        a = self._amap.check(action)
        self._amap.apply(eng, a)
        eng.step()
        sim = eng.sim
        status = int(sim.status[0])
        terms = eng.terms[0]
        reward = float(eng.reward[0])
        terminated = status != L.STATUS_OK
        truncated = not terminated and int(eng.pos[0]) >= eng.n_total
        info: dict[str, Any] = {"r_track": float(terms[0]), "r_chatter": float(terms[1]),
                                "r_effort": float(terms[2]), "r_penalty": 0.0,
                                "t": float(sim.tick[0]) * eng.dt}
        if terminated:
            pen = eng.penalty_for(0)
            reward -= pen
            info["r_penalty"] = -pen
            info["status"] = status
            info["diverged_reason"] = STATUS_REASONS.get(status, "unknown")
        if terminated or truncated:
            if self.config.episode_metrics:
                info["metrics"] = eng.metrics(0)
            self._needs_reset = True
        if self.render_mode == "human":
            self.render()
        return eng.obs[0].copy(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """A frame of the TRUE arm, the reference tip and the torques (an ``ArmRenderer``)."""
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode="
                            "'rgb_array' or 'human' to gym.make")
            return None
        eng = self._engine
        sim = eng.sim
        if self._renderer is None:
            limit = np.where(np.isfinite(sim.torque_limit[0]), sim.torque_limit[0],
                             eng.torque_scale)
            self._renderer = ArmRenderer(sim.scenarios[0].arm, limit, self.render_mode,
                                         self.metadata["render_fps"])
        t = float(sim.tick[0]) * eng.dt
        q_des = sim.trajectories[0].evaluate(t)[0]
        return self._renderer.render(sim.q[0], q_des, eng.last_tau[0].copy(), t)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        super().close()
