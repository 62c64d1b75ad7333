"""Worlds outside the training distribution: the built-in shift family of a scenario.

The agents and the tuned gains are trained and tuned on ``uncertain``'s worlds. A user who takes
them to a rig needs to know how they degrade on an arm outside that distribution. Each
:class:`Shift` changes one thing of a base scenario (by default ``uncertain``, whose other
uncertainty still applies, so a shift's world ``k`` differs from the base's world ``k`` only in
that thing):

======================  ==========================================================================
name                    change (``uncertain``: Coulomb 1 N m ± 30 %, payload 0-0.3 kg, ...)
======================  ==========================================================================
``coulomb_0.2``         Coulomb friction 0.2 N m per joint (± 30 %): a well-lubricated joint
``coulomb_3``           Coulomb friction 3 N m per joint (± 30 %): a stiff, worn or cold joint
``payload_0.5``         a 0.5 kg payload at the tip (uncertain: up to 0.3 kg)
``disturbance_x2``      external torque twice as strong: constant up to ±2 N m, sinusoid to 4 N m
``sensor_2.5ms``        the Hall sensors sampled every 2.5 ms instead of 1 ms
``tustin``              the velocity filter discretised with Tustin's method instead of ZOH
======================  ==========================================================================

:func:`shifted` applies one; :data:`SHIFTS` holds them all, in this order. A shift is data (the
fields it sets, per scenario section, as in a scenario TOML), so a shifted scenario is an
ordinary :class:`~twolink_gym.scenarios.Scenario` named ``<base>+<shift>``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from .errors import InputError
from .scenarios import Scenario, get_scenario

__all__ = ["SHIFTS", "SHIFT_NAMES", "Shift", "shifted"]


@dataclass(frozen=True)
class Shift:
    """One change to a base scenario: ``changes`` maps a section (``actuator``, ``sensing``,
    ``uncertainty`` ...; ``payload`` for the top-level field) to the fields it sets."""

    name: str
    summary: str
    changes: Mapping[str, Any]

    def apply(self, base: str | Scenario = "uncertain") -> Scenario:
        """``base`` with this shift's changes, named ``<base>+<shift>``."""
        scen = get_scenario(base)
        changes = {k: dict(v) if isinstance(v, Mapping) else v for k, v in self.changes.items()}
        return scen.replace(name=f"{scen.name}+{self.name}", **changes)


SHIFTS: dict[str, Shift] = {s.name: s for s in (
    Shift("coulomb_0.2", "Coulomb friction 0.2 N m per joint (uncertain: 1 N m)",
          {"actuator": {"coulomb": 0.2}}),
    Shift("coulomb_3", "Coulomb friction 3 N m per joint (uncertain: 1 N m)",
          {"actuator": {"coulomb": 3.0}}),
    Shift("payload_0.5", "a 0.5 kg payload at the tip (uncertain: 0-0.3 kg)",
          {"payload": 0.5, "uncertainty": {"payload_max": 0.0}}),
    Shift("disturbance_x2", "external torque twice as strong (constant to 2 N m, sinusoid to "
          "4 N m)", {"uncertainty": {"disturbance_constant": 2.0,
                                     "disturbance_amplitude": 4.0}}),
    Shift("sensor_2.5ms", "Hall sensors sampled every 2.5 ms (uncertain: 1 ms)",
          {"sensing": {"period_us": 2500}}),
    Shift("tustin", "the velocity filter discretised by Tustin's method (uncertain: ZOH)",
          {"sensing": {"discretization": "tustin"}}),
)}
"""The built-in shifts, by name (module docstring)."""

SHIFT_NAMES: tuple[str, ...] = tuple(SHIFTS)


def shifted(name: str, base: str | Scenario = "uncertain") -> Scenario:
    """The scenario ``base`` under the shift ``name`` (one of :data:`SHIFT_NAMES`)."""
    if name not in SHIFTS:
        raise InputError(f"shift must be one of {list(SHIFT_NAMES)}, got {name!r}")
    return SHIFTS[name].apply(base)
