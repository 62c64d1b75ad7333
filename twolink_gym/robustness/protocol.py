"""The robustness protocol: the worlds, the bounds and the criteria, read from a TOML file.

A protocol fixes everything a robustness score depends on except the policy::

    format = "twolink-robustness-protocol/1"
    name = "standard"
    version = 1                    # raised whenever a change can change a score
    base = "paper"                 # the nominal world: a built-in scenario or a .toml file
    trajectory = "sinusoid"        # the reference every policy tracks
    duration = 10.0                # s, each episode
    seeds = [0, 1, 2]              # the worlds: the base's draws and the effects' noise

    [bounds]                       # a level is passed when, on the worse joint of the mean
    rms_error = 0.1                # over the worlds, rms_error <= 0.1 rad
    tv_rate = 600.0                # and tv_rate <= 600 N m/s, with no world lost

    [[criteria]]                   # one score each: the fraction of its levels passed
    name = "coulomb"
    title = "Coulomb friction"
    [[criteria.sweeps]]            # one or more sweeps: a scenario field and its levels
    field = "actuator.coulomb"     # "section.field" of a scenario, or "payload"
    values = [0.0, 0.5, 2.0, 3.4]  # the field set to each value ...
    # scale = [0.5, 2.0]           # ... or the base's value multiplied by each factor
    # set = {"sensing.filter_velocity" = false}   # fields fixed for the whole sweep
    unit = "N m"

A **model-inaccuracy** criterion is a sweep of ``scale`` over an arm or actuator field: the
*plant's* value changes while every controller keeps its own model (the paper's nominal arm,
docs/design.md §3), so the controller meets an arm it does not know. A criterion whose
sweeps are several fields (``arm.m1``, ``arm.m2`` ...) varies each alone, all others nominal.

:func:`load_protocol` reads and checks a file (every level's scenario is built, so a bad field
or value is refused before any run, naming the criterion and the sweep); :func:`get_protocol`
takes a built-in name (:data:`PROTOCOL_NAMES`: ``standard``, ``quick``) or a path.
:attr:`RobustnessProtocol.sha256` is the hash of the parsed protocol (canonical JSON: comments
and layout do not change it), recorded with :attr:`~RobustnessProtocol.version` in every
result.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, cast

import tomllib

from ..errors import InputError
from ..files import check_finite_tree, read_settings
from ..scenarios import SCENARIO_NAMES, Scenario, get_scenario
from ..trajectories import TRAJECTORIES
from ..validation import check_int, check_real, check_seed

__all__ = ["FORMAT", "PROTOCOL_NAMES", "Bounds", "Criterion", "Point", "RobustnessProtocol",
           "Sweep", "field_value", "get_protocol", "load_protocol", "parse_protocol"]

FORMAT = "twolink-robustness-protocol/1"
"""The ``format`` entry of a protocol file."""

PROTOCOL_NAMES: tuple[str, ...] = ("standard", "quick")
"""The built-in protocols (``twolink_gym/robustness/protocols/<name>.toml``)."""

_TOP_KEYS = {"format", "name", "version", "summary", "base", "trajectory", "duration", "seeds",
             "bounds", "criteria"}
_CRITERION_KEYS = {"name", "title", "summary", "sweeps"}
_SWEEP_KEYS = {"field", "values", "scale", "set", "unit", "label"}
_NAME_CHARS = set("abcdefghijklmnopqrstuvwxyz0123456789_")


@dataclass(frozen=True)
class Bounds:
    """A level is passed when no world is lost and, on the worse joint of the mean over the
    worlds, ``rms_error`` [rad] and ``tv_rate`` [N m/s] (docs/design.md §5) are at most these."""

    rms_error: float
    tv_rate: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "rms_error", check_real("bounds.rms_error", self.rms_error,
                                                         low=0.0, low_open=True))
        object.__setattr__(self, "tv_rate", check_real("bounds.tv_rate", self.tv_rate,
                                                       low=0.0, low_open=True))


@dataclass(frozen=True)
class Point:
    """One level of one sweep: the scenario a policy is run on there.

    ``criterion`` and ``sweep`` (its index in the criterion) say where it comes from; ``field``
    the swept field; ``level`` the value set (``mode == "values"``) or the factor
    (``mode == "scale"``); ``value`` the field's value in ``scenario``."""

    criterion: str
    sweep: int
    field: str
    mode: str
    level: float
    value: Any
    scenario: Scenario


@dataclass(frozen=True)
class Sweep:
    """One scenario field over its levels (module docstring): ``mode`` is ``"values"`` (the
    field set to each level) or ``"scale"`` (the base's value times each level); ``fixed``
    the fields set for the whole sweep, before the level; ``unit`` and ``label`` for tables
    and figures."""

    field: str
    mode: str
    levels: tuple[float, ...]
    fixed: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    unit: str = ""
    label: str = ""

    @property
    def unit_scale(self) -> bool:
        """True for a scale of a unit value the sweep sets itself (``set`` gives the swept
        field, every number of it 1): the level is then the field's value, in ``unit``."""
        if self.mode != "scale" or self.field not in self.fixed:
            return False
        return all(v == 1 for v in _flat(self.fixed[self.field]))

    @property
    def axis(self) -> str:
        """The figure's axis label: the label or field, with the unit or "x nominal"."""
        text = self.label or self.field
        if self.mode == "scale" and not self.unit_scale:
            return f"{text} (x {'the set value' if self.field in self.fixed else 'nominal'})"
        return f"{text} [{self.unit}]" if self.unit else text

    def points(self, base: Scenario, criterion: str, index: int) -> tuple[Point, ...]:
        """The scenario of every level on ``base`` (``ValueError`` naming the field and the
        level for a value the scenario refuses)."""
        start = base
        if self.fixed:  # at once: a section's fields may only make sense together
            start = _with_fields(base, {k: _plain(v) for k, v in self.fixed.items()},
                                 f"set {sorted(self.fixed)}")
        out = []
        for level in self.levels:
            value = (_scaled(field_value(start, self.field), level, self.field)
                     if self.mode == "scale" else level)
            tag = f"{criterion}:{self.field}{'x' if self.mode == 'scale' else '='}{level:g}"
            scen = _with_field(start, self.field, value, f"{self.field} = {value!r}")
            out.append(Point(criterion=criterion, sweep=index, field=self.field,
                             mode=self.mode, level=level, value=field_value(scen, self.field),
                             scenario=scen.replace(name=f"{base.name}+{tag}")))
        return tuple(out)


@dataclass(frozen=True)
class Criterion:
    """A named criterion: its sweeps (each field varied alone) and their points."""

    name: str
    title: str
    summary: str
    sweeps: tuple[Sweep, ...]
    points: tuple[Point, ...] = ()


@dataclass(frozen=True)
class RobustnessProtocol:
    """A parsed and checked protocol (module docstring). ``data`` is the plain table it was
    read from; ``source`` the file (or ``builtin:NAME``)."""

    name: str
    version: int
    summary: str
    base: Scenario
    trajectory: str
    duration: float
    seeds: tuple[int, ...]
    bounds: Bounds
    criteria: tuple[Criterion, ...]
    data: Mapping[str, Any]
    source: str

    @property
    def sha256(self) -> str:
        """The hash of the parsed protocol: sha256 of its canonical JSON (sorted keys)."""
        text = json.dumps(self.data, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()

    @property
    def n_points(self) -> int:
        """Levels over all criteria (the nominal world not counted)."""
        return sum(len(c.points) for c in self.criteria)

    def criterion(self, name: str) -> Criterion:
        """The criterion called ``name``."""
        for c in self.criteria:
            if c.name == name:
                return c
        raise InputError(f"criterion must be one of {[c.name for c in self.criteria]}, got "
                         f"{name!r}")


# --- fields of a scenario ---------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """TOML lists as tuples (what the scenario's dataclasses hold), recursively."""
    if isinstance(value, list):
        return tuple(_plain(v) for v in value)
    return value


def _flat(value: Any) -> list[Any]:
    """The numbers of a number or a (nested) list or tuple of them."""
    if isinstance(value, (list, tuple)):
        return [x for v in value for x in _flat(v)]
    return [value]


def _split(path: str) -> tuple[str, ...]:
    parts = tuple(path.split("."))
    if not 1 <= len(parts) <= 2 or not all(parts):
        raise InputError(f"field must be 'section.field' (e.g. 'actuator.coulomb') or a "
                         f"top-level field ('payload'), got {path!r}")
    return parts


def field_value(scen: Scenario, path: str) -> Any:
    """The value of field ``path`` (``"section.field"`` or ``"payload"``) of ``scen``."""
    parts = _split(path)
    obj: Any = scen
    for p in parts:
        if not hasattr(obj, p) or p.startswith("_"):
            raise InputError(f"field {path!r}: the scenario has no {p!r}")
        obj = getattr(obj, p)
    return obj


def _with_fields(scen: Scenario, values: Mapping[str, Any], what: str) -> Scenario:
    """``scen`` with every ``path: value`` of ``values`` set in one ``replace``."""
    changes: dict[str, Any] = {}
    for path, value in values.items():
        parts = _split(path)
        if len(parts) == 1:
            changes[parts[0]] = value
        else:
            changes.setdefault(parts[0], {})[parts[1]] = value
    try:
        return scen.replace(**changes)
    except (ValueError, TypeError) as exc:
        raise InputError(f"{what}: {exc}") from None


def _with_field(scen: Scenario, path: str, value: Any, what: str) -> Scenario:
    return _with_fields(scen, {path: value}, what)


def _scaled(value: Any, factor: float, path: str) -> Any:
    """``value`` (a number or a per-joint pair, nested) times ``factor``."""
    if isinstance(value, bool) or value is None:
        raise InputError(f"field {path!r} holds {value!r}: only numbers can be scaled; give "
                         "values instead of scale")
    if isinstance(value, (int, float)):
        return float(value) * factor
    if isinstance(value, tuple):
        return tuple(_scaled(v, factor, path) for v in value)
    raise InputError(f"field {path!r} holds {value!r}: only numbers can be scaled")


# --- parsing ----------------------------------------------------------------------------------


def _name(where: str, value: Any) -> str:
    if not (isinstance(value, str) and value and set(value) <= _NAME_CHARS):
        raise InputError(f"{where} must be a name of lower-case letters, digits and _, got "
                         f"{value!r}")
    return value


def _text(where: str, value: Any, default: str = "") -> str:
    if value is None:
        return default
    if not isinstance(value, str):
        raise InputError(f"{where} must be a string, got {value!r}")
    return value


def _unknown(where: str, table: Mapping[str, Any], allowed: set[str]) -> None:
    bad = sorted(set(table) - allowed)
    if bad:
        raise InputError(f"{where}: unknown key(s) {bad}; allowed: {sorted(allowed)}")


def _levels(where: str, value: Any) -> tuple[float, ...]:
    if not isinstance(value, list) or not value:
        raise InputError(f"{where} must be a non-empty list of numbers, got {value!r}")
    # an integer stays one (an integer field such as sensing.period_us refuses 500.0)
    out = tuple(v if isinstance(v, int) and not isinstance(v, bool)
                else check_real(f"{where}[{i}]", v) for i, v in enumerate(value))
    if len(set(out)) != len(out):
        raise InputError(f"{where} must not repeat a level, got {list(out)}")
    return out


def _sweep(where: str, table: Any) -> Sweep:
    if not isinstance(table, dict):
        raise InputError(f"{where} must be a table, got {table!r}")
    _unknown(where, table, _SWEEP_KEYS)
    path = table.get("field")
    if not isinstance(path, str):
        raise InputError(f"{where}.field must be a scenario field such as 'actuator.coulomb', "
                         f"got {path!r}")
    _split(path)
    modes = [m for m in ("values", "scale") if m in table]
    if len(modes) != 1:
        raise InputError(f"{where} must give exactly one of values (the field's levels) and "
                         f"scale (factors of its nominal value), got {modes or 'neither'}")
    mode = modes[0]
    levels = _levels(f"{where}.{mode}", table[mode])
    if mode == "scale" and min(levels) < 0:
        raise InputError(f"{where}.scale must hold factors >= 0, got {list(levels)}")
    fixed = table.get("set", {})
    if not isinstance(fixed, dict):
        raise InputError(f"{where}.set must be a table of field = value, got {fixed!r}")
    for key in fixed:
        _split(key)
        if key == path and mode == "values":
            raise InputError(f"{where}.set must not set the swept field {path!r} (its values "
                             "are the levels; with scale, set gives the value scaled)")
    return Sweep(field=path, mode=mode, levels=levels, fixed=dict(fixed),
                 unit=_text(f"{where}.unit", table.get("unit")),
                 label=_text(f"{where}.label", table.get("label")))


def _base(where: str, spec: Any, folder: Path | None) -> Scenario:
    if not isinstance(spec, str):
        raise InputError(f"{where} must be one of {list(SCENARIO_NAMES)} or a .toml file, got "
                         f"{spec!r}")
    if spec in SCENARIO_NAMES:
        return get_scenario(spec)
    if not spec.endswith(".toml"):
        raise InputError(f"{where} must be one of {list(SCENARIO_NAMES)} or a .toml file, got "
                         f"{spec!r}")
    path = Path(spec)
    if not path.is_absolute() and folder is not None:
        path = folder / path
    return Scenario.load(path, name=where)


def parse_protocol(data: Mapping[str, Any], source: str = "protocol",
                   folder: str | os.PathLike[str] | None = None) -> RobustnessProtocol:
    """A protocol from its parsed table (module docstring), checked: unknown keys, a missing
    or bad entry and a level the scenario refuses raise :class:`InputError` starting with
    ``source``. ``folder``: where a relative ``base`` file is looked up (the protocol's)."""
    try:
        return _parse(dict(data), source, None if folder is None else Path(folder))
    except InputError as exc:
        msg = str(exc)
        raise InputError(msg if msg.startswith(source) else f"{source}: {msg}") from None


def _parse(data: dict[str, Any], source: str, folder: Path | None) -> RobustnessProtocol:
    check_finite_tree("protocol", data)
    _unknown("protocol", data, _TOP_KEYS)
    if data.get("format") != FORMAT:
        raise InputError(f"format must be {FORMAT!r}, got {data.get('format')!r}")
    name = _name("name", data.get("name"))
    version = check_int("version", data.get("version"), low=1)
    base = _base("base", data.get("base", "paper"), folder)
    traj = data.get("trajectory", "sinusoid")
    if traj not in TRAJECTORIES:
        raise InputError(f"trajectory must be one of {sorted(TRAJECTORIES)}, got {traj!r}")
    duration = check_real("duration", data.get("duration"), low=0.0, low_open=True)
    n = int(round(duration / base.control_period))
    if not math.isclose(n * base.control_period, duration, rel_tol=0, abs_tol=1e-9) or n < 16:
        raise InputError(f"duration must be a whole number (>= 16) of the base's control "
                         f"periods ({base.control_period:g} s), got {duration!r}")
    seeds = data.get("seeds")
    if not isinstance(seeds, list) or not seeds:
        raise InputError(f"seeds must be a non-empty list of integers in [0, 2**63), got "
                         f"{seeds!r}")
    seeds_t = tuple(int(check_seed(f"seeds[{i}]", s, allow_none=False) or 0)
                    for i, s in enumerate(seeds))
    if len(set(seeds_t)) != len(seeds_t):
        raise InputError(f"seeds must not repeat a seed, got {list(seeds_t)}")
    bt = data.get("bounds")
    if not isinstance(bt, dict):
        raise InputError("bounds must be a table with rms_error [rad] and tv_rate [N m/s]")
    _unknown("bounds", bt, {"rms_error", "tv_rate"})
    bounds = Bounds(rms_error=cast(float, bt.get("rms_error")),
                    tv_rate=cast(float, bt.get("tv_rate")))
    crit = data.get("criteria")
    if not isinstance(crit, list) or not crit:
        raise InputError("criteria must be a non-empty array of tables ([[criteria]])")
    criteria: list[Criterion] = []
    for i, table in enumerate(crit):
        where = f"criteria[{i}]"
        if not isinstance(table, dict):
            raise InputError(f"{where} must be a table")
        _unknown(where, table, _CRITERION_KEYS)
        cname = _name(f"{where}.name", table.get("name"))
        where = f"criterion {cname!r}"
        if cname in {c.name for c in criteria}:
            raise InputError(f"{where} is given twice")
        sweeps_t = table.get("sweeps")
        if not isinstance(sweeps_t, list) or not sweeps_t:
            raise InputError(f"{where} must have a non-empty array of sweeps "
                             "([[criteria.sweeps]])")
        sweeps = tuple(_sweep(f"{where} sweep {k}", s) for k, s in enumerate(sweeps_t))
        keys = [(s.field, json.dumps(s.fixed, sort_keys=True)) for s in sweeps]
        if len(set(keys)) != len(keys):  # a field twice is fine with other fixed fields
            raise InputError(f"{where} sweeps a field twice with the same set: "
                             f"{[k[0] for k in keys]}")
        points: list[Point] = []
        for k, sw in enumerate(sweeps):
            try:
                points.extend(sw.points(base, cname, k))
            except InputError as exc:
                raise InputError(f"{where} sweep {k}: {exc}") from None
        criteria.append(Criterion(name=cname, title=_text(f"{where}.title", table.get("title"),
                                                          cname),
                                  summary=_text(f"{where}.summary", table.get("summary")),
                                  sweeps=sweeps, points=tuple(points)))
    return RobustnessProtocol(name=name, version=version,
                              summary=_text("summary", data.get("summary")), base=base,
                              trajectory=traj, duration=duration, seeds=seeds_t, bounds=bounds,
                              criteria=tuple(criteria), data=data, source=source)


def load_protocol(path: str | os.PathLike[str], name: str = "--protocol") -> RobustnessProtocol:
    """Read and check the protocol file ``path`` (TOML); messages start with ``name`` and the
    path."""
    p = Path(path)
    data = read_settings(p, name, formats=("toml",))
    return parse_protocol(data, f"{name} {str(p)!r}", folder=p.parent)


def _builtin_text(name: str) -> str:
    return (resources.files("twolink_gym.robustness") / "protocols" / f"{name}.toml").read_text()


def get_protocol(spec: str | os.PathLike[str] | RobustnessProtocol = "standard",
                 name: str = "--protocol") -> RobustnessProtocol:
    """A built-in protocol by name (:data:`PROTOCOL_NAMES`), a protocol file, or an instance."""
    if isinstance(spec, RobustnessProtocol):
        return spec
    if isinstance(spec, str) and spec in PROTOCOL_NAMES:
        return parse_protocol(tomllib.loads(_builtin_text(spec)), f"builtin:{spec}")
    if isinstance(spec, (str, os.PathLike)) and str(spec).endswith(".toml"):
        return load_protocol(spec, name)
    raise InputError(f"{name} must be one of {list(PROTOCOL_NAMES)} or a .toml file, got "
                     f"{spec!r}")


def seeds_text(seeds: Sequence[int]) -> str:
    """``[0, 1, 2]`` as ``0, 1, 2`` (for reports)."""
    return ", ".join(str(s) for s in seeds)
