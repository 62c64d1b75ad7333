"""``twolink_gym/Residual-v0``: the action adds a torque to the base controller's (NCSMC's)."""

from __future__ import annotations

import math
from typing import cast

import numpy as np

from ._base import ActionMap, TwoLinkEnv
from .config import EnvConfig
from .engine import Engine

__all__ = ["ResidualAction", "ResidualEnv", "DEFAULT_RESIDUAL_SCALE"]

DEFAULT_RESIDUAL_SCALE = 5.0
"""N m at action 1: an eighth of the 40 N m limit, about the baseline's rms torque on joint 2
(6.2 N m) and half of joint 1's (13.3 N m), so a residual can reshape NCSMC's torque without
taking over from it."""


class ResidualAction(ActionMap):
    """Residual torque ``scale * y`` [N m], ``y`` the action or its first-order low-pass.

    With ``cutoff_hz`` set, ``y_k = y_{k-1} + alpha (a_k - y_{k-1})``, ``alpha = 1 -
    exp(-2 pi f_c K dt)`` per decision step (K dt = the decision period), ``y = 0`` at reset:
    the exact step response of a first-order low-pass sampled at the decision instants, and
    exactly zero for zero actions.
    """

    def __init__(self, scale: float, cutoff_hz: float | None, n_arms: int, period: float
                 ) -> None:
        super().__init__(2)
        self.scale = float(scale)
        self.alpha = None if cutoff_hz is None else 1.0 - math.exp(-2.0 * math.pi * cutoff_hz
                                                                   * period)
        self.y = np.zeros((n_arms, 2))

    def apply(self, engine: Engine, a: np.ndarray) -> None:
        if self.alpha is None:
            np.multiply(a, self.scale, out=engine.sim.residual)
            return
        self.y += self.alpha * (a - self.y)
        np.multiply(self.y, self.scale, out=engine.sim.residual)

    def reset(self, engine: Engine, idx: np.ndarray) -> None:
        self.y[idx] = 0.0


class ResidualEnv(TwoLinkEnv):
    r"""## Description

    The 2-DoF arm of Rahmani & Swapnil (Appendix A) with its actuators and filtered Hall sensing
    (``paper`` scenario by default) tracks a reference under NCSMC with the paper's gains
    (Eq. 21-22). The action is a residual torque added to the controller's output *before* the
    actuator limit (``BatchSimulator.set_residual``): residual RL on top of the baseline. A zero
    action is the baseline exactly: the episode equals ``simulate("ncsmc", ...)`` on the same
    world, bit for bit (tested).

    ## Action Space

    ``Box(-1, 1, (2,), float32)``, times ``residual_scale`` (default 5 N m, an eighth of the
    40 N m limit):

    | Num | Action | Unit |
    |---|---|---|
    | 0 | residual torque on joint 1 / residual_scale | N m |
    | 1 | residual torque on joint 2 / residual_scale | N m |

    With ``action_filter_hz=f_c`` the residual is the action through a first-order low-pass
    sampled at the decision instants (``ResidualAction``); zero actions stay exactly zero.
    Default: off. A short training probe found a cutoff near 5 Hz useful: without it the
    residual's own 100 Hz steps raised ``tv_rate`` by 40-60 %.

    ## Observation Space

    As ``GainsEnv``: ``Box(-100, 100, (20,), float32)``, the measured (never the true) state,
    errors on it, the reference with a 50 / 100 ms preview, the last applied torque; names and
    scales in ``env.unwrapped.observation_layout``.

    ## Rewards

    As ``GainsEnv``: ``r = -(w_e E + w_c C + w_u U)``, each term 1 on average at the NCSMC
    baseline with the paper's gains, so a zero policy earns about -2.25 per step on ``paper``;
    parts in ``info`` (``r_track``, ``r_chatter``, ``r_effort``, ``r_penalty``).

    ## Starting State

    As ``GainsEnv``: on the reference; the world realised from a scenario seed drawn from
    ``np_random`` (``info["scenario_seed"]``), or ``options={"scenario_seed": k}``.

    ## Episode End

    As ``GainsEnv``: termination when the simulator loses the arm (with a finite penalty),
    truncation after ``duration`` (10 s: 1000 steps of 10 ms); ``info["metrics"]`` at the end.

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``controller`` | ``"ncsmc"`` | the base controller (any compiled one, ``"passive"`` too) |
    | ``gains`` | the controller's (paper's) | a gain set, a dict or a gains file (JSON/TOML) |
    | ``residual_scale`` | 5.0 | N m at action 1 |
    | ``action_filter_hz`` | None | cutoff of the action's first-order low-pass [Hz] |
    | ``decision_period`` | 8 | control steps per action (10 ms) |

    The other arguments are those of ``GainsEnv``: ``scenario``, ``trajectory``, ``duration``,
    ``q0``, ``dq0``, ``reward_weights``, ``reward_refs``, ``preview``, ``episode_metrics``,
    ``render_mode``.

    ## Example

    A zero residual is NCSMC itself: its episode's metrics are ``simulate``'s.

        >>> import gymnasium as gym
        >>> import numpy as np
        >>> import twolink_gym
        >>> env = gym.make("twolink_gym/Residual-v0", duration=2.0)
        >>> obs, info = env.reset(seed=0)
        >>> env.action_space.shape, obs.shape, env.unwrapped.residual_scale
        ((2,), (20,), 5.0)
        >>> obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        >>> round(float(reward), 2), terminated, truncated
        (-23.38, False, False)
        >>> while not (terminated or truncated):
        ...     obs, reward, terminated, truncated, info = env.step(np.zeros(2, np.float32))
        >>> info["metrics"]["rms_error"].round(4).tolist()
        [0.011, 0.0465]
        >>> twolink_gym.simulate("ncsmc", duration=2.0).metrics["rms_error"].round(4).tolist()
        [0.011, 0.0465]

    ## Version History

    - v0: initial version.
    """

    kind = "residual"

    @classmethod
    def make_action_map(cls, cfg: EnvConfig, engine: Engine) -> ActionMap:
        return ResidualAction(cfg.residual_scale, cfg.action_filter_hz, engine.n_arms,
                              engine.K * engine.control_period)

    @property
    def residual_scale(self) -> float:
        """N m of residual torque at action 1."""
        return cast(ResidualAction, self._amap).scale
