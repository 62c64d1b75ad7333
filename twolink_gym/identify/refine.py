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
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import optimize

from ..riglog import RigLog
from ..rollout import BatchSimulator
from ..scenarios import Scenario, Uncertainty
from .fit import LinearFit, log_arrays
from .regressor import PARAM_NAMES
from .timebase import grid_ticks

__all__ = ["PARAM_NAMES", "Refinement", "refine", "predict", "scenario_params",
           "with_params", "sample_lags"]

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
        raise ValueError(f"unknown parameter(s) {sorted(bad)}; known: {list(PARAM_NAMES)}")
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
            raise ValueError(f"start: unknown parameter(s) {sorted(bad)}; known: "
                             f"{list(PARAM_NAMES)}")
        out.update({k: float(v) for k, v in start.items()})
    elif hasattr(start, "names") and hasattr(start, "theta"):
        names, theta = list(start.names), np.asarray(start.theta, dtype=np.float64)
        if len(names) != theta.size:
            raise ValueError("start: names and theta differ in length")
        return _start_values(base, dict(zip(names, theta.tolist(), strict=True)))
    elif start is not None:
        raise ValueError(f"start must be a Scenario, a dict of parameters or a fit with names "
                         f"and theta, got {type(start).__name__}")
    for k, v in out.items():
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"start: {k} must be finite and >= 0, got {v!r}")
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
        raise ValueError(f"log: its period {dt:g} s is not the base scenario's control period "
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
                 half: int) -> tuple[np.ndarray, np.ndarray]:
    """Angle [rad] and velocity [rad/s] at row ``k0`` from a cubic fitted to the logged angles
    of rows ``k0 - half .. k0 + half`` at their sample instants ``ts``."""
    lo, hi = max(0, k0 - half), min(t.size, k0 + half + 1)
    x = ts[lo:hi] - t[k0]
    y = q[lo:hi]
    ok = np.all(np.isfinite(y), axis=1)
    x, y = x[ok], y[ok]
    deg = min(3, x.size - 1)
    scale = max(float(np.max(np.abs(x))), 1e-9)
    a = np.vander(x / scale, deg + 1, increasing=True)
    coef, *_ = np.linalg.lstsq(a, y, rcond=None)
    return coef[0], coef[1] / scale


@dataclass(frozen=True)
class _Windows:
    starts: np.ndarray  # (W,) first row of each used window
    m: int  # rows per window
    q0: np.ndarray  # (W, 2) smoothed start angle [rad]
    dq0: np.ndarray  # (W, 2) start velocity [rad/s]
    excluded: tuple[tuple[float, float, str], ...]


def _cut(t: np.ndarray, q: np.ndarray, tau: np.ndarray, ts: np.ndarray, base: Scenario,
         window_s: float | None, smooth_s: float, dt: float,
         exclude_saturated: bool) -> _Windows:
    n = t.size
    m = n if window_s is None else int(round(window_s / dt))
    if m < 4 or m > n:
        raise ValueError(f"window_s must cover 4 rows to the whole log ({4 * dt:g} to "
                         f"{n * dt:g} s), got {window_s!r}")
    half = max(3, int(round(smooth_s / dt)))
    lim = base.torque_limit
    starts, q0, dq0, excluded = [], [], [], []
    for k0 in range(0, n - m + 1, m):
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
        a, v = _start_state(t, q, ts, k0, half)
        starts.append(k0)
        q0.append(a)
        dq0.append(v)
    if not starts:
        raise ValueError("log: no window is usable: " + "; ".join(r for *_, r in excluded))
    return _Windows(np.array(starts), m, np.array(q0), np.array(dq0), tuple(excluded))


# --- the batched replay ------------------------------------------------------------------------


class _Replay:
    """The windows of a log replayed as arms of one BatchSimulator, in blocks of W arms.

    Block ``b`` of arms ``b W .. (b + 1) W - 1`` replays every window with its own plant
    parameters and start state; :meth:`run` steps all blocks together and returns the angles
    at the sample instants (n_blocks, W, m, 2), NaN past a lost arm's last step.
    """

    def __init__(self, base: Scenario, win: _Windows, tau: np.ndarray, lags: np.ndarray,
                 n_blocks: int) -> None:
        self.base = base.replace(limits={"max_error": math.inf}, uncertainty=Uncertainty())
        self.win = win
        self.n_blocks = n_blocks
        w, m = win.starts.size, win.m
        idx = win.starts[:, None] + np.arange(m)[None, :]
        self.tau = np.ascontiguousarray(np.tile(tau[idx], (n_blocks, 1, 1)))  # (B W, m, 2)
        self.lag = lags[idx][None, :, :, None]  # (1, W, m, 1)
        # serial: one kernel call per control step is too short to amortise waking threads,
        # and on a busy machine a parallel step waits for its slowest thread
        self.sim = BatchSimulator("passive", self.base, n_arms=n_blocks * w, parallel=False)
        self._rows: dict[tuple[float, ...], np.ndarray] = {}
        self.n_sims = 0

    def _plant_row(self, values: Mapping[str, float]) -> np.ndarray:
        """The kernel's plant row of the base with ``values``, as ``set_world`` would set it."""
        key = tuple(float(values[k]) for k in PARAM_NAMES)
        row = self._rows.get(key)
        if row is None:
            if len(self._rows) > 256:
                self._rows.clear()
            row = self._rows[key] = with_params(self.base, values).plant_row()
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
        return arms[..., 0:2] - self.lag * arms[..., 2:4]


def _per_joint_rms(r: np.ndarray) -> np.ndarray:
    """RMS over all but the last axis (the joint) of finite entries [rad], shape (2,)."""
    r = r.reshape(-1, 2)
    return np.sqrt(np.nanmean(r * r, axis=0))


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
    measured angles [rad], ``tau`` (n, 2) the applied torque [N m]). ``start``: the starting
    values (a Scenario, a dict by name, or a linear fit with ``names`` and ``theta``; default:
    ``base``'s). ``window_s`` [s] the window length; ``params`` the names refined (the rest stay
    at their start values); ``fit_start`` fits each window's start state too (see the module
    docstring); ``smooth_s`` [s] the half-width of the start-state smoother; ``sample_lag`` the
    age [s] of each row's angle sample (a number or (n,); default :func:`sample_lags` of
    ``base``); ``exclude_saturated`` leaves out windows with a torque on the limit.
    ``max_nfev``, ``rel_step`` (finite-difference step relative to each parameter's scale),
    ``xtol`` and ``ftol`` go to :func:`scipy.optimize.least_squares` (every parameter >= 0).
    """
    t_begin = time.perf_counter()
    if not isinstance(base, Scenario):
        raise ValueError(f"base must be a Scenario, got {type(base).__name__}")
    params = tuple(params)
    bad = [p for p in params if p not in PARAM_NAMES] or ([] if params else ["(none)"])
    if bad or len(set(params)) != len(params):
        raise ValueError(f"params must be distinct names of {list(PARAM_NAMES)}, got "
                         f"{list(params)}")
    t, q, tau = log_arrays(log)
    dt = _check_period(t, base)
    lags = _lags(t, base, sample_lag)
    ts = t - lags
    win = _cut(t, q, tau, ts, base, window_s, smooth_s, dt, exclude_saturated)
    values0 = _start_values(base, start)
    fixed = {k: v for k, v in values0.items() if k not in params}
    p = len(params)
    scale = np.array([_scale(k, values0[k]) for k in params])
    z0 = np.array([values0[k] for k in params]) / scale

    # windows lost at the start values are left out before the search
    probe = _Replay(base, win, tau, lags, 1)
    sim0 = probe.run([values0], win.q0[None], win.dq0[None])[0]
    lost0 = ~np.all(np.isfinite(sim0), axis=(1, 2))
    excluded = list(win.excluded)
    if lost0.any():
        for w in np.flatnonzero(lost0):
            kw = int(win.starts[w])
            excluded.append((float(t[kw]), float(t[kw + win.m - 1] + dt),
                             "the simulated arm is lost at the start values"))
        keep = ~lost0
        if not keep.any():
            raise ValueError("log: the simulated arm is lost in every window at the start "
                             "values")
        win = _Windows(win.starts[keep], win.m, win.q0[keep], win.dq0[keep], win.excluded)
    nw, m = win.starts.size, win.m
    idx = win.starts[:, None] + np.arange(m)[None, :]
    q_log = q[idx]  # (W, m, 2)
    n_start = 4 if fit_start else 0
    sscale = np.array(_START_SCALE)
    fun_sim = _Replay(base, win, tau, lags, 1 + n_start)
    jac_sim = _Replay(base, win, tau, lags, p)
    # start-state offsets (W, 4) [rad, rad/s], carried from one evaluation to the next
    best: dict[str, Any] = {"cost": np.inf, "offsets": np.zeros((nw, 4))}
    last: dict[str, Any] = {}
    inner_iter, inner_tol = 4, 1e-2  # Gauss-Newton steps on the starts; tol in scaled units

    def values_of(z: np.ndarray) -> dict[str, float]:
        vals = dict(fixed)
        vals.update({k: float(v) for k, v in zip(params, z * scale, strict=True)})
        return vals

    def residual(sim_q: np.ndarray) -> np.ndarray:
        r = sim_q - q_log
        return np.where(np.isfinite(r), r, _LOST_PENALTY).reshape(nw, m * 2)

    def fun(z: np.ndarray) -> np.ndarray:
        key = z.tobytes()
        if last.get("key") == key:
            return last["r"]
        vals = values_of(z)
        off = best["offsets"].copy()  # warm start: the offsets of the best point so far
        for it in range(inner_iter if fit_start else 1):
            a0, v0 = win.q0 + off[:, :2], win.dq0 + off[:, 2:]
            qa = np.repeat(a0[None], 1 + n_start, axis=0)
            va = np.repeat(v0[None], 1 + n_start, axis=0)
            for c in range(n_start):
                (qa if c < 2 else va)[1 + c, :, c % 2] += rel_step * sscale[c]
            out = fun_sim.run([vals] * (1 + n_start), qa, va)
            r0 = raw = residual(out[0])
            lost = ~np.all(np.isfinite(out[0]), axis=(1, 2))
            proj = None
            if not fit_start:
                break
            # variable projection: the start states take their best values for these
            # parameters, window by window (Gauss-Newton); the residual is what is left
            bmat = np.stack([(residual(out[1 + c]) - r0) / rel_step for c in range(4)],
                            axis=2)  # (W, 2m, 4), per unit of the scaled offset
            proj = _Projector(bmat)
            step = proj.solve(r0)  # (W, 4) scaled offsets that best cancel r0
            r0 = proj.project(r0)
            if np.max(np.abs(step)) < inner_tol or it == inner_iter - 1:
                break
            off += step * sscale
        r = r0.ravel()
        cost = float(r @ r)
        if cost < best["cost"]:
            best.update(cost=cost, offsets=off)
        last.update(key=key, r=r, raw=raw, lost=lost, proj=proj, starts=(a0, v0))
        return r

    def jac(z: np.ndarray) -> np.ndarray:
        fun(z)
        a0, v0 = last["starts"]
        vals = values_of(z)
        blocks, steps = [], np.empty(p)
        for j, k in enumerate(params):
            steps[j] = rel_step * max(1.0, abs(z[j]))
            blocks.append({**vals, k: vals[k] + steps[j] * scale[j]})
        out = jac_sim.run(blocks, np.repeat(a0[None], p, axis=0),
                          np.repeat(v0[None], p, axis=0))
        r_ref = last["raw"]
        cols = np.stack([(residual(out[j]) - r_ref) / steps[j] for j in range(p)], axis=2)
        if last["proj"] is not None:  # Kaufman's Jacobian of the projected residual
            cols = last["proj"].project(cols)
        jm = cols.reshape(nw * m * 2, p)
        last["jac"] = jm
        return jm

    r_before = fun(z0)
    sol = optimize.least_squares(
        fun, z0, jac=jac, bounds=(np.zeros(p), np.full(p, np.inf)), method="trf",
        x_scale=1.0, max_nfev=max_nfev, xtol=xtol, ftol=ftol, gtol=1e-10)
    r_after = fun(sol.x)
    jm = jac(sol.x)
    stderr = _stderr(jm, r_after, p, nw * n_start) * scale
    # windows still lost at the solution
    lost = last["lost"]
    used = []
    for wi, kw0 in enumerate(win.starts.tolist()):
        span = (float(t[kw0]), float(t[kw0 + m - 1] + dt))
        if lost[wi]:
            excluded.append((*span, "the simulated arm is lost at the solution"))
        else:
            used.append(span)
    ok = ~lost
    cost_b = _per_joint_rms(r_before.reshape(nw, m, 2)[ok])
    cost_a = _per_joint_rms(r_after.reshape(nw, m, 2)[ok])
    theta = sol.x[:p] * scale
    return Refinement(
        names=params, theta=theta, stderr=stderr, cost_before=cost_b, cost_after=cost_a,
        windows=tuple(used), excluded=tuple(sorted(excluded)), nfev=int(fun_sim.n_sims),
        njev=int(jac_sim.n_sims), seconds=time.perf_counter() - t_begin, fixed=fixed,
        message=str(sol.message))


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
        raise ValueError("sample_lag must be finite and >= 0 [s]")
    return lag


def predict(log: RigLog, scenario: Scenario, *, window_s: float | None = None,
            smooth_s: float = 0.03, sample_lag: float | np.ndarray | None = None
            ) -> np.ndarray:
    """The angles [rad] (n, 2) the simulator predicts for ``log`` under ``scenario``.

    The log is replayed open loop with its torques as :func:`refine` does: in windows of
    ``window_s`` [s], each from the smoothed measured state at its first row, or (None) the
    whole log from its first state. Each value is the simulated angle at the row's sample
    instant (``sample_lag``, as :func:`refine`), unquantised; rows in no window (a tail shorter
    than a window) or after the simulated arm was lost are NaN. Windows with a torque on the
    limit are replayed too.
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"scenario must be a Scenario, got {type(scenario).__name__}")
    t, q, tau = log_arrays(log)
    dt = _check_period(t, scenario)
    lags = _lags(t, scenario, sample_lag)
    win = _cut(t, q, tau, t - lags, scenario, window_s, smooth_s, dt, False)
    rep = _Replay(scenario, win, tau, lags, 1)
    sim = rep.run([scenario_params(scenario)], win.q0[None], win.dq0[None])[0]
    out = np.full((t.size, 2), np.nan)
    for w, k0 in enumerate(win.starts):
        out[k0:k0 + win.m] = sim[w]
    return out
