"""``twolink_gym/Torque-v0``: the action is the joint torque itself, scaled to the limit."""

from __future__ import annotations

from typing import cast

import numpy as np

from ._base import ActionMap, TwoLinkEnv
from .config import EnvConfig
from .engine import Engine

__all__ = ["TorqueAction", "TorqueEnv"]


class TorqueAction(ActionMap):
    """Torque command ``scale * a`` [N m] per joint (the simulator runs the passive law,
    tau = 0, and the action is its residual, so the actuator limit applies as for any law)."""

    def __init__(self, scale: np.ndarray) -> None:
        super().__init__(2)
        self.scale = np.array(scale, dtype=np.float64)

    def apply(self, engine: Engine, a: np.ndarray) -> None:
        np.multiply(a, self.scale, out=engine.sim.residual)


class TorqueEnv(TwoLinkEnv):
    r"""## Description

    The 2-DoF arm of Rahmani & Swapnil (Appendix A) with its actuators and filtered Hall sensing
    (``paper`` scenario by default) must track a reference; the action is the joint torque
    command, held for one decision period, with no controller underneath. It goes through the
    same actuator model (limit, friction, optional current loop) as any controller's torque.

    ## Action Space

    ``Box(-1, 1, (2,), float32)`` times the torque scale: the actuator's limit per joint
    (40 N m on ``paper``); where the scenario has no limit (``ideal``) 40 N m
    (``TORQUE_SCALE_UNLIMITED``), so the action can exceed nothing there.
    ``torque_scale=`` overrides it (N m, scalar or per joint).

    | Num | Action | Unit |
    |---|---|---|
    | 0 | torque command of joint 1 / torque scale | N m |
    | 1 | torque command of joint 2 / torque scale | N m |

    ## Observation Space

    As ``GainsEnv``: ``Box(-100, 100, (20,), float32)``, measured state, errors, reference and
    preview, last applied torque (``env.unwrapped.observation_layout``).

    ## Rewards

    As ``GainsEnv`` (references: NCSMC with the paper's gains on the scenario).

    ## Starting State

    As ``GainsEnv``.

    ## Episode End

    As ``GainsEnv``: termination when the arm is lost (finite penalty), truncation after
    ``duration`` (10 s: 1000 steps of 10 ms by default).

    ## Arguments

    | argument | default | meaning |
    |---|---|---|
    | ``torque_scale`` | the actuator limit (40 N m) | N m at action 1 |
    | ``decision_period`` | 8 | control steps per action (10 ms; 1 gives the controller's 800 Hz) |

    The other arguments are those of ``GainsEnv``: ``scenario``, ``trajectory``, ``duration``,
    ``q0``, ``dq0``, ``reward_weights``, ``reward_refs``, ``preview``, ``episode_metrics``,
    ``render_mode``.

    ## Example

    Command 10 N m on joint 1 (a quarter of the 40 N m scale) for 10 ms:

        >>> import gymnasium as gym
        >>> import numpy as np
        >>> import twolink_gym
        >>> env = gym.make("twolink_gym/Torque-v0", duration=2.0)
        >>> obs, info = env.reset(seed=0)
        >>> env.action_space.shape, obs.shape, env.unwrapped.torque_scale.tolist()
        ((2,), (20,), [40.0, 40.0])
        >>> obs, reward, terminated, truncated, info = env.step(np.array([0.25, 0.0], np.float32))
        >>> round(float(reward), 3), terminated, truncated
        (-0.116, False, False)
        >>> obs[18:20].tolist()                      # the torque applied / the scale
        [0.25, 0.0]

    ## Version History

    - v0: initial version.
    """

    kind = "torque"

    @classmethod
    def make_action_map(cls, cfg: EnvConfig, engine: Engine) -> ActionMap:
        return TorqueAction(engine.torque_scale)

    @property
    def torque_scale(self) -> np.ndarray:
        """N m per joint at action 1."""
        return cast(TorqueAction, self._amap).scale.copy()
