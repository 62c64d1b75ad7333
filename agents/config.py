"""Agent settings as data: one TOML file per algorithm and env in ``agents/configs/``.

A config file has two keys and five tables::

    algo = "sac"                 # sac | td3 | ppo
    env = "residual"             # residual | gains | torque  (twolink_gym/<Kind>-v0)
    [env_kwargs]                 # keywords of the env (gym.make_vec(id, **env_kwargs))
    scenario = "uncertain"
    residual_scale = 5.0         # N m per unit of action
    action_filter_hz = 5.0       # first-order smoothing of the residual
    [train]                      # TrainSettings: steps, n_envs, seed, evaluation, checkpoints
    steps = 200_000
    [model]                      # keywords of the SB3 algorithm (SAC(...), TD3(...), PPO(...))
    learning_rate = 3e-4
    [policy]                     # SB3 policy_kwargs (net_arch, log_std_init, ...)
    net_arch = [64, 64]
    [init]                       # InitSettings: start the policy at zero output
    zero_last_layer = true

Every entry can be overridden from the command line with ``--set table.key=value`` (the value
is read as TOML, so ``--set model.gamma=0.98``, ``--set policy.net_arch=[128,128]``,
``--set env_kwargs.scenario="paper"``). ``train`` and ``init`` entries are checked here, and
so are the types and ranges of the common ``model`` entries (:data:`MODEL_CHECKS`: learning
rate > 0, gamma in (0, 1], batch sizes >= 1 ...) and ``policy.net_arch``; NaN and infinite
numbers are refused anywhere. ``env_kwargs`` entries are checked by the env, and unknown
``model``/``policy`` entries by SB3's signatures when the model is built
(:func:`agents.algorithms.build_model`); each as a ``ValueError`` naming the entry. The file is
read by :func:`twolink_gym.files.read_settings` (missing file, bad TOML: ``ValueError``).
"""

from __future__ import annotations

import copy
import dataclasses
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym.errors import InputError
from twolink_gym.files import check_finite_tree, read_settings
from twolink_gym.validation import check_int

from .selection import SELECTIONS

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

__all__ = [
    "ALGOS", "ENV_IDS", "MODEL_CHECKS", "AgentConfig", "InitSettings", "TrainSettings",
    "check_model_settings", "config_path", "load_config", "parse_override", "parse_seeds",
    "progress_overrides", "resolve_config", "with_overrides",
]

ALGOS: tuple[str, ...] = ("sac", "td3", "ppo")
"""The stable-baselines3 algorithms ``twolink train`` runs."""

ENV_IDS: dict[str, str] = {
    "residual": "twolink_gym/Residual-v0",
    "gains": "twolink_gym/Gains-v0",
    "torque": "twolink_gym/Torque-v0",
}
"""``--env`` name -> Gymnasium id."""

CONFIG_DIR = Path(__file__).resolve().parent / "configs"
"""Where the shipped config files live."""

_TABLES = ("env_kwargs", "train", "model", "policy", "init")


def parse_seeds(text: str | int | list[int] | tuple[int, ...], name: str = "seeds"
                ) -> tuple[int, ...]:
    """Seeds from ``"100-109"`` (inclusive range), ``"1,5,9"``, ``"7"`` or a list of ints.

    Each seed must be an integer >= 0; the list must not be empty or repeat a seed.
    """
    if isinstance(text, bool):
        raise InputError(f"{name} must be seeds like '100-109' or '1,2,3', got {text!r}")
    if isinstance(text, int):
        items: list[int] = [text]
    elif isinstance(text, (list, tuple)):
        items = list(text)
    elif isinstance(text, str):
        items = []
        for part in text.replace(" ", "").split(","):
            if not part:
                continue
            try:
                if "-" in part[1:]:
                    lo, hi = part.split("-", 1)
                    a, b = int(lo), int(hi)
                    if b < a:
                        raise ValueError
                    items.extend(range(a, b + 1))
                else:
                    items.append(int(part))
            except ValueError:
                raise InputError(f"{name} must be seeds like '100-109' (a range, inclusive) or "
                                 f"'1,2,3' (a list) of integers >= 0, got {text!r}") from None
    else:
        raise InputError(f"{name} must be a string like '100-109' or a list of ints, got "
                         f"{type(text).__name__}")
    for s in items:
        if isinstance(s, bool) or not isinstance(s, int) or s < 0:
            raise InputError(f"{name} must hold integers >= 0, got {s!r}")
    if not items:
        raise InputError(f"{name} must hold at least one seed, got {text!r}")
    if len(set(items)) != len(items):
        raise InputError(f"{name} must not repeat a seed, got {text!r}")
    return tuple(items)


def _check_float(name: str, value: Any, low: float, high: float) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not low <= value <= high:
        raise InputError(f"{name} must be a number in [{low:g}, {high:g}], got {value!r}")
    return float(value)


def _is_num(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, float))


def _is_int(v: Any) -> bool:
    return not isinstance(v, bool) and isinstance(v, int)


def _ent_coef_ok(algo: str, v: Any) -> bool:
    if _is_num(v):
        return v > 0 if algo == "sac" else v >= 0
    if algo == "sac" and isinstance(v, str) and v.startswith("auto"):
        if v == "auto":
            return True
        try:
            return v.startswith("auto_") and float(v[5:]) > 0
        except ValueError:
            return False
    return False


def _train_freq_ok(v: Any) -> bool:
    if _is_int(v):
        return v >= 1
    return (isinstance(v, list) and len(v) == 2 and _is_int(v[0]) and v[0] >= 1
            and v[1] in ("step", "episode"))


MODEL_CHECKS: dict[str, tuple[str, Any]] = {
    "learning_rate": ("a number > 0", lambda a, v: _is_num(v) and v > 0),
    "gamma": ("a number in (0, 1]", lambda a, v: _is_num(v) and 0 < v <= 1),
    "tau": ("a number in (0, 1]", lambda a, v: _is_num(v) and 0 < v <= 1),
    "gae_lambda": ("a number in [0, 1]", lambda a, v: _is_num(v) and 0 <= v <= 1),
    "batch_size": ("an integer >= 1 (PPO: >= 2)",
                   lambda a, v: _is_int(v) and v >= (2 if a == "ppo" else 1)),
    "buffer_size": ("an integer >= 1", lambda a, v: _is_int(v) and v >= 1),
    "learning_starts": ("an integer >= 0", lambda a, v: _is_int(v) and v >= 0),
    "n_steps": ("an integer >= 1", lambda a, v: _is_int(v) and v >= 1),
    "n_epochs": ("an integer >= 1", lambda a, v: _is_int(v) and v >= 1),
    "policy_delay": ("an integer >= 1", lambda a, v: _is_int(v) and v >= 1),
    "gradient_steps": ("an integer >= 1, or -1 (as many as env steps)",
                       lambda a, v: _is_int(v) and (v >= 1 or v == -1)),
    "train_freq": ("an integer >= 1 or [n, 'step' | 'episode']", lambda a, v: _train_freq_ok(v)),
    "ent_coef": ("SAC: 'auto', 'auto_<init>' or a number > 0; PPO: a number >= 0",
                 _ent_coef_ok),
    "clip_range": ("a number > 0", lambda a, v: _is_num(v) and v > 0),
    "vf_coef": ("a number >= 0", lambda a, v: _is_num(v) and v >= 0),
    "max_grad_norm": ("a number > 0", lambda a, v: _is_num(v) and v > 0),
    "target_policy_noise": ("a number >= 0", lambda a, v: _is_num(v) and v >= 0),
    "target_noise_clip": ("a number >= 0", lambda a, v: _is_num(v) and v >= 0),
}
"""``[model]`` entry -> (what it must be, check(algo, value)). Entries not listed are passed to
SB3 as they are (an unknown one is refused when the model is built)."""


def check_model_settings(algo: str, model: dict[str, Any], policy: dict[str, Any]) -> None:
    """``ValueError`` naming the first ``[model]``/``[policy]`` entry of the wrong type or out of
    range (:data:`MODEL_CHECKS`; ``policy.net_arch``: a list of integers >= 1, or a table
    ``{pi = [...], qf|vf = [...]}`` of such lists)."""
    for key, value in model.items():
        if key in MODEL_CHECKS:
            what, ok = MODEL_CHECKS[key]
            if not ok(algo, value):
                raise InputError(f"model.{key} must be {what}, got {value!r}")
    if "net_arch" in policy:
        arch = policy["net_arch"]
        lists = list(arch.values()) if isinstance(arch, dict) else [arch]
        if not lists or not all(isinstance(x, list) and all(_is_int(n) and n >= 1 for n in x)
                                for x in lists):
            raise InputError(f"policy.net_arch must be a list of layer sizes (integers >= 1), "
                             f"e.g. [64, 64], got {arch!r}")


@dataclass(frozen=True)
class TrainSettings:
    """How a training run is driven (table ``[train]``).

    - ``steps``: total env steps (decisions, summed over the ``n_envs`` arms).
    - ``n_envs``: arms of the native vector env stepped together.
    - ``seed``: the ONE seed of the run: SB3's (torch, numpy, action sampling) and the training
      envs' (env i is reset with ``seed + i``; its worlds are then drawn from its own
      ``np_random``).
    - ``eval_freq``: env steps between evaluations on the validation worlds.
    - ``eval_seeds``: the validation worlds (their ``scenario_seed``); keep them apart from the
      test worlds that ``twolink evaluate`` reports (default 100-109).
    - ``checkpoint_freq``: env steps between checkpoints (0: none).
    - ``tv_margin``: the kept model's validation tv_rate must be at most ``tv_margin`` times
      the baseline's (see :mod:`agents.selection`).
    - ``selection``: which checkpoint is kept, ``"tracking"`` (the lowest rms_error among
      those within the tv_rate margin) or ``"cost"`` (the lowest rms/rms_ref + tv/tv_ref
      among those no worse than the baseline on either; :mod:`agents.selection`).
    - ``torch_threads``: torch's intra-op threads (1 leaves the other core to the simulator).
    - ``progress_bar``: SB3's tqdm/rich progress bar.
    """

    steps: int = 100_000
    n_envs: int = 8
    seed: int = 0
    eval_freq: int = 20_000
    eval_seeds: tuple[int, ...] = tuple(range(1000, 1008))
    checkpoint_freq: int = 50_000
    tv_margin: float = 1.0
    selection: str = "tracking"
    torch_threads: int = 1
    progress_bar: bool = True

    def __post_init__(self) -> None:
        check_int("train.steps", self.steps, low=1)
        check_int("train.n_envs", self.n_envs, low=1)
        check_int("train.seed", self.seed, low=0)
        check_int("train.eval_freq", self.eval_freq, low=0)
        object.__setattr__(self, "eval_seeds", parse_seeds(self.eval_seeds, "train.eval_seeds"))
        check_int("train.checkpoint_freq", self.checkpoint_freq, low=0)
        _check_float("train.tv_margin", self.tv_margin, 0.1, 10.0)
        if self.selection not in SELECTIONS:
            raise InputError(f"train.selection must be one of {list(SELECTIONS)}, got "
                             f"{self.selection!r}")
        check_int("train.torch_threads", self.torch_threads, low=1)
        if not isinstance(self.progress_bar, bool):
            raise InputError(f"train.progress_bar must be true or false, got "
                             f"{self.progress_bar!r}")


@dataclass(frozen=True)
class InitSettings:
    """How the policy starts (table ``[init]``).

    - ``zero_last_layer``: zero the weights and bias of the actor's last linear layer, so the
      deterministic action is exactly 0 at step 0 (on ``residual``: the base controller alone,
      bit for bit).
    - ``log_std``: SAC only: the initial bias of the layer giving log sigma of the pre-tanh
      Gaussian (its weights are zeroed too), None keeps SB3's random init. PPO sets its initial
      spread with ``policy.log_std_init``, TD3 with ``model.action_noise_std``.
    """

    zero_last_layer: bool = True
    log_std: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.zero_last_layer, bool):
            raise InputError(f"init.zero_last_layer must be true or false, got "
                             f"{self.zero_last_layer!r}")
        if self.log_std is not None:
            _check_float("init.log_std", self.log_std, -20.0, 2.0)


@dataclass(frozen=True)
class AgentConfig:
    """Everything a training run needs; :func:`load_config` builds it from TOML."""

    algo: str
    env: str
    env_kwargs: dict[str, Any] = field(default_factory=dict)
    train: TrainSettings = field(default_factory=TrainSettings)
    model: dict[str, Any] = field(default_factory=dict)
    policy: dict[str, Any] = field(default_factory=dict)
    init: InitSettings = field(default_factory=InitSettings)

    def __post_init__(self) -> None:
        if self.algo not in ALGOS:
            raise InputError(f"algo must be one of {list(ALGOS)}, got {self.algo!r}")
        if self.env not in ENV_IDS:
            raise InputError(f"env must be one of {list(ENV_IDS)}, got {self.env!r}")
        for name in ("env_kwargs", "model", "policy"):
            check_finite_tree(name, getattr(self, name))
        check_model_settings(self.algo, self.model, self.policy)

    @property
    def env_id(self) -> str:
        """The Gymnasium id of ``env``."""
        return ENV_IDS[self.env]

    def to_dict(self) -> dict[str, Any]:
        """Plain data (TOML/JSON-ready; None entries dropped, tuples as lists)."""
        def clean(d: dict[str, Any]) -> dict[str, Any]:
            return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()
                    if v is not None}
        return {
            "algo": self.algo, "env": self.env,
            "env_kwargs": copy.deepcopy(self.env_kwargs),
            "train": clean(dataclasses.asdict(self.train)),
            "model": copy.deepcopy(self.model), "policy": copy.deepcopy(self.policy),
            "init": clean(dataclasses.asdict(self.init)),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any], source: str = "config") -> AgentConfig:
        """Inverse of :meth:`to_dict`; unknown keys raise ``ValueError`` naming them."""
        unknown = set(data) - {"algo", "env", *_TABLES}
        if unknown:
            raise InputError(f"{source}: unknown key(s) {sorted(unknown)}; allowed: algo, env, "
                             f"{', '.join(_TABLES)}")
        for key in ("algo", "env"):
            if key not in data:
                raise InputError(f"{source}: missing key {key!r}")
        for t in _TABLES:
            if not isinstance(data.get(t, {}), dict):
                raise InputError(f"{source}: [{t}] must be a table")
        train = _dataclass_from("train", TrainSettings, data.get("train", {}), source)
        init = _dataclass_from("init", InitSettings, data.get("init", {}), source)
        return cls(algo=data["algo"], env=data["env"],
                   env_kwargs=dict(data.get("env_kwargs", {})), train=train,
                   model=dict(data.get("model", {})), policy=dict(data.get("policy", {})),
                   init=init)


def _dataclass_from(table: str, cls: type, values: dict[str, Any], source: str) -> Any:
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(values) - names
    if unknown:
        raise InputError(f"{source}: unknown {table} setting(s) {sorted(unknown)}; allowed: "
                         f"{sorted(names)}")
    return cls(**values)


def config_path(algo: str, env: str) -> Path:
    """The shipped config file of ``algo`` on ``env`` (``agents/configs/<algo>_<env>.toml``)."""
    if algo not in ALGOS:
        raise InputError(f"--algo must be one of {list(ALGOS)}, got {algo!r}")
    if env not in ENV_IDS:
        raise InputError(f"--env must be one of {list(ENV_IDS)}, got {env!r}")
    path = CONFIG_DIR / f"{algo}_{env}.toml"
    if not path.exists():
        have = sorted(p.stem for p in path.parent.glob("*.toml"))
        raise InputError(f"no config for --algo {algo} --env {env} ({path.name}); shipped: "
                         f"{have}; pass --config FILE")
    return path


def parse_override(text: str) -> tuple[str, str, Any]:
    """``"table.key=value"`` -> (table, key, value), the value read as TOML (a bare word that
    is not valid TOML is taken as a string)."""
    if "=" not in text or "." not in text.split("=", 1)[0]:
        raise InputError(f"--set must look like table.key=value (tables: {', '.join(_TABLES)}), "
                         f"got {text!r}")
    lhs, raw = text.split("=", 1)
    table, key = lhs.strip().split(".", 1)
    if table not in _TABLES:
        raise InputError(f"--set {text!r}: unknown table {table!r}; allowed: "
                         f"{', '.join(_TABLES)}")
    if not key:
        raise InputError(f"--set {text!r}: empty key")
    try:
        value = tomllib.loads(f"v = {raw.strip()}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw.strip()
    return table, key.strip(), value


def load_config(algo: str | None = None, env: str | None = None, path: str | Path | None = None,
                overrides: list[str] | tuple[str, ...] = ()) -> AgentConfig:
    """Read a config (``path``, or the shipped one of ``algo`` on ``env``) and apply
    ``--set`` overrides. ``algo``/``env`` given with ``path`` must agree with the file."""
    if path is None:
        if algo is None or env is None:
            raise InputError("load_config needs algo and env, or a config path")
        path = config_path(algo, env)
    path = Path(path)
    data = read_settings(path, "--config", formats=("toml",))
    for name, given in (("algo", algo), ("env", env)):
        if given is not None and data.get(name, given) != given:
            raise InputError(f"--{name} {given} disagrees with {path} ({name} = "
                             f"{data.get(name)!r})")
        if given is not None:
            data.setdefault(name, given)
    return _from_data(data, overrides, f"--config {path}")


def progress_overrides(progress: bool | None) -> list[str]:
    """The override of ``train.progress_bar`` that ``progress`` asks for (None: none, the
    config's own setting stays)."""
    if progress is not None and not isinstance(progress, bool):
        raise InputError(f"progress must be True, False or None, got {progress!r}")
    return [] if progress is None else [f"train.progress_bar={str(progress).lower()}"]


def resolve_config(config: AgentConfig | str | Path | None = None, *,
                   algo: str | None = None, env: str | None = None, steps: int | None = None,
                   seed: int | None = None, n_envs: int | None = None,
                   overrides: Sequence[str] = (), progress: bool | None = None
                   ) -> AgentConfig:
    """The settings of a training run from the arguments of :func:`agents.train` (``twolink
    train``), checked (``ValueError`` naming the argument).

    ``config`` is an :class:`AgentConfig`, a config TOML file, or None for the shipped
    ``agents/configs/<algo>_<env>.toml`` (SAC on residual by default); ``algo`` and ``env``
    given with a config must agree with it. Applied to it in turn: ``overrides``
    (``"table.key=value"``, ``--set``), then ``steps``, ``seed``, ``n_envs`` (``train.steps``,
    ``train.seed``, ``train.n_envs``; None: the config's) and ``progress``
    (``train.progress_bar``; None: the config's)."""
    if isinstance(overrides, str):
        raise InputError(f"overrides must be a sequence of 'table.key=value' strings, got "
                         f"the string {overrides!r}")
    extra = progress_overrides(progress)
    for name, value, low in (("steps", steps, 1), ("seed", seed, 0), ("n_envs", n_envs, 1)):
        if value is not None:
            check_int(name, value, low=low)
    flags = [f"train.{key}={value}" for key, value in (("steps", steps), ("seed", seed),
                                                       ("n_envs", n_envs))
             if value is not None]
    changes = [*overrides, *flags, *extra]
    if isinstance(config, AgentConfig):
        for key, want in (("algo", algo), ("env", env)):
            if want is not None and getattr(config, key) != want:
                raise InputError(f"{key} {want!r} disagrees with the config's "
                                 f"{getattr(config, key)!r}")
        return with_overrides(config, changes)
    if config is None:
        algo, env = algo or "sac", env or "residual"
    return load_config(algo, env, config, changes)


def with_overrides(cfg: AgentConfig, overrides: list[str] | tuple[str, ...] = ()
                   ) -> AgentConfig:
    """``cfg`` with ``--set`` overrides (``"table.key=value"``, the value read as TOML)
    applied, checked as a config file is."""
    if not overrides:
        return cfg
    return _from_data(cfg.to_dict(), overrides, "config")


def _from_data(data: dict[str, Any], overrides: list[str] | tuple[str, ...],
               source: str) -> AgentConfig:
    """The config of plain ``data`` with ``overrides`` applied (errors prefixed ``source``)."""
    for text in overrides:
        table, key, value = parse_override(text)
        entry = data.setdefault(table, {})
        if not isinstance(entry, dict):
            raise InputError(f"{source}: [{table}] must be a table")
        entry[key] = value
    try:
        for key, value in data.items():
            check_finite_tree(key, value)
    except ValueError as exc:
        raise InputError(f"{source}: {exc}") from None
    return AgentConfig.from_dict(data, source=source)
