"""The whole loop on a fitted general arm: ``twolink identify``, then ``reproduce``, ``tune``,
``train``, ``evaluate`` and ``export`` on the ``scenario.toml`` it writes.

The rig is not the paper's arm: links of 0.30 / 0.28 m; link 1 carries the elbow motor, so its
centre of mass lies part-way (``lc1`` = 0.203 m) with an inertia of 0.0119 kg m^2 about it;
link 2 is a distributed link (``lc2`` = 0.12 m, 0.0035 kg m^2); its own rotor inertias and
friction; a 500 Hz loop. NCSMC drives it about the hanging position and the log is written
as a rig with the hanging zero writes it (``q1`` from straight down, read with ``--zero
down``). ``twolink identify`` runs once on it (module fixture; the base scenario knows only
the link lengths). Every command then runs on the fitted file with a tiny budget, and what it
reports is checked against an independent run of the fitted arm (``simulate`` on
``Scenario.load`` of the file): the command ran the fitted arm, not the paper's.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.cli import main
from twolink_gym.export import build_executable, build_shared, export_controller
from twolink_gym.export.loop import CControllerBank, run_in_loop, run_reference
from twolink_gym.identify.baseparams import INERTIAL, base_of_scenario
from twolink_gym.riglog import log_from_rollout, write_log
from twolink_gym.trajectories import FourierSeries

if shutil.which("cc") is None and os.environ.get("CI"):  # CI machines have cc
    raise RuntimeError("tests/test_identify_loop.py: no C compiler (cc) on PATH")
needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="needs the system C compiler")

TRUTH = tg.get_scenario("paper").replace(
    name="general_hanging",
    arm=tg.ArmParams(L1=0.30, L2=0.28, m1=1.05, lc1=0.2029, I1=0.0119, m2=0.5, lc2=0.12,
                     I2=0.0035),
    actuator={"rotor_inertia": (0.25, 0.24), "viscous": (0.3, 0.2), "coulomb": (1.2, 0.7)},
    timing={"control_period_us": 2000})
"""The rig (module docstring)."""

EXCITATION = FourierSeries(period=5.0, offset=(math.pi, 0.0), a1=(0.49, 0.21, 0.1),
                           b1=(0.0, 0.14, 0.07), a2=(0.56, 0.14, 0.14), b2=(0.07, 0.28, 0.0))
"""Three harmonics of 0.2 Hz about the hanging position (q1 = pi)."""

DURATION = 0.96
"""Seconds of every run of the commands (tiny budgets: the plumbing, not the results): 60 of
the residual env's decisions of 8 control steps at the log's 2 ms (an env's episode is
rounded up to whole decisions)."""


@dataclasses.dataclass(frozen=True)
class Fitted:
    path: Path  # DIR/scenario.toml
    scenario: tg.Scenario  # Scenario.load of it
    base: tg.Scenario  # what identify started from


@pytest.fixture(scope="module")
def fitted(tmp_path_factory) -> Fitted:
    """``twolink identify LOG --zero down --scenario BASE --out DIR --no-figures`` on a 6 s
    log of the rig."""
    root = tmp_path_factory.mktemp("loop")
    run = tg.simulate("ncsmc", scenario=TRUTH, trajectory=EXCITATION, duration=6.0, seed=0)
    assert not run.diverged
    log = log_from_rollout(run)
    down = np.array([math.pi, 0.0])  # the hanging zero: q1 from straight down
    write_log(root / "log.csv", dataclasses.replace(log, q=log.q - down,
                                                    q_des=log.q_des - down))
    base = root / "base.toml"  # what the owner knows: the lengths
    base.write_text('extends = "paper"\nname = "my_arm"\n\n[arm]\nL1 = 0.30\nL2 = 0.28\n')
    assert main(["identify", str(root / "log.csv"), "--zero", "down", "--scenario", str(base),
                 "--out", str(root / "my_rig"), "--no-figures"]) == 0
    path = root / "my_rig" / "scenario.toml"
    return Fitted(path=path, scenario=tg.Scenario.load(path), base=tg.Scenario.load(base))


def _simulate(fit: Fitted, controller: str = "ncsmc", seed: int = 0, **kw):
    return tg.simulate(controller, scenario=fit.scenario, seed=seed, duration=DURATION, **kw)


def test_identify_writes_the_fitted_general_arm(fitted):
    """The file holds a distributed arm at the log's period, closer to the rig than the base
    in every inertial base parameter."""
    arm = fitted.scenario.arm
    assert not arm.is_point_mass
    assert (arm.L1, arm.L2) == (0.30, 0.28)
    assert fitted.scenario.timing.control_period_us == 2000  # the log's, not the paper's 1250
    fit, base, truth = (base_of_scenario(s)[INERTIAL] for s in
                        (fitted.scenario, fitted.base, TRUTH))
    assert np.all(np.abs(fit - truth) < np.abs(base - truth)), (fit, base, truth)
    # the controllers assume the fitted arm ([model]); without the file they assume the paper's
    assert fitted.scenario.model == arm and fitted.scenario.controller_model == arm
    assert fitted.base.model is None
    # and the fitted arm is not the paper's: its NCSMC run differs from the paper arm's
    paper = fitted.scenario.replace(arm=tg.ArmParams())
    assert not np.array_equal(_simulate(fitted).metrics["rms_error"],
                              tg.simulate("ncsmc", scenario=paper, duration=DURATION)
                              .metrics["rms_error"])


def test_reproduce_on_the_fitted_arm(fitted, tmp_path):
    out = tmp_path / "rep"
    assert main(["reproduce", "--scenarios", str(fitted.path), "--duration", str(DURATION),
                 "--no-baselines", "--out", str(out)]) == 0
    tables = list(out.glob("metrics_*.json"))
    assert len(tables) == 1 and (out / "fig7_tracking.png").is_file()
    metrics = json.loads(tables[0].read_text())["metrics"]
    for ctrl in ("smc", "nsmc", "ncsmc"):
        want = _simulate(fitted, ctrl).metrics
        for key in ("rms_error", "tv_rate"):
            np.testing.assert_allclose(metrics[ctrl][key], want[key], rtol=1e-12, err_msg=ctrl)


def test_tune_on_the_fitted_arm(fitted, tmp_path):
    out = tmp_path / "tune"
    assert main(["tune", "--trials", "3", "--batch", "3", "--scenarios", str(fitted.path),
                 "--seeds", "1", "--holdout-seeds", "1", "--duration", str(DURATION),
                 "--no-figures", "--no-progress", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["counts"]["complete"] == 3
    best = tg.Gains.load(out / "best_gains.json")
    rows = {r["label"]: r for r in summary["rows"]}
    for label, gains in (("NCSMC, paper's gains", tg.Gains()), ("NCSMC, tuned", best)):
        want = _simulate(fitted, gains=gains).metrics  # study seed 0 of the fitted scenario
        got = rows[label]["study"]
        np.testing.assert_allclose(got["rms_error_per_world"], [want["rms_error"]], rtol=1e-12)
        np.testing.assert_allclose(got["tv_rate_per_world"], [want["tv_rate"]], rtol=1e-12)


TRAIN = ["--env", "residual", "--algo", "sac", "--steps", "300", "--seed", "3",
         "--n-envs", "2", "--no-progress", "--set", f"env_kwargs.duration={DURATION}",
         "--set", "train.eval_seeds=[1000,1001]", "--set", "train.eval_freq=200",
         "--set", "train.checkpoint_freq=200", "--set", "policy.net_arch=[16,16]",
         "--set", "model.learning_starts=100", "--set", "model.batch_size=32",
         "--set", "model.train_freq=16", "--set", "model.gradient_steps=4"]
"""A smoke run's settings (tests/test_agents.py's)."""


@pytest.fixture(scope="module")
def trained(fitted, tmp_path_factory) -> Path:
    """``twolink train --set env_kwargs.scenario="DIR/scenario.toml"``, 300 steps."""
    pytest.importorskip("stable_baselines3")
    out = tmp_path_factory.mktemp("train") / "run"
    assert main(["train", *TRAIN, "--set", f'env_kwargs.scenario="{fitted.path}"',
                 "--out", str(out)]) == 0
    return out


def test_train_on_the_fitted_arm(fitted, trained):
    """The agent trained on the fitted arm: its settings name the file, and the zero-output
    policy's validation at step 0 is NCSMC on the fitted arm's validation worlds."""
    settings = json.loads((trained / "best_model.json").read_text())
    assert settings["env_kwargs"]["scenario"] == str(fitted.path)
    summary = json.loads((trained / "summary.json").read_text())
    assert summary["timesteps"] >= 300
    runs = [_simulate(fitted, seed=s).metrics for s in (1000, 1001)]
    assert summary["baseline_validation"]["rms_error"] == np.mean(
        [m["rms_error"] for m in runs])
    assert summary["baseline_validation"]["tv_rate"] == np.mean([m["tv_rate"] for m in runs])


def test_evaluate_on_the_fitted_arm(fitted, trained, tmp_path):
    """The trained agent beside NCSMC and PD + gravity on held-out worlds of the fitted arm."""
    js = tmp_path / "summary.json"
    assert main(["evaluate", "--model", str(trained / "best_model.zip"), "--baseline", "pd",
                 "--scenario", str(fitted.path), "--seeds", "100,101", "--duration",
                 str(DURATION), "--no-figure", "--out", str(tmp_path / "eval"),
                 "--json", str(js)]) == 0
    pols = json.loads(js.read_text())["policies"]
    names = [p["name"] for p in pols]
    assert names[:2] == ["NCSMC (paper gains)", "PD (default gains)"], names
    assert names[2].startswith("SAC residual") and len(names) == 3
    for p, ctrl in zip(pols[:2], ("ncsmc", "pd"), strict=True):
        runs = [_simulate(fitted, ctrl, seed=s).metrics for s in (100, 101)]
        np.testing.assert_array_equal(p["rms_error"], np.mean([r["rms_error"] for r in runs], 0))
        np.testing.assert_array_equal(p["tv_rate"], np.mean([r["tv_rate"] for r in runs], 0))
    assert np.all(np.isfinite(pols[2]["rms_error"]))


@needs_cc
def test_export_on_the_fitted_arm(fitted, tmp_path):
    """``twolink export --controller ncsmc --scenario DIR/scenario.toml``: the C compiles
    strictly (-Wall -Wextra -Werror -pedantic), its example runs, and in the loop on the fitted
    arm its torque equals the kernel's NCSMC at every control step. The command's controller
    assumes the fitted arm (the file's ``[model]``): its C carries the fitted arm's constants
    and gives the same torques as a controller given that model explicitly; a controller given
    the paper's arm as its model (exported from Python) keeps it, in the C and in the loop."""
    out = tmp_path / "deploy"
    assert main(["export", "--controller", "ncsmc", "--scenario", str(fitted.path),
                 "--out", str(out)]) == 0
    prog = build_executable([out / "example.c", out / "twolink_controller.c"],
                            tmp_path / "example", include_dirs=[out], strict=True)
    run = subprocess.run([str(prog)], capture_output=True, text=True, check=False, timeout=60)
    assert run.returncode == 0 and run.stdout.strip().splitlines()[-1] == "ok", run.stderr
    fitted_a1 = repr(fitted.scenario.arm.dynamics_constants()[0])
    paper_a1 = repr(tg.ArmParams().dynamics_constants()[0])
    assert fitted_a1 in (out / "twolink_controller.c").read_text()
    paper = tg.make_controller("ncsmc", model=tg.ArmParams())
    ex = export_controller(paper, scenario=fitted.scenario, out=tmp_path / "deploy_paper")
    assert paper_a1 in ex.source.read_text() and fitted_a1 not in ex.source.read_text()
    libs = [build_shared([d / "twolink_controller.c"], tmp_path / f"lib{i}.so",
                         include_dirs=[d], strict=True)
            for i, d in enumerate((out, ex.folder))]
    scen = [fitted.scenario, fitted.scenario]
    bank = CControllerBank(libs)
    loop = run_in_loop(bank, scen, [0, 0], duration=2.0, init=bank.init)
    own = tg.make_controller("ncsmc", model=fitted.scenario.arm)
    ref = run_reference([own, paper], scen, [0, 0], duration=2.0)
    assert np.all(ref.status == 0) and np.all(loop.status == 0)
    assert np.all(loop.steps_done == 1000)  # 2 s at the log's 2 ms
    diff = np.abs(loop.tau - ref.tau).max()
    assert diff <= 1e-9, f"largest torque difference {diff:.3g} N m"
    np.testing.assert_array_equal(loop.q, ref.q)
    assert not np.array_equal(ref.tau[0], ref.tau[1])  # the two models give other torques
