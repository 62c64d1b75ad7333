"""One simulated arm stepped plant tick by plant tick under an external torque: the rig.

:class:`RigPlant` is the plant a rig emulator drives (:mod:`twolink_gym.rig.serve`): the
scenario's world (its seed's draw), physics and Hall sensing exactly as the simulator runs
them (docs/design.md §2), with the torque command coming from outside. It is a
:class:`~twolink_gym.rollout.BatchSimulator` of one arm with the ``passive`` controller on a
control grid of one plant step, the external torque entering as the injected residual
(``set_residual``), which the kernel saturates at the actuator limit before the plant sees it
-- the construction of :func:`twolink_gym.export.loop.run_in_loop`, whose runs equal the
built-in controllers' bit for bit. A torque set at plant tick ``i`` acts from ``t = i h`` on;
a Hall sample is taken at every sensing tick (``t = j T_s``), as the simulator takes it, and
:meth:`RigPlant.advance` returns the samples of the ticks it crossed. Every sample is checked
against the quantised true angle at its instant. The simulator's lost-tracking check needs the
reference, which a rig does not know, so it is off; the speed and divergence stops of the
scenario's ``[limits]`` stay (:attr:`RigPlant.lost`).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from .. import layout as L
from ..errors import InputError
from ..rollout import STATUS_REASONS, BatchSimulator
from ..scenarios import Scenario, get_scenario
from ..sensing import quantize

__all__ = ["RigPlant", "Sample"]

Sample = tuple[int, float, float]
"""One Hall sample: (t_ns, q1, q2): its instant on the plant's clock [ns], the angles [rad]."""


class RigPlant:
    """One arm of ``scenario`` (name, TOML path or :class:`Scenario`; Hall sensing) realised
    with ``seed``, starting at ``q0``/``dq0`` [rad, rad/s] (default: the reference
    ``trajectory`` at t = 0, as :func:`twolink_gym.simulate` starts it).

    ``h`` the plant step [s], ``h_ns`` in ns; ``sense_ticks`` and ``control_ticks`` the
    sensing and control periods in plant ticks; ``tick`` the plant's tick now (its time is
    ``tick * h``); ``torque`` the command applied now, after the limit [N m].
    """

    def __init__(self, scenario: str | Scenario | Any = "paper", seed: int = 0,
                 trajectory: Any = None, q0: Any = None, dq0: Any = None) -> None:
        scen = get_scenario(scenario)
        if scen.sensing.mode != "hall":
            raise InputError(f"scenario {scen.name!r} uses exact sensing; a rig sends Hall "
                             "samples (use a scenario with [sensing] mode = \"hall\")")
        step = scen.plant_step_us
        fine = scen.replace(timing={"control_period_us": step, "plant_step_us": step},
                            limits={"max_error": math.inf})
        self.scenario = scen
        self.sim = sim = BatchSimulator("passive", fine, trajectory, n_arms=1, seeds=seed,
                                        parallel=False)
        sim.reset(q0, dq0)
        sim.step(1, record=False)  # compiles the kernel now, not at the first torque
        sim.reset(q0, dq0)
        self.h = float(sim.fcfg[L.F_DT])
        self.h_ns = step * 1000
        self.resolution = float(sim.fcfg[L.F_RES])
        self.sense_ticks = int(sim.icfg[L.I_SENS_TICKS])
        self.control_ticks = scen.timing.control_period_us // step
        self.control_ns = scen.timing.control_period_us * 1000
        self.sense_ns = scen.sensing.period_us * 1000
        self.torque_limit = sim.torque_limit[0].copy()
        self.q0 = sim.x[0, 0:2].copy()
        self.dq0 = sim.x[0, 2:4].copy()
        self.torque = np.zeros(2)
        self.tick = 0

    @property
    def time(self) -> float:
        """The plant's time now [s] (``tick * h``, as the kernel computes it)."""
        return self.tick * self.h

    @property
    def state(self) -> np.ndarray:
        """The true state now: q1, q2 [rad], dq1, dq2 [rad/s] (a copy)."""
        return self.sim.x[0, 0:4].copy()

    @property
    def lost(self) -> str | None:
        """Why the simulated arm stopped (the scenario's limits), or None while it runs."""
        return STATUS_REASONS.get(int(self.sim.status[0]))

    def sample(self) -> Sample:
        """The Hall sample of the current tick, which must be a sensing tick."""
        if self.tick % self.sense_ticks:
            raise InputError(f"tick {self.tick} is not a sensing tick (every "
                             f"{self.sense_ticks})")
        q = self.sim.sens[0, L.S_QPREV:L.S_QPREV + 2].copy()
        if self.lost is None and not np.array_equal(q, quantize(self.sim.x[0, 0:2],
                                                                self.resolution)):
            raise AssertionError("the Hall sample is not the quantised true angle at its "
                                 "instant: the tick schedule is off")
        return (self.tick * self.h_ns, float(q[0]), float(q[1]))

    def set_torque(self, tau: Any) -> np.ndarray:
        """Apply the command ``tau`` (2,) [N m] from the current tick on, saturated at the
        actuator limit; a non-finite command is refused (``InputError``). Returns the torque
        applied."""
        t = np.asarray(tau, dtype=np.float64).reshape(2)
        if not np.all(np.isfinite(t)):
            raise InputError(f"tau must be finite, got {t.tolist()}")
        sat = np.minimum(self.torque_limit, np.maximum(-self.torque_limit, t))
        self.sim.set_residual(sat[None, :])
        self.torque = sat
        return sat.copy()

    def advance(self, n_ticks: int) -> list[Sample]:
        """Step the plant ``n_ticks`` ticks with the torque held; the Hall samples of the
        sensing ticks crossed (in ``(tick, tick + n_ticks]``), in time order. Once the arm is
        lost (:attr:`lost`) the plant stands still and no sample is returned."""
        out: list[Sample] = []
        end = self.tick + int(n_ticks)
        while self.tick < end and self.lost is None:
            nxt = min(end, (self.tick // self.sense_ticks + 1) * self.sense_ticks)
            self.sim.step(nxt - self.tick, record=False)
            self.tick = nxt
            if self.tick % self.sense_ticks == 0 and self.lost is None:
                out.append(self.sample())
        if self.lost is not None:
            self.tick = end
        return out
