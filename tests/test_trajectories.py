"""Checks of :mod:`twolink_gym.trajectories`: analytic derivatives, inverse kinematics, the
numba-compiled kernel, boundary values, shapes, (de)serialisation and input validation.

References are independent of the module's formulas where possible: derivatives against
central finite differences of ``evaluate``, the circle's inverse kinematics against
:func:`twolink_gym.dynamics.forward_kinematics`, the Jacobian against finite differences of it.
"""

from __future__ import annotations

import math
import sys

import numba
import numpy as np
import pytest
import tomli_w

from twolink_gym import trajectories as tr
from twolink_gym.dynamics import forward_kinematics
from twolink_gym.params import ArmParams
from twolink_gym.trajectories import (
    TRAJECTORIES,
    CartesianCircle,
    MinimumJerk,
    Sinusoid,
    Step,
    Trajectory,
    make_trajectory,
    traj_terms,
    trajectory_from_dict,
)

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

RNG_SEED = 20240611

# Circles: the default, the other elbow, another arm, one going round the shoulder (q1 winds).
CIRCLES = {
    "default": CartesianCircle(),
    "elbow_down": CartesianCircle(elbow=-1),
    "other_arm": CartesianCircle.for_arm(ArmParams(L1=0.5, L2=0.3), center=(0.3, -0.4),
                                         radius=0.15, period=1.5, phase=1.0),
    # Below the shoulder, crossing the downward vertical (where atan2(x, y) jumps by 2 pi).
    "below_shoulder": CartesianCircle(center=(0.0, -0.45), radius=0.1, period=3.0),
    "round_shoulder": CartesianCircle(center=(0.05, -0.02), radius=0.5, period=2.0, phase=4.0),
    "round_shoulder_down": CartesianCircle(center=(0.05, -0.02), radius=0.5, period=2.0,
                                           elbow=-1),
}


# --- analytic derivatives vs central finite differences ------------------------------------

# Central difference with step h: error <= h^2/6 max|f'''| + ~eps max|f|/h. With h = 1e-5 and
# these signals (<= 2 Hz, derivatives of order 1..50) that is ~1e-10 times the signal's
# derivative scale; the tolerance 1e-6 * (1 + scale) leaves four orders of magnitude of margin,
# while a wrong factor, sign or term in an analytic derivative gives an O(scale) error.
FD_H = 1e-5
FD_RTOL = 1e-6


def _assert_fd(traj: Trajectory, t: np.ndarray) -> None:
    q, dq, ddq = traj.evaluate(t)
    qp, dqp, _ = traj.evaluate(t + FD_H)
    qm, dqm, _ = traj.evaluate(t - FD_H)
    fd_dq = (qp - qm) / (2 * FD_H)
    fd_ddq = (dqp - dqm) / (2 * FD_H)
    tol_dq = FD_RTOL * (1.0 + np.abs(dq).max())
    tol_ddq = FD_RTOL * (1.0 + np.abs(ddq).max())
    np.testing.assert_allclose(dq, fd_dq, rtol=0, atol=tol_dq)
    np.testing.assert_allclose(ddq, fd_ddq, rtol=0, atol=tol_ddq)


@pytest.mark.parametrize(
    "traj",
    [
        Sinusoid(),
        Sinusoid(offset=(0.3, -1.0), amplitude=(1.0, 0.3), frequency=(1.0, 2.0), phase=(0.4, -2)),
        Sinusoid(amplitude=(0.0, 0.7), frequency=0.1),
    ],
    ids=["default", "per_joint", "zero_amplitude"],
)
def test_sinusoid_derivatives_match_finite_differences(traj: Sinusoid) -> None:
    t = np.random.default_rng(RNG_SEED).uniform(0.0, 20.0, 500)
    _assert_fd(traj, t)
    assert np.abs(traj.evaluate(t)[1]).max() > 0.1  # the check is not vacuous


@pytest.mark.parametrize("name", sorted(CIRCLES))
def test_circle_derivatives_match_finite_differences(name: str) -> None:
    traj = CIRCLES[name]
    # Several periods, densely: also shows that q_d has no branch jump (a jump breaks the FD).
    t = np.concatenate([np.linspace(0.0, 3 * traj.period, 2001),
                        np.random.default_rng(RNG_SEED).uniform(0.0, 10.0, 300)])
    _assert_fd(traj, t)
    assert np.abs(traj.evaluate(t)[2]).max() > 0.1


def test_min_jerk_derivatives_match_finite_differences() -> None:
    traj = MinimumJerk(q_start=(0.2, -0.4), q_end=(1.5, 0.9), t_start=0.7, duration=1.3)
    rng = np.random.default_rng(RNG_SEED)
    # Inside the move, away from the ends where the jerk jumps (the FD of ddq is O(h) there).
    inside = rng.uniform(0.7 + 1e-3, 2.0 - 1e-3, 500)
    _assert_fd(traj, inside)
    # At rest before and after.
    _assert_fd(traj, np.concatenate([rng.uniform(0.0, 0.69, 50), rng.uniform(2.01, 5.0, 50)]))


def test_step_derivatives_match_finite_differences_away_from_jump() -> None:
    traj = Step()
    rng = np.random.default_rng(RNG_SEED)
    _assert_fd(traj, np.concatenate([rng.uniform(0.0, 0.49, 50), rng.uniform(0.51, 5.0, 50)]))


# --- the Cartesian circle --------------------------------------------------------------------


def _jacobian(q: np.ndarray, L1: float, L2: float) -> np.ndarray:
    """d(x, y)/dq of x = L1 sin q1 + L2 sin q12, y = L1 cos q1 + L2 cos q12; shape (..., 2, 2)."""
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    return np.stack([
        np.stack([L1 * np.cos(q1) + L2 * np.cos(q12), L2 * np.cos(q12)], -1),
        np.stack([-L1 * np.sin(q1) - L2 * np.sin(q12), -L2 * np.sin(q12)], -1),
    ], -2)


def _jdot_dq(q: np.ndarray, dq: np.ndarray, L1: float, L2: float) -> np.ndarray:
    """dJ/dt dq, the velocity-product part of the end point's acceleration."""
    q1, q12 = q[..., 0], q[..., 0] + q[..., 1]
    w1, w12 = dq[..., 0], dq[..., 0] + dq[..., 1]
    return np.stack([-L1 * np.sin(q1) * w1**2 - L2 * np.sin(q12) * w12**2,
                     -L1 * np.cos(q1) * w1**2 - L2 * np.cos(q12) * w12**2], -1)


def test_test_jacobian_matches_finite_differences_of_forward_kinematics() -> None:
    arm = ArmParams(L1=0.5, L2=0.3)
    q = np.random.default_rng(RNG_SEED).uniform(-np.pi, np.pi, (50, 2))
    h = 1e-6
    cols = [(forward_kinematics(q + h * e, arm) - forward_kinematics(q - h * e, arm)) / (2 * h)
            for e in np.eye(2)]
    np.testing.assert_allclose(_jacobian(q, arm.L1, arm.L2), np.stack(cols, -1), atol=1e-9)


@pytest.mark.parametrize("name", sorted(CIRCLES))
def test_circle_inverse_kinematics_round_trip(name: str) -> None:
    traj = CIRCLES[name]
    arm = ArmParams(L1=traj.L1, L2=traj.L2)
    t = np.linspace(0.0, 2.5 * traj.period, 1001)
    q, dq, ddq = traj.evaluate(t)
    p, dp, ddp = traj.cartesian(t)
    np.testing.assert_allclose(forward_kinematics(q, arm), p, rtol=0, atol=1e-12)
    # The elbow picks the sign of q2, and the posture stays away from the singularity.
    assert np.all(np.sign(np.sin(q[:, 1])) == traj.elbow)
    assert np.all(np.abs(np.sin(q[:, 1])) > tr.MIN_SIN_Q2)
    J = _jacobian(q, traj.L1, traj.L2)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", J, dq), dp, rtol=0, atol=1e-12)
    acc = np.einsum("nij,nj->ni", J, ddq) + _jdot_dq(q, dq, traj.L1, traj.L2)
    np.testing.assert_allclose(acc, ddp, rtol=0, atol=1e-12)


def test_circle_cartesian_path_is_the_circle() -> None:
    traj = CartesianCircle(center=(0.35, 0.1), radius=0.12, period=3.0, phase=0.5)
    t = np.linspace(0.0, 6.0, 301)
    p, dp, _ = traj.cartesian(t)
    np.testing.assert_allclose(np.linalg.norm(p - np.array([0.35, 0.1]), axis=-1), 0.12,
                               atol=1e-15)
    np.testing.assert_allclose(np.linalg.norm(dp, axis=-1), 0.12 * 2 * np.pi / 3.0, rtol=1e-13)
    np.testing.assert_allclose(p[0], [0.35 + 0.12 * np.cos(0.5), 0.1 + 0.12 * np.sin(0.5)],
                               atol=1e-15)
    # Periodic in joint space when the circle does not go round the shoulder.
    q0, q1 = traj.evaluate(0.3)[0], traj.evaluate(3.3)[0]
    np.testing.assert_allclose(q0, q1, atol=1e-12)


def test_circle_round_the_shoulder_winds_q1_continuously() -> None:
    traj = CIRCLES["round_shoulder"]
    q = traj.evaluate(np.linspace(0.0, 2 * traj.period, 4001))[0]
    assert np.abs(np.diff(q, axis=0)).max() < 0.01  # no 2 pi jump
    np.testing.assert_allclose(q[-1, 0] - q[0, 0], -4 * np.pi, atol=1e-9)  # two turns
    assert -np.pi < q[0, 0] < 2 * np.pi


def test_default_circle_is_in_front_of_the_shoulder_with_margin() -> None:
    traj = CartesianCircle()
    p = traj.cartesian(np.linspace(0.0, traj.period, 401))[0]
    assert np.all(p[:, 0] > 0.2)  # in front of the shoulder
    d = np.linalg.norm(p, axis=-1)
    lo, hi = traj.reachable_distances()
    assert lo + 0.2 < d.min() and d.max() < hi - 0.1
    assert np.abs(np.sin(traj.evaluate(np.linspace(0.0, 4.0, 401))[0][:, 1])).min() > 0.8


def test_circle_for_arm_takes_link_lengths() -> None:
    arm = ArmParams(L1=0.4, L2=0.25)
    c = CartesianCircle.for_arm(arm, radius=0.05)
    assert (c.L1, c.L2, c.radius) == (0.4, 0.25, 0.05)
    assert CartesianCircle.for_arm(ArmParams()) == CartesianCircle()
    with pytest.raises(ValueError, match="L1"):
        CartesianCircle.for_arm(arm, L1=0.3)
    with pytest.raises(ValueError, match="arm"):
        CartesianCircle.for_arm("arm")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="radius"):  # unreachable for this shorter arm
        CartesianCircle.for_arm(ArmParams(L1=0.2, L2=0.2))


# --- minimum jerk and step -------------------------------------------------------------------


def test_min_jerk_boundary_values() -> None:
    # Rest positions are reached exactly; for these values q_start + (q_end - q_start) * 1
    # would miss q_end by one ulp, so the exact check below is a real one.
    qs, qe = np.array([0.2, -0.7]), np.array([0.9, 0.35])
    assert np.all(qs + (qe - qs) != qe)
    traj = MinimumJerk(q_start=tuple(qs), q_end=tuple(qe), t_start=0.7, duration=1.3)
    q, dq, ddq = traj.evaluate(np.array([0.0, 0.3, 0.7, 2.0, 2.5, 10.0]))
    np.testing.assert_array_equal(q[:3], np.broadcast_to(qs, (3, 2)))
    np.testing.assert_array_equal(q[3:], np.broadcast_to(qe, (3, 2)))
    np.testing.assert_array_equal(dq, 0.0)
    np.testing.assert_array_equal(ddq, 0.0)
    # Just inside the move: position, velocity and acceleration are continuous at the ends.
    eps = 1e-7
    q, dq, ddq = traj.evaluate(np.array([0.7 + eps, 2.0 - eps]))
    np.testing.assert_allclose(q, [qs, qe], atol=1e-12)
    np.testing.assert_allclose(dq, 0.0, atol=1e-10)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-5)
    # Midpoint: half way, peak velocity 15/8 delta/D, zero acceleration.
    q, dq, ddq = traj.evaluate(0.7 + 0.65)
    np.testing.assert_allclose(q, (qs + qe) / 2, atol=1e-15)
    np.testing.assert_allclose(dq, 1.875 * (qe - qs) / 1.3, rtol=1e-14)
    np.testing.assert_allclose(ddq, 0.0, atol=1e-14)
    # Monotone from start to end.
    qq = traj.evaluate(np.linspace(0.0, 3.0, 301))[0]
    assert np.all(np.diff(qq[:, 0]) >= 0) and np.all(np.diff(qq[:, 1]) >= 0)


def test_min_jerk_scalar_endpoints_apply_to_both_joints() -> None:
    traj = MinimumJerk(q_start=0.0, q_end=1.0, t_start=0.0, duration=1.0)
    q = traj.evaluate(0.5)[0]
    np.testing.assert_allclose(q, [0.5, 0.5], atol=1e-15)
    np.testing.assert_array_equal(traj.params()[:6], [0.0, 0.0, 1.0, 1.0, 0.0, 1.0])


def test_step_behaviour() -> None:
    traj = Step(q_start=(0.1, -0.2), q_end=(0.4, 0.3), t_step=1.25)
    t = np.array([0.0, 1.0, np.nextafter(1.25, 0.0), 1.25, 1.3, 7.0])
    q, dq, ddq = traj.evaluate(t)
    np.testing.assert_array_equal(q[:3], [[0.1, -0.2]] * 3)
    np.testing.assert_array_equal(q[3:], [[0.4, 0.3]] * 3)
    np.testing.assert_array_equal(dq, 0.0)
    np.testing.assert_array_equal(ddq, 0.0)
    q0 = Step(t_step=0.0).evaluate(0.0)[0]
    np.testing.assert_array_equal(q0, [np.pi / 2 + 0.2, 0.2])


def test_sinusoid_values_by_hand() -> None:
    traj = Sinusoid(offset=(1.0, -1.0), amplitude=(0.5, 0.25), frequency=(0.5, 2.0),
                    phase=(0.0, np.pi / 2))
    q, dq, ddq = traj.evaluate(0.5)  # joint 1 at pi/2 into its sine, joint 2 at 2.5 pi
    np.testing.assert_allclose(q, [1.5, -0.75], atol=1e-15)
    np.testing.assert_allclose(dq, [0.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(ddq, [-0.5 * np.pi**2, -0.25 * (4 * np.pi) ** 2], rtol=1e-14)
    q, _, _ = Sinusoid().evaluate(0.0)
    np.testing.assert_allclose(q, [np.pi / 2, 0.0], atol=0)


# --- the kernel: compiled == pure Python -----------------------------------------------------


def _random_cases(rng: np.random.Generator, n: int) -> list[tuple[int, np.ndarray]]:
    cases: list[tuple[int, np.ndarray]] = []
    for _ in range(n):
        cases.append((tr.KIND_SINUSOID, Sinusoid(
            offset=tuple(rng.uniform(-3, 3, 2)), amplitude=tuple(rng.uniform(0, 2, 2)),
            frequency=tuple(rng.uniform(0.05, 3, 2)), phase=tuple(rng.uniform(-4, 4, 2)),
        ).params()))
        L1, L2 = rng.uniform(0.2, 0.6, 2)
        c = CartesianCircle(L1=L1, L2=L2, center=(0.0, 0.0), radius=(L1 + L2) / 1.9,
                            period=rng.uniform(0.5, 5), phase=rng.uniform(-4, 4),
                            elbow=int(rng.choice([-1, 1])))
        ang = rng.uniform(-np.pi, np.pi)
        dist = rng.uniform(0.6, 0.8) * (L1 + L2)
        center = (dist * np.sin(ang), dist * np.cos(ang))
        radius = 0.1 * min(L1, L2)
        cases.append((tr.KIND_CIRCLE, c.replace(center=center, radius=radius).params()))
        cases.append((tr.KIND_CIRCLE, c.params()))  # round the shoulder
        qs, qe = rng.uniform(-3, 3, 2), rng.uniform(-3, 3, 2)
        cases.append((tr.KIND_MIN_JERK, MinimumJerk(
            q_start=tuple(qs), q_end=tuple(qe), t_start=rng.uniform(0, 2),
            duration=rng.uniform(0.1, 3)).params()))
        cases.append((tr.KIND_STEP, Step(q_start=tuple(qs), q_end=tuple(qe),
                                         t_step=rng.uniform(0, 3)).params()))
    return cases


def test_numba_compiled_traj_terms_equals_pure_python() -> None:
    compiled = numba.njit(traj_terms)
    rng = np.random.default_rng(RNG_SEED)
    n_checked = 0
    for kind, p in _random_cases(rng, 20):
        assert p.shape == (tr.N_TRAJ_PARAMS,) and p.dtype == np.float64
        for t in rng.uniform(-1.0, 10.0, 10):
            ref = traj_terms(kind, p, float(t))
            got = compiled(kind, p, float(t))
            assert len(ref) == len(got) == 6
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
            assert all(math.isfinite(v) for v in ref)
            n_checked += 1
    assert n_checked == 1000
    # Really compiled in nopython mode (unless NUMBA_DISABLE_JIT=1 runs everything as Python),
    # and the vectorised public path gives the same numbers.
    for kind, p in _random_cases(rng, 3):
        t = rng.uniform(-1.0, 10.0, 7)
        ref = np.array([traj_terms(kind, p, float(x)) for x in t])
        np.testing.assert_allclose(tr._eval_many(kind, p, t), ref, rtol=1e-12, atol=1e-12)
    if not numba.config.DISABLE_JIT:
        assert compiled.nopython_signatures
        assert tr._eval_many.nopython_signatures


def test_traj_terms_unknown_kind_returns_nan() -> None:
    p = np.zeros(tr.N_TRAJ_PARAMS)
    assert all(math.isnan(v) for v in traj_terms(99, p, 0.0))
    assert all(math.isnan(v) for v in numba.njit(traj_terms)(-1, p, 0.0))


def test_kind_constants_match_classes() -> None:
    assert (tr.KIND_SINUSOID, tr.KIND_CIRCLE, tr.KIND_MIN_JERK, tr.KIND_STEP,
            tr.KIND_FOURIER) == (0, 1, 2, 3, 4)
    assert tr.N_TRAJ_PARAMS == 16
    assert [cls.kind for cls in TRAJECTORIES.values()] == [0, 1, 2, 3, 4]
    assert {name: cls.name for name, cls in TRAJECTORIES.items()} == {
        n: n for n in ("sinusoid", "circle", "min_jerk", "step", "fourier")}


# --- shapes ----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(TRAJECTORIES))
def test_evaluate_shapes(name: str) -> None:
    traj = make_trajectory(name)
    for t, shape in [(1.2, (2,)), (np.float64(0.3), (2,)), (np.zeros((3, 4)), (3, 4, 2)),
                     ([0.0, 1.0, 2.0], (3, 2)), (np.zeros(0), (0, 2))]:
        out = traj.evaluate(t)
        assert len(out) == 3
        for a in out:
            assert a.shape == shape and a.dtype == np.float64
    t = np.random.default_rng(RNG_SEED).uniform(0.0, 5.0, (3, 4))
    q, dq, ddq = traj.evaluate(t)
    for idx in np.ndindex(3, 4):  # element-wise equal to the scalar evaluation
        qs, dqs, ddqs = traj.evaluate(t[idx])
        np.testing.assert_array_equal(q[idx], qs)
        np.testing.assert_array_equal(dq[idx], dqs)
        np.testing.assert_array_equal(ddq[idx], ddqs)
    p = traj.params()
    assert p.shape == (16,) and p.dtype == np.float64


# --- construction, serialisation -------------------------------------------------------------


def test_make_trajectory() -> None:
    assert make_trajectory() == Sinusoid()
    assert make_trajectory(None, amplitude=0.2) == Sinusoid(amplitude=0.2)
    s = Step()
    assert make_trajectory(s) is s
    assert make_trajectory("circle", radius=0.05) == CartesianCircle(radius=0.05)
    assert make_trajectory("min_jerk", duration=1.0) == MinimumJerk(duration=1.0)
    with pytest.raises(ValueError, match="not allowed"):
        make_trajectory(s, t_step=1.0)
    with pytest.raises(ValueError, match="sinusoid"):
        make_trajectory("spiral")
    with pytest.raises(ValueError, match="circle"):
        make_trajectory(3)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="allowed"):
        make_trajectory("step", t_jump=1.0)


@pytest.mark.parametrize(
    "traj",
    [Sinusoid(), Sinusoid(amplitude=0.3, frequency=(0.2, 0.4)), CartesianCircle(elbow=-1),
     CartesianCircle.for_arm(ArmParams(L1=0.5, L2=0.3), center=(0.3, -0.4), radius=0.15),
     MinimumJerk(q_start=0.0), Step(t_step=2.0)],
)
def test_dict_and_toml_round_trip(traj: Trajectory) -> None:
    d = traj.to_dict()
    assert d["kind"] == traj.name
    assert trajectory_from_dict(d) == traj
    back = trajectory_from_dict(tomllib.loads(tomli_w.dumps(d)))
    assert back == traj
    np.testing.assert_array_equal(back.params(), traj.params())


def test_from_dict_errors() -> None:
    with pytest.raises(ValueError, match="kind"):
        trajectory_from_dict({"radius": 0.1})
    with pytest.raises(ValueError, match="kind"):
        trajectory_from_dict({"kind": "spiral"})
    with pytest.raises(ValueError, match="allowed"):
        trajectory_from_dict({"kind": "step", "frequency": 1.0})
    with pytest.raises(ValueError, match="dict"):
        trajectory_from_dict([("kind", "step")])  # type: ignore[arg-type]


def test_frozen_and_normalised() -> None:
    s = Sinusoid(offset=np.array([0.1, 0.2]), amplitude=[0.3, 0.4], frequency=1)
    assert s.offset == (0.1, 0.2) and s.amplitude == (0.3, 0.4) and s.frequency == 1.0
    assert isinstance(s.frequency, float)
    with pytest.raises(AttributeError):
        s.frequency = 2.0  # type: ignore[misc]
    assert hash(s) == hash(Sinusoid(offset=(0.1, 0.2), amplitude=(0.3, 0.4), frequency=1.0))
    c = CartesianCircle(center=np.array([0.4, 0.2]), elbow=np.int64(-1))
    assert c.center == (0.4, 0.2) and c.elbow == -1 and type(c.elbow) is int
    with pytest.raises(TypeError, match="abstract"):  # the base class cannot be instantiated
        Trajectory()


# --- input validation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("factory", "match"),
    [
        (lambda: Sinusoid(amplitude=-0.1), "amplitude"),
        (lambda: Sinusoid(amplitude=(0.1, -0.1)), r"amplitude\[1\]"),
        (lambda: Sinusoid(frequency=0.0), "frequency"),
        (lambda: Sinusoid(frequency=-1.0), "frequency"),
        (lambda: Sinusoid(frequency=(0.5, 0.0)), "frequency"),
        (lambda: Sinusoid(offset=float("nan")), "offset"),
        (lambda: Sinusoid(phase=(0.0, float("inf"))), "phase"),
        (lambda: Sinusoid(offset=(0.0, 1.0, 2.0)), "offset"),
        (lambda: Sinusoid(amplitude="big"), "amplitude"),
        (lambda: CartesianCircle(period=0.0), "period"),
        (lambda: CartesianCircle(period=-4.0), "period"),
        (lambda: CartesianCircle(radius=0.5), "radius"),
        (lambda: CartesianCircle(radius=0.0), "radius"),
        (lambda: CartesianCircle(radius=-0.1), "radius"),
        (lambda: CartesianCircle(radius=float("nan")), "radius"),
        (lambda: CartesianCircle(center=(0.0, float("nan"))), "center"),
        (lambda: CartesianCircle(center=0.4), "center"),
        (lambda: CartesianCircle(center=(0.4, 0.2, 0.0)), "center"),
        (lambda: CartesianCircle(center=(2.0, 0.0)), "radius"),  # out of reach entirely
        (lambda: CartesianCircle(center=(0.0, 0.0), radius=0.02), "radius"),  # inside the hole
        # Inside the annulus |L1-L2| < r < L1+L2 but within the |sin q2| > 0.05 margin:
        (lambda: CartesianCircle(center=(0.6, 0.0), radius=0.0799), "radius"),  # near stretched
        (lambda: CartesianCircle(center=(0.2, 0.0), radius=0.158), "radius"),  # near folded
        (lambda: CartesianCircle(elbow=0), "elbow"),
        (lambda: CartesianCircle(elbow=2), "elbow"),
        (lambda: CartesianCircle(elbow=1.0), "elbow"),
        (lambda: CartesianCircle(elbow=True), "elbow"),
        (lambda: CartesianCircle(L1=0.0), "L1"),
        (lambda: CartesianCircle(L2=float("nan")), "L2"),
        (lambda: CartesianCircle(phase=float("nan")), "phase"),
        (lambda: MinimumJerk(duration=0.0), "duration"),
        (lambda: MinimumJerk(duration=-1.0), "duration"),
        (lambda: MinimumJerk(t_start=-0.1), "t_start"),
        (lambda: MinimumJerk(q_end=(float("nan"), 0.0)), r"q_end\[0\]"),
        (lambda: MinimumJerk(q_start=None), "q_start"),
        (lambda: Step(t_step=float("nan")), "t_step"),
        (lambda: Step(t_step=-1.0), "t_step"),
        (lambda: Step(q_start=float("inf")), "q_start"),
        (lambda: make_trajectory("spiral"), "min_jerk"),
        (lambda: Sinusoid().evaluate(float("nan")), "t"),
        (lambda: Sinusoid().evaluate("soon"), "t"),
    ],
)
def test_invalid_input_raises_value_error_naming_the_argument(factory, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        factory()


def test_circle_margin_boundaries_are_just_inside() -> None:
    # Just inside the margin on both sides: accepted, and |sin q2| > 0.05 really holds.
    lo, hi = CartesianCircle().reachable_distances()
    L1, L2, cmax = 0.32, 0.36, math.sqrt(1 - 0.05**2)
    assert lo == pytest.approx(math.sqrt(L1**2 + L2**2 - 2 * L1 * L2 * cmax))
    assert hi == pytest.approx(math.sqrt(L1**2 + L2**2 + 2 * L1 * L2 * cmax))
    r = 0.05
    for traj in (CartesianCircle(center=(hi - r - 1e-6, 0.0), radius=r),
                 CartesianCircle(center=(0.0, lo + r + 1e-6), radius=r)):
        q = traj.evaluate(np.linspace(0.0, traj.period, 2001))[0]
        assert np.abs(np.sin(q[:, 1])).min() > 0.05
        assert np.abs(np.sin(q[:, 1])).min() < 0.051
    with pytest.raises(ValueError, match=r"radius.*\|sin q2\| > 0\.05"):
        CartesianCircle(center=(hi - r + 1e-6, 0.0), radius=r)
