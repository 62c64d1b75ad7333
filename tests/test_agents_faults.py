"""agents/ faults and determinism.

- a training run SIGKILLed after its first checkpoint resumes (``twolink train --resume OUT``)
  from its newest complete checkpoint, skipping a half-written newer one, and ends with the
  full step count, loadable checkpoints and best model, the world stream continued;
- resuming the same checkpoint twice gives the same model bit for bit;
- the same seed gives bit-identical policy parameters after a few hundred steps (SAC, PPO), a
  different seed different ones.

Runs are tiny (1 s episodes, 16x16 networks, a few hundred to 1000 env steps).
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from gymnasium.utils import seeding

from agents import cli
from agents.algorithms import build_model
from agents.checkpoints import FORMAT, checkpoint_paths, newest_complete, prune
from agents.config import load_config
from agents.model_io import AgentSettings, load_agent, save_agent
from agents.training import resume_config
from agents.vec_env import make_sb3_vec_env
from twolink_gym.envs import SCENARIO_SEED_HIGH

TINY = ["--set", "env_kwargs.duration=1.0", "--set", "train.eval_seeds=[1000,1001]",
        "--set", "policy.net_arch=[16,16]", "--n-envs", "2", "--no-progress"]
SAC = ["--set", "model.learning_starts=100", "--set", "model.batch_size=32",
       "--set", "model.train_freq=16", "--set", "model.gradient_steps=4",
       "--set", "model.buffer_size=5000"]
PPO = ["--set", "model.n_steps=64", "--set", "model.batch_size=64", "--set", "model.n_epochs=2"]
STEPS, SEED = 800, 3


def _params(path: Path) -> dict[str, np.ndarray]:
    model, _ = load_agent(path)
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


def _same(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> bool:
    return a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory) -> Path:
    """A SAC run SIGKILLed right after its first complete checkpoint."""
    out = tmp_path_factory.mktemp("kill") / "run"
    argv = ["--env", "residual", "--algo", "sac", "--steps", str(STEPS), "--seed", str(SEED),
            "--out", str(out), "--set", "train.eval_freq=200",
            "--set", "train.checkpoint_freq=200", *TINY, *SAC]
    code = f"from agents.cli import train_main; raise SystemExit(train_main({argv!r}))"
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    t0 = time.monotonic()
    try:
        while not list((out / "checkpoints").glob("step_*.resume.json")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() - t0 < 120, "no checkpoint within 120 s"
            time.sleep(0.01)
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / "summary.json").exists() and not (out / "final_model.zip").exists()
    return out


def _plant_half_written_checkpoint(ckdir: Path, n: int) -> None:
    """What a kill in the middle of checkpoint n leaves: its agent (here garbage) and a temp
    file, no state file."""
    (ckdir / f"step_{n}.zip").write_bytes(b"PK\x03\x04 truncated")
    (ckdir / f"step_{n}.json").write_text("{")
    (ckdir / f".step_{n}.replay.tmp-1-abcd.pkl").write_bytes(b"\x80half")


def test_killed_training_resumes_from_its_last_checkpoint(killed_run: Path,
                                                          tmp_path: Path) -> None:
    ckdir = killed_run / "checkpoints"
    n0, _ = newest_complete(ckdir, off_policy=True)
    assert 0 < n0 < STEPS
    _plant_half_written_checkpoint(ckdir, n0 + 200)
    twin = tmp_path / "twin"
    shutil.copytree(killed_run, twin)

    assert cli.train_main(["--resume", str(killed_run), "--no-progress"]) == 0
    summary = json.loads((killed_run / "summary.json").read_text())
    assert STEPS <= summary["timesteps"] < STEPS + 32  # one train_freq round of 16 x 2 arms
    assert [r["from_step"] for r in summary["resumes"]] == [n0]
    assert summary["command"].startswith("twolink train --env residual")  # the original run
    rows = [line.split(",") for line in (killed_run / "curve.csv").read_text().splitlines()]
    steps = [int(r[0]) for r in rows[1:]]
    assert steps == sorted(set(steps)) and steps[0] == 0 and steps[-1] == summary["timesteps"]
    assert set(range(0, STEPS + 1, 200)) <= set(steps)  # validation every 200 steps, no gap

    # every checkpoint (the planted garbage one was overwritten) and the kept model load
    for z in sorted(ckdir.glob("step_*.zip")):
        if ".best" not in z.name:
            model, settings = load_agent(z)
            assert model.num_timesteps == settings.train["timesteps"] == int(z.stem[5:])
    best, settings = load_agent(killed_run / "best_model")
    kept = summary["kept"]
    assert settings.train["timesteps"] == kept["timesteps"]
    n_last, _ = newest_complete(ckdir, off_policy=True)
    assert n_last == max(s for s in range(0, STEPS + 1, 200) if s <= summary["timesteps"])
    assert len(list(ckdir.glob("step_*.replay.pkl"))) == 1  # older buffers pruned

    # the world stream continued: arm i's worlds are the first draws of its generator
    # (seed + i), each once; a resume that re-seeded would repeat worlds, one that lost the
    # generators would draw worlds off the stream
    worlds = json.loads((killed_run / "final_model.json").read_text())["train"][
        "training_worlds"]
    assert len(worlds) == len(set(worlds)) > STEPS // 100  # 100 decisions per episode
    used = 0
    for i in range(2):
        g, _ = seeding.np_random(SEED + i)
        stream = [int(g.integers(SCENARIO_SEED_HIGH)) for _ in range(100)]
        k = sum(s in worlds for s in stream)
        assert set(stream[:k]) <= set(worlds)
        used += k
    assert used == len(worlds)

    # the same checkpoint resumed again gives the same model, bit for bit
    assert cli.train_main(["--resume", str(twin), "--no-progress"]) == 0
    assert _same(_params(killed_run / "final_model"), _params(twin / "final_model"))
    a, b = ([line.split(",")[:1] + line.split(",")[2:]  # all but the wall time
             for line in (d / "curve.csv").read_text().splitlines()] for d in (killed_run, twin))
    assert a == b


def test_resume_refuses_a_finished_or_foreign_folder(killed_run: Path, tmp_path: Path,
                                                     capsys) -> None:
    assert cli.train_main(["--resume", str(tmp_path / "nothing")]) == 2
    assert "--resume" in capsys.readouterr().err
    (tmp_path / "empty").mkdir()
    assert cli.train_main(["--resume", str(tmp_path / "empty")]) == 2
    assert "config.toml" in capsys.readouterr().err
    assert cli.train_main(["--resume", str(killed_run), "--seed", "4"]) == 2
    assert "--seed" in capsys.readouterr().err


# --- determinism --------------------------------------------------------------------------------


def _train_params(out: Path, algo: str, seed: int) -> dict[str, np.ndarray]:
    argv = ["--env", "residual", "--algo", algo, "--steps", "300", "--seed", str(seed),
            "--out", str(out), "--set", "train.eval_freq=0", "--set", "train.checkpoint_freq=0",
            *TINY, *(SAC if algo == "sac" else PPO)]
    assert cli.train_main(argv) == 0
    return _params(out / "final_model")


def _initial_params(out: Path) -> dict[str, np.ndarray]:
    """The policy the run in ``out`` started from (same config and seed, not trained)."""
    cfg = resume_config(out)
    venv = make_sb3_vec_env(cfg.env_id, cfg.train.n_envs, seed=cfg.train.seed,
                            **cfg.env_kwargs)
    try:
        model = build_model(cfg, venv)
    finally:
        venv.close()
    return {k: v.detach().numpy().copy() for k, v in model.policy.state_dict().items()}


@pytest.mark.parametrize("algo", ["sac", "ppo"])
def test_same_seed_gives_bit_identical_first_updates(algo: str, tmp_path: Path) -> None:
    # SB3's set_random_seed (python, numpy, torch, action space) + the envs' seeds suffice on
    # CPU with train.torch_threads = 1 (the shipped configs' value)
    assert load_config(algo, "residual").train.torch_threads == 1
    a = _train_params(tmp_path / "a", algo, 5)
    b = _train_params(tmp_path / "b", algo, 5)
    c = _train_params(tmp_path / "c", algo, 6)
    assert json.loads((tmp_path / "a" / "summary.json").read_text())["timesteps"] >= 300
    assert _same(a, b)  # every parameter of the policy, bit for bit
    assert not _same(a, c)
    # training moved them: the comparison is not between two untouched initialisations
    start = _initial_params(tmp_path / "a")
    assert start.keys() == a.keys()
    moved = [k for k in a if not np.array_equal(a[k], start[k])]
    assert len(moved) >= len(a) // 2, moved


def test_checkpoint_completeness_and_pruning(tmp_path: Path) -> None:
    def make(n: int, skip: str = "") -> None:
        for k, p in checkpoint_paths(tmp_path, n).items():
            if k != skip:
                p.write_text(json.dumps({"format": FORMAT, "best_row": {"timesteps": 0}})
                             if k == "state" else "x")

    make(100)
    make(200, skip="replay")  # killed before its replay buffer: incomplete for SAC, not PPO
    make(300, skip="state")  # killed before its state file: incomplete
    assert newest_complete(tmp_path, off_policy=True)[0] == 100
    assert newest_complete(tmp_path, off_policy=False)[0] == 200
    prune(tmp_path, 200)
    assert newest_complete(tmp_path, off_policy=False)[0] == 200
    assert checkpoint_paths(tmp_path, 100)["zip"].is_file()  # the agent stays
    assert not checkpoint_paths(tmp_path, 100)["replay"].exists()
    prune(tmp_path, None)  # a new run in the folder
    with pytest.raises(ValueError, match="no complete checkpoint"):
        newest_complete(tmp_path, off_policy=False)


def test_a_failing_model_save_leaves_the_previous_agent(tmp_path: Path) -> None:
    """A writer that dies half-way (here: raises after writing part of the zip) leaves the
    previous model and settings untouched and no temporary file (atomic_output)."""
    cfg = load_config("sac", "residual", overrides=["policy.net_arch=[8,8]"])
    venv = make_sb3_vec_env(cfg.env_id, 1, seed=0)
    try:
        model = build_model(cfg, venv)
    finally:
        venv.close()
    names = [f"x{i}" for i in range(20)]
    settings = AgentSettings(algo="sac", env="residual", env_id=cfg.env_id, env_kwargs={},
                             observation_layout={"names": names}, action_dim=2)
    save_agent(model, tmp_path / "best_model", settings)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    class Dies:
        def __getattr__(self, name):
            return getattr(model, name)

        def save(self, path):
            Path(path).write_bytes(b"PK\x03\x04 half a zip")
            raise KeyboardInterrupt  # what a kill looks like to Python code

    with pytest.raises(KeyboardInterrupt):
        save_agent(Dies(), tmp_path / "best_model", settings)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before
    load_agent(tmp_path / "best_model")
