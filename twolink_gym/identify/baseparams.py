r"""The base parameters of a rigid planar two-link arm, and link parameters consistent with them.

A rigid arm with links of distributed mass -- per link ``i`` a mass :math:`m_i` [kg], its centre
of mass at :math:`l_{ci}` [m] from the joint along the link, an inertia :math:`I_i` [kg·m²] about
the centre of mass -- plus a rotor inertia :math:`J_i` reflected to each joint (the actuator's
``rotor_inertia``) and a tip payload :math:`m_p` has, with angles from the upward vertical
(docs/design.md §1),

.. math::

    M(q) = \begin{pmatrix} Z_1 + 2 L_1 P_2 \cos q_2 & Z_2 + L_1 P_2 \cos q_2 \\
                            Z_2 + L_1 P_2 \cos q_2 & Z_3 \end{pmatrix},\qquad
    V(q) = g\,(P_1 \cos q_1 + P_2 \cos(q_1 + q_2)),

    c(q, \dot q) = L_1 P_2 \sin q_2\,\bigl(-(2\dot q_1\dot q_2 + \dot q_2^2),\ \dot q_1^2\bigr),
    \qquad G = \partial V / \partial q,

the Euler-Lagrange equations of Eq. (1) with the *base parameters*

.. math::

    Z_1 &= I_1 + m_1 l_{c1}^2 + (m_2 + m_p) L_1^2 + Z_2 + J_1, &
    Z_2 &= I_2 + m_2 l_{c2}^2 + m_p L_2^2, &
    Z_3 &= Z_2 + J_2,

    P_1 &= m_1 l_{c1} + (m_2 + m_p) L_1, &
    P_2 &= m_2 l_{c2} + m_p L_2 &

(the constants of the mass matrix [kg·m²] and the first moments of the links [kg·m]), and per
joint :math:`\tau_{f,j} = b_j \dot q_j + F_{c,j}\, s(\dot q_j)` (viscous [N·m·s/rad] and Coulomb
[N·m] friction, :math:`s` the smooth sign of docs/design.md §2). With :math:`g` and :math:`L_1`
known, the inverse dynamics is linear in the nine numbers
:math:`\theta = (Z_1, Z_2, Z_3, P_1, P_2, b_1, b_2, F_{c1}, F_{c2})` (:data:`BASE_NAMES`), and
no motion tells any other combination of the link parameters apart: :func:`calibration_regressor`
(the inverse dynamics' regressor :func:`twolink_gym.dynamics.base_regressor` in these nine
numbers: :math:`Z_1 = a_1 + J_1`, :math:`Z_2 = a_3`, :math:`Z_3 = a_3 + J_2`, :math:`P_j = b_j`,
:math:`a_2 = L_1 P_2`, :class:`~twolink_gym.params.BaseParameters`).

:math:`Z_2` and :math:`Z_3` are separate parameters, so a rig whose motor couples into the
off-diagonal (a rotor on link 1 driving joint 2 through a gear of ratio :math:`n`:
:math:`M_{12} \mathrel{{-}{=}} n I_r`, :math:`M_{22} \mathrel{{+}{=}} n^2 I_r`) is the same
model with :math:`J_2 = Z_3 - Z_2`. Perpendicular centre-of-mass offsets (a link whose centre of
mass is off its axis) are outside this model: they add a phase to the cosine and sine terms.

:func:`consistent_links` goes back from :math:`\theta` to link parameters: the set with
:math:`m_i > 0`, :math:`I_i \ge 0`, :math:`J_i \ge 0`, :math:`l_{ci} \ge 0` that gives exactly
these base parameters and is closest (in relative terms) to the base scenario's values in the
three directions the base parameters leave free; :func:`identifiability` says which link
parameters the base parameters fix on their own.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import optimize

from ..dynamics import base_regressor
from ..errors import InputError
from ..params import LC_MAX, ArmParams
from ..scenarios import Scenario
from .regressor import smooth_sign

__all__ = ["BASE_NAMES", "BASE_UNITS", "N_BASE", "INERTIAL", "LINK_NAMES", "LINK_UNITS",
           "LinkParams", "calibration_regressor", "base_of_scenario", "base_of_links",
           "links_of_scenario", "consistent_links", "identifiability", "mass_matrix_pd",
           "base_torque", "scenario_with_links"]

BASE_NAMES: tuple[str, ...] = (
    "inertia_11", "inertia_12", "inertia_22", "moment_1", "moment_2",
    "viscous_1", "viscous_2", "coulomb_1", "coulomb_2",
)
"""The base parameters, in the order of :func:`calibration_regressor`'s columns: Z1, Z2, Z3 (the
constants of M11, M12, M22), P1, P2 (first moments), b1, b2, Fc1, Fc2."""

BASE_UNITS: tuple[str, ...] = ("kg m^2", "kg m^2", "kg m^2", "kg m", "kg m",
                               "N m s/rad", "N m s/rad", "N m", "N m")
"""Units of :data:`BASE_NAMES`."""

N_BASE = len(BASE_NAMES)
INERTIAL = slice(0, 5)
"""The inertial base parameters (Z1, Z2, Z3, P1, P2) in :data:`BASE_NAMES`."""

LINK_NAMES: tuple[str, ...] = ("m1", "lc1", "I1", "rotor_inertia_1", "m2", "lc2", "I2",
                               "rotor_inertia_2")
"""The link parameters :func:`consistent_links` recovers (payload folded into link 2)."""
LINK_UNITS: tuple[str, ...] = ("kg", "m", "kg m^2", "kg m^2", "kg", "m", "kg m^2", "kg m^2")


@dataclass(frozen=True)
class LinkParams:
    """Link parameters of a rigid two-link arm (module docstring): masses [kg], centre-of-mass
    distances along the links [m], inertias about the centres of mass [kg·m²] and the rotor
    inertias reflected to the joints [kg·m²]. The tip payload is folded into link 2."""

    m1: float
    lc1: float
    I1: float
    rotor_inertia_1: float
    m2: float
    lc2: float
    I2: float
    rotor_inertia_2: float

    def as_array(self) -> np.ndarray:
        """The values in :data:`LINK_NAMES` order, shape (8,)."""
        return np.array([getattr(self, n) for n in LINK_NAMES], dtype=np.float64)

    @classmethod
    def from_array(cls, x: ArrayLike) -> LinkParams:
        """Inverse of :meth:`as_array`."""
        v = np.asarray(x, dtype=np.float64).reshape(-1)
        return cls(**{n: float(a) for n, a in zip(LINK_NAMES, v, strict=True)})


def _pair(v: object) -> np.ndarray:
    return np.broadcast_to(np.asarray(v, dtype=np.float64), (2,)).copy()


def links_of_scenario(scenario: Scenario) -> LinkParams:
    """The link parameters of ``scenario`` with its payload folded into link 2
    (:meth:`~twolink_gym.params.ArmParams.with_payload`) and the actuator's rotor inertias (0
    with the actuator off)."""
    a = scenario.arm.with_payload(scenario.payload)
    lc1, lc2 = a.centres_of_mass
    act = scenario.actuator
    j = _pair(act.rotor_inertia) if act.enabled else np.zeros(2)
    return LinkParams(m1=a.m1, lc1=lc1, I1=a.I1, rotor_inertia_1=float(j[0]), m2=a.m2, lc2=lc2,
                      I2=a.I2, rotor_inertia_2=float(j[1]))


def base_of_links(links: LinkParams | ArrayLike, L1: float) -> np.ndarray:
    """The inertial base parameters (Z1, Z2, Z3, P1, P2) of link parameters (module docstring);
    ``links`` a :class:`LinkParams` or an array (..., 8) in :data:`LINK_NAMES` order."""
    x = links.as_array() if isinstance(links, LinkParams) else np.asarray(links, np.float64)
    m1, lc1, i1, j1, m2, lc2, i2, j2 = np.moveaxis(x, -1, 0)
    z2 = i2 + m2 * lc2 * lc2
    z1 = i1 + m1 * lc1 * lc1 + m2 * L1 * L1 + z2 + j1
    return np.stack([z1, z2, z2 + j2, m1 * lc1 + m2 * L1, m2 * lc2], axis=-1)


def base_of_scenario(scenario: Scenario) -> np.ndarray:
    """The nine base parameters :data:`BASE_NAMES` of ``scenario``: the arm's
    (:meth:`~twolink_gym.params.ArmParams.base_parameters`, payload folded in) with the rotor
    inertias added (``Z1 = a1 + J1``, ``Z2 = a3``, ``Z3 = a3 + J2``, ``P = b``) and the
    actuator's friction (0 with the actuator off)."""
    a1, _, a3, b1, b2 = scenario.arm.with_payload(scenario.payload).base_parameters()
    act = scenario.actuator
    th = np.zeros(N_BASE)
    j = _pair(act.rotor_inertia) if act.enabled else np.zeros(2)
    th[INERTIAL] = (a1 + j[0], a3, a3 + j[1], b1, b2)
    if act.enabled:
        th[5:7] = _pair(act.viscous)
        th[7:9] = _pair(act.coulomb)
    return th


def calibration_regressor(q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, arm: ArmParams,
                          coulomb_velocity: float) -> np.ndarray:
    """``Y`` with tau = Y theta [N·m], theta = :data:`BASE_NAMES` (module docstring): the
    columns of :func:`twolink_gym.dynamics.base_regressor` (the one copy of Eq. 1's formulas;
    ``arm``'s ``g`` and ``coriolis``) combined for the rotor inertias and ``a2 = L1 P2``, and the
    friction columns ``dq_j`` and ``s(dq_j)`` (the smooth sign with ``coulomb_velocity`` v_c
    [rad/s]).

    ``q`` [rad], ``dq`` [rad/s], ``ddq`` [rad/s^2] of shape (..., 2). Returns (..., 2, 9).
    """
    q, dq, ddq = (np.asarray(a, dtype=np.float64) for a in (q, dq, ddq))
    Ya = base_regressor(q, dq, ddq, arm)  # (..., 2, 5): a1, a2, a3, b1, b2
    Y = np.zeros((*Ya.shape[:-1], N_BASE))
    Y[..., 0] = Ya[..., 0]  # Z1 = a1 + J1: the a1 column is (ddq1, 0)
    Y[..., 0, 1] = Ya[..., 0, 2]  # Z2 = a3, less the J2 = Z3 - Z2 share of M22
    Y[..., 1, 1] = Ya[..., 1, 2] - ddq[..., 1]
    Y[..., 1, 2] = ddq[..., 1]  # Z3 = a3 + J2 on M22
    Y[..., 3] = Ya[..., 3]
    Y[..., 4] = arm.L1 * Ya[..., 1] + Ya[..., 4]  # a2 = L1 P2
    s = smooth_sign(dq, coulomb_velocity)
    Y[..., 0, 5] = dq[..., 0]
    Y[..., 1, 6] = dq[..., 1]
    Y[..., 0, 7] = s[..., 0]
    Y[..., 1, 8] = s[..., 1]
    return Y


def base_torque(theta: ArrayLike, q: ArrayLike, dq: ArrayLike, ddq: ArrayLike, arm: ArmParams,
                coulomb_velocity: float) -> np.ndarray:
    """The joint torque [N·m] (..., 2) of the base-parameter model ``theta`` (9,) producing the
    motion (q, dq, ddq) (Eq. 1 with friction)."""
    return (calibration_regressor(q, dq, ddq, arm, coulomb_velocity)
            @ np.asarray(theta, np.float64))


def mass_matrix_pd(theta: ArrayLike, L1: float) -> bool:
    """Whether M(q) of the base parameters is positive definite for every elbow angle:
    Z3 > 0 and det M = (Z1 + 2 a c)(Z3) - (Z2 + a c)^2 > 0 for c = cos q2 in [-1, 1],
    a = L1 P2 (the determinant is a concave quadratic in c, so its ends decide)."""
    z1, z2, z3, _, p2 = np.asarray(theta, dtype=np.float64)[:5]
    a = L1 * p2
    if not (z3 > 0):
        return False
    return all((z1 + 2 * a * c) * z3 - (z2 + a * c) ** 2 > 0 and z1 + 2 * a * c > 0
               for c in (-1.0, 1.0))


# --- back to link parameters ---------------------------------------------------------------------

def _scales(ref: LinkParams, L1: float, L2: float) -> np.ndarray:
    """The yardstick of each link parameter for "closest to the base" [its unit]."""
    mass = max(ref.m1 + ref.m2, 1e-3)
    inertia = max(mass * (L1 * L1 + L2 * L2), 1e-9)
    return np.array([max(ref.m1, 0.05 * mass), L1, max(ref.I1, 0.01 * inertia),
                     max(ref.rotor_inertia_1, 0.01 * inertia), max(ref.m2, 0.05 * mass), L2,
                     max(ref.I2, 0.01 * inertia), max(ref.rotor_inertia_2, 0.01 * inertia)])


def consistent_links(theta: ArrayLike, base: Scenario) -> tuple[LinkParams, np.ndarray, str]:
    r"""Physically consistent link parameters for the inertial base parameters of ``theta``.

    Solves :math:`\min_x \sum_k ((x_k - x^0_k)/s_k)^2` subject to ``base_of_links(x) =
    theta[:5]`` and :math:`m_i \ge 10^{-3} m^0`, :math:`I_i, J_i \ge 0`, :math:`0 \le l_{ci} \le
    1.5 L_i` (``params.LC_MAX``), with :math:`x^0` the base scenario's link parameters
    (:func:`links_of_scenario`) and :math:`s` their yardsticks (the value, floored at a few per
    cent of the arm's mass or inertia): where the base parameters cannot tell link parameters
    apart, the answer is the base's. If no consistent set gives ``theta`` exactly (e.g. a fit
    with Z3 < Z2, a negative rotor inertia), the base-parameter equations are met in least
    squares instead, relative to each parameter's size, and the message says so.

    Returns ``(links, achieved, message)``: the :class:`LinkParams`, the inertial base
    parameters they give (5,) and '' or the note.
    """
    th = np.asarray(theta, dtype=np.float64).reshape(-1)[:5]
    if th.size != 5 or not np.all(np.isfinite(th)):
        raise InputError(f"theta must hold 5 finite inertial base parameters, got {theta!r}")
    L1, L2 = base.arm.L1, base.arm.L2
    ref = links_of_scenario(base)
    x0 = ref.as_array()
    s = _scales(ref, L1, L2)
    lo = np.array([1e-3 * max(ref.m1, 1e-3), 0.0, 0.0, 0.0, 1e-3 * max(ref.m2, 1e-3), 0.0, 0.0,
                   0.0])
    hi = np.array([np.inf, LC_MAX * L1, np.inf, np.inf, np.inf, LC_MAX * L2, np.inf, np.inf])
    tscale = np.maximum(np.abs(th), 1e-9)
    start = np.clip(x0, lo, np.where(np.isfinite(hi), hi, x0 + 1.0))

    def eq(z: np.ndarray) -> np.ndarray:
        return (base_of_links(z * s, L1) - th) / tscale

    def cost(z: np.ndarray) -> float:
        d = z - x0 / s
        return float(d @ d)

    def cost_grad(z: np.ndarray) -> np.ndarray:
        return 2.0 * (z - x0 / s)

    bounds = optimize.Bounds(lo / s, hi / s)
    best = None
    for z_start in (start / s, _feasible_guess(th, ref, L1, L2, lo) / s):
        sol = optimize.minimize(cost, z_start, jac=cost_grad, method="SLSQP", bounds=bounds,
                                constraints=[{"type": "eq", "fun": eq}],
                                options={"maxiter": 500, "ftol": 1e-14})
        if np.max(np.abs(eq(sol.x))) < 1e-7 and (best is None or cost(sol.x) < cost(best)):
            best = sol.x
    message = ""
    if best is None:  # no consistent set: the closest base parameters a consistent arm has
        res = optimize.least_squares(
            lambda z: np.concatenate([eq(z) * 1e3, (z - x0 / s) * 1e-3]), start / s,
            bounds=(lo / s, hi / s), method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14)
        best = res.x
        message = ("no physically consistent arm has exactly the fitted base parameters; the "
                   "link parameters are the consistent arm closest to them (relative "
                   "difference up to " f"{np.max(np.abs(eq(best))):.2g})")
    x = np.clip(best * s, lo, hi)
    return LinkParams.from_array(x), base_of_links(x, L1), message


def _feasible_guess(th: np.ndarray, ref: LinkParams, L1: float, L2: float,
                    lo: np.ndarray) -> np.ndarray:
    """A start that meets the equations when they can be met: the base's lc, with the masses
    from the first moments and the inertias from the constants (clipped at the bounds)."""
    z1, z2, z3, p1, p2 = th
    lc2 = min(max(ref.lc2, 1e-3 * L2), 0.9 * max(z2, 1e-12) / max(p2, 1e-12))
    m2 = max(p2 / max(lc2, 1e-12), lo[4])
    i2 = max(z2 - m2 * lc2 * lc2, 0.0)
    m1lc1 = max(p1 - m2 * L1, 1e-12)
    lc1 = min(max(ref.lc1, 1e-3 * L1), 0.9 * max(z1 - z2 - m2 * L1 * L1, 1e-12) / m1lc1)
    m1 = max(m1lc1 / max(lc1, 1e-12), lo[0])
    rest = z1 - z2 - m2 * L1 * L1 - m1 * lc1 * lc1
    j1 = max(min(ref.rotor_inertia_1, rest), 0.0)
    i1 = max(rest - j1, 0.0)
    return np.array([m1, lc1, i1, j1, m2, lc2, i2, max(z3 - z2, 0.0)])


def identifiability(links: LinkParams, base: Scenario, rel_tol: float = 1e-6
                    ) -> dict[str, bool]:
    """Which link parameters the inertial base parameters determine on their own, at
    ``links``: parameter ``k`` is separately identifiable when no change of the link
    parameters that keeps every base parameter moves it (its coordinate has no component in
    the null space of d(base)/d(links), in units of the yardsticks of
    :func:`consistent_links`, from ``base``). Friction is always
    identified with its joint's motion, so it is not listed."""
    L1, L2 = base.arm.L1, base.arm.L2
    x = links.as_array()
    h = 1e-6 * np.maximum(np.abs(x), 1e-6)
    jac = np.stack([(base_of_links(x + h[k] * np.eye(8)[k], L1)
                     - base_of_links(x - h[k] * np.eye(8)[k], L1)) / (2 * h[k])
                    for k in range(8)], axis=1)  # (5, 8)
    js = jac * _scales(links_of_scenario(base), L1, L2)[None, :]
    _, sv, vt = np.linalg.svd(js)
    rank = int(np.sum(sv > rel_tol * sv[0]))
    null = vt[rank:]  # (8 - rank, 8) in scaled coordinates
    weight = np.sqrt(np.sum(null * null, axis=0))
    return {n: bool(w < math.sqrt(rel_tol)) for n, w in zip(LINK_NAMES, weight, strict=True)}


def scenario_with_links(base: Scenario, links: LinkParams, viscous: ArrayLike,
                        coulomb: ArrayLike) -> Scenario:
    """``base`` with the arm's link parameters (``m``, ``lc``, ``I`` of
    :class:`~twolink_gym.params.ArmParams`), the rotor inertias and the friction set, the
    payload folded into link 2 (``payload = 0``) and the actuator on."""
    act = {"enabled": True,
           "rotor_inertia": (links.rotor_inertia_1, links.rotor_inertia_2),
           "viscous": tuple(float(v) for v in _pair(viscous)),
           "coulomb": tuple(float(v) for v in _pair(coulomb))}
    arm = base.arm.replace(m1=links.m1, m2=links.m2, lc1=links.lc1, lc2=links.lc2,
                           I1=links.I1, I2=links.I2)
    return base.replace(arm=arm, payload=0.0, actuator=act)
