"""A real PostgreSQL server on loopback, several worker processes on one study.

The fixture starts Debian's PostgreSQL (``pg_config --bindir`` or /usr/lib/postgresql/*/bin)
with its data in a temporary folder, on 127.0.0.1 and a free port, and stops it at the end.
As root (CI) the server runs as the ``postgres`` system user, since initdb refuses root. In
CI (``CI`` set) a server that cannot be started fails the test; elsewhere the test is skipped
only when no PostgreSQL is installed.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import optuna
import psycopg
import pytest
from optuna.trial import TrialState

import tuning.objective
from tuning.study import SCORE_ATTR
from twolink_gym.cli import main as twolink_main

IN_CI = os.environ.get("CI", "").lower() not in ("", "0", "false", "no")


def _bindir() -> Path | None:
    cands = []
    if shutil.which("pg_config"):
        out = subprocess.run(["pg_config", "--bindir"], capture_output=True, text=True,
                             timeout=30)
        cands.append(out.stdout.strip())
    cands += sorted(glob.glob("/usr/lib/postgresql/*/bin"), reverse=True)
    for c in cands:
        if c and (Path(c) / "initdb").exists() and (Path(c) / "pg_ctl").exists():
            return Path(c)
    if shutil.which("initdb") and shutil.which("pg_ctl"):
        return Path(shutil.which("initdb")).resolve().parent
    return None


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def postgres_url():
    bindir = _bindir()
    if bindir is None:
        if IN_CI:
            pytest.fail("PostgreSQL is not installed (.ci/run installs Debian's postgresql)")
        pytest.skip("PostgreSQL is not installed (no pg_config, initdb or pg_ctl)")
    root = os.geteuid() == 0
    as_user = ["runuser", "-u", "postgres", "--"] if root else []
    # not under pytest's tmp folder: that is private to root, and the server runs as postgres
    top = Path(tempfile.mkdtemp(prefix="twolink-pg-"))
    data = top / "data"
    if root:
        shutil.chown(top, "postgres", "postgres")
    port = _free_port()

    def run(*cmd: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run([*as_user, *cmd], capture_output=True, text=True,
                              timeout=timeout)

    r = run(str(bindir / "initdb"), "-D", str(data), "-A", "trust", "-U", "postgres")
    if r.returncode != 0:
        shutil.rmtree(top, ignore_errors=True)
        pytest.fail(f"initdb failed:\n{r.stdout}\n{r.stderr}")
    r = run(str(bindir / "pg_ctl"), "-D", str(data), "-l", str(data / "server.log"), "-w",
            "-t", "60", "-o", f"-p {port} -k {data} -c listen_addresses=127.0.0.1", "start",
            timeout=90)
    if r.returncode != 0:
        log = (data / "server.log").read_text() if (data / "server.log").exists() else ""
        shutil.rmtree(top, ignore_errors=True)
        pytest.fail(f"pg_ctl start failed:\n{r.stdout}\n{r.stderr}\n{log}")
    try:
        with psycopg.connect(f"host=127.0.0.1 port={port} user=postgres dbname=postgres",
                             autocommit=True, connect_timeout=30) as con:
            con.execute("CREATE DATABASE optuna_test")
        yield f"postgresql://postgres@127.0.0.1:{port}/optuna_test"
    finally:
        run(str(bindir / "pg_ctl"), "-D", str(data), "-m", "fast", "-w", "-t", "60", "stop",
            timeout=90)
        shutil.rmtree(top, ignore_errors=True)


def test_workers_share_one_postgresql_study(postgres_url, tmp_path, monkeypatch):
    n = 60
    out = tmp_path / "pg"
    args = ["tune", "--storage", postgres_url, "--study-name", "pg-test", "--out", str(out),
            "--trials", str(n), "--workers", "3", "--seeds", "2", "--holdout-seeds", "2",
            "--duration", "10", "--batch", "2", "--no-figures", "--no-progress"]
    # This process's worker (worker 0) takes at least 0.5 s per batch, as on a slow machine:
    # the fast kernel and storage would otherwise let it finish most of the 60 trials before
    # the two worker processes have started (imports, the compiled kernel's cache), and the
    # study would hardly be shared.
    score = tuning.objective.Objective.score

    def slow_score(self, gains):
        t1 = time.monotonic()
        try:
            return score(self, gains)
        finally:
            time.sleep(max(0.0, 0.5 - (time.monotonic() - t1)))

    monkeypatch.setattr(tuning.objective.Objective, "score", slow_score)
    t0 = time.monotonic()
    assert twolink_main(args) == 0
    # the storage URL is read as postgresql+psycopg (psycopg 3, the `tuning` extra)
    url = postgres_url.replace("postgresql://", "postgresql+psycopg://")
    study = optuna.load_study(study_name="pg-test", storage=url)
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert len(complete) == n  # the study equals the trial count asked for
    assert len({t.number for t in trials}) == len(trials)  # every trial there exactly once
    assert len({t._trial_id for t in trials}) == len(trials)
    assert sorted(t.number for t in complete) == sorted({t.number for t in complete})
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    # the only non-complete trials allowed are surplus ones of a race between workers
    assert all(t.user_attrs.get("tuning:surplus") for t in trials
               if t.state == TrialState.FAIL)
    workers = Counter(t.user_attrs[SCORE_ATTR]["worker"] for t in complete)
    print(f"trials per worker: {dict(workers)}; surplus: {len(trials) - n}")
    assert len(workers) >= 2, f"only {dict(workers)} worked in {time.monotonic() - t0:.0f} s"
    assert sum(workers.values()) == n
    # rerunning the same command on the finished study adds nothing
    assert twolink_main([*args, "--workers", "1", "--no-report"]) == 0
    assert len(optuna.load_study(study_name="pg-test", storage=url).get_trials()) == len(trials)
    assert (out / "summary.md").exists() and (out / "best_gains.json").exists()


def test_two_machines_start_the_same_command_at_once(postgres_url, tmp_path):
    """The multi-machine recipe: the same `twolink tune` on every machine (here two processes
    started together on a new study, each with its own --seed and --out)."""
    cmd = [sys.executable, "-m", "tuning.cli", "--storage", postgres_url, "--study-name",
           "race", "--trials", "30", "--seeds", "2", "--holdout-seeds", "2", "--duration",
           "4", "--batch", "2", "--no-progress", "--no-report"]
    procs = [subprocess.Popen([*cmd, "--out", str(tmp_path / f"m{i}"), "--seed", str(i)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    errs = [p.communicate(timeout=300)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errs
    url = postgres_url.replace("postgresql://", "postgresql+psycopg://")
    trials = optuna.load_study(study_name="race", storage=url).get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    assert len(complete) == 30
    assert all(t.user_attrs.get("tuning:surplus") for t in trials if t.state == TrialState.FAIL)
    # the study was set up once: one queued default-gains trial, one set of settings
    assert len([t for t in trials if t.user_attrs.get("tuning:enqueued")]) == 1
