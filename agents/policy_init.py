"""Start a policy at zero output, so that a residual agent starts at its base controller.

The actor of every SB3 algorithm used here ends in one linear layer whose output is the mean
action (SAC: before ``tanh``; TD3: before ``tanh``; PPO: the Gaussian's mean, clipped to the
action space). Zeroing that layer's weights and bias makes the deterministic action exactly 0
for every observation: on ``Residual-v0`` the untrained agent *is* the base controller, bit for
bit (tests/test_agents.py checks the metrics). Training then moves away from the baseline
instead of from a random torque. The hidden layers keep SB3's initialisation, and the zeroed
layer still receives gradients (its input, the last hidden features, is non-zero).
"""

from __future__ import annotations

from typing import Any

import torch as th
from stable_baselines3 import PPO, SAC, TD3
from torch import nn

from twolink_gym.errors import InputError

from .config import InitSettings

__all__ = ["apply_init", "last_linear"]


def last_linear(module: nn.Module) -> nn.Linear:
    """The last :class:`torch.nn.Linear` inside ``module`` (itself if it is one)."""
    if isinstance(module, nn.Linear):
        return module
    linears = [m for m in module.modules() if isinstance(m, nn.Linear)]
    if not linears:
        raise InputError(f"no linear layer in {type(module).__name__}")
    return linears[-1]


@th.no_grad()
def _zero(layer: nn.Linear) -> None:
    layer.weight.zero_()
    if layer.bias is not None:
        layer.bias.zero_()


def apply_init(model: Any, init: InitSettings) -> None:
    """Apply :class:`~agents.config.InitSettings` to a freshly built SB3 ``model``.

    SAC: ``actor.mu`` (and ``actor.log_std`` when ``init.log_std`` is set: weights zeroed,
    bias = log_std; with gSDE it is a parameter, set to log_std). TD3: the last linear layer of
    ``actor.mu``, then ``actor_target`` is synchronised. PPO: ``policy.action_net``.
    """
    if isinstance(model, SAC):
        actor = model.actor
        if init.zero_last_layer:
            _zero(last_linear(actor.mu))
        if init.log_std is not None:
            with th.no_grad():
                if isinstance(actor.log_std, nn.Linear):
                    actor.log_std.weight.zero_()
                    actor.log_std.bias.fill_(init.log_std)
                else:  # gSDE: a parameter of shape (latent, act_dim)
                    actor.log_std.fill_(init.log_std)
    elif isinstance(model, TD3):
        if init.zero_last_layer:
            _zero(last_linear(model.actor.mu))
            model.actor_target.load_state_dict(model.actor.state_dict())
        if init.log_std is not None:
            raise InputError("init.log_std is for SAC; TD3 explores with model.action_noise_std")
    elif isinstance(model, PPO):
        if init.zero_last_layer:
            _zero(last_linear(model.policy.action_net))  # the Linear itself
        if init.log_std is not None:
            raise InputError("init.log_std is for SAC; PPO uses policy.log_std_init")
    else:
        raise InputError(f"model must be a SAC, TD3 or PPO model, got {type(model).__name__}")
