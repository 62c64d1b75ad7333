"""Trained agents as files anyone can load: weights, settings and an ONNX graph, no pickle.

:func:`export_agent` turns a saved SB3 agent (``NAME.zip`` + ``NAME.json``, see
:mod:`agents.model_io`) into a folder of three plain-data files::

    out/agent.safetensors   the actor's deterministic policy, an MLP
                            (:class:`twolink_gym.export.policy.MLPPolicy`: raw float32 arrays)
    out/agent.json          the settings of the zip's JSON (algo, env, env_id, env_kwargs,
                            observation_layout with names and scales, action_dim, train,
                            versions) with format "twolink-portable-agent/1", plus "policy"
                            (layer sizes, activation, squash, the ONNX file's input and
                            output names) and "export" (the exporting package versions, the
                            source zip's name and sha256)
    out/policy.onnx         the torch actor as an ONNX graph: input "obs" (batch, obs_dim)
                            float32 with a dynamic batch axis, first output "action"
                            (batch, action_dim) in [-1, 1]

The action is that of SB3's deterministic ``predict``: SAC ``tanh(mu(latent_pi(obs)))``, TD3
``mu(obs)`` (its last layer a ``tanh``), PPO ``clip(action_net(policy_net(obs)), -1, 1)``;
on the twolink envs (action space [-1, 1]) SB3's rescaling to the action space is the
identity up to float32 rounding, which :class:`PortablePolicy` repeats. Before it writes
anything, ``export_agent`` plays one episode with the SB3 model and checks on every
observation of it that the numpy MLP gives SB3's actions to 1e-6 and onnxruntime gives the
torch actor's to 1e-5 (``ValueError`` otherwise). Agents with gSDE or a features extractor
other than SB3's ``FlattenExtractor`` are refused (they are no plain MLP).

:func:`load_portable` reads ``agent.json`` and ``agent.safetensors`` back into a
:class:`PortablePolicy`, with SB3's ``predict`` signature, so ``twolink evaluate --model
DIR`` (or ``DIR/agent.safetensors``) and :func:`agents.evaluate` run it as they run a zip
(:func:`agents.formats.load_agent` tells the two apart by the path). Loading it runs no
code from the files: JSON and safetensors are parsed, nothing is unpickled, and neither
torch nor stable-baselines3 is needed. Exporting loads the zip with SB3 (pickled code:
trusted files only). The shipped residual agent is also shipped this way, in
``agents/models/residual_sac/`` (``--model shipped-portable``, or
``--model agents/models/residual_sac/agent.safetensors``; the folder's bare name
``agents/models/residual_sac`` still means the zip ``residual_sac.zip`` beside it).
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from twolink_gym.errors import InputError
from twolink_gym.export.policy import MLPPolicy, load_policy, save_policy
from twolink_gym.files import (
    atomic_write_bytes,
    atomic_write_text,
    ensure_dir,
    package_versions,
    read_settings,
)

from .actor import as_action, policy_from_model, torch_actor
from .episodes import run_episodes
from .model_io import MODELS_DIR, AgentSettings, agent_paths, load_agent

if TYPE_CHECKING:  # torch only when exporting
    from torch import nn

__all__ = ["FORMAT", "ONNX_INPUT", "ONNX_OUTPUT", "ONNX_TOLERANCE", "NUMPY_TOLERANCE",
           "PortablePolicy", "export_agent", "is_portable", "load_portable",
           "load_portable_settings", "portable_paths", "shipped_portable"]
# as_action, policy_from_model and torch_actor live in agents.actor (documented there); they
# stay importable from here.

FORMAT = "twolink-portable-agent/1"
"""The ``format`` entry of a portable agent's ``agent.json``."""

ONNX_INPUT = "obs"
ONNX_OUTPUT = "action"
ONNX_OPSET = 17
ONNX_TOLERANCE = 1e-5
"""Largest ``|onnxruntime - torch actor|`` allowed on the actions of the checked episode."""
NUMPY_TOLERANCE = 1e-6
"""Largest ``|numpy MLP - SB3 predict|`` allowed on the actions of the checked episode."""

EXPORT_DEPENDENCIES = ("twolink-gym", "torch", "onnx", "onnxruntime", "safetensors", "numpy")
"""The distributions whose versions ``agent.json`` records under ``export.versions``
(:func:`twolink_gym.files.package_versions`, keyed by distribution name; agents exported
before, the shipped one among them, key it ``twolink_gym``, ``torch`` ...: no code reads the
keys, so files of either kind load)."""

CHECK_SEED = 100
"""The world (``scenario_seed``) of the episode :func:`export_agent` checks on by default."""

_SQUASHED_ALGOS = {"sac": True, "td3": True, "ppo": False}


# --- where the files are ----------------------------------------------------------------------


def portable_paths(path: str | Path) -> tuple[Path, Path] | None:
    """(agent.json, agent.safetensors) of a portable agent given as its folder (holding
    ``agent.json`` or ``agent.safetensors``), ``NAME.safetensors`` or ``NAME.json`` with
    ``NAME.safetensors`` beside it; None when ``path`` names something else (an SB3 zip).
    A folder ``NAME`` with ``NAME.zip`` beside it names the zip (as
    :func:`agents.model_io.agent_paths` reads it): give ``NAME/agent.safetensors`` then."""
    p = Path(path)
    if p.is_dir() and not p.with_name(p.name + ".zip").is_file():
        if (p / "agent.json").exists() or (p / "agent.safetensors").exists():
            return p / "agent.json", p / "agent.safetensors"
        return None
    if p.suffix == ".safetensors":
        return p.with_suffix(".json"), p
    if p.suffix == ".json" and p.with_suffix(".safetensors").exists():
        return p, p.with_suffix(".safetensors")
    return None


def is_portable(path: str | Path) -> bool:
    """Whether ``path`` names a portable agent (see :func:`portable_paths`)."""
    return portable_paths(path) is not None


def shipped_portable(name: str = "residual_sac") -> Path:
    """The weights of a shipped agent in the portable format,
    ``agents/models/NAME/agent.safetensors`` (its ``agent.json`` beside it). The file, not the
    folder: ``agents/models/NAME`` names the SB3 zip ``NAME.zip``."""
    weights = MODELS_DIR / name / "agent.safetensors"
    if not (weights.is_file() and weights.with_suffix(".json").is_file()):
        have = sorted(p.parent.name for p in MODELS_DIR.glob("*/agent.json"))
        raise InputError(f"no shipped portable model {name!r}; shipped: {have}")
    return weights


def portable_label(path: str | Path) -> str:
    """A short name of the agent at ``path`` for tables: its folder's name for ``DIR`` or
    ``DIR/agent.*``, else the file's stem, and ``portable``."""
    p = Path(path)
    stem = p.name if p.is_dir() else (p.parent.name if p.stem == "agent" else p.stem)
    return f"{stem}, portable"


# --- the loaded policy ------------------------------------------------------------------------


@dataclass(frozen=True)
class PortablePolicy:
    """A portable agent: its :class:`MLPPolicy` and its settings, with SB3's ``predict``.

    ``policy(obs)`` is the action in [-1, 1]; ``predict`` adds SB3's float32 rescaling to
    the action space (Box(-1, 1)), so it gives SB3's deterministic ``predict`` of the model it
    was exported from (to float32 rounding of the matrix products, ~1e-7).
    """

    policy: MLPPolicy
    settings: AgentSettings
    source: Path

    batch_invariant: ClassVar[bool] = True
    """An observation's action does not depend on the rest of its batch (the MLP's forward
    is one product per observation: :meth:`twolink_gym.export.policy.MLPPolicy.__call__`)."""

    @property
    def observation_shape(self) -> tuple[int]:
        """One observation's shape (obs_dim,)."""
        return (self.policy.n_in,)

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[np.ndarray, None]:
        """The action for one observation (obs_dim,) -> (act_dim,) or a batch (n, obs_dim) ->
        (n, act_dim), and None (the policy has no state; ``episode_start`` is ignored).
        Only deterministic actions: the file holds the mean action, not the noise."""
        if not deterministic:
            raise InputError("deterministic: a portable agent holds the deterministic policy "
                             "only (the mean action); deterministic must be True")
        obs = np.asarray(observation, dtype=np.float32)
        n = self.policy.n_in
        if obs.shape != (n,) and not (obs.ndim == 2 and obs.shape[1] == n):
            raise InputError(f"observation must have shape ({n},) or (n_envs, {n}), got "
                             f"{obs.shape}")
        return as_action(self.policy(obs), self.policy.squash), None


def load_portable_settings(path: str | Path, name: str = "--model"
                           ) -> tuple[AgentSettings, dict[str, Any], Path]:
    """(settings, the "policy" table, the weights file) of the portable agent at ``path``,
    from ``agent.json`` (JSON only; ``ValueError`` naming ``name`` and the file)."""
    paths = portable_paths(path)
    if paths is None:
        raise InputError(f"{name} {path}: not a portable agent (a folder with agent.json and "
                         "agent.safetensors, or NAME.safetensors with NAME.json)")
    jpath, wpath = paths
    if not jpath.is_file():
        raise InputError(f"{name} {path}: no settings file {jpath} beside the weights")
    data = read_settings(jpath, name, formats=("json",))
    settings = AgentSettings.from_dict(data, source=f"{name} {jpath}", format_tag=FORMAT)
    table = data.get("policy")
    if not isinstance(table, dict):
        raise InputError(f"{name} {jpath}: missing the table 'policy' (sizes, activation, "
                         "squash)")
    sizes = table.get("sizes")
    if not (isinstance(sizes, list) and len(sizes) >= 2 and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 1 for s in sizes)):
        raise InputError(f"{name} {jpath}: policy.sizes must be a list of >= 2 integers >= 1, "
                         f"got {sizes!r}")
    if table.get("activation") not in ("relu", "tanh") or not isinstance(table.get("squash"),
                                                                         bool):
        raise InputError(f"{name} {jpath}: policy.activation must be 'relu' or 'tanh' and "
                         f"policy.squash true or false, got {table.get('activation')!r}, "
                         f"{table.get('squash')!r}")
    if table["squash"] != _SQUASHED_ALGOS[settings.algo]:
        raise InputError(f"{name} {jpath}: policy.squash {table['squash']} does not fit algo "
                         f"{settings.algo!r} (SAC and TD3 squash, PPO clips)")
    names = settings.observation_layout.get("names")
    scales = settings.observation_layout.get("scales")
    if not (isinstance(names, list) and isinstance(scales, list) and len(names) == len(scales)):
        raise InputError(f"{name} {jpath}: observation_layout must hold names and scales of "
                         "one length")
    if sizes[0] != len(names) or sizes[-1] != settings.action_dim:
        raise InputError(f"{name} {jpath}: policy.sizes {sizes} takes {sizes[0]} inputs and "
                         f"gives {sizes[-1]}, but the observation has {len(names)} entries "
                         f"and action_dim is {settings.action_dim}")
    return settings, table, wpath


def load_portable(path: str | Path, name: str = "--model") -> PortablePolicy:
    """Load a portable agent (``DIR``, ``DIR/agent.safetensors`` or ``DIR/agent.json``):
    JSON and safetensors only, nothing unpickled. ``ValueError`` naming ``name`` and the file
    for a missing or truncated file, or settings that do not fit the weights."""
    settings, table, wpath = load_portable_settings(path, name)
    if not wpath.is_file():
        raise InputError(f"{name} {path}: no weights file {wpath}")
    try:
        policy = load_policy(wpath)
    except ValueError as exc:
        raise InputError(f"{name} {wpath}: {str(exc).removeprefix('path: ')}") from None
    want = (list(policy.sizes), policy.activation, policy.squash)
    got = (table["sizes"], table["activation"], table["squash"])
    if want != got:
        raise InputError(f"{name} {wpath}: the weights are sizes {want[0]}, activation "
                         f"{want[1]!r}, squash {want[2]}, but its settings say {got[0]}, "
                         f"{got[1]!r}, {got[2]}: the .safetensors and .json are not one agent")
    return PortablePolicy(policy=policy, settings=settings, source=wpath)


# --- export -----------------------------------------------------------------------------------


class _Recorder:
    """An SB3 model's ``predict`` that keeps every observation and action it sees."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.obs: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []

    def predict(self, observation: Any, state: Any = None, episode_start: Any = None,
                deterministic: bool = True) -> tuple[Any, Any]:
        action, state = self.model.predict(observation, state=state,
                                           episode_start=episode_start,
                                           deterministic=deterministic)
        obs = np.array(observation, dtype=np.float32)
        self.obs.append(obs.reshape(-1, obs.shape[-1]))
        self.actions.append(np.array(action, dtype=np.float32).reshape(len(self.obs[-1]), -1))
        return action, state


def _onnx_bytes(actor: nn.Module, n_in: int) -> bytes:
    """``actor`` as ONNX (TorchScript exporter: the dynamo one needs onnxscript)."""
    import torch  # noqa: PLC0415  optional: the rl extra

    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        f = Path(tmp) / "policy.onnx"
        torch.onnx.export(actor, (torch.zeros(1, n_in),), f, input_names=[ONNX_INPUT],
                          output_names=[ONNX_OUTPUT], opset_version=ONNX_OPSET,
                          dynamic_axes={ONNX_INPUT: {0: "batch"}, ONNX_OUTPUT: {0: "batch"}},
                          dynamo=False)
        return f.read_bytes()


def onnx_actions(onnx_model: bytes | str | Path, obs: np.ndarray) -> np.ndarray:
    """The first output of the ONNX graph (onnxruntime, CPU) for observations (n, obs_dim)."""
    import onnxruntime as ort  # noqa: PLC0415  optional: the export extra

    src = str(onnx_model) if isinstance(onnx_model, Path) else onnx_model
    sess = ort.InferenceSession(src, providers=["CPUExecutionProvider"])
    out = sess.run(None, {ONNX_INPUT: np.ascontiguousarray(obs, dtype=np.float32)})
    return np.asarray(out[0])


def export_agent(model_path: str | Path, out: str | Path, *, check_seed: int = CHECK_SEED
                 ) -> dict[str, Path]:
    """Write the saved SB3 agent at ``model_path`` (``NAME.zip`` with ``NAME.json``, or its
    folder) into folder ``out`` as ``agent.safetensors``, ``agent.json`` and ``policy.onnx``
    (the module docstring says what each holds).

    Before writing, one episode is played with the SB3 model on world ``check_seed`` (the
    env of the agent's settings, its full duration) and, on every observation of it, the numpy
    policy must give SB3's actions to :data:`NUMPY_TOLERANCE` and onnxruntime the torch
    actor's to :data:`ONNX_TOLERANCE`. Loads the zip with SB3: pickled code, trusted files
    only. Returns ``{"safetensors": ..., "json": ..., "onnx": ...}``. ``ValueError`` naming
    ``model_path`` or ``out`` for a missing or foreign model file, a model that is no plain
    MLP, or a folder that takes no files.
    """
    import torch  # noqa: PLC0415  optional: the rl extra

    folder = ensure_dir(out, "out")
    if is_portable(model_path):
        raise InputError(f"model_path {model_path}: already a portable agent; export_agent "
                         "reads an SB3 agent (NAME.zip with NAME.json)")
    try:
        model, settings = load_agent(model_path)
        zpath, _ = agent_paths(model_path)
        policy = policy_from_model(model)
    except ValueError as exc:
        raise InputError(f"model_path {model_path}: {str(exc).removeprefix('--model ')}"
                         ) from None
    recorder = _Recorder(model)
    run_episodes(recorder, settings.env_id, settings.env_kwargs, [check_seed])
    obs = np.concatenate(recorder.obs)
    sb3 = np.concatenate(recorder.actions)
    ours = as_action(policy(obs), policy.squash)
    err_np = float(np.max(np.abs(ours - sb3)))
    if not err_np <= NUMPY_TOLERANCE:
        raise InputError(f"model_path {zpath}: the numpy policy differs from SB3's predict by "
                         f"{err_np:.3g} > {NUMPY_TOLERANCE:g} on world {check_seed}")
    actor = torch_actor(model)
    with torch.no_grad():
        ref = actor(torch.as_tensor(obs)).numpy()
    onnx_model = _onnx_bytes(actor, policy.n_in)
    got = onnx_actions(onnx_model, obs)
    err_onnx = float(np.max(np.abs(got - ref))) if got.shape == ref.shape else np.inf
    if not err_onnx <= ONNX_TOLERANCE:
        raise InputError(f"model_path {zpath}: the ONNX graph differs from the torch actor by "
                         f"{err_onnx:.3g} > {ONNX_TOLERANCE:g} on world {check_seed}")
    data = {**settings.to_dict(FORMAT),
            "policy": {"file": "agent.safetensors", "sizes": list(policy.sizes),
                       "activation": policy.activation, "squash": policy.squash,
                       "action_space": {"low": -1.0, "high": 1.0},
                       "onnx": {"file": "policy.onnx", "input": ONNX_INPUT,
                                "output": ONNX_OUTPUT, "opset": ONNX_OPSET}},
            "export": {"source": zpath.name,
                       "source_sha256": hashlib.sha256(zpath.read_bytes()).hexdigest(),
                       "check": {"seed": check_seed, "steps": int(len(obs)),
                                 "max_abs_numpy_vs_sb3": err_np,
                                 "max_abs_onnx_vs_torch": err_onnx},
                       "versions": package_versions(*EXPORT_DEPENDENCIES)}}
    paths = {"safetensors": save_policy(policy, folder / "agent.safetensors"),
             "onnx": atomic_write_bytes(folder / "policy.onnx", onnx_model, "out"),
             "json": atomic_write_text(folder / "agent.json",
                                       json.dumps(data, indent=1) + "\n", "out")}
    return paths
