"""Bad input for the agents: training-config TOML, ``twolink train`` and
``twolink evaluate`` flags, saved-agent files.

Each case is one kind of bad input with an id saying what is wrong. It must give a
``ValueError`` naming the argument through the public function (``load_config``, ``train``,
``load_agent``, ``build_model``) and, from the command line, exit code 2 with one error line on
stderr (argparse's usage line may come before it) and no traceback. Everything fails before
any training or evaluation episode, so the table is cheap; one case runs the installed
``twolink`` script.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import pytest
import tomli_w
from stable_baselines3.common.vec_env import DummyVecEnv

from agents import cli
from agents.algorithms import build_model
from agents.config import load_config
from agents.model_io import load_agent, shipped_model
from agents.training import resume_config, train

GOOD = """\
algo = "sac"
env = "residual"
[env_kwargs]
scenario = "uncertain"
duration = 1.0
[train]
steps = 100
n_envs = 2
eval_seeds = [1000, 1001]
progress_bar = false
[policy]
net_arch = [8, 8]
[model]
learning_rate = 3e-4
learning_starts = 50
batch_size = 16
"""


def _edit(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


# (id, config file text (bytes: written raw), what the message must name)
CONFIG_CASES = [
    ("train-config-malformed-toml", GOOD + "gamma = \n", "--config"),
    ("train-config-not-utf8", b"algo = \"sac\"\n# \xff\xfe\n", "--config"),
    ("train-config-top-level-unknown-key", GOOD.replace("[env_kwargs]", "seed = 3\n[env_kwargs]"),
     "unknown key"),
    ("train-config-unknown-section", GOOD + "[modle]\ngamma = 0.9\n", "modle"),
    ("train-config-section-not-a-table",
     _edit("[policy]\nnet_arch = [8, 8]\n", "").replace("[env_kwargs]",
                                                        "policy = 3\n[env_kwargs]"),
     "[policy]"),
    ("train-config-unknown-train-key", _edit("steps = 100", "stepz = 100"), "stepz"),
    ("train-config-unknown-model-key", GOOD + "bogus_rate = 1\n", "bogus_rate"),
    ("train-config-unknown-policy-key", _edit("[8, 8]", "[8, 8]\nbogus_arch = 1"),
     "[policy]"),
    ("train-config-unknown-env-key", _edit("duration = 1.0", "duration = 1.0\nbogus = 1"),
     "bogus"),
    ("train-config-missing-algo", _edit('algo = "sac"\n', ""), "'algo'"),
    ("train-config-unknown-algo", _edit('algo = "sac"', 'algo = "a2c"'), "algo"),
    ("train-config-unknown-env", _edit('env = "residual"', 'env = "pendulum"'), "env"),
    ("train-config-steps-wrong-type", _edit("steps = 100", 'steps = "many"'), "train.steps"),
    ("train-config-steps-negative", _edit("steps = 100", "steps = -100"), "train.steps"),
    ("train-config-steps-float", _edit("steps = 100", "steps = 100.5"), "train.steps"),
    ("train-config-n-envs-zero", _edit("n_envs = 2", "n_envs = 0"), "train.n_envs"),
    ("train-config-seed-negative", _edit("steps = 100", "steps = 100\nseed = -1"),
     "train.seed"),
    ("train-config-eval-seeds-are-test-worlds", _edit("[1000, 1001]", "[100, 1001]"),
     "train.eval_seeds"),
    ("train-config-eval-seeds-repeated", _edit("[1000, 1001]", "[1000, 1000]"),
     "train.eval_seeds"),
    ("train-config-tv-margin-inf", _edit("n_envs = 2", "n_envs = 2\ntv_margin = inf"),
     "train.tv_margin"),
    ("train-config-learning-rate-nan", _edit("learning_rate = 3e-4", "learning_rate = nan"),
     "model.learning_rate"),
    ("train-config-learning-rate-zero", _edit("learning_rate = 3e-4", "learning_rate = 0.0"),
     "model.learning_rate"),
    ("train-config-learning-rate-negative", _edit("learning_rate = 3e-4",
                                                  "learning_rate = -1e-3"),
     "model.learning_rate"),
    ("train-config-learning-rate-string", _edit("learning_rate = 3e-4",
                                                'learning_rate = "fast"'),
     "model.learning_rate"),
    ("train-config-gamma-above-one", GOOD + "gamma = 1.5\n", "model.gamma"),
    ("train-config-batch-size-zero", _edit("batch_size = 16", "batch_size = 0"),
     "model.batch_size"),
    ("train-config-ent-coef-bad", GOOD + 'ent_coef = "always"\n', "model.ent_coef"),
    ("train-config-net-arch-zero-width", _edit("[8, 8]", "[8, 0]"), "policy.net_arch"),
    ("train-config-env-scale-negative", _edit("duration = 1.0",
                                              "duration = 1.0\nresidual_scale = -5.0"),
     "residual_scale"),
    ("train-config-env-duration-zero", _edit("duration = 1.0", "duration = 0.0"), "duration"),
    ("train-config-env-scenario-missing-file", _edit('"uncertain"', '"/nonexistent/s.toml"'),
     "scenario"),
    ("train-config-td3-noise-for-sac", GOOD + "action_noise_std = 0.1\n", "action_noise_std"),
    ("train-config-init-log-std-out-of-range", GOOD + "[init]\nlog_std = 5.0\n",
     "init.log_std"),
]


def _write(tmp: Path, text: str | bytes) -> Path:
    path = tmp / "cfg.toml"
    if isinstance(text, bytes):
        path.write_bytes(text)
    else:
        path.write_text(text)
    return path


def _one_error_line(err: str) -> None:
    lines = err.strip().splitlines()
    assert "Traceback" not in err
    assert sum("error:" in line for line in lines) == 1, err
    assert len(lines) == 1 or lines[0].startswith("usage:"), err
    assert lines[-1].startswith(("twolink train: error:", "twolink evaluate: error:")), err


def test_good_config_is_accepted(tmp_path: Path) -> None:
    cfg = load_config(path=_write(tmp_path, GOOD))
    assert cfg.train.steps == 100 and cfg.policy["net_arch"] == [8, 8]


@pytest.mark.parametrize("text, names", [c[1:] for c in CONFIG_CASES],
                         ids=[c[0] for c in CONFIG_CASES])
def test_bad_training_config(text: str | bytes, names: str, tmp_path: Path, capsys) -> None:
    path = _write(tmp_path, text)
    with pytest.raises(ValueError, match=None) as exc:  # the public functions
        train(load_config(path=path), tmp_path / "out")
    assert names in str(exc.value)
    assert not (tmp_path / "out" / "summary.json").exists()
    assert cli.train_main(["--config", str(path), "--out", str(tmp_path / "o2")]) == 2
    err = capsys.readouterr().err
    _one_error_line(err)
    assert names in err


def _file(tmp: Path) -> Path:
    f = tmp / "file.txt"
    f.write_text("x")
    return f


# (id, argv builder (tmp path -> argv), what the message must name)
TRAIN_CASES = [
    ("train-config-missing-file", lambda t: ["--config", str(t / "missing.toml")], "--config"),
    ("train-config-is-a-folder", lambda t: ["--config", str(t)], "--config"),
    ("train-algo-unknown", lambda t: ["--algo", "a2c"], "--algo"),
    ("train-env-unknown", lambda t: ["--env", "pendulum"], "--env"),
    ("train-algo-disagrees-with-config",
     lambda t: ["--algo", "ppo", "--config", str(Path(__file__).parents[1] / "agents"
                                                  / "configs" / "sac_residual.toml")], "--algo"),
    ("train-seed-negative", lambda t: ["--seed", "-3"], "--seed"),
    ("train-seed-not-an-integer", lambda t: ["--seed", "1.5"], "--seed"),
    ("train-steps-zero", lambda t: ["--steps", "0"], "--steps"),
    ("train-n-envs-zero", lambda t: ["--n-envs", "0"], "--n-envs"),
    ("train-set-without-equals", lambda t: ["--set", "nonsense"], "--set"),
    ("train-set-unknown-table", lambda t: ["--set", "modle.gamma=0.9"], "--set"),
    ("train-set-empty-key", lambda t: ["--set", "model.=0.9"], "--set"),
    ("train-set-bad-value", lambda t: ["--set", "train.n_envs=abc"], "train.n_envs"),
    ("train-set-nan", lambda t: ["--set", "model.gamma=nan"], "model.gamma"),
    ("train-set-unknown-key", lambda t: ["--set", "train.stepz=5"], "stepz"),
    ("train-out-under-a-file", lambda t: ["--out", str(_file(t) / "sub")], "--out"),
    ("train-out-is-a-file", lambda t: ["--out", str(_file(t))], "--out"),
    ("train-out-under-proc", lambda t: ["--out", "/proc/twolink-out"], "--out"),
    ("train-resume-missing-folder", lambda t: ["--resume", str(t / "none")], "--resume"),
    ("train-resume-not-a-run", lambda t: ["--resume", str(t)], "config.toml"),
    ("train-resume-with-config-flags", lambda t: ["--resume", str(t), "--steps", "5"],
     "--steps"),
]


@pytest.mark.parametrize("make_argv, names", [c[1:] for c in TRAIN_CASES],
                         ids=[c[0] for c in TRAIN_CASES])
def test_bad_train_flags(make_argv, names: str, tmp_path: Path, capsys) -> None:
    argv = make_argv(tmp_path)
    if "--out" not in argv and "--resume" not in argv:
        argv += ["--out", str(tmp_path / "o")]
    assert cli.train_main([*argv, "--no-progress"]) == 2
    err = capsys.readouterr().err
    _one_error_line(err)
    assert names in err


def test_resume_of_a_run_without_checkpoints(tmp_path: Path, capsys) -> None:
    cfg = load_config(path=_write(tmp_path, GOOD))
    (tmp_path / "run").mkdir()
    (tmp_path / "run" / "config.toml").write_text(tomli_w.dumps(cfg.to_dict()))
    with pytest.raises(ValueError, match="--resume: no complete checkpoint"):
        train(resume_config(tmp_path / "run"), tmp_path / "run", resume=True)
    assert cli.train_main(["--resume", str(tmp_path / "run")]) == 2
    _one_error_line(capsys.readouterr().err)


def test_algorithm_needs_a_box_action_space() -> None:
    venv = DummyVecEnv([lambda: gym.make("CartPole-v1")])  # Discrete(2) actions
    try:
        for algo in ("sac", "td3"):
            with pytest.raises(ValueError, match=f"algo {algo.upper()} needs a continuous"):
                build_model(load_config(algo, "residual"), venv)
    finally:
        venv.close()


# --- twolink evaluate -------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shipped() -> Path:
    return shipped_model()


def _agent_copy(tmp: Path, shipped: Path, *, zip_bytes: bytes | None = None,
                json_text: str | None = None, edit: dict | None = None) -> Path:
    """A copy of the shipped agent as tmp/agent.zip + .json, one part spoilt."""
    z, j = tmp / "agent.zip", tmp / "agent.json"
    if zip_bytes is None:
        shutil.copy(shipped.with_suffix(".zip"), z)
    else:
        z.write_bytes(zip_bytes)
    if json_text is None:
        data = json.loads(shipped.with_suffix(".json").read_text())
        data.update(edit or {})
        json_text = json.dumps(data)
    if json_text != "<none>":
        j.write_text(json_text)
    return tmp / "agent"


def _text(tmp: Path, name: str, text: str) -> Path:
    (tmp / name).write_text(text)
    return tmp / name


def _seen_world(shipped: Path) -> int:
    return json.loads(shipped.with_suffix(".json").read_text())["train"]["training_worlds"][0]


# (id, argv builder (tmp, shipped) -> argv, what the message must name, also via load_agent)
EVAL_CASES = [
    ("evaluate-model-missing-file", lambda t, s: ["--model", str(t / "nothing.zip")],
     "--model", True),
    ("evaluate-model-settings-json-missing",
     lambda t, s: ["--model", str(_agent_copy(t, s, json_text="<none>"))], "settings file",
     True),
    ("evaluate-model-not-a-zip",
     lambda t, s: ["--model", str(_agent_copy(t, s, zip_bytes=b"not a zip at all"))],
     "not a zip", True),
    ("evaluate-model-truncated-zip",
     lambda t, s: ["--model", str(_agent_copy(t, s, zip_bytes=s.with_suffix(".zip")
                                              .read_bytes()[:2000]))], "--model", True),
    ("evaluate-model-zip-of-another-algorithm",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={"algo": "td3"}))],
     "TD3 model", True),
    ("evaluate-model-settings-for-another-env",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={
         "env": "gains", "env_id": "twolink_gym/Gains-v0"}))], "do not make a", False),
    ("evaluate-model-settings-env-id-mismatch",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={"env_id": "twolink_gym/Gains-v0"}))],
     "env_id", True),
    ("evaluate-model-settings-unknown-algo",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={"algo": "a2c"}))], "algo", True),
    ("evaluate-model-settings-bad-action-dim",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={"action_dim": 0}))], "action_dim",
     True),
    ("evaluate-model-settings-wrong-format",
     lambda t, s: ["--model", str(_agent_copy(t, s, edit={"format": "other/9"}))], "format",
     True),
    ("evaluate-model-settings-malformed-json",
     lambda t, s: ["--model", str(_agent_copy(t, s, json_text="{\"algo\": "))], "--model",
     True),
    ("evaluate-model-settings-json-nan",
     lambda t, s: ["--model", str(_agent_copy(t, s, json_text="{\"action_dim\": NaN}"))],
     "non-finite", True),
    ("evaluate-model-settings-not-a-table",
     lambda t, s: ["--model", str(_agent_copy(t, s, json_text="[1, 2]"))], "--model", True),
    ("evaluate-model-shipped-unknown-name", lambda t, s: ["--model", "shipped:nothing"],
     "no shipped model", False),
    ("evaluate-seeds-used-in-training",
     lambda t, s: ["--model", "shipped", "--seeds", str(_seen_world(s))], "--seeds", False),
    ("evaluate-seeds-empty-zero-episodes", lambda t, s: ["--baseline", "ncsmc", "--seeds", ""],
     "--seeds", False),
    ("evaluate-seeds-negative", lambda t, s: ["--baseline", "ncsmc", "--seeds", "-3"],
     "--seeds", False),
    ("evaluate-seeds-reversed-range", lambda t, s: ["--baseline", "ncsmc", "--seeds", "9-1"],
     "--seeds", False),
    ("evaluate-seeds-not-integers", lambda t, s: ["--baseline", "ncsmc", "--seeds", "a,b"],
     "--seeds", False),
    ("evaluate-duration-zero", lambda t, s: ["--baseline", "ncsmc", "--duration", "0"],
     "--duration", False),
    ("evaluate-duration-nan", lambda t, s: ["--baseline", "ncsmc", "--duration", "nan"],
     "--duration", False),
    ("evaluate-duration-inf", lambda t, s: ["--baseline", "ncsmc", "--duration", "inf",
                                            "--seeds", "5"], "--duration", False),
    ("evaluate-decision-period-zero",
     lambda t, s: ["--baseline", "ncsmc", "--decision-period", "0", "--seeds", "5"],
     "decision_period", False),
    ("evaluate-nothing-to-evaluate", lambda t, s: [], "--model", False),
    ("evaluate-baseline-unknown", lambda t, s: ["--baseline", "lqr"], "--baseline", False),
    ("evaluate-baseline-twice", lambda t, s: ["--baseline", "smc", "--baseline", "smc"],
     "--baseline", False),
    ("evaluate-gains-missing-file",
     lambda t, s: ["--baseline", f"pd={t / 'missing.json'}"], "no such file", False),
    ("evaluate-gains-malformed-toml",
     lambda t, s: ["--baseline", "pd=" + str(_text(t, "g.toml", "Kp = "))], "not valid TOML",
     False),
    ("evaluate-gains-unknown-name",
     lambda t, s: ["--baseline", "pd=" + str(_text(t, "g.toml", "Kp = 1.0\nKd = 1.0\nKi = 1.0"))],
     "Ki", False),
    ("evaluate-gains-nan",
     lambda t, s: ["--baseline", "pd=" + str(_text(t, "g.toml", "Kp = nan\nKd = 1.0"))], "Kp",
     False),
    ("evaluate-scenario-unknown",
     lambda t, s: ["--baseline", "ncsmc", "--scenario", "nope", "--seeds", "5"], "scenario",
     False),
    ("evaluate-model-scenario-unknown",
     lambda t, s: ["--model", "shipped", "--scenario", "nope", "--seeds", "100"], "--scenario",
     False),
    ("evaluate-gains-without-one-baseline", lambda t, s: ["--gains", "g.json"], "--baseline",
     False),
    ("evaluate-figure-seed-not-evaluated",
     lambda t, s: ["--baseline", "ncsmc", "--seeds", "1,2", "--figure-seed", "5"],
     "--figure-seed", False),
    ("evaluate-out-under-a-file", lambda t, s: ["--baseline", "ncsmc", "--out",
                                                str(_file(t) / "sub")], "--out", False),
    ("evaluate-json-under-a-file", lambda t, s: ["--baseline", "ncsmc", "--json",
                                                 str(_file(t) / "sub" / "s.json")], "--json",
     False),
]


@pytest.mark.parametrize("make_argv, names, api", [c[1:] for c in EVAL_CASES],
                         ids=[c[0] for c in EVAL_CASES])
def test_bad_evaluate_input(make_argv, names: str, api: bool, shipped: Path, tmp_path: Path,
                            capsys) -> None:
    argv = make_argv(tmp_path, shipped)
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "eval")]
    assert cli.evaluate_main([*argv, "--no-figure"]) == 2
    err = capsys.readouterr().err
    _one_error_line(err)
    assert names in err
    assert not (tmp_path / "eval" / "table.md").exists()  # refused before any episode
    if api:  # the same through the public loader
        with pytest.raises(ValueError, match="--model") as exc:
            load_agent(argv[argv.index("--model") + 1])
        assert names in str(exc.value)


def test_installed_twolink_script_reports_bad_input_in_one_line(tmp_path: Path) -> None:
    exe = Path(sys.executable).with_name("twolink")
    assert exe.is_file(), exe
    r = subprocess.run([str(exe), "train", "--config", str(tmp_path / "missing.toml"),
                        "--out", str(tmp_path / "o")], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip() == (f"twolink train: error: --config: no such file "
                                f"'{tmp_path / 'missing.toml'}'")


def test_case_ids_are_unique() -> None:
    ids = [c[0] for c in CONFIG_CASES + TRAIN_CASES + EVAL_CASES]
    assert len(ids) == len(set(ids)) >= 12
