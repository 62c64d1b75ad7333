r"""Refine a rig calibration by simulation: multiple shooting over short windows of a log.

The linear fit (:mod:`twolink_gym.identify.fit`) matches torques through differentiated,
Hall-quantised angles; this step matches the *angles themselves*. The log is cut into windows
of ``window_s`` seconds. Each window is one arm of a single
:class:`~twolink_gym.rollout.BatchSimulator`, started from the state measured at the window's
first row and driven open loop by the logged torques: the ``passive`` controller (zero torque)
plus ``set_residual(tau_k)`` at every control step, held over the step as the rig held it. The
logged torque is the one after the limit, so it passes the kernel's limit unchanged. All
windows -- and, for the Jacobian, every parameter perturbation of every window -- step together
(``(1 + n_params) x n_windows`` arms), so one evaluation of the whole log costs about one
simulated run of it.

The start state of a window is a local cubic fit to the logged angles around its first row
(half-width ``smooth_s``; a zero-phase smoother, since the angles are quantised): its value is
the angle [rad], its slope the velocity [rad/s]. The arm's angles are measured from the upward
vertical, so the open-loop arm is unstable and an error in that start grows along the window.
With ``fit_start=True`` (default) each window's start state (q1, q2, dq1, dq2) is therefore
fitted too, as an offset from the smoothed estimate -- multiple shooting proper: 4 extra
unknowns per window, whose Jacobian columns are 4 more blocks of arms (each block perturbs the
one start coordinate of every window at once, since a window's start moves only its own
residuals), so ``(1 + n_params + 4) x n_windows`` arms per Jacobian.

The residual is the simulated angle minus the logged angle, at every row of every window. The
simulated angle is taken *unquantised*: quantising it too would make the cost piecewise
constant in the parameters (zero finite-difference gradient almost everywhere), while the
rounding error of the logged angle, ``quantize(q) - q``, lies in [-res/2, res/2] with zero mean
on a moving arm and does not depend on the parameters -- it is noise, not bias. What does bias
the fit is *when* the angle was sampled: a logged row holds the latest Hall sample at or before
its control instant (1 ms sensing under 1.25 ms control: 0 to 0.75 ms old). The simulated angle
is therefore compared at the sample instant, ``q(t_k) - lag_k dq(t_k)`` (``sample_lag``;
default: from the base scenario's sensing and control periods on the simulator's tick grid).

Windows are left out, with the reason reported, when a logged torque sits on the torque limit
(the torque the rig applied there is not known to be the logged one), when a row is missing
(non-finite), or when the simulated arm is lost at the starting parameters; a window lost
during the search costs a fixed penalty per row (so the trust region shrinks) and is reported
if it is still lost at the solution.

**The loop delay.** A rig's torque reaches its arm ``D`` after it was commanded (the scenario's
``[timing] delay_us``). The replay models it by shifting time rather than the torque: the
plant is time-invariant, so the arm driven by the commands delayed by ``D`` is the arm driven by
the commands themselves, seen ``D`` later. A window replays the torques of the rows ``c`` before
its own (``c`` whole control periods, ``round(D / T)``; a log's windows start at its row
``c``, so no torque from before the log is needed: what the rig applied then is not in the
log), each on its own control step as the rig held it, and compares its simulated
angle at the sim instant ``s_r + cT - D - lag_k`` with the angle logged at row ``k = k_0 + r``
(second-order Taylor from the control instant ``s_r``, the acceleration from the simulated
speeds: an offset of at most about one control period). The kernel itself then runs without a
delay, so a window needs no torque from before its start and the fraction of a control period
costs nothing. ``D`` may be searched (:data:`DELAY`, in seconds, continuous) like any other
parameter; it is off (today's replay exactly) when it is zero and not searched.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

from ..errors import InputError
from ..riglog import RigLog
from ..rollout import BatchSimulator
from ..scenarios import Scenario, Uncertainty
from .fit import LinearFit, log_arrays
from .regressor import PARAM_NAMES
from .timebase import grid_ticks

__all__ = ["PARAM_NAMES", "Refinement", "refine", "predict", "scenario_params",
           "with_params", "sample_lags", "shoot", "Shot", "ParamSpace", "TorqueTerm", "DELAY",
           "replay_delay", "delay_shift", "replay_error"]

DELAY = "loop_delay"
"""The name of the loop delay [s] among a :class:`ParamSpace`'s parameters (module docstring:
searched like the others when named; not a plant parameter)."""

_SCALE_FLOOR = {"rotor_inertia": 0.05, "viscous": 0.05, "coulomb": 0.5, "payload": 0.1}
"""Smallest scale of each parameter kind in the search [its unit]: near-zero start values
still get steps of a useful size."""

_START_SCALE = (1e-3, 1e-3, 1e-2, 1e-2)
"""Scale of the start-state offsets in the search: q1, q2 [rad], dq1, dq2 [rad/s]."""

_LOST_PENALTY = 1.0
"""Residual [rad] of a row a lost (diverged) window did not reach during the search."""


# --- parameters <-> scenario -------------------------------------------------------------------


def _pair(v: Any) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (2,)).copy()


def scenario_params(scenario: Scenario) -> dict[str, float]:
    """The values of :data:`PARAM_NAMES` in ``scenario``: rotor inertia [kg m^2], viscous
    [N m s/rad] and Coulomb [N m] friction per joint, and the tip payload [kg]."""
    a = scenario.actuator
    j, b, c = _pair(a.rotor_inertia), _pair(a.viscous), _pair(a.coulomb)
    return {"rotor_inertia_1": j[0], "rotor_inertia_2": j[1], "viscous_1": b[0],
            "viscous_2": b[1], "coulomb_1": c[0], "coulomb_2": c[1],
            "payload": float(scenario.payload)}


def with_params(base: Scenario, values: Mapping[str, float]) -> Scenario:
    """``base`` with the parameters named in ``values`` (keys of :data:`PARAM_NAMES`) set."""
    bad = set(values) - set(PARAM_NAMES)
    if bad:
        raise InputError(f"unknown parameter(s) {sorted(bad)}; known: {list(PARAM_NAMES)}")
    p = scenario_params(base)
    p.update({k: float(v) for k, v in values.items()})
    act = {"rotor_inertia": (p["rotor_inertia_1"], p["rotor_inertia_2"]),
           "viscous": (p["viscous_1"], p["viscous_2"]),
           "coulomb": (p["coulomb_1"], p["coulomb_2"])}
    return base.replace(actuator=act, payload=p["payload"])


def _start_values(base: Scenario, start: Any) -> dict[str, float]:
    """Parameter values from ``start``: a Scenario, a dict, or an object with ``names`` and
    ``theta`` (a linear fit); names not given keep ``base``'s values."""
    out = scenario_params(base)
    if isinstance(start, Scenario):
        out.update(scenario_params(start))
    elif isinstance(start, Mapping):
        bad = set(start) - set(PARAM_NAMES)
        if bad:
            raise InputError(f"start: unknown parameter(s) {sorted(bad)}; known: "
                             f"{list(PARAM_NAMES)}")
        out.update({k: float(v) for k, v in start.items()})
    elif hasattr(start, "names") and hasattr(start, "theta"):
        names, theta = list(start.names), np.asarray(start.theta, dtype=np.float64)
        if len(names) != theta.size:
            raise InputError("start: names and theta differ in length")
        return _start_values(base, dict(zip(names, theta.tolist(), strict=True)))
    elif start is not None:
        raise InputError(f"start must be a Scenario, a dict of parameters or a fit with names "
                         f"and theta, got {type(start).__name__}")
    for k, v in out.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise InputError(f"start: {k} must be finite and >= 0, got {v!r}")
    return out


def _scale(name: str, value: float) -> float:
    kind = name.rsplit("_", 1)[0] if name != "payload" else "payload"
    return max(abs(value), _SCALE_FLOOR[kind])


# --- the log -----------------------------------------------------------------------------------


def _check_period(t: np.ndarray, base: Scenario) -> float:
    """The log's period [s]: its median step, which must be ``base``'s control period to the
    half microsecond (the simulator's tick; a rig clock's drift of tens of ppm is below it)."""
    dt = float(np.median(np.diff(t)))
    if not abs(dt - base.control_period) <= 0.5e-6 + 1e-9 * base.control_period:
        raise InputError(f"log: its period {dt:g} s is not the base scenario's control period "
                         f"{base.control_period:g} s")
    return dt


def sample_lags(t: np.ndarray, base: Scenario) -> np.ndarray:
    """Age [s] of the Hall sample a logged row holds: ``t_k`` minus the latest sensing instant at
    or before it, on the simulator's tick grid (sensing and control clocks aligned at t = 0;
    rows on the tick grid as :func:`~twolink_gym.identify.timebase.grid_ticks` puts them).

    Zero everywhere for exact sensing. ``t`` (n,) [s]; returns (n,).
    """
    if base.sensing.mode != "hall":
        return np.zeros(np.shape(t))
    step = base.plant_step_us
    n_sens = base.sensing.period_us // step
    return (grid_ticks(t, base) % n_sens) * step * 1e-6


def _start_state(t: np.ndarray, q: np.ndarray, ts: np.ndarray, k0: int,
                 half: int, at: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Angle [rad] and velocity [rad/s] at ``t[k0] + at`` [s] from a cubic fitted to the logged
    angles of rows ``k0 - half .. k0 + half`` at their sample instants ``ts``."""
    lo, hi = max(0, k0 - half), min(t.size, k0 + half + 1)
    x = ts[lo:hi] - t[k0]
    y = q[lo:hi]
    ok = np.all(np.isfinite(y), axis=1)
    x, y = x[ok], y[ok]
    deg = min(3, x.size - 1)
    scale = max(float(np.max(np.abs(x))), 1e-9)
    a = np.vander(x / scale, deg + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    if at == 0.0:
        return coef[0], coef[1] / scale
    x0 = at / scale
    powers = x0 ** np.arange(deg + 1)
    slope = np.arange(1, deg + 1) * x0 ** np.arange(deg)
    return powers @ coef, (slope @ coef[1:]) / scale


@dataclass(frozen=True)
class _Windows:
    starts: np.ndarray  # (W,) first row of each used window
    m: int  # rows per window
    q0: np.ndarray  # (W, 2) smoothed start angle [rad]
    dq0: np.ndarray  # (W, 2) start velocity [rad/s]
    excluded: tuple[tuple[float, float, str], ...]

    def keep(self, mask: np.ndarray) -> _Windows:
        """The windows where ``mask`` (W,) holds."""
        return _Windows(self.starts[mask], self.m, self.q0[mask], self.dq0[mask], ())


def _cut(t: np.ndarray, q: np.ndarray, tau: np.ndarray, ts: np.ndarray, base: Scenario,
         window_s: float | None, smooth_s: float, dt: float,
         exclude_saturated: bool, at: float = 0.0, first: int = 0) -> _Windows:
    """The windows of a log from its row ``first`` on, each ``window_s`` [s] (None: the rest
    of the log), with their start states at ``t[k0] + at`` (and those left out)."""
    n = t.size
    m = n - first if window_s is None else int(round(window_s / dt))
    if m < 4 or m > n:
        raise InputError(f"window_s must cover 4 rows to the whole log ({4 * dt:g} to "
                         f"{n * dt:g} s), got {window_s!r}")
    half = max(3, int(round(smooth_s / dt)))
    lim = base.torque_limit
    starts, q0, dq0, excluded = [], [], [], []
    for k0 in range(first, n - m + 1, m):
        rows = slice(k0, k0 + m)
        span = (float(t[k0]), float(t[k0 + m - 1] + dt))
        if not (np.all(np.isfinite(q[rows])) and np.all(np.isfinite(tau[rows]))):
            excluded.append((*span, "a row is missing (non-finite angle or torque)"))
            continue
        if exclude_saturated:
            sat = np.abs(tau[k0:k0 + m - 1]) >= lim * (1.0 - 1e-9)
            if sat.any():
                k, j = np.argwhere(sat)[0]
                excluded.append((*span, f"torque on the limit (joint {j + 1} at "
                                        f"t = {t[k0 + k]:.4f} s)"))
                continue
        a, v = _start_state(t, q, ts, k0, half, at)
        starts.append(k0)
        q0.append(a)
        dq0.append(v)
    if not starts:
        raise InputError("log: no window is usable: " + "; ".join(r for *_, r in excluded))
    return _Windows(np.array(starts), m, np.array(q0), np.array(dq0), tuple(excluded))


# --- the batched replay ------------------------------------------------------------------------


class _Replay:
    """The windows of a log replayed as arms of one BatchSimulator, in blocks of W arms.

    Block ``b`` of arms ``b W .. (b + 1) W - 1`` replays every window with its own plant
    parameters and start state; :meth:`run` steps all blocks together and returns the angles
    at the sample instants (n_blocks, W, m, 2), NaN past a lost arm's last step.
    """

    def __init__(self, base: Scenario, win: _Windows, tau: np.ndarray, lags: np.ndarray,
                 n_blocks: int, row_of: Callable[[Scenario, np.ndarray], np.ndarray]
                 | None = None, names: Sequence[str] = PARAM_NAMES,
                 max_speed: float | None = None, delay: float | None = None,
                 shift: int = 0) -> None:
        # a replay follows the logged torque, not a reference: no tracking bound; an arm is lost
        # beyond max_speed (lost_speed: well above what the log shows, so a real arm swinging
        # faster than the paper's motor allows is replayed, and one spinning off is not)
        limits = {"max_error": math.inf}
        if max_speed is not None:
            limits["max_speed"] = max_speed
        # the delay is the replay's (module docstring), not the kernel's
        self.base = base.replace(limits=limits, uncertainty=Uncertainty(),
                                 timing={"delay_us": 0})
        self.win = win
        self.n_blocks = n_blocks
        self.names = tuple(names)
        self.plant_names = tuple(n for n in self.names if n != DELAY)
        self.row_of = row_of
        self.delay = replay_delay(base) if delay is None else float(delay)
        self.delayed = DELAY in self.names or self.delay != 0.0
        self.shift = int(shift) if self.delayed else 0
        self.dt = base.control_period
        w, m = win.starts.size, win.m
        idx = win.starts[:, None] + np.arange(m)[None, :]
        idx_tau = idx - self.shift  # the torques of the rows c before (windows start at c)
        self.tau = np.ascontiguousarray(np.tile(tau[idx_tau], (n_blocks, 1, 1)))  # (B W, m, 2)
        self.lag = lags[idx][None, :, :, None]  # (1, W, m, 1)
        # serial: one kernel call per control step is too short to amortise waking threads,
        # and on a busy machine a parallel step waits for its slowest thread
        self.sim = BatchSimulator("passive", self.base, n_arms=n_blocks * w, parallel=False)
        self._rows: dict[tuple[float, ...], np.ndarray] = {}
        self.n_sims = 0

    def _plant_row(self, values: Mapping[str, float]) -> np.ndarray:
        """The kernel's plant row of the base with ``values``, as ``set_world`` would set it
        (or as ``row_of`` makes it)."""
        key = tuple(float(values[k]) for k in self.plant_names)
        row = self._rows.get(key)
        if row is None:
            if len(self._rows) > 256:
                self._rows.clear()
            if self.row_of is None:
                row = with_params(self.base, {k: values[k] for k in self.plant_names}
                                  ).plant_row()
            else:
                row = self.row_of(self.base, np.array(key))
            self._rows[key] = row
        return row

    def run(self, block_values: Sequence[Mapping[str, float]], q0: np.ndarray,
            dq0: np.ndarray) -> np.ndarray:
        """Replay with parameters ``block_values[b]`` and start states ``q0``, ``dq0``
        (n_blocks, W, 2) [rad, rad/s]; returns the angles at the sample instants."""
        sim, w, m = self.sim, self.win.starts.size, self.win.m
        nb = len(block_values)
        assert nb == self.n_blocks
        for b, vals in enumerate(block_values):
            sim.plant[b * w:(b + 1) * w] = self._plant_row(vals)
        sim.reset(q0.reshape(-1, 2), dq0.reshape(-1, 2))
        out = np.empty((nb * w, m, 4))
        out[:, 0] = sim.x[:, 0:4]
        for k in range(m - 1):
            sim.set_residual(self.tau[:, k])
            sim.step(1, record=False)
            out[:, k + 1] = sim.x[:, 0:4]
            lost = sim.diverged  # a lost arm stays lost: its later rows are NaN too
            if lost.any():
                out[lost, k + 1] = np.nan
        self.n_sims += 1
        arms = out.reshape(nb, w, m, 4)
        if not self.delayed:
            return arms[..., 0:2] - self.lag * arms[..., 2:4]
        delays = np.array([float(v.get(DELAY, self.delay)) for v in block_values])
        off = self.shift * self.dt - delays[:, None, None, None] - self.lag  # (nb, W, m, 1)
        dq = arms[..., 2:4]
        ddq = np.gradient(dq, self.dt, axis=2)
        return arms[..., 0:2] + off * dq + 0.5 * off * off * ddq


LOST_SPEED_FACTOR = 5.0
"""A replayed arm faster than this many times the log's peak measured speed (and than the
scenario's ``limits.max_speed``) is lost (:func:`lost_speed`)."""


def lost_speed(q: np.ndarray, dt: float, base: Scenario) -> float:
    """The speed [rad/s] beyond which a replay of the log with angles ``q`` (n, 2) [rad] every
    ``dt`` [s] has lost the arm: :data:`LOST_SPEED_FACTOR` times its peak measured speed, at
    least ``base.limits.max_speed``."""
    step = np.abs(np.diff(np.asarray(q, dtype=np.float64), axis=0))
    peak = float(np.max(step[np.isfinite(step)], initial=0.0)) / dt
    return max(float(base.limits.max_speed), LOST_SPEED_FACTOR * peak)


def _per_joint_rms(r: np.ndarray) -> np.ndarray:
    """RMS over all but the last axis (the joint) of finite entries [rad], shape (2,)."""
    r = r.reshape(-1, 2)
    return np.sqrt(np.nanmean(r * r, axis=0))


def replay_delay(scenario: Scenario) -> float:
    """The loop delay [s] a replay under ``scenario`` applies by default: its
    ``timing.delay_us``."""
    return scenario.timing.delay_us * 1e-6


def delay_shift(delay: float, dt: float) -> int:
    """The whole control periods ``c = round(delay / dt)`` a replay shifts the torques by
    (module docstring); ``delay`` and ``dt`` [s]."""
    return max(int(round(delay / dt)), 0)


# --- the result --------------------------------------------------------------------------------


@dataclass(frozen=True)
class Refinement:
    """The result of :func:`refine`.

    ``names`` the refined parameters (of :data:`PARAM_NAMES`), ``theta`` their values
    [kg m^2, N m s/rad, N m, kg], ``stderr`` their standard errors from the Jacobian at the
    solution (``s^2 (J^T J)^-1``, with the start states' freedom accounted for; the residuals
    are correlated in time, so read it as a lower bound); ``fixed`` the other parameters at the
    values they were held at. ``cost_before`` and ``cost_after`` (2,) are the RMS angle errors
    per joint over the used windows [rad] at the start and at the solution, each with the start
    states as the search had them. ``windows`` the (start, stop) [s] of the windows used,
    ``excluded`` (start, stop, reason) of those left out; ``nfev`` the cost evaluations (each
    one batched replay of every window), ``njev`` the Jacobians, ``seconds`` the wall time
    [s], ``message`` the optimiser's.
    """

    names: tuple[str, ...]
    theta: np.ndarray
    stderr: np.ndarray
    cost_before: np.ndarray
    cost_after: np.ndarray
    windows: tuple[tuple[float, float], ...]
    excluded: tuple[tuple[float, float, str], ...]
    nfev: int
    njev: int
    seconds: float
    fixed: dict[str, float]
    message: str = ""

    @property
    def values(self) -> dict[str, float]:
        """Every parameter of :data:`PARAM_NAMES`: the refined ones and the fixed ones."""
        return {**self.fixed, **dict(zip(self.names, self.theta.tolist(), strict=True))}

    def scenario(self, base: Scenario) -> Scenario:
        """``base`` with the refined (and fixed) parameter values."""
        return with_params(base, self.values)


# --- refine and predict ------------------------------------------------------------------------


@dataclass(frozen=True)
class ParamSpace:
    """What :func:`shoot` searches: parameter ``names``, their start ``values`` (p,), ``scale``
    (p,) (the search works in units of it), ``lower`` bounds (p,), and ``row_of(scenario,
    values)``, the kernel's plant row of ``scenario`` with ``values`` (None: the actuator and
    payload parameters of :data:`PARAM_NAMES` through :func:`with_params`; it is given the
    values of the names other than :data:`DELAY`). ``delay`` [s]: the loop delay of the replay
    when :data:`DELAY` is not among ``names`` (None: the scenario's ``timing.delay_us``);
    named, it is searched from its start value like the others (module docstring)."""

    names: tuple[str, ...]
    values: np.ndarray
    scale: np.ndarray
    lower: np.ndarray
    row_of: Callable[[Scenario, np.ndarray], np.ndarray] | None = None
    delay: float | None = None

    def start_delay(self, scenario: Scenario) -> float:
        """The loop delay [s] at the start values (module docstring)."""
        if DELAY in self.names:
            return float(self.values[self.names.index(DELAY)])
        return replay_delay(scenario) if self.delay is None else float(self.delay)


@dataclass(frozen=True)
class TorqueTerm:
    r"""A linear term added to the output error: the residual ``weight * (A theta - b)`` (rows
    of a torque least squares, ``A`` (n, p) in the parameter order of the search, ``b`` (n,)),
    so that the criterion is :math:`\|r_{sim}\|^2 + \|w (A\theta - b)\|^2`."""

    A: np.ndarray
    b: np.ndarray
    weight: float


@dataclass(frozen=True)
class _Data:
    """The windows of the logs that share one control period, the logs laid end to end (no
    window crosses from one log into the next)."""

    scenario: Scenario
    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    lags: np.ndarray
    win: _Windows
    log_of_window: np.ndarray
    dt: float
    shift: int = 0


def _as_logs(log: Any) -> list[Any]:
    if isinstance(log, (list, tuple)):
        if not log:
            raise InputError("log: give at least one log")
        return list(log)
    return [log]


def _datasets(logs: Sequence[Any], base: Scenario, window_s: float, smooth_s: float,
              sample_lag: Any, exclude_saturated: bool, match_period: bool,
              delay: float = 0.0, first: int | None = None
              ) -> tuple[list[_Data], list[tuple[float, float, str]]]:
    """Cut every log into windows and group them by control period (step 1 of
    :func:`shoot`); returns the groups and the windows left out, (start, stop, reason).
    ``delay`` [s]: the loop delay at the start values (the torque shift and the start
    states' instant, module docstring); ``first``: the row the windows start from (None: the
    delay's whole control periods, the fewest possible)."""
    groups: dict[int, list[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                 _Windows]]] = {}
    excluded: list[tuple[float, float, str]] = []
    scen_of: dict[int, Scenario] = {}
    for i, lg in enumerate(logs):
        t, q, tau = log_arrays(lg)
        if match_period:
            dt = _check_period(t, base)
            scen = base
        else:
            dt = float(np.median(np.diff(t)))
            scen = _with_period(base, dt)
        key = scen.timing.control_period_us
        scen_of[key] = scen
        lags = _lags(t, scen, sample_lag if len(logs) == 1 else None)
        c = delay_shift(delay, dt)
        win = _cut(t, q, tau, t - lags, scen, window_s, smooth_s, dt, exclude_saturated,
                   delay - c * dt, c if first is None else max(first, c))
        excluded += [(a, b, f"log {i + 1}: {why}" if len(logs) > 1 else why)
                     for a, b, why in win.excluded]
        groups.setdefault(key, []).append((i, t, q, tau, lags, win))
    out = []
    for key, items in groups.items():
        off, starts, q0, dq0, owner = 0, [], [], [], []
        for _i, t, _q, _tau, _lg, win in items:
            starts.append(win.starts + off)
            q0.append(win.q0)
            dq0.append(win.dq0)
            owner.append(np.full(win.starts.size, _i))
            off += t.size
        m = items[0][5].m
        win = _Windows(np.concatenate(starts), m, np.concatenate(q0), np.concatenate(dq0), ())
        dt_g = scen_of[key].control_period
        out.append(_Data(scen_of[key], np.concatenate([it[1] for it in items]),
                         np.concatenate([it[2] for it in items]),
                         np.concatenate([it[3] for it in items]),
                         np.concatenate([it[4] for it in items]), win, np.concatenate(owner),
                         dt_g, delay_shift(delay, dt_g)))
    return out, excluded


def _with_period(base: Scenario, dt: float) -> Scenario:
    """``base`` with the control period ``dt`` [s] (rounded to whole microseconds) and, where
    ``base``'s plant step does not divide it, the largest step below it that does."""
    us = int(round(dt * 1e6))
    if us == base.timing.control_period_us:
        return base
    step = base.plant_step_us
    if us % step:
        step = max(d for d in range(1, step + 1) if us % d == 0)
    return base.replace(timing={"control_period_us": us, "plant_step_us": step})


def _drop_lost(data: list[_Data], space: ParamSpace,
               excluded: list[tuple[float, float, str]]) -> list[_Data]:
    """The groups without the windows whose simulated arm is lost at the start values (step
    2 of :func:`shoot`)."""
    out = []
    vals = dict(zip(space.names, space.values.tolist(), strict=True))
    for d in data:
        probe = _Replay(d.scenario, d.win, d.tau, d.lags, 1, space.row_of, space.names,
                        lost_speed(d.q, d.dt, d.scenario), space.delay, d.shift)
        sim0 = probe.run([vals], d.win.q0[None], d.win.dq0[None])[0]
        lost = ~np.all(np.isfinite(sim0), axis=(1, 2))
        for w in np.flatnonzero(lost):
            kw = int(d.win.starts[w])
            excluded.append((float(d.t[kw]), float(d.t[kw + d.win.m - 1] + d.dt),
                             "the simulated arm is lost at the start values"))
        keep = ~lost
        if keep.any():
            out.append(_Data(d.scenario, d.t, d.q, d.tau, d.lags, d.win.keep(keep),
                             d.log_of_window[keep], d.dt, d.shift))
    if not out:
        raise InputError("log: the simulated arm is lost in every window at the start values")
    return out


class _Shooting:
    """The multiple-shooting least squares (step 3 of :func:`shoot`): :meth:`residual` and
    :meth:`jacobian` of the scaled parameters ``z`` (values = z * scale), the start states
    eliminated by variable projection, window by window (Gauss-Newton steps on them, warm
    started from the best point so far). ``sim_weight`` multiplies the angle residual;
    ``torque`` adds a linear term.

    The start states are converged to ``inner_tol`` (in units of ``_START_SCALE``) within
    ``inner_iter`` steps: the projected residual then hardly depends on where the steps were
    warm started, so it is a function of ``z`` that the trust region can rely on. (At 4 steps
    and 1e-2 it was not: two 4 s logs that each refine well stopped, together, at the least
    squares' values after 48 evaluations.)"""

    inner_iter = 6
    inner_tol = 1e-3  # Gauss-Newton steps on the starts; tol in scaled units

    def __init__(self, data: list[_Data], space: ParamSpace, *, fit_start: bool,
                 rel_step: float, sim_weight: float = 1.0,
                 torque: TorqueTerm | None = None) -> None:
        self.data, self.space = data, space
        self.fit_start, self.rel_step = fit_start, rel_step
        self.sim_weight, self.torque = float(sim_weight), torque
        self.p = len(space.names)
        self.n_start = 4 if fit_start else 0
        self.fun_sim = [_Replay(d.scenario, d.win, d.tau, d.lags, 1 + self.n_start,
                                space.row_of, space.names, lost_speed(d.q, d.dt, d.scenario),
                                space.delay, d.shift)
                        for d in data]
        self.jac_sim = [_Replay(d.scenario, d.win, d.tau, d.lags, self.p, space.row_of,
                                space.names, lost_speed(d.q, d.dt, d.scenario), space.delay,
                                d.shift) for d in data]
        self.q_log = [d.q[d.win.starts[:, None] + np.arange(d.win.m)[None, :]] for d in data]
        self.offsets = [np.zeros((d.win.starts.size, 4)) for d in data]
        self.best_cost = np.inf
        self._key: bytes | None = None
        self.r = np.zeros(0)
        self.raw: list[np.ndarray] = []
        self.lost: list[np.ndarray] = []
        self.proj: list[_Projector | None] = []
        self.starts: list[tuple[np.ndarray, np.ndarray]] = []

    @property
    def n_sims(self) -> int:
        """Batched replays of every window for the cost."""
        return max(r.n_sims for r in self.fun_sim)

    @property
    def n_jac(self) -> int:
        """Batched replays of every window for the Jacobian."""
        return max(r.n_sims for r in self.jac_sim)

    def values_of(self, z: np.ndarray) -> dict[str, float]:
        """Parameter name -> value at ``z``."""
        return {k: float(v) for k, v in zip(self.space.names, z * self.space.scale,
                                            strict=True)}

    def _sim_residual(self, g: int, sim_q: np.ndarray) -> np.ndarray:
        r = sim_q - self.q_log[g]
        return np.where(np.isfinite(r), r, _LOST_PENALTY).reshape(r.shape[0], -1)

    def _group(self, g: int, vals: dict[str, float]) -> tuple[np.ndarray, np.ndarray,
                                                              np.ndarray, Any, Any, np.ndarray]:
        """One group's projected residual, raw residual, lost windows, projector, starts and
        start offsets at ``vals``."""
        d, rep, step_ = self.data[g], self.fun_sim[g], self.rel_step
        off = self.offsets[g].copy()
        sscale = np.array(_START_SCALE)
        for it in range(self.inner_iter if self.fit_start else 1):
            a0, v0 = d.win.q0 + off[:, :2], d.win.dq0 + off[:, 2:]
            qa = np.repeat(a0[None], 1 + self.n_start, axis=0)
            va = np.repeat(v0[None], 1 + self.n_start, axis=0)
            for c in range(self.n_start):
                (qa if c < 2 else va)[1 + c, :, c % 2] += step_ * sscale[c]
            out = rep.run([vals] * (1 + self.n_start), qa, va)
            r0 = raw = self._sim_residual(g, out[0])
            lost = ~np.all(np.isfinite(out[0]), axis=(1, 2))
            proj = None
            if not self.fit_start:
                break
            # variable projection: the start states take their best values for these
            # parameters, window by window (Gauss-Newton); the residual is what is left
            bmat = np.stack([(self._sim_residual(g, out[1 + c]) - r0) / step_
                             for c in range(4)], axis=2)  # (W, 2m, 4) per scaled offset
            proj = _Projector(bmat)
            step = proj.solve(r0)
            r0 = proj.project(r0)
            if np.max(np.abs(step)) < self.inner_tol or it == self.inner_iter - 1:
                break
            off += step * sscale
        return r0, raw, lost, proj, (a0, v0), off

    def residual(self, z: np.ndarray) -> np.ndarray:
        """The criterion's residual vector at ``z`` (cached for the last ``z``)."""
        key = z.tobytes()
        if self._key == key:
            return self.r
        vals = self.values_of(z)
        parts, raws, losts, projs, starts, offs = [], [], [], [], [], []
        for g in range(len(self.data)):
            r0, raw, lost, proj, st, off = self._group(g, vals)
            parts.append(self.sim_weight * r0.ravel())
            raws.append(raw)
            losts.append(lost)
            projs.append(proj)
            starts.append(st)
            offs.append(off)
        if self.torque is not None:
            tq = self.torque
            parts.append(tq.weight * (tq.A @ (z * self.space.scale) - tq.b))
        r = np.concatenate(parts)
        cost = float(r @ r)
        if cost < self.best_cost:
            self.best_cost, self.offsets = cost, offs
        self._key, self.r, self.raw, self.lost = key, r, raws, losts
        self.proj, self.starts = projs, starts
        return r

    def sim_rms(self, z: np.ndarray, n_logs: int) -> tuple[np.ndarray, np.ndarray]:
        """RMS angle error per joint [rad] over the windows not lost at ``z`` (the projected
        residual, i.e. with the fitted start states), overall (2,) and per log (n_logs, 2)."""
        self.residual(z)
        r_all, per_log = [], np.full((n_logs, 2), np.nan)
        chunks: dict[int, list[np.ndarray]] = {}
        off = 0
        for g, d in enumerate(self.data):
            nw, m = d.win.starts.size, d.win.m
            rg = (self.r[off:off + nw * m * 2] / self.sim_weight).reshape(nw, m, 2)
            off += nw * m * 2
            ok = ~self.lost[g]
            r_all.append(rg[ok].reshape(-1, 2))
            for i in np.unique(d.log_of_window[ok]):
                chunks.setdefault(int(i), []).append(
                    rg[ok & (d.log_of_window == i)].reshape(-1, 2))
        for i, c in chunks.items():
            per_log[i] = _per_joint_rms(np.concatenate(c))
        return _per_joint_rms(np.concatenate(r_all)), per_log

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """d residual / d z by forward differences, every parameter a block of arms (Kaufman's
        Jacobian of the projected residual)."""
        self.residual(z)
        vals = self.values_of(z)
        scale = self.space.scale
        steps = self.rel_step * np.maximum(1.0, np.abs(z))
        blocks = [{**vals, k: vals[k] + steps[j] * scale[j]}
                  for j, k in enumerate(self.space.names)]
        parts = []
        for g in range(len(self.data)):
            a0, v0 = self.starts[g]
            out = self.jac_sim[g].run(blocks, np.repeat(a0[None], self.p, axis=0),
                                      np.repeat(v0[None], self.p, axis=0))
            ref = self.raw[g]
            cols = np.stack([(self._sim_residual(g, out[j]) - ref) / steps[j]
                             for j in range(self.p)], axis=2)
            proj = self.proj[g]
            if proj is not None:
                cols = proj.project(cols)
            parts.append(self.sim_weight * cols.reshape(-1, self.p))
        if self.torque is not None:
            parts.append(self.torque.weight * self.torque.A * scale[None, :])
        return np.concatenate(parts)

    def reweight(self, sim_weight: float) -> None:
        """Set the angle residual's weight (and forget the cached evaluation)."""
        self.sim_weight = float(sim_weight)
        self._key = None
        self.best_cost = np.inf

    @property
    def n_nuisance(self) -> int:
        """Start-state unknowns eliminated."""
        return sum(d.win.starts.size for d in self.data) * self.n_start


@dataclass(frozen=True)
class Shot:
    """What :func:`shoot` found: ``values`` (p,) at the solution, ``stderr`` (p,), the RMS angle
    error per joint [rad] ``cost_before`` / ``cost_after`` (2,) and per log ``per_log_before`` /
    ``per_log_after`` (n_logs, 2), the windows used and left out (start, stop[, reason]) [s],
    the replays ``nfev`` / ``njev``, the wall time ``seconds`` and the optimiser's message;
    ``stderr_windows`` (p,) the delete-one-window jackknife standard errors (linearised at the
    solution: a window's rows are strongly correlated in time, which the Jacobian's ``stderr``
    ignores, so this is the one to quote where it is larger; NaN with fewer than 3 windows)."""

    values: np.ndarray
    stderr: np.ndarray
    cost_before: np.ndarray
    cost_after: np.ndarray
    per_log_before: np.ndarray
    per_log_after: np.ndarray
    windows: tuple[tuple[float, float], ...]
    excluded: tuple[tuple[float, float, str], ...]
    nfev: int
    njev: int
    seconds: float
    message: str
    stderr_windows: np.ndarray | None = None


def _window_jackknife(jm: np.ndarray, r: np.ndarray, sizes: Sequence[int]) -> np.ndarray:
    """Delete-one-window jackknife standard errors (scaled unknowns) from the projected
    Jacobian ``jm`` and residual ``r`` at the solution, the first ``sum(sizes)`` rows being
    windows of ``sizes`` rows each (the rest, a torque term, always kept): leaving window
    ``g`` out moves the Gauss-Newton solution by ``(H - H_g)^-1 J_g^T r_g``."""
    p = jm.shape[1]
    if len(sizes) < 3:
        return np.full(p, np.nan)
    h = jm.T @ jm
    moves, start = [], 0
    for size in sizes:
        jg, rg = jm[start:start + size], r[start:start + size]
        start += size
        moves.append(np.linalg.pinv(h - jg.T @ jg) @ (jg.T @ rg))
    d = np.asarray(moves)
    g = d.shape[0]
    return np.sqrt((g - 1) / g * np.sum((d - d.mean(axis=0)) ** 2, axis=0))


def shoot(logs: Sequence[Any], base: Scenario, space: ParamSpace, *, window_s: float = 0.5,
          fit_start: bool = True, smooth_s: float = 0.03, sample_lag: Any = None,
          exclude_saturated: bool = True, max_nfev: int = 30, rel_step: float = 1e-5,
          xtol: float = 1e-6, ftol: float = 1e-6, sim_weight: float | None = None,
          torque: TorqueTerm | None = None, match_period: bool = True,
          auto_weight: bool = False) -> Shot:
    """Multiple shooting over the windows of ``logs`` in the parameters of ``space`` (module
    docstring): 1. cut the windows, 2. leave out those lost at the start, 3. bounded least
    squares (:func:`scipy.optimize.least_squares`, trust region) on :class:`_Shooting`'s
    residual, 4. standard errors and the windows used.

    ``sim_weight`` [1/rad] multiplies the angle residual (None: 1, the residual in rad);
    ``auto_weight`` sets it to ``1 / (sigma_q sqrt(N_q))`` instead, ``sigma_q`` the RMS angle
    error at the start values and ``N_q`` the number of residuals, so that the angle term of
    the criterion starts at 1;
    ``torque`` adds a linear torque term; ``match_period=False`` lets each log keep its own
    control period (grouped; default: every log must have ``base``'s). Other arguments as
    :func:`refine`.
    """
    t_begin = time.perf_counter()
    data, excluded = _datasets(logs, base, window_s, smooth_s, sample_lag, exclude_saturated,
                               match_period, space.start_delay(base))
    data = _drop_lost(data, space, excluded)
    prob = _Shooting(data, space, fit_start=fit_start, rel_step=rel_step,
                     sim_weight=1.0 if sim_weight is None else sim_weight, torque=torque)
    p = len(space.names)
    z0 = space.values / space.scale
    zlo = space.lower / space.scale
    z0 = np.maximum(z0, zlo)
    cost_b, per_b = prob.sim_rms(z0, len(logs))
    if auto_weight:
        n_q = sum(d.win.starts.size * d.win.m * 2 for d in data)
        sigma_q = float(np.sqrt(np.mean(cost_b ** 2))) or 1e-3
        prob.reweight(1.0 / (sigma_q * math.sqrt(n_q)))
    sol = optimize.least_squares(
        prob.residual, z0, jac=prob.jacobian, bounds=(zlo, np.full(p, np.inf)), method="trf",
        x_scale=1.0, max_nfev=max_nfev, xtol=xtol, ftol=ftol, gtol=1e-10)
    cost_a, per_a = prob.sim_rms(sol.x, len(logs))
    r_after = prob.residual(sol.x)
    jm = prob.jacobian(sol.x)
    stderr = _stderr(jm, r_after, p, prob.n_nuisance) * space.scale
    sizes = [d.win.m * 2 for d in data for _ in range(d.win.starts.size)]
    jack = _window_jackknife(jm, r_after, sizes) * space.scale
    used = []
    for g, d in enumerate(data):  # windows still lost at the solution
        for wi, kw0 in enumerate(d.win.starts.tolist()):
            span = (float(d.t[kw0]), float(d.t[kw0 + d.win.m - 1] + d.dt))
            if prob.lost[g][wi]:
                excluded.append((*span, "the simulated arm is lost at the solution"))
            else:
                used.append(span)
    return Shot(values=sol.x * space.scale, stderr=stderr, cost_before=cost_b,
                cost_after=cost_a, per_log_before=per_b, per_log_after=per_a,
                windows=tuple(used), excluded=tuple(sorted(excluded)), nfev=prob.n_sims,
                njev=prob.n_jac, seconds=time.perf_counter() - t_begin, message=str(sol.message),
                stderr_windows=jack)


def replay_error(logs: Sequence[Any], base: Scenario, space: ParamSpace, *,
                 window_s: float = 0.5, smooth_s: float = 0.03, first: int | None = None
                 ) -> float:
    """The RMS angle error [rad] of :func:`shoot`'s criterion at the start values of ``space``
    (each window's start state fitted, every log at its own control period, windows on the
    torque limit left out; a row of a lost window costs ``_LOST_PENALTY``): what one
    evaluation of the refinement's cost says, without a search. ``first``: the row every
    log's windows start from (None: as :func:`shoot`; give the largest delay's whole control
    periods to compare delays on the same windows)."""
    data, _ = _datasets(logs, base, window_s, smooth_s, None, True, False,
                        space.start_delay(base), first)
    prob = _Shooting(data, space, fit_start=True, rel_step=1e-5)
    z0 = np.maximum(space.values / space.scale, space.lower / space.scale)
    r = prob.residual(z0)
    return float(np.sqrt(np.mean(r * r)))


def refine(
    log: RigLog,
    base: Scenario,
    start: Scenario | Mapping[str, float] | LinearFit | None = None,
    *,
    window_s: float = 0.5,
    params: Sequence[str] = PARAM_NAMES,
    fit_start: bool = True,
    smooth_s: float = 0.03,
    sample_lag: float | np.ndarray | None = None,
    exclude_saturated: bool = True,
    max_nfev: int = 30,
    rel_step: float = 1e-5,
    xtol: float = 1e-6,
    ftol: float = 1e-6,
) -> Refinement:
    """Refine ``params`` of ``base`` so that replaying ``log`` matches its measured angles.

    ``log``: a RigLog (``t`` (n,) [s] at the control period of ``base``, ``q`` (n, 2) the
    measured angles [rad], ``tau`` (n, 2) the applied torque [N m]), or a list of them (fitted
    together; no window spans two). ``start``: the starting values (a Scenario, a dict by
    name, or a linear fit with ``names`` and ``theta``; default: ``base``'s). ``window_s`` [s]
    the window length; ``params`` the names refined (the rest stay at their start values);
    ``fit_start`` fits each window's start state too (see the module docstring); ``smooth_s``
    [s] the half-width of the start-state smoother; ``sample_lag`` the age [s] of each row's
    angle sample (a number or (n,); default :func:`sample_lags` of ``base``; one log only);
    ``exclude_saturated`` leaves out windows with a torque on the limit. ``max_nfev``,
    ``rel_step`` (finite-difference step relative to each parameter's scale), ``xtol`` and
    ``ftol`` go to :func:`scipy.optimize.least_squares` (every parameter >= 0). The steps are
    :func:`shoot`'s.
    """
    if not isinstance(base, Scenario):
        raise InputError(f"base must be a Scenario, got {type(base).__name__}")
    params = tuple(params)
    bad = [p for p in params if p not in PARAM_NAMES] or ([] if params else ["(none)"])
    if bad or len(set(params)) != len(params):
        raise InputError(f"params must be distinct names of {list(PARAM_NAMES)}, got "
                         f"{list(params)}")
    values0 = _start_values(base, start)
    fixed = {k: v for k, v in values0.items() if k not in params}

    def row_of(scen: Scenario, values: np.ndarray) -> np.ndarray:
        return with_params(scen, {**fixed, **dict(zip(params, values.tolist(),
                                                      strict=True))}).plant_row()

    space = ParamSpace(names=params, values=np.array([values0[k] for k in params]),
                       scale=np.array([_scale(k, values0[k]) for k in params]),
                       lower=np.zeros(len(params)), row_of=row_of)
    shot = shoot(_as_logs(log), base, space, window_s=window_s, fit_start=fit_start,
                 smooth_s=smooth_s, sample_lag=sample_lag, exclude_saturated=exclude_saturated,
                 max_nfev=max_nfev, rel_step=rel_step, xtol=xtol, ftol=ftol)
    return Refinement(
        names=params, theta=shot.values, stderr=shot.stderr, cost_before=shot.cost_before,
        cost_after=shot.cost_after, windows=shot.windows, excluded=shot.excluded,
        nfev=shot.nfev, njev=shot.njev, seconds=shot.seconds, fixed=fixed,
        message=shot.message)


def _stderr(jm: np.ndarray, r: np.ndarray, p: int, n_nuisance: int) -> np.ndarray:
    """Standard errors of the ``p`` unknowns (scaled) from the projected Jacobian ``jm``: the
    diagonal of ``s^2 (J^T J)^-1``, ``s^2`` the residual variance with the ``n_nuisance``
    eliminated start states counted as fitted."""
    dof = max(1, jm.shape[0] - p - n_nuisance)
    s2 = float(r @ r) / dof
    cov = np.linalg.pinv(jm.T @ jm)
    return np.sqrt(np.clip(np.diag(cov) * s2, 0.0, None))


class _Projector:
    """Least squares on each window's start-state columns ``B_w`` (W, rows, 4): the best
    offsets for a residual and the residual (or Jacobian columns) with them removed."""

    def __init__(self, bmat: np.ndarray) -> None:
        self.b = bmat
        g = np.einsum("wri,wrj->wij", bmat, bmat)
        ridge = 1e-9 * np.trace(g, axis1=1, axis2=2)[:, None, None] / 4 + 1e-30
        self.ginv = np.linalg.inv(g + ridge * np.eye(4))

    def solve(self, r: np.ndarray) -> np.ndarray:
        """Offsets (W, 4) minimising |r_w + B_w x_w| per window; ``r`` (W, rows)."""
        return -np.einsum("wij,wrj,wr->wi", self.ginv, self.b, r)

    def project(self, r: np.ndarray) -> np.ndarray:
        """``r - B (B^T B)^-1 B^T r`` per window; ``r`` (W, rows) or (W, rows, k)."""
        if r.ndim == 2:
            return r + np.einsum("wri,wi->wr", self.b, self.solve(r))
        x = -np.einsum("wij,wrj,wrk->wik", self.ginv, self.b, r)
        return r + np.einsum("wri,wik->wrk", self.b, x)


def _lags(t: np.ndarray, base: Scenario, sample_lag: float | np.ndarray | None) -> np.ndarray:
    if sample_lag is None:
        return sample_lags(t, base)
    lag = np.broadcast_to(np.asarray(sample_lag, dtype=np.float64), t.shape).copy()
    if not np.all(np.isfinite(lag)) or np.any(lag < 0):
        raise InputError("sample_lag must be finite and >= 0 [s]")
    return lag


def predict(log: Any, scenario: Scenario, *, window_s: float | None = None,
            smooth_s: float = 0.03, sample_lag: Any = None, space: ParamSpace | None = None,
            match_period: bool = True) -> np.ndarray:
    """The angles [rad] (n, 2) the simulator predicts for ``log`` under ``scenario``.

    The log is replayed open loop with its torques as :func:`refine` does: in windows of
    ``window_s`` [s], each from the smoothed measured state at its first row, or (None) the
    whole log from its first state. Each value is the simulated angle at the row's sample
    instant (``sample_lag``, as :func:`refine`), unquantised; rows in no window (a tail shorter
    than a window) or after the simulated arm was lost are NaN. Windows with a torque on the
    limit are replayed too. ``space``: simulate its start values through its ``row_of``
    instead of ``scenario``'s own plant row; ``match_period=False`` replays the log at its own
    control period instead of requiring ``scenario``'s.
    """
    if not isinstance(scenario, Scenario):
        raise InputError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    t, q, tau = log_arrays(log)
    if match_period:
        dt = _check_period(t, scenario)
    else:
        dt = float(np.median(np.diff(t)))
        scenario = _with_period(scenario, dt)
    lags = _lags(t, scenario, sample_lag)
    delay = replay_delay(scenario) if space is None else space.start_delay(scenario)
    shift = delay_shift(delay, dt)
    win = _cut(t, q, tau, t - lags, scenario, window_s, smooth_s, dt, False,
               delay - shift * dt, shift)
    if space is None:
        rep = _Replay(scenario, win, tau, lags, 1, max_speed=lost_speed(q, dt, scenario),
                      shift=shift)
        sim = rep.run([scenario_params(scenario)], win.q0[None], win.dq0[None])[0]
    else:
        rep = _Replay(scenario, win, tau, lags, 1, space.row_of, space.names,
                      lost_speed(q, dt, scenario), space.delay, shift)
        vals = dict(zip(space.names, space.values.tolist(), strict=True))
        sim = rep.run([vals], win.q0[None], win.dq0[None])[0]
    out = np.full((t.size, 2), np.nan)
    for w, k0 in enumerate(win.starts):
        out[k0:k0 + win.m] = sim[w]
    return out
