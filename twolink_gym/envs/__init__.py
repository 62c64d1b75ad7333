"""Gymnasium environments of the 2-DoF arm: gains, residual-torque and torque actions.

Registered when :mod:`twolink_gym` is imported (``register_envs``)::

    import gymnasium as gym
    import twolink_gym  # noqa: F401  (or gym.make("twolink_gym:twolink_gym/Gains-v0"))

    env = gym.make("twolink_gym/Residual-v0", scenario="uncertain")
    envs = gym.make_vec("twolink_gym/Residual-v0", num_envs=64,
                        vectorization_mode="vector_entry_point")

===========================  ==================  ========================  =======================
id                           single env          native vector env         action
===========================  ==================  ========================  =======================
``twolink_gym/Gains-v0``     :class:`GainsEnv`   :class:`GainsVectorEnv`   NCSMC's gains
``twolink_gym/Residual-v0``  ``ResidualEnv``     ``ResidualVectorEnv``     torque added to NCSMC's
``twolink_gym/Torque-v0``    ``TorqueEnv``       ``TorqueVectorEnv``       the joint torque
===========================  ==================  ========================  =======================

The classes' docstrings document actions, observations, rewards, starting state, episode end
and arguments. Shared by all of them: :mod:`.config` (the settings, :class:`EnvConfig`),
:mod:`.observation` (the observation's layout and builder), :mod:`.reward` (the reward, its
weights and references) and :mod:`.engine` (the batched :class:`~.engine.Engine` that steps
the arms and computes both).
"""

from __future__ import annotations

import gymnasium as gym

from ._base import SCENARIO_SEED_HIGH
from .config import EnvConfig, trajectory_for_seed
from .gain_ranges import GAIN_RANGE_FACTORS, TUNED_GAINS, GainRange, gain_ranges
from .gains import GainsEnv
from .observation import OBS_CLIP, TORQUE_SCALE_UNLIMITED, ObservationLayout, observation_layout
from .residual import DEFAULT_RESIDUAL_SCALE, ResidualEnv
from .reward import REWARD_REFS, RewardRefs, RewardWeights, measure_reward_refs
from .torque import TorqueEnv
from .vector import GainsVectorEnv, ResidualVectorEnv, TorqueVectorEnv, TwoLinkVectorEnv

__all__ = [
    "ENV_ENTRY_POINTS", "register_envs", "GainsEnv", "ResidualEnv", "TorqueEnv", "GainsVectorEnv",
    "ResidualVectorEnv", "TorqueVectorEnv", "TwoLinkVectorEnv", "EnvConfig", "RewardWeights",
    "RewardRefs", "REWARD_REFS", "measure_reward_refs", "ObservationLayout",
    "observation_layout", "GAIN_RANGE_FACTORS", "TUNED_GAINS", "GainRange", "gain_ranges",
    "DEFAULT_RESIDUAL_SCALE", "OBS_CLIP", "TORQUE_SCALE_UNLIMITED", "trajectory_for_seed",
    "SCENARIO_SEED_HIGH",
]

ENV_ENTRY_POINTS: dict[str, tuple[str, str]] = {
    "twolink_gym/Gains-v0": ("twolink_gym.envs.gains:GainsEnv",
                             "twolink_gym.envs.vector:GainsVectorEnv"),
    "twolink_gym/Residual-v0": ("twolink_gym.envs.residual:ResidualEnv",
                                "twolink_gym.envs.vector:ResidualVectorEnv"),
    "twolink_gym/Torque-v0": ("twolink_gym.envs.torque:TorqueEnv",
                              "twolink_gym.envs.vector:TorqueVectorEnv"),
}
"""Gymnasium env id -> (entry point, vector entry point) of the three envs."""


def register_envs() -> None:
    """Register the ids with Gymnasium (idempotent; ``import twolink_gym`` calls it)."""
    for env_id, (entry, vector_entry) in ENV_ENTRY_POINTS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry, vector_entry_point=vector_entry)


register_envs()
