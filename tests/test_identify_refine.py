"""Refinement by simulation (twolink_gym.identify.refine): windows replayed open loop."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from twolink_gym.identify.refine import (
    PARAM_NAMES,
    Refinement,
    predict,
    refine,
    sample_lags,
    scenario_params,
    with_params,
)
from twolink_gym.rollout import BatchSimulator, simulate
from twolink_gym.scenarios import get_scenario

BASE = get_scenario("paper")
TRUE = {"rotor_inertia_1": 0.3, "rotor_inertia_2": 0.15, "viscous_1": 0.4, "viscous_2": 0.2,
        "coulomb_1": 2.5, "coulomb_2": 0.0, "payload": 0.2}
# pd loses the arm on `paper` with TRUE's heavier rotor 1 (overspeed within 2 s): its world
PD_TRUE = {"rotor_inertia_1": 0.1, "rotor_inertia_2": 0.4, "viscous_1": 0.1, "viscous_2": 0.5,
           "coulomb_1": 0.0, "coulomb_2": 3.5, "payload": 0.0}


def _log(controller: str = "ncsmc", duration: float = 6.0, values: dict | None = None):
    r = simulate(controller, scenario=with_params(BASE, values or TRUE), duration=duration)
    assert not r.diverged
    return SimpleNamespace(t=r.t, q=r.q_meas, tau=r.tau), r


@pytest.fixture(scope="module")
def ncsmc_log():
    return _log("ncsmc")


def _perturbed(true: dict[str, float], sign: int = 1) -> dict[str, float]:
    """``true`` off by +-20 % (zeros moved to a small positive value)."""
    signs = [1, -1, 1, -1, -1, 1, -1]
    small = {"coulomb": 0.2, "payload": 0.03}
    return {k: v * (1 + 0.2 * sign * s) if v else small[k.rstrip("_12")]
            for (k, v), s in zip(true.items(), signs, strict=True)}


def _check_close(ref: Refinement, true: dict[str, float]) -> None:
    for k, v in zip(ref.names, ref.theta, strict=True):
        t = true[k]
        if k == "payload":
            assert abs(v - t) <= 0.01, (k, v, t)
        elif k.startswith("coulomb") and t < 1.0:
            assert abs(v - t) <= 0.05, (k, v, t)
        else:
            assert abs(v - t) <= 0.05 * t, (k, v, t)


def test_params_round_trip():
    s = with_params(BASE, TRUE)
    assert scenario_params(s) == pytest.approx(TRUE)
    assert scenario_params(with_params(s, {"payload": 0.05}))["payload"] == 0.05
    with pytest.raises(ValueError, match="unknown parameter"):
        with_params(BASE, {"mass": 1.0})


def test_plant_row_is_what_set_world_sets():
    sim = BatchSimulator("passive", BASE, n_arms=2, parallel=False)
    s = with_params(BASE, TRUE)
    sim.set_world(arms=[1], scenarios=s)
    np.testing.assert_array_equal(sim.plant[1], s.plant_row())


def test_sample_lags_match_the_sensor():
    r = simulate("ncsmc", scenario=BASE, duration=1.0)
    lag = sample_lags(r.t, BASE)
    np.testing.assert_allclose(lag[:5], [0.0, 250e-6, 500e-6, 750e-6, 0.0], atol=1e-12)
    # the logged angle is the quantised true angle at the sample instant
    res = BASE.hall_resolution
    q_at = r.q - lag[:, None] * r.dq
    assert np.max(np.abs(r.q_meas - q_at)) <= 0.5 * res + 1e-5
    assert np.all(sample_lags(r.t, BASE.replace(sensing={"mode": "exact"})) == 0.0)
    # a rig clock 45 ppm fast moves no row off the tick grid: the same lags, row for row
    drifted = r.t[0] + (r.t - r.t[0]) * (1 + 45e-6)
    np.testing.assert_array_equal(sample_lags(drifted, BASE), lag)
    np.testing.assert_array_equal(sample_lags(r.t[37:], BASE), lag[37:])


def test_the_period_check_takes_the_log_to_the_half_microsecond():
    """A log's period may be the control period to the simulator's tick (half a microsecond:
    a clock's drift); more is refused."""
    r = simulate("ncsmc", scenario=BASE, duration=0.5)
    for ppm, ok in ((45.0, True), (-300.0, True), (500.0, False)):
        t = r.t * (1 + ppm * 1e-6)  # 1250 us: 300 ppm = 0.375 us, 500 ppm = 0.625 us
        log = SimpleNamespace(t=t, q=r.q_meas, tau=r.tau)
        if ok:
            assert predict(log, BASE, window_s=0.25).shape == (t.size, 2)
        else:
            with pytest.raises(ValueError, match="is not the base scenario's control period"):
                predict(log, BASE, window_s=0.25)


def test_refine_recovers_the_parameters(ncsmc_log):
    log, _ = ncsmc_log
    ref = refine(log, BASE, _perturbed(TRUE), window_s=0.5)
    _check_close(ref, TRUE)
    assert ref.names == PARAM_NAMES
    assert np.all(ref.cost_after < ref.cost_before)
    # at the noise floor: the rounding error of the Hall angle, res / sqrt(12)
    assert np.all(ref.cost_after < 1.5 * BASE.hall_resolution / np.sqrt(12))
    assert len(ref.windows) == 12 and ref.excluded == ()
    assert np.all(np.isfinite(ref.stderr)) and np.all(ref.stderr > 0)
    assert ref.scenario(BASE).payload == pytest.approx(ref.theta[-1])
    assert ref.seconds > 0 and ref.nfev >= 1 and ref.njev >= 1


def test_refine_pd_from_a_fit_like_start():
    log, _ = _log("pd", values=PD_TRUE)
    fit = SimpleNamespace(names=PARAM_NAMES,
                          theta=np.array(list(_perturbed(PD_TRUE, -1).values())))
    ref = refine(log, BASE, fit, window_s=0.5)
    _check_close(ref, PD_TRUE)


def test_refine_a_subset_keeps_the_rest(ncsmc_log):
    log, _ = ncsmc_log
    start = {**TRUE, "viscous_1": 0.3}
    ref = refine(log, BASE, start, params=("viscous_1",), max_nfev=10)
    assert ref.names == ("viscous_1",)
    assert ref.theta[0] == pytest.approx(0.4, rel=0.05)
    assert ref.fixed == {k: v for k, v in TRUE.items() if k != "viscous_1"}
    assert ref.values["viscous_1"] == ref.theta[0]


def test_saturated_and_lost_windows_are_excluded(ncsmc_log):
    log, _ = ncsmc_log
    tau = log.tau.copy()
    tau[100, 0] = 40.0  # on the limit, in the first window
    tau[1210:1590, 1] = 40.0  # the arm spins off in the fourth window
    bad = SimpleNamespace(t=log.t, q=log.q, tau=tau)
    ref = refine(bad, BASE, TRUE, params=("payload",), max_nfev=3)
    reasons = [r for _, _, r in ref.excluded]
    assert len(reasons) == 2 and all("limit" in r for r in reasons)
    assert ref.excluded[0][0] == 0.0 and len(ref.windows) == 10
    ref2 = refine(bad, BASE, TRUE, params=("payload",), max_nfev=3, exclude_saturated=False)
    reasons = [r for _, _, r in ref2.excluded]
    assert len(reasons) == 1 and "lost" in reasons[0]
    assert ref2.excluded[0][0] == pytest.approx(1.5)


def test_predict(ncsmc_log):
    log, r = ncsmc_log
    true = with_params(BASE, TRUE)
    pred = predict(log, true, window_s=0.25)
    assert pred.shape == log.q.shape and np.all(np.isfinite(pred))
    err_true = np.sqrt(np.mean((pred - log.q) ** 2, axis=0))
    err_base = np.sqrt(np.mean((predict(log, BASE, window_s=0.25) - log.q) ** 2, axis=0))
    assert np.all(err_true < 3 * BASE.hall_resolution)
    assert np.all(err_base > 2 * err_true)
    whole = predict(log, true)  # one window from the first state: the open-loop arm drifts
    assert whole.shape == log.q.shape
    tail = predict(SimpleNamespace(t=log.t[:500], q=log.q[:500], tau=log.tau[:500]), true,
                   window_s=0.25)
    assert np.all(np.isfinite(tail[:400])) and np.all(np.isnan(tail[400:]))


def test_bad_input(ncsmc_log):
    log, _ = ncsmc_log
    with pytest.raises(ValueError, match="params"):
        refine(log, BASE, TRUE, params=("mass",))
    with pytest.raises(ValueError, match="start"):
        refine(log, BASE, {"payload": -1.0})
    with pytest.raises(ValueError, match="window_s"):
        refine(log, BASE, TRUE, window_s=100.0)
    with pytest.raises(ValueError, match="period"):
        refine(SimpleNamespace(t=log.t * 2, q=log.q, tau=log.tau), BASE, TRUE)
    with pytest.raises(ValueError, match="log"):
        refine(object(), BASE, TRUE)
