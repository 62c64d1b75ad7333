"""Scenarios: everything about the simulated world except the controller and the trajectory.

A :class:`Scenario` is plain data -- the true arm, the actuators, the sensing chain, the timing,
the external disturbance, the uncertainty to draw from, and the limits beyond which a run has
lost the arm -- loadable from TOML. The built-in
ones live as TOML files in ``twolink_gym/scenario_files/`` (see :func:`get_scenario`):

- ``"ideal"``: the Appendix A arm alone (no actuator inertia, friction, torque limit or current
  loop), the exact state fed to the controller at 800 Hz;
- ``"paper"``: the paper's rig as modelled in docs/design.md §2 (reflected rotor inertia,
  friction, torque limit, Hall quantisation at 1 kHz, backward-difference velocity through the
  zeta = 0.9, omega0 = 30 rad/s filter, control at 800 Hz);
- ``"uncertain"``: ``"paper"`` plus mass/length mismatch, a payload and an external torque
  d(t), drawn from a seed by :meth:`Scenario.realize`.

An optional ``[model]`` section (:attr:`Scenario.model`, with the fields of ``[arm]``) is the
arm the controllers' model-based terms assume; without it they assume the paper's nominal arm
(:attr:`Scenario.controller_model`), whatever the true ``[arm]``.

Actuator defaults come from public datasheets; ``docs/hardware.md`` gives each source. Where
the paper is silent the choice is stated on the field.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w
import tomllib

from . import layout as L
from .errors import InputError
from .files import atomic_write_text, check_finite_tree, read_settings
from .params import ArmParams, PerJoint
from .sensing import biquad_steady_state, design_lowpass, hall_resolution
from .validation import (
    check_choice,
    check_fields,
    check_int,
    check_per_joint,
    check_real,
    check_seed,
)

__all__ = [
    "ActuatorParams",
    "SensingParams",
    "Timing",
    "Disturbance",
    "Uncertainty",
    "Limits",
    "Perturbation",
    "Scenario",
    "get_scenario",
    "SCENARIO_NAMES",
]


def _pj(obj: Any, names: tuple[str, ...], low: float = 0.0, low_open: bool = False,
        high: float = math.inf) -> None:
    for n in names:
        pair = check_per_joint(n, getattr(obj, n), low=low, low_open=low_open, high=high)
        object.__setattr__(obj, n, pair[0] if pair[0] == pair[1] else pair)


def _arr(v: PerJoint) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (2,))


@dataclass(frozen=True)
class ActuatorParams:
    r"""Maxon EC 45 flat motor + harmonic drive per joint, seen from the joint (docs/design.md §2).

    The paper names only "Maxon EC45 + harmonic drive"; the defaults are the EC 45 flat 50 W,
    24 V winding (maxon catalogue page "EC 45 flat, 50 W") behind a Harmonic Drive CSF-17-100
    (HD product page / CSF-CSG catalogue, rating table 1). ``docs/hardware.md`` lists every
    number with its source and how certain it is. Field by field:

    - ``rotor_inertia`` [kg m^2]: :math:`(J_\mathrm{rotor} + J_\mathrm{wave\ generator})\,N^2
      = (135 + 79)\,\mathrm{g\,cm^2} \times 100^2 = 0.214\,\mathrm{kg\,m^2}` (rotor: maxon;
      wave generator: CSF-17 rating table). Added to the *plant's* inertia diagonal only (the
      controller's model does not know it).
    - ``viscous`` [N m s/rad] 0.3 and ``coulomb`` [N m] 1.0: joint friction
      :math:`\tau_f = b\,\dot q + F_c\,s(\dot q)`, :math:`s(v) = v / \sqrt{v^2 + v_c^2}`,
      ``coulomb_velocity`` :math:`v_c` = 0.01 rad/s (a modelling choice). The paper gives no
      friction. The datasheets bound Coulomb friction at the joint to 0.86 N m (the motor's
      no-load current :math:`\times\, k_t N`) up to 3.4 N m (the gear's starting torque
      :math:`\times\, N`); the motor's no-load loss alone is 0.13 N m s/rad viscous. The
      defaults are estimates inside those bounds; ``benchmarks/CALIBRATION.md`` shows how the
      comparison changes across them.
    - ``torque_limit`` [N m] 40: the drive's 15 A peak (ESCON 50/5 class, an assumption)
      :math:`\times\, k_t N \times` 0.7 efficiency = 38 N m, below the gear's 54 N m repeated
      peak, rounded to 40 (which also matches the swing of the paper's Fig. 9).
    - ``gear_ratio`` 100 (CSF-17-100; the paper gives none); ``torque_constant`` 0.036 N m/A
      (= back-EMF constant in SI), ``resistance`` 0.94 ohm, ``inductance`` 0.36 mH (maxon, 24 V
      winding, phase to phase); ``supply_voltage`` 24 V (the winding's nominal voltage).
    - ``current_loop=True``: :math:`L\,di/dt = V - R\,i - k_t N \dot q` per motor, a PI
      current controller at the plant rate (20 kHz at the 50 us step) on the current filtered
      by a 2nd-order filter (:math:`\zeta` = 0.9, :math:`\omega_0` = 3000 rad/s, paper section
      5.2), PI gains from pole-zero cancellation at ``current_bandwidth`` :math:`\omega` = 1000
      rad/s (:math:`K_p = L\omega`, :math:`K_i = R\omega`; a choice: below the 3000 rad/s
      feedback filter). The current limit is ``torque_limit / (k_t N)``.

    The actuator's imperfections (docs/model.md, "The loop's effects"; all off by default):

    - ``response_factor`` k in (0, 1] (1: off): the torque follows the command by
      :math:`\tau_k = \tau_{k-1} + k\,(\tau_\mathrm{des} - \tau_{k-1})` once per control period;
    - ``time_constant`` T [s] (0: off): a first-order lag :math:`T\dot\tau = \tau_\mathrm{cmd}
      - \tau`, exact per plant step, after the loop delay;
    - ``torque_noise`` [N m] (0: off): white Gaussian noise of that standard deviation on the
      applied torque, drawn once per control period and held;
    - ``ripple_amplitude`` A [N m], ``ripple_harmonic`` n [per motor revolution],
      ``ripple_phase`` :math:`\varphi` [rad]: cogging :math:`A\sin(n N q + \varphi)` of the motor
      angle :math:`N q` (0 amplitude: off).

    With ``enabled = false`` none of them applies (the torque is the command).
    """

    enabled: bool = True
    rotor_inertia: PerJoint = 0.214
    viscous: PerJoint = 0.3
    coulomb: PerJoint = 1.0
    coulomb_velocity: float = 0.01
    torque_limit: PerJoint = 40.0
    gear_ratio: float = 100.0
    torque_constant: float = 0.036
    resistance: float = 0.94
    inductance: float = 0.36e-3
    supply_voltage: float = 24.0
    current_loop: bool = False
    current_bandwidth: float = 1000.0
    current_filter_zeta: float = 0.9
    current_filter_omega0: float = 3000.0
    response_factor: PerJoint = 1.0
    time_constant: PerJoint = 0.0
    torque_noise: PerJoint = 0.0
    ripple_amplitude: PerJoint = 0.0
    ripple_harmonic: PerJoint = 0.0
    ripple_phase: PerJoint = 0.0

    def __post_init__(self) -> None:
        _pj(self, ("rotor_inertia", "viscous", "coulomb", "time_constant", "torque_noise",
                   "ripple_amplitude", "ripple_harmonic"))
        _pj(self, ("response_factor",), low_open=True, high=1.0)
        _pj(self, ("ripple_phase",), low=-math.inf)
        _pj(self, ("torque_limit",), low_open=True)
        for n in ("coulomb_velocity", "gear_ratio", "torque_constant", "resistance",
                  "inductance", "supply_voltage", "current_bandwidth", "current_filter_zeta",
                  "current_filter_omega0"):
            object.__setattr__(self, n, check_real(n, getattr(self, n), low=0.0,
                                                   low_open=True))
        for n in ("enabled", "current_loop"):
            if not isinstance(getattr(self, n), bool):
                raise InputError(f"{n} must be true or false, got {getattr(self, n)!r}")

    @property
    def current_limit(self) -> float:
        """Motor current [A] that gives the smaller joint torque limit: tau_max / (k_t N)."""
        return float(np.min(_arr(self.torque_limit))) / (self.torque_constant * self.gear_ratio)


@dataclass(frozen=True)
class SensingParams:
    """What the controller measures (docs/design.md §2, paper section 5.2).

    ``mode="hall"``: the joint angle quantised to ``resolution`` (default 2 pi/(6 p N) with
    ``pole_pairs`` p = 8 -- the EC 45 flat's, docs/hardware.md -- and the actuator's gear ratio
    N: 1.31 mrad), sampled and held every ``period_us`` (1000: the paper's 1 ms); velocity the
    backward difference of that angle, through the paper's 2nd-order filter (``filter_zeta``
    0.9, ``filter_omega0`` 30 rad/s) discretised by ``discretization`` ("zoh", exact for the
    held input, or "tustin") at the sensor rate; ``filter_angle`` filters the angle too.
    ``mode="exact"``: the controller reads the true state at each control update.

    Measurement noise (docs/model.md, "The loop's effects"; off by default): white Gaussian
    noise of standard deviation ``angle_noise`` [rad] on the joint angle *before* the Hall
    quantisation (it jitters the Hall edges, and enters the differenced speed too), and
    ``speed_noise`` [rad/s] on the measured speed *after* the filter (the speed the law uses);
    drawn at every sensor sample (in exact mode: on the true state at each control update).
    """

    mode: str = "hall"
    pole_pairs: int = 8
    resolution: float | None = None
    period_us: int = 1000
    filter_velocity: bool = True
    filter_angle: bool = False
    filter_zeta: float = 0.9
    filter_omega0: float = 30.0
    discretization: str = "zoh"
    angle_noise: PerJoint = 0.0
    speed_noise: PerJoint = 0.0

    def __post_init__(self) -> None:
        _pj(self, ("angle_noise", "speed_noise"))
        check_choice("mode", self.mode, ("hall", "exact"))
        check_choice("discretization", self.discretization, ("zoh", "tustin"))
        check_int("pole_pairs", self.pole_pairs, low=1)
        check_int("period_us", self.period_us, low=1)
        if self.resolution is not None:
            object.__setattr__(self, "resolution",
                               check_real("resolution", self.resolution, low=0.0))
        for n in ("filter_zeta", "filter_omega0"):
            object.__setattr__(self, n, check_real(n, getattr(self, n), low=0.0,
                                                   low_open=True))
        for n in ("filter_velocity", "filter_angle"):
            if not isinstance(getattr(self, n), bool):
                raise InputError(f"{n} must be true or false, got {getattr(self, n)!r}")


@dataclass(frozen=True)
class Timing:
    """The integer tick grid (docs/design.md §2). The plant is integrated by RK4 at
    ``plant_step_us`` (default 250 us; 50 us when the current loop is on), which must divide
    the sensor and the control periods; the controller runs every ``control_period_us``
    (1250 us = 800 Hz, the paper's NI PXIe rate) on the latest sensor sample and holds its
    torque in between.

    ``delay_us`` (default 0: none): the loop delay, a whole number of plant steps. The torque
    the controller commands at t reaches the plant at t + delay_us; before the first command
    arrives the plant gets zero torque (the drive outputs nothing). Records and logs keep the
    torque as commanded (docs/model.md, "The loop's effects")."""

    control_period_us: int = 1250
    plant_step_us: int | None = None
    delay_us: int = 0

    def __post_init__(self) -> None:
        check_int("control_period_us", self.control_period_us, low=1)
        check_int("delay_us", self.delay_us, low=0)
        if self.plant_step_us is not None:
            check_int("plant_step_us", self.plant_step_us, low=1)


@dataclass(frozen=True)
class Disturbance:
    """External joint torque E(t) of Eq. (4): d_j(t) = constant_j + amplitude_j sin(2 pi
    frequency_j t + phase_j) [N m, Hz, rad]."""

    constant: PerJoint = 0.0
    amplitude: PerJoint = 0.0
    frequency: PerJoint = 1.0
    phase: PerJoint = 0.0

    def __post_init__(self) -> None:
        _pj(self, ("constant", "phase"), low=-math.inf)
        _pj(self, ("amplitude",))
        _pj(self, ("frequency",), low_open=True)


_LOOP_NOISE_MAX = ("angle_noise_max", "speed_noise_max", "torque_noise_max")


@dataclass(frozen=True)
class Uncertainty:
    r"""What :meth:`Scenario.realize` draws, uniformly, from a seed.

    Relative mismatch of the true masses and lengths (``mass_rel``, ``length_rel``: each
    m_i (1 + U(-r, r)); a link's centre of mass moves with its length and its inertia scales
    by mass times length squared), a tip ``payload`` U(0, payload_max) [kg] folded into link 2
    (:meth:`ArmParams.with_payload`), friction scaled
    by (1 + U(-friction_rel, friction_rel)), and an external torque with constant part
    U(-c, c) (added to the scenario's own), amplitude U(0, a), frequency U(f_lo, f_hi) [Hz] and a
    uniform phase, per joint (this sinusoid replaces the scenario's own when a > 0).

    The loop's effects (docs/model.md, "The loop's effects") can be drawn too, for training
    over them: a loop delay of k plant steps, k uniform in {0, 1, ..., delay_max_us /
    plant step} (``delay_max_us`` [us], a whole number of plant steps), added to
    ``timing.delay_us``; and per joint a standard deviation U(0, s_max) of angle noise
    (``angle_noise_max`` [rad]), speed noise (``speed_noise_max`` [rad/s]) and torque noise
    (``torque_noise_max`` [N m]), with the scenario's own level :math:`\sigma_0` as independent
    noises are, :math:`\sqrt{\sigma_0^2 + s^2}`. These are drawn after everything else, and
    only when asked for: a scenario without them draws the same worlds, bit for bit, as before
    they existed.
    """

    mass_rel: float = 0.0
    length_rel: float = 0.0
    payload_max: float = 0.0
    friction_rel: float = 0.0
    disturbance_constant: PerJoint = 0.0
    disturbance_amplitude: PerJoint = 0.0
    disturbance_frequency: tuple[float, float] = (0.2, 2.0)
    delay_max_us: int = 0
    angle_noise_max: PerJoint = 0.0
    speed_noise_max: PerJoint = 0.0
    torque_noise_max: PerJoint = 0.0

    def __post_init__(self) -> None:
        for n in ("mass_rel", "length_rel", "friction_rel"):
            object.__setattr__(self, n, check_real(n, getattr(self, n), low=0.0, high=0.9))
        check_int("delay_max_us", self.delay_max_us, low=0)
        _pj(self, _LOOP_NOISE_MAX)
        object.__setattr__(self, "payload_max", check_real("payload_max", self.payload_max,
                                                           low=0.0))
        _pj(self, ("disturbance_constant", "disturbance_amplitude"))
        lo, hi = check_per_joint("disturbance_frequency", tuple(self.disturbance_frequency),
                                 low=0.0, low_open=True)
        if hi < lo:
            raise InputError(f"disturbance_frequency must be (low, high) with low <= high, got "
                             f"{(lo, hi)}")
        object.__setattr__(self, "disturbance_frequency", (lo, hi))

    @property
    def is_zero(self) -> bool:
        """True when nothing is drawn."""
        return bool(self.mass_rel == 0 and self.length_rel == 0 and self.payload_max == 0
                and self.friction_rel == 0 and np.all(_arr(self.disturbance_constant) == 0)
                and np.all(_arr(self.disturbance_amplitude) == 0) and not self.draws_loop)

    @property
    def draws_loop(self) -> bool:
        """True when a loop delay or a noise level is drawn (the ``*_max`` fields)."""
        return bool(self.delay_max_us != 0 or any(np.any(_arr(getattr(self, n)) != 0)
                                                  for n in _LOOP_NOISE_MAX))


@dataclass(frozen=True)
class Limits:
    """When a run has lost the arm: it then stops, flagged as diverged (docs/design.md §6).

    - ``max_error`` [rad]: a joint's true tracking error ``|q_d - q|`` above this, checked at every
      control step (``STATUS_LOST_TRACKING``). Default pi: half a turn off the reference, the
      arm hangs or points the wrong way. The baselines on the built-in scenarios stay below it
      (worst seen: SMC, 3.2 rad, on the Cartesian circle of one `uncertain` world of 20; every
      other controller and trajectory below 2.5 rad); a spinning arm (``Gains(mu2=200)`` on
      `paper`, 52 rad) is caught within a second.
    - ``max_speed`` [rad/s]: a joint's true speed ``|dq|`` above this, checked at every plant tick
      (``STATUS_OVERSPEED``). Default 10.5: the EC 45 flat's maximum permissible speed,
      10 000 rpm, through the 100:1 gear (docs/hardware.md), 13x the default reference's peak
      speed (0.79 rad/s); the baselines peak at 9 rad/s (NCSMC on the step trajectory).

    ``inf`` switches a bound off. A non-finite state, or one beyond the numerical guards
    (``|q| >= 1e4`` rad, ``|dq| >= 1e3`` rad/s), always stops the run (``STATUS_DIVERGED``).
    """

    max_error: float = math.pi
    max_speed: float = 10.5

    def __post_init__(self) -> None:
        for n in ("max_error", "max_speed"):
            v = getattr(self, n)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v) or v <= 0:
                raise InputError(f"{n} must be a number > 0 (inf switches the bound off), "
                                 f"got {v!r}")
            object.__setattr__(self, n, float(v))


@dataclass(frozen=True)
class Perturbation:
    """Torque pulses on the joints (docs/model.md, "The loop's effects"; none by default).

    Pulse p adds ``sizes[p]`` [N m] (one number for both joints, or a pair) over
    [``times[p]``, ``times[p] + durations[p]``) [s], on top of every other torque; its impulse
    ``sizes[p] * durations[p]`` is delivered exactly whatever the plant step. At most
    ``MAX_PULSES`` (8) pulses; the three lists have one entry per pulse.
    """

    times: tuple[float, ...] = ()
    durations: tuple[float, ...] = ()
    sizes: tuple[PerJoint, ...] = ()

    def __post_init__(self) -> None:
        lists = {}
        for n in ("times", "durations", "sizes"):
            v = getattr(self, n)
            if isinstance(v, (str, bytes)) or not isinstance(v, (list, tuple)):
                raise InputError(f"{n} must be a list (one entry per pulse), got {v!r}")
            lists[n] = tuple(v)
        k = len(lists["times"])
        if k > L.MAX_PULSES:
            raise InputError(f"times must hold at most {L.MAX_PULSES} pulses, got {k}")
        for n in ("durations", "sizes"):
            if len(lists[n]) != k:
                raise InputError(f"{n} must have one entry per pulse (len(times) = {k}), got "
                                 f"{len(lists[n])}")
        times = tuple(check_real(f"times[{i}]", t, low=0.0) for i, t in enumerate(lists["times"]))
        durs = tuple(check_real(f"durations[{i}]", d, low=0.0, low_open=True)
                     for i, d in enumerate(lists["durations"]))
        sizes = []
        for i, sz in enumerate(lists["sizes"]):
            pair = check_per_joint(f"sizes[{i}]", tuple(sz) if isinstance(sz, list) else sz,
                                   low=-math.inf)
            sizes.append(pair[0] if pair[0] == pair[1] else pair)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "durations", durs)
        object.__setattr__(self, "sizes", tuple(sizes))


_SECTIONS: dict[str, type] = {
    "arm": ArmParams, "actuator": ActuatorParams, "sensing": SensingParams, "timing": Timing,
    "disturbance": Disturbance, "uncertainty": Uncertainty, "limits": Limits,
    "perturbation": Perturbation,
}


@dataclass(frozen=True)
class Scenario:
    """The simulated world. Defaults are the ``"paper"`` scenario. See the module docstring.

    Examples

    >>> import twolink_gym as tg
    >>> paper = tg.get_scenario("paper")
    >>> paper.control_period, paper.torque_limit.tolist()     # [s], [N m] per joint
    (0.00125, [40.0, 40.0])
    >>> low = paper.replace(name="low friction", actuator={"coulomb": 0.5})
    >>> low.actuator.coulomb, paper.actuator.coulomb          # [N m]; paper is unchanged
    (0.5, 1.0)
    >>> run = tg.simulate("nsmc", scenario=low, duration=2.0)
    >>> run.metrics["saturation_fraction"].round(2).tolist()  # share of time on the limit
    [0.29, 0.0]
    >>> world = tg.get_scenario("uncertain").realize(3)       # one world drawn from seed 3
    >>> round(world.payload, 3), world.uncertainty.is_zero    # [kg]; nothing left to draw
    (0.028, True)
    """

    name: str = "paper"
    arm: ArmParams = field(default_factory=ArmParams)
    actuator: ActuatorParams = field(default_factory=ActuatorParams)
    sensing: SensingParams = field(default_factory=SensingParams)
    timing: Timing = field(default_factory=Timing)
    disturbance: Disturbance = field(default_factory=Disturbance)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    limits: Limits = field(default_factory=Limits)
    payload: float = 0.0
    perturbation: Perturbation = field(default_factory=Perturbation)
    model: ArmParams | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"name must be a non-empty string, got {self.name!r}")
        for sec, cls in _SECTIONS.items():
            if not isinstance(getattr(self, sec), cls):
                raise InputError(f"{sec} must be a {cls.__name__}, got "
                                 f"{type(getattr(self, sec)).__name__}")
        if self.model is not None and not isinstance(self.model, ArmParams):
            raise InputError(f"model must be an ArmParams or None, got "
                             f"{type(self.model).__name__}")
        object.__setattr__(self, "payload", check_real("payload", self.payload, low=0.0))
        step = self.plant_step_us
        periods = [("timing.control_period_us", self.timing.control_period_us)]
        if self.sensing.mode == "hall":  # exact sensing reads the state at each control step
            periods.append(("sensing.period_us", self.sensing.period_us))
        for label, period in periods:
            if period % step:
                raise InputError(f"{label} ({period}) must be a multiple of the plant step "
                                 f"({step} us)")
        for label, delay in (("timing.delay_us", self.timing.delay_us),
                             ("uncertainty.delay_max_us", self.uncertainty.delay_max_us)):
            if delay % step:
                raise InputError(f"{label} ({delay}) must be a whole multiple (>= 0) of the "
                                 f"plant step ({step} us)")
        if self.current_loop and step > 50:
            raise InputError(f"timing.plant_step_us must be <= 50 with the current loop on "
                             f"(its PI runs at 20 kHz), got {step}")

    # --- derived quantities ------------------------------------------------------------------

    @property
    def controller_model(self) -> ArmParams:
        """The arm the controllers' model-based terms assume (:math:`\\hat M`, :math:`\\hat c`,
        :math:`\\hat G` of Eq. 12 and PD + gravity's :math:`\\hat G`): the ``[model]`` section
        when the scenario has one (a calibrated rig's ``scenario.toml`` carries the fitted arm
        there), else the paper's nominal arm, ``ArmParams()`` (docs/design.md §3). It is not
        drawn by :meth:`realize` nor changed with ``arm``: the controller keeps its model while
        the plant varies. A controller given its own ``model`` uses that instead."""
        return self.model if self.model is not None else ArmParams()

    @property
    def current_loop(self) -> bool:
        """True when the motors' current loop is simulated (actuator on and ``current_loop``)."""
        return self.actuator.enabled and self.actuator.current_loop

    @property
    def plant_step_us(self) -> int:
        """The plant's RK4 step [us]: ``timing.plant_step_us``, else 50 with the current loop
        on and 250 without."""
        if self.timing.plant_step_us is not None:
            return self.timing.plant_step_us
        return 50 if self.current_loop else 250

    @property
    def control_period(self) -> float:
        """Control period [s] (1.25e-3 by default)."""
        return self.timing.control_period_us * 1e-6

    @property
    def hall_resolution(self) -> float:
        """Joint-angle quantum of the Hall sensing [rad] (0 in exact mode)."""
        s = self.sensing
        if s.mode == "exact":
            return 0.0
        if s.resolution is not None:
            return s.resolution
        return hall_resolution(s.pole_pairs, self.actuator.gear_ratio)

    @property
    def torque_limit(self) -> np.ndarray:
        """Per-joint torque limit [N m]; inf when the actuator model is off."""
        if not self.actuator.enabled:
            return np.full(2, np.inf)
        return _arr(self.actuator.torque_limit).copy()

    # --- copies, randomisation, I/O ----------------------------------------------------------

    def replace(self, **changes: Any) -> Scenario:
        """A copy with top-level fields changed; sections may be given as dicts of changes.

        Unknown field names raise ``ValueError`` (as do bad values, from the sections' checks).
        """
        check_fields("Scenario", changes, [f.name for f in dataclasses.fields(self)])
        if isinstance(changes.get("model"), dict):
            check_fields("[model]", changes["model"],
                         [f.name for f in dataclasses.fields(ArmParams)])
            changes["model"] = _in_section("model", lambda: dataclasses.replace(
                self.controller_model, **changes["model"]))
        for sec, sec_cls in _SECTIONS.items():
            if isinstance(changes.get(sec), dict):
                check_fields(f"[{sec}]", changes[sec],
                             [f.name for f in dataclasses.fields(sec_cls)])
                changes[sec] = _in_section(sec, lambda s=sec: dataclasses.replace(
                    getattr(self, s), **changes[s]))
        return dataclasses.replace(self, **changes)

    def realize(self, seed: int | np.random.Generator | None) -> Scenario:
        """A concrete scenario with the uncertainty drawn from ``seed`` (no-op without one).

        The draw order is fixed, so the same seed gives the same world, bit for bit. ``seed``
        is an integer in [0, 2**63), a ``numpy.random.Generator`` or None (fresh entropy from
        the OS: a different world each call); it is checked even when nothing is drawn.
        """
        if not isinstance(seed, np.random.Generator):
            seed = check_seed("seed", seed)
        u = self.uncertainty
        if u.is_zero:
            return self
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        a = self.arm
        r = rng.uniform(-1.0, 1.0, size=4)
        # each link scaled as a body: mass by fm, every length by fl (a centre of mass left at
        # None, the link's end, follows its length), the inertia about its centre by fm fl^2
        fm = (1 + u.mass_rel * r[0], 1 + u.mass_rel * r[1])
        fl = (1 + u.length_rel * r[2], 1 + u.length_rel * r[3])
        arm = a.replace(m1=a.m1 * fm[0], m2=a.m2 * fm[1], L1=a.L1 * fl[0], L2=a.L2 * fl[1],
                        lc1=None if a.lc1 is None else a.lc1 * fl[0],
                        lc2=None if a.lc2 is None else a.lc2 * fl[1],
                        I1=a.I1 * fm[0] * fl[0] * fl[0], I2=a.I2 * fm[1] * fl[1] * fl[1])
        payload = self.payload + rng.uniform(0.0, u.payload_max)
        fr = 1 + u.friction_rel * rng.uniform(-1.0, 1.0, size=2)
        act = dataclasses.replace(
            self.actuator,
            viscous=tuple(_arr(self.actuator.viscous) * fr),
            coulomb=tuple(_arr(self.actuator.coulomb) * fr),
        )
        c = _arr(u.disturbance_constant) * rng.uniform(-1.0, 1.0, size=2)
        amp = _arr(u.disturbance_amplitude) * rng.uniform(0.0, 1.0, size=2)
        freq = rng.uniform(*u.disturbance_frequency, size=2)
        phase = rng.uniform(0.0, 2 * np.pi, size=2)
        d = self.disturbance
        if np.any(_arr(u.disturbance_amplitude) > 0):  # the drawn sinusoid replaces the base one
            d = Disturbance(constant=d.constant, amplitude=tuple(amp), frequency=tuple(freq),
                            phase=tuple(phase))
        dist = dataclasses.replace(d, constant=tuple(_arr(d.constant) + c))
        world = dataclasses.replace(self, arm=arm, actuator=act, disturbance=dist,
                                    payload=payload, uncertainty=Uncertainty())
        return _loop_drawn(world, u, rng) if u.draws_loop else world

    def to_dict(self) -> dict[str, Any]:
        """Plain data (tuples become lists), the inverse of :meth:`from_dict`."""

        def plain(obj: Any) -> Any:
            out = {}
            for f in dataclasses.fields(obj):
                v = getattr(obj, f.name)
                if v is None:
                    continue
                out[f.name] = [list(x) if isinstance(x, tuple) else x for x in v] if isinstance(
                    v, tuple) else v
            return out

        d: dict[str, Any] = {"name": self.name, "payload": self.payload}
        for sec in _SECTIONS:
            d[sec] = plain(getattr(self, sec))
        if self.model is not None:
            d["model"] = plain(self.model)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any], base: Scenario | None = None) -> Scenario:
        """Build from plain data; missing fields keep the values of ``base`` (default: paper).

        Unknown sections or fields, wrong types, NaN/inf and out-of-range values raise
        ``ValueError``; a field's message starts with its section, e.g. ``[arm] m1 must be``.
        """
        if not isinstance(data, dict):
            raise InputError(f"scenario data must be a table, got {type(data).__name__}")
        base = base if base is not None else cls()
        unknown = set(data) - set(_SECTIONS) - {"name", "payload", "model"}
        if unknown:
            raise InputError(f"unknown scenario section(s) {sorted(unknown)}; allowed: "
                             f"{sorted([*_SECTIONS, 'model', 'name', 'payload'])}")
        changes: dict[str, Any] = {k: data[k] for k in ("name", "payload") if k in data}
        sections = {**_SECTIONS, "model": ArmParams}
        for sec, sec_cls in sections.items():
            if sec not in data:
                continue
            sub = data[sec]
            if not isinstance(sub, dict):
                raise InputError(f"scenario section [{sec}] must be a table")
            allowed = {f.name for f in dataclasses.fields(sec_cls)}
            bad = set(sub) - allowed
            if bad:
                raise InputError(f"unknown field(s) {sorted(bad)} in [{sec}]; allowed: "
                                 f"{sorted(allowed)}")
            vals = {k: tuple(v) if isinstance(v, list) else v for k, v in sub.items()}
            start = base.controller_model if sec == "model" else getattr(base, sec)
            changes[sec] = _in_section(sec, lambda a=start, v=vals: dataclasses.replace(a, **v))
        return dataclasses.replace(base, **changes)

    @classmethod
    def load(cls, path: str | Path, name: str = "scenario") -> Scenario:
        """Read a scenario from TOML. An ``extends = "paper"`` key starts from a built-in.

        ``name`` is how messages refer to the file (``"--scenario"`` on the command line): a
        missing or malformed file and every bad value raise ``ValueError`` starting with it and
        the path.
        """
        data = read_settings(path, name, formats=("toml",))
        return cls._from_toml(data, f"{name} {str(path)!r}")

    @classmethod
    def loads(cls, text: str, name: str = "scenario") -> Scenario:
        """Read a scenario from TOML text, in memory, with the checks of :meth:`load`.

        ``name`` is how messages refer to the text: malformed TOML and every bad value raise
        ``ValueError`` (:class:`~twolink_gym.errors.InputError`) starting with it.

        >>> Scenario.loads('extends = "paper"\\npayload = 0.2').payload  # [kg]
        0.2
        """
        if not isinstance(text, str):
            raise InputError(f"{name} must be TOML text (a str), got {type(text).__name__}")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{name}: not valid TOML: {exc}") from None
        return cls._from_toml(data, name)

    @classmethod
    def _from_toml(cls, data: dict[str, Any], where: str) -> Scenario:
        """The scenario of a parsed TOML table; a ``ValueError`` is prefixed by ``where``."""
        try:
            # NaN and inf are mistakes everywhere except [limits], where inf switches a bound
            # off (Limits' docstring); Limits itself rejects NaN and values <= 0
            check_finite_tree("scenario", {k: v for k, v in data.items() if k != "limits"})
            base_name = data.pop("extends", None)
            if base_name is not None and base_name not in SCENARIO_NAMES:
                raise InputError(f"extends must be one of {list(SCENARIO_NAMES)}, got "
                                 f"{base_name!r}")
            base = _builtin(base_name) if base_name else None
            return cls.from_dict(data, base=base)
        except ValueError as exc:
            raise InputError(f"{where}: {exc}") from None

    def save(self, path: str | Path) -> None:
        """Write the scenario as TOML, atomically (a temporary file renamed over ``path``)."""
        try:
            atomic_write_text(path, tomli_w.dumps(self.to_dict()), name="scenario file")
        except OSError as exc:  # e.g. a folder that takes no files (/proc, a read-only mount)
            raise InputError(f"scenario file: cannot write {str(path)!r}: "
                             f"{exc.strerror or exc}") from None

    # --- packing for the kernel ----------------------------------------------------------------

    def plant_row(self) -> np.ndarray:
        """Per-arm plant parameters for the kernel, shape (N_PLANT,). Needs a realised world."""
        a, act, d = self.arm, self.actuator, self.disturbance
        p = np.zeros(L.N_PLANT)
        p[[L.P_A1, L.P_A2, L.P_A3, L.P_GB1, L.P_GB2, L.P_MODE]] = (
            *a.with_payload(self.payload).dynamics_constants(), a.coriolis_mode)
        p[L.P_VEPS] = act.coulomb_velocity
        p[L.P_N1] = p[L.P_N2] = act.gear_ratio
        p[L.P_KT], p[L.P_R], p[L.P_LIND] = act.torque_constant, act.resistance, act.inductance
        p[L.P_VMAX], p[L.P_IMAX] = act.supply_voltage, act.current_limit
        p[L.P_KP] = act.inductance * act.current_bandwidth
        p[L.P_KI] = act.resistance * act.current_bandwidth
        if act.enabled:
            p[[L.P_J1, L.P_J2]] = _arr(act.rotor_inertia)
            p[[L.P_B1, L.P_B2]] = _arr(act.viscous)
            p[[L.P_FC1, L.P_FC2]] = _arr(act.coulomb)
        p[[L.P_TMAX1, L.P_TMAX2]] = self.torque_limit
        p[L.P_D0:L.P_D0 + 2] = _arr(d.constant)
        p[L.P_DA:L.P_DA + 2] = _arr(d.amplitude)
        p[L.P_DW:L.P_DW + 2] = 2 * np.pi * _arr(d.frequency)
        p[L.P_DP:L.P_DP + 2] = _arr(d.phase)
        self._effects_row(p)
        return p

    def _effects_row(self, p: np.ndarray) -> None:
        """The loop's effects into the plant row ``p`` (docs/model.md; zeros and ones: off)."""
        act, s, pert = self.actuator, self.sensing, self.perturbation
        h = self.plant_step_us * 1e-6
        p[L.P_DELAY] = self.timing.delay_us // self.plant_step_us
        p[L.P_RESP:L.P_RESP + 2] = 1.0
        if act.enabled:
            tc = _arr(act.time_constant)
            on = tc > 0
            a = np.exp(-h / np.where(on, tc, 1.0))
            p[L.P_LAGA:L.P_LAGA + 2] = np.where(on, a, 0.0)
            p[L.P_LAGC:L.P_LAGC + 2] = np.where(on, np.where(on, tc, 1.0) / h * (1.0 - a), 0.0)
            p[L.P_RESP:L.P_RESP + 2] = _arr(act.response_factor)
            p[L.P_TNOISE:L.P_TNOISE + 2] = _arr(act.torque_noise)
            p[L.P_RIPA:L.P_RIPA + 2] = _arr(act.ripple_amplitude)
            p[L.P_RIPH:L.P_RIPH + 2] = _arr(act.ripple_harmonic) * act.gear_ratio
            p[L.P_RIPP:L.P_RIPP + 2] = _arr(act.ripple_phase)
        p[L.P_QNOISE:L.P_QNOISE + 2] = _arr(s.angle_noise)
        p[L.P_DQNOISE:L.P_DQNOISE + 2] = _arr(s.speed_noise)
        p[L.P_NPULSE] = len(pert.times)
        for i, (t0, dur, size) in enumerate(zip(pert.times, pert.durations, pert.sizes,
                                                strict=True)):
            p[L.P_PULSE + 4 * i:L.P_PULSE + 4 * i + 4] = (t0, dur, *_arr(size))

    @property
    def has_effects(self) -> bool:
        """True when any of the loop's effects is on (docs/model.md, "The loop's effects")."""
        return has_effects(self.plant_row())

    def kernel_config(self) -> tuple[np.ndarray, np.ndarray]:
        """Shared configuration ``(fcfg, icfg)`` for the kernel."""
        s = self.sensing
        step = self.plant_step_us
        exact = s.mode == "exact"
        sens_us = self.timing.control_period_us if exact else s.period_us
        f = np.zeros(L.N_FCFG)
        i = np.zeros(L.N_ICFG, dtype=np.int64)
        f[L.F_DT] = step * 1e-6
        f[L.F_RES] = self.hall_resolution
        f[L.F_TS] = sens_us * 1e-6
        f[L.F_TC] = self.control_period
        for off, zoff, zeta, w0, dt in (
            (L.F_VF, L.F_VZ, s.filter_zeta, s.filter_omega0, sens_us * 1e-6),
            (L.F_AF, L.F_AZ, s.filter_zeta, s.filter_omega0, sens_us * 1e-6),
            (L.F_CF, L.F_CZ, self.actuator.current_filter_zeta,
             self.actuator.current_filter_omega0, step * 1e-6),
        ):
            c = design_lowpass(zeta, w0, dt, s.discretization)
            f[off:off + 5] = c
            f[zoff:zoff + 2] = biquad_steady_state(c)
        f[L.F_DQMAX] = 1e3
        f[L.F_QMAX] = 1e4
        f[L.F_EMAX] = self.limits.max_error
        f[L.F_VLIM] = self.limits.max_speed
        i[L.I_SENS_TICKS] = sens_us // step
        i[L.I_CTRL_TICKS] = self.timing.control_period_us // step
        i[L.I_EXACT] = int(exact)
        i[L.I_FILT_VEL] = int(s.filter_velocity and not exact)
        i[L.I_FILT_ANG] = int(s.filter_angle and not exact)
        i[L.I_ELEC] = int(self.current_loop)
        return f, i


def _loop_drawn(world: Scenario, u: Uncertainty, rng: np.random.Generator) -> Scenario:
    """``world`` with the loop delay and noise levels of ``u`` drawn from ``rng`` (the last
    draws of :meth:`Scenario.realize`, in this fixed order: the delay, then the angle, speed and
    torque noise, two uniforms each)."""
    step = world.plant_step_us
    k = int(rng.integers(0, u.delay_max_us // step, endpoint=True))

    def level(own: PerJoint, top: PerJoint) -> tuple[float, float]:
        s = _arr(top) * rng.uniform(0.0, 1.0, size=2)
        return (float(np.hypot(_arr(own)[0], s[0])), float(np.hypot(_arr(own)[1], s[1])))

    sens, act = world.sensing, world.actuator
    q = level(sens.angle_noise, u.angle_noise_max)
    dq = level(sens.speed_noise, u.speed_noise_max)
    tq = level(act.torque_noise, u.torque_noise_max)
    return dataclasses.replace(
        world, timing=dataclasses.replace(world.timing, delay_us=world.timing.delay_us + k * step),
        sensing=dataclasses.replace(sens, angle_noise=q, speed_noise=dq),
        actuator=dataclasses.replace(act, torque_noise=tq))


def has_effects(row: np.ndarray) -> bool:
    """True when the plant row ``row`` switches on any of the loop's effects."""
    return bool(row[L.P_DELAY] != 0 or np.any(row[L.P_LAGC:L.P_LAGC + 2] != 0)
                or np.any(row[L.P_RESP:L.P_RESP + 2] != 1) or np.any(
                    row[L.P_TNOISE:L.P_TNOISE + 2] != 0) or np.any(
                    row[L.P_RIPA:L.P_RIPA + 2] != 0) or np.any(
                    row[L.P_QNOISE:L.P_DQNOISE + 2] != 0) or row[L.P_NPULSE] != 0)


def _in_section(sec: str, build: Any) -> Any:
    """``build()``, with a ValueError's message prefixed by the section, ``[sec]`` (raised as
    :class:`InputError`: a section's value is the user's input)."""
    try:
        return build()
    except ValueError as exc:
        raise InputError(f"[{sec}] {exc}") from None
    except TypeError as exc:  # dataclasses.replace with a field that cannot be set
        raise InputError(f"[{sec}] {exc}") from None


def _builtin_dir() -> Any:
    return resources.files("twolink_gym") / "scenario_files"


SCENARIO_NAMES: tuple[str, ...] = ("ideal", "paper", "uncertain")


@functools.cache
def _builtin(name: str) -> Scenario:
    """A built-in scenario, parsed once (scenarios are frozen, so sharing is safe)."""
    data = tomllib.loads((_builtin_dir() / f"{name}.toml").read_text())
    base_name = data.pop("extends", None)
    base = _builtin(base_name) if base_name else None
    return Scenario.from_dict(data, base=base)


def get_scenario(spec: str | Scenario | os.PathLike[str] | None = "paper",
                 name: str = "scenario") -> Scenario:
    """A built-in scenario by name (``SCENARIO_NAMES``), a TOML file path, or an instance.

    ``name`` is how messages refer to the argument (``"--scenario"`` on the command line).
    """
    if spec is None:
        spec = "paper"
    if isinstance(spec, Scenario):
        return spec
    if isinstance(spec, os.PathLike) or (isinstance(spec, str) and spec.endswith(".toml")):
        return Scenario.load(Path(spec), name=name)
    if isinstance(spec, str) and spec in SCENARIO_NAMES:
        return _builtin(spec)
    raise InputError(f"{name} must be one of {list(SCENARIO_NAMES)}, a .toml path or a "
                     f"Scenario, got {spec!r}")
