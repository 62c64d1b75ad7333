"""Search spaces as data: which gains of a controller are tuned, over which ranges.

A space is a TOML file (the built-ins are ``tuning/spaces/<controller>.toml``)::

    controller = "ncsmc"        # a compiled controller of twolink_gym with gains
    per_joint = false           # default of every entry: one value shared by both joints
                                # (the default; true: one value per joint)

    [gains]
    k1 = { low = 20.0, high = 5000.0 }              # log-uniform by default
    Kr = { low = 0.1, high = 300.0, per_joint = true }
    mu2 = { low = 0.0, high = 100.0, log = false }  # uniform
    mu1 = { value = 40.0 }                          # fixed, not searched

Gains the file does not list keep the controller's defaults (the paper's for NSMC / NCSMC).
A shared gain ``k1`` is the Optuna parameter ``k1``; a per-joint one becomes the parameters
``k1_1`` (joint 1) and ``k1_2`` (joint 2). Shared is the default, as the paper's gains are
(diag{580, 580}, ...); it halves the dimension of the search (5 parameters for NCSMC, not
10). Every problem -- an unknown key or gain name, ``low >= high``, a non-positive bound on a
log scale, a bound outside the gain's own domain -- is a :class:`ValueError` naming the file
and the entry.
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from twolink_gym import CONTROLLERS, GainSet
from twolink_gym.errors import InputError
from twolink_gym.files import read_settings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["GainSpec", "SearchSpace", "load_space", "builtin_space", "BUILTIN_SPACES"]

_TOP_KEYS = {"controller", "per_joint", "gains", "description"}
_ENTRY_KEYS = {"low", "high", "log", "per_joint", "value"}
BUILTIN_SPACES: tuple[str, ...] = ("ncsmc", "nsmc", "smc", "blsmc", "sta", "pd")
"""Controllers with a built-in search space in ``tuning/spaces/``."""


def _number(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise InputError(f"{where} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{where} must be finite, got {x!r}")
    return x


def _bool(where: str, value: Any) -> bool:
    if not isinstance(value, bool):
        raise InputError(f"{where} must be true or false, got {value!r}")
    return value


@dataclass(frozen=True)
class GainSpec:
    """One gain of the space: searched over [low, high] (log-uniform when ``log``), or fixed.

    (Not :class:`twolink_gym.envs.GainRange`, the range of a gain an RL action moves in.)

    ``per_joint``: one parameter per joint (``<name>_1``, ``<name>_2``) or one shared by both
    (``<name>``).
    A fixed gain (``value`` set) is not searched; ``low``/``high`` are then ``value``.
    """

    name: str
    low: float
    high: float
    log: bool = True
    per_joint: bool = True
    value: float | None = None

    @property
    def fixed(self) -> bool:
        """Whether the gain is held at ``value`` rather than searched."""
        return self.value is not None

    def param_names(self) -> tuple[str, ...]:
        """The Optuna parameter names of this gain (none when it is fixed)."""
        if self.fixed:
            return ()
        return (f"{self.name}_1", f"{self.name}_2") if self.per_joint else (self.name,)


@dataclass(frozen=True)
class SearchSpace:
    """The tuned gains of one controller; built by :func:`load_space`, immutable."""

    controller: str
    ranges: tuple[GainSpec, ...]
    source: str = "<dict>"

    @property
    def gains_type(self) -> type[GainSet]:
        """The controller's gain data class (``Gains`` for NCSMC, ``PDGains`` for PD ...)."""
        return CONTROLLERS[self.controller].gains_type  # type: ignore[return-value]  # a space is only made for a controller with gains

    def distributions(self) -> dict[str, Any]:
        """The Optuna distributions, by parameter name (in a fixed order)."""
        # optional: the tuning extra; tuning.cli loads this module (twolink --help)
        from optuna.distributions import FloatDistribution  # noqa: PLC0415  optional: tuning

        out: dict[str, Any] = {}
        for r in self.ranges:
            for p in r.param_names():
                out[p] = FloatDistribution(r.low, r.high, log=r.log)
        return out

    def gains(self, params: dict[str, float]) -> GainSet:
        """The gain set of a trial's parameters (gains not in the space: the defaults)."""
        values: dict[str, Any] = {}
        for r in self.ranges:
            if r.fixed:
                values[r.name] = r.value
            elif r.per_joint:
                values[r.name] = (float(params[f"{r.name}_1"]), float(params[f"{r.name}_2"]))
            else:
                values[r.name] = float(params[r.name])
        return self.gains_type(**values)

    def params(self, gains: GainSet) -> dict[str, float] | None:
        """The parameters that give ``gains``, or None if they lie outside the space."""
        out: dict[str, float] = {}
        for r in self.ranges:
            pj = gains.per_joint(r.name)
            if r.fixed:
                if not all(v == r.value for v in pj):
                    return None
                continue
            if not r.per_joint and pj[0] != pj[1]:
                return None
            vals = pj if r.per_joint else pj[:1]
            for p, v in zip(r.param_names(), vals, strict=True):
                if not r.low <= float(v) <= r.high:
                    return None
                out[p] = float(v)
        return out

    def to_dict(self) -> dict[str, Any]:
        """Plain data (what the study records, and what :func:`load_space` reads back)."""
        gains: dict[str, Any] = {}
        for r in self.ranges:
            if r.fixed:
                gains[r.name] = {"value": r.value}
            else:
                gains[r.name] = {"low": r.low, "high": r.high, "log": r.log,
                                 "per_joint": r.per_joint}
        return {"controller": self.controller, "gains": gains}

    def describe(self) -> str:
        """One line per gain, for logs and reports."""
        lines = []
        for r in self.ranges:
            if r.fixed:
                lines.append(f"{r.name} = {r.value:g} (fixed)")
            else:
                scale = "log" if r.log else "linear"
                where = "per joint" if r.per_joint else "shared"
                lines.append(f"{r.name} in [{r.low:g}, {r.high:g}] ({scale}, {where})")
        return "; ".join(lines)


def _parse(data: Any, source: str, controller: str | None) -> SearchSpace:
    if not isinstance(data, dict):
        raise InputError(f"{source}: a search space must be a table, got {type(data).__name__}")
    unknown = set(data) - _TOP_KEYS
    if unknown:
        raise InputError(f"{source}: unknown key(s) {sorted(unknown)}; allowed: "
                         f"{sorted(_TOP_KEYS)}")
    name = data.get("controller", controller)
    if name is None:
        raise InputError(f"{source}: 'controller' is missing (one of {list(BUILTIN_SPACES)})")
    if "description" in data and not isinstance(data["description"], str):
        raise InputError(f"{source}: description must be a string, got "
                         f"{data['description']!r}")
    if not isinstance(name, str) or name not in CONTROLLERS or \
            CONTROLLERS[name].gains_type is None:
        tunable = sorted(n for n, c in CONTROLLERS.items() if c.gains_type is not None)
        raise InputError(f"{source}: controller must be one of {tunable} (a controller with "
                         f"gains), got {name!r}")
    if controller is not None and name != controller:
        raise InputError(f"{source}: the space is for controller {name!r}, but the study tunes "
                         f"{controller!r}")
    gtype = CONTROLLERS[name].gains_type
    assert gtype is not None
    default_pj = _bool(f"{source}: per_joint", data.get("per_joint", False))
    gains = data.get("gains")
    if not isinstance(gains, dict) or not gains:
        raise InputError(f"{source}: [gains] must be a non-empty table of gain ranges, one of "
                         f"{list(gtype.names())}")
    ranges = []
    for gname, entry in gains.items():
        where = f"{source}: gains.{gname}"
        if gname not in gtype.names():
            raise InputError(f"{where}: unknown gain name {gname!r} for controller {name!r}; "
                             f"allowed: {list(gtype.names())}")
        if not isinstance(entry, dict):
            raise InputError(f"{where} must be a table such as {{ low = 1.0, high = 100.0 }}, "
                             f"got {entry!r}")
        bad = set(entry) - _ENTRY_KEYS
        if bad:
            raise InputError(f"{where}: unknown key(s) {sorted(bad)}; allowed: "
                             f"{sorted(_ENTRY_KEYS)}")
        if "value" in entry:
            if set(entry) - {"value"}:
                raise InputError(f"{where}: a fixed gain takes 'value' alone, got "
                                 f"{sorted(entry)}")
            v = _number(f"{where}.value", entry["value"])
            _check_domain(gtype, gname, v, f"{where}.value")
            ranges.append(GainSpec(gname, v, v, log=False, per_joint=False, value=v))
            continue
        for key in ("low", "high"):
            if key not in entry:
                raise InputError(f"{where}: '{key}' is missing (or give 'value' to fix the gain)")
        low = _number(f"{where}.low", entry["low"])
        high = _number(f"{where}.high", entry["high"])
        log = _bool(f"{where}.log", entry.get("log", True))
        pj = _bool(f"{where}.per_joint", entry.get("per_joint", default_pj))
        if not low < high:
            raise InputError(f"{where}: low ({low:g}) must be < high ({high:g})")
        if log and low <= 0.0:
            raise InputError(f"{where}: a log-uniform range needs low > 0, got low = {low:g} "
                             "(set log = false for a uniform range)")
        _check_domain(gtype, gname, low, f"{where}.low")
        _check_domain(gtype, gname, high, f"{where}.high")
        ranges.append(GainSpec(gname, low, high, log=log, per_joint=pj))
    return SearchSpace(controller=name, ranges=tuple(ranges), source=source)


def _check_domain(gtype: type[GainSet], name: str, value: float, where: str) -> None:
    """The bound must be a valid value of the gain itself (e.g. k1 > 0, mu1 >= 0)."""
    try:
        gtype(**{name: value})
    except ValueError as exc:
        raise InputError(f"{where} = {value:g} is outside the gain's domain: {exc}") from None


def load_space(spec: str | Path | dict, controller: str | None = None) -> SearchSpace:
    """A search space from a TOML file, a dict, or the name of a built-in (``BUILTIN_SPACES``).

    ``controller``, when given, must match the space's ``controller`` (and is used when the
    space does not name one).
    """
    if isinstance(spec, dict):
        return _parse(spec, "<dict>", controller)
    if isinstance(spec, str) and spec in BUILTIN_SPACES:
        return builtin_space(spec) if controller in (None, spec) else _parse(
            {"controller": spec}, f"built-in space {spec!r}", controller)
    if not isinstance(spec, (str, Path)):
        raise InputError(f"space must be a TOML file, a dict or one of {list(BUILTIN_SPACES)}, "
                         f"got {type(spec).__name__}")
    path = Path(spec)
    if not path.exists() and path.suffix.lower() != ".toml":
        raise InputError(f"space must be a TOML file or one of {list(BUILTIN_SPACES)}, got "
                         f"{str(spec)!r} (no such file)")
    data = read_settings(path, "space", formats=("toml",))  # ValueError naming the file
    return _parse(data, str(path), controller)


def builtin_space(controller: str) -> SearchSpace:
    """The built-in search space of ``controller`` (``tuning/spaces/<controller>.toml``)."""
    if controller not in BUILTIN_SPACES:
        raise InputError(f"controller must be one of {list(BUILTIN_SPACES)} for a built-in "
                         f"search space, got {controller!r}")
    text = (resources.files("tuning") / "spaces" / f"{controller}.toml").read_text()
    return _parse(tomllib.loads(text), f"tuning/spaces/{controller}.toml", controller)
