"""agents/: configs, training smoke runs (SAC, TD3, PPO), save/load, evaluation outputs, CLI.

Training runs are tiny (a few hundred env steps, 1 s episodes, small networks): they check the
plumbing and the exact properties (zero-output start = the baseline bit for bit, same seed =
same model, saved = loaded), not learning.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from agents import cli
from agents.algorithms import build_model
from agents.config import (
    ALGOS,
    CONFIG_DIR,
    AgentConfig,
    load_config,
    parse_override,
    parse_seeds,
)
from agents.model_io import AgentSettings, load_agent, load_settings, save_agent, shipped_model
from agents.selection import selection_key
from agents.vec_env import make_sb3_vec_env

TINY = ["--set", "env_kwargs.duration=1.0", "--set", "train.eval_seeds=[1000,1001]",
        "--set", "train.eval_freq=200", "--set", "train.checkpoint_freq=200",
        "--set", "policy.net_arch=[16,16]", "--n-envs", "2", "--no-progress"]
ALGO_SETS = {
    "sac": ["--set", "model.learning_starts=100", "--set", "model.batch_size=32",
            "--set", "model.train_freq=16", "--set", "model.gradient_steps=4"],
    "td3": ["--set", "model.learning_starts=100", "--set", "model.batch_size=32",
            "--set", "model.train_freq=16", "--set", "model.gradient_steps=4"],
    "ppo": ["--set", "model.n_steps=64", "--set", "model.batch_size=64",
            "--set", "model.n_epochs=2"],
}


def _train(tmp: Path, algo: str, seed: int = 3, steps: int = 300, extra=()) -> Path:
    out = tmp / f"{algo}_{seed}"
    argv = ["--env", "residual", "--algo", algo, "--steps", str(steps), "--seed", str(seed),
            "--out", str(out), *TINY, *ALGO_SETS[algo], *extra]
    assert cli.train_main(argv) == 0
    return out


@pytest.fixture(scope="module")
def sac_run(tmp_path_factory) -> Path:
    return _train(tmp_path_factory.mktemp("sac"), "sac")


# --- config ---------------------------------------------------------------------------------


def test_every_config_file_loads() -> None:
    files = sorted(CONFIG_DIR.glob("*.toml"))
    assert {f.stem for f in files} >= {"sac_residual", "td3_residual", "ppo_residual",
                                       "sac_gains", "ppo_gains", "sac_torque"}
    for f in files:  # <algo>_<env>.toml, or <algo>_<env>_<variant>.toml (--config FILE)
        algo, env, *variant = f.stem.split("_")
        cfg = load_config(path=f) if variant else load_config(algo, env)
        assert cfg.algo == algo and cfg.env == env
        assert AgentConfig.from_dict(cfg.to_dict()) == cfg  # round trip
        assert not set(cfg.train.eval_seeds) & set(range(100, 110))


def test_overrides_and_seeds() -> None:
    cfg = load_config("sac", "residual", overrides=["model.gamma=0.9", "train.steps=77",
                                                    "policy.net_arch=[8, 8]",
                                                    "env_kwargs.scenario=paper"])
    assert cfg.model["gamma"] == 0.9 and cfg.train.steps == 77
    assert cfg.policy["net_arch"] == [8, 8] and cfg.env_kwargs["scenario"] == "paper"
    assert parse_override("init.log_std=-2") == ("init", "log_std", -2)
    assert parse_seeds("100-103") == (100, 101, 102, 103)
    assert parse_seeds("5,1,9") == (5, 1, 9)
    for bad in ("9-5", "a", "", "1,1", "-3"):
        with pytest.raises(ValueError, match="seeds"):
            parse_seeds(bad)
    with pytest.raises(ValueError, match="train.steps"):
        load_config("sac", "residual", overrides=["train.steps=0"])
    with pytest.raises(ValueError, match="unknown train setting"):
        load_config("sac", "residual", overrides=["train.stepz=5"])
    with pytest.raises(ValueError, match="unknown table"):
        parse_override("modle.gamma=0.9")


def test_selection_key_orders_by_the_done_when_criterion() -> None:
    ref_rms, ref_tv = 0.1, 400.0
    beats = selection_key(0.05, 399.0, ref_rms, ref_tv)
    baseline = selection_key(0.1, 400.0, ref_rms, ref_tv)
    chatters = selection_key(0.02, 401.0, ref_rms, ref_tv)  # tracks best but chatters more
    diverged = selection_key(0.01, 1.0, ref_rms, ref_tv, diverged=True)
    assert beats < baseline < chatters < diverged
    assert selection_key(0.05, 420.0, ref_rms, ref_tv, tv_margin=1.1) < baseline


def test_selection_by_cost_weighs_tracking_and_chattering_alike() -> None:
    ref_rms, ref_tv = 0.1, 300.0

    def cost(rms, tv, **kw):
        return selection_key(rms, tv, ref_rms, ref_tv, rule="cost", **kw)

    half_rms = cost(0.05, 270.0)      # J = 0.5 + 0.9 = 1.4
    both = cost(0.06, 120.0)          # J = 0.6 + 0.4 = 1.0
    assert both < half_rms < cost(0.1, 300.0)  # the baseline: J = 2, still admissible
    assert cost(0.1, 300.0) == (0, 2.0)
    # worse than the baseline on either measure: not admissible, however low its J
    assert cost(0.11, 30.0)[0] == 1 and cost(0.01, 301.0)[0] == 1
    assert cost(0.1, 300.0) < cost(0.01, 301.0) < cost(0.01, 1.0, diverged=True)
    # the rule "tracking" keeps the other one
    assert selection_key(0.05, 270.0, ref_rms, ref_tv) < selection_key(0.06, 120.0, ref_rms,
                                                                      ref_tv)
    with pytest.raises(ValueError, match="train.selection"):
        selection_key(0.1, 1.0, 0.1, 1.0, rule="best")
    with pytest.raises(ValueError, match="train.selection"):
        load_config("sac", "residual", overrides=['train.selection="best"'])


# --- training --------------------------------------------------------------------------------


@pytest.mark.parametrize("algo", ALGOS)
def test_training_smoke_starts_at_the_baseline(algo: str, tmp_path: Path, sac_run: Path) -> None:
    out = sac_run if algo == "sac" else _train(tmp_path, algo)
    for name in ("best_model", "final_model"):
        assert (out / f"{name}.zip").is_file() and (out / f"{name}.json").is_file()
    assert list((out / "checkpoints").glob("step_*.zip"))
    assert (out / "training_curve.png").stat().st_size > 10_000
    assert list((out / "tb").rglob("events.out.tfevents.*"))
    summary = json.loads((out / "summary.json").read_text())
    assert summary["timesteps"] >= 300
    assert summary["training_worlds_in_held_out_sets"] == []
    rows = (out / "curve.csv").read_text().splitlines()
    assert len(rows) >= 3  # header, step 0, ... end
    first = dict(zip(rows[0].split(","), rows[1].split(","), strict=True))
    # the zero-initialised policy IS the baseline: step 0's validation equals simulate()
    m = [tg.simulate("ncsmc", scenario="uncertain", seed=s, duration=1.0).metrics
         for s in (1000, 1001)]
    assert float(first["timesteps"]) == 0
    assert float(first["val_rms_error"]) == np.mean([x["rms_error"] for x in m])
    assert float(first["val_tv_rate"]) == np.mean([x["tv_rate"] for x in m])
    assert summary["baseline_validation"]["rms_error"] == float(first["val_rms_error"])
    settings = json.loads((out / "best_model.json").read_text())
    assert settings["env_kwargs"]["action_filter_hz"] == 5.0
    assert settings["env_kwargs"]["residual_scale"] == 5.0
    assert settings["train"]["seed"] == 3 and settings["train"]["training_worlds"]


@pytest.mark.parametrize("env, algo", [("gains", "ppo"), ("torque", "sac")])
def test_training_smoke_other_envs(env: str, algo: str, tmp_path: Path) -> None:
    out = tmp_path / env
    argv = ["--env", env, "--algo", algo, "--steps", "256", "--out", str(out), *TINY,
            *ALGO_SETS[algo]]
    assert cli.train_main(argv) == 0
    summary = json.loads((out / "summary.json").read_text())
    ref = summary["baseline_validation"]
    # the validation baseline is the agent's action 0 on gains (the centre of the ranges: the
    # tuned gains of ppo_gains.toml), NCSMC with the paper's gains on torque
    cfg = load_config(algo, env)
    expect = (tg.Gains(**{k: float(np.sqrt(lo * hi)) for k, (lo, hi) in
                          cfg.env_kwargs["gain_ranges"].items()}) if env == "gains"
              else tg.Gains())
    runs = [tg.simulate("ncsmc", gains=expect, scenario=cfg.env_kwargs["scenario"], seed=s,
                        duration=1.0).metrics for s in (1000, 1001)]
    np.testing.assert_allclose(ref["rms_error"], np.mean([r["rms_error"] for r in runs]),
                               rtol=1e-9)
    assert (out / "best_model.zip").is_file()


def test_same_seed_same_model(tmp_path: Path, sac_run: Path) -> None:
    again = _train(tmp_path, "sac")
    assert (again / "curve.csv").read_text().split("\n")[1:] != []
    a = [line.split(",")[2:] for line in (sac_run / "curve.csv").read_text().splitlines()]
    b = [line.split(",")[2:] for line in (again / "curve.csv").read_text().splitlines()]
    assert a == b  # every validation metric, bit for bit (wall time left out)


# --- save / load -----------------------------------------------------------------------------


def test_save_load_round_trip_gives_identical_actions(tmp_path: Path) -> None:
    cfg = load_config("td3", "residual", overrides=["policy.net_arch=[16,16]",
                                                    "init.zero_last_layer=false"])
    venv = make_sb3_vec_env("twolink_gym/Residual-v0", 2, seed=0, scenario="uncertain")
    try:
        model = build_model(cfg, venv)
    finally:
        venv.close()
    settings = AgentSettings(algo="td3", env="residual", env_id="twolink_gym/Residual-v0",
                             env_kwargs={"scenario": "uncertain"},
                             observation_layout={"names": [f"x{i}" for i in range(20)]},
                             action_dim=2,
                             train={"seed": 0})
    save_agent(model, tmp_path / "agent", settings)
    loaded, back = load_agent(tmp_path / "agent.zip")
    assert back.to_dict() == settings.to_dict()
    assert load_settings(tmp_path / "agent.json").train == {"seed": 0}
    obs = np.random.default_rng(0).uniform(-2, 2, (64, 20)).astype(np.float32)
    a1, _ = model.predict(obs, deterministic=True)
    a2, _ = loaded.predict(obs, deterministic=True)
    assert np.abs(a1).max() > 1e-3  # not the zero policy: the comparison means something
    np.testing.assert_array_equal(a1, a2)


def test_agent_settings_with_the_old_version_keys_still_load(tmp_path: Path) -> None:
    """Agents saved before the versions came from package metadata key them by module name
    (``twolink_gym``, ``stable_baselines3``); the shipped one does. Such a file loads, its
    versions as written, and the settings are those of the shipped file."""
    data = json.loads(shipped_model().with_suffix(".json").read_text())
    old = {"twolink_gym": "0.1.0", "stable_baselines3": "2.9.2", "torch": "2.13.0+cpu",
           "gymnasium": "1.4.0"}
    data["versions"] = old
    (tmp_path / "agent.json").write_text(json.dumps(data))  # the JSON is read, not the zip
    settings = load_settings(tmp_path / "agent")
    assert settings.versions == old
    assert settings.to_dict() == {**data, "versions": old}


# --- evaluation ------------------------------------------------------------------------------


def test_evaluate_outputs_agent_beside_baselines(tmp_path: Path, sac_run: Path) -> None:
    gains = tmp_path / "tuned.json"
    tg.Gains(k1=500.0, mu2=30.0).save(gains)
    out = tmp_path / "eval"
    rc = cli.evaluate_main(["--model", str(sac_run / "best_model.zip"), "--baseline", "ncsmc",
                            "--gains", str(gains), "--seeds", "100,101", "--duration", "1",
                            "--out", str(out), "--json", str(tmp_path / "s.json")])
    assert rc == 0
    for f in ("table.md", "table.csv", "episodes.csv", "results.json", "episode.png"):
        assert (out / f).is_file(), f
    summary = json.loads((tmp_path / "s.json").read_text())
    names = [p["name"] for p in summary["policies"]]
    assert names[0] == "NCSMC (paper gains)" and names[1] == f"NCSMC ({gains})"
    assert names[2].startswith("SAC residual")
    for p, gains_used in zip(summary["policies"][:2], (tg.Gains(), tg.Gains.load(gains)),
                             strict=True):
        runs = [tg.simulate("ncsmc", gains=gains_used, scenario="uncertain", seed=s,
                            duration=1.0).metrics for s in (100, 101)]
        np.testing.assert_array_equal(p["rms_error"], np.mean([r["rms_error"] for r in runs], 0))
        np.testing.assert_array_equal(p["tv_rate"], np.mean([r["tv_rate"] for r in runs], 0))
    table = (out / "table.md").read_text()
    assert "NCSMC (paper gains)" in table and "rms_error" in table and "tv_rate" in table
    csv_rows = (out / "episodes.csv").read_text().splitlines()
    assert len(csv_rows) == 1 + 3 * 2 * 2  # policies x seeds x joints


def test_evaluate_several_baselines_without_a_model(tmp_path: Path) -> None:
    gains = tmp_path / "pd.toml"
    tg.PDGains(Kp=200.0, Kd=30.0).save(gains)
    rc = cli.evaluate_main(["--baseline", f"pd={gains}", "--baseline", "smc", "--scenario",
                            "uncertain", "--seeds", "7", "--duration", "1", "--no-figure",
                            "--out", str(tmp_path / "e"), "--json", str(tmp_path / "s.json")])
    assert rc == 0
    pols = json.loads((tmp_path / "s.json").read_text())["policies"]
    assert [p["name"] for p in pols] == ["NCSMC (paper gains)", f"PD ({gains})",
                                         "SMC (default gains)"]
    for p, (ctrl, g) in zip(pols, [("ncsmc", None), ("pd", tg.PDGains.load(gains)),
                                   ("smc", None)], strict=True):
        m = tg.simulate(ctrl, gains=g, scenario="uncertain", seed=7, duration=1.0).metrics
        np.testing.assert_array_equal(p["rms_error"], m["rms_error"])
        np.testing.assert_array_equal(p["tv_rate"], m["tv_rate"])


def test_evaluation_refuses_training_worlds(sac_run: Path, capsys) -> None:
    seen = json.loads((sac_run / "best_model.json").read_text())["train"]["training_worlds"][0]
    rc = cli.evaluate_main(["--model", str(sac_run), "--seeds", str(seen), "--no-figure",
                            "--duration", "1", "--out", str(sac_run / "eval_bad")])
    assert rc == 2
    assert "used in training" in capsys.readouterr().err


@pytest.mark.parametrize("main, argv, text", [
    (cli.train_main, ["--algo", "a2c"], "--algo"),
    (cli.train_main, ["--env", "residual", "--set", "nonsense"], "--set"),
    (cli.train_main, ["--set", "model.bogus=1", "--steps", "10", "--no-progress"],
     "bogus"),
    (cli.train_main, ["--steps", "-5"], "--steps"),
    (cli.train_main, ["--config", "/nonexistent.toml"], "no such file"),
    (cli.evaluate_main, [], "--model"),
    (cli.evaluate_main, ["--baseline", "ncsmc", "--seeds", "9-1"], "--seeds"),
    (cli.evaluate_main, ["--gains", "x.json"], "--baseline"),
    (cli.evaluate_main, ["--baseline", "lqr"], "--baseline"),
    (cli.evaluate_main, ["--baseline", "pd", "--baseline", "smc", "--gains", "g.json"],
     "NAME=FILE"),
    (cli.evaluate_main, ["--baseline", "pd=/nonexistent.json"], "no such file"),
    (cli.evaluate_main, ["--model", "/nonexistent/agent.zip"], "settings file"),
    (cli.evaluate_main, ["--baseline", "ncsmc", "--seeds", "1,2", "--figure-seed", "5"],
     "--figure-seed"),
])
def test_bad_flags_exit_2_with_a_clear_message(main, argv, text, capsys, tmp_path) -> None:
    assert main([*argv, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert text in err and "error" in err


def test_twolink_help_works_without_torch() -> None:
    code = ("import sys\n"
            "class Block:\n"
            "    def find_spec(self, name, path=None, target=None):\n"
            "        if name.split('.')[0] in ('torch', 'stable_baselines3'):\n"
            "            raise ModuleNotFoundError(name)\n"
            "sys.meta_path.insert(0, Block())\n"
            "from twolink_gym.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit as e:\n    assert e.code == 0\n"
            "import agents, agents.config  # no torch needed for these either\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    assert "train" in r.stdout and "evaluate" in r.stdout
