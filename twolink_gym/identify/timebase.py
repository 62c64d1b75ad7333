"""The base scenario at the log's control period, and what identify says about the log's
segments.

A rig log's period is the rig's, not the base scenario's: a 500 Hz rig logs every 2 ms (as its
clock counts them) while ``paper`` runs at 800 Hz. :func:`scenario_at_log_period` gives the
base scenario the log's period, rounded to the simulator's whole microseconds (the log's
estimate, :attr:`twolink_gym.logtime.LogConditioning.period`, else its median step), so that
the fit, the replays and the fitted ``scenario.toml`` run at the rig's rate; the difference
left, the clock's drift (tens of ppm), is below what the fit can see (it scales the inertia by
twice that).
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError
from ..riglog import RigLog
from ..scenarios import Scenario

__all__ = ["log_period_us", "scenario_at_log_period", "segment_notes", "grid_ticks",
           "MIN_PLANT_STEP_US"]

MIN_PLANT_STEP_US = 10
"""The finest plant step [us] :func:`scenario_at_log_period` picks to fit a period in."""


def log_period_us(log: RigLog) -> int:
    """The log's control period [us], rounded to whole microseconds: its estimated period when
    it was read (``log.conditioning``), else the median step of ``t``."""
    period = log.conditioning.period if log.conditioning is not None else log.dt
    return max(int(round(period * 1e6)), 1)


def scenario_at_log_period(base: Scenario, log: RigLog, name: str = "LOG") -> Scenario:
    """``base`` with ``timing.control_period_us`` the log's (:func:`log_period_us`); ``base``
    itself when they agree. The plant step becomes the largest common divisor of the base's
    step, the control and the sensor periods when the base's does not divide the new period;
    a period that leaves a step under :data:`MIN_PLANT_STEP_US` is refused
    (:class:`~twolink_gym.errors.InputError` naming ``name``)."""
    period_us = log_period_us(log)
    if period_us == base.timing.control_period_us:
        return base
    step = base.plant_step_us
    timing: dict[str, int | None] = {"control_period_us": period_us}
    if period_us % step:
        new = math.gcd(step, period_us)
        if base.sensing.mode == "hall":
            new = math.gcd(new, base.sensing.period_us)
        if new < MIN_PLANT_STEP_US:
            raise InputError(f"{name}: its control period {period_us} us shares no plant step of "
                             f"at least {MIN_PLANT_STEP_US} us with the base scenario "
                             f"'{base.name}' (plant step {step} us): give a base scenario whose "
                             "timing fits the rig (--scenario FILE.toml)")
        timing["plant_step_us"] = new
    return base.replace(timing=timing)


def segment_notes(log: RigLog) -> list[str]:
    """What identify tells the user about the log's segments: with several, that it fits the
    longest (the others unused)."""
    parts = log.segments()
    if len(parts) < 2:
        return []
    return [f"the log has {len(parts)} segments between gaps; identify fits the longest "
            f"({len(log)} rows, t = {log.t[0]:.4g} to {log.t[-1]:.4g} s) and leaves the others "
            "unused (report.md lists them)"]


def grid_ticks(t: np.ndarray, base: Scenario) -> np.ndarray:
    """The simulator's tick [``plant_step_us``] of each row of a log on a uniform grid ``t``
    (n,) [s]: the first row's instant rounded to a tick, then one control period per row (the
    row index counted at the log's own step, so a clock drift of the log does not move rows off
    the tick grid). Returns (n,) int64."""
    t = np.asarray(t, dtype=np.float64)
    step = base.plant_step_us
    if t.size == 0:
        return np.zeros(0, dtype=np.int64)
    own = float(np.median(np.diff(t))) if t.size > 1 else base.control_period
    rows = np.rint((t - t[0]) / own).astype(np.int64)
    first = int(np.rint(t[0] / (step * 1e-6)))
    return first + rows * (base.timing.control_period_us // step)
