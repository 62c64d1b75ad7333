"""A rig that writes its log the way a real one does: for testing how ``twolink_gym.riglog`` and
``twolink_gym.logtime`` read real logs, against a truth known to round-off.

- **Plant**: the project's arm (``twolink_gym.dynamics.accel_terms_trig``, the elementwise
  function behind ``forward_dynamics``; the paper's ``ArmParams``) with a reflected rotor
  inertia J on each joint's diagonal, viscous friction b q' and the simulator's smooth Coulomb
  friction Fc q' / sqrt(q'^2 + v_c^2), v_c = 0.01 rad/s; RK4 at steps of at most
  :data:`MAX_STEP` between the controller's updates (the torque it commands is held from one
  update to the next: the rig's zero-order hold over the *actual* intervals).
- **Controller**: PD + the nominal arm's gravity around a Fourier reference, saturated at
  40 N m, on the angle it reads (the true angle, floored to ``resolution`` if given) and the
  true speed. It runs every ``period`` [s] of true time; ``late`` of its updates are late: the
  step to a late row is ``late_range`` periods (1.5 to 2.5, seeded). With ``schedule="timer"``
  the loop then returns to its schedule (skipping a slot it overran; the row after a late one
  comes early), with ``"sleep"`` it runs a period after each row (the schedule shifts). Rows
  may jitter by ``jitter`` [s] (std, clipped at 3 std) about their instant.
- **Clock**: the log's ``t`` is the controller's clock, ``t = t0 + (1 + clock_ppm 1e-6) s``
  for true time ``s``: the log's period is ``(1 + clock_ppm 1e-6) period``.
- **Log**: ``t``, the measured ``q1, q2`` (``zero="down"``: ``q1`` from the hanging position,
  ``q1_up - pi`` wrapped to [-pi, pi)), the commanded ``tau1, tau2``, the reference, the speed
  used, and with ``extra_columns`` two more columns a rig writes (a loop counter, currents).
  Stretches of true time ``gaps`` (start, length) [s] are not logged (the controller runs on).

:class:`RigRun` keeps the truth: the rows' true instants, which rows are late, early and after
a gap, and the state at any instant (:meth:`RigRun.state_at`), so tests can compare what the
reader made of the log with what happened.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from twolink_gym.dynamics import accel_terms_trig, forward_dynamics, gravity_terms_trig
from twolink_gym.params import ArmParams

MAX_STEP = 5e-4
"""Largest RK4 step of the plant [s]."""
VC = 0.01
"""Coulomb smoothing speed [rad/s] (the simulator's default)."""
LIMIT = 40.0
"""Torque limit [N m]."""
KP = (160.0, 90.0)
KD = (16.0, 9.0)
ARM = ArmParams()
ARM_CONSTANTS = ARM.dynamics_constants()  # a1, a2, a3, g b1, g b2: what the terms take


@dataclass(frozen=True)
class RigSpec:
    """What the rig is and how it logs (module docstring). Times in seconds."""

    period: float = 2e-3
    duration: float = 12.0
    clock_ppm: float = 45.0
    t0: float = 1000.0
    late: int = 12
    late_range: tuple[float, float] = (1.5, 2.5)
    schedule: str = "timer"
    jitter: float = 0.0
    gaps: tuple[tuple[float, float], ...] = ()
    zero: str = "up"
    extra_columns: bool = False
    resolution: float = 0.0
    seed: int = 0
    rotor_inertia: tuple[float, float] = (0.214, 0.214)
    viscous: tuple[float, float] = (0.3, 0.25)
    coulomb: tuple[float, float] = (1.0, 0.8)

    @property
    def log_period(self) -> float:
        """The period as the log's clock counts it [s]."""
        return self.period * (1.0 + self.clock_ppm * 1e-6)


def reference(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Fourier reference (n, 2) [rad] and its rate (n, 2) [rad/s] at clock times ``t``."""
    t = np.asarray(t, dtype=np.float64)
    w = 2.0 * np.pi * np.array([[0.31, 0.73], [0.47, 1.13]])  # joint x harmonic [rad/s]
    amp = np.array([[0.35, 0.12], [0.45, 0.15]])
    ph = np.array([[0.0, 1.0], [0.5, 2.0]])
    arg = w[None] * t[..., None, None] + ph[None]
    q = np.array([np.pi / 2, 0.2]) + np.sum(amp * np.sin(arg), axis=-1)
    dq = np.sum(amp * w * np.cos(arg), axis=-1)
    return q, dq


def _accel(q1: float, q2: float, d1: float, d2: float, u1: float, u2: float,
           spec: RigSpec) -> tuple[float, float]:
    b, fc, J = spec.viscous, spec.coulomb, spec.rotor_inertia
    f1 = b[0] * d1 + fc[0] * d1 / math.sqrt(d1 * d1 + VC * VC)
    f2 = b[1] * d2 + fc[1] * d2 / math.sqrt(d2 * d2 + VC * VC)
    return accel_terms_trig(math.sin(q1), math.sin(q1 + q2), math.sin(q2), math.cos(q2), d1, d2,
                            u1 - f1, u2 - f2, *ARM_CONSTANTS, ARM.coriolis_mode, J[0], J[1])


def _rk4(x: tuple[float, float, float, float], u: tuple[float, float], h: float,
         spec: RigSpec) -> tuple[float, float, float, float]:
    q1, q2, d1, d2 = x
    a1, a2 = _accel(q1, q2, d1, d2, *u, spec)
    b1, b2 = _accel(q1 + 0.5 * h * d1, q2 + 0.5 * h * d2, d1 + 0.5 * h * a1, d2 + 0.5 * h * a2,
                    *u, spec)
    c1, c2 = _accel(q1 + 0.5 * h * (d1 + 0.5 * h * a1), q2 + 0.5 * h * (d2 + 0.5 * h * a2),
                    d1 + 0.5 * h * b1, d2 + 0.5 * h * b2, *u, spec)
    e1, e2 = _accel(q1 + h * (d1 + 0.5 * h * b1), q2 + h * (d2 + 0.5 * h * b2),
                    d1 + h * c1, d2 + h * c2, *u, spec)
    return (q1 + h * (d1 + h * (a1 + b1 + c1) / 6.0),
            q2 + h * (d2 + h * (a2 + b2 + c2) / 6.0),
            d1 + h * (a1 + 2.0 * b1 + 2.0 * c1 + e1) / 6.0,
            d2 + h * (a2 + 2.0 * b2 + 2.0 * c2 + e2) / 6.0)


def rk4_batch(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, h: np.ndarray,
              spec: RigSpec) -> tuple[np.ndarray, np.ndarray]:
    """One RK4 step of ``h`` (k,) [s] from (k, 2) states under held torques (k, 2), batched
    through ``forward_dynamics``."""
    h = np.asarray(h, dtype=np.float64)[:, None]
    b, fc = np.array(spec.viscous), np.array(spec.coulomb)

    def acc(qq: np.ndarray, vv: np.ndarray) -> np.ndarray:
        fric = b * vv + fc * vv / np.sqrt(vv * vv + VC * VC)
        return forward_dynamics(qq, vv, tau - fric, ARM, spec.rotor_inertia)

    a = acc(q, dq)
    bb = acc(q + 0.5 * h * dq, dq + 0.5 * h * a)
    c = acc(q + 0.5 * h * (dq + 0.5 * h * a), dq + 0.5 * h * bb)
    e = acc(q + h * (dq + 0.5 * h * bb), dq + h * c)
    return (q + h * (dq + h * (a + bb + c) / 6.0), dq + h * (a + 2.0 * bb + 2.0 * c + e) / 6.0)


def _instants(spec: RigSpec, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """True update instants [s] and a flag per update: late."""
    T = spec.period
    n_slots = int(spec.duration / T)
    lo, hi = spec.late_range
    # late slots: away from the ends and from each other
    candidates = np.arange(10, n_slots - 10, 5)
    late_slots = set(rng.choice(candidates, size=spec.late, replace=False).tolist()) \
        if spec.late else set()
    extra = {k: rng.uniform(lo, hi) - 1.0 for k in sorted(late_slots)}  # periods late

    def jit() -> float:
        if spec.jitter == 0.0:
            return 0.0
        return float(np.clip(rng.normal(0.0, spec.jitter), -3 * spec.jitter, 3 * spec.jitter))

    times, late = [], []
    if spec.schedule == "timer":
        for k in range(n_slots):
            s = k * T
            if times and times[-1] >= s - 0.05 * T:  # the loop overran this slot
                continue
            if k in extra:
                times.append(s + extra[k] * T)
                late.append(True)
            else:
                times.append(s + jit())
                late.append(False)
    elif spec.schedule == "sleep":
        s, k = 0.0, 0
        while s < spec.duration - T:
            times.append(s)
            late.append(k in extra)
            k += 1
            s = times[-1] + (1.0 + extra[k]) * T if k in extra else times[-1] + T + jit()
    else:
        raise ValueError(f"schedule must be 'timer' or 'sleep', got {spec.schedule!r}")
    return np.array(times), np.array(late)


@dataclass
class RigRun:
    """A run of the rig: the logged columns and the truth behind them."""

    spec: RigSpec
    columns: dict[str, np.ndarray]
    instants: np.ndarray  # true time of every logged row [s]
    late_rows: tuple[int, ...]  # 1-based data rows that came late (injected)
    gap_rows: tuple[int, ...]  # 1-based data rows after a gap
    nodes: np.ndarray  # (N,) true times of the integrator's nodes [s]
    node_state: np.ndarray  # (N, 4) q1, q2, dq1, dq2 at them
    node_tau: np.ndarray  # (N, 2) torque held from each node to the next
    node_ddq_max: float  # max |q''| over the nodes [rad/s^2]
    update_times: np.ndarray = field(repr=False)  # true instants of every update [s]
    update_tau: np.ndarray = field(repr=False)  # (U, 2) torque from each update on [N m]

    def true_time(self, t: np.ndarray) -> np.ndarray:
        """True time [s] of log-clock times ``t``."""
        return (np.asarray(t, dtype=np.float64) - self.spec.t0) / (1.0 + self.spec.clock_ppm
                                                                    * 1e-6)

    def log_time(self, s: np.ndarray) -> np.ndarray:
        """Log-clock time of true times ``s`` [s]."""
        return self.spec.t0 + (1.0 + self.spec.clock_ppm * 1e-6) * np.asarray(s, np.float64)

    def state_at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The true (q, dq) (k, 2) [rad, rad/s] at log-clock times ``t`` (k,), upward zero: one
        RK4 step from the last node before each (no torque switch in between)."""
        s = self.true_time(t)
        j = np.clip(np.searchsorted(self.nodes, s, side="right") - 1, 0, self.nodes.size - 1)
        x = self.node_state[j]
        return rk4_batch(x[:, :2], x[:, 2:], self.node_tau[j], s - self.nodes[j], self.spec)

    def torque_at(self, t: np.ndarray) -> np.ndarray:
        """The torque (k, 2) [N m] acting at log-clock times ``t`` (k,)."""
        s = self.true_time(t)
        j = np.clip(np.searchsorted(self.update_times, s, side="right") - 1, 0,
                    self.update_times.size - 1)
        return self.update_tau[j]

    def write_csv(self, path: Path) -> Path:
        """The log as a rig writes it: a header and one row per logged update, ``%.17g``."""
        names = list(self.columns)
        table = np.column_stack([self.columns[n] for n in names])
        np.savetxt(path, table, delimiter=",", header=",".join(names), comments="",
                   fmt="%.17g")
        return path


def run_rig(spec: RigSpec = RigSpec()) -> RigRun:
    """Run the rig of ``spec`` and return its log and the truth (module docstring)."""
    rng = np.random.default_rng(spec.seed)
    times, late = _instants(spec, rng)
    q_ref0, _ = reference(np.array([spec.t0]))
    x = (float(q_ref0[0, 0]), float(q_ref0[0, 1]), 0.0, 0.0)
    clock = spec.t0 + (1.0 + spec.clock_ppm * 1e-6) * times
    q_des, dq_des = reference(clock)
    meas, speed, taus = [], [], []
    nodes, node_state, node_tau = [], [], []
    ddq_max = 0.0
    res = spec.resolution
    qd, dqd = q_des.tolist(), dq_des.tolist()
    for i, s in enumerate(times):
        q1, q2 = x[0], x[1]
        if res > 0:
            q1, q2 = res * math.floor(q1 / res), res * math.floor(q2 / res)
        g1, g2 = gravity_terms_trig(math.sin(q1), math.sin(q1 + q2), *ARM_CONSTANTS[3:])
        u = (min(max(KP[0] * (qd[i][0] - q1) + KD[0] * (dqd[i][0] - x[2]) + g1, -LIMIT),
                 LIMIT),
             min(max(KP[1] * (qd[i][1] - q2) + KD[1] * (dqd[i][1] - x[3]) + g2, -LIMIT),
                 LIMIT))
        meas.append((q1, q2))
        speed.append((x[2], x[3]))
        taus.append(u)
        end = times[i + 1] if i + 1 < times.size else s + spec.period
        n = max(1, math.ceil((end - s) / MAX_STEP - 1e-9))
        h = (end - s) / n
        for k in range(n):
            nodes.append(s + k * h)
            node_state.append(x)
            node_tau.append(u)
            a = _accel(*x, *u, spec)
            ddq_max = max(ddq_max, abs(a[0]), abs(a[1]))
            x = _rk4(x, u, h, spec)
    q_log = np.array(meas)
    q_des_log = q_des.copy()
    if spec.zero == "down":
        for arr in (q_log, q_des_log):
            arr[:, 0] = np.mod(arr[:, 0], 2.0 * np.pi) - np.pi  # wrap(q1 - pi) to [-pi, pi)
    elif spec.zero != "up":
        raise ValueError(f"zero must be 'up' or 'down', got {spec.zero!r}")
    tau = np.array(taus)
    logged = np.ones(times.size, dtype=bool)
    for g0, glen in spec.gaps:
        logged &= ~((times >= g0) & (times < g0 + glen))
    cols = {"t": clock, "q1": q_log[:, 0], "q2": q_log[:, 1], "tau1": tau[:, 0],
            "tau2": tau[:, 1]}
    if spec.extra_columns:
        cols["loop"] = np.arange(times.size, dtype=np.float64)
    cols.update({"q1_des": q_des_log[:, 0], "q2_des": q_des_log[:, 1],
                 "dq1_meas": np.array(speed)[:, 0], "dq2_meas": np.array(speed)[:, 1]})
    if spec.extra_columns:
        cols["current1"] = tau[:, 0] / 3.6
        cols["current2"] = tau[:, 1] / 3.6
    cols = {k: v[logged] for k, v in cols.items()}
    rows = np.flatnonzero(logged)  # update index of each data row
    late_rows = tuple(int(r) + 1 for r, k in enumerate(rows) if late[k] and r > 0
                      and rows[r - 1] == k - 1)
    gap_rows = tuple(int(r) + 1 for r in range(1, rows.size) if rows[r] != rows[r - 1] + 1)
    return RigRun(spec=spec, columns=cols, instants=times[logged], late_rows=late_rows,
                  gap_rows=gap_rows, nodes=np.array(nodes), node_state=np.array(node_state),
                  node_tau=np.array(node_tau), node_ddq_max=ddq_max, update_times=times,
                  update_tau=tau)


def replay(run: RigRun, grid: np.ndarray, tau: np.ndarray, starts: np.ndarray, rows: int,
           start_times: np.ndarray | None = None) -> np.ndarray:
    """Open-loop replays of the arm on a uniform log-clock ``grid`` (m,) [s] under ``tau``
    (m, 2) held over each grid step, one from each of ``starts`` (W,) grid rows for ``rows``
    grid steps, from the true state at ``start_times`` (W,) [s, log clock; default the grid's
    instants]: the angles (W, rows + 1, 2) at the grid instants. All arms are batched through
    ``forward_dynamics``, RK4 at steps of at most :data:`MAX_STEP` of true time."""
    q, dq = run.state_at(grid[starts] if start_times is None else start_times)
    period = (grid[-1] - grid[0]) / (grid.size - 1) / (1.0 + run.spec.clock_ppm * 1e-6)
    n = max(1, math.ceil(period / MAX_STEP - 1e-9))
    h = np.full(starts.size, period / n)
    out = [q]
    for k in range(rows):
        u = tau[starts + k]
        for _ in range(n):
            q, dq = rk4_batch(q, dq, u, h, run.spec)
        out.append(q)
    return np.stack(out, axis=1)
