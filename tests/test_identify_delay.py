"""The loop delay in ``twolink identify``: the torque logged as commanded, the motion it causes
later (twolink_gym.identify.delay, the time-shift replay of twolink_gym.identify.refine).

Worlds of this file: upright arms with distributed links, rotors and friction, each run by its
own PD + gravity controller along the excitation ``twolink identify --design`` writes for the
rigid model, with the simulator's loop delay (``[timing] delay_us``) of 0 to 3 control periods,
logged by ``log_from_rollout`` (the torque as commanded, Hall-quantised angles), 10 s each.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import math

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.cli import main
from twolink_gym.controllers import PDGains
from twolink_gym.export import export_controller
from twolink_gym.identify import identify
from twolink_gym.identify.baseparams import base_of_scenario
from twolink_gym.identify.delay import applied_torque, round_to_step
from twolink_gym.identify.design import design_excitation
from twolink_gym.identify.refine import predict
from twolink_gym.identify.rigid_run import fit_rigid
from twolink_gym.riglog import RigLog, log_from_rollout

PAPER = tg.get_scenario("paper")
PERIOD_US = PAPER.timing.control_period_us  # 1250
STEP_US = PAPER.plant_step_us  # 250

WORLDS = {  # arm (distributed links), payload, rotor inertia, viscous, coulomb
    "light": (dict(m1=0.3, m2=0.5, lc1=0.16, lc2=0.2, I1=2e-3, I2=4e-3), 0.0, (0.2, 0.1),
              (0.2, 0.1), (1.0, 0.5)),
    "sticky": (dict(lc1=0.2, I1=5e-3), 0.1, (0.25, 0.2), (0.15, 0.1), (3.0, 2.5)),
}


def _truth(world: str, delay_us: int = 0) -> tg.Scenario:
    arm, payload, j, b, fc = WORLDS[world]
    return PAPER.replace(arm=PAPER.arm.replace(**arm), payload=payload,
                         actuator=dict(rotor_inertia=j, viscous=b, coulomb=fc),
                         timing={"delay_us": delay_us})


def _known(truth: tg.Scenario) -> tg.Scenario:
    """What the user knows: the paper's arm with the rig's link lengths, no delay."""
    return PAPER.replace(arm=PAPER.arm.replace(L1=truth.arm.L1, L2=truth.arm.L2))


@functools.cache
def _run(world: str, delay_us: int, sensing: str = "hall", duration: float = 10.0):
    truth = _truth(world, delay_us)
    if sensing != "hall":
        truth = truth.replace(sensing={"mode": sensing})
    th = base_of_scenario(truth)
    inertia = np.array([th[0] + 2 * truth.arm.L1 * th[4], th[2]])
    omega = 9.0
    pd = tg.make_controller("pd", gains=PDGains(Kp=tuple(inertia * omega ** 2),
                                                Kd=tuple(2 * 0.7 * omega * inertia)),
                            model=truth.arm.with_payload(truth.payload))
    traj = design_excitation(duration, scenario=_known(truth), seed=0, model="rigid",
                             center=(math.pi / 2, 0.0))
    return tg.simulate(pd, scenario=truth, trajectory=traj, duration=duration, seed=0)


def test_the_applied_torque_is_the_held_command_delayed_and_averaged_over_each_row():
    """applied_torque against the held command laid out on a fine grid, shifted by D and
    averaged over each row's interval, for delays of whole and part control periods."""
    rng = np.random.default_rng(3)
    n, sub = 40, 50  # rows; fine samples per row
    tau = rng.normal(size=(n, 2))
    fine = np.repeat(tau, sub, axis=0)  # the held command, sample i at (i + 1/2) T / sub
    for d_sub in (0, 1, 17, 50, 73, 150):
        shifted = np.concatenate([np.repeat(tau[:1], d_sub, axis=0), fine])[:n * sub]
        want = shifted.reshape(n, sub, 2).mean(axis=1)
        got = applied_torque(tau, 1e-3, d_sub * 1e-3 / sub)
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-12, err_msg=str(d_sub))


def test_the_replay_follows_the_kernels_delay():
    """The replay's time shift is the simulator's delay: the exact state of a delayed run
    (a whole and a part control period) replayed in 0.5 s windows from the commanded torque
    under the true scenario is at least 3 times closer to it than with the delay a plant step
    off either way (the windows after the first: before t = D the rig applied nothing)."""
    for delay_us in (PERIOD_US, PERIOD_US + 2 * STEP_US):
        run = _run("light", delay_us, "exact", 4.0)
        log = RigLog(t=run.t, q=run.q, tau=run.tau)
        truth = _truth("light", delay_us).replace(sensing={"mode": "exact"})

        def rms(d: int, log=log, truth=truth, run=run) -> float:
            pred = predict(log, truth.replace(timing={"delay_us": d}), window_s=0.5)
            return float(np.sqrt(np.nanmean((pred - run.q)[400:] ** 2)))

        at = rms(delay_us)
        assert 3 * at < min(rms(delay_us - STEP_US), rms(delay_us + STEP_US)), delay_us


@pytest.mark.parametrize(("world", "periods"), [("light", 0), ("light", 1), ("sticky", 2),
                                                ("light", 3)])
def test_identify_recovers_the_delay_within_a_plant_step(world, periods):
    """A delay of 0 to 3 control periods comes back within one plant step, and every base
    parameter stays within the round trip's 2 % (tests/test_identify_rigid.py)."""
    delay_us = periods * PERIOD_US
    truth = _truth(world, delay_us)
    fit = fit_rigid([log_from_rollout(_run(world, delay_us))], _known(truth))
    assert abs(fit.delay.delay_us - delay_us) <= STEP_US, fit.delay.lines()
    assert fit.scenario.timing.delay_us == fit.delay.delay_us
    want = base_of_scenario(truth)
    err = np.abs(fit.theta - want) / want
    assert np.all(err < 0.02), np.round(100 * err, 2)


def test_round_to_step_gives_whole_plant_steps():
    assert round_to_step(1.12e-3, PAPER) == 1000
    assert round_to_step(1.13e-3, PAPER) == 1250
    assert round_to_step(-1e-4, PAPER) == 0


def test_identify_writes_the_delay_and_says_how_sure(tmp_path):
    """The estimate goes into scenario.toml's [timing] delay_us, fit.json and report.md (with
    the profile); --delay fixes it instead."""
    delay_us = 2 * PERIOD_US
    log = log_from_rollout(_run("light", delay_us, "hall", 6.0))
    base = _known(_truth("light"))
    res = identify(log, tmp_path / "auto", scenario=base, refine=False, verdict=False,
                   figures=False)
    assert res.delay is not None and res.delay.method == "least squares"
    assert set(res.delay.profile) == {k * PERIOD_US for k in range(6)}
    assert tg.Scenario.load(res.files["scenario"]).timing.delay_us == res.delay.delay_us
    data = json.loads(res.files["fit_json"].read_text())
    assert data["loop_delay"]["delay_us"] == res.delay.delay_us
    report = res.files["report"].read_text()
    assert "## Loop delay" in report and "profile" in report
    given = identify(log, tmp_path / "given", scenario=base, refine=False, verdict=False,
                     figures=False, delay_us=750)
    assert given.delay.method == "given" and given.scenario.timing.delay_us == 750
    assert tg.Scenario.load(given.files["scenario"]).timing.delay_us == 750


@pytest.mark.parametrize("value", ["-5", "soon", "1300"])
def test_a_bad_delay_is_one_line_and_exit_2(value, tmp_path):
    """--delay takes auto or whole plant steps [us]; anything else is the user's mistake."""
    t = np.arange(4000) * 1.25e-3
    path = tmp_path / "log.csv"
    np.savetxt(path, np.column_stack([t, 1.5 + 0.3 * np.sin(t), 0.2 * np.cos(2 * t),
                                      3 * np.sin(3 * t), np.cos(t)]),
               delimiter=",", header="t,q1,q2,tau1,tau2", comments="")
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(["identify", str(path), "--out", str(tmp_path / "o"), "--delay", value])
    assert rc == 2, (out.getvalue(), err.getvalue())
    last = err.getvalue().strip().splitlines()[-1]
    assert last.startswith("twolink identify: error:") and "--delay" in last, last
    assert not (tmp_path / "o" / "scenario.toml").exists()


def test_the_exported_c_does_not_depend_on_the_delay(tmp_path):
    """The delay is the rig's, not the controller's: the C of a scenario with a delay is the
    C without one."""
    a = export_controller("ncsmc", None, PAPER, tmp_path / "a")
    b = export_controller("ncsmc", None, PAPER.replace(timing={"delay_us": 2500}),
                          tmp_path / "b")
    for f in ("header", "source", "example"):
        assert getattr(a, f).read_text() == getattr(b, f).read_text(), f
