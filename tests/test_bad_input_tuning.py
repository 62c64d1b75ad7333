"""Bad input to `twolink tune`, search-space files and the tuning API.

Every case is one row of a table with an id that says what is wrong. From the command line
(`tuning.cli.main`, in-process) a bad input ends with exit code 2 and one line on stderr (or
argparse's usage and its one-line error) naming the argument, never a traceback; through the
public functions it is a ValueError naming the argument. One case runs the installed `twolink`
script. The studies involved are never simulated: every case fails before the first trial
(the resume cases load one tiny study made once for the module).
"""

from __future__ import annotations

import math
import shutil
import socket
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest

import tuning.cli
from tuning.cli import main as tune_main
from tuning.compare import main as compare_main
from tuning.objective import Ensemble, Objective, ObjectiveConfig
from tuning.report import write_report
from tuning.space import builtin_space, load_space
from tuning.storage import StorageSpec, open_storage, resolve_storage
from tuning.study import StudySettings, make_sampler, open_study, run_worker
from tuning.workers import WorkerSpec

TINY = ["--seeds", "2", "--holdout-seeds", "2", "--duration", "2", "--batch", "4",
        "--no-progress", "--no-report"]

NCSMC_K1 = 'controller = "ncsmc"\n[gains]\nk1 = '
FILES = {  # written into the test's folder; argv and messages refer to them as {tmp}/name
    "file.txt": "not a folder\n",
    "notdb.txt": "hello, this is not an SQLite database\n" * 30,
    "space_bad_syntax.toml": "controller = ncsmc\n",
    "space_unknown_key.toml": 'controller = "ncsmc"\nbounds = 3\n[gains]\n'
                              'k1 = { low = 1.0, high = 9.0 }\n',
    "space_unknown_entry_key.toml": NCSMC_K1 + "{ low = 1.0, high = 9.0, step = 1.0 }\n",
    "space_low_above_high.toml": NCSMC_K1 + "{ low = 900.0, high = 9.0 }\n",
    "space_log_low_zero.toml": 'controller = "ncsmc"\n[gains]\nmu1 = { low = 0.0, high = 9.0 }\n',
    "space_nan.toml": NCSMC_K1 + "{ low = nan, high = 9.0 }\n",
    "space_inf.toml": NCSMC_K1 + "{ low = 1.0, high = inf }\n",
    "space_unknown_gain.toml": 'controller = "ncsmc"\n[gains]\nlam = { low = 1.0, high = 9.0 }\n',
    "space_wrong_controller.toml": 'controller = "passive"\n[gains]\n'
                                   'k1 = { low = 1.0, high = 9.0 }\n',
    "space_no_gains.toml": 'controller = "ncsmc"\n',
    "space_value_outside_domain.toml": NCSMC_K1 + "{ value = -5.0 }\n",
    "space_top_level_string.toml": 'controller = "ncsmc"\ngains = "k1"\n',
    "scenario_negative_mass.toml": "[arm]\nm1 = -1.0\n",
}
LATIN1 = "space_latin1.toml"

USAGE = object()  # the case ends in argparse's usage + error lines

# (id, argv after the common options, a fragment of the message)
CLI_CASES = [
    ("trials-zero", ["--trials", "0"], "--trials: must be an integer >= 1, got 0"),
    ("trials-negative", ["--trials", "-5"], "--trials: must be an integer >= 1, got -5"),
    ("trials-not-integer", ["--trials", "2.5"], "--trials: must be an integer >= 1, got '2.5'"),
    ("workers-zero", ["--workers", "0"], "--workers: must be an integer >= 1"),
    ("batch-zero", ["--batch", "0"], "--batch: must be an integer >= 1"),
    ("seeds-zero", ["--seeds", "0"], "--seeds: must be an integer >= 1"),
    ("seed-negative", ["--seed", "-3"], "--seed: must be an integer >= 0, got -3"),
    ("heartbeat-zero", ["--heartbeat", "0"], "--heartbeat: must be an integer >= 1"),
    ("weight-negative", ["--weight", "-1"], "weight must be a finite number in [0, inf]"),
    ("weight-nan", ["--weight", "nan"], "--weight: must be finite, got 'nan'"),
    ("weight-inf", ["--weight", "inf"], "--weight: must be finite, got 'inf'"),
    ("weight-not-number", ["--weight", "heavy"], "--weight: must be a number, got 'heavy'"),
    ("duration-zero", ["--duration", "0"], "duration must be a finite number in (0, inf]"),
    ("t-start-beyond-duration", ["--t-start", "5"], "t_start must be a finite number in [0, 2)"),
    ("penalty-zero", ["--penalty", "0"], "penalty must be a finite number in (0, inf]"),
    ("cvar-alpha-above-one", ["--aggregate", "cvar", "--cvar-alpha", "1.5"],
     "cvar_alpha must be a finite number in (0, 1]"),
    ("holdout-overlaps-study-seeds", ["--holdout-start", "1"],
     "holdout seeds [1, 3) must not overlap the study's seeds [0, 2)"),
    ("objective-unknown", ["--objective", "both"], "invalid choice: 'both'"),
    ("controller-unknown", ["--controller", "passive"], "invalid choice: 'passive'"),
    ("sampler-cmaes-multi-objective", ["--sampler", "cmaes", "--objective", "multi"],
     "sampler 'cmaes' is single-objective"),
    ("scenario-unknown", ["--scenarios", "nowhere"], "scenario must be one of"),
    ("scenario-repeated", ["--scenarios", "paper", "paper"], "scenarios must not repeat"),
    ("scenario-file-missing", ["--scenarios", "{tmp}/missing.toml"],
     "scenario: no such file '{tmp}/missing.toml'"),
    ("scenario-file-negative-mass", ["--scenarios", "{tmp}/scenario_negative_mass.toml"],
     "m1 must be in (0, inf], got -1.0"),
    ("space-file-missing", ["--space", "{tmp}/missing.toml"],
     "space: no such file '{tmp}/missing.toml'"),
    ("space-name-unknown", ["--space", "nowhere"],
     "space must be a TOML file or one of ['ncsmc'"),
    ("space-is-a-folder", ["--space", "{tmp}"], "space: '{tmp}' must be a toml file"),
    ("space-malformed-toml", ["--space", "{tmp}/space_bad_syntax.toml"],
     "space: '{tmp}/space_bad_syntax.toml' is not valid TOML: Invalid value (at line 1"),
    ("space-not-utf8", ["--space", "{tmp}/" + LATIN1], "is not UTF-8 text"),
    ("space-unknown-top-key", ["--space", "{tmp}/space_unknown_key.toml"],
     "space_unknown_key.toml: unknown key(s) ['bounds']"),
    ("space-unknown-entry-key", ["--space", "{tmp}/space_unknown_entry_key.toml"],
     "gains.k1: unknown key(s) ['step']"),
    ("space-low-above-high", ["--space", "{tmp}/space_low_above_high.toml"],
     "gains.k1: low (900) must be < high (9)"),
    ("space-log-range-low-zero", ["--space", "{tmp}/space_log_low_zero.toml"],
     "gains.mu1: a log-uniform range needs low > 0"),
    ("space-nan-bound", ["--space", "{tmp}/space_nan.toml"], "gains.k1.low must be finite"),
    ("space-inf-bound", ["--space", "{tmp}/space_inf.toml"], "gains.k1.high must be finite"),
    ("space-unknown-gain", ["--space", "{tmp}/space_unknown_gain.toml"],
     "gains.lam: unknown gain name 'lam' for controller 'ncsmc'"),
    ("space-controller-not-tunable", ["--space", "{tmp}/space_wrong_controller.toml"],
     "controller must be one of"),
    ("space-for-another-controller", ["--space", "{tmp}/space_low_above_high.toml",
                                      "--controller", "pd"],
     "the space is for controller 'ncsmc', but the study tunes 'pd'"),
    ("space-without-gains", ["--space", "{tmp}/space_no_gains.toml"],
     "[gains] must be a non-empty table"),
    ("space-gains-not-a-table", ["--space", "{tmp}/space_top_level_string.toml"],
     "[gains] must be a non-empty table"),
    ("space-fixed-value-outside-domain", ["--space", "{tmp}/space_value_outside_domain.toml"],
     "gains.k1.value = -5 is outside the gain's domain"),
    ("storage-unknown-scheme", ["--storage", "nosuchdb://x"],
     "storage: not a usable database URL 'nosuchdb://x'"),
    ("storage-empty-scheme", ["--storage", "://x"], "storage: not a database URL: '://x'"),
    ("storage-bad-port", ["--storage", "postgresql://me:secret@db:notaport/optuna"],
     "storage: not a usable database URL 'postgresql+psycopg://me:***@db:notaport/optuna'"),
    ("storage-postgres-unreachable", ["--storage", "postgresql://me:secret@127.0.0.1:{port}/x"],
     "storage 'postgresql+psycopg://me:***@127.0.0.1:{port}/x': cannot connect"),
    ("storage-mysql-driver-missing", ["--storage", "mysql://me@127.0.0.1/optuna"],
     "needs a database driver that is not installed"),
    ("storage-sqlite-folder-under-a-file", ["--storage", "sqlite:///{tmp}/file.txt/sub/s.db"],
     "storage: cannot create the folder of the SQLite file '{tmp}/file.txt/sub/s.db'"),
    ("storage-sqlite-not-a-database", ["--storage", "sqlite:///{tmp}/notdb.txt"],
     "cannot use '{tmp}/notdb.txt' as an SQLite database: file is not a database"),
    ("storage-journal-is-a-folder", ["--storage", "{tmp}"],
     "storage: journal file '{tmp}' exists and is not a file"),
    ("storage-journal-under-a-file", ["--storage", "{tmp}/file.txt/j.log"],
     "storage: cannot create the folder of the journal file '{tmp}/file.txt/j.log'"),
    ("out-under-a-file", ["--out", "{tmp}/file.txt/sub"],
     "--out: cannot create folder '{tmp}/file.txt/sub'"),
    ("out-is-a-file", ["--out", "{tmp}/file.txt"], "--out: '{tmp}/file.txt' exists and is not"),
    ("out-under-proc", ["--out", "/proc/twolink-nope/out"],
     "--out: cannot create folder '/proc/twolink-nope/out'"),
]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def files(tmp_path):
    for name, text in FILES.items():
        (tmp_path / name).write_text(text)
    (tmp_path / LATIN1).write_bytes('controller = "ncsmc"  # caf\xe9\n'.encode("latin-1"))
    return tmp_path


def _fill(text: str, tmp: Path, port: int) -> str:
    return text.replace("{tmp}", str(tmp)).replace("{port}", str(port))


def _assert_one_error_line(err: str, message: str) -> None:
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    if lines and lines[0].startswith("usage:"):  # argparse: usage lines, then one error line
        assert lines[-1].startswith("twolink tune: error: argument "), err
    else:
        assert len(lines) == 1, err
        assert lines[0].startswith("twolink tune: error: "), err
    assert message in lines[-1], err


@pytest.mark.parametrize(("argv", "message"), [c[1:] for c in CLI_CASES],
                         ids=[c[0] for c in CLI_CASES])
def test_bad_tune_flags_exit_2_with_one_line(files, capsys, argv, message):
    port = _free_port()
    out = ["--out", str(files / "o")] if "--out" not in argv else []
    t0 = time.monotonic()
    code = tune_main([*out, *TINY, *[_fill(a, files, port) for a in argv]])
    assert code == 2
    _assert_one_error_line(capsys.readouterr().err, _fill(message, files, port))
    assert time.monotonic() - t0 < 15  # an unreachable database fails at once, not after retries


# -- resuming a study with other settings: one tiny study made once, reloaded by every case --

@pytest.fixture(scope="module")
def made_study(tmp_path_factory):
    out = tmp_path_factory.mktemp("made")
    assert tune_main(["--trials", "1", "--out", str(out), *TINY]) == 0
    return out


RESUME_CASES = [
    ("resume-other-weight", ["--weight", "2"],
     "other settings (objective.weight: 1.0 in the study, 2.0 now)"),
    ("resume-other-space", ["--space", "{space}"],
     "other settings (space.gains.Kr: {"),
    ("resume-other-objective-kind", ["--objective", "multi", "--study-name", "ncsmc-single"],
     "study 'ncsmc-single' has 1 objective(s); objective 'multi' needs 2"),
    ("resume-other-controller", ["--controller", "pd", "--study-name", "ncsmc-single"],
     "other settings (space.controller: 'ncsmc' in the study, 'pd' now"),
    ("resume-other-ensemble", ["--seeds", "3"],
     "other settings (ensemble.n_seeds: 2 in the study, 3 now)"),
]


@pytest.mark.parametrize(("argv", "message"), [c[1:] for c in RESUME_CASES],
                         ids=[c[0] for c in RESUME_CASES])
def test_resuming_with_other_settings_exits_2(made_study, tmp_path, capsys, argv, message):
    space = tmp_path / "space.toml"  # the built-in NCSMC space without Kr
    space.write_text('controller = "ncsmc"\n[gains]\nk1 = { low = 20.0, high = 5000.0 }\n'
                     'k2 = { low = 1.0, high = 1000.0 }\nmu1 = { low = 0.01, high = 100.0 }\n'
                     'mu2 = { low = 0.01, high = 100.0 }\n')
    db = made_study / "study.db"
    argv = [a.replace("{space}", str(space)) for a in argv]
    assert tune_main(["--trials", "2", "--out", str(made_study), *TINY, *argv]) == 2
    _assert_one_error_line(capsys.readouterr().err, message)
    assert len(optuna.load_study(study_name="ncsmc-single",
                                 storage=f"sqlite:///{db}").get_trials()) == 1


# -- the public functions -----------------------------------------------------------------

def _space_dict(**gains):
    return {"controller": "ncsmc", "gains": gains}


API_CASES = [
    ("api-ensemble-no-scenarios", lambda t: Ensemble(scenarios=()), "scenarios must be"),
    ("api-ensemble-scenarios-a-string", lambda t: Ensemble(scenarios="paper"),
     "scenarios must be a non-empty list"),
    ("api-ensemble-n-seeds-zero", lambda t: Ensemble(n_seeds=0), "n_seeds must be an integer"),
    ("api-ensemble-seed-start-bool", lambda t: Ensemble(seed_start=True),
     "seed_start must be an integer >= 0, got True"),
    ("api-ensemble-duration-nan", lambda t: Ensemble(duration=math.nan),
     "duration must be a finite number"),
    ("api-ensemble-trajectory-unknown", lambda t: Ensemble(trajectory="zigzag"), "zigzag"),
    ("api-objective-kind-unknown", lambda t: ObjectiveConfig(kind="pareto"),
     "objective must be 'single' or 'multi'"),
    ("api-objective-aggregate-unknown", lambda t: ObjectiveConfig(aggregate="max"),
     "aggregate must be 'mean' or 'cvar'"),
    ("api-objective-weight-string", lambda t: ObjectiveConfig(weight="1"),
     "weight must be a finite number"),
    ("api-objective-penalty-inf", lambda t: ObjectiveConfig(penalty=math.inf),
     "penalty must be a finite number"),
    ("api-objective-controller-untunable",
     lambda t: Objective("passive", Ensemble(), ObjectiveConfig()), "controller must be one of"),
    ("api-objective-references-wrong-shape",
     lambda t: Objective("ncsmc", Ensemble(n_seeds=1, duration=0.1), ObjectiveConfig(),
                         references={"rms_error": [[1.0, 1.0]], "tv_rate": [[1.0, 1.0]]}),
     "references['rms_error'] must be positive and finite, shape (2, 2)"),
    ("api-sampler-unknown", lambda t: make_sampler("grid", 0, ObjectiveConfig(), 4),
     "sampler must be one of"),
    ("api-space-not-a-path", lambda t: load_space(42), "space must be a TOML file, a dict"),
    ("api-space-dict-low-equals-high",
     lambda t: load_space(_space_dict(k1={"low": 5.0, "high": 5.0})),
     "gains.k1: low (5) must be < high (5)"),
    ("api-space-dict-per-joint-not-bool",
     lambda t: load_space(_space_dict(k1={"low": 1.0, "high": 5.0, "per_joint": 1})),
     "gains.k1.per_joint must be true or false"),
    ("api-space-description-not-string",
     lambda t: load_space({**_space_dict(k1={"low": 1.0, "high": 5.0}), "description": 3}),
     "description must be a string"),
    ("api-builtin-space-unknown", lambda t: builtin_space("lqr"),
     "controller must be one of ['ncsmc'"),
    ("api-settings-from-dict-empty", lambda t: StudySettings.from_dict({}),
     "study settings: not the settings of a tuning study"),
    ("api-storage-not-a-string", lambda t: resolve_storage(5, t), "storage must be a URL"),
    ("api-storage-connect-timeout-zero",
     lambda t: open_storage(StorageSpec(url="postgresql+psycopg://u@127.0.0.1:1/x"),
                            connect_timeout=0),
     "connect_timeout must be an integer number of seconds >= 1, got 0"),
    ("api-storage-heartbeat-zero",
     lambda t: open_storage(StorageSpec(journal=str(t / "j.log")), heartbeat=0),
     "heartbeat must be an integer number of seconds >= 1"),
    ("api-study-name-empty",
     lambda t: open_study(open_storage(StorageSpec(journal=str(t / "j.log"))), "",
                          StudySettings(space=builtin_space("ncsmc"))),
     "study_name must be a non-empty string"),
    ("api-run-worker-n-trials-zero",
     lambda t: run_worker(None, None, builtin_space("ncsmc"), 0, heartbeat=None),
     "n_trials must be an integer >= 1, got 0"),
    ("api-run-worker-batch-zero",
     lambda t: run_worker(None, None, builtin_space("ncsmc"), 5, heartbeat=None, batch=0),
     "batch must be an integer >= 1, got 0"),
    ("api-run-worker-max-errors-zero",
     lambda t: run_worker(None, None, builtin_space("ncsmc"), 5, heartbeat=None, max_errors=0),
     "max_errors must be an integer >= 1, got 0"),
    ("api-worker-spec-missing", lambda t: WorkerSpec.load(t / "spec.json"),
     "worker spec: no such file"),
    ("api-worker-spec-wrong-keys", lambda t: (t / "s.json").write_text('{"trials": 3}')
     and WorkerSpec.load(t / "s.json"), "worker spec '"),
    ("api-write-report-out-under-a-file", lambda t: _report_into(t / "file.txt" / "sub"),
     "out: cannot create folder"),
]


def _report_into(out: Path) -> None:
    write_report(None, StudySettings(space=builtin_space("ncsmc")), out)


@pytest.mark.parametrize(("call", "message"), [c[1:] for c in API_CASES],
                         ids=[c[0] for c in API_CASES])
def test_bad_api_input_raises_value_error(files, call, message):
    with pytest.raises(ValueError) as info:
        call(files)
    assert message in str(info.value)


# -- python -m tuning.compare -------------------------------------------------------------

COMPARE_CASES = [
    ("compare-trials-zero", ["--trials", "0"], "--trials: must be an integer >= 1, got 0"),
    ("compare-out-under-a-file", ["--out", "{tmp}/file.txt/sub"],
     "tuning.compare: error: --out: cannot create folder"),
    ("compare-summary-malformed", ["--out", "{tmp}/cmp", "--controllers", "pd", "--no-multi",
                                   "--trials", "1"], "summary: '{tmp}/cmp/pd/summary.json'"),
]


@pytest.mark.parametrize(("argv", "message"), [c[1:] for c in COMPARE_CASES],
                         ids=[c[0] for c in COMPARE_CASES])
def test_bad_compare_input_exits_2(files, capsys, monkeypatch, argv, message):
    def fake_tune(cmd):  # the study "ran" but left a truncated summary.json
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        (out / "summary.json").write_text('{"rows": [')
        return 0

    monkeypatch.setattr(tuning.cli, "main", fake_tune)
    assert compare_main([_fill(a, files, 0) for a in argv]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and _fill(message, files, 0) in err.strip().splitlines()[-1]


def test_a_database_server_that_never_answers_times_out(tmp_path):
    """A port that accepts connections but never speaks (a hung server, a firewall that
    swallows packets): the connect timeout ends it with a ValueError, no hang, no retries."""
    with socket.socket() as silent:
        silent.bind(("127.0.0.1", 0))
        silent.listen(8)
        port = silent.getsockname()[1]
        spec = resolve_storage(f"postgresql://me:secret@127.0.0.1:{port}/optuna", tmp_path)
        t0 = time.monotonic()
        with pytest.raises(ValueError, match=r"me:\*\*\*@127\.0\.0\.1:\d+/optuna': cannot "
                                             r"connect \(waited up to 2 s\)"):
            open_storage(spec, connect_timeout=2)
        assert time.monotonic() - t0 < 8


def test_the_installed_script_prints_one_line_for_a_missing_space(tmp_path):
    exe = shutil.which("twolink") or str(Path(sys.executable).with_name("twolink"))
    r = subprocess.run([exe, "tune", "--space", str(tmp_path / "missing.toml"), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        f"twolink tune: error: space: no such file '{tmp_path / 'missing.toml'}'"]
