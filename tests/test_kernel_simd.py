"""The SIMD rollout kernel: held to the scalar kernel it replaced, and independent of its batch.

- **Against the old kernel**: ``data/kernel_reference.npz`` holds what the scalar kernel of
  commit 27d5537 computed for every built-in scenario and controller (seeds 0 and 1, 10 s; made
  by ``data/record_kernel_reference.py``). The SIMD kernel computes sin/cos by polynomials,
  fuses multiply-adds in the plant and skips ``pow`` at alpha = 1, so its numbers differ in the
  last bits; they must stay within 1e-9 rad at every recorded step, and every arm must stop (or
  not) at the same control step for the same reason.
- **Independent of the batch**: an arm's record is bit for bit the same alone, in any lane of a
  block, in a block's scalar remainder, beside other controllers, alphas or references, at a tick
  than its block mates (as the vector envs' resets leave them), on one thread or several.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import _kernel as K
from twolink_gym import _scalar_kernel as S
from twolink_gym import layout as L
from twolink_gym.rollout import _world
from twolink_gym.scenarios import SCENARIO_NAMES

REFERENCE = Path(__file__).parent / "data" / "kernel_reference.npz"
SEEDS = [0, 1]


@pytest.fixture(scope="module")
def reference():
    with np.load(REFERENCE) as data:
        return {k: data[k] for k in data.files}


@pytest.mark.parametrize("scenario", SCENARIO_NAMES)
def test_within_1e9_rad_of_the_scalar_kernel_on_every_builtin(scenario, reference):
    assert str(reference["meta/source"]) == "27d5537"
    for ctrl in sorted(tg.CONTROLLERS):
        key = f"{scenario}/{ctrl}"
        sim = tg.BatchSimulator(ctrl, scenario, n_arms=len(SEEDS), seeds=SEEDS, parallel=False)
        n = int(round(10.0 / sim.control_period))
        sim.reset()
        rec, done = sim.step(n)
        np.testing.assert_array_equal(sim.status, reference[key + "/status"], err_msg=key)
        np.testing.assert_array_equal(done, reference[key + "/done"], err_msg=key)
        q = rec[:, ::10, L.R_Q:L.R_Q + 2]
        ref = reference[key + "/q"]
        assert q.shape == ref.shape
        np.testing.assert_array_equal(np.isnan(q), np.isnan(ref), err_msg=key)
        err = np.nanmax(np.abs(q - ref))
        assert err <= 1e-9, f"{key}: {err:.3g} rad from the scalar kernel"
        assert np.max(np.abs(sim.x[:, :4] - reference[key + "/x"][:, :4])) <= 1e-9, key


def _alone(ctrl, seed, steps, scenario="uncertain", **kw):
    one = tg.BatchSimulator(ctrl, scenario, n_arms=1, seeds=[seed], parallel=False, **kw)
    one.reset()
    return one.step(steps)[0][0]


@pytest.mark.parametrize("parallel", [False, True])
def test_an_arm_is_the_same_in_every_lane_and_alone(parallel):
    """70 arms: two full blocks of 32 and a remainder of 6 (4 on vector lanes, 2 scalar)."""
    n = 70
    big = tg.BatchSimulator("ncsmc", "uncertain", n_arms=n, seeds=list(range(n)),
                            parallel=parallel)
    big.reset()
    rec, done = big.step(400)
    assert np.all(done == 400)
    for i in (0, 1, 5, 31, 32, 63, 64, 67, 68, 69):
        np.testing.assert_array_equal(rec[i], _alone("ncsmc", i, 400), err_msg=f"arm {i}")


def test_mixed_controllers_alphas_and_references_in_one_batch():
    ctrls = [tg.make_controller("ncsmc"), tg.make_controller("pd"),
             tg.make_controller("ncsmc", alpha=0.7), tg.make_controller("smc"),
             tg.make_controller("sta"), tg.make_controller("nsmc", switch_on="surface"),
             tg.make_controller("blsmc"), tg.make_controller("passive")] * 3
    n = len(ctrls)
    trajs = ["sinusoid", "circle", "fourier", "min_jerk", "step"]
    traj = [trajs[i % 5] for i in range(n)]
    mixed = tg.BatchSimulator(ctrls, "uncertain", n_arms=n, seeds=list(range(n)),
                              trajectories=traj)
    mixed.reset()
    rec, _ = mixed.step(300)
    for i, c in enumerate(ctrls):
        np.testing.assert_array_equal(rec[i], _alone(c, i, 300, trajectories=traj[i]),
                                      err_msg=f"arm {i} ({c.name}, {traj[i]})")


def test_arms_at_different_ticks_in_one_block():
    """A vector env resets arms at different times: the block's arms then sample the sensor at
    different plant ticks (here 3 control steps = 15 ticks apart, not a multiple of 4)."""
    sim = tg.BatchSimulator("ncsmc", "uncertain", n_arms=4, seeds=[0, 1, 2, 3], parallel=False)
    sim.reset()
    sim.step(3)
    sim.reset(arms=[1, 3])
    rec, _ = sim.step(200)
    for i in (1, 3):
        np.testing.assert_array_equal(rec[i], _alone("ncsmc", i, 200), err_msg=f"arm {i}")
    for i in (0, 2):
        np.testing.assert_array_equal(rec[i], _alone("ncsmc", i, 203)[3:], err_msg=f"arm {i}")


def test_a_lost_arm_stops_alone_at_its_step():
    sim = tg.BatchSimulator("ncsmc", "paper", n_arms=5, seeds=list(range(5)), parallel=False)
    sim.set_gains(np.array([[[500.0, 500.0], [1e308, 1e308], [30.0, 30.0], [0.0, 0.0],
                             [0.0, 0.0]]]), arms=[2])  # k2 de overflows at the first step
    sim.reset(dq0=(3.0, 3.0))
    rec, done = sim.step(100)
    assert list(done) == [100, 100, 0, 100, 100]
    assert sim.divergence_reason(2) == tg.rollout.STATUS_REASONS[L.STATUS_DIVERGED]
    assert np.isnan(rec[2]).all() and np.isfinite(rec[[0, 1, 3, 4]]).all()
    one = tg.BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)
    one.reset(dq0=(3.0, 3.0))
    np.testing.assert_array_equal(rec[3], one.step(100)[0][0])


def test_current_loop_runs_on_the_scalar_kernel():
    """With motor electrics the arms take the scalar path, with the same results as calling it."""
    scen = tg.get_scenario("paper").replace(actuator={"current_loop": True})
    a = tg.BatchSimulator("ncsmc", scen, n_arms=3, parallel=False)
    b = tg.BatchSimulator("ncsmc", scen, n_arms=3, parallel=False)
    assert a.icfg[L.I_ELEC] == 1
    a.reset()
    b.reset()
    ra, _ = a.step(200)
    rb = np.full_like(ra, np.nan)
    S.run_serial(200, b.plant, b.model, b.cid, b.cparams, b.tkind, b.tparams, b.fcfg, b.icfg,
                 b.x, b.sens, b.cstate, b.tick, b.status, b.residual, b.fx, rb, L.REC_FULL, b._done)
    np.testing.assert_array_equal(ra, rb)


def test_blocks_group_by_controller_alpha_and_reference():
    cid = np.array([2, 3, 3, 6, 3, 2] + [3] * 40, dtype=np.int64)
    cp = np.zeros((cid.size, L.N_CPARAMS))
    cp[:, 10] = 1.0
    cp[4, 10] = 0.5
    for threads in (1, 2, 3):
        order, starts = K._blocks(cid, cp, np.zeros_like(cid), threads)
        assert sorted(order) == list(range(cid.size))
        for b in range(starts.size - 1):
            arms = order[starts[b]:starts[b + 1]]
            assert 1 <= arms.size <= K.LANES
            keys = {(int(cid[a]), bool(cp[a, 10] == 1.0)) for a in arms}
            assert len(keys) == 1, keys
    one = np.full(90, 3, dtype=np.int64)
    cp1 = np.zeros((90, L.N_CPARAMS))
    cp1[:, 10] = 1.0
    kinds = np.zeros(90, dtype=np.int64)
    assert list(np.diff(K._blocks(one, cp1, kinds, 2)[1])) == [24, 24, 24, 18]
    assert list(np.diff(K._blocks(one, cp1, kinds, 1)[1])) == [32, 32, 26]
    kinds[::3] = 4  # a second kind of reference: a group of its own
    order, starts = K._blocks(one, cp1, kinds, 1)
    assert list(np.diff(starts)) == [32, 28, 30]
    assert set(kinds[order[:60]]) == {0} and set(kinds[order[60:]]) == {4}


def test_realised_worlds_are_kept_per_scenario_and_seed():
    scen = tg.get_scenario("uncertain")
    first, row, (fcfg, icfg) = _world(scen, 3)
    assert first == scen.realize(3)
    np.testing.assert_array_equal(row, scen.realize(3).plant_row())
    for kept, fresh in zip((fcfg, icfg), scen.realize(3).kernel_config(), strict=True):
        np.testing.assert_array_equal(kept, fresh)
        assert not kept.flags.writeable
    assert _world(scen, 3)[0] is first  # drawn once
    assert not row.flags.writeable  # the kept row cannot be changed through a simulator
    assert _world(scen.replace(name="other"), 3)[0] is not first
    assert _world(scen, None)[0] != _world(scen, None)[0]  # fresh entropy is never kept
