"""What ``twolink identify`` writes that every model shares: the fitted scenario's file and the
verdict's lines."""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_write_text
from ..scenarios import SCENARIO_NAMES, Scenario
from ..verdict import Verdict

__all__ = ["FITTED_NAME", "write_scenario", "verdict_lines"]

FITTED_NAME = "fitted"
"""The ``name`` of the fitted scenario in ``scenario.toml``."""

_ACTUATOR_FIELDS = ("rotor_inertia", "viscous", "coulomb")



def _pair(v: Any) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(v, dtype=float), (2,))]


def write_scenario(path: Path, fitted: Scenario, base: Scenario) -> Scenario:
    """Write ``fitted`` as TOML and return it as ``Scenario.load`` reads it back (equal to
    ``fitted``, exactly).

    When ``fitted`` is a built-in scenario (the base's name, else any) with only ``payload``
    and the actuator's ``rotor_inertia``, ``viscous``, ``coulomb`` changed, the file says
    ``extends = "<built-in>"`` and those fields; otherwise it holds the whole scenario.
    """
    import tomli_w

    header = ("# The rig fitted by twolink identify (report.md beside this file). Load it\n"
              "# with --scenario / --scenarios, or twolink_gym.Scenario.load.\n")
    candidates = [base.name] if base.name in SCENARIO_NAMES else []
    candidates += [n for n in SCENARIO_NAMES if n not in candidates]
    for builtin in candidates:
        data: dict[str, Any] = {
            "extends": builtin, "name": fitted.name, "payload": float(fitted.payload),
            "actuator": {f: _pair(getattr(fitted.actuator, f)) for f in _ACTUATOR_FIELDS}}
        text = header + tomli_w.dumps(data)
        if _loads(text, path) == fitted:
            break
    else:
        text = header + "# (the whole scenario: it is no built-in one with a few changes)\n" + \
            tomli_w.dumps(fitted.to_dict())
    atomic_write_text(path, text, name="--out")
    loaded = Scenario.load(path, name="scenario.toml")
    if loaded != fitted:  # to_dict/from_dict round-trip every field; this would be a bug
        raise RuntimeError(f"{path} does not read back as the fitted scenario")
    return loaded


def _loads(text: str, near: Path) -> Scenario | None:
    """The scenario a TOML text loads as (None if it does not load), through a scratch file."""
    scratch = near.with_name(f".{near.stem}.check-{os.getpid()}.toml")
    try:
        scratch.write_text(text, encoding="utf-8")
        return Scenario.load(scratch)
    except ValueError:
        return None
    finally:
        scratch.unlink(missing_ok=True)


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
