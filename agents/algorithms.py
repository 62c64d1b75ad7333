"""Build the stable-baselines3 model of a config: SAC, TD3 or PPO with ``MlpPolicy``.

The ``[model]`` table gives the algorithm's keyword arguments as SB3 names them, with one
addition: ``action_noise_std`` (TD3; SAC and PPO reject it) becomes
``NormalActionNoise(0, action_noise_std)`` on every action dimension. ``[policy]`` is SB3's
``policy_kwargs``. An unknown keyword is a ``ValueError`` naming it.

This module imports stable-baselines3 and torch (the ``rl`` extra) when it is loaded: the
modules that must stay light without them (:mod:`agents.api`, the commands) import it inside
the functions that build or load a model.
"""

from __future__ import annotations

import inspect
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3 import PPO, SAC, TD3
from stable_baselines3.common.base_class import BaseAlgorithm
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.noise import NormalActionNoise

from twolink_gym.errors import InputError

from .config import ALGOS, AgentConfig
from .policy_init import apply_init

__all__ = ["algo_class", "build_model"]


def algo_class(name: str) -> type[BaseAlgorithm]:
    """The SB3 class of ``name`` (``"sac"``, ``"td3"``, ``"ppo"``)."""
    classes: dict[str, type[BaseAlgorithm]] = {"sac": SAC, "td3": TD3, "ppo": PPO}
    if name not in classes:
        raise InputError(f"algo must be one of {list(ALGOS)}, got {name!r}")
    return classes[name]


_RESERVED = ("policy", "env", "seed", "policy_kwargs", "tensorboard_log", "device",
             "_init_setup_model")


def build_model(cfg: AgentConfig, env: Any, *, tensorboard_log: str | None = None,
                verbose: int = 0) -> Any:
    """A fresh SB3 model of ``cfg`` on the SB3 ``env``, seeded with ``cfg.train.seed``, its
    policy started as ``cfg.init`` says (:func:`agents.policy_init.apply_init`)."""
    cls = algo_class(cfg.algo)
    space = getattr(env, "action_space", None)
    if not isinstance(space, gym.spaces.Box):
        raise InputError(f"algo {cfg.algo.upper()} needs a continuous (Box) action space, but "
                         f"the env acts with {space}")
    kwargs = dict(cfg.model)
    for k in _RESERVED:
        if k in kwargs:
            raise InputError(f"model.{k} is set by twolink train, not in [model]")
    allowed = set(inspect.signature(cls).parameters) - {"self", *_RESERVED}
    noise_std = kwargs.pop("action_noise_std", None)
    unknown = sorted(set(kwargs) - allowed)
    if unknown:
        extra = {"action_noise_std"} if cfg.algo == "td3" else set()
        raise InputError(f"unknown [model] setting(s) {unknown} for {cfg.algo.upper()}; "
                         f"allowed: {sorted(allowed | extra)}")
    if noise_std is not None:
        if cfg.algo != "td3":
            raise InputError("model.action_noise_std is a TD3 setting")
        if isinstance(noise_std, bool) or not isinstance(noise_std, (int, float)) or not (
                0.0 <= noise_std <= 1.0):
            raise InputError(f"model.action_noise_std must be a number in [0, 1], got "
                             f"{noise_std!r}")
        dim = int(np.prod(env.action_space.shape))
        kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), np.full(dim, float(noise_std)))
    try:
        model = cls("MlpPolicy", env, seed=cfg.train.seed, policy_kwargs=dict(cfg.policy) or None,
                    tensorboard_log=tensorboard_log, device="cpu", verbose=verbose, **kwargs)
    except (TypeError, ValueError, AssertionError) as exc:  # e.g. an unknown policy_kwargs entry
        raise InputError(f"[policy] or [model] for {cfg.algo.upper()}: {exc}") from None
    if tensorboard_log is None:  # SB3 would otherwise make a /tmp/SB3-<date> folder per learn
        model.set_logger(Logger(folder=None, output_formats=[]))
    apply_init(model, cfg.init)
    return model
