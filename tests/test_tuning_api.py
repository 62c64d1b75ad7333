"""The library API of tuning: `tuning.tune` -> `TuneResult`, `tuning.compare`, the workers,
and `twolink tune` as a thin wrapper around them.

The studies are tiny (0.5 s runs on the `paper` world and one `uncertain` draw, a few
trials): what is checked is the machinery, not the quality of the gains.
"""

from __future__ import annotations

import json
import subprocess
import sys

import optuna
import pytest

import tuning.cli
import tuning.objective
from tuning import (
    Ensemble,
    ObjectiveConfig,
    StudySettings,
    TrialsFailing,
    TuneResult,
    builtin_space,
    compare_controllers,
    tune,
)
from tuning.report import ReportResult
from tuning.storage import StorageSpec
from tuning.study import SCORE_ATTR
from tuning.workers import WorkerSpec, run_spec
from twolink_gym import Gains, PDGains
from twolink_gym.cli import main as twolink_main
from twolink_gym.commands import CommandFailed

ENS = Ensemble(n_seeds=1, holdout_seeds=1, duration=0.5)
TINY = ["--seeds", "1", "--holdout-seeds", "1", "--duration", "0.5", "--batch", "3",
        "--no-progress"]


def _bits(study: optuna.Study) -> list[tuple]:
    """Every trial's state, parameters and values, floats as their exact bits (hex)."""
    return [(t.number, t.state.name, {k: float(v).hex() for k, v in t.params.items()},
             [float(v).hex() for v in t.values or []],
             json.dumps(t.user_attrs[SCORE_ATTR] | {"worker": None}, sort_keys=True))
            for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)]


def test_tune_returns_what_it_wrote(tmp_path):
    out = tmp_path / "run"
    lines: list[str] = []
    r = tune(controller="ncsmc", ensemble=ENS, trials=5, batch=3, out=out, figures=False,
             log=lines.append)
    assert isinstance(r, TuneResult) and isinstance(r.report, ReportResult)
    assert r.study_name == "ncsmc-single" and r.out == out
    assert r.storage == f"sqlite:///{out.resolve() / 'study.db'}"
    complete = [t for t in r.study.get_trials() if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(complete) == 5 == r.complete == r.new and r.errors == 0
    assert r.failed_workers == () and r.timing.told == 5
    # the best gains are the gains file's, and the chosen trial's of the report
    assert isinstance(r.best_gains, Gains)
    assert r.best_gains == Gains.load(out / "best_gains.json")
    assert r.report.chosen is not None and r.report.chosen.trial == r.best_trial
    assert r.pareto_gains == {r.best_trial: r.best_gains}
    summary = json.loads((out / "summary.json").read_text())
    assert summary["chosen_trial"] == r.best_trial
    assert [x["label"] for x in summary["rows"]] == [row.label for row in r.rows]
    assert r.holdout["NCSMC, paper's gains"] == 2.0  # the paper's gains score 1 + w
    assert r.report.markdown == (out / "summary.md").read_text()
    assert set(r.files) >= {out / "best_gains.json", out / "summary.md", out / "trials.csv"}
    assert not list(out.glob("*.png"))  # figures=False
    assert lines[0].startswith(f"new study 'ncsmc-single' in {r.storage}: 0 of 5 trials "
                               "finished; ncsmc, single-objective, 2 worlds")
    assert lines[1] == f"watch it live: optuna-dashboard {r.storage}"
    assert lines[2].startswith("study 'ncsmc-single': 5 trials finished (5 new, 5 by this "
                               "process, in ")
    # resuming: a finished study adds none, and says it is resuming
    again = tune(controller="ncsmc", ensemble=ENS, trials=5, batch=3, out=out, report=False,
                 log=lines.append)
    assert again.new == 0 and again.report is None and again.files == ()
    assert again.best_gains == r.best_gains
    assert lines[3].startswith("resuming study 'ncsmc-single'")


def test_same_seed_same_result_bit_for_bit(tmp_path):
    results = [tune(controller="pd", ensemble=ENS, trials=6, batch=3, seed=seed,
                    out=tmp_path / f"r{k}", figures=False, log=None)
               for k, seed in enumerate((5, 5, 6))]
    a, b, c = results
    assert _bits(a.study) == _bits(b.study)
    assert isinstance(a.best_gains, PDGains) and a.best_gains == b.best_gains
    assert a.holdout == b.holdout
    for name in ("best_gains.json", "trials.csv"):
        assert (tmp_path / "r0" / name).read_bytes() == (tmp_path / "r1" / name).read_bytes()
    assert _bits(c.study) != _bits(a.study)  # another seed: another study


def test_multi_objective_result_holds_the_pareto_gains(tmp_path):
    r = tune(StudySettings(space=builtin_space("pd"), ensemble=ENS,
                           objective=ObjectiveConfig(kind="multi")),
             trials=6, batch=3, out=tmp_path, figures=False, log=None)
    assert r.study_name == "pd-multi" and len(r.study.directions) == 2
    members = sorted(p.name for p in (tmp_path / "pareto").glob("*.json"))
    assert members == [f"trial_{n:04d}.json" for n in sorted(r.pareto_gains)]
    assert r.best_trial in r.pareto_gains and r.best_gains == r.pareto_gains[r.best_trial]
    assert r.best_gains == PDGains.load(tmp_path / "best_gains.json")


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"trials": 0}, "trials must be an integer >= 1, got 0"),
    ({"workers": True}, "workers must be an integer >= 1, got True"),
    ({"sampler": "grid"}, "sampler must be one of"),
    ({"controller": "passive"}, "controller must be one of"),
    ({"settings": StudySettings(space=builtin_space("pd")), "controller": "pd"},
     "give either settings or controller, not both"),
])
def test_bad_arguments_raise_value_error_before_any_trial(tmp_path, kwargs, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(")):
        tune(out=tmp_path / "o", log=None, **kwargs)
    assert not (tmp_path / "o" / "study.db").exists()


def test_trials_failing_is_a_command_failure():
    assert issubclass(TrialsFailing, CommandFailed) and issubclass(TrialsFailing, RuntimeError)


def test_compare_runs_each_study_through_tune(tmp_path, monkeypatch):
    def no_argv(argv):  # compare_controllers() must not go through the command line
        raise AssertionError(f"tuning.cli.main called with {argv}")

    monkeypatch.setattr(tuning.cli, "main", no_argv)
    out = tmp_path / "cmp"
    r = compare_controllers(out, trials=3, controllers=("smc", "pd"), multi=False, ensemble=ENS,
                            batch=3, figures=False)
    assert set(r.studies) == {"smc", "pd"}
    assert all(isinstance(s, TuneResult) and s.complete == 3 for s in r.studies.values())
    assert [row.label for row in r.rows] == ["NCSMC, paper's gains", "SMC, tuned",
                                             "PD + gravity, tuned"]
    for row in r.rows[1:]:  # each study's chosen gains
        assert row.gains == r.studies[row.controller].best_gains
        assert row.trial == r.studies[row.controller].best_trial
    data = json.loads((out / "tuned_vs_tuned.json").read_text())
    assert data["commands"] == list(r.commands)
    assert r.commands[1] == (f"twolink tune --controller pd --trials 3 --out {out / 'pd'} "
                             "--seeds 1 --holdout-seeds 1 --duration 0.5 --batch 3 "
                             "--no-figures")
    assert r.markdown == (out / "tuned_vs_tuned.md").read_text()
    assert (out / "README.md") in r.files


def test_recorded_compare_command_gives_the_same_study(tmp_path):
    """The command compare_controllers() records for a study is that study: run through
    `twolink tune` (a resume), it is accepted as the same settings and adds no trial."""
    out = tmp_path / "cmp"
    r = compare_controllers(out, trials=2, controllers=("pd",), multi=False, ensemble=ENS, batch=2,
                figures=False, log=lambda _line: None)
    argv = r.commands[0].split()[2:]
    assert tuning.cli.main([*argv, "--no-report", "--no-progress"]) == 0
    assert len(optuna.load_study(study_name="pd-single",
                                 storage=f"sqlite:///{out / 'pd' / 'study.db'}").trials) == 2


def test_a_worker_spec_joins_the_study_through_the_library(tmp_path):
    out = tmp_path / "w"
    first = tune(controller="ncsmc", ensemble=ENS, trials=2, batch=2, out=out, report=False,
                 log=None)
    settings = first.settings
    spec = WorkerSpec(storage_url=first.storage, storage_journal=None,
                      study_name=first.study_name, settings=settings.to_dict(), trials=5,
                      batch=3, seed=0, sampler="tpe", heartbeat=10, max_retry=3, threads=1)
    seen: list[int] = []
    result = run_spec(spec, 1, on_batch=seen.append)
    assert result["worker"] == 1 and result["trials_told"] == 3 and seen[-1] == 5
    study = optuna.load_study(study_name=first.study_name, storage=first.storage)
    assert len([t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]) == 5
    assert StorageSpec(url=first.storage).display == first.storage


def test_twolink_tune_is_the_same_study_and_exit_codes(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cli"
    assert twolink_main(["tune", "--trials", "3", "--out", str(out), *TINY,
                         "--no-figures"]) == 0
    captured = capsys.readouterr()
    assert "watch it live: optuna-dashboard sqlite:///" in captured.err
    assert "# NCSMC tuned: study `ncsmc-single`" in captured.out  # the report, on stdout
    assert "wrote " in captured.out
    r = tune(controller="ncsmc", ensemble=ENS, trials=3, batch=3, out=out, report=False,
             log=None)  # the same study: resumed, nothing added
    assert r.new == 0 and r.best_gains == Gains.load(out / "best_gains.json")
    assert twolink_main(["tune", "--trials", "0", "--out", str(out)]) == 2
    assert "--trials: must be an integer >= 1, got 0" in capsys.readouterr().err
    assert twolink_main(["tune", "--trials", "4", "--out", str(out), *TINY,
                         "--weight", "2"]) == 2  # other settings than the study's
    assert capsys.readouterr().err.count("\n") == 1


def test_ctrl_c_exits_130_from_twolink_and_raises_from_tuning_cli_main(tmp_path, capsys,
                                                                        monkeypatch):
    def interrupted(self, gains):
        raise KeyboardInterrupt

    monkeypatch.setattr(tuning.objective.Objective, "score", interrupted)
    args = ["--trials", "3", *TINY, "--no-report"]
    assert twolink_main(["tune", "--out", str(tmp_path / "a"), *args]) == 130
    assert capsys.readouterr().err.strip().endswith("twolink tune: interrupted")
    with pytest.raises(KeyboardInterrupt):
        tuning.cli.main(["--out", str(tmp_path / "b"), *args])


def test_importing_the_command_is_light():
    code = ("import sys\nimport tuning.cli\nassert tuning.cli.COMMAND.name == 'tune'\n"
            "heavy = [m for m in ('optuna', 'tqdm', 'tuning.study') if m in sys.modules]\n"
            "assert not heavy, heavy\n"
            "from tuning import GainSpec, TuneResult, tune\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr
