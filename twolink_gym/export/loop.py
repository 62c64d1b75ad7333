"""Run an external controller AS the simulator's controller, sample by sample.

:func:`run_in_loop` closes the loop around any controller that lives outside the kernel --
the exported C (:class:`CControllerBank`), a C residual controller, a model on another
process -- with the simulator's physics, sensing and timing unchanged (docs/design.md §2):

- the arms are a :class:`~twolink_gym.rollout.BatchSimulator` with the ``passive``
  controller (zero torque, no state), and the external torque enters as the injected
  residual (``set_residual``), which the kernel adds to the law's output *before* the
  actuator limit: the plant sees exactly ``sat(tau)``, the torque saturated at the
  scenario's limit, as it would see a built-in controller's;
- the external controller gets every Hall sample, in order, as the sensor delivers it (the
  quantised angle, before any filter): at control step ``k`` (t = k Tc) the samples taken
  since the previous control step (in ``(t - Tc, t]``; at k = 0 the one at t = 0). With the
  paper's timing (sensing 1 ms, control 1.25 ms, plant step 250 us: ticks of 4 and 5) one
  or two samples fall between two control instants.

The kernel holds only the latest sample (``layout.S_QPREV``), so the harness cannot read an
earlier one from the state at a control instant. It steps the same world on a finer control
grid instead: the scenario's ``timing.control_period_us`` becomes the greatest common divisor
of the sensing and control periods (250 us for the paper), and the simulator is stepped from
event to event (each sensing instant, each control instant) with the external torque held
over the control period. The plant takes the same RK4 steps with the same torque, so the
world is the one the reference run sees, bit for bit. Every sample read is checked against
the Hall quantisation of the true angle at its instant (``ValueError`` otherwise). The
kernel's own lost-tracking check runs on the fine grid, so it is switched off there and made
by the harness at each control instant (the same test: ``|q_d - q| > limits.max_error``);
a torque that is NaN (or infinite with no limit) stops the arm as diverged, as the kernel
stops an arm whose command is NaN.

The callback::

    control(k, t, samples, qd, dqd, ddqd) -> tau

``k`` the control step, ``t = k Tc`` [s]; ``samples`` (n_arms, m, 2) the Hall samples [rad]
since the last call in time order (m = 1 or 2 with the paper's timing; the last at or before
``t``); ``qd``, ``dqd``, ``ddqd`` (n_arms, 2) the reference at ``t`` [rad, rad/s, rad/s^2],
exactly as the kernel evaluates it; returns the torque command (n_arms, 2) [N m]. Rows of arms
that have stopped (``LoopRun.status``) are still passed and their torques ignored. ``init(q0,
dq0)``, if given, is called once before t = 0 with the plant's start (n_arms, 2) [rad, rad/s].

:func:`run_reference` runs the same worlds with a built-in compiled controller; both return a
:class:`LoopRun`, so runs compare field by field.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from .. import layout as L
from ..errors import InputError
from ..rollout import BatchSimulator, check_t_start, metrics_or_inf, n_control_steps, per_arm
from ..scenarios import Scenario, get_scenario
from ..sensing import quantize
from .cbuild import CController

__all__ = ["CControllerBank", "ControlFn", "InitFn", "LoopRun", "run_in_loop", "run_reference"]

ControlFn = Callable[[int, float, np.ndarray, np.ndarray, np.ndarray, np.ndarray], Any]
"""``control(k, t, samples, qd, dqd, ddqd) -> tau`` (see the module docstring)."""

InitFn = Callable[[np.ndarray, np.ndarray], None]
"""``init(q0, dq0)``: the plant's start (n_arms, 2) [rad, rad/s], before t = 0."""


@dataclass
class LoopRun:
    """One closed-loop run of N arms over n control steps.

    ``t`` (n,) [s]; ``tau`` (N, n, 2) the torque the plant got [N m] (after the limit),
    ``q`` the true angle and ``q_des`` the reference [rad] (N, n, 2) at each control instant,
    NaN past an arm's ``steps_done``; ``status`` (N,) the ``layout.STATUS_*`` code at the end
    (0: ran through); ``metrics`` one dict per arm, as ``Rollout.metrics``
    (:func:`twolink_gym.rollout.metrics_or_inf`); ``q_meas``, ``dq_meas`` (N, n, 2) what a
    built-in controller saw (reference runs only, else None); ``samples_checked`` the Hall
    samples the harness checked (in-loop runs).
    """

    t: np.ndarray
    tau: np.ndarray
    q: np.ndarray
    q_des: np.ndarray
    steps_done: np.ndarray
    status: np.ndarray
    metrics: list[dict[str, Any]]
    q_meas: np.ndarray | None = None
    dq_meas: np.ndarray | None = None
    samples_checked: int = 0

    @property
    def diverged(self) -> np.ndarray:
        """Boolean (N,): the arm stopped before the end."""
        return self.status != L.STATUS_OK


def _n_arms(n_arms: int | None, *values: Any) -> int:
    lens = [len(v) for v in values if isinstance(v, (list, tuple))]
    if n_arms is not None:
        return n_arms
    return lens[0] if lens else 1


def _fine(scen: Scenario) -> tuple[Scenario, int]:
    """The scenario on the fine control grid (gcd of sensing and control periods, lost-tracking
    check off) and the control period in plant ticks."""
    if scen.sensing.mode != "hall":
        raise InputError(f"scenarios: {scen.name!r} uses exact sensing; the loop feeds Hall "
                         "samples (use a scenario with [sensing] mode = \"hall\")")
    step = scen.plant_step_us
    tc = scen.timing.control_period_us
    g = math.gcd(scen.sensing.period_us, tc)
    fine = scen.replace(timing={"control_period_us": g, "plant_step_us": step},
                        limits={"max_error": math.inf})
    return fine, tc // step


def _metrics(t: np.ndarray, q: np.ndarray, qd: np.ndarray, tau: np.ndarray, done: np.ndarray,
             status: np.ndarray, tmax: np.ndarray, t_start: float) -> list[dict[str, Any]]:
    out = []
    for i in range(q.shape[0]):
        d = int(done[i])
        out.append(metrics_or_inf(t[:d], q[i, :d], qd[i, :d], tau[i, :d], tmax[i], t_start,
                                  bool(status[i] != L.STATUS_OK)))
    return out


def run_in_loop(control: ControlFn, scenarios: Any = "paper", seeds: Any = 0,
                trajectories: Any = None, duration: float = 10.0, *,
                n_arms: int | None = None, init: InitFn | None = None, q0: Any = None,
                dq0: Any = None, t_start: float = 0.0) -> LoopRun:
    """Close the loop of ``n_arms`` simulated arms around the external ``control``.

    ``scenarios`` (one or one per arm; Hall sensing; timing shared), ``seeds`` (the world of
    each arm, as :class:`~twolink_gym.rollout.BatchSimulator`), ``trajectories``,
    ``duration`` [s], ``q0``/``dq0`` and ``t_start`` [s] as :func:`twolink_gym.simulate`.
    ``control`` and ``init`` as the module docstring. Returns the :class:`LoopRun`; the
    reference is :func:`run_reference` on the same arguments.
    """
    if not callable(control):
        raise InputError(f"control must be a callable control(k, t, samples, qd, dqd, ddqd), "
                         f"got {type(control).__name__}")
    if init is not None and not callable(init):
        raise InputError(f"init must be a callable init(q0, dq0) or None, got "
                         f"{type(init).__name__}")
    n = _n_arms(n_arms, scenarios, seeds, trajectories)
    base = [get_scenario(s) for s in per_arm("scenarios", scenarios, n)]
    fines = [_fine(s) for s in base]
    n_ctrl = fines[0][1]
    period = base[0].control_period
    n_steps = n_control_steps(duration, period)
    t_start = check_t_start(t_start, n_steps, period)
    emax = base[0].limits.max_error
    sim = BatchSimulator("passive", [f for f, _ in fines], trajectories, n_arms=n, seeds=seeds,
                         parallel=False)
    sim.reset(q0, dq0)
    h = float(sim.fcfg[L.F_DT])
    res = float(sim.fcfg[L.F_RES])
    n_sens = int(sim.icfg[L.I_SENS_TICKS])
    fine = int(sim.icfg[L.I_CTRL_TICKS])
    tmax = sim.torque_limit
    t = (np.arange(n_steps) * n_ctrl) * h  # as the kernel computes it: tick * h
    ref = [tr.evaluate(t) for tr in sim.trajectories]
    qd_all, dqd_all, ddqd_all = (np.ascontiguousarray(np.stack([r[i] for r in ref]))
                                 for i in range(3))
    q_rec = np.full((n, n_steps, 2), np.nan)
    qd_rec = np.full((n, n_steps, 2), np.nan)
    tau_rec = np.full((n, n_steps, 2), np.nan)
    done = np.zeros(n, dtype=np.int64)
    buffers: dict[int, np.ndarray] = {}
    checked = 0

    def read_sample() -> np.ndarray:
        nonlocal checked
        sample = sim.sens[:, L.S_QPREV:L.S_QPREV + 2].copy()
        ok = sim.status == L.STATUS_OK
        expect = quantize(sim.x[ok, 0:2], res)
        if not np.array_equal(sample[ok], expect):
            raise InputError("the Hall sample in the simulator's state is not the quantised "
                             "true angle at its instant: the harness's tick schedule is off")
        checked += int(ok.sum())
        return sample

    if init is not None:
        init(sim.x[:, 0:2].copy(), sim.x[:, 2:4].copy())
    pending = [read_sample()]  # the sample at t = 0 (the sensor's start)
    for k in range(n_steps):
        c = k * n_ctrl
        ok = sim.status == L.STATUS_OK
        lost = ok & np.any(np.abs(qd_all[:, k] - sim.x[:, 0:2]) > emax, axis=1)
        sim.status[lost] = L.STATUS_LOST_TRACKING  # the kernel's check, at the control instant
        samples = np.stack(pending, axis=1)
        tau = np.asarray(control(k, float(t[k]), samples, qd_all[:, k], dqd_all[:, k],
                                 ddqd_all[:, k]), dtype=np.float64)
        if tau.shape != (n, 2):
            raise InputError(f"control returned shape {tau.shape}; it must return the torques "
                             f"(n_arms, 2) = ({n}, 2)")
        sat = np.minimum(tmax, np.maximum(-tmax, tau))
        bad = np.isnan(tau).any(axis=1) | ~np.isfinite(sat).all(axis=1)
        sim.status[bad & (sim.status == L.STATUS_OK)] = L.STATUS_DIVERGED
        sim.set_residual(np.where(bad[:, None], 0.0, sat))
        pending = []
        pos = c
        first_sense = (c // n_sens + 1) * n_sens
        stops = [*range(first_sense, c + n_ctrl, n_sens), c + n_ctrl]
        for j, end in enumerate(stops):
            m = (end - pos) // fine
            if j == 0:
                out = buffers.get(m)
                if out is None:
                    out = buffers[m] = np.empty((n, m, L.N_REC_COMPACT))
                rec, took = sim.step(m, record="compact", out=out)
                assert rec is not None  # a compact record was asked for
                row = took >= 1
                q_rec[row, k] = rec[row, 0, L.RC_Q:L.RC_Q + 2]
                qd_rec[row, k] = rec[row, 0, L.RC_QD:L.RC_QD + 2]
                tau_rec[row, k] = rec[row, 0, L.RC_TAU:L.RC_TAU + 2]
                done[row] = k + 1
            else:
                sim.step(m, record=False)
            pos = end
            if end % n_sens == 0:
                pending.append(read_sample())
        if not np.any(sim.status == L.STATUS_OK):
            break
    if not np.array_equal(qd_rec[~np.isnan(qd_rec)], qd_all[~np.isnan(qd_rec)]):
        raise InputError("the reference given to control differs from the kernel's")
    return LoopRun(t=t, tau=tau_rec, q=q_rec, q_des=qd_rec, steps_done=done,
                   status=sim.status.copy(),
                   metrics=_metrics(t, q_rec, qd_rec, tau_rec, done, sim.status, tmax, t_start),
                   samples_checked=checked)


def run_reference(controllers: Any = "ncsmc", scenarios: Any = "paper", seeds: Any = 0,
                  trajectories: Any = None, duration: float = 10.0, *,
                  n_arms: int | None = None, q0: Any = None, dq0: Any = None,
                  t_start: float = 0.0) -> LoopRun:
    """The same worlds as :func:`run_in_loop` with built-in compiled ``controllers`` (one, or
    one per arm: names or :class:`~twolink_gym.controllers.KernelController`)."""
    n = _n_arms(n_arms, controllers, scenarios, seeds, trajectories)
    sim = BatchSimulator(controllers, scenarios, trajectories, n_arms=n, seeds=seeds,
                         parallel=False)
    sim.reset(q0, dq0)
    period = sim.control_period
    n_steps = n_control_steps(duration, period)
    t_start = check_t_start(t_start, n_steps, period)
    rec, done = sim.step(n_steps, record=True)
    assert rec is not None  # a full record was asked for
    t = (np.arange(n_steps) * int(sim.icfg[L.I_CTRL_TICKS])) * float(sim.fcfg[L.F_DT])
    f = lambda i: rec[:, :, i:i + 2].copy()  # noqa: E731
    return LoopRun(t=t, tau=f(L.R_TAU), q=f(L.R_Q), q_des=f(L.R_QD), steps_done=done,
                   status=sim.status.copy(),
                   metrics=_metrics(t, f(L.R_Q), f(L.R_QD), f(L.R_TAU), done, sim.status,
                                    sim.torque_limit, t_start),
                   q_meas=f(L.R_QM), dq_meas=f(L.R_DQM))


class CControllerBank:
    """Exported C controllers as a :func:`run_in_loop` callback: one ``twolink_state`` per arm.

    ``libraries``: one shared library (path, or a loaded :class:`CController` /
    ``ctypes.CDLL``) for every arm, or one per arm (arms may share a library; each has its own
    state). All must be of one real type (double or float32). Pass the bank as ``control``
    and its :meth:`init` as ``init``. With ``log_measured=True`` each control call records
    what each C controller's law used (``twolink_measured``): :attr:`measured` (n_calls,
    n_arms, 4) = q1, q2, dq1, dq2 [rad, rad/s], to compare with a reference run's
    ``q_meas``/``dq_meas``. After a fault (``twolink_fault``) the arm's torque is NaN, which
    stops it as diverged, as the kernel stops an arm on the same checks.
    """

    def __init__(self, libraries: Any, n_arms: int | None = None, *,
                 log_measured: bool = False) -> None:
        n = _n_arms(n_arms, libraries)
        loaded: dict[Any, CController] = {}
        ctrls = []
        for lib in per_arm("libraries", libraries, n):
            if isinstance(lib, CController):
                ctrls.append(CController(lib.lib))
                continue
            key = os.fspath(lib) if isinstance(lib, (str, os.PathLike)) else id(lib)
            if key not in loaded:
                loaded[key] = CController(lib)
            ctrls.append(CController(loaded[key].lib))
        dtypes = {c.dtype for c in ctrls}
        if len(dtypes) != 1:
            raise InputError("libraries: all must be of one real type (double or float32)")
        self.controllers: list[CController] = ctrls
        self.n_arms = n
        self.dtype = ctrls[0].dtype
        dt = self.dtype
        self._ref = np.zeros((3, n, 2), dtype=dt)
        self._tau = np.zeros((n, 2), dtype=dt)
        self._meas = np.zeros((n, 4), dtype=dt)
        self._samples = np.zeros((n, 8, 2), dtype=dt)
        size = dt.itemsize
        self._rows = [(c.lib.twolink_sense, c.lib.twolink_control, c.lib.twolink_fault,
                       c.lib.twolink_measured, c.state.ctypes.data) for c in ctrls]
        base_ref = self._ref.ctypes.data
        self._ref_p = [(base_ref + 2 * i * size, base_ref + 2 * (n + i) * size,
                        base_ref + 2 * (2 * n + i) * size) for i in range(n)]
        self._tau_p = [self._tau.ctypes.data + 2 * i * size for i in range(n)]
        self._meas_p = [(self._meas.ctypes.data + 4 * i * size,
                         self._meas.ctypes.data + (4 * i + 2) * size) for i in range(n)]
        self.log_measured = bool(log_measured)
        self._log: list[np.ndarray] = []

    def init(self, q0: np.ndarray, dq0: np.ndarray) -> None:
        """``twolink_init`` of every arm with its start (n_arms, 2) [rad, rad/s]."""
        for i, c in enumerate(self.controllers):
            c.init(q0[i], dq0[i])
        self._log = []

    def __call__(self, k: int, t: float, samples: np.ndarray, qd: np.ndarray, dqd: np.ndarray,
                 ddqd: np.ndarray) -> np.ndarray:
        m = samples.shape[1]
        if m > self._samples.shape[1]:
            self._samples = np.zeros((self.n_arms, m, 2), dtype=self.dtype)
        buf = self._samples[:, :m]
        np.copyto(buf, samples, casting="unsafe")
        base, size = self._samples.ctypes.data, self.dtype.itemsize
        stride = self._samples.shape[1] * 2 * size
        np.copyto(self._ref[0], qd, casting="unsafe")
        np.copyto(self._ref[1], dqd, casting="unsafe")
        np.copyto(self._ref[2], ddqd, casting="unsafe")
        faults = np.zeros(self.n_arms, dtype=bool)
        for i, (sense, ctrl, fault, measured, sp) in enumerate(self._rows):
            for j in range(m):
                sense(sp, base + i * stride + 2 * j * size)
            a, b, c = self._ref_p[i]
            ctrl(sp, a, b, c, self._tau_p[i])
            if self.log_measured:
                measured(sp, *self._meas_p[i])
            faults[i] = fault(sp) != 0
        if self.log_measured:
            self._log.append(self._meas.astype(np.float64))
        tau = self._tau.astype(np.float64)
        tau[faults] = np.nan
        return tau

    @property
    def measured(self) -> np.ndarray:
        """What each law used at each control call so far, (n_calls, n_arms, 4)."""
        return np.array(self._log).reshape(-1, self.n_arms, 4)
