"""A rig modelled independently of the simulator, with another friction law, for testing
``twolink identify`` on data the simulator did not make.

Written here from the arm's equations (docs/design.md §1) in vectorised numpy, sharing no code
with ``twolink_gym``'s dynamics, sensing or kernel:

- plant: the Appendix A arm with a tip payload, reflected rotor inertia J_j on each joint's
  diagonal, viscous friction b_j q̇ and a **Stribeck** dry friction
  F_j(v) = (Fc_j + (Fs_j - Fc_j) exp(-(v / v_s)^2)) tanh(v / v_t), with v_t = 2 mrad/s: a
  static (breakaway) friction Fs above the Coulomb level Fc at low speed, and a steeper
  transition than the simulator's v / sqrt(v^2 + v_c^2) with v_c = 10 mrad/s;
- RK4 at 250 us; the torque held between control instants;
- Hall sensing: the angle floored to 2 pi / 4800 rad, sampled every 1 ms; the velocity the
  backward difference of two samples, through a 2nd-order low-pass (zeta = 0.9,
  omega0 = 30 rad/s) discretised by forward-Euler sub-steps (not the simulator's ZOH);
- control every 1.25 ms: PD + gravity compensation on the sampled angle and filtered
  velocity, with the nominal arm's gravity, saturated at 40 N m.

``run_rig`` logs what a real rig would: the control instants, the sampled angle the controller
read and the applied torque.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

L1, L2, M1, M2, G = 0.320, 0.360, 0.386, 0.722, 9.81
HALL = 2.0 * math.pi / 4800.0
TICK = 250e-6
SENSE_TICKS, CONTROL_TICKS = 4, 5  # 1 ms, 1.25 ms
TORQUE_LIMIT = 40.0


@dataclass(frozen=True)
class RigTruth:
    """The rig's true parameters (per joint pairs)."""

    rotor_inertia: tuple[float, float] = (0.214, 0.214)
    viscous: tuple[float, float] = (0.3, 0.3)
    coulomb: tuple[float, float] = (1.0, 1.0)
    static: tuple[float, float] = (1.3, 1.3)    # Stribeck breakaway level [N m]
    stribeck_speed: float = 0.05                # v_s [rad/s]
    payload: float = 0.0


def _accel(q: np.ndarray, dq: np.ndarray, tau: np.ndarray, p: RigTruth) -> np.ndarray:
    m2 = M2 + p.payload
    c2, s2 = math.cos(q[1]), math.sin(q[1])
    h = m2 * L1 * L2
    m11 = (M1 + m2) * L1 ** 2 + m2 * L2 ** 2 + 2.0 * h * c2 + p.rotor_inertia[0]
    m12 = m2 * L2 ** 2 + h * c2
    m22 = m2 * L2 ** 2 + p.rotor_inertia[1]
    cor = (-h * s2 * (2.0 * dq[0] * dq[1] + dq[1] ** 2), h * s2 * dq[0] ** 2)
    # V = (m1 + m2) g L1 cos q1 + m2 g L2 cos(q1 + q2): G = dV/dq
    g2 = -m2 * G * L2 * math.sin(q[0] + q[1])
    grav = (-(M1 + m2) * G * L1 * math.sin(q[0]) + g2, g2)
    rhs = np.empty(2)
    for j in range(2):
        v = dq[j]
        dry = (p.coulomb[j] + (p.static[j] - p.coulomb[j]) * math.exp(-(v / p.stribeck_speed)
                                                                       ** 2)) * math.tanh(v / 2e-3)
        rhs[j] = tau[j] - cor[j] - grav[j] - p.viscous[j] * v - dry
    det = m11 * m22 - m12 * m12
    return np.array([(m22 * rhs[0] - m12 * rhs[1]) / det, (m11 * rhs[1] - m12 * rhs[0]) / det])


def run_rig(truth: RigTruth, reference, duration: float = 30.0, kp: float = 100.0,
            kd: float = 10.0) -> dict[str, np.ndarray]:
    """Run the rig under PD + gravity on ``reference`` (an object with ``evaluate(t) ->
    (qd, dqd, ddqd)`` of shape (2,)) and return the log columns t, q1, q2, tau1, tau2."""
    n_ticks = int(round(duration / TICK))
    q0, dq0, _ = (np.asarray(a, dtype=float) for a in reference.evaluate(0.0))
    q, dq = q0.copy(), dq0.copy()
    sample = np.floor(q / HALL) * HALL
    prev = sample.copy()
    vel_f = dq0.copy()
    vel_d = np.zeros(2)
    tau = np.zeros(2)
    rows: list[tuple[float, float, float, float, float]] = []
    w0, zeta = 30.0, 0.9
    for k in range(n_ticks + 1):
        t = k * TICK
        if k % SENSE_TICKS == 0:
            prev, sample = sample, np.floor(q / HALL) * HALL
            raw = (sample - prev) / (SENSE_TICKS * TICK) if k else dq0
            for _ in range(10):  # the 2nd-order filter, forward Euler in 10 sub-steps
                h = SENSE_TICKS * TICK / 10
                acc = w0 * w0 * (raw - vel_f) - 2.0 * zeta * w0 * vel_d
                vel_f, vel_d = vel_f + h * vel_d, vel_d + h * acc
        if k % CONTROL_TICKS == 0:
            if k == n_ticks:
                break
            qd, dqd, _ = (np.asarray(a, dtype=float) for a in reference.evaluate(t))
            g2 = -M2 * G * L2 * math.sin(sample[0] + sample[1])
            grav = np.array([-(M1 + M2) * G * L1 * math.sin(sample[0]) + g2, g2])
            tau = np.clip(kp * (qd - sample) + kd * (dqd - vel_f) + grav, -TORQUE_LIMIT,
                          TORQUE_LIMIT)
            rows.append((t, sample[0], sample[1], tau[0], tau[1]))
        k1 = _accel(q, dq, tau, truth)
        k2 = _accel(q + 0.5 * TICK * dq, dq + 0.5 * TICK * k1, tau, truth)
        k3 = _accel(q + 0.5 * TICK * (dq + 0.5 * TICK * k1), dq + 0.5 * TICK * k2, tau, truth)
        k4 = _accel(q + TICK * (dq + 0.5 * TICK * k2), dq + TICK * k3, tau, truth)
        q = q + TICK * dq + TICK ** 2 / 6.0 * (k1 + k2 + k3)
        dq = dq + TICK / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    a = np.array(rows)
    return {"t": a[:, 0], "q1": a[:, 1], "q2": a[:, 2], "tau1": a[:, 3], "tau2": a[:, 4]}


def write_csv(path, cols: dict[str, np.ndarray]) -> None:
    """The log CSV of ``run_rig``'s columns (the format of ``twolink simulate --log``)."""
    names = ("t", "q1", "q2", "tau1", "tau2")
    data = np.column_stack([cols[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.17g")
