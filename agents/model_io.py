"""A trained agent on disk: SB3's zip plus the settings of the env it was trained on.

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
      "versions": {...}
    }

:func:`load_agent` reads both back; ``twolink evaluate --model`` rebuilds the env from
``env_kwargs`` and refuses to run when that env's observation layout differs from the saved
one, so a model is always evaluated on the env it was trained on.

**Security**: ``load_agent`` calls SB3's ``load``, which unpickles parts of the zip: loading a
file runs code from it. Load only files you trust (the one shipped in ``agents/models/`` and
your own). The portable format of :mod:`agents.portable` (``agent.json`` +
``agent.safetensors``, made by :func:`agents.portable.export_agent`) is plain data: ``load_agent``
and :func:`load_settings` read it without unpickling anything.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_output, atomic_write_text, read_settings
from twolink_gym.validation import check_int

__all__ = ["FORMAT", "AgentSettings", "agent_paths", "load_agent", "load_model",
           "load_settings", "save_agent", "shipped_model"]

FORMAT = "twolink-agent/1"
MODELS_DIR = Path(__file__).resolve().parent / "models"
"""The shipped trained agents (package data)."""


@dataclass
class AgentSettings:
    """What travels with a trained agent (the JSON beside the zip; see the module docstring)."""

    algo: str
    env: str
    env_id: str
    env_kwargs: dict[str, Any]
    observation_layout: dict[str, Any]
    action_dim: int
    train: dict[str, Any] = field(default_factory=dict)
    versions: dict[str, str] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"format": FORMAT, "algo": self.algo, "env": self.env, "env_id": self.env_id,
                "env_kwargs": self.env_kwargs, "observation_layout": self.observation_layout,
                "action_dim": self.action_dim, "train": self.train, "versions": self.versions}

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "settings") -> AgentSettings:
        """Check and read the plain data of :meth:`to_dict` (``ValueError`` naming ``source``
        and the bad entry)."""
        from .config import ALGOS, ENV_IDS

        if not isinstance(data, dict) or data.get("format") != FORMAT:
            raise ValueError(f"{source}: not a twolink agent settings file (format must be "
                             f"{FORMAT!r})")
        missing = [k for k in ("algo", "env", "env_id", "env_kwargs", "observation_layout",
                               "action_dim") if k not in data]
        if missing:
            raise ValueError(f"{source}: missing key(s) {missing}")
        if data["algo"] not in ALGOS:
            raise ValueError(f"{source}: algo must be one of {list(ALGOS)}, got "
                             f"{data['algo']!r}")
        if data["env"] not in ENV_IDS or data["env_id"] != ENV_IDS[data["env"]]:
            raise ValueError(f"{source}: env must be one of {list(ENV_IDS)} with env_id "
                             f"{ENV_IDS.get(data['env'], '...')!r}, got env {data['env']!r}, "
                             f"env_id {data['env_id']!r}")
        for k in ("env_kwargs", "observation_layout"):
            if not isinstance(data[k], dict):
                raise ValueError(f"{source}: {k} must be a table, got "
                                 f"{type(data[k]).__name__}")
        a = check_int(f"{source}: action_dim", data["action_dim"], low=1)
        for k in ("train", "versions"):
            if not isinstance(data.get(k, {}), dict):
                raise ValueError(f"{source}: {k} must be a table")
        return cls(algo=data["algo"], env=data["env"], env_id=data["env_id"],
                   env_kwargs=dict(data["env_kwargs"]),
                   observation_layout=dict(data["observation_layout"]),
                   action_dim=a, train=dict(data.get("train", {})),
                   versions=dict(data.get("versions", {})))


def versions() -> dict[str, str]:
    """Versions of the packages a saved agent depends on."""
    import gymnasium
    import stable_baselines3
    import torch

    import twolink_gym

    return {"twolink_gym": twolink_gym.__version__,
            "stable_baselines3": stable_baselines3.__version__, "torch": torch.__version__,
            "gymnasium": gymnasium.__version__}


def agent_paths(path: str | Path) -> tuple[Path, Path]:
    """(zip, json) of an agent given as ``name``, ``name.zip``, ``name.json`` or a folder
    holding exactly one agent (``best_model`` preferred). ``name`` wins over a folder of that
    name: ``agents/models/residual_sac`` is ``residual_sac.zip``, not the folder beside it."""
    p = Path(path)
    if p.is_dir() and not p.with_name(p.name + ".zip").is_file():
        best = p / "best_model.zip"
        zips = [best] if best.exists() else sorted(p.glob("*.zip"))
        if len(zips) != 1:
            raise ValueError(f"--model {p}: a folder must hold best_model.zip or exactly one "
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
    """The settings of the agent at ``path`` (no pickled code is run): an SB3 agent's JSON, or
    a portable agent's ``agent.json`` (:mod:`agents.portable`)."""
    from .portable import is_portable, load_portable_settings

    if is_portable(path):
        return load_portable_settings(path)[0]
    zpath, jpath = agent_paths(path)
    if not jpath.is_file():
        raise ValueError(f"--model {path}: no settings file {jpath.name} beside the model; a "
                         "twolink agent is a .zip with its .json")
    data = read_settings(jpath, "--model", formats=("json",))
    return AgentSettings.from_dict(data, source=f"--model {jpath}")


def load_agent(path: str | Path, device: str = "cpu") -> tuple[Any, AgentSettings]:
    """Load a saved agent: (SB3 model, settings). Runs pickled code: trusted files only.

    A portable agent (a folder with ``agent.json`` and ``agent.safetensors``, or
    ``NAME.safetensors``; :mod:`agents.portable`) loads as (:class:`~agents.portable
    .PortablePolicy`, settings) instead, from JSON and raw arrays: nothing is unpickled."""
    from .portable import is_portable, load_portable

    if is_portable(path):
        portable = load_portable(path)
        return portable, portable.settings
    settings = load_settings(path)
    zpath, _ = agent_paths(path)
    if not zpath.is_file():
        raise ValueError(f"--model {path}: no such model file {zpath}")
    model = load_model(zpath, settings.algo, name="--model", device=device)
    obs = getattr(model.observation_space, "shape", None)
    names = settings.observation_layout.get("names")
    act = getattr(model.action_space, "shape", None)
    if (isinstance(names, list) and obs != (len(names),)) or act != (settings.action_dim,):
        raise ValueError(f"--model {zpath}: the model observes shape {obs} and acts with "
                         f"shape {act}, but its settings say ({len(names or [])},) and "
                         f"({settings.action_dim},): the .zip and .json are not one agent")
    return model, settings


def load_model(zpath: Path, algo: str, *, name: str = "--model", device: str = "cpu",
               **kwargs: Any) -> Any:
    """SB3's ``<ALGO>.load(zpath, **kwargs)``, any failure (not a zip, another algorithm's zip,
    a truncated file) as a ``ValueError`` naming ``name``. Runs pickled code: trusted files."""
    import zipfile

    from .algorithms import algo_class

    cls = algo_class(algo)
    if not zipfile.is_zipfile(zpath):
        raise ValueError(f"{name} {zpath}: not a stable-baselines3 model (not a zip file)")
    try:
        model = cls.load(zpath, device=device, **kwargs)
    except Exception as exc:  # SB3 raises KeyError, ValueError, pickle and zip errors
        raise ValueError(f"{name} {zpath}: cannot load it as a stable-baselines3 "
                         f"{algo.upper()} model ({type(exc).__name__}: {exc})") from None
    if not isinstance(model, cls):
        raise ValueError(f"{name} {zpath}: not a {algo.upper()} model")
    return model


def shipped_model(name: str = "residual_sac") -> Path:
    """Path (without suffix) of a trained agent shipped in ``agents/models/``."""
    zpath, _ = agent_paths(MODELS_DIR / name)
    if not zpath.is_file():
        have = sorted(p.stem for p in MODELS_DIR.glob("*.zip"))
        raise ValueError(f"no shipped model {name!r}; shipped: {have}")
    return zpath.with_suffix("")
