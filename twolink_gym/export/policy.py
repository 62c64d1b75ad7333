"""A trained policy as plain data: the weights of a multilayer perceptron and its activation.

:class:`MLPPolicy` is what an actor of stable-baselines3 (SAC, TD3, PPO with ``MlpPolicy``)
computes for its deterministic action, with nothing but numpy::

    h_0 = obs                                  # the env's observation, float32 (obs_dim,)
    h_i = act(W_i h_{i-1} + b_i)               # hidden layers, act = relu | tanh
    y   = W_L h_{L-1} + b_L                    # the output layer
    a   = tanh(y)  if squash  else  clip(y, -1, 1)

SAC and TD3 squash (``tanh`` on the mean), PPO clips its Gaussian's mean; either way the action
lies in [-1, 1], the action space of every twolink env (one unit of action is the env's own
scale: N m of residual torque, a step of a gain's log, ...). The weights are float32, as in
the torch actor; the forward accumulates in float64 and rounds the action to float32, so it is
the exact forward of the float32 weights to float32 rounding (~6e-8). A float32 forward (torch,
ONNX, C with ``float``) differs from it by its own rounding: the shipped residual agent's
torch actor by up to ~8e-7 on an episode's actions (a 128-wide layer's sums in float32), and
two float32 implementations by up to twice that.

:func:`save_policy` and :func:`load_policy` write and read it as a ``.safetensors`` file
(safetensors' numpy API: a JSON header and raw little-endian arrays; nothing in it is code,
nothing is unpickled). The tensors are ``layers.<i>.weight`` (n_out, n_in) and
``layers.<i>.bias`` (n_out,); the header's metadata holds ``activation``, ``squash`` and the
number of layers. This module imports numpy only (safetensors inside the two functions).
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from ..errors import InputError
from ..files import atomic_write_bytes, output_file

__all__ = ["ACTIVATIONS", "FORMAT", "MLPPolicy", "load_policy", "save_policy"]

ACTIVATIONS = ("relu", "tanh")
"""The activations of the hidden layers."""

FORMAT = "twolink-mlp-policy/1"
"""The ``format`` entry of a policy file's metadata."""


@dataclass(frozen=True)
class MLPPolicy:
    """A multilayer perceptron policy (see the module docstring for what it computes).

    ``weights[i]`` is layer i's matrix (n_out, n_in) and ``biases[i]`` its bias (n_out,), both
    float32; layer i's n_in is layer i-1's n_out. ``activation`` is that of the hidden layers
    (``"relu"`` | ``"tanh"``); ``squash``: ``tanh`` on the output (SAC, TD3 actors), else the
    output is clipped to [-1, 1] (PPO's mean action). The arrays are copied and made read-only.
    """

    weights: tuple[np.ndarray, ...]
    biases: tuple[np.ndarray, ...]
    activation: str
    squash: bool

    batch_invariant: ClassVar[bool] = True
    """An observation's action does not depend on the other observations of its batch
    (:meth:`__call__`)."""

    def __post_init__(self) -> None:
        if not isinstance(self.weights, (tuple, list)) or not isinstance(self.biases,
                                                                         (tuple, list)):
            raise InputError("weights and biases must be sequences of arrays, one per layer")
        if len(self.weights) == 0 or len(self.weights) != len(self.biases):
            raise InputError(f"weights and biases must hold the same number (>= 1) of layers, "
                             f"got {len(self.weights)} and {len(self.biases)}")
        if self.activation not in ACTIVATIONS:
            raise InputError(f"activation must be one of {list(ACTIVATIONS)}, got "
                             f"{self.activation!r}")
        if not isinstance(self.squash, (bool, np.bool_)):
            raise InputError(f"squash must be True or False, got {self.squash!r}")
        ws: list[np.ndarray] = []
        bs: list[np.ndarray] = []
        n_in: int | None = None
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            w = np.array(w, dtype=np.float32, copy=True)
            b = np.array(b, dtype=np.float32, copy=True)
            if w.ndim != 2 or b.shape != (w.shape[0],) or 0 in w.shape:
                raise InputError(f"layer {i}: weight must be (n_out, n_in) and bias (n_out,), "
                                 f"got {w.shape} and {b.shape}")
            if n_in is not None and w.shape[1] != n_in:
                raise InputError(f"layer {i} takes {w.shape[1]} inputs, but layer {i - 1} "
                                 f"gives {n_in}")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(b))):
                raise InputError(f"layer {i}: weights and biases must be finite")
            w.setflags(write=False)
            b.setflags(write=False)
            ws.append(w)
            bs.append(b)
            n_in = w.shape[0]
        object.__setattr__(self, "weights", tuple(ws))
        object.__setattr__(self, "biases", tuple(bs))
        object.__setattr__(self, "squash", bool(self.squash))

    @property
    def n_in(self) -> int:
        """The observation size."""
        return int(self.weights[0].shape[1])

    @property
    def n_out(self) -> int:
        """The action size."""
        return int(self.weights[-1].shape[0])

    @property
    def sizes(self) -> tuple[int, ...]:
        """Layer sizes from the input to the output: (n_in, hidden..., n_out)."""
        return (self.n_in, *(int(w.shape[0]) for w in self.weights))

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """The action in [-1, 1] (..., n_out), float32, of observations (..., n_in).

        Each observation is its own one-row product (a stack of (1, n_in) matrices, which
        numpy multiplies one at a time), never a row of one (n, n_in) matrix product: a BLAS
        matrix product picks its blocking, and so the order of its sums, from the number of
        rows, so a row's last bits would depend on the rows beside it. Here an observation's
        action is the same bits whatever else is in the batch (:attr:`batch_invariant`)."""
        x32 = np.asarray(obs, dtype=np.float32)
        if x32.ndim == 0 or x32.shape[-1] != self.n_in:
            raise InputError(f"obs must have shape (..., {self.n_in}), got {x32.shape}")
        lead = x32.shape[:-1]
        x = x32.astype(np.float64).reshape(-1, 1, self.n_in)  # a stack of one-row matrices
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ w.T.astype(np.float64) + b.astype(np.float64)
            if i < last:
                x = np.maximum(x, 0.0) if self.activation == "relu" else np.tanh(x)
        y = np.tanh(x) if self.squash else np.clip(x, -1.0, 1.0)
        return y.astype(np.float32).reshape(*lead, self.n_out)


def save_policy(policy: MLPPolicy, path: str | os.PathLike[str]) -> Path:
    """Write ``policy`` to ``path`` (``*.safetensors``), atomically (a temporary file beside
    it, then a rename). ``ValueError`` naming ``path`` for another suffix or a folder that
    takes no files. Returns the path."""
    from safetensors.numpy import save  # noqa: PLC0415  optional (the export extra)

    if not isinstance(policy, MLPPolicy):
        raise InputError(f"policy must be an MLPPolicy, got {type(policy).__name__}")
    p = output_file(path, "path", suffix=".safetensors")
    tensors: dict[str, np.ndarray] = {}
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases, strict=True)):
        tensors[f"layers.{i}.weight"] = np.ascontiguousarray(w)
        tensors[f"layers.{i}.bias"] = np.ascontiguousarray(b)
    meta = {"format": FORMAT, "activation": policy.activation,
            "squash": "true" if policy.squash else "false",
            "n_layers": str(len(policy.weights))}
    return atomic_write_bytes(p, save(tensors, metadata=meta), "path")


def load_policy(path: str | os.PathLike[str]) -> MLPPolicy:
    """Read a policy written by :func:`save_policy` (no code is run: safetensors holds raw
    arrays). A missing, truncated or foreign file is a ``ValueError`` naming ``path``."""
    from safetensors.numpy import load  # noqa: PLC0415  optional (the export extra)

    p = Path(path)
    if p.suffix.lower() != ".safetensors":
        raise InputError(f"path: {str(p)!r} must be a .safetensors file")
    if not p.is_file():
        raise InputError(f"path: no such file {str(p)!r}")
    try:
        data = p.read_bytes()
    except OSError as exc:
        raise InputError(f"path: cannot read {str(p)!r}: {exc.strerror or exc}") from None
    try:  # the header: 8 bytes of length, then JSON (its __metadata__ holds ours)
        (n,) = struct.unpack("<Q", data[:8])
        header = json.loads(data[8:8 + n].decode("utf-8")) if 8 + n <= len(data) else None
        tensors = load(data)
    except Exception as exc:  # struct.error, JSON, UTF-8 and safetensors' own errors
        raise InputError(f"path: {str(p)!r} is not a safetensors file (truncated or of another "
                         f"kind: {type(exc).__name__}: {exc})") from None
    meta = header.get("__metadata__") if isinstance(header, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise InputError(f"path: {str(p)!r} is a safetensors file but not a twolink MLP policy "
                         f"(metadata format must be {FORMAT!r})")
    try:
        count = int(meta["n_layers"])
        squash = {"true": True, "false": False}[meta["squash"]]
        activation = str(meta["activation"])
        names = {f"layers.{i}.{k}" for i in range(count) for k in ("weight", "bias")}
        if set(tensors) != names:
            raise InputError(f"tensors {sorted(tensors)} are not those of {count} layers")
        return MLPPolicy(weights=tuple(tensors[f"layers.{i}.weight"] for i in range(count)),
                         biases=tuple(tensors[f"layers.{i}.bias"] for i in range(count)),
                         activation=activation, squash=squash)
    except (KeyError, ValueError) as exc:
        raise InputError(f"path: {str(p)!r}: not a valid MLP policy ({exc})") from None
