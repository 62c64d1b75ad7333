"""What ``twolink identify`` writes that every model shares: the fitted scenario's file and the
verdict's lines."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from ..files import atomic_write_text
from ..scenarios import SCENARIO_NAMES, Scenario, get_scenario
from ..verdict import Verdict
from .report import Z95

__all__ = ["FITTED_NAME", "write_scenario", "verdict_lines", "estimate", "mrad"]

FITTED_NAME = "fitted"
"""The ``name`` of the fitted scenario in ``scenario.toml``."""

_ACTUATOR_FIELDS = ("rotor_inertia", "viscous", "coulomb")


def _pair(v: Any) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(v, dtype=float), (2,))]


def write_scenario(path: Path, fitted: Scenario, base: Scenario) -> Scenario:
    """Write ``fitted`` as TOML and return it as ``Scenario.load`` reads it back (equal to
    ``fitted``, exactly).

    When ``fitted`` is a built-in scenario (the base's name, else any) with only ``payload``,
    the actuator's ``rotor_inertia``, ``viscous``, ``coulomb`` and the timing changed, the file
    says ``extends = "<built-in>"`` and those fields; otherwise (e.g. a rigid fit's links) it
    holds the whole scenario.
    """
    header = ("# The rig fitted by twolink identify (report.md beside this file). Load it\n"
              "# with --scenario / --scenarios, or twolink_gym.Scenario.load.\n")
    candidates = [base.name] if base.name in SCENARIO_NAMES else []
    candidates += [n for n in SCENARIO_NAMES if n not in candidates]
    for builtin in candidates:
        data: dict[str, Any] = {
            "extends": builtin, "name": fitted.name, "payload": float(fitted.payload),
            "actuator": {f: _pair(getattr(fitted.actuator, f)) for f in _ACTUATOR_FIELDS}}
        if fitted.timing != get_scenario(builtin).timing:  # the log's control period
            data["timing"] = {k: v for k, v in vars(fitted.timing).items() if v is not None}
        text = header + tomli_w.dumps(data)
        try:
            if Scenario.loads(text) == fitted:
                break
        except ValueError:  # the fitted values do not fit this built-in: try the next
            pass
    else:
        text = header + "# (the whole scenario: it is no built-in one with a few changes)\n" + \
            tomli_w.dumps(fitted.to_dict())
    atomic_write_text(path, text, name="--out")
    loaded = Scenario.load(path, name="scenario.toml")
    if loaded != fitted:  # to_dict/from_dict round-trip every field; this would be a bug
        raise RuntimeError(f"{path} does not read back as the fitted scenario")
    return loaded


def estimate(value: float, stderr: float) -> dict[str, Any]:
    """``{"value", "stderr", "ci95"}`` of an estimate: the 95 % interval value +- Z95 stderr
    (infinite without a finite standard error)."""
    se = float(stderr)
    half = Z95 * se if math.isfinite(se) else math.inf
    return {"value": float(value), "stderr": se, "ci95": [value - half, value + half]}


def mrad(v: Any) -> str:
    """Angles [rad] per joint as ``"a / b"`` in mrad, three significant digits."""
    return " / ".join(f"{x * 1e3:.3g}" for x in np.asarray(v, dtype=float).reshape(-1))


def verdict_lines(v: Verdict) -> list[str]:
    """The three parts of the paper's verdict on a scenario, one plain line each."""
    def pair(x: Any, spec: str) -> str:
        return " / ".join(format(float(a), spec) if math.isfinite(a) else "lost"
                          for a in np.asarray(x, float))

    def word(ok: bool) -> str:
        return "holds" if ok else "does not hold"

    return [f"NSMC saturates: {word(v.nsmc_saturates)} (NSMC on the torque limit "
            f"{pair(v.nsmc.saturation, '.0%')} of the time, joint 1 / 2)",
            f"NCSMC cuts tv_rate: {word(v.ncsmc_cuts_tv)} (NCSMC / NSMC tv_rate "
            f"{pair(v.tv_ratio, '.2f')})",
            f"NCSMC tracks better: {word(v.ncsmc_tracks_better)} (NCSMC / NSMC rms_error "
            f"{pair(v.rms_ratio, '.2f')})"]
