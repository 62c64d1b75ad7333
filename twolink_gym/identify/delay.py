r"""The loop delay of a rig, from its log: the torque as commanded, the motion it causes later.

A rig logs the torque its controller *commanded* at :math:`t_k` (held until :math:`t_{k+1}`);
the drive applies it from :math:`t_k + D` (computation, communication, the drive's update:
the scenario's ``[timing] delay_us``, docs/model.md). ``twolink identify`` (the rigid model)
estimates :math:`D` in two steps (docs/identify.md, "The loop delay"):

1. **A profile** over the candidates :math:`D = 0, T, \dots,` :data:`CANDIDATE_PERIODS`
   :math:`T` (:func:`candidates_us`, :math:`T` the control period): for each, the output error
   of the log's 0.5 s replays (:func:`twolink_gym.identify.refine.replay_error`: the angles
   simulated from the commanded torques delayed by :math:`D`, each window's start state
   fitted) under the least squares' base parameters. The candidate with the smallest RMS
   angle error starts the search; the least squares is then solved again with the torque
   each row's interval received at that delay (:func:`applied_torque`: for :math:`D = cT +
   \beta`, :math:`0 \le \beta < T`, the mean of the held commands over
   :math:`[t_k, t_{k+1})`, :math:`\frac{\beta}{T}\tau_{k-c-1} + (1 - \frac{\beta}{T})
   \tau_{k-c}`, exact for the held torque).
2. **The refinement** (:func:`twolink_gym.identify.rigid.refine_base`) searches :math:`D`
   with the base parameters, continuously, in the same output error (the time-shift model of
   :mod:`twolink_gym.identify.refine`). :math:`D` is then rounded to the base scenario's plant
   step (the simulator's ``delay_us`` is a whole number of them); its standard error (the
   larger of the refinement's Jacobian one and its delete-one-window jackknife, which counts
   the correlation of a window's rows) and the profile say how sure it is. An estimate within
   :data:`SIGNIFICANCE` standard errors of the base scenario's delay is not told apart from
   it: the base's is kept and the parameters are refined again at it.

Why not the least squares' own residual: its regressor's noise (the differentiated Hall
angles) is the noise the controller reacted to, so it correlates with the logged torque and
the residual's minimum moves with the filter's cutoff (measured on a round-trip arm with 0,
5, 10, 15 plant steps of delay: at 8 Hz minima at 0, 3, 9, 12 steps, at 25 Hz always at 0, at
the cutoff the fit chose one control period or more too late); the output error has no such
bias, the angles being its output, not its regressor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import InputError
from ..scenarios import Scenario
from .fit import log_arrays

__all__ = ["CANDIDATE_PERIODS", "SIGNIFICANCE", "DelayEstimate", "DelayedLog", "applied_torque",
           "candidates_us", "check_delay_us", "round_to_step"]

CANDIDATE_PERIODS = 5
"""The profile tries delays of 0 to this many whole control periods."""

SIGNIFICANCE = 2.0
"""An estimated delay closer than this many standard errors to the base scenario's (usually
none) is not told apart from it: the base's is kept and the parameters refined again at it
(the simpler model, where the log cannot tell; measured: on the round-trip arms without a delay
the free estimate reached 0.4 ms on a slow hanging arm, and its parameters then missed the 2 %
they keep at the base's)."""


def applied_torque(tau: np.ndarray, dt: float, delay: float) -> np.ndarray:
    r"""The mean torque [N m] each row's interval :math:`[t_k, t_k + T)` received, when the
    commands ``tau`` (n, 2) [N m], each held for ``dt`` = T [s], arrive ``delay`` = D [s]
    late: with :math:`D = cT + \beta`, :math:`\frac{\beta}{T}\tau_{k-c-1} +
    (1 - \frac{\beta}{T})\tau_{k-c}`; before the first row, its torque (held). ``delay = 0``
    returns ``tau`` itself."""
    tau = np.asarray(tau, dtype=np.float64)
    if delay == 0.0:
        return tau
    if not (math.isfinite(delay) and delay > 0):
        raise InputError(f"delay must be a finite number >= 0 [s], got {delay!r}")
    c = int(math.floor(delay / dt + 1e-9))
    frac = min(max(delay / dt - c, 0.0), 1.0)
    k = np.arange(tau.shape[0])
    older = tau[np.maximum(k - c - 1, 0)]
    newer = tau[np.maximum(k - c, 0)]
    return frac * older + (1.0 - frac) * newer


@dataclass(frozen=True)
class DelayedLog:
    """A log (``t``, ``q``, ``dt`` of ``log``) whose ``tau`` is :func:`applied_torque` of its
    commands for ``delay`` [s]: what the least squares fits."""

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    dt: float

    @classmethod
    def of(cls, log: Any, delay: float) -> Any:
        """``log`` itself for no delay, else its delayed view."""
        if delay == 0.0:
            return log
        t, q, tau = log_arrays(log)
        dt = float(log.dt)
        return cls(t=t, q=q, tau=applied_torque(tau, dt, delay), dt=dt)


def candidates_us(base: Scenario, periods: int = CANDIDATE_PERIODS) -> list[int]:
    """The profile's candidate delays [us]: 0 to ``periods`` whole control periods of
    ``base``."""
    return [k * base.timing.control_period_us for k in range(periods + 1)]


def round_to_step(delay: float, base: Scenario) -> int:
    """``delay`` [s] rounded to a whole number of ``base``'s plant steps, in [us] (>= 0)."""
    step = base.plant_step_us
    return max(int(round(delay * 1e6 / step)), 0) * step


def check_delay_us(value: Any, base: Scenario, name: str = "--delay") -> int:
    """A loop delay given by the user [us]: an integer >= 0, a whole number of ``base``'s plant
    steps (:class:`~twolink_gym.errors.InputError` naming ``name`` otherwise)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
        raise InputError(f"{name} must be a whole number of microseconds >= 0 (or auto), got "
                         f"{value!r}")
    step = base.plant_step_us
    if int(value) % step:
        raise InputError(f"{name} must be a whole number of the base scenario's plant step "
                         f"({step} us), got {value}")
    return int(value)


@dataclass(frozen=True)
class DelayEstimate:
    """What identify found of the loop delay.

    ``delay_us`` the value written into the fitted scenario (a whole number of plant steps);
    ``method``: ``"refined"`` (searched in the refinement), ``"least squares"`` (the profile
    alone, ``--no-refine``) or ``"given"`` (``--delay``); ``seconds`` the continuous estimate
    [s] and ``stderr_s`` its standard error [s] (NaN where not searched); ``plant_step_us`` and
    ``control_period_us`` of the base; ``profile``: candidate [us] -> the RMS angle error [rad]
    of the replays under the least squares' parameters (empty when given); ``kept_base``: the
    estimate was within :data:`SIGNIFICANCE` standard errors of the base's delay, which was
    kept.
    """

    delay_us: int
    method: str
    seconds: float
    stderr_s: float
    plant_step_us: int
    control_period_us: int
    profile: dict[int, float] = field(default_factory=dict)
    kept_base: bool = False

    @property
    def profile_best_us(self) -> int | None:
        """The profile's candidate with the smallest residual [us] (None without a profile)."""
        return min(self.profile, key=lambda k: self.profile[k]) if self.profile else None

    def lines(self) -> list[str]:
        """The estimate in words (report.md, the command's printout)."""
        per = self.delay_us / self.control_period_us
        head = (f"loop delay {self.delay_us} us ({per:.3g} control periods, "
                f"{self.delay_us // self.plant_step_us} plant steps of {self.plant_step_us} us)")
        if self.method == "given":
            return [head + ", as given (--delay)"]
        out = [head]
        if self.method == "refined":
            est = (f"estimated in the refinement: {1e6 * self.seconds:.4g} us +- "
                   f"{1e6 * self.stderr_s:.2g} us (standard error)")
            if self.kept_base:
                out.append(est + f", within {SIGNIFICANCE:g} standard errors of the base "
                           "scenario's: not told apart from it, so the base's is kept (give "
                           "--delay US if you know better)")
            else:
                out.append(est + ", rounded to the plant step")
        else:
            out.append("from the profile alone (--no-refine): resolved to the control period; "
                       "refine to resolve the plant step")
        if self.profile:
            best = self.profile_best_us
            lo = min(self.profile.values())
            rel = ", ".join(f"{k} us {v / lo:.4f}" for k, v in self.profile.items())
            out.append(f"profile (replay RMS angle error under the least squares' parameters, "
                       f"over its minimum {1e3 * lo:.3g} mrad): {rel}; minimum at {best} us")
        return out

    def to_dict(self) -> dict[str, Any]:
        """The fields for fit.json."""
        return {"delay_us": self.delay_us, "method": self.method,
                "estimate_us": 1e6 * self.seconds, "stderr_us": 1e6 * self.stderr_s,
                "plant_step_us": self.plant_step_us,
                "control_period_us": self.control_period_us,
                "profile_us_to_replay_rms_rad": {str(k): v for k, v in self.profile.items()},
                "profile_best_us": self.profile_best_us, "kept_base": self.kept_base,
                "lines": self.lines()}
