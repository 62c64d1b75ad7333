"""Faults during a study and during its report (crash safety).

Injected faults, each in its own test:

- ``sim-raises-for-one-trial``: the simulation (``twolink_gym.evaluate`` as the objective calls
  it) raises a RuntimeError for one trial's gains: that trial is FAILED with its reason, the
  other trials of its batch are still scored, and the study ends with N finished trials;
- ``nan-metric-for-one-trial``: the simulation returns NaN metrics for one trial without
  flagging the run as lost: FAILED with its reason, never told to the sampler as a value;
- ``nan-score-for-one-trial``: the objective's score itself is NaN for one trial: the same;
- ``sim-always-raises``: every simulation raises (a systematic error): the worker stops after
  ``MAX_ERRORS`` failed trials in a row with one line on stderr and exit code 1, and leaves
  no trial RUNNING;
- ``ctrl-c-mid-batch``: KeyboardInterrupt during a batch: the batch's trials are failed, the
  finished ones kept, and the same command then completes the study;
- ``gains-writer-fails``, ``figure-writer-fails``: a report writer raises half-way through
  writing: the previous ``best_gains.json`` / ``history.png`` are intact and no temporary file
  is left.

A worker killed with SIGKILL mid-trial (no finished trial lost, the study goes on) is
tests/test_tuning_kill.py.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import optuna
import pytest
from matplotlib.figure import Figure
from optuna.trial import TrialState

import tuning.objective
import tuning.study
from tuning.cli import main as tune_main
from tuning.report import write_report
from tuning.study import (
    FAIL_REASON_ATTR,
    MAX_ERRORS,
    SETTINGS_ATTR,
    StudySettings,
    TimedSampler,
)
from twolink_gym import Gains

N = 8
ARGS = ["--trials", str(N), "--seeds", "2", "--holdout-seeds", "2", "--duration", "2",
        "--batch", "4", "--no-progress"]


def _study(out: Path, name: str = "ncsmc-single") -> optuna.Study:
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


def _by_state(study: optuna.Study) -> dict[TrialState, list[optuna.trial.FrozenTrial]]:
    out: dict[TrialState, list] = {}
    for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number):
        out.setdefault(t.state, []).append(t)
    return out


class Poison:
    """Wraps ``twolink_gym.evaluate`` as the objective sees it: the first gain set of the
    second batch of the study (the poisoned one) gets ``effect`` whenever it is simulated."""

    def __init__(self, effect: str) -> None:
        self.effect = effect
        self.real = tuning.objective.tg.evaluate
        self.calls = 0
        self.poison = None

    def __call__(self, controller, gains, scenario, **kw):
        gains = list(gains)
        if controller == "ncsmc" and len(gains) > 1 or self.poison is not None:
            self.calls += 1
        if self.poison is None and self.calls == 3:  # batch 2, scenario 1 (2 per batch)
            self.poison = gains[0]
        hit = [i for i, g in enumerate(gains) if g == self.poison]
        if hit and self.effect == "raise":
            raise RuntimeError("injected fault in the simulation")
        r = self.real(controller, gains, scenario, **kw)
        if hit and self.effect == "nan":
            for k in r.metrics:
                r.metrics[k] = np.array(r.metrics[k], dtype=float)
                r.metrics[k][hit] = np.nan
        return r


@pytest.fixture
def told(monkeypatch):
    """Everything the sampler is told: (trial number, state, values)."""
    seen: list[tuple[int, TrialState, list[float] | None]] = []
    real = TimedSampler.after_trial

    def spy(self, study, trial, state, values):
        seen.append((trial.number, state, values))
        return real(self, study, trial, state, values)

    monkeypatch.setattr(TimedSampler, "after_trial", spy)
    return seen


def _check_one_failed(out: Path, told: list, reason: str) -> None:
    study = _study(out)
    states = _by_state(study)
    assert len(states[TrialState.COMPLETE]) == N  # the study went on to N finished trials
    [bad] = states[TrialState.FAIL]
    assert set(states) == {TrialState.COMPLETE, TrialState.FAIL}
    assert reason in bad.user_attrs[FAIL_REASON_ATTR]
    assert bad.values is None and bad.params  # it has its parameters, and no value
    for t in states[TrialState.COMPLETE]:
        assert all(math.isfinite(v) for v in t.values)
    # the sampler was told the failure as a failure, and every value it saw is finite
    assert (bad.number, TrialState.FAIL, None) in told
    assert all(v is None or all(math.isfinite(x) for x in v) for _, _, v in told)
    # the poisoned trial's batch mates were scored (the batch was re-run one by one)
    batch_mates = [t for t in states[TrialState.COMPLETE] if abs(t.number - bad.number) < 4]
    assert batch_mates
    # the report says so
    rows = (out / "trials.csv").read_text().splitlines()
    assert rows[0].split(",")[8] == "fail_reason"
    assert sum(reason in r for r in rows) == 1
    assert f"{N} complete, 1 failed (1 by a simulation error or a NaN score, see fail_reason " \
        "in trials.csv; the others stale, retried: 0)" in (out / "summary.md").read_text()


def test_a_trial_whose_simulation_raises_fails_and_the_study_goes_on(tmp_path, monkeypatch,
                                                                   told, capsys):
    poison = Poison("raise")
    monkeypatch.setattr(tuning.objective.tg, "evaluate", poison)
    out = tmp_path / "run"
    assert tune_main(["--out", str(out), *ARGS, "--no-figures"]) == 0
    assert poison.poison is not None
    _check_one_failed(out, told, "RuntimeError: injected fault in the simulation")
    assert "warning: 1 trial(s) of the study failed with an error" in capsys.readouterr().err


def test_a_trial_with_unflagged_nan_metrics_fails_and_is_never_told_as_a_value(
        tmp_path, monkeypatch, told):
    poison = Poison("nan")
    monkeypatch.setattr(tuning.objective.tg, "evaluate", poison)
    out = tmp_path / "run"
    assert tune_main(["--out", str(out), *ARGS, "--no-figures"]) == 0
    _check_one_failed(out, told, "non-finite metrics on worlds ['paper#0'")


def test_a_nan_score_fails_the_trial(tmp_path, monkeypatch, told):
    real = tuning.objective.Objective.score
    state = {"n": 0}

    def score(self, gains):
        scores = real(self, gains)
        state["n"] += 1
        if state["n"] == 2 and len(scores) > 1:  # the second trial of the second batch
            scores[1].values = (math.nan,)
        return scores

    monkeypatch.setattr(tuning.objective.Objective, "score", score)
    out = tmp_path / "run"
    assert tune_main(["--out", str(out), *ARGS, "--no-report"]) == 0
    states = _by_state(_study(out))
    assert len(states[TrialState.COMPLETE]) == N
    [bad] = states[TrialState.FAIL]
    assert bad.user_attrs[FAIL_REASON_ATTR] == "non-finite objective value(s) [nan]"
    assert (bad.number, TrialState.FAIL, None) in told


def test_a_systematic_simulation_error_stops_the_study_with_one_line(tmp_path, monkeypatch,
                                                                    capsys):
    real = tuning.objective.tg.evaluate

    def broken(controller, gains, scenario, **kw):
        if controller == "ncsmc":  # the study's references (NCSMC): fine; PD: broken
            return real(controller, gains, scenario, **kw)
        raise RuntimeError("the kernel is broken")

    monkeypatch.setattr(tuning.objective.tg, "evaluate", broken)
    out = tmp_path / "run"
    assert tune_main(["--out", str(out), *ARGS, "--controller", "pd"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "Traceback" not in "\n".join(err)
    assert err[-1].startswith("twolink tune: error: 12 trials in a row failed (max_errors = "
                              f"{MAX_ERRORS}); the last, trial 11: RuntimeError: the kernel")
    states = _by_state(_study(out, "pd-single"))
    assert set(states) == {TrialState.FAIL}
    assert len(states[TrialState.FAIL]) == 12  # 3 batches of 4: the worker stops at >= 10
    assert all("the kernel is broken" in t.user_attrs[FAIL_REASON_ATTR]
               for t in states[TrialState.FAIL])


def test_ctrl_c_mid_batch_keeps_finished_trials_and_the_rerun_completes(tmp_path,
                                                                        monkeypatch):
    real = tuning.objective.Objective.score
    state = {"n": 0}

    def score(self, gains):
        state["n"] += 1
        if state["n"] == 2:
            raise KeyboardInterrupt
        return real(self, gains)

    monkeypatch.setattr(tuning.objective.Objective, "score", score)
    out = tmp_path / "run"
    with pytest.raises(KeyboardInterrupt):
        tune_main(["--out", str(out), *ARGS, "--no-report"])
    states = _by_state(_study(out))
    first = {t.number: (t.params, t.values) for t in states[TrialState.COMPLETE]}
    assert len(first) == 4 and len(states[TrialState.FAIL]) == 4  # no trial left RUNNING
    assert set(states) == {TrialState.COMPLETE, TrialState.FAIL}
    assert not any(FAIL_REASON_ATTR in t.user_attrs for t in states[TrialState.FAIL])

    monkeypatch.setattr(tuning.objective.Objective, "score", real)
    assert tune_main(["--out", str(out), *ARGS, "--no-report"]) == 0
    done = _by_state(_study(out))[TrialState.COMPLETE]
    assert len(done) == N
    assert {t.number: (t.params, t.values) for t in done if t.number in first} == first


# -- a report writer that fails half-way ----------------------------------------------------

@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """A finished study with its report (figures included)."""
    out = tmp_path_factory.mktemp("reported")
    assert tune_main(["--out", str(out), *ARGS]) == 0
    return out


def _rewrite_report(out: Path) -> None:
    study = _study(out)
    settings = StudySettings.from_dict(study.user_attrs[SETTINGS_ATTR])
    write_report(study, settings, out, log=None)


def _temporaries(out: Path) -> list[Path]:
    return [p for p in out.rglob("*") if ".tmp-" in p.name]


def test_a_gains_writer_failing_half_way_leaves_the_old_best_gains(reported, monkeypatch):
    old = (reported / "best_gains.json").read_bytes()
    assert Gains.load(reported / "best_gains.json")  # a whole, valid file to begin with

    def half_then_fail(self, path):
        Path(path).write_text('{"k1": 5')  # half a file, then the disk is full
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Gains, "save", half_then_fail)
    with pytest.raises(OSError, match="No space left"):
        _rewrite_report(reported)
    assert (reported / "best_gains.json").read_bytes() == old
    assert _temporaries(reported) == []


def test_a_figure_writer_failing_half_way_leaves_the_old_figure(reported, monkeypatch):
    old = {p.name: p.read_bytes() for p in reported.glob("*.png")}
    assert "history.png" in old
    old_csv = (reported / "trials.csv").read_bytes()

    def half_then_fail(self, fname, **kw):
        Path(fname).write_bytes(b"\x89PNG\r\n\x1a\n half")
        raise RuntimeError("renderer crashed")

    monkeypatch.setattr(Figure, "savefig", half_then_fail)
    with pytest.raises(RuntimeError, match="renderer crashed"):
        _rewrite_report(reported)
    assert {p.name: p.read_bytes() for p in reported.glob("*.png")} == old
    assert (reported / "trials.csv").read_bytes() == old_csv  # rewritten whole, same study
    assert _temporaries(reported) == []
