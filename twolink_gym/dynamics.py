r"""Rigid-body dynamics of the two-link arm (paper Eq. 1 and Appendix A, generalised).

.. math::  M(q)\,\ddot q + c(q, \dot q) + G(q) = \tau                         \qquad (1)

**The arm.** Two rigid links in the vertical plane, angles from the upward vertical (``q = 0``:
arm straight up; x right, y up, the shoulder at the origin). Link ``j`` has length
:math:`L_j` [m], mass :math:`m_j` [kg], its centre of mass on the link's line at
:math:`l_{cj}` [m] from its joint and inertia :math:`I_j` [kg·m²] about that centre
(:class:`~twolink_gym.params.ArmParams`). The paper's arm is the special case of point masses at
the link ends, :math:`l_{cj} = L_j`, :math:`I_j = 0`.

**Derivation.** The centres of mass are at
:math:`p_1 = l_{c1}(\sin q_1, \cos q_1)` and
:math:`p_2 = L_1(\sin q_1, \cos q_1) + l_{c2}(\sin(q_1+q_2), \cos(q_1+q_2))`, so with
:math:`|\dot p_1|^2 = l_{c1}^2\dot q_1^2` and
:math:`|\dot p_2|^2 = L_1^2\dot q_1^2 + l_{c2}^2(\dot q_1+\dot q_2)^2
+ 2L_1 l_{c2}\cos q_2\,\dot q_1(\dot q_1+\dot q_2)`,

.. math::

    T = \tfrac12 m_1|\dot p_1|^2 + \tfrac12 I_1\dot q_1^2 + \tfrac12 m_2|\dot p_2|^2
        + \tfrac12 I_2(\dot q_1+\dot q_2)^2 = \tfrac12\dot q^\top M(q)\dot q,

    V = g\,(m_1 l_{c1}\cos q_1 + m_2(L_1\cos q_1 + l_{c2}\cos(q_1+q_2)))
      = g\,(b_1\cos q_1 + b_2\cos(q_1+q_2)),

and the Euler-Lagrange equations give Eq. (1) with the **base parameters**
(:meth:`ArmParams.base_parameters`)

- :math:`a_1 = m_1 l_{c1}^2 + I_1 + m_2(L_1^2 + l_{c2}^2) + I_2`,
  :math:`a_2 = m_2 L_1 l_{c2}`, :math:`a_3 = m_2 l_{c2}^2 + I_2` [kg·m²];
  :math:`b_1 = m_1 l_{c1} + m_2 L_1`, :math:`b_2 = m_2 l_{c2}` [kg·m];
- :math:`M_{11} = a_1 + 2a_2\cos q_2`, :math:`M_{12} = a_3 + a_2\cos q_2`,
  :math:`M_{22} = a_3`;
- :math:`c = [-a_2\sin q_2(2\dot q_1\dot q_2 + \dot q_2^2),\; +a_2\sin q_2\,\dot q_1^2]`, the
  Euler-Lagrange (Christoffel) result. The Appendix prints the second row as
  :math:`-a_2\sin q_2\dot q_1\dot q_2`, which does not conserve energy; it is kept as
  ``ArmParams(coriolis="appendix")``;
- :math:`G = \partial V/\partial q = [-g b_1\sin q_1 - g b_2\sin(q_1+q_2),\;
  -g b_2\sin(q_1+q_2)]`.

For point masses :math:`a_1 = (m_1+m_2)L_1^2 + m_2L_2^2`, :math:`a_2 = h = m_2L_1L_2`,
:math:`a_3 = m_2L_2^2`, :math:`b_1 = (m_1+m_2)L_1`, :math:`b_2 = m_2L_2`: Appendix A.

The masses, centres and inertias enter only through these five numbers, and for a rigid arm
:math:`a_2 = L_1 b_2`: four independent ones plus the friction per joint are what a
calibration can identify (:func:`base_regressor`). Not modelled: a centre of mass off the
link's line (a perpendicular offset), which adds :math:`\sin q_2` terms to :math:`M_{12}`,
:math:`M_{11}` and a fifth parameter.

**Additions.** A tip payload :math:`m_p` is part of link 2
(:meth:`ArmParams.with_payload`: :math:`\Delta(a_1, a_2, a_3, b_1, b_2) = m_p(L_1^2 + L_2^2,
L_1L_2, L_2^2, L_1, L_2)`). Reflected rotor inertias :math:`J_j` [kg·m²] add
:math:`\tfrac12 J_j\dot q_j^2` to T: ``diag(J1, J2)`` on M's diagonal (docs/design.md §2); they
are the actuators', not the arm's, and are passed separately (``rotor_inertia``).

Units: rad, rad/s, rad/s^2, N·m, J. Every public function is batched over leading axes:
``q``, ``dq``, ``tau`` have shape ``(..., 2)`` and broadcast against each other.

The ``*_terms`` functions hold each formula exactly once, on the constants
``(a1, a2, a3, gb1, gb2) = (a1, a2, a3, g b1, g b2)`` of
:meth:`ArmParams.dynamics_constants` (computed once per arm, so a rollout's tick costs no more
than the point-mass formulas did). They use only elementwise arithmetic, so they run on numpy
arrays here and, compiled by numba, on scalars inside the rollout kernels
(:mod:`twolink_gym._kernel`) and the controllers' model terms -- the simulator has one copy of
the physics.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .errors import InputError
from .jit import jitable
from .params import ArmParams
from .validation import check_finite_array

__all__ = [
    "mass_matrix",
    "coriolis",
    "gravity",
    "forward_dynamics",
    "inverse_dynamics",
    "base_regressor",
    "energy",
    "kinetic_energy",
    "potential_energy",
    "forward_kinematics",
]


# --- one copy of each formula (elementwise; numba-compatible) --------------------------------


@jitable
def mass_terms_trig(c2, a1, a2, a3):
    """Entries (M11, M12, M22) of the inertia matrix [kg·m^2] from c2 = cos q2 and the base
    parameters a1, a2, a3."""
    m22 = a3 + 0.0 * c2
    m12 = a3 + a2 * c2
    m11 = a1 + 2.0 * a2 * c2
    return m11, m12, m22


@jitable
def mass_terms(q2, a1, a2, a3):
    """Entries (M11, M12, M22) of the inertia matrix [kg·m^2]."""
    return mass_terms_trig(np.cos(q2), a1, a2, a3)


@jitable
def coriolis_terms_trig(s2, dq1, dq2, a2, mode):
    """Velocity-product vector c(q, dq) [N·m] from s2 = sin q2; ``mode`` 0 = Lagrange, 1 =
    Appendix row 2."""
    hs = a2 * s2
    c1 = -hs * (2.0 * dq1 * dq2 + dq2 * dq2)
    c2 = hs * ((1 - mode) * dq1 * dq1 - mode * dq1 * dq2)
    return c1, c2


@jitable
def coriolis_terms(q2, dq1, dq2, a2, mode):
    """Velocity-product vector c(q, dq) [N·m]; ``mode`` 0 = Lagrange, 1 = Appendix row 2."""
    return coriolis_terms_trig(np.sin(q2), dq1, dq2, a2, mode)


@jitable
def gravity_terms_trig(s1, s12, gb1, gb2):
    """Gravity vector G(q) = dV/dq [N·m] from s1 = sin q1, s12 = sin(q1+q2) and gb_j = g b_j
    [N·m]."""
    g2 = -gb2 * s12
    g1 = -gb1 * s1 + g2
    return g1, g2


@jitable
def gravity_terms(q1, q2, gb1, gb2):
    """Gravity vector G(q) = dV/dq [N·m]."""
    return gravity_terms_trig(np.sin(q1), np.sin(q1 + q2), gb1, gb2)


@jitable
def accel_terms_trig(sin1, sin12, sin2, cos2, dq1, dq2, tau1, tau2, a1, a2, a3, gb1, gb2, mode,
                     J1, J2):
    """:func:`accel_terms` given sin1 = sin q1, sin12 = sin(q1+q2), sin2 = sin q2 and
    cos2 = cos q2 (the rollout kernel computes them with :mod:`twolink_gym.trig`)."""
    m11, m12, m22 = mass_terms_trig(cos2, a1, a2, a3)
    c1, c2 = coriolis_terms_trig(sin2, dq1, dq2, a2, mode)
    g1, g2 = gravity_terms_trig(sin1, sin12, gb1, gb2)
    a11 = m11 + J1
    a22 = m22 + J2
    r1 = tau1 - c1 - g1
    r2 = tau2 - c2 - g2
    inv_det = 1.0 / (a11 * a22 - m12 * m12)
    return (a22 * r1 - m12 * r2) * inv_det, (a11 * r2 - m12 * r1) * inv_det


@jitable
def accel_terms(q1, q2, dq1, dq2, tau1, tau2, a1, a2, a3, gb1, gb2, mode, J1, J2):
    """Joint accelerations solving (M + diag(J1, J2)) ddq = tau - c - G [rad/s^2].

    ``J1``, ``J2`` [kg·m^2] are extra inertias on the diagonal (an actuator's reflected rotor
    inertia, docs/design.md §2); zero for the bare arm.
    """
    return accel_terms_trig(np.sin(q1), np.sin(q1 + q2), np.sin(q2), np.cos(q2), dq1, dq2,
                            tau1, tau2, a1, a2, a3, gb1, gb2, mode, J1, J2)


@jitable
def inverse_terms_trig(sin1, sin12, sin2, cos2, dq1, dq2, u1, u2, a1, a2, a3, gb1, gb2, mode):
    """:func:`inverse_terms` given sin1 = sin q1, sin12 = sin(q1+q2), sin2 = sin q2,
    cos2 = cos q2."""
    m11, m12, m22 = mass_terms_trig(cos2, a1, a2, a3)
    c1, c2 = coriolis_terms_trig(sin2, dq1, dq2, a2, mode)
    g1, g2 = gravity_terms_trig(sin1, sin12, gb1, gb2)
    return m11 * u1 + m12 * u2 + c1 + g1, m12 * u1 + m22 * u2 + c2 + g2


@jitable
def inverse_terms(q1, q2, dq1, dq2, u1, u2, a1, a2, a3, gb1, gb2, mode):
    """Torque tau = M(q) u + c(q, dq) + G(q) that produces acceleration u [N·m]."""
    return inverse_terms_trig(np.sin(q1), np.sin(q1 + q2), np.sin(q2), np.cos(q2), dq1, dq2,
                              u1, u2, a1, a2, a3, gb1, gb2, mode)


@jitable
def energy_terms(q1, q2, dq1, dq2, a1, a2, a3, gb1, gb2, J1, J2):
    r"""Kinetic energy :math:`\tfrac12 \dot q^T (M + \operatorname{diag} J)\, \dot q` and potential
    energy V [J]."""
    m11, m12, m22 = mass_terms(q2, a1, a2, a3)
    kin = 0.5 * ((m11 + J1) * dq1 * dq1 + 2.0 * m12 * dq1 * dq2 + (m22 + J2) * dq2 * dq2)
    pot = gb1 * np.cos(q1) + gb2 * np.cos(q1 + q2)
    return kin, pot


# --- public, batched API ---------------------------------------------------------------------


def _arm(params: ArmParams | None) -> ArmParams:
    if params is None:
        return ArmParams()
    if not isinstance(params, ArmParams):
        raise InputError(f"params must be an ArmParams, got {type(params).__name__}")
    return params


def _pair(name: str, x) -> np.ndarray:
    return check_finite_array(name, x, (2,))


def _inertia(rotor_inertia) -> np.ndarray:
    J = _pair("rotor_inertia", rotor_inertia)
    if J.shape != (2,) or np.any(J < 0):
        raise InputError(f"rotor_inertia must be a pair (J1, J2) of values >= 0 [kg m^2], got "
                         f"{rotor_inertia!r}")
    return J


def mass_matrix(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Inertia matrix M(q) (Appendix A, generalised: see the module doc), shape (..., 2, 2)
    [kg·m^2]."""
    p = _arm(params)
    q = _pair("q", q)
    a1, a2, a3, _, _ = p.dynamics_constants()
    m11, m12, m22 = mass_terms(q[..., 1], a1, a2, a3)
    return np.stack([np.stack([m11, m12], -1), np.stack([m12, m22], -1)], -2)


def coriolis(q: ArrayLike, dq: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Coriolis/centrifugal vector c(q, dq) = N(q, dq) dq, shape (..., 2) [N·m]."""
    p = _arm(params)
    q, dq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq))
    c1, c2 = coriolis_terms(q[..., 1], dq[..., 0], dq[..., 1], p.dynamics_constants()[1],
                            p.coriolis_mode)
    return np.stack([c1, c2], -1)


def gravity(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """Gravity vector G(q) = dV/dq (Appendix A, generalised), shape (..., 2) [N·m]."""
    p = _arm(params)
    q = _pair("q", q)
    _, _, _, gb1, gb2 = p.dynamics_constants()
    g1, g2 = gravity_terms(q[..., 0], q[..., 1], gb1, gb2)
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
        *p.dynamics_constants(), p.coriolis_mode, J[0], J[1],
    )
    return np.stack([a1, a2], -1)


def inverse_dynamics(q: ArrayLike, dq: ArrayLike, ddq: ArrayLike,
                     params: ArmParams | None = None) -> np.ndarray:
    """Torque tau = M(q) ddq + c(q, dq) + G(q), Eq. (1), shape (..., 2) [N·m]."""
    p = _arm(params)
    q, dq, ddq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq), _pair("ddq", ddq))
    t1, t2 = inverse_terms(
        q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], ddq[..., 0], ddq[..., 1],
        *p.dynamics_constants(), p.coriolis_mode,
    )
    return np.stack([t1, t2], -1)


def base_regressor(q: ArrayLike, dq: ArrayLike, ddq: ArrayLike,
                   params: ArmParams | None = None) -> np.ndarray:
    r"""``Y`` with :math:`\tau = M\ddot q + c + G = Y(q, \dot q, \ddot q)\,(a_1, a_2, a_3,
    b_1, b_2)^\top`, shape (..., 2, 5) [N·m per unit base parameter].

    Eq. (1) is linear in the base parameters (:meth:`ArmParams.base_parameters`; a1, a2, a3
    [kg·m^2], b1, b2 [kg·m]): column k is the inverse dynamics of the arm whose k-th base
    parameter is 1 and the others 0 (:func:`inverse_terms`, the one copy of the formulas). With
    :math:`s_j, c_j` the sines and cosines,

    - row 1: :math:`[\ddot q_1,\; c_2(2\ddot q_1 + \ddot q_2) - s_2(2\dot q_1\dot q_2 +
      \dot q_2^2),\; \ddot q_2,\; -g s_1,\; -g s_{12}]`;
    - row 2: :math:`[0,\; c_2\ddot q_1 + s_2\dot q_1^2,\; \ddot q_1 + \ddot q_2,\; 0,\;
      -g s_{12}]` (``coriolis="appendix"``: :math:`- s_2\dot q_1\dot q_2` in place of
      :math:`s_2\dot q_1^2`).

    Only ``params.g`` and ``params.coriolis`` are used (default: the paper arm's). For a rigid
    arm a2 = L1 b2, so columns 2 and 5 can be merged (``Y[..., 1] * L1 + Y[..., 4]``) to fit
    the four independent parameters; add the friction columns per joint (``dq_j``, a Coulomb
    shape) for the classic calibration regressor (:mod:`twolink_gym.identify.regressor`).
    """
    p = _arm(params)
    q, dq, ddq = np.broadcast_arrays(_pair("q", q), _pair("dq", dq), _pair("ddq", ddq))
    cols = []
    for k in range(5):
        unit = [0.0] * 5
        unit[k] = p.g if k >= 3 else 1.0  # the terms take g b_j
        t1, t2 = inverse_terms(
            q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], ddq[..., 0], ddq[..., 1],
            *unit, p.coriolis_mode,
        )
        cols.append(np.stack(np.broadcast_arrays(t1, t2), -1))
    return np.stack(cols, -1)


def kinetic_energy(q: ArrayLike, dq: ArrayLike, params: ArmParams | None = None,
                   rotor_inertia: ArrayLike = (0.0, 0.0)) -> np.ndarray:
    r""":math:`T = \tfrac12 \dot q^T (M(q) + \operatorname{diag} J)\, \dot q`, shape (...) [J]."""
    return _energies(q, dq, params, rotor_inertia)[0]


def potential_energy(q: ArrayLike, params: ArmParams | None = None) -> np.ndarray:
    """V = g (b1 cos q1 + b2 cos(q1+q2)), shape (...) [J]; zero level at the pivot (point
    masses: b1 = (m1+m2) L1, b2 = m2 L2)."""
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
        q[..., 0], q[..., 1], dq[..., 0], dq[..., 1], *p.dynamics_constants(), J[0], J[1]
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
