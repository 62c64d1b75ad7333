r"""The arm's inverse dynamics, written linear in the parameters a rig calibration fits.

With the nominal arm (masses ``m1``, ``m2`` and lengths ``L1``, ``L2`` of the base scenario)
known, the joint torque that produces the motion :math:`(q, \dot q, \ddot q)` is

.. math::

    \tau = \underbrace{M(q)\ddot q + c(q, \dot q) + G(q)}_{\text{known}}
         + \operatorname{diag}(J)\,\ddot q + b\,\dot q + F_c\,s(\dot q)
         + m_p\,\bigl(M_1(q)\ddot q + c_1(q, \dot q) + G_1(q)\bigr)
         = \text{known} + Y(q, \dot q, \ddot q)\,\theta

with :math:`s(v) = v/\sqrt{v^2 + v_c^2}` (the smooth Coulomb term of docs/design.md §2, ``v_c``
the actuator's ``coulomb_velocity`` [rad/s]) and
:math:`\theta = (J_1, J_2, b_1, b_2, F_{c1}, F_{c2}, m_p)`: reflected rotor inertias
[kg·m²], viscous coefficients [N·m·s/rad], Coulomb levels [N·m] and the tip payload [kg].
The payload column :math:`M_1\ddot q + c_1 + G_1` is the inverse dynamics of a unit point mass
at the tip: the plant folds the payload into link 2 (:meth:`ArmParams.with_payload`), which adds
:math:`m_p (L_1^2 + L_2^2, L_1 L_2, L_2^2, L_1, L_2)` to the base parameters, and the inverse
dynamics is linear in them, so the column is the base regressor
(:func:`twolink_gym.dynamics.base_regressor`) times that vector -- with
:mod:`twolink_gym.dynamics` the only copy of the formulas, for point-mass and distributed links
alike.

Row ``j`` of ``Y`` (joint ``j``'s equation) holds ``ddq_j`` in the ``J_j`` column, ``dq_j`` in
the ``b_j`` column, ``s(dq_j)`` in the ``F_cj`` column, the payload column, and zeros in the
other joint's actuator columns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from ..dynamics import base_regressor, inverse_dynamics
from ..errors import InputError
from ..params import ArmParams

__all__ = ["PARAM_NAMES", "PARAM_UNITS", "N_PARAMS", "regressor", "smooth_sign"]

PARAM_NAMES: tuple[str, ...] = (
    "rotor_inertia_1", "rotor_inertia_2", "viscous_1", "viscous_2",
    "coulomb_1", "coulomb_2", "payload",
)
"""The fitted parameters, in the order of ``Y``'s columns."""

PARAM_UNITS: tuple[str, ...] = ("kg m^2", "kg m^2", "N m s/rad", "N m s/rad", "N m", "N m", "kg")
"""Units of :data:`PARAM_NAMES`."""

N_PARAMS = len(PARAM_NAMES)

# column indices
I_J = (0, 1)
I_B = (2, 3)
I_FC = (4, 5)
I_PAYLOAD = 6


def smooth_sign(v: ArrayLike, coulomb_velocity: float) -> np.ndarray:
    """The smooth Coulomb shape s(v) = v / sqrt(v^2 + v_c^2) (dimensionless; v, v_c in rad/s)."""
    v = np.asarray(v, dtype=np.float64)
    vc = float(coulomb_velocity)
    if vc <= 0.0:
        return np.sign(v)
    return v / np.sqrt(v * v + vc * vc)


def regressor(q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, arm: ArmParams,
              coulomb_velocity: float) -> tuple[np.ndarray, np.ndarray]:
    """``(Y, known)`` with tau = known + Y theta, theta ordered as :data:`PARAM_NAMES`.

    ``q`` [rad], ``dq`` [rad/s], ``ddq`` [rad/s^2] have shape (n, 2); ``arm`` is the nominal
    arm (without the payload); ``coulomb_velocity`` is v_c [rad/s] of the smooth Coulomb term
    (0: the exact sign). Returns ``Y`` of shape (n, 2, 7) (units N·m per unit parameter) and
    ``known`` of shape (n, 2) [N·m], the nominal inverse dynamics M(q) ddq + c + G.
    """
    if not isinstance(arm, ArmParams):
        raise InputError(f"arm must be an ArmParams, got {type(arm).__name__}")
    vc = float(coulomb_velocity)
    if not np.isfinite(vc) or vc < 0:
        raise InputError(f"coulomb_velocity must be a finite number >= 0, got "
                         f"{coulomb_velocity!r}")
    q, dq, ddq = (np.atleast_2d(np.asarray(a, dtype=np.float64)) for a in (q, dq, ddq))
    if not (q.shape == dq.shape == ddq.shape) or q.ndim != 2 or q.shape[1] != 2:
        raise InputError(f"q, dq, ddq must all have shape (n, 2), got {q.shape}, {dq.shape}, "
                         f"{ddq.shape}")
    known = inverse_dynamics(q, dq, ddq, arm)
    # a unit tip mass adds (L1^2 + L2^2, L1 L2, L2^2, L1, L2) to the base parameters
    L1, L2 = arm.L1, arm.L2
    unit_tip = base_regressor(q, dq, ddq, arm) @ np.array([L1 * L1 + L2 * L2, L1 * L2, L2 * L2,
                                                            L1, L2])
    n = q.shape[0]
    Y = np.zeros((n, 2, N_PARAMS))
    s = smooth_sign(dq, vc)
    for j in range(2):
        Y[:, j, I_J[j]] = ddq[:, j]
        Y[:, j, I_B[j]] = dq[:, j]
        Y[:, j, I_FC[j]] = s[:, j]
        Y[:, j, I_PAYLOAD] = unit_tip[:, j]
    return Y, known
