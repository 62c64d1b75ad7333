"""The general rigid two-link arm: links with distributed mass (twolink_gym.dynamics).

The model (docs/model.md) is checked against two independent derivations -- a sympy
Lagrangian written here from the positions of the links' centres of mass, a tip payload and
rotor inertias, and MuJoCo (tests/mujoco_arm.py) -- and through every place the arm's
physics runs: the kernels' RK4 (energy, SIMD against scalar, lanes), the controllers' model
terms, the envs, the scenario files and the identification regressor. The paper's
point-mass arm is the default: its constants are checked to be the very products the
point-mass formulas form.
"""

from __future__ import annotations

import os

import gymnasium as gym
import numpy as np
import pytest
import sympy as sp

import twolink_gym as tg
from twolink_gym import _scalar_kernel as S
from twolink_gym import dynamics as dyn
from twolink_gym import layout as L
from twolink_gym.errors import InputError
from twolink_gym.identify.regressor import I_PAYLOAD, regressor
from twolink_gym.params import LC_MAX, ArmParams, BaseParameters

if os.environ.get("CI"):  # the dev extra has mujoco: on CI its absence is a failure
    import mujoco  # noqa: F401
else:
    pytest.importorskip("mujoco")

from mujoco_arm import build_arm  # noqa: E402  after the check above

RIG = ArmParams(L1=0.32, L2=0.36, m1=0.9, m2=0.7, lc1=0.13, lc2=0.21, I1=0.006, I2=0.004)
"""A distributed arm: a heavy first link with its motor near the shoulder, a lighter second."""


def _random_arms(rng, k):
    """k arms with random lengths, masses, centres of mass (inside the links and up to 1.4 L
    beyond the joint), inertias and Coriolis rows; and a payload and rotor inertias each."""
    out = []
    for i in range(k):
        L1, L2 = rng.uniform(0.1, 1.0, 2)
        arm = ArmParams(L1=L1, L2=L2, m1=rng.uniform(0.1, 3.0), m2=rng.uniform(0.1, 3.0),
                        g=rng.uniform(0.0, 15.0), lc1=rng.uniform(0.05, 1.4) * L1,
                        lc2=rng.uniform(0.05, 1.4) * L2, I1=rng.uniform(0.0, 0.05),
                        I2=rng.uniform(0.0, 0.05), coriolis="appendix" if i == 1 else "lagrange")
        out.append((arm, float(rng.uniform(0.0, 0.5)), tuple(rng.uniform(0.0, 0.2, 2))))
    return out


ARMS = _random_arms(np.random.default_rng(2024), 5)


def _states(rng, n=100):
    return (rng.uniform(-np.pi, np.pi, (n, 2)), rng.uniform(-5.0, 5.0, (n, 2)),
            rng.uniform(-20.0, 20.0, (n, 2)))


def _scale(arm: ArmParams) -> float:
    """An inertia scale [kg m^2] of the arm: its largest entry of M over q."""
    a1, a2, _, _, _ = arm.base_parameters()
    return a1 + 2.0 * abs(a2)


# --- 1. an independent Lagrangian ----------------------------------------------------------


class Lagrangian:
    """M(q), c(q, dq), G(q) of two links with centres of mass on their lines, link inertias, a
    point payload at the tip and rotor inertias on the joints, derived with sympy from the
    bodies' positions (angles from the upward vertical, y up, V = sum m g y)."""

    def __init__(self) -> None:
        q1, q2, dq1, dq2, ddq1, ddq2 = sp.symbols("q1 q2 dq1 dq2 ddq1 ddq2", real=True)
        L1, L2, m1, m2, lc1, lc2, I1, I2, mp, g, J1, J2 = sp.symbols(
            "L1 L2 m1 m2 lc1 lc2 I1 I2 mp g J1 J2", nonnegative=True)
        q, dq, ddq = [q1, q2], [dq1, dq2], [ddq1, ddq2]
        c1 = (lc1 * sp.sin(q1), lc1 * sp.cos(q1))
        elbow = (L1 * sp.sin(q1), L1 * sp.cos(q1))
        c2 = (elbow[0] + lc2 * sp.sin(q1 + q2), elbow[1] + lc2 * sp.cos(q1 + q2))
        tip = (elbow[0] + L2 * sp.sin(q1 + q2), elbow[1] + L2 * sp.cos(q1 + q2))

        def ddt(e):
            return sum(sp.diff(e, a) * b for a, b in zip(q + dq, dq + ddq, strict=True))

        def kin(m, p):
            return sp.Rational(1, 2) * m * (ddt(p[0]) ** 2 + ddt(p[1]) ** 2)

        T = (kin(m1, c1) + kin(m2, c2) + kin(mp, tip)
             + sp.Rational(1, 2) * (I1 * dq1**2 + I2 * (dq1 + dq2) ** 2)
             + sp.Rational(1, 2) * (J1 * dq1**2 + J2 * dq2**2))
        V = g * (m1 * c1[1] + m2 * c2[1] + mp * tip[1])
        el = [sp.expand(ddt(sp.diff(T - V, dq[i])) - sp.diff(T - V, q[i])) for i in range(2)]
        M = sp.Matrix(2, 2, lambda i, j: sp.simplify(sp.diff(el[i], ddq[j])))
        rest = {dq1: 0, dq2: 0, ddq1: 0, ddq2: 0}
        G = sp.Matrix([sp.simplify(e.subs(rest)) for e in el])
        c = sp.Matrix([sp.simplify(el[i] - M[i, 0] * ddq1 - M[i, 1] * ddq2 - G[i])
                       for i in range(2)])
        assert all(sp.diff(ci, a) == 0 for ci in c for a in ddq + [g])
        prm = [L1, L2, m1, m2, lc1, lc2, I1, I2, mp, g, J1, J2]
        self.M = sp.lambdify([q1, q2, *prm], M, "numpy")
        self.G = sp.lambdify([q1, q2, *prm], G, "numpy")
        self.c = sp.lambdify([q1, q2, dq1, dq2, *prm], c, "numpy")


@pytest.fixture(scope="module")
def lag() -> Lagrangian:
    return Lagrangian()


def _prm(arm: ArmParams, mp: float, J) -> tuple[float, ...]:
    lc1, lc2 = arm.centres_of_mass
    return (arm.L1, arm.L2, arm.m1, arm.m2, lc1, lc2, arm.I1, arm.I2, mp, arm.g, J[0], J[1])


@pytest.mark.parametrize("k", range(len(ARMS)))
def test_matches_an_independent_lagrangian(lag, k):
    """M, c, G and the accelerations of distributed links with a payload and rotor inertias."""
    arm, mp, J = ARMS[k]
    plant = arm.with_payload(mp)
    q, dq, tau = _states(np.random.default_rng(k))
    prm = _prm(arm, mp, J)
    M = np.array([lag.M(a, b, *prm) for a, b in q], dtype=float)
    G = np.array([lag.G(a, b, *prm) for a, b in q], dtype=float)[..., 0]
    c = np.array([lag.c(*x, *v, *prm) for x, v in zip(q, dq, strict=True)], dtype=float)[..., 0]
    s = _scale(plant) + max(J)
    np.testing.assert_allclose(dyn.mass_matrix(q, plant) + np.diag(J), M, rtol=1e-12,
                               atol=1e-12 * s)
    np.testing.assert_allclose(dyn.gravity(q, plant), G, rtol=1e-12, atol=1e-12 * s * arm.g)
    if arm.coriolis == "lagrange":
        np.testing.assert_allclose(dyn.coriolis(q, dq, plant), c, rtol=1e-12, atol=1e-11 * s)
        want = np.linalg.solve(M, (tau - c - G)[..., None])[..., 0]
        got = dyn.forward_dynamics(q, dq, tau, plant, rotor_inertia=J)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    else:  # the Appendix's row 2, -a2 sin q2 dq1 dq2, in place of the Lagrangian's
        a2 = plant.base_parameters().a2
        want = c.copy()
        want[:, 1] = -a2 * np.sin(q[:, 1]) * dq[:, 0] * dq[:, 1]
        np.testing.assert_allclose(dyn.coriolis(q, dq, plant), want, rtol=1e-12,
                                   atol=1e-11 * s)


def test_base_parameters_are_the_textbook_sums():
    for arm, mp, _ in ARMS:
        lc1, lc2 = arm.centres_of_mass
        m1, m2, L1, L2 = arm.m1, arm.m2 + mp, arm.L1, arm.L2
        lc2p = (arm.m2 * lc2 + mp * L2) / m2  # link 2 with the payload: centre, inertia
        I2p = arm.I2 + arm.m2 * (lc2 - lc2p) ** 2 + mp * (L2 - lc2p) ** 2
        want = (m1 * lc1**2 + arm.I1 + m2 * (L1**2 + lc2p**2) + I2p, m2 * L1 * lc2p,
                m2 * lc2p**2 + I2p, m1 * lc1 + m2 * L1, m2 * lc2p)
        got = arm.with_payload(mp).base_parameters()
        assert isinstance(got, BaseParameters)
        np.testing.assert_allclose(got, want, rtol=1e-13)
        # a unit of payload adds (L1^2 + L2^2, L1 L2, L2^2, L1, L2) per kg
        np.testing.assert_allclose(
            np.subtract(got, arm.base_parameters()),
            mp * np.array([L1**2 + L2**2, L1 * L2, L2**2, L1, L2]), rtol=1e-10, atol=1e-15)
        assert got.a2 == pytest.approx(L1 * got.b2, rel=1e-14)  # rigid, no perpendicular offset
        g = arm.g
        consts = arm.with_payload(mp).dynamics_constants()
        np.testing.assert_allclose(consts, (*got[:3], g * got.b1, g * got.b2), rtol=1e-14)


def test_point_masses_give_the_point_mass_products_bit_for_bit():
    """The defaults (lc = L, I = 0) and a payload folded in reproduce exactly the products the
    point-mass formulas (Appendix A, the kernel before the general arm) formed."""
    rng = np.random.default_rng(7)
    arms = [ArmParams()] + [ArmParams(L1=rng.uniform(0.1, 2), L2=rng.uniform(0.1, 2),
                                      m1=rng.uniform(0.1, 5), m2=rng.uniform(0.1, 5),
                                      g=rng.uniform(0, 20)) for _ in range(200)]
    for arm in arms:
        for mp in (0.0, float(rng.uniform(0.0, 0.5))):
            m1, m2, L1, L2, g = arm.m1, arm.m2 + mp, arm.L1, arm.L2, arm.g
            plant = arm.with_payload(mp)
            assert plant.is_point_mass and plant.lc2 is None
            a1, a2, a3, gb1, gb2 = plant.dynamics_constants()
            assert a1 == (m1 + m2) * L1 * L1 + m2 * L2 * L2
            assert a2 == m2 * L1 * L2
            assert a3 == m2 * L2 * L2
            assert gb1 == (m1 + m2) * g * L1
            assert gb2 == m2 * g * L2
    # the same arm written with lc = L explicitly has the same constants
    explicit = ArmParams(lc1=0.32, lc2=0.36, I1=0.0, I2=0.0)
    assert explicit.is_point_mass and explicit.dynamics_constants() == ArmParams(
        ).dynamics_constants()


def test_centre_of_mass_left_at_none_follows_the_link():
    arm = ArmParams().replace(L1=0.5)
    assert arm.centres_of_mass == (0.5, 0.36) and arm.is_point_mass
    moved = RIG.replace(L1=0.5)
    assert moved.lc1 == RIG.lc1  # a given centre of mass stays where it was put


def test_base_regressor_times_base_parameters_is_the_inverse_dynamics():
    rng = np.random.default_rng(3)
    for arm, mp, _ in ARMS:
        plant = arm.with_payload(mp)
        q, dq, ddq = _states(rng, 200)
        Y = dyn.base_regressor(q, dq, ddq, plant)
        assert Y.shape == (200, 2, 5)
        s = _scale(plant) * (1 + np.abs(ddq).max() + np.abs(dq).max() ** 2) + 3 * arm.g
        np.testing.assert_allclose(Y @ np.array(plant.base_parameters()),
                                   dyn.inverse_dynamics(q, dq, ddq, plant), rtol=1e-12,
                                   atol=1e-13 * s)
        # it does not depend on the masses: only g and the Coriolis row enter
        other = ArmParams(L1=1.0, L2=1.0, m1=1.0, m2=1.0, g=arm.g, coriolis=arm.coriolis)
        np.testing.assert_array_equal(Y, dyn.base_regressor(q, dq, ddq, other))


def test_from_base_parameters_round_trip_and_refusals():
    for arm, _, _ in [*ARMS, (ArmParams(), 0, 0)]:
        back = ArmParams.from_base_parameters(arm.base_parameters(), L1=arm.L1, L2=arm.L2,
                                              m1=arm.m1, m2=arm.m2, g=arm.g,
                                              coriolis=arm.coriolis)
        np.testing.assert_allclose(back.centres_of_mass, arm.centres_of_mass, rtol=1e-12)
        np.testing.assert_allclose((back.I1, back.I2), (arm.I1, arm.I2), rtol=1e-9,
                                   atol=1e-14)
        np.testing.assert_allclose(back.base_parameters(), arm.base_parameters(), rtol=1e-12)
    base = RIG.base_parameters()
    with pytest.raises(InputError, match="a2 must equal L1 b2"):
        ArmParams.from_base_parameters(base._replace(a2=1.1 * base.a2), L1=0.32, L2=0.36,
                                       m1=0.9, m2=0.7)
    with pytest.raises(InputError, match="I2"):  # m2 lc2^2 = b2^2 / m2 > a3: I2 < 0
        ArmParams.from_base_parameters(base, L1=0.32, L2=0.36, m1=0.9, m2=0.5)
    with pytest.raises(InputError, match="lc1"):  # m2 L1 > b1: link 1's centre behind it
        ArmParams.from_base_parameters(base, L1=0.32, L2=0.36, m1=0.9, m2=3.0)


def test_with_payload_keeps_the_tip_mass_where_it_is():
    arm = RIG.with_payload(0.4)
    assert arm.m2 == pytest.approx(1.1)
    assert RIG.lc2 < arm.lc2 < RIG.L2
    assert RIG.with_payload(0.0) is RIG
    with pytest.raises(InputError, match="payload"):
        RIG.with_payload(-0.1)


# --- 2. MuJoCo --------------------------------------------------------------------------------


@pytest.mark.parametrize("zero", ["upright", "hanging"])
@pytest.mark.parametrize("k", range(len(ARMS)))
def test_inertia_and_bias_equal_mujocos(k, zero):
    arm, mp, J = ARMS[k]
    if arm.coriolis != "lagrange":
        arm = arm.replace(coriolis="lagrange")  # MuJoCo computes the Euler-Lagrange terms
    mj = build_arm(arm, payload=mp, armature=J, zero=zero)
    plant = arm.with_payload(mp)
    q, dq, _ = _states(np.random.default_rng(10 + k), 30)
    s = _scale(plant) + max(J)
    for x, v in zip(q, dq, strict=True):
        np.testing.assert_allclose(mj.mass_matrix(x), dyn.mass_matrix(x, plant) + np.diag(J),
                                   rtol=1e-11, atol=1e-12 * s)
        want = dyn.coriolis(x, v, plant) + dyn.gravity(x, plant)
        np.testing.assert_allclose(mj.bias(x, v), want, rtol=1e-10, atol=1e-11 * s * 25)


def _passive(scen, q0, dq0, n):
    sim = tg.BatchSimulator("passive", scen, parallel=False)
    sim.reset(q0, dq0)
    rec, done = sim.step(n)
    assert done[0] == n
    return sim, rec[0]


def _free(arm, payload=0.0, **actuator):
    """``ideal`` with ``arm``, no limits; with ``actuator`` settings, its actuator on (no
    Coulomb friction unless given)."""
    scen = tg.get_scenario("ideal").replace(arm=arm, payload=payload,
                                            limits=dict(max_error=np.inf, max_speed=np.inf))
    if actuator:
        scen = scen.replace(actuator=dict(enabled=True, coulomb=0.0, **actuator))
    return scen


@pytest.mark.parametrize("zero", ["upright", "hanging"])
def test_free_swing_follows_mujoco(zero):
    """0.5 s from a thrown start: the kernel's RK4 (250 us, passive) on the rig arm with a
    payload, rotor inertia and viscous friction, against MuJoCo's RK4 at the same step with
    armature and damping; at every control step (1.25 ms). Measured: 1.1e-12 rad, 1.2e-11
    rad/s apart (bounds 1e-10, 1e-9)."""
    J, b, mp = (0.012, 0.004), (0.02, 0.01), 0.15
    scen = _free(RIG, mp, rotor_inertia=J, viscous=b)
    q0, dq0 = (0.4, -0.8), (1.5, -2.0)
    _, rec = _passive(scen, q0, dq0, 400)
    mj = build_arm(RIG, payload=mp, armature=J, damping=b, zero=zero, timestep=250e-6)
    states = mj.rollout(q0, dq0, 400 * 5)[::5]
    q = rec[:, L.R_Q:L.R_Q + 2]
    dq = rec[:, L.R_DQ:L.R_DQ + 2]
    np.testing.assert_allclose(q, states[:-1, :2], rtol=0, atol=1e-10)
    np.testing.assert_allclose(dq, states[:-1, 2:], rtol=0, atol=1e-9)
    assert np.ptp(q[:, 0]) > 0.5  # it swung


# --- 3. the kernels ---------------------------------------------------------------------------


@pytest.mark.parametrize("with_rotor", [False, True])
def test_kernel_conserves_energy_of_a_distributed_arm(with_rotor):
    """tau = 0, no friction, 10 s at 250 us from three starts (thrown near the top, released
    below the horizontal, spun): |E - E0| <= 1e-7 (g b1 + g b2 + a1 |dq0|^2) at every control
    step, E from dynamics.energy of the arm with its payload. Measured: at most 7.6e-9 of the
    scale."""
    J = (0.02, 0.005) if with_rotor else (0.0, 0.0)
    mp = 0.2
    scen = _free(RIG, mp, rotor_inertia=J, viscous=0.0) if with_rotor else _free(RIG, mp)
    plant = RIG.with_payload(mp)
    a1, _, _, gb1, gb2 = plant.dynamics_constants()
    for q0, dq0 in (((0.3, -0.5), (1.0, -2.0)), ((2.0, 1.0), (0.0, 0.0)),
                    ((-1.0, 2.5), (3.0, 1.0))):
        _, rec = _passive(scen, q0, dq0, 8000)
        q, dq = rec[:, L.R_Q:L.R_Q + 2], rec[:, L.R_DQ:L.R_DQ + 2]
        E = dyn.energy(q, dq, plant, rotor_inertia=J)
        scale = gb1 + gb2 + a1 * float(np.dot(dq0, dq0))
        assert np.abs(E - E[0]).max() <= 1e-7 * scale, np.abs(E - E[0]).max() / scale
        assert np.abs(q - q[0]).max() > 0.5  # it moved
    # friction takes energy out: the check has teeth
    _, rec = _passive(_free(RIG, mp, rotor_inertia=J, viscous=0.05), (2.0, 1.0), (0.0, 0.0),
                      8000)
    E = dyn.energy(rec[:, L.R_Q:L.R_Q + 2], rec[:, L.R_DQ:L.R_DQ + 2], plant, rotor_inertia=J)
    assert E[-1] < E[0] - 1e-3 * (gb1 + gb2)


RIG_SCENARIO = tg.get_scenario("uncertain").replace(name="rig", arm=RIG)
CTRLS = ["ncsmc", "nsmc", "pd", "smc", "sta", "blsmc", "passive"]


def _model(name):
    return tg.make_controller(name, model=RIG) if name != "passive" else name


def test_simd_kernel_within_1e9_rad_of_the_scalar_kernel():
    """The SIMD kernel (polynomial sin/cos, fused multiply-adds in the plant) against the scalar
    kernel (the C library's sin/cos, no contraction) on distributed arms: every controller with
    the rig arm as its model, 3 uncertain worlds each, 10 s of filtered Hall sensing. As for the
    point-mass arm (tests/test_kernel_simd.py): within 1e-9 rad at every control step, same
    status. Measured: 9.1e-13 rad at most (SMC), 1.3e-13 for NCSMC."""
    ctrls = [_model(c) for c in CTRLS for _ in range(3)]
    n_arms = len(ctrls)
    seeds = list(range(n_arms))
    n = 8000
    a = tg.BatchSimulator(ctrls, RIG_SCENARIO, n_arms=n_arms, seeds=seeds, parallel=False)
    b = tg.BatchSimulator(ctrls, RIG_SCENARIO, n_arms=n_arms, seeds=seeds, parallel=False)
    assert a.icfg[L.I_ELEC] == 0
    a.reset()
    b.reset()
    ra, done = a.step(n)
    rb = np.full_like(ra, np.nan)
    done_b = np.zeros(n_arms, dtype=np.int64)
    S.run_serial(n, b.plant, b.model, b.cid, b.cparams, b.tkind, b.tparams, b.fcfg, b.icfg,
                 b.x, b.sens, b.cstate, b.tick, b.status, b.residual, b.fx, rb, L.REC_FULL,
                 done_b)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(done, done_b)
    assert np.all(done == n)
    err = np.abs(ra[..., L.R_Q:L.R_Q + 2] - rb[..., L.R_Q:L.R_Q + 2]).max()
    assert err <= 1e-9, f"{err:.3g} rad"
    assert np.abs(ra - rb).max() > 0  # two different kernels (else this test checks nothing)


def test_a_distributed_arm_is_the_same_in_every_lane_and_alone():
    """Distributed arms beside point-mass ones in one batch (two blocks and a remainder):
    every arm's record bit for bit as when it runs alone."""
    scen = [RIG_SCENARIO if i % 3 else "uncertain" for i in range(40)]
    big = tg.BatchSimulator([_model("ncsmc")] * 40, scen, n_arms=40, seeds=list(range(40)))
    big.reset()
    rec, _ = big.step(300)
    for i in (0, 1, 2, 31, 32, 37, 39):
        one = tg.BatchSimulator(_model("ncsmc"), scen[i], seeds=[i], parallel=False)
        one.reset()
        np.testing.assert_array_equal(rec[i], one.step(300)[0][0], err_msg=f"arm {i}")


def test_plant_row_holds_the_arm_with_its_payload():
    world = RIG_SCENARIO.realize(4)
    row = world.plant_row()
    want = world.arm.with_payload(world.payload).dynamics_constants()
    np.testing.assert_array_equal(row[[L.P_A1, L.P_A2, L.P_A3, L.P_GB1, L.P_GB2]], want)
    assert world.payload > 0 and world.arm.lc1 != RIG.lc1  # drawn: the centre moved with L1
    assert world.arm.lc1 / world.arm.L1 == pytest.approx(RIG.lc1 / RIG.L1, rel=1e-15)


# --- 4. the controllers' model ---------------------------------------------------------------


def test_model_terms_are_the_dynamics_of_the_model():
    """NCSMC's torque is inverse_dynamics(q, dq, U, model) with U = ddq_d + (k1 - mu1) e +
    (k2 - mu2) de + Kr sign(e) (alpha = 1, Eq. 22); PD + gravity's is Kp e + Kd de +
    gravity(q, model): term by term against :mod:`twolink_gym.dynamics` on the rig arm."""
    rng = np.random.default_rng(8)
    q, dq, ddqd = _states(rng, 300)
    qd, dqd = q + rng.normal(0, 0.1, q.shape), dq + rng.normal(0, 0.5, q.shape)
    e, de = qd - q, dqd - dq
    for model in (RIG, RIG.replace(coriolis="appendix")):
        g = tg.Gains()
        ncsmc = tg.make_controller("ncsmc", model=model)
        np.testing.assert_array_equal(ncsmc.model_params(),
                                      [*model.dynamics_constants(), model.coriolis_mode])
        tau, _ = ncsmc.torque(q, dq, qd, dqd, ddqd)
        U = ddqd + (g.k1 * e + g.k2 * de + g.Kr * np.sign(e)) - g.mu1 * e - g.mu2 * de
        want = dyn.inverse_dynamics(q, dq, U, model)
        scale = _scale(model) * np.abs(U).max() + 3 * model.g
        np.testing.assert_allclose(tau, want, rtol=1e-12, atol=1e-13 * scale)
        pd = tg.make_controller("pd", model=model)
        tau, _ = pd.torque(q, dq, qd, dqd, ddqd)
        gains = tg.PDGains()
        np.testing.assert_allclose(tau - gains.Kp * e - gains.Kd * de, dyn.gravity(q, model),
                                   rtol=1e-12, atol=1e-12 * (100 + 3 * model.g))
        # the model really is the rig's, not the paper's
        assert np.abs(dyn.gravity(q, model) - dyn.gravity(q, ArmParams())).max() > 0.5


# --- 5. envs, scenario files, identification -------------------------------------------------


def test_env_runs_a_scenario_with_a_distributed_arm():
    env = gym.make("twolink_gym/Gains-v0", scenario=RIG_SCENARIO, duration=0.5)
    obs, _ = env.reset(seed=3)
    sim = env.unwrapped.simulator
    assert sim.scenarios[0].arm.lc2 == pytest.approx(RIG.lc2, rel=0.06)  # its drawn world
    total, done = 0.0, False
    while not done:
        obs, reward, term, trunc, _ = env.step(env.action_space.sample())
        assert np.all(np.isfinite(obs)) and np.isfinite(reward)
        total += reward
        done = term or trunc
    env.close()


def test_scenario_toml_round_trip(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text('extends = "paper"\nname = "rig"\n[arm]\nlc1 = 0.13\nlc2 = 0.21\n'
                    "I1 = 0.006\nI2 = 0.004\nm1 = 0.9\nm2 = 0.7\n")
    scen = tg.Scenario.load(path)
    assert scen.arm == RIG
    scen.save(tmp_path / "again.toml")
    assert tg.Scenario.load(tmp_path / "again.toml") == scen
    # a point-mass arm writes no centre of mass: its files stay as they were
    assert "lc1" not in tg.get_scenario("paper").to_dict()["arm"]


@pytest.mark.parametrize("line,words", [
    ("lc1 = -0.1", ["lc1", "[0, 0.48]"]),
    ("lc2 = 0.6", ["lc2", "[0, 0.54]"]),
    ("I1 = -0.001", ["I1", "[0, inf]"]),
    ('I2 = "x"', ["I2", "real number"]),
    ("lc2 = 0.0", ["lc2 = 0 needs I2 > 0"]),
])
def test_bad_arm_values_in_a_scenario_file(tmp_path, line, words):
    path = tmp_path / "bad.toml"
    path.write_text(f'extends = "paper"\n[arm]\n{line}\n')
    with pytest.raises(InputError) as info:
        tg.Scenario.load(path)
    for w in words:
        assert w in str(info.value)
    assert "[arm]" in str(info.value)


def test_centre_of_mass_range_is_lc_max_link_lengths():
    assert LC_MAX == 1.5
    ArmParams(lc2=1.5 * 0.36)  # a gripper half a link beyond the tip: allowed
    with pytest.raises(InputError, match="lc2"):
        ArmParams(lc2=1.5 * 0.36 * (1 + 1e-12))
    ArmParams(lc2=0.0, I2=1e-3)  # balanced about the elbow, with inertia: allowed


def test_identification_payload_column_of_a_distributed_arm():
    """The regressor's payload column is the inverse dynamics a unit tip mass adds."""
    rng = np.random.default_rng(12)
    q, dq, ddq = _states(rng, 100)
    Y, known = regressor(q, dq, ddq, RIG, 0.05)
    np.testing.assert_allclose(known, dyn.inverse_dynamics(q, dq, ddq, RIG))
    unit = dyn.inverse_dynamics(q, dq, ddq, RIG.with_payload(1.0)) - known
    np.testing.assert_allclose(Y[:, :, I_PAYLOAD], unit, rtol=1e-10, atol=1e-10)

