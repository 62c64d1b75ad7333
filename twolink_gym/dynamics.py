r"""Rigid-body dynamics of the two-link arm (paper Eq. 1 and Appendix A).

.. math::  M(q)\,\ddot q + c(q, \dot q) + G(q) = \tau                         \qquad (1)

with angles from the upward vertical (``q = 0``: arm straight up) and point masses at the link
ends. With :math:`h = m_2 L_1 L_2`:

- :math:`M_{11} = (m_1+m_2)L_1^2 + m_2 L_2^2 + 2h\cos q_2`,
  :math:`M_{12} = m_2 L_2^2 + h\cos q_2`, :math:`M_{22} = m_2 L_2^2`  (Appendix A);
- :math:`c = [-h\sin q_2(2\dot q_1\dot q_2 + \dot q_2^2),\; +h\sin q_2\,\dot q_1^2]`, the
  Euler-Lagrange result. The Appendix prints the second row as :math:`-h\sin q_2\dot q_1\dot q_2`,
  which does not conserve energy; it is kept as ``ArmParams(coriolis="appendix")``;
- :math:`G = \partial V/\partial q`, :math:`V = (m_1+m_2) g L_1\cos q_1 + m_2 g L_2\cos(q_1+q_2)`.

Units: rad, rad/s, rad/s^2, N·m, J. Every public function is batched over leading axes:
``q``, ``dq``, ``tau`` have shape ``(..., 2)`` and broadcast against each other.

The private ``*_terms`` functions hold each formula exactly once. They use only elementwise
arithmetic, so they run on numpy arrays here and, compiled by numba, on scalars inside the
rollout kernel (:mod:`twolink_gym._kernel`) -- the simulator has one copy of the physics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .jit import jitable
from .params import ArmParams
from .validation import check_finite_array

__all__ = [
    "mass_matrix",
    "coriolis",
    "gravity",
    "forward_dynamics",
    "inverse_dynamics",
    "energy",
    "kinetic_energy",
    "potential_energy",
    "forward_kinematics",
]


# --- one copy of each formula (elementwise; numba-compatible) --------------------------------


@jitable
def mass_terms_trig(c2, L1, L2, m1, m2):
    """Entries (M11, M12, M22) of the Appendix A inertia matrix [kg·m^2], from c2 = cos q2."""
    h = m2 * L1 * L2
    m22 = m2 * L2 * L2 + 0.0 * c2
    m12 = m2 * L2 * L2 + h * c2
    m11 = (m1 + m2) * L1 * L1 + m2 * L2 * L2 + 2.0 * h * c2
    return m11, m12, m22


@jitable
def mass_terms(q2, L1, L2, m1, m2):
    """Entries (M11, M12, M22) of the Appendix A inertia matrix [kg·m^2]."""
    return mass_terms_trig(np.cos(q2), L1, L2, m1, m2)


@jitable
def coriolis_terms_trig(s2, dq1, dq2, L1, L2, m2, mode):
    """Velocity-product vector c(q, dq) [N·m] from s2 = sin q2; ``mode`` 0 = Lagrange, 1 =
    Appendix row 2."""
    hs = m2 * L1 * L2 * s2
    c1 = -hs * (2.0 * dq1 * dq2 + dq2 * dq2)
    c2 = hs * ((1 - mode) * dq1 * dq1 - mode * dq1 * dq2)
    return c1, c2


@jitable
def coriolis_terms(q2, dq1, dq2, L1, L2, m2, mode):
    """Velocity-product vector c(q, dq) [N·m]; ``mode`` 0 = Lagrange, 1 = Appendix row 2."""
    return coriolis_terms_trig(np.sin(q2), dq1, dq2, L1, L2, m2, mode)


@jitable
def gravity_terms_trig(s1, s12, L1, L2, m1, m2, g):
    """Gravity vector G(q) = dV/dq [N·m] (Appendix A) from s1 = sin q1, s12 = sin(q1+q2)."""
    g2 = -m2 * g * L2 * s12
    g1 = -(m1 + m2) * g * L1 * s1 + g2
    return g1, g2


@jitable
def gravity_terms(q1, q2, L1, L2, m1, m2, g):
    """Gravity vector G(q) = dV/dq [N·m] (Appendix A)."""
    return gravity_terms_trig(np.sin(q1), np.sin(q1 + q2), L1, L2, m1, m2, g)


@jitable
def accel_terms_trig(sin1, sin12, sin2, cos2, dq1, dq2, tau1, tau2, L1, L2, m1, m2, g, mode,
                     J1, J2):
    """:func:`accel_terms` given sin1 = sin q1, sin12 = sin(q1+q2), sin2 = sin q2 and
    cos2 = cos q2 (the rollout kernel computes them with :mod:`twolink_gym.trig`)."""
    m11, m12, m22 = mass_terms_trig(cos2, L1, L2, m1, m2)
    c1, c2 = coriolis_terms_trig(sin2, dq1, dq2, L1, L2, m2, mode)
    g1, g2 = gravity_terms_trig(sin1, sin12, L1, L2, m1, m2, g)
    a11 = m11 + J1
    a22 = m22 + J2
    r1 = tau1 - c1 - g1
    r2 = tau2 - c2 - g2
    inv_det = 1.0 / (a11 * a22 - m12 * m12)
    return (a22 * r1 - m12 * r2) * inv_det, (a11 * r2 - m12 * r1) * inv_det


@jitable
def accel_terms(q1, q2, dq1, dq2, tau1, tau2, L1, L2, m1, m2, g, mode, J1, J2):
    """Joint accelerations solving (M + diag(J1, J2)) ddq = tau - c - G [rad/s^2].

    ``J1``, ``J2`` [kg·m^2] are extra inertias on the diagonal (an actuator's reflected rotor
    inertia, docs/design.md §2); zero for the bare arm.
    """
    return accel_terms_trig(np.sin(q1), np.sin(q1 + q2), np.sin(q2), np.cos(q2), dq1, dq2,
                            tau1, tau2, L1, L2, m1, m2, g, mode, J1, J2)


@jitable
def inverse_terms_trig(sin1, sin12, sin2, cos2, dq1, dq2, u1, u2, L1, L2, m1, m2, g, mode):
    """:func:`inverse_terms` given sin1 = sin q1, sin12 = sin(q1+q2), sin2 = sin q2,
    cos2 = cos q2."""
    m11, m12, m22 = mass_terms_trig(cos2, L1, L2, m1, m2)
    c1, c2 = coriolis_terms_trig(sin2, dq1, dq2, L1, L2, m2, mode)
    g1, g2 = gravity_terms_trig(sin1, sin12, L1, L2, m1, m2, g)
    return m11 * u1 + m12 * u2 + c1 + g1, m12 * u1 + m22 * u2 + c2 + g2


@jitable
def inverse_terms(q1, q2, dq1, dq2, u1, u2, L1, L2, m1, m2, g, mode):
    """Torque tau = M(q) u + c(q, dq) + G(q) that produces acceleration u [N·m]."""
    return inverse_terms_trig(np.sin(q1), np.sin(q1 + q2), np.sin(q2), np.cos(q2), dq1, dq2,
                              u1, u2, L1, L2, m1, m2, g, mode)


@jitable
def energy_terms(q1, q2, dq1, dq2, L1, L2, m1, m2, g, J1, J2):
    r"""Kinetic energy :math:`\tfrac12 \dot q^T (M + \operatorname{diag} J)\, \dot q` and potential
    energy V [J]."""
    m11, m12, m22 = mass_terms(q2, L1, L2, m1, m2)
    kin = 0.5 * ((m11 + J1) * dq1 * dq1 + 2.0 * m12 * dq1 * dq2 + (m22 + J2) * dq2 * dq2)
    pot = (m1 + m2) * g * L1 * np.cos(q1) + m2 * g * L2 * np.cos(q1 + q2)
    return kin, pot


# --- public, batched API ---------------------------------------------------------------------


def _arm(params: ArmParams | None) -> ArmParams:
    if params is None:
        return ArmParams()
    if not isinstance(params, ArmParams):
        raise ValueError(f"params must be an ArmParams, got {type(params).__name__}")
    return params


def _pair(name: str, x) -> np.ndarray:
    return check_finite_array(name, x, (2,))


def _inertia(rotor_inertia) -> np.ndarray:
    J = _pair("rotor_inertia", rotor_inertia)
    if J.shape != (2,) or np.any(J < 0):
        raise ValueError(f"rotor_inertia must be a pair (J1, J2) of values >= 0 [kg m^2], got "
                         f"{rotor_inertia!r}")
    return J


def mass_matrix(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Inertia matrix M(q) of Appendix A, shape (..., 2, 2) [kg·m^2]."""
    p = _arm(params)
    q = _pair("q", q)
    m11, m12, m22 = mass_terms(q[..., 1], p.L1, p.L2, p.m1, p.m2)
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)


def coriolis(q: ArrayLike, dq: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Coriolis/centrifugal vector c(q, dq) = N(q, dq) dq, shape (..., 2) [N·m]."""
    p = _arm(params)
    q, dq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq))
    c1, c2 = coriolis_terms(q[..., 1], dq[..., 0], dq[..., 1], p.L1, p.L2, p.m2, p.coriolis_mode)
    return np.stack([c1, c2], -1)


def gravity(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Gravity vector G(q) of Appendix A, shape (..., 2) [N·m]."""
    p = _arm(params)
    q = _pair("q", q)
    g1, g2 = gravity_terms(q[..., 0], q[..., 1], p.L1, p.L2, p.m1, p.m2, p.g)
    return np.stack([g1, g2], -1)


def forward_dynamics(q: ArrayLike, dq: ArrayLike, tau: ArrayLike,
                     params: ArmParams | None = None,
                     rotor_inertia: ArrayLike = (0.0, 0.0)) -> np.ndarray:
    r"""Accelerations :math:`\ddot q = (M + \operatorname{diag} J)^{-1} (\tau - c - G)`, Eq. (2),
    shape (..., 2) [rad/s^2].

    ``rotor_inertia`` (J1, J2) [kg·m^2] adds reflected actuator inertia to M's diagonal.
    """
    p = _arm(params)
    q, dq, tau = np.broadcast_arrays(_pair("q", q), _pair("dq", dq), _pair("tau", tau))
    J = _inertia(rotor_inertia)
    a1, a2 = accel_terms(
        q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], tau[..., 0], tau[..., 1],
        p.L1, p.L2, p.m1, p.m2, p.g, p.coriolis_mode, J[0], J[1],
    )
    return np.stack([a1, a2], -1)


def inverse_dynamics(q: ArrayLike, dq: ArrayLike, ddq: ArrayLike,
                     params: ArmParams | None = None) -> np.ndarray:
    """Torque tau = M(q) ddq + c(q, dq) + G(q), Eq. (1), shape (..., 2) [N·m]."""
    p = _arm(params)
    q, dq, ddq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq), _pair("ddq", ddq))
    t1, t2 = inverse_terms(
        q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], ddq[..., 0], ddq[..., 1],
        p.L1, p.L2, p.m1, p.m2, p.g, p.coriolis_mode,
    )
    return np.stack([t1, t2], -1)


def kinetic_energy(q: ArrayLike, dq: ArrayLike, params: ArmParams | None = None,
                   rotor_inertia: ArrayLike = (0.0, 0.0)) -> np.ndarray:
    r""":math:`T = \tfrac12 \dot q^T (M(q) + \operatorname{diag} J)\, \dot q`, shape (...) [J]."""
    return _energies(q, dq, params, rotor_inertia)[0]


def potential_energy(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """V = (m1+m2) g L1 cos q1 + m2 g L2 cos(q1+q2), shape (...) [J]; zero level at the pivot."""
    q = _pair("q", q)
    return _energies(q, np.zeros_like(q), params, (0.0, 0.0))[1]


def energy(q: ArrayLike, dq: ArrayLike, params: ArmParams | None = None,
           rotor_inertia: ArrayLike = (0.0, 0.0)) -> np.ndarray:
    """Total mechanical energy T + V, shape (...) [J]; conserved when tau = 0 without friction."""
    kin, pot = _energies(q, dq, params, rotor_inertia)
    return kin + pot


def _energies(q, dq, params, rotor_inertia):
    p = _arm(params)
    q, dq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq))
    J = _inertia(rotor_inertia)
    return energy_terms(
        q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], p.L1, p.L2, p.m1, p.m2, p.g, J[0], J[1]
    )


def forward_kinematics(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Position of the end point (x, y) [m], shape (..., 2).

    With angles from the upward vertical, ``x = L1 sin q1 + L2 sin(q1+q2)`` and
    ``y = L1 cos q1 + L2 cos(q1+q2)`` (y up, origin at the shoulder).
    """
    p = _arm(params)
    q = _pair("q", q)
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([p.L1 * np.sin(q1) + p.L2 * np.sin(q12),
                     p.L1 * np.cos(q1) + p.L2 * np.cos(q12)], -1)
