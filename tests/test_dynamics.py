"""Independent physics checks of :mod:`twolink_gym.dynamics` (paper Eq. 1, Appendix A).

The reference model is derived here from scratch with sympy: a Lagrangian written from the
point-mass positions (angles from the upward vertical, y up, ``V = sum m g y``), with no use
of the package's formulas. Everything else (static cases, energy conservation under an RK4
integrator, batching, input validation) is checked against that derivation or by hand.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import sympy as sp

from twolink_gym import dynamics as dyn
from twolink_gym.params import ArmParams

PAPER = ArmParams()
N_STATES = 200


# --- the independent derivation ----------------------------------------------------------------


class Reference:
    """Lambdified M(q), c(q, dq), G(q), T, V and their gradients from a sympy Lagrangian.

    Every callable takes the arm parameters as trailing arguments ``(L1, L2, m1, m2, g, J1,
    J2)``; ``J1``, ``J2`` are extra inertias ``1/2 J_i dq_i^2`` added to T (reflected rotor
    inertia). The bare arm is ``J1 = J2 = 0``.
    """

    def __init__(self) -> None:
        q1, q2, dq1, dq2, ddq1, ddq2 = sp.symbols("q1 q2 dq1 dq2 ddq1 ddq2", real=True)
        L1, L2, m1, m2, g, J1, J2 = sp.symbols("L1 L2 m1 m2 g J1 J2", positive=True)
        q, dq, ddq = [q1, q2], [dq1, dq2], [ddq1, ddq2]
        # Point masses; the angles are functions of time only through the chain rule below.
        x1, y1 = L1 * sp.sin(q1), L1 * sp.cos(q1)
        x2, y2 = x1 + L2 * sp.sin(q1 + q2), y1 + L2 * sp.cos(q1 + q2)

        def ddt(expr):  # total time derivative of an expression in (q, dq)
            return sum(sp.diff(expr, a) * b for a, b in zip(q + dq, dq + ddq, strict=True))

        vx1, vy1, vx2, vy2 = (ddt(e) for e in (x1, y1, x2, y2))
        T = (sp.Rational(1, 2) * m1 * (vx1**2 + vy1**2)
             + sp.Rational(1, 2) * m2 * (vx2**2 + vy2**2)
             + sp.Rational(1, 2) * (J1 * dq1**2 + J2 * dq2**2))
        V = m1 * g * y1 + m2 * g * y2
        Lag = T - V
        # Euler-Lagrange: d/dt(dL/d dq_i) - dL/dq_i = tau_i.
        el = [sp.expand(ddt(sp.diff(Lag, dq[i])) - sp.diff(Lag, q[i])) for i in range(2)]
        M = sp.Matrix(2, 2, lambda i, j: sp.simplify(sp.diff(el[i], ddq[j])))
        zero_v = {dq1: 0, dq2: 0, ddq1: 0, ddq2: 0}
        G = sp.Matrix([sp.simplify(e.subs(zero_v)) for e in el])
        c = sp.Matrix([
            sp.simplify(el[i] - sum(M[i, j] * ddq[j] for j in range(2)) - G[i])
            for i in range(2)
        ])
        # The derivation must have split the equations completely (c has no ddq, no gravity).
        assert all(sp.diff(ci, a) == 0 for ci in c for a in ddq + [g])
        assert all(sp.diff(Mij, a) == 0 for Mij in M for a in dq + ddq + [g])
        E = T + V
        prm = [L1, L2, m1, m2, g, J1, J2]
        args_q, args_qd = [q1, q2, *prm], [q1, q2, dq1, dq2, *prm]
        self.M = sp.lambdify(args_q, M, "numpy")
        self.G = sp.lambdify(args_q, G, "numpy")
        self.c = sp.lambdify(args_qd, c, "numpy")
        self.T = sp.lambdify(args_qd, T, "numpy")
        self.V = sp.lambdify(args_q, V, "numpy")
        self.dE = sp.lambdify(args_qd, [sp.diff(E, a) for a in q + dq], "numpy")
        self.Mdot = sp.lambdify(args_qd, M.applyfunc(ddt), "numpy")
        self.hessV = sp.lambdify(args_q, sp.hessian(V, q), "numpy")
        self.sym = {"M": M, "c": c, "G": G, "q2": q2, "dq1": dq1, "dq2": dq2,
                    "L1": L1, "L2": L2, "m2": m2}


@pytest.fixture(scope="module")
def ref() -> Reference:
    return Reference()


def _prm(p: ArmParams, J=(0.0, 0.0)):
    return (p.L1, p.L2, p.m1, p.m2, p.g, float(J[0]), float(J[1]))


def _mat(f, *cols):
    """Evaluate a lambdified sympy Matrix pointwise over batch columns -> shape (n, r, c)."""
    n = cols[0].shape[0]
    out = []
    for k in range(n):
        out.append(np.array(f(*[c[k] if np.ndim(c) else c for c in cols]), dtype=float))
    return np.array(out).reshape(n, *out[0].shape)


def _states(rng, n=N_STATES):
    q = rng.uniform(-np.pi, np.pi, (n, 2))
    dq = rng.uniform(-5.0, 5.0, (n, 2))
    tau = rng.uniform(-20.0, 20.0, (n, 2))
    return q, dq, tau


def _random_params(rng, k=6, coriolis="lagrange"):
    return [
        ArmParams(L1=rng.uniform(0.05, 2.0), L2=rng.uniform(0.05, 2.0),
                  m1=rng.uniform(0.05, 5.0), m2=rng.uniform(0.05, 5.0),
                  g=rng.uniform(0.0, 20.0), coriolis=coriolis)
        for _ in range(k)
    ]


_rng_p = np.random.default_rng(20240601)
PARAM_SETS = [PAPER, *_random_params(_rng_p)]
PARAM_IDS = ["paper"] + [f"random{i}" for i in range(len(PARAM_SETS) - 1)]


def _close(actual, desired, scale, rtol=1e-12):
    """Agreement to round-off: ``rtol`` relative plus ``rtol * scale`` absolute."""
    np.testing.assert_allclose(actual, desired, rtol=rtol, atol=rtol * scale)


def _scales(p: ArmParams):
    inertia = (p.m1 + p.m2) * (p.L1 + p.L2) ** 2
    return {
        "M": inertia,
        "c": p.m2 * p.L1 * p.L2 * 2 * 25.0 * 2,  # h * |dq|^2 bound, dq in [-5, 5]
        "G": (p.m1 + p.m2) * max(p.g, 1.0) * (p.L1 + p.L2),
    }


# --- 1. comparison with the derivation ---------------------------------------------------------


def test_reference_derivation_is_the_textbook_result(ref):
    """Sanity of the derivation itself (not of the package): the known closed forms."""
    s = ref.sym
    h = s["m2"] * s["L1"] * s["L2"]
    assert sp.simplify(s["M"][0, 1] - s["M"][1, 0]) == 0
    assert sp.simplify(s["c"][1] - h * sp.sin(s["q2"]) * s["dq1"] ** 2) == 0
    expect_c1 = -h * sp.sin(s["q2"]) * (2 * s["dq1"] * s["dq2"] + s["dq2"] ** 2)
    assert sp.simplify(s["c"][0] - expect_c1) == 0


@pytest.mark.parametrize("p", PARAM_SETS, ids=PARAM_IDS)
def test_matches_independent_lagrangian(ref, p):
    rng = np.random.default_rng(hash(p) % 2**32)
    q, dq, tau = _states(rng)
    prm = _prm(p)
    sc = _scales(p)
    M_ref = _mat(ref.M, q[:, 0], q[:, 1], *prm)
    G_ref = _mat(ref.G, q[:, 0], q[:, 1], *prm)[..., 0]
    c_ref = _mat(ref.c, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)[..., 0]
    _close(dyn.mass_matrix(q, p), M_ref, sc["M"])
    _close(dyn.gravity(q, p), G_ref, sc["G"])
    _close(dyn.coriolis(q, dq, p), c_ref, sc["c"])

    ddq_ref = np.linalg.solve(M_ref, (tau - c_ref - G_ref)[..., None])[..., 0]
    ddq = dyn.forward_dynamics(q, dq, tau, p)
    # Solving with M is conditioned by cond(M); compare relative to the size of the result.
    _close(ddq, ddq_ref, np.max(np.abs(ddq_ref)), rtol=1e-10)

    ddq_any = rng.uniform(-50.0, 50.0, q.shape)
    tau_ref = np.einsum("nij,nj->ni", M_ref, ddq_any) + c_ref + G_ref
    _close(dyn.inverse_dynamics(q, dq, ddq_any, p), tau_ref, np.max(np.abs(tau_ref)))

    T_ref = _mat(ref.T, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)
    V_ref = _mat(ref.V, q[:, 0], q[:, 1], *prm)
    e_scale = sc["M"] * 50.0 + sc["G"]
    _close(dyn.kinetic_energy(q, dq, p), T_ref, e_scale)
    _close(dyn.potential_energy(q, p), V_ref, e_scale)
    _close(dyn.energy(q, dq, p), T_ref + V_ref, e_scale)


@pytest.mark.parametrize("J", [(0.135, 0.135), (0.3, 0.01), (0.0, 0.5)])
@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_rotor_inertia_matches_lagrangian_with_half_J_dq2(ref, p, J):
    rng = np.random.default_rng(7)
    q, dq, tau = _states(rng)
    prm = _prm(p, J)
    MJ = _mat(ref.M, q[:, 0], q[:, 1], *prm)
    # The derivation puts J on the diagonal and nowhere else.
    np.testing.assert_allclose(MJ - dyn.mass_matrix(q, p), np.broadcast_to(np.diag(J), MJ.shape),
                               rtol=0, atol=1e-12 * _scales(p)["M"])
    G_ref = _mat(ref.G, q[:, 0], q[:, 1], *prm)[..., 0]
    c_ref = _mat(ref.c, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)[..., 0]
    ddq_ref = np.linalg.solve(MJ, (tau - c_ref - G_ref)[..., None])[..., 0]
    ddq = dyn.forward_dynamics(q, dq, tau, p, rotor_inertia=J)
    _close(ddq, ddq_ref, np.max(np.abs(ddq_ref)), rtol=1e-10)
    T_ref = _mat(ref.T, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)
    _close(dyn.kinetic_energy(q, dq, p, rotor_inertia=J), T_ref, np.max(np.abs(T_ref)))


# --- 2. the Appendix's literal Coriolis row ----------------------------------------------------


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_appendix_coriolis_rows(ref, p):
    pa = p.replace(coriolis="appendix")
    rng = np.random.default_rng(3)
    q, dq, _ = _states(rng)
    c_ref = _mat(ref.c, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *_prm(p))[..., 0]
    ca = dyn.coriolis(q, dq, pa)
    sc = _scales(p)["c"]
    _close(ca[:, 0], c_ref[:, 0], sc)
    h = p.m2 * p.L1 * p.L2
    _close(ca[:, 1], -h * np.sin(q[:, 1]) * dq[:, 0] * dq[:, 1], sc)
    # ... and the two modes genuinely differ in row 2.
    assert np.max(np.abs(ca[:, 1] - c_ref[:, 1])) > 0.1 * h


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_energy_rate_zero_for_lagrange_nonzero_for_appendix(ref, p):
    """dE/dt along the unforced flow, from the sympy gradient of E and the package's ddq.

    dE/dt = dE/dq . dq + dE/ddq . ddq. For an energy-consistent model it vanishes (equivalently
    1/2 dq^T Mdot dq = dq . c, the skew-symmetry of Mdot - 2C). Note that dq . c alone is *not*
    zero even for Lagrange's c; the Appendix's row 2 breaks the identity above, leaving
    dE/dt = h sin q2 dq1 dq2 (dq1 + dq2).
    """
    rng = np.random.default_rng(11)
    q, dq, _ = _states(rng)
    zero = np.zeros_like(q)
    prm = _prm(p)
    grad = _mat(ref.dE, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)
    Mdot = _mat(ref.Mdot, q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], *prm)
    h = p.m2 * p.L1 * p.L2
    power_scale = h * 250.0 + _scales(p)["G"] * 10.0

    for mode, expected in (
        ("lagrange", np.zeros(len(q))),
        ("appendix", h * np.sin(q[:, 1]) * dq[:, 0] * dq[:, 1] * (dq[:, 0] + dq[:, 1])),
    ):
        pm = p.replace(coriolis=mode)
        ddq = dyn.forward_dynamics(q, dq, zero, pm)
        dEdt = np.sum(grad[:, :2] * dq, -1) + np.sum(grad[:, 2:] * ddq, -1)
        np.testing.assert_allclose(dEdt, expected, rtol=1e-9, atol=1e-10 * power_scale)
        imbalance = 0.5 * np.einsum("ni,nij,nj->n", dq, Mdot, dq) - np.sum(
            dq * dyn.coriolis(q, dq, pm), -1
        )
        np.testing.assert_allclose(imbalance, expected, rtol=1e-9, atol=1e-12 * power_scale)
    assert np.max(np.abs(expected)) > 1.0 * h  # the appendix imbalance is not a round-off


# --- 3. energy conservation under a fixed-step RK4 ---------------------------------------------


def _rk4_public(q0, dq0, p, J, dt, n):
    """Classical RK4 on the public, validated ``forward_dynamics`` (tau = 0), batched."""
    zero = np.zeros_like(q0)

    def f(q, dq):
        return dq, dyn.forward_dynamics(q, dq, zero, p, rotor_inertia=J)

    q, dq = q0.copy(), dq0.copy()
    for _ in range(n):
        k1 = f(q, dq)
        k2 = f(q + dt / 2 * k1[0], dq + dt / 2 * k1[1])
        k3 = f(q + dt / 2 * k2[0], dq + dt / 2 * k2[1])
        k4 = f(q + dt * k3[0], dq + dt * k3[1])
        q = q + dt / 6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
        dq = dq + dt / 6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
    return q, dq


@pytest.fixture(scope="module")
def rk4_fast():
    """The same RK4, compiled with numba around the package's elementwise ``accel_terms``.

    ``forward_dynamics`` is a thin validated wrapper of ``dyn.accel_terms`` (checked bit for bit
    by ``test_forward_dynamics_is_accel_terms``), and numba-compiled ``accel_terms`` is what the
    rollout kernel runs. 10 s at 0.25 ms is 160 000 right-hand-side evaluations: through the
    validated numpy API that takes ~10 s, compiled it takes milliseconds (plus ~1-2 s to
    compile). ``test_rk4_fast_matches_public_api`` ties the two integrators together.
    Returns ``run(X0, prm, dt, n, every) -> (max |E - E0| per row, E0, X_end)`` with
    ``X0`` rows (q1, q2, dq1, dq2) and ``prm`` rows (a1, a2, a3, g b1, g b2, J1, J2): the
    arm's ``dynamics_constants()`` and the rotor inertias.
    """
    numba = pytest.importorskip("numba")
    acc = numba.njit(dyn.accel_terms)
    en = numba.njit(dyn.energy_terms)

    @numba.njit
    def run(X0, prm, dt, n, every):
        rows = X0.shape[0]
        h = dt / 2
        worst = np.zeros(rows)
        E0 = np.zeros(rows)
        X_end = np.zeros((rows, 4))
        for i in range(rows):
            A1, A2, A3, G1, G2, J1, J2 = prm[i]
            x1, x2, v1, v2 = X0[i]
            kin, pot = en(x1, x2, v1, v2, A1, A2, A3, G1, G2, J1, J2)
            E0[i] = kin + pot
            for k in range(n):
                a1, b1 = acc(x1, x2, v1, v2, 0.0, 0.0, A1, A2, A3, G1, G2, 0, J1, J2)
                p1, p2, w1, w2 = x1 + h * v1, x2 + h * v2, v1 + h * a1, v2 + h * b1
                a2, b2 = acc(p1, p2, w1, w2, 0.0, 0.0, A1, A2, A3, G1, G2, 0, J1, J2)
                r1, r2, u1, u2 = x1 + h * w1, x2 + h * w2, v1 + h * a2, v2 + h * b2
                a3, b3 = acc(r1, r2, u1, u2, 0.0, 0.0, A1, A2, A3, G1, G2, 0, J1, J2)
                s1, s2, y1, y2 = x1 + dt * u1, x2 + dt * u2, v1 + dt * a3, v2 + dt * b3
                a4, b4 = acc(s1, s2, y1, y2, 0.0, 0.0, A1, A2, A3, G1, G2, 0, J1, J2)
                x1 = x1 + dt / 6 * (v1 + 2.0 * (w1 + u1) + y1)
                x2 = x2 + dt / 6 * (v2 + 2.0 * (w2 + u2) + y2)
                v1 = v1 + dt / 6 * (a1 + 2.0 * (a2 + a3) + a4)
                v2 = v2 + dt / 6 * (b1 + 2.0 * (b2 + b3) + b4)
                if (k + 1) % every == 0 or k == n - 1:
                    kin, pot = en(x1, x2, v1, v2, A1, A2, A3, G1, G2, J1, J2)
                    worst[i] = max(worst[i], abs(kin + pot - E0[i]))
            X_end[i, 0], X_end[i, 1], X_end[i, 2], X_end[i, 3] = x1, x2, v1, v2
        return worst, E0, X_end

    return run


def _prm_rows(arms_J):
    return np.array([[*a.dynamics_constants(), j[0], j[1]] for a, j in arms_J], dtype=float)


def test_forward_dynamics_is_accel_terms():
    rng = np.random.default_rng(5)
    q, dq, tau = _states(rng, 50)
    for J in ((0.0, 0.0), (0.135, 0.2)):
        a1, a2 = dyn.accel_terms(q[:, 0], q[:, 1], dq[:, 0], dq[:, 1], tau[:, 0], tau[:, 1],
                                 *PAPER.dynamics_constants(), 0, *J)
        np.testing.assert_array_equal(dyn.forward_dynamics(q, dq, tau, PAPER, J),
                                      np.stack([a1, a2], -1))


START_Q = np.array([[0.3, -0.5], [2.5, 1.0], [-1.0, 3.0]])
START_DQ = np.array([[1.0, -2.0], [-3.0, 4.0], [0.5, 0.5]])
INERTIAS = [(0.0, 0.0), (0.135, 0.135), (0.3, 0.02)]


def test_rk4_fast_matches_public_api(rk4_fast):
    """0.25 s of RK4 on ``forward_dynamics`` (batched over the starts) = the compiled run."""
    dt, n = 2.5e-4, 1000
    for J in INERTIAS[:2]:
        q, dq = _rk4_public(START_Q, START_DQ, PAPER, J, dt, n)
        _, _, X = rk4_fast(np.concatenate([START_Q, START_DQ], -1),
                           _prm_rows([(PAPER, J)] * len(START_Q)), dt, n, n)
        np.testing.assert_allclose(X, np.concatenate([q, dq], -1), rtol=1e-11, atol=1e-11)


def test_energy_conserved_by_rk4_over_10s(rk4_fast):
    """tau = 0, no friction, dt = 0.25 ms, 10 s: |E(t) - E0| / max(|E0|, S) < 1e-6 throughout.

    S = (m1 + m2) g L1 + m2 g L2 is the potential-energy scale (the arm's height times its
    weight); it guards against dividing by a total energy that happens to be near zero.
    Three starts on the paper's arm and on a random arm, each bare, with the reflected rotor
    inertia of docs/design.md §2 (0.135 kg m^2 per joint), and with an uneven pair.
    Energy is sampled every 10 steps (2.5 ms).
    """
    cases = [(a, j) for a in (PAPER, PARAM_SETS[1]) for j in INERTIAS for _ in START_Q]
    prm = _prm_rows(cases)
    X0 = np.tile(np.concatenate([START_Q, START_DQ], -1), (len(cases) // len(START_Q), 1))
    # The integrator's energy is the public one.
    for (a, j), x, e0 in zip(cases, X0, rk4_fast(X0, prm, 2.5e-4, 0, 1)[1], strict=True):
        assert dyn.energy(x[:2], x[2:], a, rotor_inertia=j) == pytest.approx(e0, rel=1e-14)

    worst, E0, X = rk4_fast(X0, prm, 2.5e-4, 40_000, 10)
    S = prm[:, 3] + prm[:, 4]  # g b1 + g b2: (m1 + m2) g L1 + m2 g L2 for point masses
    rel = worst / np.maximum(np.abs(E0), S)
    assert np.all(rel < 1e-6), rel
    # The motion was not trivial: every arm ended far from where it started.
    assert np.all(np.abs(X - X0).max(-1) > 0.1)
    # Control: the Appendix's Coriolis row, integrated the same way (public API, 0.5 s), does
    # not conserve energy -- so the check above has teeth.
    pa = PAPER.replace(coriolis="appendix")
    q, dq = _rk4_public(START_Q, START_DQ, pa, (0.0, 0.0), 2.5e-4, 2000)
    drift = np.abs(dyn.energy(q, dq, pa) - dyn.energy(START_Q, START_DQ, pa))
    S0 = (PAPER.m1 + PAPER.m2) * PAPER.g * PAPER.L1 + PAPER.m2 * PAPER.g * PAPER.L2
    assert np.max(drift) / S0 > 1e-3


# --- 4. hand-checked static cases --------------------------------------------------------------


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_gravity_hand_cases(p):
    np.testing.assert_array_equal(dyn.gravity([0.0, 0.0], p), [0.0, 0.0])
    G = dyn.gravity([np.pi / 2, 0.0], p)
    g1 = -((p.m1 + p.m2) * p.L1 + p.m2 * p.L2) * p.g
    g2 = -p.m2 * p.g * p.L2
    np.testing.assert_allclose(G, [g1, g2], rtol=1e-14)
    # Hanging straight down: no gravity torque (sin(pi) ~ 1e-16 is round-off).
    np.testing.assert_allclose(dyn.gravity([np.pi, 0.0], p), [0.0, 0.0],
                               atol=1e-14 * _scales(p)["G"])
    # Arm horizontal at the elbow only: q = (0, pi/2) -> only the outer mass has a lever arm.
    np.testing.assert_allclose(dyn.gravity([0.0, np.pi / 2], p), [g2, g2], rtol=1e-14)


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_hanging_down_is_potential_minimum(ref, p):
    if p.g == 0.0:
        pytest.skip("no gravity")
    q_down = np.array([np.pi, 0.0])
    V0 = dyn.potential_energy(q_down, p)
    assert V0 == pytest.approx(-((p.m1 + p.m2) * p.L1 + p.m2 * p.L2) * p.g, rel=1e-14)
    rng = np.random.default_rng(2)
    delta = rng.normal(size=(500, 2)) * 10.0 ** rng.uniform(-3, 0, (500, 1))
    assert np.all(dyn.potential_energy(q_down + delta, p) > V0)
    # Strict minimum: positive definite Hessian (from the sympy derivation).
    H = np.array(ref.hessV(*q_down, *_prm(p)), dtype=float)
    assert np.all(np.linalg.eigvalsh(H) > 0)
    # ... while straight up is a maximum of V.
    V_up = dyn.potential_energy([0.0, 0.0], p)
    assert np.all(dyn.potential_energy(delta, p) < V_up)


@pytest.mark.parametrize("p", PARAM_SETS, ids=PARAM_IDS)
def test_mass_matrix_symmetric_positive_definite(p):
    rng = np.random.default_rng(4)
    q = rng.uniform(-np.pi, np.pi, (500, 2))
    M = dyn.mass_matrix(q, p)
    np.testing.assert_array_equal(M, np.swapaxes(M, -1, -2))
    lam = np.linalg.eigvalsh(M)
    assert np.all(lam > 0)
    # det M = L1^2 L2^2 m2 (m1 + m2 sin^2 q2) > 0, a closed form derived by hand.
    det = p.L1**2 * p.L2**2 * p.m2 * (p.m1 + p.m2 * np.sin(q[:, 1]) ** 2)
    np.testing.assert_allclose(np.linalg.det(M), det, rtol=1e-9)


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_mass_matrix_straight_arm_by_hand(p):
    """At q2 = 0 the arm is one rod: M11 = m1 L1^2 + m2 (L1+L2)^2, M12 = m2 L2 (L1+L2)."""
    for q1 in (0.0, 1.234, -2.0):
        M = dyn.mass_matrix([q1, 0.0], p)
        m11 = p.m1 * p.L1**2 + p.m2 * (p.L1 + p.L2) ** 2
        m12 = p.m2 * p.L2 * (p.L1 + p.L2)
        np.testing.assert_allclose(M, [[m11, m12], [m12, p.m2 * p.L2**2]], rtol=1e-14)


@pytest.mark.parametrize("mode", ["lagrange", "appendix"])
@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_inverse_forward_round_trip(p, mode):
    p = p.replace(coriolis=mode)
    rng = np.random.default_rng(9)
    q, dq, tau = _states(rng)
    ddq = dyn.forward_dynamics(q, dq, tau, p)
    np.testing.assert_allclose(dyn.inverse_dynamics(q, dq, ddq, p), tau, rtol=1e-10,
                               atol=1e-10 * 20.0)
    u = rng.uniform(-30, 30, q.shape)
    np.testing.assert_allclose(dyn.forward_dynamics(q, dq, dyn.inverse_dynamics(q, dq, u, p), p),
                               u, rtol=1e-9, atol=1e-9 * 30.0)


@pytest.mark.parametrize("mode", ["lagrange", "appendix"])
def test_zero_velocity_zero_coriolis(mode):
    p = PAPER.replace(coriolis=mode)
    q = np.random.default_rng(1).uniform(-np.pi, np.pi, (100, 2))
    np.testing.assert_array_equal(np.abs(dyn.coriolis(q, np.zeros(2), p)), 0.0)
    # At rest the acceleration is pure gravity: ddq = -M^-1 G.
    ddq = dyn.forward_dynamics(q, np.zeros(2), np.zeros(2), p)
    expect = -np.linalg.solve(dyn.mass_matrix(q, p), dyn.gravity(q, p)[..., None])[..., 0]
    np.testing.assert_allclose(ddq, expect, rtol=1e-10, atol=1e-10)


def test_coriolis_quadratic_in_velocity():
    rng = np.random.default_rng(6)
    q, dq, _ = _states(rng, 50)
    for s in (-1.0, 2.0, 0.5):
        np.testing.assert_allclose(dyn.coriolis(q, s * dq), s * s * dyn.coriolis(q, dq),
                                   rtol=1e-13, atol=1e-13)


# --- 5. batching and kinematics ----------------------------------------------------------------


@pytest.mark.parametrize("lead", [(), (5,), (4, 3)])
def test_batch_shapes(lead):
    rng = np.random.default_rng(0)
    q, dq, tau = (rng.normal(size=(*lead, 2)) for _ in range(3))
    assert dyn.mass_matrix(q).shape == (*lead, 2, 2)
    for arr in (dyn.coriolis(q, dq), dyn.gravity(q), dyn.forward_dynamics(q, dq, tau),
                dyn.inverse_dynamics(q, dq, tau), dyn.forward_kinematics(q)):
        assert arr.shape == (*lead, 2)
    for arr in (dyn.energy(q, dq), dyn.kinetic_energy(q, dq), dyn.potential_energy(q)):
        assert np.shape(arr) == lead
    # Batched results equal the per-sample ones.
    flat_q, flat_dq, flat_tau = (a.reshape(-1, 2) for a in (q, dq, tau))
    ddq = dyn.forward_dynamics(q, dq, tau).reshape(-1, 2)
    for i in range(flat_q.shape[0]):
        np.testing.assert_allclose(ddq[i], dyn.forward_dynamics(flat_q[i], flat_dq[i],
                                                                flat_tau[i]), rtol=1e-15)


def test_broadcasting_q_against_dq():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(1, 2))
    dq = rng.normal(size=(7, 2))
    tau = rng.normal(size=(2,))
    c = dyn.coriolis(q, dq)
    ddq = dyn.forward_dynamics(q, dq, tau)
    E = dyn.energy(q, dq)
    assert c.shape == (7, 2) and ddq.shape == (7, 2) and E.shape == (7,)
    for i in range(7):
        np.testing.assert_allclose(c[i], dyn.coriolis(q[0], dq[i]), rtol=1e-15)
        np.testing.assert_allclose(ddq[i], dyn.forward_dynamics(q[0], dq[i], tau), rtol=1e-15)
    # (5, 1, 2) against (3, 2) -> (5, 3, 2)
    assert dyn.inverse_dynamics(rng.normal(size=(5, 1, 2)), rng.normal(size=(3, 2)),
                                np.zeros(2)).shape == (5, 3, 2)


@pytest.mark.parametrize("p", PARAM_SETS[:3], ids=PARAM_IDS[:3])
def test_forward_kinematics(p):
    s = p.L1 + p.L2
    np.testing.assert_allclose(dyn.forward_kinematics([0.0, 0.0], p), [0.0, s], atol=1e-15)
    np.testing.assert_allclose(dyn.forward_kinematics([np.pi / 2, 0.0], p), [s, 0.0],
                               atol=1e-15 * s)
    np.testing.assert_allclose(dyn.forward_kinematics([0.0, np.pi / 2], p), [p.L2, p.L1],
                               atol=1e-15 * s)
    # Potential energy is sum m g y of the two masses: consistent with the kinematics.
    q = np.random.default_rng(8).uniform(-np.pi, np.pi, (20, 2))
    y2 = dyn.forward_kinematics(q, p)[:, 1]
    y1 = p.L1 * np.cos(q[:, 0])
    np.testing.assert_allclose(dyn.potential_energy(q, p), p.g * (p.m1 * y1 + p.m2 * y2),
                               rtol=1e-12, atol=1e-12 * _scales(p)["G"])


# --- 6. bad input ------------------------------------------------------------------------------


_GOOD = np.zeros(2)


def _calls(q=_GOOD, dq=_GOOD, tau=_GOOD, params=None):
    return [
        lambda: dyn.mass_matrix(q, params),
        lambda: dyn.coriolis(q, dq, params),
        lambda: dyn.gravity(q, params),
        lambda: dyn.forward_dynamics(q, dq, tau, params),
        lambda: dyn.inverse_dynamics(q, dq, tau, params),
        lambda: dyn.energy(q, dq, params),
        lambda: dyn.kinetic_energy(q, dq, params),
        lambda: dyn.potential_energy(q, params),
        lambda: dyn.forward_kinematics(q, params),
    ]


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_q_rejected(bad):
    for call in _calls(q=np.array([[0.1, 0.2], [bad, 0.0]])):
        with pytest.raises(ValueError, match=r"\bq\b"):
            call()


def test_non_finite_dq_tau_rejected():
    bad = np.array([0.0, np.nan])
    for call in _calls(dq=bad)[1:2] + _calls(dq=bad)[3:7]:
        with pytest.raises(ValueError, match=r"\bdq\b"):
            call()
    with pytest.raises(ValueError, match=r"\btau\b"):
        dyn.forward_dynamics(_GOOD, _GOOD, bad)
    with pytest.raises(ValueError, match=r"\bddq\b"):
        dyn.inverse_dynamics(_GOOD, _GOOD, bad)
    with pytest.raises(ValueError, match="rotor_inertia"):
        dyn.forward_dynamics(_GOOD, _GOOD, _GOOD, rotor_inertia=(np.nan, 0.0))


@pytest.mark.parametrize("shape", [(3,), (5, 3), (1,), (2, 2, 1)])
def test_wrong_trailing_shape_rejected(shape):
    bad = np.zeros(shape)
    for call in _calls(q=bad):
        with pytest.raises(ValueError, match="shape"):
            call()
    with pytest.raises(ValueError, match="shape"):
        dyn.coriolis(_GOOD, bad)
    with pytest.raises(ValueError, match="shape"):
        dyn.forward_dynamics(_GOOD, _GOOD, bad)


def test_non_numeric_rejected():
    with pytest.raises(ValueError, match=r"\bq\b"):
        dyn.gravity(["a", "b"])


@pytest.mark.parametrize("params", [{"L1": 0.3}, (0.3, 0.3, 1.0, 1.0), "paper", 1.0])
def test_params_must_be_armparams(params):
    for call in _calls(params=params):
        with pytest.raises(ValueError, match="params"):
            call()


@pytest.mark.parametrize(
    ("field", "value"),
    [("L1", 0.0), ("L2", -0.1), ("m1", 0.0), ("m2", -1.0), ("L1", math.nan), ("m2", math.inf),
     ("g", -9.81), ("g", math.nan), ("coriolis", "foo"), ("coriolis", None), ("L1", "long")],
)
def test_armparams_validation_names_field(field, value):
    with pytest.raises(ValueError, match=field):
        ArmParams(**{field: value})
    with pytest.raises(ValueError, match=field):
        PAPER.replace(**{field: value})


def test_armparams_defaults_are_the_paper():
    assert (PAPER.L1, PAPER.L2, PAPER.m1, PAPER.m2, PAPER.g) == (0.320, 0.360, 0.386, 0.722, 9.81)
    assert PAPER.coriolis == "lagrange" and PAPER.coriolis_mode == 0
    assert PAPER.replace(coriolis="appendix").coriolis_mode == 1
