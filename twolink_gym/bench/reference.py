"""The ideal-scenario closed loop re-derived in plain Python, independently of the package.

The speed benchmark (:mod:`twolink_gym.bench.speed`) times two plain-Python simulations of the
same closed loop as the kernel's "ideal" scenario, and checks both against the kernel's
rollout: scipy's ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10) across each 1.25 ms control
period with the torque held, and a pure-Python RK4 on the kernel's own grid (5 steps of
250 us per control step). Only the arm's and gains' default values and the reference
trajectory come from :mod:`twolink_gym`; the plant and the control laws are written here from
the paper's equations.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, SupportsFloat

import numpy as np
from scipy.integrate import solve_ivp

from ..controllers import PDGains
from ..params import ArmParams, Gains
from ..trajectories import Sinusoid
from .common import repeat, summary

__all__ = ["CONTROL_PERIOD", "PLANT_STEP", "PlainLoop", "reference", "run_pure_python_rk4",
           "run_solve_ivp"]

CONTROL_PERIOD = 1.25e-3  # s, the scenarios' 800 Hz control rate
PLANT_STEP = 250e-6  # s, the kernel's RK4 step without the current loop


def _same(gain: SupportsFloat | tuple[float, float]) -> float:
    """A default gain, which is one number for both joints."""
    if isinstance(gain, tuple):
        raise TypeError(f"PlainLoop takes a default gain the same on both joints, not {gain}")
    return float(gain)


class PlainLoop:
    """The ideal-scenario closed loop re-written from the paper's equations in plain Python.

    Plant: Appendix A arm (Lagrange Coriolis), no actuator, friction or torque limit. The
    controller reads the exact state at each control step. NCSMC (alpha = 1, switching on
    sign(e)) or PD + gravity compensation, with the controller's model equal to the plant.
    """

    def __init__(self, law: str = "ncsmc") -> None:
        arm = ArmParams()
        self.L1, self.L2, self.m1, self.m2, self.g = arm.L1, arm.L2, arm.m1, arm.m2, arm.g
        self.law = law
        if law == "ncsmc":
            gn = Gains()
            self.k1, self.k2, self.kr = _same(gn.k1), _same(gn.k2), _same(gn.Kr)
            self.mu1, self.mu2 = _same(gn.mu1), _same(gn.mu2)
        else:
            gp = PDGains()
            self.kp, self.kd = _same(gp.Kp), _same(gp.Kd)

    def _gravity(self, q1: float, q2: float) -> tuple[float, float]:
        g2 = -self.m2 * self.g * self.L2 * math.sin(q1 + q2)
        return -(self.m1 + self.m2) * self.g * self.L1 * math.sin(q1) + g2, g2

    def _mcg(self, q1: float, q2: float, dq1: float, dq2: float
             ) -> tuple[float, float, float, float, float]:
        h = self.m2 * self.L1 * self.L2
        c, s = math.cos(q2), math.sin(q2)
        m22 = self.m2 * self.L2 * self.L2
        m12 = m22 + h * c
        m11 = (self.m1 + self.m2) * self.L1 * self.L1 + m22 + 2.0 * h * c
        c1 = -h * s * (2.0 * dq1 * dq2 + dq2 * dq2)
        c2 = h * s * dq1 * dq1
        g1, g2 = self._gravity(q1, q2)
        return m11, m12, m22, c1 + g1, c2 + g2

    def accel(self, q1: float, q2: float, dq1: float, dq2: float, t1: float, t2: float
              ) -> tuple[float, float]:
        """Joint accelerations M(q)^-1 (tau - C(q, dq) dq - G(q)) under the torques t1, t2."""
        m11, m12, m22, n1, n2 = self._mcg(q1, q2, dq1, dq2)
        r1, r2 = t1 - n1, t2 - n2
        inv = 1.0 / (m11 * m22 - m12 * m12)
        return (m22 * r1 - m12 * r2) * inv, (m11 * r2 - m12 * r1) * inv

    def rhs(self, t: float, x: Sequence[float], t1: float, t2: float) -> list[float]:
        """d/dt of the state x = (q1, q2, dq1, dq2) under held torques (``solve_ivp``'s form)."""
        a1, a2 = self.accel(x[0], x[1], x[2], x[3], t1, t2)
        return [x[2], x[3], a1, a2]

    def torque(self, q: Sequence[float], dq: Sequence[float], qd: Sequence[float],
               dqd: Sequence[float], ddqd: Sequence[float]) -> tuple[float, float]:
        """Torque on the exact state. With alpha = 1 and switching on sign(e) (Eq. 11) the
        NCSMC law does not depend on the surface integral, so there is no controller state."""
        e = (qd[0] - q[0], qd[1] - q[1])
        de = (dqd[0] - dq[0], dqd[1] - dq[1])
        if self.law == "pd":
            g1, g2 = self._gravity(q[0], q[1])
            return self.kp * e[0] + self.kd * de[0] + g1, self.kp * e[1] + self.kd * de[1] + g2
        u = [0.0, 0.0]
        for j in range(2):
            lin = self.k1 * e[j] + self.k2 * de[j]
            sw = float((e[j] > 0) - (e[j] < 0))
            u[j] = ddqd[j] + lin + self.kr * sw - self.mu1 * e[j] - self.mu2 * de[j]
        m11, m12, m22, n1, n2 = self._mcg(q[0], q[1], dq[0], dq[1])
        return m11 * u[0] + m12 * u[1] + n1, m12 * u[0] + m22 * u[1] + n2


def reference(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The default sinusoid's (q_d, dq_d, ddq_d) at the first ``n`` control instants."""
    return Sinusoid().evaluate(np.arange(n) * CONTROL_PERIOD)


def run_solve_ivp(law: str, n: int) -> dict[str, Any]:
    """The closed loop with scipy's RK45 across each control period, torque held.

    Returns the timing (:func:`~twolink_gym.bench.common.summary` of one run of ``n``
    control steps), the recorded ``q``, ``dq``, ``tau`` (n, 2), the final state ``x_final``
    and ``nfev_per_step``, the right-hand-side evaluations per control step.
    """
    loop = PlainLoop(law)
    qd, dqd, ddqd = reference(n)
    qd_l, dqd_l, ddqd_l = qd.tolist(), dqd.tolist(), ddqd.tolist()
    x = np.array([qd[0, 0], qd[0, 1], dqd[0, 0], dqd[0, 1]])
    qs, dqs, taus = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    nfev = 0

    def go() -> None:
        nonlocal x, nfev
        for k in range(n):
            qs[k], dqs[k] = x[:2], x[2:]
            xl = x.tolist()
            t1, t2 = loop.torque(xl[:2], xl[2:], qd_l[k], dqd_l[k], ddqd_l[k])
            taus[k] = t1, t2
            sol = solve_ivp(loop.rhs, (k * CONTROL_PERIOD, (k + 1) * CONTROL_PERIOD), x,
                            method="RK45", rtol=1e-8, atol=1e-10, args=(t1, t2))
            nfev += sol.nfev
            x = sol.y[:, -1]

    times = repeat(go, 1)
    return {"timing": summary(times, n), "q": qs, "dq": dqs, "tau": taus, "x_final": x,
            "nfev_per_step": nfev / n}


def run_pure_python_rk4(n: int) -> dict[str, Any]:
    """The NCSMC closed loop on the kernel's own grid (5 RK4 steps of 250 us per control step).

    Returns the timing of one run of ``n`` control steps, the recorded ``q`` (n, 2) and the
    final state ``x_final``.
    """
    loop = PlainLoop("ncsmc")
    qd, dqd, ddqd = reference(n)
    qd_l, dqd_l, ddqd_l = qd.tolist(), dqd.tolist(), ddqd.tolist()
    sub = int(round(CONTROL_PERIOD / PLANT_STEP))
    h, hh = PLANT_STEP, 0.5 * PLANT_STEP
    qs = np.empty((n, 2))
    state = [float(qd[0, 0]), float(qd[0, 1]), float(dqd[0, 0]), float(dqd[0, 1])]

    def go() -> None:
        q1, q2, v1, v2 = state
        acc = loop.accel
        for k in range(n):
            qs[k] = q1, q2
            t1, t2 = loop.torque((q1, q2), (v1, v2), qd_l[k], dqd_l[k], ddqd_l[k])
            for _ in range(sub):
                a1, a2 = acc(q1, q2, v1, v2, t1, t2)
                b1, b2 = acc(q1 + hh * v1, q2 + hh * v2, v1 + hh * a1, v2 + hh * a2, t1, t2)
                bq1, bq2 = v1 + hh * a1, v2 + hh * a2
                c1, c2 = acc(q1 + hh * bq1, q2 + hh * bq2, v1 + hh * b1, v2 + hh * b2, t1, t2)
                cq1, cq2 = v1 + hh * b1, v2 + hh * b2
                d1, d2 = acc(q1 + h * cq1, q2 + h * cq2, v1 + h * c1, v2 + h * c2, t1, t2)
                dq1, dq2 = v1 + h * c1, v2 + h * c2
                s = h / 6.0
                q1, q2 = (q1 + s * (v1 + 2.0 * (bq1 + cq1) + dq1),
                          q2 + s * (v2 + 2.0 * (bq2 + cq2) + dq2))
                v1, v2 = v1 + s * (a1 + 2.0 * (b1 + c1) + d1), v2 + s * (a2 + 2.0 * (b2 + c2) + d2)
        state[:] = [q1, q2, v1, v2]

    times = repeat(go, 1)
    return {"timing": summary(times, n), "q": qs, "x_final": np.array(state)}
