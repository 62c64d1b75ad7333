"""The deterministic actor of a stable-baselines3 model, as a torch module or as numpy data.

SB3's deterministic ``predict`` of an ``MlpPolicy`` on the twolink envs (action space
Box(-1, 1)) is, per observation,

    SAC  a = tanh(mu(latent_pi(obs)))        TD3  a = mu(obs)   (its last layer a tanh)
    PPO  a = clip(action_net(policy_net(obs)), -1, 1)

followed by SB3's float32 rescaling to the action space (:func:`as_action`, the identity on
[-1, 1] up to float32 rounding). :func:`torch_actor` is that computation as a torch module
sharing the model's layers, :func:`policy_from_model` the same weights as a numpy
:class:`twolink_gym.export.policy.MLPPolicy`. Agents with gSDE or a features extractor other
than SB3's ``FlattenExtractor`` are refused (``ValueError``): they are no plain MLP.

torch and stable-baselines3 are imported inside the functions (the ``rl`` extra); this module
imports numpy, gymnasium and the simulator only.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np
from gymnasium import spaces

from twolink_gym.errors import InputError
from twolink_gym.export.policy import MLPPolicy

if TYPE_CHECKING:  # torch only when an actor is asked for
    from torch import nn

__all__ = ["as_action", "policy_from_model", "row_forward", "torch_actor"]


def _check_alternating(modules: list[Any], where: str) -> None:
    """``modules`` must be ``(Linear, act)*`` (hidden layers) exactly."""
    from torch import nn  # noqa: PLC0415  optional: the rl extra

    for k, m in enumerate(modules):
        want = nn.Linear if k % 2 == 0 else (nn.ReLU, nn.Tanh)
        if not isinstance(m, want):
            raise InputError(f"{where}: expected Linear and activation layers in turn, got "
                             f"{[type(x).__name__ for x in modules]}")
    if len(modules) % 2:
        raise InputError(f"{where}: a hidden Linear layer without its activation")


def _parts(model: Any) -> tuple[Any, list[Any], Any, bool]:
    """(features extractor, hidden modules, output Linear, squash) of an SB3 actor."""
    from stable_baselines3 import PPO, SAC, TD3  # noqa: PLC0415  optional: the rl extra
    from stable_baselines3.common.distributions import (  # noqa: PLC0415  optional: the rl extra
        DiagGaussianDistribution,
        SquashedDiagGaussianDistribution,
    )
    from stable_baselines3.common.torch_layers import (  # noqa: PLC0415  optional: the rl extra
        FlattenExtractor,
    )
    from torch import nn  # noqa: PLC0415  optional: the rl extra

    obs_space, act_space = model.observation_space, model.action_space
    if not (isinstance(obs_space, spaces.Box) and len(obs_space.shape) == 1):
        raise InputError(f"the model observes {obs_space}, not a 1-d Box")
    if not (isinstance(act_space, spaces.Box) and len(act_space.shape) == 1
            and np.all(act_space.low == -1.0) and np.all(act_space.high == 1.0)):
        raise InputError(f"the model acts in {act_space}, not Box(-1, 1, (n,)) as the twolink "
                         "envs do")
    if isinstance(model, SAC):
        actor = model.actor
        if not isinstance(actor.action_dist, SquashedDiagGaussianDistribution):
            raise InputError("SAC with gSDE (use_sde=True) has a clipped mean: not exported")
        hidden, out, squash, fx = list(actor.latent_pi), actor.mu, True, actor.features_extractor
    elif isinstance(model, TD3):
        mods = list(model.actor.mu)
        if not mods or not isinstance(mods[-1], nn.Tanh):
            raise InputError("TD3 actor: its mu does not end in Tanh")
        hidden, out, squash, fx = mods[:-2], mods[-2], True, model.actor.features_extractor
    elif isinstance(model, PPO):
        pol = model.policy
        if not isinstance(pol.action_dist, DiagGaussianDistribution) or pol.squash_output:
            raise InputError("PPO with gSDE or squash_output: not exported")
        hidden, out, squash = list(pol.mlp_extractor.policy_net), pol.action_net, False
        fx = pol.pi_features_extractor
    else:
        raise InputError(f"model must be a SAC, TD3 or PPO model, got {type(model).__name__}")
    if not isinstance(fx, FlattenExtractor):
        raise InputError(f"features extractor {type(fx).__name__} is not SB3's "
                         "FlattenExtractor: not a plain MLP")
    if not isinstance(out, nn.Linear):
        raise InputError(f"the actor's output layer is {type(out).__name__}, not Linear")
    _check_alternating(hidden, f"{type(model).__name__} actor")
    return fx, hidden, out, squash


def policy_from_model(model: Any) -> MLPPolicy:
    """The deterministic policy of an SB3 SAC, TD3 or PPO ``MlpPolicy`` model as numpy data.

    ``ValueError`` for a model that is no plain MLP (gSDE, another features extractor, an
    action space other than [-1, 1])."""
    from torch import nn  # noqa: PLC0415  optional: the rl extra

    _, hidden, out, squash = _parts(model)
    linears = [m for m in hidden if isinstance(m, nn.Linear)] + [out]
    acts = {"relu" if isinstance(m, nn.ReLU) else "tanh" for m in hidden
            if isinstance(m, (nn.ReLU, nn.Tanh))}
    if len(acts) > 1:
        raise InputError(f"the actor mixes activations {sorted(acts)}")
    weights, biases = [], []
    for lin in linears:
        w = lin.weight.detach().cpu().numpy().astype(np.float32)
        b = (np.zeros(w.shape[0], np.float32) if lin.bias is None
             else lin.bias.detach().cpu().numpy().astype(np.float32))
        weights.append(w)
        biases.append(b)
    activation = acts.pop() if acts else ("relu" if squash else "tanh")  # no hidden layer
    return MLPPolicy(weights=tuple(weights), biases=tuple(biases), activation=activation,
                     squash=squash)


def torch_actor(model: Any) -> nn.Module:
    """The actor of an SB3 model as a torch module ``obs (batch, obs_dim) -> action (batch,
    act_dim)`` in [-1, 1]: the deterministic action SB3's ``predict`` computes (before its
    rescaling to the action space, the identity on [-1, 1]). Shares the model's layers."""
    import torch  # noqa: PLC0415  optional: the rl extra
    from torch import nn  # noqa: PLC0415  optional: the rl extra

    fx, hidden, out, squash = _parts(model)

    class Actor(nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.features = fx
            self.hidden = nn.Sequential(*hidden)
            self.out = out

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            y = self.out(self.hidden(self.features(obs.float())))
            return torch.tanh(y) if squash else torch.clamp(y, -1.0, 1.0)

    return Actor().train(False)  # inference mode


def as_action(y: np.ndarray, squash: bool) -> np.ndarray:
    """SB3's last step of ``predict`` on Box(-1, 1): ``low + 0.5 (a + 1) (high - low)`` for a
    squashed policy, ``clip(a, low, high)`` otherwise, in float32 as SB3 does."""
    low, high = np.float32(-1.0), np.float32(1.0)
    if squash:
        return np.asarray(low + (0.5 * (y + 1.0) * (high - low)), dtype=np.float32)
    return np.clip(y, low, high).astype(np.float32)


def row_forward(model: Any) -> Callable[[np.ndarray], np.ndarray]:
    """SB3's deterministic ``predict`` of ``model`` (an ``MlpPolicy`` SAC, TD3 or PPO) on each
    observation of a batch (n, obs_dim) *alone*: the (n, act_dim) float32 actions, row r the
    bits of ``model.predict(obs[r:r + 1], deterministic=True)``.

    The same float32 operations as the actor's modules (``F.linear`` is what ``nn.Linear``
    calls, then the hidden activation, ``tanh`` or ``clamp``, :func:`as_action`), one
    observation at a time: a batched product would give a row's action bits that depend on
    the batch's size (module docstring of :mod:`agents.episodes`). Calling the layers'
    functions directly spends about a third of what the modules' calls cost (measured on the
    shipped residual agent: ~55 µs per observation against ~165 µs, and ~400 µs for a
    ``predict`` call). ``ValueError`` for a model that is no plain MLP (:func:`torch_actor`'s
    rules).
    """
    import torch  # noqa: PLC0415  optional: the rl extra
    from torch import nn  # noqa: PLC0415  optional: the rl extra
    from torch.nn import functional  # noqa: PLC0415  optional: the rl extra

    _, hidden, out, squash = _parts(model)
    model.policy.set_training_mode(False)  # as predict does (no dropout or batch norm here)
    layers = [(m.weight, m.bias) for m in hidden if isinstance(m, nn.Linear)]
    acts = [torch.relu if isinstance(m, nn.ReLU) else torch.tanh for m in hidden
            if not isinstance(m, nn.Linear)]
    layers.append((out.weight, out.bias))
    device = model.device

    def forward(obs: np.ndarray) -> np.ndarray:
        x32 = np.ascontiguousarray(obs, dtype=np.float32)  # preprocess_obs: .float()
        y = np.empty((len(x32), out.out_features), dtype=np.float32)
        with torch.no_grad():
            for r in range(len(x32)):
                x = torch.as_tensor(x32[r:r + 1], device=device)
                for k, (w, b) in enumerate(layers):
                    x = functional.linear(x, w, b)
                    if k < len(acts):
                        x = acts[k](x)
                x = torch.tanh(x) if squash else torch.clamp(x, -1.0, 1.0)
                y[r] = x.cpu().numpy()[0]
        return as_action(y, squash)

    return forward
