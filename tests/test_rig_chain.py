"""The chain in one test: identify a rig from a log, tune NCSMC on the fitted scenario, export,
run ``twolink_run`` against ``twolink rig serve`` of the TRUE rig in real time for 10 s,
identify again from the runner's log: the parameters agree.

The true rig is the paper's arm with actuators of its own (rotor inertia, viscous and Coulomb
friction per joint). Its first log is a simulated run of the excitation (as
``twolink simulate --log`` writes it); the second is the real-time runner's own log, ``t``
from its clock, the torque it sent (applied by the rig from the first plant tick after it
arrived: tens of microseconds to one 250 us tick late) and the angles the law read. The
stated tolerance: the inertia-bearing base parameters (inertia_11, inertia_22, moment_1,
moment_2) of both fits within 10 % of the truth, so within 20 % of each other. Friction is
printed, not asserted: from the real-time log (cut by the host's pauses into segments of a
few seconds, with NCSMC's torque switching at the control rate and applied up to a plant
tick late) the viscous and Coulomb terms of joint 1 trade off against each other
(benchmarks/RUNNER.md gives the figures).

This is the one real-time run of the suite (10 s). It shares a 2-core virtual machine whose
host takes a vCPU away for about 100 ms at a time when the machine is busy (measured:
benchmarks/RUNNER.md): the emulator and the runner ask for SCHED_FIFO (``--rt 70`` below
the runner's 80), the runner's watchdog is widened to 200 periods (250 ms) so that such a
pause of the emulator is not taken for a dead sensor (the emulator shifts its clock over its
own pauses rather than run the plant through them unattended), and the true rig's speed stop
is raised to 30 rad/s so that the emulator does not end the run on a pause the runner rode
through.
"""

from __future__ import annotations

import json
import math
import os
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from cc_util import require_compiler
from rig_process import env, rig_command

import twolink_gym as tg
from twolink_gym.cli import main
from twolink_gym.identify.baseparams import BASE_NAMES, base_of_scenario
from twolink_gym.identify.design import write_design
from twolink_gym.riglog import log_from_rollout, write_log
from twolink_gym.trajectories import FourierSeries

pytest.importorskip("optuna")
require_compiler()

TRUE_TOML = """\
extends = "paper"
name = "true_rig"

[actuator]
rotor_inertia = [0.25, 0.2]
viscous = [0.35, 0.25]
coulomb = [1.2, 0.8]

[limits]
max_speed = 30.0
"""
TRUE = {"viscous_1": 0.35, "viscous_2": 0.25, "coulomb_1": 1.2, "coulomb_2": 0.8}
EXCITATION = FourierSeries(period=5.0, offset=(math.pi / 2, 0.0), a1=(0.5, 0.2, 0.1),
                           b1=(0.0, 0.15, 0.07), a2=(0.5, 0.15, 0.1), b2=(0.07, 0.25, 0.0))


def _fit(path: Path) -> dict[str, float]:
    return {p["name"]: float(p["value"]) for p in json.loads(path.read_text())["base_parameters"]}


def test_identify_tune_export_run_identify(tmp_path: Path) -> None:
    os.chdir(tmp_path)
    Path("true.toml").write_text(TRUE_TOML)
    truth = tg.Scenario.load("true.toml")
    write_design("exc.csv", EXCITATION, 10.0)
    run0 = tg.simulate("ncsmc", scenario=truth, trajectory=EXCITATION, duration=12.0)
    assert not run0.diverged
    write_log("log0.csv", log_from_rollout(run0))
    assert main(["identify", "log0.csv", "--out", "fit0", "--no-figures"]) == 0
    assert main(["tune", "--trials", "4", "--batch", "4", "--scenarios", "fit0/scenario.toml",
                 "--seeds", "1", "--holdout-seeds", "1", "--duration", "2", "--no-figures",
                 "--no-progress", "--out", "tune"]) == 0
    assert main(["export", "--controller", "ncsmc", "--gains", "tune/best_gains.json",
                 "--scenario", "fit0/scenario.toml", "--trajectory", "exc.csv", "--out",
                 "deploy"]) == 0
    subprocess.run(["make", "-C", "deploy"], check=True, capture_output=True)
    rig = subprocess.Popen(rig_command("serve", "--port", "0", "--scenario", "true.toml",
                                       "--trajectory", "exc.csv", "--rt", "70", "--log",
                                       "rig.csv"), stdout=subprocess.PIPE, text=True,
                           env=env())
    assert rig.stdout is not None
    port = re.search(r":(\d+) ", rig.stdout.readline())
    assert port is not None
    res = subprocess.run(["deploy/twolink_run", "--rig", f"udp://127.0.0.1:{port.group(1)}",
                          "--duration", "10", "--log", "run.csv", "--stats", "stats.json",
                          "--watchdog", "200"], capture_output=True, text=True, timeout=60,
                         check=False)
    out, _ = rig.communicate(timeout=60)
    print(res.stderr, out)
    assert res.returncode == 0, res.stderr + out
    stats = json.loads(Path("stats.json").read_text())
    print({k: stats[k] for k in ("latency_us", "overruns", "periods_skipped", "samples_lost",
                                 "sched_fifo")})
    assert main(["identify", "run.csv", "--out", "fit1", "--no-figures"]) == 0
    f0, f1 = _fit(Path("fit0/fit.json")), _fit(Path("fit1/fit.json"))
    base_truth = dict(zip(BASE_NAMES, base_of_scenario(truth), strict=True))
    print({n: (round(f0[n], 4), round(f1[n], 4), TRUE.get(n, round(float(base_truth[n]), 4)))
           for n in f0})
    for name in ("inertia_11", "inertia_22", "moment_1", "moment_2"):
        want = float(base_truth[name])
        for f in (f0, f1):
            assert abs(f[name] - want) <= 0.10 * abs(want), (name, f[name], want)
    assert np.isfinite(list(f1.values())).all()
