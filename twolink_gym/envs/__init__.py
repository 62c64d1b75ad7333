"""Gymnasium environments of the 2-DoF arm: gains, residual-torque and torque actions.

Registered when :mod:`twolink_gym` is imported (``register_envs``)::

    import gymnasium as gym
    import twolink_gym  # noqa: F401  (or gym.make("twolink_gym:twolink_gym/Gains-v0"))

    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain")
    envs = gym.make_vec("twolink_gym/Residual-v0", num_envs=64,
                        vectorization_mode="vector_entry_point")

=============================  =================  ======================  ==================
id                             single env         native vector env       action
=============================  =================  ======================  ==================
``twolink_gym/Gains-v0``       :class:`GainsEnv`  :class:`GainsVectorEnv` NCSMC's gains
``twolink_gym/Residual-v0``    ``ResidualEnv``    ``ResidualVectorEnv``   torque added to NCSMC's
``twolink_gym/Torque-v0``      ``TorqueEnv``      ``TorqueVectorEnv``     the joint torque
=============================  =================  ======================  ==================

The classes' docstrings document actions, observations, rewards, starting state, episode end
and arguments; :mod:`._core` the shared observation, reward and engine.
"""

from __future__ import annotations

import gymnasium as gym

from ._core import (
    OBS_CLIP,
    REWARD_REFS,
    TORQUE_SCALE_UNLIMITED,
    EnvConfig,
    ObservationLayout,
    RewardRefs,
    RewardWeights,
    measure_reward_refs,
    observation_layout,
    trajectory_for_seed,
)
from .gain_ranges import GAIN_RANGE_FACTORS, TUNED_GAINS, GainRange, gain_ranges
from .gains import GainsEnv
from .residual import DEFAULT_RESIDUAL_SCALE, ResidualEnv
from .torque import TorqueEnv
from .vector import GainsVectorEnv, ResidualVectorEnv, TorqueVectorEnv, TwoLinkVectorEnv

__all__ = [
    "ENV_IDS", "register_envs", "GainsEnv", "ResidualEnv", "TorqueEnv", "GainsVectorEnv",
    "ResidualVectorEnv", "TorqueVectorEnv", "TwoLinkVectorEnv", "EnvConfig", "RewardWeights",
    "RewardRefs", "REWARD_REFS", "measure_reward_refs", "ObservationLayout",
    "observation_layout", "GAIN_RANGE_FACTORS", "TUNED_GAINS", "GainRange", "gain_ranges",
    "DEFAULT_RESIDUAL_SCALE", "OBS_CLIP", "TORQUE_SCALE_UNLIMITED", "trajectory_for_seed",
]

ENV_IDS: dict[str, tuple[str, str]] = {
    "twolink_gym/Gains-v0": ("twolink_gym.envs.gains:GainsEnv",
                             "twolink_gym.envs.vector:GainsVectorEnv"),
    "twolink_gym/Residual-v0": ("twolink_gym.envs.residual:ResidualEnv",
                                "twolink_gym.envs.vector:ResidualVectorEnv"),
    "twolink_gym/Torque-v0": ("twolink_gym.envs.torque:TorqueEnv",
                              "twolink_gym.envs.vector:TorqueVectorEnv"),
}
"""Env id -> (entry point, vector entry point)."""


def register_envs() -> None:
    """Register the ids with Gymnasium (idempotent; ``import twolink_gym`` calls it)."""
    for env_id, (entry, vector_entry) in ENV_IDS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry)


register_envs()
