"""Every controller checked term by term against the paper's equations (sections 3 and 4).

The reference below is written from the equations alone, in plain numpy, without the package's
control law or dynamics helpers:

- e = q_d - q, de = dq_d - dq (Eq. 6); sig_a(x) = |x|^a sign(x);
- NSMC (Eq. 10-12, d_hat = 0): U = ddq_d + k1 sig(e) + k2 sig(de) + Kr sign(e), or sign(f)
  with ``switch_on="surface"``, f = de + I and I the rectangle-rule integral of
  k1 sig(e) + k2 sig(de) up to the previous sample (Eq. 6);
- NCSMC (Eq. 21-22): U = U_NSMC - mu1 e - mu2 de;
- SMC: s = de + lam e, U = ddq_d + lam de + K sign(s); boundary layer: sat(s / phi);
  super-twisting: U = ddq_d + lam de + alpha |s|^(1/2) sign(s) + v, then v += dt beta sign(s);
- PD + gravity: tau = Kp e + Kd de + G(q); passive: tau = 0;
- tau = M(q) U + c(q, dq) + G(q) with M, c, G of Appendix A written out again here
  (Euler-Lagrange Coriolis row 2 by default, the Appendix's printed row as an option).

The package is only reached through its public objects: ``ctrl.torque`` (which runs the same
compiled law as the rollout kernel), ``make_controller``, ``kernel_params`` and ``sig``.
"""

from __future__ import annotations

import math
import zlib

import numba
import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.controllers import sig

# --- the reference model (Appendix A generalised to distributed links, by hand) ----------------

PAPER_ARM = {"L1": 0.320, "L2": 0.360, "m1": 0.386, "m2": 0.722, "g": 9.81,
             "coriolis": "lagrange"}
PAPER_GAINS = {"k1": 580.0, "k2": 50.0, "Kr": 30.0, "mu1": 40.0, "mu2": 40.0}
DEFAULT_BASELINE_GAINS = {
    "smc": {"lam": 20.0, "K": 30.0},
    "blsmc": {"lam": 20.0, "K": 30.0, "phi": 0.5},
    "sta": {"lam": 20.0, "alpha": 6.7, "beta": 22.0},
    "pd": {"Kp": 100.0, "Kd": 10.0},
    "passive": {},
}
GAIN_TYPES = {"nsmc": tg.Gains, "ncsmc": tg.Gains, "smc": tg.SMCGains,
              "blsmc": tg.BoundaryLayerGains, "sta": tg.SuperTwistingGains, "pd": tg.PDGains}
N_INPUTS = 500
RTOL = 1e-12


def _links(p):
    """(L1, m1, lc1, I1, L2, m2, lc2, I2): a missing lc is the link's end, a missing I zero
    (the paper's point masses)."""
    return (p["L1"], p["m1"], p.get("lc1", p["L1"]), p.get("I1", 0.0),
            p["L2"], p["m2"], p.get("lc2", p["L2"]), p.get("I2", 0.0))


def ref_mass(q, p):
    """M(q) of links with distributed mass (Appendix A for point masses), shape (n, 2, 2)."""
    L1, m1, lc1, I1, L2, m2, lc2, I2 = _links(p)
    cos2 = np.cos(q[:, 1])
    M = np.empty((q.shape[0], 2, 2))
    M[:, 0, 0] = (m1 * lc1**2 + I1 + m2 * (L1**2 + lc2**2 + 2.0 * L1 * lc2 * cos2) + I2)
    M[:, 0, 1] = m2 * lc2**2 + I2 + m2 * L1 * lc2 * cos2
    M[:, 1, 0] = M[:, 0, 1]
    M[:, 1, 1] = m2 * lc2**2 + I2
    return M


def ref_coriolis(q, dq, p):
    """c(q, dq): Euler-Lagrange, or the Appendix's printed second row."""
    L1, _, _, _, _, m2, lc2, _ = _links(p)
    h = m2 * L1 * lc2
    s2 = np.sin(q[:, 1])
    c = np.empty_like(dq)
    c[:, 0] = -h * s2 * (2.0 * dq[:, 0] * dq[:, 1] + dq[:, 1] ** 2)
    if p["coriolis"] == "lagrange":
        c[:, 1] = h * s2 * dq[:, 0] ** 2
    else:
        c[:, 1] = -h * s2 * dq[:, 0] * dq[:, 1]
    return c


def ref_gravity(q, p):
    """G(q) = dV/dq, V = g (m1 lc1 y1 + m2 (L1 y1 + lc2 y12)), angles from the upward vertical."""
    L1, m1, lc1, _, _, m2, lc2, _ = _links(p)
    g = p["g"]
    G = np.empty_like(q)
    G[:, 1] = -m2 * g * lc2 * np.sin(q[:, 0] + q[:, 1])
    G[:, 0] = (-(m1 * lc1 + m2 * L1) * g * np.sin(q[:, 0])
               - m2 * g * lc2 * np.sin(q[:, 0] + q[:, 1]))
    return G


def ref_sig(x, a):
    return np.abs(x) ** a * np.sign(x)


def ref_law(name, gains, q, dq, qd, dqd, ddqd, state, dt, alpha=1.0, switch_on="error",
            arm=PAPER_ARM):
    """Reference torque, sliding output, new state and a rounding bound, all (n, 2) / (n, 4).

    ``gains`` maps each gain name to a per-joint array of shape (2,). The bound is the sum of
    the magnitudes of every term that enters tau, so ``|tau - ref| <= RTOL * bound`` is a
    relative check that stays meaningful under cancellation.
    """
    n = q.shape[0]
    e, de = qd - q, dqd - dq
    integ, v = state[:, 0:2], state[:, 2:4]
    new_state = state.copy()
    zero = np.zeros((n, 2))
    if name == "passive":
        return zero, zero, new_state, zero
    G = ref_gravity(q, arm)
    if name == "pd":
        terms = [gains["Kp"] * e, gains["Kd"] * de, G]
        return sum(terms), zero, new_state, sum(np.abs(t) for t in terms)
    if name in ("nsmc", "ncsmc"):
        k1, k2, kr = gains["k1"], gains["k2"], gains["Kr"]
        f = de + integ
        sw = np.sign(f) if switch_on == "surface" else np.sign(e)
        terms = [ddqd, k1 * ref_sig(e, alpha), k2 * ref_sig(de, alpha), kr * sw]
        if name == "ncsmc":
            terms += [-gains["mu1"] * e, -gains["mu2"] * de]
        new_state[:, 0:2] = integ + dt * (k1 * ref_sig(e, alpha) + k2 * ref_sig(de, alpha))
        slide = f
    else:
        lam = gains["lam"]
        s = de + lam * e
        terms = [ddqd, lam * de]
        if name == "smc":
            terms.append(gains["K"] * np.sign(s))
        elif name == "blsmc":
            terms.append(gains["K"] * np.clip(s / gains["phi"], -1.0, 1.0))
        elif name == "sta":
            terms += [gains["alpha"] * np.sqrt(np.abs(s)) * np.sign(s), v]
            new_state[:, 2:4] = v + dt * gains["beta"] * np.sign(s)
        else:
            raise AssertionError(name)
        slide = s
    U = sum(terms)
    U_abs = sum(np.abs(t) for t in terms)
    M = ref_mass(q, arm)
    c = ref_coriolis(q, dq, arm)
    tau = np.einsum("nij,nj->ni", M, U) + c + G
    bound = np.einsum("nij,nj->ni", np.abs(M), U_abs) + np.abs(c) + np.abs(G)
    return tau, slide, new_state, bound


# --- helpers -------------------------------------------------------------------------------------


def mixed(rng, n, scale):
    """Signed values spread over seven decades (so sig_0.5 and the switches are exercised)."""
    return scale * 10.0 ** rng.uniform(-7, 0, (n, 2)) * rng.choice([-1.0, 1.0], (n, 2))


def random_inputs(rng, n=N_INPUTS):
    q = rng.uniform(-math.pi, math.pi, (n, 2))
    dq = rng.uniform(-8.0, 8.0, (n, 2))
    qd = q + mixed(rng, n, 1.0)
    dqd = dq + mixed(rng, n, 6.0)
    ddqd = rng.uniform(-40.0, 40.0, (n, 2))
    state = np.hstack([mixed(rng, n, 4.0), mixed(rng, n, 30.0)])
    return q, dq, qd, dqd, ddqd, state


def random_gains(rng, name):
    """Random per-joint pairs (distinct on the two joints), as raw numbers."""
    ranges = {"k1": (1.0, 2000.0), "k2": (1.0, 200.0), "Kr": (0.1, 100.0),
              "mu1": (0.0, 1000.0), "mu2": (0.0, 100.0), "lam": (1.0, 50.0),
              "K": (0.1, 100.0), "phi": (0.01, 5.0), "alpha": (0.1, 20.0),
              "beta": (0.1, 50.0), "Kp": (1.0, 500.0), "Kd": (0.0, 50.0)}
    names = GAIN_TYPES[name].names() if name in GAIN_TYPES else ()
    return {k: tuple(float(x) for x in rng.uniform(*ranges[k], 2)) for k in names}


def per_joint(raw):
    return {k: np.broadcast_to(np.asarray(v, dtype=float), (2,)).copy() for k, v in raw.items()}


def build(name, raw, **options):
    cls = tg.CONTROLLERS[name]
    if name == "passive":
        return cls(**options)
    return cls(gains=GAIN_TYPES[name](**raw), **options)


def assert_close(actual, expected, bound, what):
    err = np.abs(actual - expected)
    tol = RTOL * bound + 1e-300
    bad = err > tol
    assert not bad.any(), (
        f"{what}: {bad.sum()} of {bad.size} entries differ; worst relative error "
        f"{np.max(err / np.maximum(bound, 1e-300)):.3g}"
    )


def run_case(name, raw, seed, dt=2e-3, arm=PAPER_ARM, model=None, **options):
    rng = np.random.default_rng(seed)
    q, dq, qd, dqd, ddqd, state = random_inputs(rng)
    if model is not None:
        options["model"] = model
    ctrl = build(name, raw, **options)
    st = state.copy()
    tau, slide = ctrl.torque(q, dq, qd, dqd, ddqd, st, dt)
    ref_tau, ref_slide, ref_state, bound = ref_law(name, per_joint(raw), q, dq, qd, dqd, ddqd,
                                                   state, dt, arm=arm, **options_no_model(options))
    assert tau.shape == slide.shape == (N_INPUTS, 2)
    assert_close(tau, ref_tau, bound, f"{name} torque")
    np.testing.assert_allclose(slide, ref_slide, rtol=RTOL, atol=1e-300)
    np.testing.assert_allclose(st, ref_state, rtol=RTOL, atol=1e-300)
    return (q, dq, qd, dqd, ddqd, state), tau


def options_no_model(options):
    return {k: v for k, v in options.items() if k != "model"}


# --- the laws against the reference, on random inputs --------------------------------------------


@pytest.mark.parametrize("switch_on", ["error", "surface"])
@pytest.mark.parametrize("alpha", [1.0, 0.5])
@pytest.mark.parametrize("name", ["nsmc", "ncsmc"])
@pytest.mark.parametrize("gain_kind", ["paper", "random_pairs"])
def test_paper_controllers_match_reference(name, alpha, switch_on, gain_kind):
    seed = zlib.crc32(f"{name}{alpha}{switch_on}{gain_kind}".encode())
    raw = PAPER_GAINS if gain_kind == "paper" else random_gains(np.random.default_rng(seed), name)
    run_case(name, raw, seed + 1, alpha=alpha, switch_on=switch_on)


@pytest.mark.parametrize("name", ["smc", "blsmc", "sta", "pd", "passive"])
@pytest.mark.parametrize("gain_kind", ["default", "random_pairs"])
def test_baseline_controllers_match_reference(name, gain_kind):
    seed = sum(map(ord, name + gain_kind))
    raw = (DEFAULT_BASELINE_GAINS[name] if gain_kind == "default"
           else random_gains(np.random.default_rng(seed), name))
    (q, dq, qd, dqd, ddqd, _), tau = run_case(name, raw, seed + 7)
    if name == "blsmc":  # the data must reach both the linear and the saturated part of sat()
        g = per_joint(raw)
        ratio = np.abs(((dqd - dq) + g["lam"] * (qd - q)) / g["phi"])
        assert (ratio < 1).any() and (ratio > 1).any()
    if name == "passive":
        assert np.array_equal(tau, np.zeros_like(tau))


def test_controller_model_is_used_not_the_paper_arm():
    """A non-default controller model (every parameter distinct, Appendix Coriolis row)."""
    arm = {"L1": 0.51, "L2": 0.23, "m1": 1.7, "m2": 0.31, "g": 9.6, "coriolis": "appendix"}
    model = tg.ArmParams(**arm)
    for name in ("nsmc", "ncsmc", "smc", "sta", "pd"):
        raw = random_gains(np.random.default_rng(3), name)
        run_case(name, raw, 11, arm=arm, model=model)


def test_distributed_controller_model_is_used():
    """A controller model with distributed links (centres of mass inside and beyond the links,
    link inertias): every model-based law maps through its M, c and G."""
    arm = {"L1": 0.41, "L2": 0.27, "m1": 1.3, "m2": 0.52, "g": 9.81, "coriolis": "lagrange",
           "lc1": 0.17, "lc2": 0.33, "I1": 0.021, "I2": 0.0043}
    model = tg.ArmParams(**arm)
    for name in ("nsmc", "ncsmc", "smc", "blsmc", "sta", "pd"):
        raw = random_gains(np.random.default_rng(4), name)
        run_case(name, raw, 12, arm=arm, model=model)


def test_switch_data_is_discriminating():
    """Guard for the tests above: sign(f) and sign(e) disagree on a good share of the inputs."""
    q, dq, qd, dqd, _, state = random_inputs(np.random.default_rng(0))
    f = (dqd - dq) + state[:, 0:2]
    frac = np.mean(np.sign(f) != np.sign(qd - q))
    assert 0.2 < frac < 0.8


def test_default_dt_and_no_state():
    """``state=None`` means zero integrators; ``dt`` defaults to the 1.25 ms control period."""
    rng = np.random.default_rng(5)
    q, dq, qd, dqd, ddqd, _ = random_inputs(rng, 50)
    for name in ("nsmc", "sta"):
        raw = random_gains(rng, name)
        ctrl = build(name, raw, switch_on="surface") if name == "nsmc" else build(name, raw)
        tau_none, slide_none = ctrl.torque(q, dq, qd, dqd, ddqd)
        st = np.zeros((50, 4))
        tau_zero, slide_zero = ctrl.torque(q, dq, qd, dqd, ddqd, st)
        assert np.array_equal(tau_none, tau_zero) and np.array_equal(slide_none, slide_zero)
        _, _, ref_state, _ = ref_law(name, per_joint(raw), q, dq, qd, dqd, ddqd,
                                     np.zeros((50, 4)), 1.25e-3,
                                     **({"switch_on": "surface"} if name == "nsmc" else {}))
        np.testing.assert_allclose(st, ref_state, rtol=RTOL, atol=1e-300)
        assert np.any(st != 0)


def test_single_sample_shapes_and_input_validation():
    ctrl = tg.NCSMC()
    tau, slide = ctrl.torque([0.1, -0.2], [0.3, 0.4], [0.2, 0.1], [0.0, 0.5], [1.0, 2.0])
    assert tau.shape == slide.shape == (2,)
    ref_tau, _, _, bound = ref_law("ncsmc", per_joint(PAPER_GAINS), *(
        np.array([x]) for x in ([0.1, -0.2], [0.3, 0.4], [0.2, 0.1], [0.0, 0.5], [1.0, 2.0])
    ), np.zeros((1, 4)), 1.25e-3)
    assert_close(tau[None], ref_tau, bound, "single sample")
    with pytest.raises(ValueError, match="q_d"):
        ctrl.torque([0.0, 0.0], [0.0, 0.0], [math.nan, 0.0], [0.0, 0.0], [0.0, 0.0])
    with pytest.raises(ValueError, match="dq"):
        ctrl.torque([0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0])


# --- integrators over successive calls ---------------------------------------------------------


@pytest.mark.parametrize("name,switch_on,alpha",
                         [("nsmc", "surface", 1.0), ("nsmc", "error", 0.5),
                          ("ncsmc", "surface", 0.5), ("ncsmc", "error", 1.0)])
def test_surface_integral_rectangle_rule_over_steps(name, switch_on, alpha):
    """I_{k+1} = I_k + dt (k1 sig(e_k) + k2 sig(de_k)), f_k = de_k + I_k, sign on f_k."""
    rng = np.random.default_rng(17)
    n, steps, dt = 40, 25, 1e-2
    raw = random_gains(rng, name)
    g = per_joint(raw)
    ctrl = build(name, raw, alpha=alpha, switch_on=switch_on)
    st = np.zeros((n, 4))
    st[:, 2:4] = rng.normal(size=(n, 2))  # NSMC must leave the super-twisting slots alone
    v0 = st[:, 2:4].copy()
    integ = np.zeros((n, 2))
    flips = 0
    for _ in range(steps):
        q, dq, qd, dqd, ddqd, _ = random_inputs(rng, n)
        e, de = qd - q, dqd - dq
        lin = g["k1"] * ref_sig(e, alpha) + g["k2"] * ref_sig(de, alpha)
        ref_state = np.hstack([integ, v0])
        ref_tau, _, _, bound = ref_law(name, g, q, dq, qd, dqd, ddqd, ref_state, dt,
                                       alpha=alpha, switch_on=switch_on)
        tau, slide = ctrl.torque(q, dq, qd, dqd, ddqd, st, dt)
        np.testing.assert_allclose(slide, de + integ, rtol=1e-10, atol=1e-300)
        assert_close(tau, ref_tau, bound, "torque on step")
        # had the law switched on the *updated* integral, these rows would differ:
        flips += np.sum(np.sign(de + integ) != np.sign(de + integ + dt * lin))
        integ = integ + dt * lin
        np.testing.assert_allclose(st[:, 0:2], integ, rtol=1e-10, atol=1e-300)
        assert np.array_equal(st[:, 2:4], v0)
    assert flips > 0


def test_super_twisting_integrator_over_steps():
    """v is used, then v += dt beta sign(s); the surface-integral slots stay untouched."""
    rng = np.random.default_rng(23)
    n, steps, dt = 40, 25, 5e-2
    raw = random_gains(rng, "sta")
    g = per_joint(raw)
    ctrl = build("sta", raw)
    st = np.zeros((n, 4))
    st[:, 0:2] = rng.normal(size=(n, 2))
    i0 = st[:, 0:2].copy()
    v = np.zeros((n, 2))
    for _ in range(steps):
        q, dq, qd, dqd, ddqd, _ = random_inputs(rng, n)
        s = (dqd - dq) + g["lam"] * (qd - q)
        ref_tau, _, _, bound = ref_law("sta", g, q, dq, qd, dqd, ddqd, np.hstack([i0, v]), dt)
        tau, slide = ctrl.torque(q, dq, qd, dqd, ddqd, st, dt)
        np.testing.assert_allclose(slide, s, rtol=RTOL, atol=1e-300)
        assert_close(tau, ref_tau, bound, "super-twisting torque on step")
        v = v + dt * g["beta"] * np.sign(s)
        np.testing.assert_allclose(st[:, 2:4], v, rtol=1e-10, atol=1e-300)
        assert np.array_equal(st[:, 0:2], i0)
    assert np.abs(v).max() > 1.0  # v really moved, so "used before update" was tested


@pytest.mark.parametrize("name", ["smc", "blsmc", "pd", "passive"])
def test_memoryless_controllers_leave_state_alone(name):
    rng = np.random.default_rng(29)
    q, dq, qd, dqd, ddqd, state = random_inputs(rng, 30)
    st = state.copy()
    build(name, random_gains(rng, name)).torque(q, dq, qd, dqd, ddqd, st, 1e-2)
    assert np.array_equal(st, state)


# --- individual terms ----------------------------------------------------------------------------


@pytest.mark.parametrize("switch_on", ["error", "surface"])
@pytest.mark.parametrize("alpha", [1.0, 0.5])
def test_ncsmc_minus_nsmc_is_the_compound_term(alpha, switch_on):
    """tau_NCSMC - tau_NSMC = M(q) (-mu1 e - mu2 de) (Eq. 21-22), same gains and state."""
    rng = np.random.default_rng(31)
    q, dq, qd, dqd, ddqd, state = random_inputs(rng)
    raw = random_gains(rng, "ncsmc")
    g = per_joint(raw)
    opts = {"alpha": alpha, "switch_on": switch_on}
    st_n, st_c = state.copy(), state.copy()
    tau_n, f_n = build("nsmc", raw, **opts).torque(q, dq, qd, dqd, ddqd, st_n, 2e-3)
    tau_c, f_c = build("ncsmc", raw, **opts).torque(q, dq, qd, dqd, ddqd, st_c, 2e-3)
    u_n = -g["mu1"] * (qd - q) - g["mu2"] * (dqd - dq)
    expected = np.einsum("nij,nj->ni", ref_mass(q, PAPER_ARM), u_n)
    _, _, _, bound = ref_law("ncsmc", g, q, dq, qd, dqd, ddqd, state, 2e-3, **opts)
    assert_close(tau_c - tau_n, expected, bound, "NCSMC - NSMC")
    # the surface (Eq. 6) and its integral are the same for both controllers
    assert np.array_equal(f_n, f_c) and np.array_equal(st_n, st_c)


def test_ncsmc_equals_nsmc_with_reduced_gains_at_alpha_1():
    """Documented: with alpha = 1, NCSMC = NSMC with gains (k1 - mu1, k2 - mu2), when both
    switch on sign(e). Over many successive calls, since with sign(e) the integral is inert."""
    rng = np.random.default_rng(37)
    for raw in (PAPER_GAINS, {"k1": (900.0, 700.0), "k2": (60.0, 45.0), "Kr": (20.0, 35.0),
                              "mu1": (100.0, 300.0), "mu2": (5.0, 44.0)}):
        g = per_joint(raw)
        reduced = dict(raw, k1=tuple(g["k1"] - g["mu1"]), k2=tuple(g["k2"] - g["mu2"]))
        ncsmc = build("ncsmc", raw)
        nsmc = build("nsmc", reduced)
        st_c, st_n = np.zeros((N_INPUTS, 4)), np.zeros((N_INPUTS, 4))
        for _ in range(5):
            q, dq, qd, dqd, ddqd, _ = random_inputs(rng)
            tau_c, _ = ncsmc.torque(q, dq, qd, dqd, ddqd, st_c, 1e-2)
            tau_n, _ = nsmc.torque(q, dq, qd, dqd, ddqd, st_n, 1e-2)
            _, _, _, bound = ref_law("ncsmc", g, q, dq, qd, dqd, ddqd, st_c, 1e-2)
            assert_close(tau_c, tau_n, bound, "NCSMC vs NSMC(k - mu)")
    # With switch_on="surface" the equivalence holds only while the integrals agree: at the
    # first sample from zero state. The integrals then part, since NCSMC keeps Eq. (6) with k1, k2.
    q, dq, qd, dqd, ddqd, _ = random_inputs(rng)
    g = per_joint(PAPER_GAINS)
    reduced = dict(PAPER_GAINS, k1=540.0, k2=10.0)
    st_c, st_n = np.zeros((N_INPUTS, 4)), np.zeros((N_INPUTS, 4))
    tau_c, _ = build("ncsmc", PAPER_GAINS, switch_on="surface").torque(q, dq, qd, dqd, ddqd,
                                                                        st_c, 1e-2)
    tau_n, _ = build("nsmc", reduced, switch_on="surface").torque(q, dq, qd, dqd, ddqd, st_n,
                                                                  1e-2)
    _, _, _, bound = ref_law("ncsmc", g, q, dq, qd, dqd, ddqd, np.zeros((N_INPUTS, 4)), 1e-2)
    assert_close(tau_c, tau_n, bound, "first sample, surface switch")
    assert not np.allclose(st_c, st_n)


@pytest.mark.parametrize("name", ["nsmc", "ncsmc"])
@pytest.mark.parametrize("switch_on", ["error", "surface"])
def test_switching_term_jump(name, switch_on):
    """Across the switching variable's zero, tau jumps by 2 M(q)[:, j] Kr_j; at zero it is the
    midpoint (sign(0) = 0)."""
    raw = {"k1": (580.0, 610.0), "k2": (50.0, 47.0), "Kr": (30.0, 17.0), "mu1": (40.0, 25.0),
           "mu2": (40.0, 12.0)}
    ctrl = build(name, raw, switch_on=switch_on)
    rng = np.random.default_rng(41)
    for _ in range(50):
        q = rng.uniform(-math.pi, math.pi, 2)
        dq = rng.uniform(-5.0, 5.0, 2)
        ddqd = rng.uniform(-20.0, 20.0, 2)
        M = ref_mass(q[None], PAPER_ARM)[0]
        for j in range(2):
            qd = q + rng.normal(size=2) * 0.1
            dqd = dq + rng.normal(size=2)
            st = np.zeros((3, 4))
            if switch_on == "error":
                qd_j = [np.nextafter(q[j], -np.inf), q[j], np.nextafter(q[j], np.inf)]
                qds = np.repeat(qd[None], 3, 0)
                qds[:, j] = qd_j
                args = (q, dq, qds, dqd, ddqd)
            else:
                dqd[j] = dq[j]  # de_j = 0 exactly, so f_j = I_j
                st[:, j] = [-1e-300, 0.0, 1e-300]
                args = (np.repeat(q[None], 3, 0), dq, qd, dqd, ddqd)
            tau, _ = ctrl.torque(*args, st, 1e-3)
            scale = np.abs(tau).max() + np.abs(M).max() * 2 * 30.0
            np.testing.assert_allclose(tau[2] - tau[0], 2.0 * M[:, j] * raw["Kr"][j],
                                       rtol=0, atol=1e-12 * scale)
            np.testing.assert_allclose(tau[1], 0.5 * (tau[0] + tau[2]), rtol=0,
                                       atol=1e-12 * scale)


def test_smc_switching_term_jump():
    """Conventional SMC: tau jumps by 2 M(q)[:, j] K_j across s_j = 0."""
    ctrl = build("smc", {"lam": (20.0, 13.0), "K": (30.0, 9.0)})
    q, dq = np.array([0.4, -1.1]), np.array([0.7, -0.3])
    M = ref_mass(q[None], PAPER_ARM)[0]
    for j, kj in enumerate((30.0, 9.0)):
        qd = np.repeat(q[None], 2, 0)
        qd[:, j] = [np.nextafter(q[j], -np.inf), np.nextafter(q[j], np.inf)]
        tau, s = ctrl.torque(q, dq, qd, dq, [0.0, 0.0])
        assert s[0, j] < 0 < s[1, j]
        np.testing.assert_allclose(tau[1] - tau[0], 2.0 * M[:, j] * kj, rtol=0, atol=1e-12)


def test_sig_alpha_1_is_the_identity_bitwise():
    rng = np.random.default_rng(43)
    x = np.concatenate([
        rng.normal(size=1000) * 10.0 ** rng.uniform(-300, 300, 1000),
        [5e-324, -5e-324, 2.2250738585072014e-308, -1e-310, 1.0, -1.0, 1.7976931348623157e308],
    ])
    y = sig(x, 1.0)
    assert np.array_equal(y.view(np.int64), x.view(np.int64))
    compiled = numba.njit(lambda a: sig(a, 1.0))
    assert all(np.float64(compiled(float(a))).view(np.int64) == a.view(np.int64) for a in x)
    assert np.array_equal(sig(np.array([0.0, -0.0]), 1.0), [0.0, 0.0])  # by value
    # and sig_0.5 really is the fractional power, odd in x
    np.testing.assert_allclose(sig(x[:1000], 0.5), np.sign(x[:1000]) * np.sqrt(np.abs(x[:1000])),
                               rtol=1e-15)


def test_alpha_1_integrator_is_linear_bitwise():
    """With alpha = 1 the kernel's surface integral is dt (k1 e + k2 de) to the last bit."""
    rng = np.random.default_rng(47)
    q, dq, qd, dqd, ddqd, _ = random_inputs(rng)
    st = np.zeros((N_INPUTS, 4))
    tg.NSMC(gains=tg.Gains(k1=(580.0, 333.0), k2=(50.0, 21.0))).torque(q, dq, qd, dqd, ddqd,
                                                                        st, 1.25e-3)
    expected = 0.0 + 1.25e-3 * (np.array([580.0, 333.0]) * (qd - q)
                                + np.array([50.0, 21.0]) * (dqd - dq))
    assert np.array_equal(st[:, 0:2], expected)


# --- construction: make_controller, validation, kernel layout ----------------------------------


@pytest.mark.parametrize("name", sorted(tg.CONTROLLERS))
def test_make_controller_by_name(name):
    ctrl = tg.make_controller(name)
    cls = tg.CONTROLLERS[name]
    assert type(ctrl) is cls and ctrl.name == name
    assert ctrl.model is None and ctrl.arm_model() == tg.ArmParams()  # the scenario's model
    if name in GAIN_TYPES:
        assert ctrl.gains == GAIN_TYPES[name]()
        first = GAIN_TYPES[name].names()[0]
        custom = tg.make_controller(name, gains={first: (3.0, 4.0)})
        assert custom.gains == GAIN_TYPES[name](**{first: (3.0, 4.0)})
        assert list(custom.kernel_params()[:2]) == [3.0, 4.0]
        as_obj = tg.make_controller(name, gains=GAIN_TYPES[name](**{first: 7.0}))
        assert as_obj.gains == GAIN_TYPES[name](**{first: 7.0})
    else:
        with pytest.raises(ValueError, match="gains"):
            tg.make_controller(name, gains={})


def test_make_controller_with_options_and_instances():
    model = tg.ArmParams(m2=1.0)
    c = tg.make_controller("ncsmc", gains={"Kr": 12.0}, alpha=0.5, switch_on="surface",
                           model=model)
    assert isinstance(c, tg.NCSMC)
    assert (c.alpha, c.switch_on, c.model, c.gains) == (0.5, "surface", model, tg.Gains(Kr=12.0))
    assert tg.make_controller(c) is c
    c2 = tg.make_controller(c, gains={"k1": 300.0})
    assert isinstance(c2, tg.NCSMC) and c2.gains == tg.Gains(k1=300.0)
    assert (c2.alpha, c2.switch_on, c2.model) == (0.5, "surface", model)
    assert c.gains == tg.Gains(Kr=12.0)  # the original is untouched
    with pytest.raises(ValueError, match="options"):
        tg.make_controller(c, alpha=1.0)

    class Mine(tg.PythonController):
        def __call__(self, t, q, dq, q_d, dq_d, ddq_d):
            return np.zeros_like(q)

    mine = Mine()
    assert tg.make_controller(mine) is mine
    with pytest.raises(ValueError):
        tg.make_controller(mine, gains={"k1": 1.0})


def test_make_controller_unknown_name_lists_the_names():
    with pytest.raises(ValueError) as info:
        tg.make_controller("nsmc2")
    msg = str(info.value)
    assert "nsmc2" in msg
    for name in tg.CONTROLLERS:
        assert repr(name) in msg
    with pytest.raises(ValueError, match="Controller"):
        tg.make_controller(42)


@pytest.mark.parametrize("name,bad", [
    ("nsmc", tg.SMCGains()), ("ncsmc", [580.0, 50.0]), ("smc", tg.Gains()),
    ("blsmc", tg.SMCGains()), ("sta", 3.0), ("pd", "Kp=1"),
])
def test_gains_of_the_wrong_type(name, bad):
    with pytest.raises(ValueError, match="gains"):
        tg.make_controller(name, gains=bad)
    with pytest.raises(ValueError, match="gains"):
        tg.CONTROLLERS[name](gains=bad)


def test_gain_dict_with_unknown_key():
    with pytest.raises(ValueError, match="Kp"):
        tg.make_controller("nsmc", gains={"Kp": 1.0})
    with pytest.raises(ValueError, match="k1"):
        tg.make_controller("ncsmc", gains={"k1": -1.0})


@pytest.mark.parametrize("cls", [tg.NSMC, tg.NCSMC])
def test_nsmc_option_validation(cls):
    for alpha in (0.0, 1.5, -0.5, math.nan, math.inf):
        with pytest.raises(ValueError, match="alpha"):
            cls(alpha=alpha)
    with pytest.raises(ValueError, match="switch_on"):
        cls(switch_on="foo")
    with pytest.raises(ValueError, match="model"):
        cls(model=tg.Gains())
    with pytest.raises(ValueError, match="alpha"):
        tg.make_controller(cls.name, alpha=0)
    assert cls(alpha=1e-3).alpha == 1e-3 and cls(alpha=1).alpha == 1.0


def test_kernel_params_layout():
    gains = tg.Gains((1, 2), (3, 4), (5, 6), (7, 8), (9, 10))
    for cls in (tg.NSMC, tg.NCSMC):
        cp = cls(gains=gains).kernel_params()
        assert cp.shape == (16,)
        for s, name in enumerate(tg.Gains.names()):
            for j in range(2):
                assert cp[2 * s + j] == gains.per_joint(name)[j]
        assert list(cp[:10]) == [1, 2, 3, 4, 5, 6, 7, 8, 9, 10]
        assert cp[10] == 1.0 and cp[11] == 0.0 and not cp[12:].any()
        cp = cls(gains=gains, alpha=0.25, switch_on="surface").kernel_params()
        assert cp[10] == 0.25 and cp[11] == 1.0
    cp = tg.BoundaryLayerSMC(gains=tg.BoundaryLayerGains((1, 2), (3, 4), (5, 6))).kernel_params()
    assert list(cp[:6]) == [1, 2, 3, 4, 5, 6] and not cp[6:].any()
    assert not tg.Passive().kernel_params().any()


# --- bad input to torque (docs/design.md §6: a ValueError naming the argument) ----------------


@pytest.mark.parametrize("state", [
    np.zeros((1, 3)),  # IndexError today
    np.zeros(4),  # IndexError today
    np.zeros((3, 4)),  # one sample but three rows: silently ignored today
    np.full((1, 4), math.nan),  # NaN integrators leak into the sliding output today
    np.zeros((1, 4), dtype=np.int64),  # the integral is truncated to 0 in place today
], ids=["shape-1x3", "shape-4", "rows-3-for-1", "nan", "int-dtype"])
def test_torque_rejects_a_bad_state(state):
    ctrl = tg.NSMC(switch_on="surface")
    with pytest.raises(ValueError, match="state"):
        ctrl.torque([0.1, 0.2], [0.0, 0.0], [0.2, 0.3], [0.0, 0.0], [0.0, 0.0], state, 1e-2)


@pytest.mark.parametrize("dt", [math.nan, math.inf, -1e-3, 0.0])
def test_torque_rejects_a_bad_dt(dt):
    ctrl = tg.NSMC()
    st = np.zeros((1, 4))
    with pytest.raises(ValueError, match="dt"):
        ctrl.torque([0.1, 0.2], [0.0, 0.0], [0.2, 0.3], [0.0, 0.0], [0.0, 0.0], st, dt)
