r"""The rigid-arm calibration: the base parameters from several logs, then link parameters.

Step by step (docs/identify.md):

1. :func:`fit_base` -- weighted, bounded linear least squares of the nine base parameters
   (:mod:`twolink_gym.identify.baseparams`) on every log at once. Each log (or segment) is
   filtered and differentiated on its own (:func:`twolink_gym.identify.fit.prepare`: no
   derivative reaches across two logs), both sides of :math:`\tau = Y\theta` pass through the
   same zero-phase filter, and the rows are stacked. Rows are left out at the filter's edges,
   at the torque limit, and where a joint is slower than :math:`v_{min} = \max(10 v_c,
   5\sigma_v, 0.05\,v_{95})` (where the Coulomb term's sign is unreliable). Each joint's rows
   are weighted by the inverse of its residual RMS from a first, unweighted solve (the joints'
   torque noise differs). Bounds: every base parameter :math:`\ge 0`. Standard errors: the
   delete-one-block jackknife over 10 blocks of the stacked rows.

   The filter's cutoff is chosen by the output error: the least squares is solved at each of
   :data:`CUTOFFS_HZ` and the solution whose 0.5 s replays of the logs (from the smoothed
   measured state, :func:`replay_rms`) are closest to the measured angles is kept. Noise in
   the differentiated angles biases a torque least squares towards zero (errors in the
   variables; worse in closed loop, where the controller feeds that noise into the torque),
   and more so the higher the cutoff, while too low a cutoff distorts the motion: on the real
   arm of ``benchmarks/bench_identify_real.py`` a fixed 25 Hz cutoff gave inertias a quarter
   of the builders', 3-5 Hz gave theirs to a few per cent; the replay picks that band there
   and higher cutoffs on faster motions.
2. :func:`refine_base` -- the output-error refinement: multiple shooting over 0.5 s windows
   of every log (:func:`twolink_gym.identify.refine.shoot`), each window's start state fitted,
   with the criterion

   .. math::

       J(\theta) = \frac{1}{N_q \sigma_q^2}\sum (q_{sim} - q)^2
                 + \lambda \frac{1}{N_\tau \sigma_\tau^2}\sum \bigl(w(Y\theta - \tau)\bigr)^2

   -- the angle error of the replayed windows plus the weighted torque residual of step 1,
   each over its own size at the least-squares solution (:math:`\sigma_q` the RMS angle
   error, :math:`\sigma_\tau` the weighted torque RMS there), so the two terms start equal
   and :math:`\lambda` (default :data:`TORQUE_WEIGHT`) trades them. The torque term keeps
   the parameters that the angles of a freely swinging arm hardly see where the torques put
   them; the angle term makes the arm simulate well, and it is free of the least squares'
   errors-in-the-variables bias (the measured angles are its output, not its regressor).
   Bounds: the inertial base parameters above 1 % of their least-squares value, friction
   :math:`\ge 0`.
3. :func:`consistent_links` -- the link parameters (:class:`LinkParams`) that give the
   refined base parameters and are closest to the base scenario's.

The kernel simulates the base parameters directly: its plant row holds the arm's dynamics
constants (:meth:`~twolink_gym.params.ArmParams.dynamics_constants`), which :func:`base_row`
writes from :math:`\theta` (:math:`a_1 = Z_1`, :math:`a_2 = L_1 P_2`, :math:`a_3 = Z_2`,
:math:`g b_j = g P_j`, the rotor inertias :math:`J_1 = 0`, :math:`J_2 = Z_3 - Z_2`).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import optimize

from .. import layout as L
from ..errors import InputError
from ..scenarios import Scenario
from .baseparams import (
    BASE_NAMES,
    INERTIAL,
    N_BASE,
    LinkParams,
    base_of_scenario,
    calibration_regressor,
    consistent_links,
)
from .fit import CUTOFF_RANGE, N_BLOCKS, Prepared, prepare
from .refine import ParamSpace, Shot, TorqueTerm, predict, shoot

__all__ = ["BaseFit", "fit_base", "refine_base", "base_row", "TORQUE_WEIGHT",
           "base_rows", "base_space", "links_of_base", "torque_rms", "min_rows"]

TORQUE_WEIGHT = 0.03
r"""The default :math:`\lambda` of the refinement's criterion (module docstring), chosen on
measurements (benchmarks/IDENTIFY.md): on a real arm's logs, left one out, every
:math:`\lambda` from 0.03 to 1 simulates the held-out log as well as its builders' model and
predicts its torque as well, while :math:`\lambda = 0` (the angles alone) predicts the torque
20 % worse; on the project's simulated rigs, whose least squares is biased by the Hall
quantisation fed back through the controller, the smallest of them keeps every base parameter
within 2 % (max 1.7 % over the ten arms of tests/test_identify_rigid.py with the excitation's
seeds 0 and 1; at 0.1, 2.0 % on one arm with seed 1)."""

CUTOFFS_HZ = (3.0, 5.0, 8.0, 12.0, 18.0, 25.0)
"""The filter cutoffs [Hz] :func:`fit_base` chooses among (module docstring)."""

SPEED_FRACTION = 0.05
"""The slow-row threshold's share of a joint's 95th-percentile speed."""


def min_rows(dt: float, window_s: float = 0.5) -> int:
    """The fewest rows a stretch at the control period ``dt`` [s] needs to be fitted, whatever
    its filter's cutoff: the filter's edges at the lowest cutoff (``CUTOFF_RANGE[0]``) at both
    ends, ``10 x 9`` rows for the least squares, and at least one replay window of
    ``window_s`` [s]."""
    fs = 1.0 / dt
    edges = 2 * math.ceil(2.0 * fs / CUTOFF_RANGE[0])
    return max(edges + 10 * N_BASE + 1, int(math.ceil(window_s * fs)))


@dataclass(frozen=True)
class Rows:
    """The weighted least-squares rows of some logs: ``A`` (n, 9) and ``b`` (n,) [N m, after
    the joint weights], ``joint`` (n,) and ``log`` (n,) of each row, ``block`` (n,) its
    jackknife block, the per-joint ``weight`` (2,) [1/(N m)]."""

    A: np.ndarray
    b: np.ndarray
    joint: np.ndarray
    log: np.ndarray
    block: np.ndarray
    weight: np.ndarray


@dataclass(frozen=True)
class BaseFit:
    """The result of :func:`fit_base` (arrays in :data:`BASE_NAMES` order).

    ``theta`` (9,) the estimate; ``stderr`` (9,) the block-jackknife standard errors (NaN on a
    bound); ``identified`` (9,) whether the logs determined each (else the base's value);
    ``condition_number`` of the column-scaled regressor; ``residual_rms`` (n_logs, 2) [N m]
    the filtered torque residual per log and joint on the rows used; ``excluded`` reason ->
    (row, joint) pairs left out; ``cutoff_hz`` (n_logs,) the filter cutoffs; ``warnings``;
    ``rows`` the stacked rows (for the refinement's torque term); ``cutoff_scores`` the
    replay RMS [rad] of the fit at each candidate cutoff [Hz] when the cutoff was chosen.
    """

    names: tuple[str, ...]
    theta: np.ndarray
    stderr: np.ndarray
    identified: np.ndarray
    condition_number: float
    residual_rms: np.ndarray
    excluded: dict[str, int]
    cutoff_hz: np.ndarray
    warnings: tuple[str, ...]
    rows: Rows = field(repr=False)
    cutoff_scores: dict[float, float] = field(default_factory=dict)


def _filtered_rows(pre: Prepared, base: Scenario, exclude_speed: float | None,
                   torque_margin: float, excluded: dict[str, int]
                   ) -> tuple[list[np.ndarray], list[np.ndarray], list[np.ndarray]]:
    """One log's filtered regressor rows per joint (A_j, b_j, row index), after the
    exclusions (counted into ``excluded``)."""
    arm, act = base.arm, base.actuator
    n = pre.t.size
    Y = calibration_regressor(pre.q, pre.dq, pre.ddq, arm, act.coulomb_velocity)
    y_f = pre.lowpass(pre.tau)
    Y_f = pre.lowpass(Y.reshape(n, -1)).reshape(n, 2, N_BASE)
    mask = np.ones((n, 2), dtype=bool)

    def drop(reason: str, bad: np.ndarray) -> None:
        new = bad & mask
        excluded[reason] = excluded.get(reason, 0) + int(new.sum())
        mask[new] = False

    edge = np.zeros((n, 2), dtype=bool)
    edge[:pre.n_edge] = edge[n - pre.n_edge:] = True
    drop("filter_edge", edge)
    drop("not_finite", np.repeat(~pre.finite[:, None], 2, axis=1))
    lim = base.torque_limit
    with np.errstate(invalid="ignore"):
        sat = np.abs(pre.tau) >= (lim * (1.0 - torque_margin))[None, :]
    drop("torque_limit", sat & np.isfinite(lim)[None, :])
    if exclude_speed is None:
        fs = 1.0 / pre.dt
        res = base.hall_resolution
        sigma_v = math.sqrt((2 * math.pi) ** 2 * res * res / (6.0 * fs) * pre.cutoff_hz ** 3
                            / 3.0)
        v95 = np.percentile(np.abs(pre.dq[~edge[:, 0]]), 95, axis=0)
        v_min = np.maximum(max(10.0 * act.coulomb_velocity, 5.0 * sigma_v),
                           SPEED_FRACTION * v95)
    else:
        v_min = np.full(2, float(exclude_speed))
    drop("slow", np.abs(pre.dq) < v_min[None, :])
    rows = [np.nonzero(mask[:, j])[0] for j in range(2)]
    return ([Y_f[rows[j], j, :] for j in range(2)], [y_f[rows[j], j] for j in range(2)], rows)


def base_rows(logs: Sequence[Any], base: Scenario, *, cutoff_hz: float | None = None,
              exclude_speed: float | None = None, torque_margin: float = 1e-3
              ) -> tuple[list[list[np.ndarray]], list[list[np.ndarray]], list[list[np.ndarray]],
                         dict[str, int], np.ndarray, list[int]]:
    """The unweighted rows of every log (per log, per joint: A, b, row index), the exclusion
    counts, the cutoffs [Hz] and the logs' lengths (step 1 of :func:`fit_base`)."""
    excluded: dict[str, int] = {}
    As, bs, idx, cut, lengths = [], [], [], [], []
    for lg in logs:
        pre = prepare(lg, base, cutoff_hz=cutoff_hz, min_rows=10 * N_BASE)
        a, b, r = _filtered_rows(pre, base, exclude_speed, torque_margin, excluded)
        As.append(a)
        bs.append(b)
        idx.append(r)
        cut.append(pre.cutoff_hz)
        lengths.append(pre.t.size)
    return As, bs, idx, excluded, np.array(cut), lengths


def _stack(As: list[list[np.ndarray]], bs: list[list[np.ndarray]], idx: list[list[np.ndarray]],
           lengths: list[int], weight: np.ndarray) -> Rows:
    """Every log's rows stacked, joint ``j`` weighted by ``weight[j]``; jackknife blocks are
    10 equal stretches of the logs laid end to end."""
    A, b, joint, log, pos = [], [], [], [], []
    offset = 0
    for i, (a_l, b_l, r_l) in enumerate(zip(As, bs, idx, strict=True)):
        for j in range(2):
            A.append(weight[j] * a_l[j])
            b.append(weight[j] * b_l[j])
            joint.append(np.full(b_l[j].size, j))
            log.append(np.full(b_l[j].size, i))
            pos.append(offset + r_l[j])
        offset += lengths[i]
    position = np.concatenate(pos)
    block = np.minimum((position * N_BLOCKS) // max(offset, 1), N_BLOCKS - 1)
    return Rows(np.concatenate(A), np.concatenate(b), np.concatenate(joint),
                np.concatenate(log), block, weight)


def _solve(A: np.ndarray, b: np.ndarray, theta: np.ndarray, free: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Bounded LS (every parameter >= 0) on the free columns; returns (theta, on a bound)."""
    rhs = b - A[:, ~free] @ theta[~free]
    Af = A[:, free]
    sc = np.linalg.norm(Af, axis=0)
    sc[sc == 0] = 1.0
    sol = optimize.lsq_linear(Af / sc, rhs, bounds=(0.0, np.inf), method="bvls")
    th = theta.copy()
    th[free] = sol.x / sc
    active = np.zeros(theta.size, dtype=bool)
    active[free] = sol.active_mask != 0
    return th, active


def _jackknife(A: np.ndarray, b: np.ndarray, block: np.ndarray) -> np.ndarray:
    """Delete-one-block jackknife standard errors of the unconstrained LS solution."""
    ests = []
    for k in range(N_BLOCKS):
        keep = block != k
        if keep.sum() <= A.shape[1] or keep.all():
            continue
        ests.append(np.linalg.lstsq(A[keep], b[keep], rcond=None)[0])
    if len(ests) < 2:
        return np.full(A.shape[1], np.nan)
    e = np.asarray(ests)
    m = len(ests)
    return np.sqrt((m - 1) / m * np.sum((e - e.mean(0)) ** 2, axis=0))


def _typical(base: Scenario) -> np.ndarray:
    """A yardstick per base parameter: the base's value, floored (friction at 0.05 N m s/rad and
    0.05 N m; the inertial ones at 1 % of the base's largest inertia or moment)."""
    th = base_of_scenario(base)
    out = np.abs(th)
    out[0:3] = np.maximum(out[0:3], 0.01 * np.max(out[0:3]))
    out[3:5] = np.maximum(out[3:5], 0.01 * np.max(out[3:5]))
    out[5:] = np.maximum(out[5:], 0.05)
    return out


def replay_rms(logs: Sequence[Any], base: Scenario, theta: np.ndarray,
               window_s: float = 0.5) -> float:
    """RMS angle error [rad] over both joints of ``logs`` replayed in windows of ``window_s``
    [s] from the smoothed measured state (:func:`~twolink_gym.identify.refine.predict`) under
    the base parameters ``theta``; a row of a window whose simulated arm is lost counts pi (a
    tail shorter than a window is left out)."""
    base0 = base.replace(payload=0.0)
    space = base_space(theta, base)
    sse, n = 0.0, 0
    for lg in logs:
        m = int(round(window_s / float(np.median(np.diff(lg.t)))))
        cover = (len(lg.t) // m) * m
        if cover == 0:
            continue
        err = (predict(lg, base0, window_s=window_s, space=space, match_period=False)
               - np.asarray(lg.q, dtype=float))[:cover]
        err = np.where(np.isfinite(err), np.clip(err, -math.pi, math.pi), math.pi)
        sse += float(np.sum(err * err))
        n += err.size
    return math.sqrt(sse / n) if n else math.inf


def fit_base(logs: Sequence[Any], base: Scenario, *, cutoff_hz: float | None = None,
             exclude_speed: float | None = None, torque_margin: float = 1e-3) -> BaseFit:
    """Fit the nine base parameters to ``logs`` by weighted, bounded least squares (step 1 of
    the module docstring), at the filter cutoff whose fit replays the logs best.

    ``logs``: RigLogs (or anything with ``t``, ``q``, ``tau``, ``dt``) at any control period;
    ``base``: the arm's ``L1``, ``g``, ``coulomb_velocity``, torque limit and sensing, and the
    values kept for what the logs do not excite. ``cutoff_hz`` [Hz] fixes the cutoff (None:
    each of :data:`CUTOFFS_HZ` up to 0.4 of the highest sampling rate is tried and the fit with
    the smallest :func:`replay_rms` kept; ``BaseFit.cutoff_scores`` holds every candidate's),
    ``exclude_speed`` [rad/s] the slow-row threshold.
    """
    if not isinstance(base, Scenario):
        raise InputError(f"base must be a Scenario, got {type(base).__name__}")
    if not logs:
        raise InputError("logs: give at least one log")
    if cutoff_hz is not None:
        return _fit_at(logs, base, cutoff_hz, exclude_speed, torque_margin)
    fs = min(1.0 / float(np.median(np.diff(np.asarray(lg.t, dtype=float)))) for lg in logs)
    fits: list[tuple[float, BaseFit]] = []
    failed: list[str] = []
    for cut in (c for c in CUTOFFS_HZ if c <= 0.4 * fs):
        try:
            fit = _fit_at(logs, base, cut, exclude_speed, torque_margin)
        except ValueError as exc:  # a stretch too short for this cutoff's filter edges
            failed.append(f"{cut:g} Hz: {exc}")
            continue
        fits.append((replay_rms(logs, base, fit.theta), fit))
    if not fits:
        if all("barely moves" in f for f in failed):  # at every cutoff: say it once
            raise InputError(failed[-1].partition(": ")[2])
        raise InputError("logs: no filter cutoff fits: " + "; ".join(failed))
    scores = {float(f.cutoff_hz[0]): r for r, f in fits}
    best = min(fits, key=lambda rf: rf[0])[1]
    return dataclasses.replace(best, cutoff_scores=scores)


def _fit_at(logs: Sequence[Any], base: Scenario, cutoff_hz: float,
            exclude_speed: float | None, torque_margin: float) -> BaseFit:
    """:func:`fit_base` at the filter cutoff ``cutoff_hz`` [Hz]."""
    As, bs, idx, excluded, cutoffs, lengths = base_rows(
        logs, base, cutoff_hz=cutoff_hz, exclude_speed=exclude_speed,
        torque_margin=torque_margin)
    theta0 = base_of_scenario(base)
    typical = _typical(base)
    warnings: list[str] = []
    fixed = np.zeros(N_BASE, dtype=bool)
    n_joint = [sum(b_l[j].size for b_l in bs) for j in range(2)]
    if min(n_joint) < 10 * N_BASE:
        j = int(np.argmin(n_joint))
        span = max(float(np.ptp(np.asarray(lg.q, dtype=float)[:, j])) for lg in logs)
        raise InputError(
            f"logs: joint {j + 1} barely moves: {n_joint[j]} of its samples are usable, the "
            f"rigid fit needs {10 * N_BASE} (its angle spans {span:.3g} rad at most in a log; "
            f"(row, joint) pairs left out: {excluded}). Log both joints moving, e.g. along the "
            f"excitation `twolink identify --design OUT.csv --model rigid` writes; with masses "
            f"and centres of mass known, `--model point-mass` needs less")
    # first pass, unweighted: the joints' residual RMS sets their weights
    rows = _stack(As, bs, idx, lengths, np.ones(2))
    for j in range(2):  # Coulomb needs motion both ways
        k = 7 + j
        v = np.concatenate([a_l[j][:, k] for a_l in As])
        frac = min(np.mean(v > 0), np.mean(v < 0)) if v.size else 0.0
        if frac < 0.02:
            fixed[k] = True
            warnings.append(f"coulomb_{j + 1} not identified: joint {j + 1} does not move both "
                            f"ways ({100 * frac:.1f} % of its samples on the minority side); "
                            f"kept at the base value {theta0[k]:g}")
    theta = np.where(fixed, theta0, 0.0)
    th, _ = _solve(rows.A, rows.b, theta0.copy(), ~fixed)
    r = rows.b - rows.A @ th
    rms = np.array([math.sqrt(float(np.mean(r[rows.joint == j] ** 2))) for j in range(2)])
    weight = 1.0 / np.maximum(rms, 1e-6 * max(rms.max(), 1e-12))
    rows = _stack(As, bs, idx, lengths, weight)
    tau_rms = float(np.sqrt(np.mean(rows.b ** 2))) or 1.0
    for i in range(N_BASE):
        if fixed[i]:
            continue
        contrib = typical[i] * float(np.sqrt(np.mean(rows.A[:, i] ** 2)))
        if contrib < 1e-3 * tau_rms:
            fixed[i] = True
            warnings.append(f"{BASE_NAMES[i]} not excited (its column contributes "
                            f"{contrib:.2g} of a torque RMS {tau_rms:.3g}, weighted); kept at "
                            f"the base value {theta0[i]:g}")
    theta, active = _solve(rows.A, rows.b, theta0.copy(), ~fixed)
    ok = ~fixed & ~active
    stderr = np.full(N_BASE, np.nan)
    if ok.any():
        rhs = rows.b - rows.A[:, ~ok] @ theta[~ok]
        stderr[ok] = _jackknife(rows.A[:, ok], rhs, rows.block)
    for a in np.nonzero(active)[0]:
        warnings.append(f"{BASE_NAMES[a]} at its bound 0 (the unconstrained fit is negative)")
    weak = ok & (stderr > 0.5 * typical)
    for w in np.nonzero(weak)[0]:
        warnings.append(f"{BASE_NAMES[w]} poorly determined (standard error {stderr[w]:.3g}, "
                        f"above half its yardstick {typical[w]:.3g})")
    # the condition of every excited column, those ending on a bound or weak included (near-
    # dependent columns end there, and the rest alone would then look well conditioned)
    Ac = rows.A[:, ~fixed]
    sc = np.linalg.norm(Ac, axis=0)
    sc[sc == 0] = 1.0
    cond = float(np.linalg.cond(Ac / sc)) if (~fixed).any() else float("nan")
    if cond > 1e4:
        warnings.append(f"the scaled regressor is ill-conditioned (condition number {cond:.3g}):"
                        f" the logs do not separate the base parameters well")
    resid = (rows.b - rows.A @ theta) / weight[rows.joint]
    per_log = np.full((len(logs), 2), np.nan)
    for i in range(len(logs)):
        for j in range(2):
            sel = (rows.log == i) & (rows.joint == j)
            if sel.any():
                per_log[i, j] = math.sqrt(float(np.mean(resid[sel] ** 2)))
    return BaseFit(names=BASE_NAMES, theta=theta, stderr=stderr, identified=ok & ~weak,
                   condition_number=cond, residual_rms=per_log, excluded=excluded,
                   cutoff_hz=cutoffs, warnings=tuple(warnings), rows=rows)


# --- the refinement ------------------------------------------------------------------------------


def base_row(scenario: Scenario, theta: np.ndarray) -> np.ndarray:
    """The kernel's plant row of ``scenario`` (its payload 0) with the base parameters
    ``theta`` (9,) written in (module docstring): the dynamics constants, the rotor inertias and
    the friction."""
    z1, z2, z3, p1, p2, b1, b2, f1, f2 = (float(x) for x in theta)
    arm = scenario.arm
    row = scenario.replace(payload=0.0).plant_row()
    row[[L.P_A1, L.P_A2, L.P_A3, L.P_GB1, L.P_GB2]] = (z1, arm.L1 * p2, z2, arm.g * p1,
                                                         arm.g * p2)
    row[L.P_J1], row[L.P_J2] = 0.0, z3 - z2
    row[L.P_B1], row[L.P_B2], row[L.P_FC1], row[L.P_FC2] = b1, b2, f1, f2
    return row


def base_space(theta: np.ndarray, base: Scenario, fixed: Sequence[str] = (),
               lower_fraction: float = 0.01) -> ParamSpace:
    """The search space of :func:`refine_base` (or of a replay of ``theta``): the base
    parameters not in ``fixed``, from ``theta``, scaled by their size (at least the base's
    yardstick), the inertial ones bounded below by ``lower_fraction`` of their start value."""
    names = tuple(n for n in BASE_NAMES if n not in fixed)
    free = np.array([n in names for n in BASE_NAMES])
    th0 = np.asarray(theta, dtype=float).copy()
    typical = _typical(base)
    lower = np.zeros(N_BASE)
    lower[INERTIAL] = lower_fraction * np.maximum(th0[INERTIAL], typical[INERTIAL])

    def row_of(scen: Scenario, values: np.ndarray) -> np.ndarray:
        th = th0.copy()
        th[free] = values
        return base_row(scen, th)

    return ParamSpace(names=names, values=th0[free],
                      scale=np.maximum(np.abs(th0), typical)[free], lower=lower[free],
                      row_of=row_of)


def refine_base(logs: Sequence[Any], base: Scenario, fit: BaseFit, *,
                torque_weight: float = TORQUE_WEIGHT, window_s: float = 0.5,
                max_nfev: int = 30, fixed: Sequence[str] = (), xtol: float = 1e-8,
                ftol: float = 1e-8) -> Shot:
    """Refine the base parameters by the criterion of the module docstring (step 2), from the
    least-squares fit ``fit``; ``torque_weight`` is lambda (0: the angles alone), ``fixed``
    names base parameters held at ``fit``'s values. Every log keeps its own control period."""
    if not (math.isfinite(torque_weight) and torque_weight >= 0):
        raise InputError(f"torque_weight must be a finite number >= 0, got {torque_weight!r}")
    th0 = np.asarray(fit.theta, dtype=float)
    space = base_space(th0, base, fixed)
    free = np.array([n in space.names for n in BASE_NAMES])
    base0 = base.replace(payload=0.0)
    rows = fit.rows
    torque = None
    if torque_weight > 0:  # the torque term over its size at the least-squares solution
        A = rows.A[:, free]
        b = rows.b - rows.A[:, ~free] @ th0[~free]
        r_tau = A @ th0[free] - b
        sigma_t = float(np.sqrt(np.mean(r_tau ** 2))) or 1.0
        torque = TorqueTerm(A=A, b=b, weight=math.sqrt(torque_weight / (b.size * sigma_t ** 2)))
    return shoot(logs, base0, space, window_s=window_s, max_nfev=max_nfev, torque=torque,
                 match_period=False, auto_weight=True, xtol=xtol, ftol=ftol)


def links_of_base(theta: np.ndarray, base: Scenario) -> tuple[LinkParams, np.ndarray, str]:
    """:func:`~twolink_gym.identify.baseparams.consistent_links` of ``theta`` on ``base``."""
    return consistent_links(np.asarray(theta, dtype=float)[INERTIAL], base)


def torque_rms(log: Any, base: Scenario, theta: np.ndarray, cutoff_hz: float | None = None
               ) -> np.ndarray:
    """RMS [N m] per joint of the logged torque minus the torque the base parameters ``theta``
    predict from ``log``'s filtered motion (:func:`~twolink_gym.identify.fit.prepare`), on the
    rows away from the filter's edges."""
    pre = prepare(log, base, cutoff_hz=cutoff_hz, min_rows=10 * N_BASE)
    arm = base.arm
    Y = calibration_regressor(pre.q, pre.dq, pre.ddq, arm, base.actuator.coulomb_velocity)
    e = (Y @ np.asarray(theta, dtype=float) - pre.tau)[pre.n_edge:pre.t.size - pre.n_edge]
    ok = pre.finite[pre.n_edge:pre.t.size - pre.n_edge]
    return np.sqrt(np.mean(e[ok] ** 2, axis=0))
