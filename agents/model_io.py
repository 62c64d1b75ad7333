"""A trained agent as SB3's zip plus the settings of the env it was trained on.

``save_agent(model, "DIR/name", settings)`` writes ``DIR/name.zip`` (SB3's ``model.save``) and
``DIR/name.json`` beside it::

    {
      "format": "twolink-agent/1",
      "algo": "sac", "env": "residual", "env_id": "twolink_gym/Residual-v0",
      "env_kwargs": {...},          # the env's EnvConfig.to_dict(): scenario, decision period,
                                    # residual scale, action smoothing, reward, trajectory ...
      "observation_layout": {...},  # names, scales, units of every observation entry
      "action_dim": 2,
      "train": {...},               # command, seed, config, training worlds, selection
      "versions": {...}             # twolink-gym, stable-baselines3, torch, gymnasium, python
    }

``versions`` is :func:`twolink_gym.files.package_versions` of :data:`DEPENDENCIES`, keyed by
distribution name. Agents saved before (the shipped one among them) key it ``twolink_gym``,
``stable_baselines3``, ``torch``, ``gymnasium``; the table is a record for people, no code
reads its keys, so files of either kind load.

:func:`load_agent` reads both back; ``twolink evaluate --model`` rebuilds the env from
``env_kwargs`` and refuses to run when that env's observation layout differs from the saved
one, so a model is always evaluated on the env it was trained on.

**Security**: ``load_agent`` calls SB3's ``load``, which unpickles parts of the zip: loading a
file runs code from it. Load only files you trust (the one shipped in ``agents/models/`` and
your own). The portable format of :mod:`agents.portable` (``agent.json`` +
``agent.safetensors``, made by :func:`agents.portable.export_agent`) is plain data, with the
same settings (:class:`AgentSettings`, under its own format tag); this module reads the zip
only, :func:`agents.formats.load_agent` and :func:`agents.formats.load_settings` either format.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym.errors import InputError
from twolink_gym.files import atomic_output, atomic_write_text, read_settings
from twolink_gym.validation import check_int

from .config import ALGOS, ENV_IDS

__all__ = ["DEPENDENCIES", "FORMAT", "AgentSettings", "agent_paths", "load_agent",
           "load_model", "load_settings", "save_agent", "shipped_model"]

FORMAT = "twolink-agent/1"
"""The ``format`` entry of the JSON beside an SB3 zip."""
DEPENDENCIES = ("twolink-gym", "stable-baselines3", "torch", "gymnasium")
"""The distributions whose versions a saved agent records (``versions``)."""
MODELS_DIR = Path(__file__).resolve().parent / "models"
"""The shipped trained agents (package data)."""


@dataclass
class AgentSettings:
    """What travels with a trained agent (the JSON beside the zip; see the module docstring),
    in either format: a portable agent's ``agent.json`` (:mod:`agents.portable`) holds the same
    entries under its own ``format`` tag."""

    algo: str
    env: str
    env_id: str
    env_kwargs: dict[str, Any]
    observation_layout: dict[str, Any]
    action_dim: int
    train: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    def to_dict(self, format_tag: str = FORMAT) -> dict[str, Any]:
        """The plain data of the settings, with ``format_tag`` as ``format`` (the zip's JSON
        by default)."""
        return {"format": format_tag, "algo": self.algo, "env": self.env, "env_id": self.env_id,
                "env_kwargs": self.env_kwargs, "observation_layout": self.observation_layout,
                "action_dim": self.action_dim, "train": self.train, "versions": self.versions}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "settings", *,
                  format_tag: str = FORMAT) -> AgentSettings:
        """Check and read the plain data of :meth:`to_dict` (``ValueError`` naming ``source``
        and the bad entry); ``format`` must be ``format_tag`` (the zip's JSON by default,
        :data:`agents.portable.FORMAT` for a portable agent)."""
        got = data.get("format") if isinstance(data, dict) else None
        if got != format_tag:
            raise InputError(f"{source}: not a twolink agent settings file (format must be "
                             f"{format_tag!r}, got {got!r})")
        missing = [k for k in ("algo", "env", "env_id", "env_kwargs", "observation_layout",
                               "action_dim") if k not in data]
        if missing:
            raise InputError(f"{source}: missing key(s) {missing}")
        if data["algo"] not in ALGOS:
            raise InputError(f"{source}: algo must be one of {list(ALGOS)}, got "
                             f"{data['algo']!r}")
        if data["env"] not in ENV_IDS or data["env_id"] != ENV_IDS[data["env"]]:
            raise InputError(f"{source}: env must be one of {list(ENV_IDS)} with env_id "
                             f"{ENV_IDS.get(data['env'], '...')!r}, got env {data['env']!r}, "
                             f"env_id {data['env_id']!r}")
        for k in ("env_kwargs", "observation_layout"):
            if not isinstance(data[k], dict):
                raise InputError(f"{source}: {k} must be a table, got "
                                 f"{type(data[k]).__name__}")
        a = check_int(f"{source}: action_dim", data["action_dim"], low=1)
        for k in ("train", "versions"):
            if not isinstance(data.get(k, {}), dict):
                raise InputError(f"{source}: {k} must be a table")
        return cls(algo=data["algo"], env=data["env"], env_id=data["env_id"],
                   env_kwargs=dict(data["env_kwargs"]),
                   observation_layout=dict(data["observation_layout"]),
                   action_dim=a, train=dict(data.get("train", {})),
                   versions=dict(data.get("versions", {})))


def agent_paths(path: str | Path) -> tuple[Path, Path]:
    """(zip, json) of an agent given as ``name``, ``name.zip``, ``name.json`` or a folder
    holding exactly one agent (``best_model`` preferred). ``name`` wins over a folder of that
    name: ``agents/models/residual_sac`` is ``residual_sac.zip``, not the folder beside it."""
    p = Path(path)
    if p.is_dir() and not p.with_name(p.name + ".zip").is_file():
        best = p / "best_model.zip"
        zips = [best] if best.exists() else sorted(p.glob("*.zip"))
        if len(zips) != 1:
            raise InputError(f"--model {p}: a folder must hold best_model.zip or exactly one "
                             f".zip, found {[z.name for z in zips]}")
        p = zips[0]
    if p.suffix in (".zip", ".json"):
        p = p.with_suffix("")
    return p.with_suffix(".zip"), p.with_suffix(".json")


def save_agent(model: Any, path: str | Path, settings: AgentSettings) -> tuple[Path, Path]:
    """Write ``model`` (SB3, without its replay buffer) and ``settings`` beside it, each
    atomically (temporary file, then rename: a kill leaves the previous file or none)."""
    zpath, jpath = agent_paths(Path(path).with_suffix(".zip"))
    zpath.parent.mkdir(parents=True, exist_ok=True)
    with atomic_output(zpath, "model") as tmp:
        model.save(tmp)
    atomic_write_text(jpath, json.dumps(settings.to_dict(), indent=1) + "\n", "model")
    return zpath, jpath


def load_settings(path: str | Path) -> AgentSettings:
    """The settings of the SB3 agent at ``path``, from the JSON beside its zip (no pickled
    code is run). :func:`agents.formats.load_settings` reads a portable agent's too."""
    zpath, jpath = agent_paths(path)
    if not jpath.is_file():
        raise InputError(f"--model {path}: no settings file {jpath.name} beside the model; a "
                         "twolink agent is a .zip with its .json")
    data = read_settings(jpath, "--model", formats=("json",))
    return AgentSettings.from_dict(data, source=f"--model {jpath}")


def load_agent(path: str | Path, device: str = "cpu") -> tuple[Any, AgentSettings]:
    """Load a saved SB3 agent: (SB3 model, settings). Runs pickled code: trusted files only.
    :func:`agents.formats.load_agent` also loads a portable agent (without unpickling
    anything)."""
    settings = load_settings(path)
    zpath, _ = agent_paths(path)
    if not zpath.is_file():
        raise InputError(f"--model {path}: no such model file {zpath}")
    model = load_model(zpath, settings.algo, name="--model", device=device)
    obs = getattr(model.observation_space, "shape", None)
    names = settings.observation_layout.get("names")
    act = getattr(model.action_space, "shape", None)
    if (isinstance(names, list) and obs != (len(names),)) or act != (settings.action_dim,):
        raise InputError(f"--model {zpath}: the model observes shape {obs} and acts with "
                         f"shape {act}, but its settings say ({len(names or [])},) and "
                         f"({settings.action_dim},): the .zip and .json are not one agent")
    return model, settings


def load_model(zpath: Path, algo: str, *, name: str = "--model", device: str = "cpu",
               **kwargs: Any) -> Any:
    """SB3's ``<ALGO>.load(zpath, **kwargs)``, any failure (not a zip, another algorithm's zip,
    a truncated file) as a ``ValueError`` naming ``name``. Runs pickled code: trusted files."""
    from .algorithms import algo_class  # noqa: PLC0415  loads SB3 and torch (the rl extra)

    cls = algo_class(algo)
    if not zipfile.is_zipfile(zpath):
        raise InputError(f"{name} {zpath}: not a stable-baselines3 model (not a zip file)")
    try:
        model = cls.load(zpath, device=device, **kwargs)
    except Exception as exc:  # SB3 raises KeyError, ValueError, pickle and zip errors
        raise InputError(f"{name} {zpath}: cannot load it as a stable-baselines3 "
                         f"{algo.upper()} model ({type(exc).__name__}: {exc})") from None
    if not isinstance(model, cls):
        raise InputError(f"{name} {zpath}: not a {algo.upper()} model")
    return model


def shipped_model(name: str = "residual_sac") -> Path:
    """Path (without suffix) of a trained agent shipped in ``agents/models/``."""
    zpath, _ = agent_paths(MODELS_DIR / name)
    if not zpath.is_file():
        have = sorted(p.stem for p in MODELS_DIR.glob("*.zip"))
        raise InputError(f"no shipped model {name!r}; shipped: {have}")
    return zpath.with_suffix("")
