"""The MuJoCo arm of tests/mujoco_arm.py: its conventions, on the paper's point-mass arm.

MuJoCo's inertia and bias forces equal :mod:`twolink_gym.dynamics`' (the project's angles from
the upward vertical) whether the MuJoCo model's zero is upright or hanging; armature adds to
the inertia's diagonal; a free MuJoCo RK4 run stays on the simulator's trajectory.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import dynamics as dyn

if os.environ.get("CI"):  # the dev extra has mujoco: on CI its absence is a failure
    import mujoco  # noqa: F401
else:
    pytest.importorskip("mujoco")

from mujoco_arm import build_arm, from_project, to_project  # noqa: E402  after the check

PAPER = tg.ArmParams()
RNG = np.random.default_rng(11)
Q = RNG.uniform(-np.pi, np.pi, (20, 2))
DQ = RNG.uniform(-4.0, 4.0, (20, 2))


@pytest.mark.parametrize("zero", ["upright", "hanging"])
def test_inertia_and_bias_equal_the_point_mass_dynamics(zero):
    arm = build_arm(PAPER, zero=zero)
    for q, dq in zip(Q, DQ, strict=True):
        np.testing.assert_allclose(arm.mass_matrix(q), dyn.mass_matrix(q, PAPER),
                                   rtol=1e-12, atol=1e-14)
        want = dyn.coriolis(q, dq, PAPER) + dyn.gravity(q, PAPER)
        np.testing.assert_allclose(arm.bias(q, dq), want, rtol=1e-11, atol=1e-12)


def test_hanging_zero_is_the_upright_angle_minus_pi():
    q = np.array([[0.0, 0.0], [np.pi, 0.3]])
    np.testing.assert_allclose(from_project(q, "hanging"), [[-np.pi, 0.0], [0.0, 0.3]])
    np.testing.assert_allclose(to_project(from_project(Q, "hanging"), "hanging"), Q)
    arm = build_arm(PAPER, zero="hanging")
    arm.set_state((np.pi, 0.0), (0.0, 0.0))  # hanging straight down: no gravity torque
    np.testing.assert_allclose(arm.data.qfrc_bias, 0.0, atol=1e-12)
    np.testing.assert_allclose(arm.data.site_xpos[0], [0.0, 0.0, -(PAPER.L1 + PAPER.L2)],
                               atol=1e-15)


def test_armature_adds_to_the_diagonal():
    J = (0.135, 0.02)
    arm = build_arm(PAPER, armature=J)
    for q in Q[:5]:
        np.testing.assert_allclose(arm.mass_matrix(q), dyn.mass_matrix(q, PAPER) + np.diag(J),
                                   rtol=1e-12, atol=1e-14)


def test_free_rk4_run_follows_forward_dynamics():
    """0.1 s of MuJoCo's RK4 at 0.25 ms from a thrown start = numpy RK4 on forward_dynamics."""
    h, n = 2.5e-4, 400
    q0, dq0 = np.array([0.3, -0.5]), np.array([1.0, -2.0])
    got = build_arm(PAPER, timestep=h).rollout(q0, dq0, n)
    q, dq = q0.copy(), dq0.copy()
    zero = np.zeros(2)

    def f(q, dq):
        return dq, dyn.forward_dynamics(q, dq, zero, PAPER)

    for _ in range(n):
        k1 = f(q, dq)
        k2 = f(q + h / 2 * k1[0], dq + h / 2 * k1[1])
        k3 = f(q + h / 2 * k2[0], dq + h / 2 * k2[1])
        k4 = f(q + h * k3[0], dq + h * k3[1])
        q = q + h / 6 * (k1[0] + 2 * (k2[0] + k3[0]) + k4[0])
        dq = dq + h / 6 * (k1[1] + 2 * (k2[1] + k3[1]) + k4[1])
    np.testing.assert_allclose(got[-1], np.concatenate([q, dq]), rtol=0, atol=1e-10)
    assert np.abs(got[-1] - got[0]).max() > 0.05  # the arm did move
