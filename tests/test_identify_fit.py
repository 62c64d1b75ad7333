"""The linear least-squares identification: regressor exactness and fit accuracy on logs."""

from __future__ import annotations

import time

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.dynamics import forward_dynamics, inverse_dynamics
from twolink_gym.identify.fit import LinearFit, fit_linear
from twolink_gym.identify.regressor import PARAM_NAMES, regressor, smooth_sign
from twolink_gym.riglog import RigLog
from twolink_gym.scenarios import get_scenario

# a rig with every parameter moved off the paper's defaults
TRUE = dict(rotor_inertia=(0.3, 0.25), viscous=(0.4, 0.2), coulomb=(2.5, 0.8))
PAYLOAD = 0.2
THETA = np.array([*TRUE["rotor_inertia"], *TRUE["viscous"], *TRUE["coulomb"], PAYLOAD])


def _log(r) -> RigLog:
    return RigLog(t=r.t, q=r.q_meas, tau=r.tau, q_des=r.q_des, dq_meas=r.dq_meas)


def _rig(base_name: str = "paper", **sensing):
    base = get_scenario(base_name)
    rig = base.replace(payload=PAYLOAD, actuator=dict(TRUE))
    if sensing:
        rig = rig.replace(sensing=sensing)
        base = base.replace(sensing=sensing)
    return base, rig


# --- regressor -------------------------------------------------------------------------------


def test_regressor_reproduces_applied_torque_on_exact_states():
    ideal = get_scenario("ideal")
    rig = ideal.replace(payload=PAYLOAD, actuator=dict(enabled=True, torque_limit=1e4, **TRUE))
    r = tg.simulate("pd", scenario=rig, duration=2.0)
    assert not r.diverged
    vc = rig.actuator.coulomb_velocity
    b, fc = np.array(TRUE["viscous"]), np.array(TRUE["coulomb"])
    friction = b * r.dq + fc * smooth_sign(r.dq, vc)
    ddq = forward_dynamics(r.q, r.dq, r.tau - friction,
                           rig.arm.replace(m2=rig.arm.m2 + PAYLOAD), TRUE["rotor_inertia"])
    Y, known = regressor(r.q, r.dq, ddq, rig.arm, vc)
    assert Y.shape == (len(r.t), 2, len(PARAM_NAMES)) and known.shape == (len(r.t), 2)
    np.testing.assert_allclose(known + Y @ THETA, r.tau, rtol=0, atol=1e-10 * np.abs(r.tau).max())


def test_payload_column_is_the_derivative_in_m2():
    rng = np.random.default_rng(1)
    q, dq, ddq = (rng.normal(size=(50, 2)) for _ in range(3))
    arm = get_scenario("paper").arm
    Y, known = regressor(q, dq, ddq, arm, 0.01)
    h = 1e-4
    fd = (inverse_dynamics(q, dq, ddq, arm.replace(m2=arm.m2 + h))
          - inverse_dynamics(q, dq, ddq, arm.replace(m2=arm.m2 - h))) / (2 * h)
    np.testing.assert_allclose(Y[:, :, 6], fd, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(known, inverse_dynamics(q, dq, ddq, arm))
    # the other joint's actuator columns are zero
    assert np.all(Y[:, 0, [1, 3, 5]] == 0) and np.all(Y[:, 1, [0, 2, 4]] == 0)


# --- fit on synthetic data with known derivatives ---------------------------------------------


def _synthetic(theta, q2_monotonic=False, n=16000, dt=1.25e-3):
    """Analytic motion, torque from the regressor at the ZOH midpoint t + dt/2."""
    base = get_scenario("paper").replace(sensing={"mode": "exact"})
    t = np.arange(n) * dt

    def state(tt):
        w1, w2 = 2 * np.pi * 0.4, 2 * np.pi * 0.7
        q = np.stack([np.pi / 2 + 0.5 * np.sin(w1 * tt) + 0.2 * np.sin(3 * w1 * tt),
                      0.3 * tt if q2_monotonic else 0.6 * np.sin(w2 * tt + 1.0)], -1)
        dq = np.stack([0.5 * w1 * np.cos(w1 * tt) + 0.6 * w1 * np.cos(3 * w1 * tt),
                       0.3 + 0 * tt if q2_monotonic else 0.6 * w2 * np.cos(w2 * tt + 1.0)], -1)
        ddq = np.stack([-0.5 * w1**2 * np.sin(w1 * tt) - 1.8 * w1**2 * np.sin(3 * w1 * tt),
                        0 * tt if q2_monotonic else -0.6 * w2**2 * np.sin(w2 * tt + 1.0)], -1)
        return q, dq, ddq

    q, _, _ = state(t)
    Y, known = regressor(*state(t + dt / 2), base.arm, base.actuator.coulomb_velocity)
    return RigLog(t=t, q=q, tau=known + Y @ np.asarray(theta)), base


def test_fit_is_exact_on_exact_data():
    log, base = _synthetic(THETA)
    t0 = time.perf_counter()
    fit = fit_linear(log, base)
    assert time.perf_counter() - t0 < 1.0
    assert isinstance(fit, LinearFit) and fit.names == PARAM_NAMES
    np.testing.assert_allclose(fit.theta, THETA, rtol=2e-3, atol=2e-3)
    assert fit.identified.all() and not fit.warnings
    assert fit.condition_number < 100
    assert fit.mask.shape == (len(log.t), 2)
    assert fit.excluded["filter_edge"] > 0 and fit.excluded["torque_limit"] == 0
    assert np.all(np.isfinite(fit.stderr)) and np.all(np.isfinite(fit.stderr_blocks))


def test_joint_that_never_reverses_keeps_base_coulomb():
    log, base = _synthetic(THETA, q2_monotonic=True)
    fit = fit_linear(log, base)
    i = PARAM_NAMES.index("coulomb_2")
    assert not fit.identified[i]
    assert fit.theta[i] == pytest.approx(1.0)  # the paper's default
    assert any("coulomb_2" in w and "both ways" in w for w in fit.warnings)
    # J2 multiplies ddq2 = 0 here: not excited either; at constant speed b2 dq2 is a constant
    # torque too, so b2 absorbs the error of the kept Coulomb level: not checked
    assert not fit.identified[PARAM_NAMES.index("rotor_inertia_2")]
    others = [PARAM_NAMES.index(k) for k in ("rotor_inertia_1", "viscous_1", "coulomb_1",
                                             "payload")]
    np.testing.assert_allclose(fit.theta[others], THETA[others], rtol=0.02, atol=0.02)


def test_negative_estimate_is_clamped_at_zero():
    theta = THETA.copy()
    theta[6] = -0.05  # a "negative payload": the bounded fit must stop at 0
    log, base = _synthetic(theta)
    fit = fit_linear(log, base)
    assert fit.theta[6] == 0.0 and np.all(fit.theta >= 0)
    assert any("payload" in w and "bound" in w for w in fit.warnings)


def test_torque_limit_and_slow_samples_are_excluded_and_counted():
    log, base = _synthetic(THETA)
    lim = 0.9 * np.abs(log.tau).max(axis=0)
    base = base.replace(actuator={"torque_limit": tuple(lim)})
    fit = fit_linear(log, base)
    assert fit.excluded["torque_limit"] > 0 and fit.excluded["slow"] > 0
    assert (~fit.mask).sum() == sum(fit.excluded.values())
    assert np.all(np.abs(log.tau[fit.mask[:, 0], 0]) < lim[0])


def test_scenario_carries_the_fit():
    log, base = _synthetic(THETA)
    fit = fit_linear(log, base)
    sc = fit.scenario(base)
    assert sc.payload == pytest.approx(fit.theta[6])
    np.testing.assert_allclose(sc.actuator.rotor_inertia, fit.theta[:2])
    np.testing.assert_allclose(sc.actuator.viscous, fit.theta[2:4])
    np.testing.assert_allclose(sc.actuator.coulomb, fit.theta[4:6])
    assert sc.actuator.coulomb_velocity == base.actuator.coulomb_velocity


# --- accuracy on simulated Hall-sensed logs ----------------------------------------------------


def _errors(fit):
    return fit.theta - THETA


def test_fit_pd_hall_sinusoid():
    base, rig = _rig()
    r = tg.simulate("pd", scenario=rig, duration=30.0)
    assert not r.diverged
    t0 = time.perf_counter()
    fit = fit_linear(_log(r), base)
    assert time.perf_counter() - t0 < 1.0
    assert 5.0 <= fit.cutoff_hz <= 25.0
    e = _errors(fit)
    assert np.all(np.abs(e[:2]) <= 0.05 * THETA[:2])   # inertia within 5 %
    assert np.all(np.abs(e[4:6]) <= 0.05 * THETA[4:6])  # Coulomb within 5 %
    assert abs(e[6]) <= 0.01                           # payload within 10 g
    assert np.all(np.abs(e[2:4]) <= 0.03)              # viscous: ~5-10 % (see the report)


def test_fit_pd_hall_fourier():
    base, rig = _rig()
    r = tg.simulate("pd", scenario=rig, duration=30.0, trajectory="fourier")
    assert not r.diverged
    fit = fit_linear(_log(r), base)
    e = _errors(fit)
    assert np.all(np.abs(e[:2]) <= 0.07 * THETA[:2])
    assert np.all(np.abs(e[4:6]) <= 0.05 * THETA[4:6])
    assert abs(e[6]) <= 0.01
    assert np.all(np.abs(e[2:4]) <= 0.03)


def test_fit_ncsmc_hall_sinusoid():
    """NCSMC chatters: the dither linearises the Coulomb term, so viscous is biased upward and
    Coulomb downward (the refinement by simulation corrects it); inertia and payload hold."""
    base, rig = _rig()
    r = tg.simulate("ncsmc", scenario=rig, duration=30.0)
    assert not r.diverged
    fit = fit_linear(_log(r), base)
    e = _errors(fit)
    assert np.all(np.abs(e[:2]) <= 0.05 * THETA[:2])
    assert abs(e[6]) <= 0.01
    assert np.all(np.abs(e[4:6]) <= 0.10 * THETA[4:6])
    assert np.all(np.isfinite(fit.stderr_blocks[fit.identified]))
    assert np.all(fit.residual_rms < 2.0)


def test_bad_arguments():
    log, base = _synthetic(THETA)
    with pytest.raises(ValueError, match="cutoff_hz"):
        fit_linear(log, base, cutoff_hz=1000.0)
    with pytest.raises(ValueError, match="fix"):
        fit_linear(log, base, fix={"mass": 1.0})
    with pytest.raises(ValueError, match="base"):
        fit_linear(log, "paper")
    with pytest.raises(ValueError, match="too short"):
        fit_linear(log.window(0, 150), base)
