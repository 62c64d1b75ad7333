"""The library API of agents: ``agents.train`` -> TrainRun, ``agents.evaluate`` -> EvaluationReport.

Runs are smoke-sized as in tests/test_agents.py (300 env steps, 1 s episodes, 16x16
networks): they check that the library returns what the commands print and write, not
learning.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import stable_baselines3
import torch

import agents
import twolink_gym as tg
from agents import cli
from agents.config import load_config
from agents.episodes import baseline_entry, run_episodes
from agents.model_io import load_agent
from agents.vec_env import make_sb3_vec_env

TINY = ["env_kwargs.duration=1.0", "train.eval_seeds=[1000,1001]", "train.eval_freq=200",
        "train.checkpoint_freq=200", "policy.net_arch=[16,16]", "model.learning_starts=100",
        "model.batch_size=32", "model.train_freq=16", "model.gradient_steps=4"]


def _train(out: Path, seed: int = 3) -> agents.TrainRun:
    return agents.train(algo="sac", env="residual", steps=300, seed=seed, n_envs=2, out=out,
                        overrides=TINY)


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> agents.TrainRun:
    return _train(tmp_path_factory.mktemp("api") / "sac")


def _params(model) -> dict[str, np.ndarray]:
    return {k: v.detach().cpu().numpy().copy() for k, v in model.policy.state_dict().items()}


# --- agents.train -------------------------------------------------------------------------------


def test_train_returns_a_run_whose_files_exist_and_whose_model_predicts(run) -> None:
    assert isinstance(run, agents.TrainRun)
    for agent in (run.best, run.final):
        assert agent.with_suffix(".zip").is_file() and agent.with_suffix(".json").is_file()
    for f in (run.curve, run.figure, run.summary_path, run.out / "config.toml"):
        assert f.is_file(), f
    assert run.summary == json.loads(run.summary_path.read_text())
    assert run.summary["timesteps"] == int(run.model.num_timesteps) >= 300
    assert run.config.algo == "sac" and run.config.train.seed == 3
    assert run.config.train.progress_bar is False  # progress=False by default
    assert run.rows[0]["timesteps"] == 0 and run.rows[-1]["timesteps"] >= 300
    assert run.baseline["rms_error"] == run.rows[0]["val_rms_error"]  # zero-output start
    assert run.kept_row is not None and run.kept_row["kept"]
    assert run.training_worlds and run.wall_s > 0 and 0 <= run.eval_s <= run.wall_s
    # the versions, from the installed metadata, are the imported packages'
    versions = json.loads(run.best.with_suffix(".json").read_text())["versions"]
    assert versions["twolink-gym"] == tg.__version__ and versions["torch"] == torch.__version__
    assert versions["stable-baselines3"] == stable_baselines3.__version__
    obs = np.random.default_rng(0).uniform(-1, 1, (5, 20)).astype(np.float32)
    action, _ = run.model.predict(obs, deterministic=True)
    assert action.shape == (5, 2) and np.all(np.isfinite(action))


def test_same_seed_twice_gives_identical_parameters(run, tmp_path: Path) -> None:
    again = _train(tmp_path / "again")
    a, b = _params(run.model), _params(again.model)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert [r["val_rms_error"] for r in run.rows] == [r["val_rms_error"] for r in again.rows]
    assert not all(np.array_equal(v, np.zeros_like(v)) for v in a.values())


def test_train_refuses_bad_arguments_before_any_episode(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="steps must be an integer >= 1, got 0"):
        agents.train(steps=0, out=tmp_path / "a")
    with pytest.raises(ValueError, match="seed must be an integer >= 0"):
        agents.train(seed=-1, out=tmp_path / "a")
    with pytest.raises(ValueError, match="does not take steps"):
        agents.train(out=tmp_path, resume=True, steps=5)
    with pytest.raises(ValueError, match="resume needs out"):
        agents.train(resume=True)
    cfg = load_config("sac", "residual")
    with pytest.raises(ValueError, match="algo 'ppo' disagrees"):
        agents.train(cfg, algo="ppo", out=tmp_path / "a")
    assert not (tmp_path / "a" / "summary.json").exists()


# --- agents.evaluate ----------------------------------------------------------------------------


def _same_results(a, b) -> None:
    assert a.seeds == b.seeds and a.steps == b.steps
    for k in a.metrics:
        np.testing.assert_array_equal(a.metrics[k], b.metrics[k], err_msg=k)
    np.testing.assert_array_equal(a.returns, b.returns)
    np.testing.assert_array_equal(a.diverged, b.diverged)


def test_evaluate_returns_the_table_the_command_prints(tmp_path: Path, capsys) -> None:
    argv = ["--baseline", "smc", "--scenario", "uncertain", "--seeds", "7,8", "--duration",
            "1", "--no-figure", "--out", str(tmp_path / "cli")]
    assert cli.evaluate_main(argv) == 0
    printed = capsys.readouterr().out
    report = agents.evaluate(baselines=["smc"], scenario="uncertain", seeds=[7, 8],
                             duration=1.0, out=tmp_path / "api", figure=False)
    assert isinstance(report, agents.EvaluationReport)
    assert printed.startswith(report.table + "\n" + report.interval_table)
    files = ("table.md", "table.csv", "episodes.csv", "results.json", "intervals.md",
             "intervals.csv")
    assert printed.splitlines()[-1] == "wrote " + ", ".join(
        str(tmp_path / "cli" / f) for f in files)
    assert set(report.paths) == set(files)
    for name, path in report.paths.items():
        cli_text = (tmp_path / "cli" / name).read_text()
        if name == "results.json":  # only the recorded command differs
            cli_data, api_data = json.loads(cli_text), json.loads(path.read_text())
            assert cli_data.pop("command").startswith("twolink evaluate --baseline smc")
            assert api_data.pop("command") is None
            assert cli_data == api_data
        else:
            assert path.read_text() == cli_text, name
    assert list(report.results) == ["NCSMC (paper gains)", "SMC (default gains)"]
    assert report.reference == "NCSMC (paper gains)" and not report.diverged


def test_evaluate_results_equal_a_direct_run_episodes(run, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    report = agents.evaluate(models=[run.best], baselines=[("pd", None)], seeds=[100, 101],
                             out=out, summary_json=tmp_path / "s.json")
    assert (out / "episode.png").is_file() and report.paths["json"] == tmp_path / "s.json"
    names = list(report.results)
    assert names[:2] == ["NCSMC (paper gains)", "PD (default gains)"]
    assert names[2] == "SAC residual (best_model)"
    model, settings = load_agent(run.best)
    direct = run_episodes(model, settings.env_id, settings.env_kwargs, [100, 101],
                          record_seed=100)
    _same_results(report.results[names[2]], direct)
    for name, ctrl in zip(names[:2], ("ncsmc", "pd"), strict=True):  # on the agent's worlds
        e = baseline_entry(ctrl, settings.env_kwargs)
        _same_results(report.results[name],
                      run_episodes(e.policy, e.env_id, e.env_kwargs, [100, 101]))
    summary = json.loads((tmp_path / "s.json").read_text())
    assert [p["name"] for p in summary["policies"]] == names


def test_evaluate_refuses_bad_arguments_before_any_episode(run, tmp_path: Path) -> None:
    out = tmp_path / "eval"
    with pytest.raises(ValueError, match="--model PATH and/or --baseline"):
        agents.evaluate(out=out)
    with pytest.raises(ValueError, match="not one value"):
        agents.evaluate(models="shipped", out=out)
    with pytest.raises(ValueError, match="--seeds"):
        agents.evaluate(baselines=["pd"], seeds=[], out=out)
    with pytest.raises(ValueError, match="used in training"):
        agents.evaluate(models=[run.best], seeds=[run.training_worlds[0]], out=out)
    with pytest.raises(ValueError, match="--gains needs exactly one"):
        agents.evaluate(baselines=["pd", "smc"], gains="g.json", out=out)
    assert not (out / "table.md").exists()


# --- the package stays light; the SB3 adapter lives in agents ------------------------------------


def test_import_agents_imports_neither_torch_nor_sb3() -> None:
    code = ("import sys, agents, agents.cli\n"
            "assert callable(agents.train) and callable(agents.evaluate)\n"
            "heavy = sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules)\n"
            "print(heavy)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "[]"


def test_sb3_adapter_is_in_agents_and_drops_pending_seeds() -> None:
    assert importlib.util.find_spec("twolink_gym.envs.sb3") is None
    env = make_sb3_vec_env("twolink_gym/Residual-v0", n_envs=2, seed=5, duration=0.2)
    try:
        assert env.pending_seeds == [5, 6]
        env.reset()
        first = [info["scenario_seed"] for info in env.reset_infos]
        assert env.pending_seeds == [None, None]  # used once
        assert env.seed(5) == [5, 6]
        env.drop_pending_seeds()
        env.reset()  # continues each arm's generator instead of seeding it again
        assert [info["scenario_seed"] for info in env.reset_infos] != first
    finally:
        env.close()
