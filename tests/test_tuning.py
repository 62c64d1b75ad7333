"""`twolink tune`: single- and multi-objective studies, resuming, the objective, bad flags.

The studies are tiny (2 s runs on the `paper` world and 2 `uncertain` draws, a few trials) so
that the whole file stays within seconds per test; what is checked is the machinery, not the
quality of the gains (that is docs/tuning/, made by the commands written there).
"""

from __future__ import annotations

import csv
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import optuna
import pytest
from optuna.storages.journal import JournalFileBackend, JournalStorage

from tuning.cli import main as tune_main
from tuning.compare import main as compare_main
from tuning.heartbeat import HEARTBEAT_ATTR
from tuning.objective import Ensemble, Objective, ObjectiveConfig
from tuning.study import SCORE_ATTR
from twolink_gym import Gains, PDGains, evaluate, simulate
from twolink_gym.cli import main as twolink_main
from twolink_gym.rollout import STATUS_REASONS

TINY = ["--seeds", "2", "--holdout-seeds", "2", "--duration", "2", "--batch", "4",
        "--no-progress"]


def _study(out, name="ncsmc-single"):
    return optuna.load_study(study_name=name, storage=f"sqlite:///{out / 'study.db'}")


def _complete(study):
    return sorted((t for t in study.get_trials(deepcopy=False)
                   if t.state == optuna.trial.TrialState.COMPLETE), key=lambda t: t.number)


def test_single_objective_study_writes_report_and_gains(tmp_path, capsys):
    out = tmp_path / "run"
    assert twolink_main(["tune", "--trials", "8", "--out", str(out), *TINY]) == 0
    study = _study(out)
    done = _complete(study)
    assert len(done) == 8
    # trial 0 is the paper's gains (queued first), which score exactly 1 + w = 2
    assert done[0].params == {"k1": 580.0, "k2": 50.0, "Kr": 30.0, "mu1": 40.0, "mu2": 40.0}
    assert done[0].value == 2.0
    for t in done:
        s = t.user_attrs[SCORE_ATTR]
        assert math.isfinite(t.value) and s["worker"]
        assert (t.value == 1000.0) == s["diverged"]  # the penalty, never a NaN
    summary = json.loads((out / "summary.json").read_text())
    rows = {r["label"]: r for r in summary["rows"]}
    assert rows["NCSMC, paper's gains"]["study"]["cost"] == 2.0
    assert rows["NCSMC, paper's gains"]["holdout"]["cost"] == 2.0
    best = min((t for t in done if not t.user_attrs[SCORE_ATTR]["diverged"]),
               key=lambda t: t.value)
    assert summary["chosen_trial"] == best.number
    tuned = next(r for r in summary["rows"] if r["trial"] == best.number)
    assert tuned["study"]["cost"] == pytest.approx(best.value, rel=1e-12)
    # held-out worlds are other seeds: `paper` is deterministic, `uncertain` differs
    assert tuned["holdout"]["scenarios"]["paper"] == tuned["study"]["scenarios"]["paper"]
    assert tuned["holdout"]["scenarios"]["uncertain"] != tuned["study"]["scenarios"]["uncertain"]
    # the gains file is what Gains.load, simulate and `twolink simulate --gains` take
    g = Gains.load(out / "best_gains.json")
    assert g == Gains(**{k: best.params[k] for k in ("k1", "k2", "Kr", "mu1", "mu2")})
    r = simulate("ncsmc", gains=g, duration=2.0)
    assert r.metrics["rms_error"].mean() == pytest.approx(
        tuned["study"]["scenarios"]["paper"]["rms_error"], rel=1e-12)
    assert twolink_main(["simulate", "ncsmc", "--gains", str(out / "best_gains.json"),
                         "--duration", "0.5"]) == 0
    for name in ("summary.md", "summary.csv", "trials.csv", "history.png", "importances.png"):
        assert (out / name).stat().st_size > 100
    md = (out / "summary.md").read_text()
    assert "Held-out worlds" in md and "NCSMC, paper's gains" in md
    assert len(list(csv.DictReader((out / "trials.csv").open()))) == 8
    assert "optuna-dashboard sqlite:///" in capsys.readouterr().err


def test_resume_tops_up_and_a_finished_study_adds_none(tmp_path):
    out = tmp_path / "run"
    args = ["--out", str(out), *TINY, "--no-report"]
    assert tune_main(["--trials", "5", *args]) == 0
    first = {t.number: (t.params, t.value) for t in _complete(_study(out))}
    assert len(first) == 5
    assert tune_main(["--trials", "5", *args]) == 0  # finished: adds none
    assert len(_complete(_study(out))) == 5
    assert tune_main(["--trials", "9", *args]) == 0  # tops up the same study to 9
    done = _complete(_study(out))
    assert len(done) == 9 and len(_study(out).get_trials()) == 9
    assert {t.number: (t.params, t.value) for t in done[:5]} == first


def test_rerun_with_other_settings_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert tune_main(["--trials", "2", "--out", str(out), *TINY, "--no-report"]) == 0
    code = tune_main(["--trials", "4", "--out", str(out), *TINY, "--no-report",
                      "--weight", "2"])
    assert code == 2
    assert "other settings (objective.weight: 1.0 in the study, 2.0 now)" in \
        capsys.readouterr().err


def _bits(study):
    """Every trial's state, parameters and values, floats as their exact bits (hex)."""
    return [(t.number, t.state.name, {k: float(v).hex() for k, v in t.params.items()},
             [float(v).hex() for v in t.values or []],
             json.dumps(t.user_attrs[SCORE_ATTR] | {"worker": None}, sort_keys=True))
            for t in sorted(study.get_trials(deepcopy=False), key=lambda t: t.number)]


def test_same_seed_same_study_bit_for_bit(tmp_path):
    """Determinism: the same seed with one worker gives the same study, bit for bit (12
    trials: the 10 random start-up ones and 2 from TPE's model), and byte-identical gains and
    trials files; another seed gives another study (so the comparison can tell them apart)."""
    runs, files = [], []
    for k, seed in enumerate((3, 3, 4)):
        out = tmp_path / f"r{k}"
        assert tune_main(["--trials", "12", "--out", str(out), *TINY, "--no-figures",
                          "--seed", str(seed)]) == 0
        runs.append(_bits(_study(out)))
        files.append({n: (out / n).read_bytes() for n in ("best_gains.json", "trials.csv")})
    assert len(runs[0]) == 12 and {r[1] for r in runs[0]} == {"COMPLETE"}
    assert runs[0] == runs[1]
    assert files[0] == files[1]
    assert [r[2] for r in runs[2][1:]] != [r[2] for r in runs[0][1:]]  # trial 0: paper's gains


def test_multi_objective_study_writes_the_pareto_set(tmp_path):
    out = tmp_path / "multi"
    assert tune_main(["--trials", "8", "--out", str(out), "--objective", "multi",
                      "--controller", "pd", *TINY]) == 0
    study = _study(out, "pd-multi")
    assert len(study.directions) == 2 and len(_complete(study)) == 8
    summary = json.loads((out / "summary.json").read_text())
    pareto = [r for r in summary["rows"] if r["trial"] is not None]
    assert pareto and summary["chosen_trial"] in [r["trial"] for r in pareto]
    for r in pareto:  # each Pareto member: a gains file, in-study and held-out scores
        assert PDGains.load(out / "pareto" / f"trial_{r['trial']:04d}.json") == \
            PDGains(**r["gains"])
        assert r["holdout"]["tracking"] is not None and r["holdout"]["chattering"] is not None
    values = [tuple(t.values) for t in _complete(study)]
    front = [tuple(t.values) for t in study.best_trials]
    assert set(front) >= {v for v in values if v[0] < 1000 and not any(
        o[0] <= v[0] and o[1] <= v[1] and o != v for o in values)}
    labels = [r["label"] for r in summary["rows"]]
    assert labels[:2] == ["NCSMC, paper's gains", "PD + gravity, default gains"]
    assert (out / "pareto_front.png").stat().st_size > 1000


def test_objective_normalisation_cvar_and_divergence():
    ens = Ensemble(n_seeds=2, holdout_seeds=2, duration=2.0)
    obj = Objective("ncsmc", ens, ObjectiveConfig(weight=0.5))
    paper, bad = obj.score([Gains(), Gains(mu2=200.0)])
    assert paper.values == (1.5,) and paper.tracking == 1.0 and paper.chattering == 1.0
    assert bad.diverged and bad.values == (1000.0,) and math.isinf(bad.cost)
    assert {w for w, _ in bad.reasons} <= {"paper#0", "uncertain#0", "uncertain#1"}
    assert all(r in STATUS_REASONS.values() for _, r in bad.reasons)
    # the per-world ratios, by hand from evaluate()
    g = Gains(Kr=3.0)
    m = {s: evaluate("ncsmc", [g, Gains()], s, seeds=seeds, duration=2.0)
         for s, seeds in (("paper", [0]), ("uncertain", [0, 1]))}
    ratio = {k: np.concatenate([m[s].metrics[k][0] / m[s].metrics[k][1] for s in m])
             for k in ("rms_error", "tv_rate")}
    per_world = ratio["rms_error"].mean(axis=1) + 0.5 * ratio["tv_rate"].mean(axis=1)
    assert obj.score([g])[0].cost == pytest.approx(per_world.mean(), rel=1e-12)
    cvar = Objective("ncsmc", ens, ObjectiveConfig(weight=0.5, aggregate="cvar",
                                                   cvar_alpha=0.5),
                     references={k: v.tolist() for k, v in obj.references.items()})
    assert cvar.score([g])[0].cost == pytest.approx(np.sort(per_world)[-2:].mean(), rel=1e-12)
    mo = Objective("ncsmc", ens, ObjectiveConfig(kind="multi"))
    assert mo.score([Gains()])[0].values == (1.0, 1.0)


@pytest.mark.parametrize(("argv", "message"), [
    (["--trials", "0"], "--trials: must be an integer >= 1"),
    (["--workers", "0"], "--workers: must be an integer >= 1"),
    (["--objective", "both"], "invalid choice: 'both'"),
    (["--controller", "passive"], "invalid choice: 'passive'"),
    (["--weight", "nan"], "--weight: must be finite"),
    (["--weight", "-1"], "weight must be a finite number in [0, inf]"),
    (["--duration", "0"], "duration must be a finite number in (0, inf]"),
    (["--scenarios", "nowhere"], "scenario must be one of"),
    (["--holdout-start", "1"], "holdout seeds [1, 21) must not overlap the study's seeds"),
    (["--cvar-alpha", "1.5", "--aggregate", "cvar"], "cvar_alpha must be a finite number in"),
    (["--sampler", "cmaes", "--objective", "multi"], "sampler 'cmaes' is single-objective"),
    (["--storage", "nosuchdb://x"], "storage: not a usable database URL"),
    (["--space", "missing.toml"], "no such file"),
])
def test_bad_flags_exit_2_with_a_message(tmp_path, capsys, argv, message):
    assert tune_main(["--out", str(tmp_path / "o"), "--no-report", *argv]) == 2
    assert message in capsys.readouterr().err


def test_bad_space_file_exits_2_naming_the_entry(tmp_path, capsys):
    f = tmp_path / "space.toml"
    f.write_text('controller = "ncsmc"\n[gains]\nKr = { low = 30.0, high = 3.0 }\n')
    assert twolink_main(["tune", "--space", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "gains.Kr: low (30) must be < high (3)" in err and str(f) in err


def test_help_goes_through_twolink(capsys):
    assert twolink_main(["tune", "--help"]) == 0
    assert "--trials" in capsys.readouterr().out


def test_journal_storage_and_a_stale_trial_is_failed_and_retried(tmp_path):
    journal = tmp_path / "study.log"
    args = ["--storage", str(journal), "--out", str(tmp_path / "o"), *TINY, "--no-report",
            "--heartbeat", "1"]
    assert tune_main(["--trials", "3", *args]) == 0
    storage = JournalStorage(JournalFileBackend(str(journal)))
    study = optuna.load_study(study_name="ncsmc-single", storage=storage)
    zombie = study.ask({"k1": optuna.distributions.FloatDistribution(10, 5000, log=True)})
    storage.set_trial_system_attr(zombie._trial_id, HEARTBEAT_ATTR, 0.0)  # a dead worker's
    assert tune_main(["--trials", "5", *args]) == 0
    study = optuna.load_study(study_name="ncsmc-single", storage=storage)
    by_state = {s: [t for t in study.trials if t.state == s] for s in optuna.trial.TrialState}
    assert [t.number for t in by_state[optuna.trial.TrialState.FAIL]] == [zombie.number]
    done = by_state[optuna.trial.TrialState.COMPLETE]
    assert len(done) == 5 and not by_state[optuna.trial.TrialState.RUNNING]
    retry = [t for t in done if t.system_attrs.get("failed_trial") == zombie.number]
    assert len(retry) == 1 and retry[0].params["k1"] == zombie.params["k1"]


def test_reproduce_compares_tuned_gains(tmp_path):
    g = Gains(k1=900.0, Kr=3.0, mu2=45.0)
    g.save(tmp_path / "g.json")
    out = tmp_path / "rep"
    assert twolink_main(["reproduce", "--out", str(out), "--duration", "1", "--scenarios",
                         "paper", "--no-baselines", "--gains", str(tmp_path / "g.json")]) == 0
    data = json.loads((out / "metrics_paper.json").read_text())
    assert list(data["metrics"]) == ["smc", "nsmc", "ncsmc", "ncsmc_tuned"]
    assert data["tuned_gains"] == g.to_dict()
    assert data["metrics"]["ncsmc_tuned"]["tv_rate"] == \
        simulate("ncsmc", gains=g, duration=1.0).metrics["tv_rate"].tolist()
    assert "| NCSMC (tuned) | 1 |" in (out / "metrics_paper.md").read_text()


def test_compare_tunes_each_controller_and_writes_the_table(tmp_path):
    out = tmp_path / "cmp"
    assert compare_main(["--out", str(out), "--trials", "4", "--controllers", "smc", "pd",
                         "--no-multi", "--", *TINY, "--no-figures"]) == 0
    data = json.loads((out / "tuned_vs_tuned.json").read_text())
    assert [r["label"] for r in data["rows"]] == ["NCSMC, paper's gains", "SMC, tuned",
                                                  "PD + gravity, tuned"]
    for r in data["rows"][1:]:  # the table holds each study's chosen gains and scores
        summary = json.loads((out / r["controller"] / "summary.json").read_text())
        chosen = next(x for x in summary["rows"] if x["trial"] == summary["chosen_trial"])
        assert r["gains"] == chosen["gains"]
        assert r["holdout"]["cost"] == pytest.approx(chosen["holdout"]["cost"], rel=1e-12)
    assert "twolink tune --controller pd --trials 4" in (out / "tuned_vs_tuned.md").read_text()


def test_tuning_benchmark_quick_runs():
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_tuning.py"
    done = subprocess.run([sys.executable, str(script), "--quick"], capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "default study, 20 trials, SQLite" in done.stdout and "plain study.optimize" in \
        done.stdout and "target (informational)" in done.stdout


def test_twolink_help_works_without_optuna_and_tune_says_what_is_missing():
    code = ("import sys; sys.modules['optuna'] = None\n"  # as if optuna were not installed
            "from twolink_gym.cli import main\n"
            "assert 'optuna' not in [m for m in sys.modules if sys.modules[m] is not None]\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "sys.exit(main(['tune', '--trials', '5']))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 2, done.stderr
    assert "tune" in done.stdout and "twolink-gym[tuning]" in done.stderr


def test_two_workers_on_the_default_sqlite_study(tmp_path):
    out = tmp_path / "w"
    assert tune_main(["--trials", "30", "--out", str(out), "--workers", "2", "--seeds", "2",
                      "--holdout-seeds", "2", "--duration", "4", "--batch", "2",
                      "--no-progress", "--no-report"]) == 0
    trials = _study(out).get_trials()
    assert len(_complete(_study(out))) == 30
    assert all(t.state in (optuna.trial.TrialState.COMPLETE, optuna.trial.TrialState.FAIL)
               for t in trials)
    assert all(t.user_attrs.get("tuning:surplus") for t in trials
               if t.state == optuna.trial.TrialState.FAIL)
    assert '{"worker": 1, ' in (out / "workers" / "worker_1.log").read_text()


def test_a_trial_that_never_beat_is_failed_after_the_grace_period(tmp_path):
    out = tmp_path / "run"
    args = ["--out", str(out), *TINY, "--no-report", "--heartbeat", "1"]
    assert tune_main(["--trials", "2", *args]) == 0
    zombie = _study(out).ask()  # a worker that died while asking: no heartbeat at all
    t0 = time.monotonic()
    assert tune_main(["--trials", "4", *args]) == 0
    assert time.monotonic() - t0 >= 3.0  # it waited for the grace period (3 x 1 s)
    trials = {t.number: t for t in _study(out).get_trials()}
    assert trials[zombie.number].state == optuna.trial.TrialState.FAIL
    assert len(_complete(_study(out))) == 4
    assert [t.number for t in trials.values()
            if t.system_attrs.get("failed_trial") == zombie.number] != []
