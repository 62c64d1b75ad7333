"""BatchSimulator.set_world: a new world for some arms without rebuilding the simulator, and
the rule that the controller sees only its model of the arm, never the plant."""

from __future__ import annotations

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import layout as L


def _rollout(sim: tg.BatchSimulator, n: int, arms=None) -> np.ndarray:
    sim.reset(arms=arms)
    rec, _ = sim.step(n)
    return rec


@pytest.mark.parametrize("seed", [3, 11])
def test_set_world_seed_gives_exactly_the_world_of_simulate(seed):
    sim = tg.BatchSimulator("ncsmc", "uncertain", n_arms=2, seeds=0, parallel=False)
    before = _rollout(sim, 800)
    sim.set_world([1], seeds=seed)
    sim.reset(arms=[1])
    rec, _ = sim.step(800)
    ref = tg.simulate("ncsmc", scenario="uncertain", seed=seed, duration=1.0)
    np.testing.assert_array_equal(rec[1, :, L.R_Q:L.R_Q + 2], ref.q)
    np.testing.assert_array_equal(rec[1, :, L.R_TAU:L.R_TAU + 2], ref.tau)
    assert sim.scenarios[1] == ref.scenario
    # arm 0 keeps its world (reset again: the same run), and the new world really differs
    sim.reset(arms=[0])
    np.testing.assert_array_equal(sim.step(800)[0][0], before[0])
    assert not np.array_equal(rec[1], before[1])


def test_set_world_scenario_and_trajectory_per_arm():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=3, parallel=False)
    circle = tg.make_trajectory("circle")
    sim.set_world([0, 2], scenarios=["uncertain", "paper"], seeds=[5, 0],
                  trajectories=[circle, "step"])
    assert sim.base_scenarios[0].name == "uncertain" and sim.base_scenarios[2].name == "paper"
    rec = _rollout(sim, 400)
    for arm, (scen, seed, traj) in enumerate([("uncertain", 5, circle), ("paper", 0, None),
                                              ("paper", 0, "step")]):
        ref = tg.simulate("ncsmc", scenario=scen, seed=seed, trajectory=traj, duration=0.5)
        np.testing.assert_array_equal(rec[arm, :, L.R_Q:L.R_Q + 2], ref.q, err_msg=str(arm))
        np.testing.assert_array_equal(rec[arm, :, L.R_QD:L.R_QD + 2], ref.q_des)


def test_set_world_rejects_other_timing_and_bad_arms():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=2)
    with pytest.raises(ValueError, match="timing"):
        sim.set_world([0], scenarios=tg.get_scenario("paper").replace(
            timing=dict(control_period_us=1000)))
    with pytest.raises(ValueError, match="arms"):
        sim.set_world([2], seeds=1)
    with pytest.raises(ValueError, match="seeds"):
        sim.set_world([0, 1], seeds=[1, 2, 3])


# --- the controller sees its model, never the plant --------------------------------------------


def _replay(ctrl: tg.KernelController, rec: np.ndarray, traj: tg.Trajectory, dt: float):
    """The law evaluated afresh, step by step, on what the kernel recorded it saw."""
    t = rec[:, L.R_T]
    _, _, ddqd = traj.evaluate(t)
    state = np.zeros((1, L.N_CSTATE))
    out = np.empty((t.size, 2))
    for k in range(t.size):
        tau, _ = ctrl.torque(rec[k, L.R_QM:L.R_QM + 2], rec[k, L.R_DQM:L.R_DQM + 2],
                             rec[k, L.R_QD:L.R_QD + 2], rec[k, L.R_DQD:L.R_DQD + 2],
                             ddqd[k], state=state, dt=dt)
        out[k] = tau.reshape(2)
    return out


@pytest.mark.parametrize("controller", ["ncsmc", "pd"])
def test_kernel_hands_the_controller_its_model_not_the_true_plant(controller):
    """On an `uncertain` world (masses, lengths, payload drawn), the recorded torques are the
    law on the controller's model (the nominal arm) -- and not the law on the true arm, which
    a kernel passing the plant's parameters would produce."""
    seed = 4
    run = tg.simulate(controller, scenario="uncertain", seed=seed, duration=0.5)
    true_arm = run.scenario.arm.replace(m2=run.scenario.arm.m2 + run.scenario.payload)
    assert abs(true_arm.m2 / tg.ArmParams().m2 - 1) > 0.05  # the worlds really differ
    sim = tg.BatchSimulator(controller, "uncertain", seeds=seed, parallel=False)
    rec = _rollout(sim, 400)[0]
    assert np.max(np.abs(rec[:, L.R_TAU:L.R_TAU + 2])) < 40.0  # no saturation to hide it
    dt = run.scenario.control_period
    nominal = _replay(tg.make_controller(controller), rec, run.trajectory, dt)
    np.testing.assert_allclose(rec[:, L.R_TAU:L.R_TAU + 2], nominal, rtol=0, atol=1e-9)
    with_plant = _replay(tg.make_controller(controller, model=true_arm), rec, run.trajectory,
                         dt)
    assert np.max(np.abs(with_plant - nominal)) > 0.05  # the test can tell the two apart
    # and a controller given another model uses that one
    other = tg.ArmParams(m2=1.0)
    sim = tg.BatchSimulator(tg.make_controller(controller, model=other), "uncertain",
                            seeds=seed, parallel=False)
    rec2 = _rollout(sim, 400)[0]
    replay = _replay(tg.make_controller(controller, model=other), rec2, run.trajectory, dt)
    np.testing.assert_allclose(rec2[:, L.R_TAU:L.R_TAU + 2], replay, rtol=0, atol=1e-9)
