r"""Least-squares fit of the actuator parameters and the payload from a logged run.

The arm's inverse dynamics is linear in :math:`\theta = (J_1, J_2, b_1, b_2, F_{c1}, F_{c2},
m_p)` (:mod:`twolink_gym.identify.regressor`): :math:`\tau = \tau_0(q,\dot q,\ddot q) +
Y(q,\dot q,\ddot q)\,\theta`. :func:`fit_linear` estimates :math:`\theta` from a log of
measured angles and applied torques in five steps:

1. **Derivatives.** The Hall-quantised angles are low-passed by a zero-phase Butterworth filter
   (4th order, run forward and backward: ``scipy.signal.sosfiltfilt``, so no phase lag) with
   cutoff :math:`f_c`, then differentiated twice by central differences (``numpy.gradient``).
2. **Timing.** Row ``k``'s torque is held from :math:`t_k` to :math:`t_{k+1}` (ZOH), so its
   low-frequency content sits at :math:`t_k + \Delta t/2`; the angle read at :math:`t_k` was
   sampled up to one sensor period earlier (a mean latency :math:`\bar d`). The filtered
   :math:`q, \dot q, \ddot q` are interpolated to :math:`t_k + \Delta t/2` from their sample
   times :math:`t_k - \bar d`. Without that 1 ms correction the inertia torque leaks into the
   viscous column (a bias of about :math:`J\,\delta\,\omega^2`).
3. **Regressor.** ``Y`` and :math:`\tau_0` are evaluated on the filtered state; the measured
   torque, :math:`\tau_0` and *every* column of ``Y`` then pass through the same zero-phase
   filter, so both sides of :math:`\tau - \tau_0 = Y\theta` have the same bandwidth.
4. **Exclusions** (per joint, each counted in ``LinearFit.excluded``):
   ``"filter_edge"`` -- the first and last :math:`\lceil 2 f_s / f_c\rceil` rows, where the
   filter's padding dominates; ``"torque_limit"`` -- rows with
   :math:`|\tau_j| \ge \tau_{max,j} - 10^{-3}\tau_{max,j}` (the applied torque of a real drive is
   uncertain at its limit); ``"slow"`` -- rows with :math:`|\dot q_j| < v_{min}`, where the
   smooth Coulomb term changes sign and a stick phase, the filter's smoothing of a reversal and
   the sign of a near-zero velocity estimate make :math:`F_c s(\dot q)` unreliable.
   :math:`v_{min}` defaults, per joint j, to :math:`\max(10 v_c, 5\sigma_v, 0.25\,v_{95,j})`:
   :math:`v_c` the smooth Coulomb term's ``coulomb_velocity``, :math:`\sigma_v` the velocity
   noise left by the filter (:math:`\sigma_v^2 = (2\pi)^2 S f_c^3/3`, :math:`S =
   \Delta^2/(6 f_s)` the quantisation noise density of the base scenario's Hall resolution
   :math:`\Delta`; 0 for exact sensing) and :math:`v_{95,j}` the 95th percentile of
   :math:`|\dot q_j|` off the filter edges (``SPEED_FRACTION`` = 0.25 of it: the slowest quarter
   of the motion is left out). ``"not_finite"`` counts rows with NaN/inf.
5. **Solve.** Columns are scaled to unit norm; parameters that the data do not excite
   (see below) are fixed at the base scenario's value and moved to the known side; the rest are
   solved by ``scipy.optimize.lsq_linear`` with bounds :math:`\theta \ge 0` (all seven are
   physically non-negative). A parameter on its bound is reported in ``warnings``.

**Cutoff rule** (``cutoff_hz=None``): the highest frequency below 40 Hz at which the Welch power
spectral density of the (linearly detrended) angles, the larger of the two joints', exceeds
``CUTOFF_FLOOR_RATIO`` = 10 times the quantisation noise floor :math:`S = \Delta^2/(6 f_s)` (the
white-noise density of a uniform rounding error of width :math:`\Delta`; :math:`\Delta` from the
base scenario's Hall resolution, or, for exact sensing, :math:`S` the median PSD between
:math:`f_s/4` and :math:`f_s/2`), clipped to ``CUTOFF_RANGE`` = [5, 25] Hz (its top at most
:math:`0.4 f_s`); the top of that range when no frequency qualifies. Above it the angles are
mostly quantisation noise, which the double differentiation amplifies by :math:`(2\pi f)^4`;
below it the filter would cut real motion and bias the nonlinear terms.

**Not excited** (kept at the base value, ``identified`` False, a warning): a column whose
contribution at a typical value (:data:`TYPICAL`) is below :math:`10^{-3}` of the torque RMS on
the used rows; a Coulomb level whose joint does not move both ways (fewer than 2 % of its used
rows on either side of zero: the term is then a constant torque, confounded with any bias); a
parameter whose standard error exceeds half its typical value.

**Standard errors.** ``stderr`` is :math:`\sqrt{\operatorname{diag}(\hat\sigma^2 (A^\top
A)^{-1})}`, :math:`\hat\sigma^2 = \mathrm{RSS}/(N-p)`, which assumes white residuals. The
filter correlates the residuals over about :math:`f_s/(2f_c)` rows, so it is optimistic;
``stderr_blocks`` is the delete-one-block jackknife over 10 contiguous time blocks, which
accounts for that correlation (and for slow model errors) and is the one to quote.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from scipy import optimize, signal

from ..errors import InputError
from ..scenarios import Scenario
from .regressor import I_B, I_FC, I_J, I_PAYLOAD, N_PARAMS, PARAM_NAMES, regressor
from .timebase import grid_ticks

__all__ = ["LinearFit", "fit_linear", "choose_cutoff", "linear_torque", "log_arrays", "prepare",
           "Prepared", "TYPICAL", "MIN_LOG_ROWS"]

TYPICAL: tuple[float, ...] = (0.1, 0.1, 0.1, 0.1, 0.5, 0.5, 0.1)
"""A typical magnitude per parameter (units of ``PARAM_UNITS``), the yardstick of the
excitation checks: 0.1 kg·m², 0.1 N·m·s/rad, 0.5 N·m, 0.1 kg."""

FILTER_ORDER = 4
CUTOFF_RANGE = (5.0, 25.0)
CUTOFF_FLOOR_RATIO = 10.0
SPEED_FRACTION = 0.25
N_BLOCKS = 10


class _Log(Protocol):
    """What :func:`fit_linear` reads from a log (``twolink_gym.riglog.RigLog``)."""

    @property
    def t(self) -> np.ndarray: ...

    @property
    def q(self) -> np.ndarray: ...

    @property
    def tau(self) -> np.ndarray: ...

    @property
    def dt(self) -> float: ...


@dataclass(frozen=True)
class LinearFit:
    """Result of :func:`fit_linear`; arrays follow :data:`PARAM_NAMES` order.

    ``theta`` (7,) the estimate (base values where not ``identified``); ``stderr`` (7,) the
    white-residual standard errors (optimistic, see the module docstring) and ``stderr_blocks``
    the block-jackknife ones (NaN where not identified or on a bound); ``condition_number`` of
    the column-scaled regressor of the identified parameters; ``residual_rms`` (2,) [N·m] of the
    filtered torque residual per joint on the used rows; ``excluded`` reason -> number of
    (row, joint) pairs left out; ``mask`` (n, 2) the pairs used; ``cutoff_hz`` the filter
    cutoff [Hz]; ``speed_threshold`` (2,) [rad/s] of the slow-motion exclusion per joint;
    ``latency`` [s] the angle latency corrected; ``warnings`` in words.
    """

    names: tuple[str, ...]
    theta: np.ndarray
    stderr: np.ndarray
    identified: np.ndarray
    condition_number: float
    residual_rms: np.ndarray
    excluded: dict[str, int]
    mask: np.ndarray
    warnings: tuple[str, ...]
    cutoff_hz: float
    stderr_blocks: np.ndarray = field(default_factory=lambda: np.full(N_PARAMS, np.nan))
    speed_threshold: np.ndarray = field(default_factory=lambda: np.zeros(2))
    latency: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """``{name: value}`` of the estimate."""
        return {n: float(v) for n, v in zip(self.names, self.theta, strict=True)}

    def scenario(self, base: Scenario) -> Scenario:
        """``base`` with the fitted values set: ``payload`` and the actuator's
        ``rotor_inertia``, ``viscous``, ``coulomb`` per joint (``coulomb_velocity`` kept). The
        actuator model is switched on if it was off."""
        th = [float(x) for x in self.theta]
        act: dict[str, Any] = {
            "enabled": True,
            "rotor_inertia": (th[I_J[0]], th[I_J[1]]),
            "viscous": (th[I_B[0]], th[I_B[1]]),
            "coulomb": (th[I_FC[0]], th[I_FC[1]]),
        }
        return base.replace(payload=th[I_PAYLOAD], actuator=act)


def _base_theta(base: Scenario) -> np.ndarray:
    act = base.actuator
    th = np.zeros(N_PARAMS)
    if act.enabled:
        for j in range(2):
            th[I_J[j]] = np.broadcast_to(np.asarray(act.rotor_inertia, float), (2,))[j]
            th[I_B[j]] = np.broadcast_to(np.asarray(act.viscous, float), (2,))[j]
            th[I_FC[j]] = np.broadcast_to(np.asarray(act.coulomb, float), (2,))[j]
    th[I_PAYLOAD] = base.payload
    return th


def _noise_density(q: np.ndarray, fs: float, resolution: float) -> float:
    if resolution > 0:
        return resolution * resolution / (6.0 * fs)
    f, p = signal.welch(signal.detrend(q, axis=0), fs=fs, nperseg=min(len(q), 2048), axis=0)
    band = f >= fs / 4
    return float(np.median(p[band])) if np.any(band) else 0.0


def choose_cutoff(q: np.ndarray, dt: float, resolution: float = 0.0) -> float:
    """The filter cutoff [Hz] by the rule of the module docstring.

    ``q`` (n, 2) [rad] sampled every ``dt`` [s]; ``resolution`` the angle quantum [rad] (0:
    estimate the noise floor from the top of the spectrum).
    """
    q = np.asarray(q, dtype=np.float64)
    fs = 1.0 / dt
    lo, hi = CUTOFF_RANGE
    hi = min(hi, 0.4 * fs)
    lo = min(lo, hi)
    floor = _noise_density(q, fs, resolution)
    f, p = signal.welch(signal.detrend(q, axis=0), fs=fs, nperseg=min(len(q), 2048), axis=0)
    pmax = p.max(axis=1)
    above = np.nonzero((pmax > CUTOFF_FLOOR_RATIO * floor) & (f < 40.0))[0]
    if floor <= 0 or above.size == 0:
        return hi
    return float(np.clip(f[above[-1]], lo, hi))


def _latency(t: np.ndarray, base: Scenario) -> float:
    """Mean age [s] of the angle read at each row: the sensor samples every ``period_us`` on
    the simulator's tick grid from t = 0 and the controller reads the latest sample; the rows
    sit on the tick grid as :func:`~twolink_gym.identify.timebase.grid_ticks` puts them (one
    control period apart from the first, so that a drifting rig clock does not move them)."""
    if base.sensing.mode == "exact":
        return 0.0
    step = base.plant_step_us
    age_ticks = np.mod(grid_ticks(t, base), base.sensing.period_us // step)
    return float(np.mean(age_ticks)) * step * 1e-6


MIN_LOG_ROWS = 8
"""The fewest rows :func:`log_arrays` accepts (the fit and the refinement need far more and
say so; this only keeps an empty or one-row log out)."""


def log_arrays(log: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(t (n,) [s], q (n, 2) [rad], tau (n, 2) [N m])`` of a log as float64 arrays: a
    :class:`~twolink_gym.riglog.RigLog`, or anything with those attributes. ``ValueError``
    naming ``log`` for missing attributes, wrong shapes or fewer than :data:`MIN_LOG_ROWS`
    rows."""
    try:
        t = np.asarray(log.t, dtype=np.float64)
        q = np.asarray(log.q, dtype=np.float64)
        tau = np.asarray(log.tau, dtype=np.float64)
    except AttributeError:
        raise InputError("log must have t (n,), q (n, 2) and tau (n, 2) (a RigLog)") from None
    n = t.shape[0] if t.ndim == 1 else -1
    if n < MIN_LOG_ROWS or q.shape != (n, 2) or tau.shape != (n, 2):
        raise InputError(f"log: t must be (n,) with n >= {MIN_LOG_ROWS} and q, tau (n, 2); got "
                         f"{t.shape}, {q.shape}, {tau.shape}")
    return t, q, tau


@dataclass(frozen=True)
class Prepared:
    """A log's filtered state at the torque instants (steps 1 and 2 of the module docstring).

    ``t`` (n,) [s], ``dt`` [s]; ``q``, ``dq``, ``ddq`` (n, 2) [rad, rad/s, rad/s^2] the
    zero-phase filtered angles and their derivatives at ``t + dt/2`` from the sample instants
    ``t - latency``; ``tau`` (n, 2) [N m] the logged torque (0 where a row is not finite);
    ``finite`` (n,) rows with finite angles and torques; ``cutoff_hz`` the filter cutoff [Hz];
    ``n_edge`` rows at each end dominated by the filter's padding; ``sos`` the filter.
    """

    t: np.ndarray
    dt: float
    q: np.ndarray
    dq: np.ndarray
    ddq: np.ndarray
    tau: np.ndarray
    finite: np.ndarray
    cutoff_hz: float
    n_edge: int
    latency: float
    sos: np.ndarray

    def lowpass(self, x: np.ndarray) -> np.ndarray:
        """``x`` (n, ...) through the zero-phase filter along the rows."""
        return signal.sosfiltfilt(self.sos, x, axis=0)


def _log_dt(log: Any) -> float:
    """The control period ``log.dt`` [s] of a log, checked finite and > 0."""
    try:
        dt = float(log.dt)
    except AttributeError:
        raise InputError("log must have dt, its control period [s] (a RigLog)") from None
    if not (math.isfinite(dt) and dt > 0):
        raise InputError(f"log.dt must be a finite number > 0, got {dt!r}")
    return dt


def _filtered_state(t: np.ndarray, q: np.ndarray, tau: np.ndarray, dt: float, sos: np.ndarray,
                    latency: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-2 of the module docstring: ``(finite (n,) the rows without NaN/inf, q, dq, ddq
    (n, 2) the filtered state at the torque's time t + dt/2 [rad, rad/s, rad/s^2], tau (n, 2)
    with the non-finite rows zeroed)``; ``sos`` the zero-phase filter, ``latency`` [s] the
    angles' mean age."""
    finite = np.isfinite(q).all(axis=1) & np.isfinite(tau).all(axis=1)
    qc = np.where(finite[:, None], q, np.nan)
    if not finite.all():  # bridge gaps for the filter; the rows stay excluded
        for j in range(2):
            qc[:, j] = np.interp(t, t[finite], q[finite, j])
    q_f = signal.sosfiltfilt(sos, qc, axis=0)
    dq_f = np.gradient(q_f, dt, axis=0)
    ddq_f = np.gradient(dq_f, dt, axis=0)
    # to the torque's time t + dt/2 from the angles' time t - latency
    t_eval = t + 0.5 * dt
    t_src = t - latency
    qs, dqs, ddqs = (np.stack([np.interp(t_eval, t_src, x[:, j]) for j in range(2)], -1)
                     for x in (q_f, dq_f, ddq_f))
    return finite, qs, dqs, ddqs, np.where(finite[:, None], tau, 0.0)


def prepare(log: _Log, base: Scenario, *, cutoff_hz: float | None = None,
            latency: float | None = None, min_rows: int = 10 * N_PARAMS) -> Prepared:
    """Filter and differentiate ``log``'s angles (steps 1-2 of the module docstring).

    ``cutoff_hz`` [Hz] overrides the data-driven cutoff (:func:`choose_cutoff`), ``latency``
    [s] the mean age of the angles (default from ``base``'s sensing); the log must have more
    than ``2 n_edge + min_rows`` rows.
    """
    t, q, tau = log_arrays(log)
    dt = _log_dt(log)
    n = t.shape[0]
    fs = 1.0 / dt
    if cutoff_hz is None:
        cutoff = choose_cutoff(q, dt, base.hall_resolution)
    else:
        cutoff = float(cutoff_hz)
        if not (math.isfinite(cutoff) and 0 < cutoff < 0.5 * fs):
            raise InputError(f"cutoff_hz must be in (0, {0.5 * fs:g}) Hz, got {cutoff_hz!r}")
    n_edge = int(math.ceil(2.0 * fs / cutoff))
    if n <= 2 * n_edge + min_rows:
        raise InputError(f"log too short: {n} rows, the filter at {cutoff:g} Hz needs more "
                         f"than {2 * n_edge + min_rows}")
    lat = _latency(t, base) if latency is None else float(latency)
    sos = signal.butter(FILTER_ORDER, cutoff, fs=fs, output="sos")
    finite, qs, dqs, ddqs, tau_c = _filtered_state(t, q, tau, dt, sos, lat)
    return Prepared(t=t, dt=dt, q=qs, dq=dqs, ddq=ddqs, tau=tau_c, finite=finite,
                    cutoff_hz=cutoff,
                    n_edge=n_edge, latency=lat, sos=sos)


def fit_linear(log: _Log, base: Scenario, *, cutoff_hz: float | None = None,
               exclude_speed: float | None = None, latency: float | None = None,
               torque_margin: float = 1e-3, fix: dict[str, float] | None = None
               ) -> LinearFit:
    """Fit theta = :data:`PARAM_NAMES` to ``log`` by least squares (module docstring).

    ``base`` gives the nominal arm, ``coulomb_velocity``, the torque limit, the Hall
    resolution and the values of parameters that are not excited. ``cutoff_hz`` [Hz] overrides
    the data-driven cutoff; ``exclude_speed`` [rad/s] the slow-motion threshold; ``latency``
    [s] the mean age of the logged angles (default from ``base``'s sensor period, assuming the
    log's t = 0 is a sensor sample, as in a simulated log); ``torque_margin`` the fraction of
    the limit within which a torque counts as saturated; ``fix`` pins parameters by name.
    """
    if not isinstance(base, Scenario):
        raise InputError(f"base must be a Scenario, got {type(base).__name__}")
    pre = prepare(log, base, cutoff_hz=cutoff_hz, latency=latency, min_rows=10 * N_PARAMS)
    n, fs = pre.t.size, 1.0 / pre.dt
    cutoff, n_edge, lat, finite = pre.cutoff_hz, pre.n_edge, pre.latency, pre.finite
    vc = base.actuator.coulomb_velocity
    res = base.hall_resolution
    qs, dqs, ddqs, tau_c = pre.q, pre.dq, pre.ddq, pre.tau
    Y, known = regressor(qs, dqs, ddqs, base.arm, vc)
    y_f = pre.lowpass(tau_c - known)
    Y_f = pre.lowpass(Y.reshape(n, -1)).reshape(n, 2, N_PARAMS)

    # --- exclusions ---------------------------------------------------------------------------
    excluded: dict[str, int] = {}
    mask = np.ones((n, 2), dtype=bool)

    def drop(reason: str, bad: np.ndarray) -> None:
        new = bad & mask
        excluded[reason] = int(new.sum())
        mask[new] = False

    edge = np.zeros((n, 2), dtype=bool)
    edge[:n_edge] = edge[n - n_edge:] = True
    drop("filter_edge", edge)
    drop("not_finite", np.repeat(~finite[:, None], 2, axis=1))
    lim = base.torque_limit
    with np.errstate(invalid="ignore"):
        sat = np.abs(tau_c) >= (lim * (1.0 - torque_margin))[None, :]
    drop("torque_limit", sat & np.isfinite(lim)[None, :])
    if exclude_speed is None:
        s_noise = res * res / (6.0 * fs)
        sigma_v = math.sqrt((2 * math.pi) ** 2 * s_noise * cutoff ** 3 / 3.0)
        inner = ~edge[:, 0]
        v95 = np.percentile(np.abs(dqs[inner]), 95, axis=0)
        v_min = np.maximum(max(10.0 * vc, 5.0 * sigma_v), SPEED_FRACTION * v95)
    else:
        v_min = np.full(2, float(exclude_speed))
    drop("slow", np.abs(dqs) < v_min[None, :])

    # --- solve --------------------------------------------------------------------------------
    theta0 = _base_theta(base)
    names = list(PARAM_NAMES)
    fixed = np.zeros(N_PARAMS, dtype=bool)
    warnings: list[str] = []
    theta = theta0.copy()
    for k, v in (fix or {}).items():
        if k not in names:
            raise InputError(f"fix: unknown parameter {k!r}; allowed: {names}")
        theta[names.index(k)] = float(v)
        fixed[names.index(k)] = True
    rows = [np.nonzero(mask[:, j])[0] for j in range(2)]
    A = np.concatenate([Y_f[rows[j], j, :] for j in range(2)])
    b = np.concatenate([y_f[rows[j], j] for j in range(2)])
    joint_of_row = np.concatenate([np.full(rows[j].size, j) for j in range(2)])
    time_of_row = np.concatenate(rows)
    if A.shape[0] < 10 * N_PARAMS:
        raise InputError(f"only {A.shape[0]} usable samples after the exclusions {excluded}")
    tau_rms = float(np.sqrt(np.mean(b * b))) or 1.0
    for j in range(2):
        if rows[j].size < 10 * N_PARAMS:
            warnings.append(f"joint {j + 1}: only {rows[j].size} usable samples (it hardly "
                            f"moves faster than {v_min[j]:.3g} rad/s); its actuator "
                            f"parameters keep the base values")
    for i in range(N_PARAMS):
        if fixed[i]:
            continue
        contrib = TYPICAL[i] * float(np.sqrt(np.mean(A[:, i] ** 2)))
        if contrib < 1e-3 * tau_rms:
            fixed[i] = True
            warnings.append(f"{names[i]} not excited (its column contributes "
                            f"{contrib:.2g} N m at {TYPICAL[i]:g}, torque RMS {tau_rms:.3g}); "
                            f"kept at the base value {theta[i]:g}")
    for j in range(2):
        i = I_FC[j]
        if fixed[i]:
            continue
        v = dqs[rows[j], j]
        frac = min(np.mean(v > 0), np.mean(v < 0)) if v.size else 0.0
        if frac < 0.02:
            fixed[i] = True
            warnings.append(f"{names[i]} not identified: joint {j + 1} does not move both ways "
                            f"({100 * frac:.1f} % of its samples on the minority side); kept at "
                            f"the base value {theta[i]:g}")

    def solve(free: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Bounded LS on the free columns; returns (theta, active bound, residual, scale)."""
        rhs = b - A[:, ~free] @ theta[~free]
        Af = A[:, free]
        scale = np.linalg.norm(Af, axis=0)
        scale[scale == 0] = 1.0
        sol = optimize.lsq_linear(Af / scale, rhs, bounds=(0.0, np.inf), method="bvls")
        th = theta.copy()
        th[free] = sol.x / scale
        active = np.zeros(N_PARAMS, dtype=bool)
        active[free] = sol.active_mask != 0
        return th, active, rhs - Af @ th[free], scale

    free = ~fixed
    candidates = free.copy()  # what the log excites: the condition number's columns
    for _ in range(3):  # the std-error check may fix more parameters
        th, active, r, scale = solve(free)
        ok = free & ~active
        cov = _covariance(A[:, ok], r, A.shape[0] - int(free.sum()))
        se = np.full(N_PARAMS, np.nan)
        se[ok] = np.sqrt(np.diag(cov))
        weak = ok & (se > 0.5 * np.asarray(TYPICAL))
        if not weak.any():
            break
        for w in np.nonzero(weak)[0]:
            warnings.append(f"{names[w]} poorly excited (standard error {se[w]:.3g}, above half "
                            f"its typical value {TYPICAL[w]:g}); kept at the base value "
                            f"{theta[w]:g}")
        free &= ~weak
    theta = th
    for a in np.nonzero(active)[0]:
        warnings.append(f"{names[a]} at its bound 0 (the unconstrained fit is negative); "
                        f"fixed at 0")
    ok = free & ~active
    Ao = A[:, ok]
    # the condition of every excited column, those the checks then fixed or bounded included:
    # near-dependent columns end on a bound or with a large error, and then the rest alone
    # would look well conditioned
    Ac = A[:, candidates]
    sc = np.linalg.norm(Ac, axis=0)
    sc[sc == 0] = 1.0
    cond = float(np.linalg.cond(Ac / sc)) if candidates.any() else float("nan")
    r_free = b - A @ theta
    cov = _covariance(Ao, r_free, A.shape[0] - int(ok.sum()))
    stderr = np.full(N_PARAMS, np.nan)
    stderr[ok] = np.sqrt(np.diag(cov))
    stderr_blocks = np.full(N_PARAMS, np.nan)
    if ok.any():
        rhs = b - A[:, ~ok] @ theta[~ok]
        stderr_blocks[ok] = _jackknife(Ao, rhs, time_of_row, n)
    rms = np.array([float(np.sqrt(np.mean(r_free[joint_of_row == j] ** 2)))
                    if np.any(joint_of_row == j) else float("nan") for j in range(2)])
    if cond > 1e4:
        warnings.append(f"the scaled regressor is ill-conditioned (condition number {cond:.3g}):"
                        f" the reference does not separate the parameters well")
    return LinearFit(
        names=PARAM_NAMES, theta=theta, stderr=stderr, identified=ok.copy(),
        condition_number=cond, residual_rms=rms, excluded=excluded, mask=mask,
        warnings=tuple(warnings), cutoff_hz=cutoff, stderr_blocks=stderr_blocks,
        speed_threshold=v_min, latency=lat,
    )


def linear_torque(lin: LinearFit, log: _Log, base: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(measured, predicted)`` torque [N m], shape (n, 2), of the linear fit ``lin`` on
    ``log``: both through the fit's zero-phase filter (module docstring, steps 1-3), the
    prediction the nominal arm's inverse dynamics plus the regressor times the fitted
    parameters, :math:`\tau_0 + Y\theta`."""
    t, q, tau = log_arrays(log)
    dt = _log_dt(log)
    sos = signal.butter(FILTER_ORDER, lin.cutoff_hz, fs=1.0 / dt, output="sos")
    _, qs, dqs, ddqs, tau_c = _filtered_state(t, q, tau, dt, sos, lin.latency)
    Y, known = regressor(qs, dqs, ddqs, base.arm, base.actuator.coulomb_velocity)
    pred = known + Y @ np.asarray(lin.theta, dtype=float)
    return signal.sosfiltfilt(sos, tau_c, axis=0), signal.sosfiltfilt(sos, pred, axis=0)


def _covariance(A: np.ndarray, r: np.ndarray, dof: int) -> np.ndarray:
    """sigma^2 (A^T A)^-1 with sigma^2 = |r|^2 / dof (white-residual assumption)."""
    if A.shape[1] == 0:
        return np.zeros((0, 0))
    s2 = float(r @ r) / max(dof, 1)
    return s2 * np.linalg.pinv(A.T @ A)


def _jackknife(A: np.ndarray, b: np.ndarray, time_of_row: np.ndarray, n: int) -> np.ndarray:
    """Delete-one-block jackknife standard errors of the unconstrained LS solution."""
    block = np.minimum((time_of_row * N_BLOCKS) // max(n, 1), N_BLOCKS - 1)
    p = A.shape[1]
    gram = np.zeros((N_BLOCKS, p, p))
    rhs = np.zeros((N_BLOCKS, p))
    count = np.zeros(N_BLOCKS, dtype=np.int64)
    for k in range(N_BLOCKS):
        sel = block == k
        Ak = A[sel]
        gram[k], rhs[k], count[k] = Ak.T @ Ak, Ak.T @ b[sel], int(sel.sum())
    ests = []
    for k in range(N_BLOCKS):  # the normal equations without block k
        if count.sum() - count[k] <= p:
            continue
        ests.append(np.linalg.lstsq(gram.sum(0) - gram[k], rhs.sum(0) - rhs[k], rcond=None)[0])
    if len(ests) < 2:
        return np.full(A.shape[1], np.nan)
    e = np.asarray(ests)
    m = len(ests)
    return np.sqrt((m - 1) / m * np.sum((e - e.mean(0)) ** 2, axis=0))


