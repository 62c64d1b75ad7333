"""A worker killed with SIGKILL mid-trial: no finished trial is lost, its running trials are
failed by the heartbeat and retried, and the study still ends with exactly N trials."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import optuna
from optuna.trial import TrialState

from tuning.cli import main as tune_main

N = 24
ARGS = ["--trials", str(N), "--seeds", "2", "--holdout-seeds", "2", "--duration", "4",
        "--batch", "4", "--heartbeat", "1", "--no-report", "--no-progress"]


def _trials(db):
    study = optuna.load_study(study_name="ncsmc-single", storage=f"sqlite:///{db}")
    return study.get_trials(deepcopy=True)


# The victim is `twolink tune` whose third batch takes a minute (a long simulation), so that
# the test always finds finished trials AND running ones to kill it among: without it the 24
# short trials can all finish between two polls (seen on a fast, idle CI machine: 1.1 s). It
# says when it is in that batch (the file `sleeping`), and the test kills it only then: a
# snapshot of the study read while the second batch runs can be out of date by the time the
# signal lands, the victim then between two batches with no trial running (a worker asks a
# batch in memory and writes each trial as it is asked, tuning.mirror; seen once in 13 runs).
VICTIM = """
import pathlib, sys, time
from tuning import objective
score, calls = objective.Objective.score, []
def slow(self, gains):
    calls.append(1)
    if len(calls) >= 3:
        pathlib.Path(sys.argv[sys.argv.index("--out") + 1], "sleeping").touch()
        time.sleep(60)
    return score(self, gains)
objective.Objective.score = slow
from tuning.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_sigkill_mid_trial_loses_nothing_and_the_study_goes_on(tmp_path):
    out = tmp_path / "run"
    db = out / "study.db"
    victim = subprocess.Popen([sys.executable, "-c", VICTIM, "--out", str(out), *ARGS],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while True:  # kill it once it has finished trials AND trials running
            assert victim.poll() is None, victim.stderr.read().decode()
            assert time.monotonic() < deadline, "the worker never had a batch running"
            if db.exists():
                try:
                    states = [t.state for t in _trials(db)]
                except (KeyError, optuna.exceptions.StorageInternalError):
                    states = []  # the study is still being created
                if states.count(TrialState.COMPLETE) >= 4 and TrialState.RUNNING in states \
                        and (out / "sleeping").exists():
                    victim.send_signal(signal.SIGKILL)
                    break
            time.sleep(0.02)
    finally:
        if victim.poll() is None:
            os.kill(victim.pid, signal.SIGKILL)
        victim.wait(timeout=30)
        victim.stderr.close()
    assert victim.returncode == -signal.SIGKILL
    at_kill = {t.number: t for t in _trials(db)}
    done_before = {n: (t.params, t.values) for n, t in at_kill.items()
                   if t.state == TrialState.COMPLETE}
    running = [n for n, t in at_kill.items() if t.state == TrialState.RUNNING]
    assert running and done_before

    assert tune_main(["--out", str(out), *ARGS]) == 0  # the same command, rerun

    after = {t.number: t for t in _trials(db)}
    complete = [t for t in after.values() if t.state == TrialState.COMPLETE]
    assert len(complete) == N  # exactly N finished trials in all
    assert not [t for t in after.values() if t.state in (TrialState.RUNNING,
                                                        TrialState.WAITING)]
    for n, (params, values) in done_before.items():  # no finished trial lost or changed
        assert after[n].state == TrialState.COMPLETE
        assert (after[n].params, after[n].values) == (params, values)
    for n in running:  # each running trial failed by the heartbeat, retried once, completed
        assert after[n].state == TrialState.FAIL
        retries = [t for t in complete if t.system_attrs.get("failed_trial") == n]
        assert len(retries) == 1
        # the same parameters (a trial killed while being asked may have had only some)
        assert all(retries[0].params[k] == v for k, v in at_kill[n].params.items())
    assert len({t.number for t in complete}) == N
