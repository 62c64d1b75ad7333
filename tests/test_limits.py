"""A run that has lost the arm is flagged (Scenario.limits), the same way everywhere.

The rule (twolink_gym.scenarios.Limits): a joint's true tracking error beyond ``max_error``
at a control step, or a joint's true speed beyond ``max_speed`` at a plant tick, stops the arm
with a status code; ``simulate``, ``evaluate`` and ``BatchSimulator`` report it, metrics become
``inf`` (never NaN), and nothing before the stop changes.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import layout as L

UNLIMITED = dict(max_error=math.inf, max_speed=math.inf)


def _paper(**limits) -> tg.Scenario:
    return tg.get_scenario("paper").replace(limits=limits)


def test_defaults_are_documented_physical_bounds():
    for name in tg.SCENARIO_NAMES:
        lim = tg.get_scenario(name).limits
        assert lim.max_error == math.pi and lim.max_speed == 10.5, name
    f, _ = tg.get_scenario("paper").kernel_config()
    assert f[L.F_EMAX] == math.pi and f[L.F_VLIM] == 10.5


def test_spinning_arm_is_flagged_where_it_used_to_pass():
    """Gains(mu2=200) on `paper` makes k2 - mu2 = -150: the arm spins up (about 111 rad/s, 52 rad
    off its reference when unbounded). It is now stopped at the motor's speed limit."""
    free = tg.simulate("ncsmc", gains=tg.Gains(mu2=200), scenario=_paper(**UNLIMITED))
    assert not free.diverged and np.abs(free.dq).max() > 100  # what the old rule let through
    run = tg.simulate("ncsmc", gains=tg.Gains(mu2=200))
    assert run.diverged and run.diverged_at < 2.0
    assert run.diverged_reason == tg.STATUS_REASONS[L.STATUS_OVERSPEED]
    assert run.metrics["diverged"] is True
    for key in tg.METRIC_KEYS:
        assert np.all(np.isinf(run.metrics[key])), key
    # up to the stop, the flagged run is the unbounded one, bit for bit
    n = run.t.size
    np.testing.assert_array_equal(run.q, free.q[:n])
    np.testing.assert_array_equal(run.tau, free.tau[:n])
    # it stopped in the control period where the speed first went past the bound
    assert np.all(np.abs(free.dq[:n]) <= 10.5)
    assert np.abs(free.dq[n]).max() > 10.5 or np.abs(free.dq[n - 1]).max() > 9.0


def test_tracking_error_bound_stops_at_the_first_control_step_beyond_it():
    bound = 0.05
    free = tg.simulate("nsmc", scenario=_paper(**UNLIMITED))
    err = np.abs(free.error).max(axis=1)
    first = int(np.argmax(err > bound))
    assert first > 0 and err[first] > bound  # NSMC's limit cycle does exceed 0.05 rad
    run = tg.simulate("nsmc", scenario=_paper(max_error=bound, max_speed=math.inf))
    assert run.diverged and run.diverged_reason == tg.STATUS_REASONS[L.STATUS_LOST_TRACKING]
    assert run.t.size == first  # no row is written for the step that found the arm lost
    assert run.diverged_at == pytest.approx(free.t[first], abs=1e-12)
    np.testing.assert_array_equal(run.q, free.q[:first])


@pytest.mark.parametrize("scenario", ["paper", "ideal"])
def test_baselines_on_the_built_in_scenarios_are_not_flagged(scenario):
    for c in ("smc", "nsmc", "ncsmc", "blsmc", "sta", "pd"):
        for traj in (None, "circle", "step", "min_jerk"):
            run = tg.simulate(c, scenario=scenario, trajectory=traj)
            assert not run.diverged, (c, traj, run.diverged_reason)


def test_evaluate_reports_status_per_run_and_batch_simulator_too():
    res = tg.evaluate("ncsmc", [tg.Gains(), tg.Gains(mu2=200), tg.Gains(Kr=200)],
                      scenario="paper", seeds=[0], duration=3.0)
    assert res.status.shape == (3, 1) and res.status.dtype == np.int64
    np.testing.assert_array_equal(res.diverged, res.status != 0)
    assert res.status[0, 0] == 0 and res.reason(0, 0) is None
    assert res.status[1, 0] == L.STATUS_OVERSPEED
    assert "max_speed" in res.reason(1, 0)
    assert np.all(np.isinf(res.metrics["tv_rate"][1])) and np.all(np.isfinite(
        res.metrics["tv_rate"][0]))
    sim = tg.BatchSimulator([tg.NCSMC(), tg.NCSMC(gains=tg.Gains(mu2=200))], "paper")
    _, done = sim.step(2400)
    assert done[0] == 2400 and done[1] < 2400
    np.testing.assert_array_equal(sim.diverged, [False, True])
    assert sim.divergence_reason(0) is None
    assert sim.divergence_reason(1) == res.reason(1, 0)


def test_numerical_blow_up_keeps_its_own_reason():
    scen = tg.get_scenario("ideal").replace(limits=UNLIMITED)
    run = tg.simulate("ncsmc", gains=tg.Gains(k2=1e6), scenario=scen, duration=2.0)
    assert run.diverged and run.diverged_reason == tg.STATUS_REASONS[L.STATUS_DIVERGED]
    assert all(np.all(~np.isnan(v)) for k, v in run.metrics.items() if k in tg.METRIC_KEYS)


def test_limits_from_toml_and_validation(tmp_path):
    path = tmp_path / "tight.toml"
    path.write_text('extends = "paper"\nname = "tight"\n[limits]\nmax_error = 0.5\n'
                    'max_speed = inf\n')
    scen = tg.Scenario.load(path)
    assert scen.limits == tg.Limits(max_error=0.5, max_speed=math.inf)
    scen.save(tmp_path / "again.toml")
    assert tg.Scenario.load(tmp_path / "again.toml").limits == scen.limits
    for bad in (0.0, -1.0, math.nan, "1", True):
        with pytest.raises(ValueError, match="max_error"):
            tg.Limits(max_error=bad)
    with pytest.raises(ValueError, match="max_speed"):
        tg.Limits(max_speed=-2.0)
    with pytest.raises(ValueError, match="unknown field"):
        tg.Scenario.from_dict({"limits": {"max_torque": 1.0}})
