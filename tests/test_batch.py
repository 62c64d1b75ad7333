"""BatchSimulator as the envs and tuners will use it: gains and residuals between chunks,
resuming from a saved state, per-arm resets."""

from __future__ import annotations

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import layout as L

STATE = ("x", "sens", "cstate", "tick", "status")


def _copy_state(src: tg.BatchSimulator, dst: tg.BatchSimulator) -> None:
    for name in STATE:
        getattr(dst, name)[:] = getattr(src, name)


def test_resume_from_saved_state_with_new_gains_is_bitwise():
    a = tg.BatchSimulator("ncsmc", "paper", n_arms=3, parallel=False)
    a.step(400)
    b = tg.BatchSimulator(tg.NCSMC(gains=tg.Gains(mu1=10.0, mu2=5.0)), "paper", n_arms=3,
                          parallel=False)
    _copy_state(a, b)
    a.set_gains(tg.Gains(mu1=10.0, mu2=5.0))
    np.testing.assert_array_equal(a.cparams, b.cparams)
    ra, _ = a.step(400)
    rb, _ = b.step(400)
    np.testing.assert_array_equal(ra, rb)


def test_set_gains_array_per_arm_and_only_named_arms():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=4)
    before = sim.cparams.copy()
    g = np.stack([tg.Gains(k1=(400.0, 500.0)).as_array(), tg.Gains(Kr=10.0).as_array()])
    sim.set_gains(g, arms=[1, 3])
    np.testing.assert_array_equal(sim.cparams[[0, 2]], before[[0, 2]])
    assert sim.controllers[1].gains.per_joint("k1").tolist() == [400.0, 500.0]
    assert sim.controllers[3].gains.per_joint("Kr").tolist() == [10.0, 10.0]
    np.testing.assert_array_equal(sim.cparams[1], sim.controllers[1].kernel_params())


@pytest.mark.parametrize("gains, match", [
    (np.zeros((2, 4, 2)), "5 gains"),          # NCSMC takes 5
    (np.zeros((2, 5)), "shape"),
])
def test_set_gains_rejects_bad_arrays(gains, match):
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=2)
    with pytest.raises(ValueError, match=match):
        sim.set_gains(gains)


def test_set_gains_validates_values_and_controllers_without_gains():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=1)
    bad = tg.Gains().as_array()[None].copy()
    bad[0, 0, 0] = -1.0  # k1 < 0
    with pytest.raises(ValueError, match="k1"):
        sim.set_gains(bad)
    passive = tg.BatchSimulator("passive", "paper", n_arms=1)
    with pytest.raises(ValueError, match="takes no gains"):
        passive.set_gains(np.zeros((1, 5, 2)))


def test_residual_adds_to_the_torque_before_the_limit():
    base = tg.BatchSimulator("pd", "ideal", n_arms=2)
    pushed = tg.BatchSimulator("pd", "ideal", n_arms=2)
    pushed.set_residual([[1.5, -0.5], [0.0, 2.0]])
    r0, _ = base.step(1)
    r1, _ = pushed.step(1)
    dtau = r1[:, 0, L.R_TAU:L.R_TAU + 2] - r0[:, 0, L.R_TAU:L.R_TAU + 2]
    np.testing.assert_allclose(dtau, [[1.5, -0.5], [0.0, 2.0]], rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="residual"):
        pushed.set_residual([np.nan, 0.0])
    with pytest.raises(ValueError, match="residual"):
        pushed.set_residual(np.zeros((2, 3)))


def test_reset_of_some_arms_leaves_the_others():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=3)
    sim.step(80)
    x_before = sim.x.copy()
    sim.reset(q0=[1.0, 0.2], dq0=[0.0, 0.0], arms=[1])
    assert sim.tick.tolist() == [400, 0, 400]
    np.testing.assert_array_equal(sim.x[[0, 2]], x_before[[0, 2]])
    assert sim.q[1].tolist() == [1.0, 0.2]
    with pytest.raises(ValueError, match="arms"):
        sim.reset(arms=[3])


def test_compact_record_matches_the_full_record():
    a = tg.BatchSimulator("ncsmc", "uncertain", n_arms=2, seeds=[1, 2])
    b = tg.BatchSimulator("ncsmc", "uncertain", n_arms=2, seeds=[1, 2])
    full, _ = a.step(200)
    compact, _ = b.step(200, record="compact")
    assert compact.shape == (2, 200, L.N_REC_COMPACT)
    for rc, r in ((L.RC_Q, L.R_Q), (L.RC_QD, L.R_QD), (L.RC_TAU, L.R_TAU)):
        np.testing.assert_array_equal(compact[..., rc:rc + 2], full[..., r:r + 2])
    none, done = b.step(5, record=False)
    assert none is None and done.tolist() == [5, 5]
    with pytest.raises(ValueError, match="record"):
        b.step(5, record="some")
    with pytest.raises(ValueError, match="out"):
        b.step(5, out=np.empty((2, 5, 3)))
