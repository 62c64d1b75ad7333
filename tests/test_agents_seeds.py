"""Seeds as an axis (twolink train --seeds, the median seed), the IQM and bootstrap intervals
(agents.aggregate), several models per policy in twolink evaluate, and the shift family.

Training runs are tiny (300 env steps, 1 s episodes, 16-unit networks): they check the
plumbing and the exact properties (same seeds -> the same models, in turn or in parallel
processes), not learning.
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from rliable import library as rly
from rliable import metrics

import agents
import agents.api as api
import twolink_gym as tg
from agents import aggregate, cli
from agents.episodes import run_episodes
from agents.model_io import load_agent, load_settings, shipped_model
from agents.seeds import SeedRun, median_seed
from twolink_gym.cli import main
from twolink_gym.shifts import SHIFT_NAMES, SHIFTS, shifted

TINY = ["--env", "residual", "--algo", "sac", "--steps", "300",
        "--set", "env_kwargs.duration=1.0", "--set", "train.eval_seeds=[1000,1001]",
        "--set", "train.eval_freq=200", "--set", "train.checkpoint_freq=0",
        "--set", "policy.net_arch=[16,16]", "--n-envs", "2", "--no-progress",
        "--set", "model.learning_starts=100", "--set", "model.batch_size=32",
        "--set", "model.train_freq=16", "--set", "model.gradient_steps=4"]


# --- the interquartile mean and the intervals --------------------------------------------------


def test_iqm_by_hand() -> None:
    # 8 entries: the 2 smallest and 2 largest are dropped, the middle 4 averaged
    x = np.array([[10.0, 1.0, 3.0, 2.0], [4.0, 100.0, 5.0, 6.0]])
    assert aggregate.iqm(x) == pytest.approx((3.0 + 4.0 + 5.0 + 6.0) / 4)
    # 5 x 10 scores: int(0.25 * 50) = 12 dropped at each end, the middle 26 averaged
    rng = np.random.default_rng(1)
    y = rng.normal(size=(5, 10))
    s = np.sort(y.reshape(-1))
    assert aggregate.iqm(y) == pytest.approx(s[12:38].mean(), abs=1e-15)


def test_intervals_match_rliable_and_a_fixed_bootstrap_seed() -> None:
    rng = np.random.default_rng(2)
    scores = {"a": rng.uniform(0.02, 0.05, size=(5, 10)), "b": rng.uniform(0.01, 0.2, (1, 10))}
    iv = aggregate.interval_estimates(scores, reps=500, seed=7)
    again = aggregate.interval_estimates(scores, reps=500, seed=7)
    assert iv == again  # same scores, same bootstrap seed: the same intervals, bit for bit
    for name, m in scores.items():
        assert iv[name].iqm == pytest.approx(aggregate.iqm(m), abs=1e-15)
        assert iv[name].low < iv[name].iqm < iv[name].high
        assert (iv[name].runs, iv[name].worlds) == m.shape
    # the bootstrap by hand, as rliable's StratifiedBootstrap draws it with task_bootstrap:
    # worlds with replacement, then runs with replacement within each drawn world
    np.random.seed(7)  # noqa: NPY002 - rliable draws from numpy's global generator
    point, ci = rly.get_interval_estimates(
        {"a": scores["a"]}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=500,
        task_bootstrap=True)
    assert (iv["a"].low, iv["a"].high) == (ci["a"][0, 0], ci["a"][1, 0])
    # and the global generator is left as it was
    np.random.seed(11)  # noqa: NPY002
    before = np.random.random()  # noqa: NPY002
    np.random.seed(11)  # noqa: NPY002
    aggregate.interval_estimates(scores, reps=50, seed=7)
    assert np.random.random() == before  # noqa: NPY002
    other = aggregate.interval_estimates(scores, reps=500, seed=8)
    assert other["a"].low != iv["a"].low  # the seed matters: the test can fail


def test_a_diverged_policy_is_flagged_not_bootstrapped() -> None:
    m = np.full((2, 4), 0.03)
    m[1, 2] = np.inf
    iv = aggregate.interval_estimates({"lost": m, "ok": np.full((1, 4), 0.05)}, reps=100)
    assert iv["lost"].diverged == 1 and iv["lost"].text() == "diverged in 1 episode"
    assert iv["ok"].diverged == 0 and iv["ok"].iqm == pytest.approx(0.05)
    with pytest.raises(ValueError, match="same worlds"):
        aggregate.interval_estimates({"a": np.ones((2, 3)), "b": np.ones((2, 4))})
    with pytest.raises(ValueError, match="matrix"):
        aggregate.interval_estimates({"a": np.ones(3)})


def test_median_seed() -> None:
    assert median_seed({0: 0.5, 1: 0.1, 2: 0.3, 3: 0.9, 4: 0.2}) == 2
    assert median_seed({0: 0.5, 1: 0.1, 2: 0.3, 3: 0.9}) == 2  # the lower median
    assert median_seed({7: 1.0}) == 7
    with pytest.raises(ValueError):
        median_seed({})


def test_a_seed_runs_selection_is_read_once(tmp_path: Path) -> None:
    """``SeedRun.selection`` comes from the run's config.toml, read on first use only: the
    scores of the runs (one per seed, each asking for it) read the file once, and a changed
    or removed file later changes nothing."""
    (tmp_path / "config.toml").write_text('[train]\nselection = "cost"\n')
    summary = {"baseline_validation": {"rms_error": 0.2, "tv_rate": 400.0},
               "kept": {"val_rms_error": 0.1, "val_tv_rate": 100.0}}
    run = SeedRun(seed=0, out=tmp_path, summary=summary, wall_s=1.0)
    assert run.selection == "cost"
    assert run.score == pytest.approx(0.1 / 0.2 + 100.0 / 400.0)  # J = T + C
    (tmp_path / "config.toml").write_text('[train]\nselection = "tracking"\n')
    assert run.selection == "cost"
    (tmp_path / "config.toml").unlink()
    assert run.score == pytest.approx(0.75) and run.selection == "cost"
    # a new run of the folder reads it anew: the tracking rule's score is the rms alone
    (tmp_path / "config.toml").write_text('[train]\nselection = "tracking"\n')
    assert SeedRun(seed=0, out=tmp_path, summary=summary, wall_s=1.0).score == 0.1


# --- twolink train --seeds ------------------------------------------------------------------


def _params(zip_path: Path) -> bytes:
    with zipfile.ZipFile(zip_path) as z:
        return z.read("policy.pth")


@pytest.fixture(scope="module")
def two_seeds(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("seeds") / "multi"
    assert cli.train_main([*TINY, "--seeds", "3-4", "--out", str(out)]) == 0
    return out


def test_seeds_train_one_run_each_and_name_the_median(two_seeds: Path) -> None:
    data = json.loads((two_seeds / "seeds.json").read_text())
    assert [r["seed"] for r in data["runs"]] == [3, 4]
    for s in (3, 4):
        run = two_seeds / f"seed_{s}"
        assert (run / "best_model.zip").is_file() and (run / "final_model.zip").is_file()
        assert json.loads((run / "best_model.json").read_text())["train"]["seed"] == s
    scores = {r["seed"]: r["score"] for r in data["runs"]}
    assert data["median_seed"] == median_seed(scores)
    # different seeds, different models
    assert _params(two_seeds / "seed_3/final_model.zip") != \
        _params(two_seeds / "seed_4/final_model.zip")


def test_same_seeds_same_models_in_parallel_processes(two_seeds: Path, tmp_path: Path) -> None:
    out = tmp_path / "parallel"
    assert cli.train_main([*TINY, "--seeds", "3,4", "--jobs", "2", "--out", str(out)]) == 0
    for s in (3, 4):
        for name in ("final_model.zip", "best_model.zip"):
            assert _params(out / f"seed_{s}" / name) == \
                _params(two_seeds / f"seed_{s}" / name), (s, name)
        assert (out / f"seed_{s}" / "train.log").is_file()


@pytest.mark.parametrize("argv, needle", [
    (["--seeds", "4-2"], "--seeds"),
    (["--seeds", "1,1"], "--seeds"),
    (["--seeds", "a-b"], "--seeds"),
    (["--seeds", "-3"], "--seeds"),
    (["--seeds", "0-1", "--seed", "3"], "--seed"),
    (["--seeds", "0-1", "--jobs", "0"], "--jobs"),
    (["--jobs", "2"], "--jobs goes with --seeds"),
    (["--seeds", "0-1", "--jobs", "2", "--set", "train.stepz=5"], "stepz"),  # before any run
])
def test_bad_seeds_are_one_line_exit_2(argv, needle, capsys) -> None:
    assert main(["train", *argv, "--out", "/tmp/never_written"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and err[-1].startswith("twolink train: error")
    assert not Path("/tmp/never_written").exists()


# --- twolink evaluate over seeds ------------------------------------------------------------


def test_evaluate_a_seed_folder_as_one_policy(two_seeds: Path, tmp_path: Path) -> None:
    rep = agents.evaluate(models=[str(two_seeds)], baselines=["pd"], seeds=[100, 101, 102],
                          duration=1.0, out=tmp_path / "ev", figure=True)
    group = f"SAC residual ({two_seeds})"
    assert rep.groups[group] == (f"SAC residual ({two_seeds}, seed 3)",
                                 f"SAC residual ({two_seeds}, seed 4)")
    iv = rep.intervals["rms_error"][group]
    assert (iv.runs, iv.worlds) == (2, 3)
    members = np.stack([rep.results[n].metrics["rms_error"].mean(axis=1)
                        for n in rep.groups[group]])
    assert iv.iqm == pytest.approx(aggregate.iqm(members), abs=1e-15)
    pd_iv = rep.intervals["tv_rate"]["PD (default gains)"]
    assert pd_iv.runs == 1 and pd_iv.iqm == pytest.approx(
        aggregate.iqm(rep.results["PD (default gains)"].metrics["tv_rate"].mean(axis=1)[None]))
    for f in ("intervals.md", "intervals.csv", "intervals.png"):
        assert (tmp_path / "ev" / f).stat().st_size > 0
    # a glob of the same models is the same policy over the same runs
    rep2 = agents.evaluate(models=[str(two_seeds / "seed_*" / "best_model")],
                           seeds=[100, 101, 102], duration=1.0, out=tmp_path / "ev2",
                           figure=False)
    g2 = next(g for g in rep2.groups if "seed_*" in g)
    assert rep2.intervals["rms_error"][g2] == iv


@pytest.mark.parametrize("model, needle", [
    ("/tmp/no_such_dir_*/best_model", "no file or folder matches"),
])
def test_bad_model_globs_are_one_line_exit_2(model, needle, capsys, tmp_path) -> None:
    assert main(["evaluate", "--model", model, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1] and len(err) == 1


# --- the shift family -----------------------------------------------------------------------


def test_each_shift_changes_only_its_field() -> None:
    base = tg.get_scenario("uncertain")
    w0 = base.realize(100)
    assert SHIFT_NAMES == ("coulomb_0.2", "coulomb_3", "payload_0.5", "disturbance_x2",
                           "sensor_2.5ms", "tustin")
    for name in SHIFT_NAMES:
        s = shifted(name)
        assert s.name == f"uncertain+{name}"
        w = s.realize(100)
        same = {"arm": w.arm == w0.arm, "payload": w.payload == w0.payload,
                "coulomb": w.actuator.coulomb == w0.actuator.coulomb,
                "disturbance": w.disturbance == w0.disturbance,
                "sensing": w.sensing == w0.sensing}
        changed = {"coulomb_0.2": "coulomb", "coulomb_3": "coulomb", "payload_0.5": "payload",
                   "disturbance_x2": "disturbance", "sensor_2.5ms": "sensing",
                   "tustin": "sensing"}[name]
        assert not same.pop(changed), name
        assert all(same.values()), (name, same)
    assert shifted("coulomb_3").realize(100).actuator.coulomb == pytest.approx(
        tuple(3.0 * c for c in w0.actuator.coulomb))
    assert shifted("payload_0.5").realize(5).payload == 0.5
    with pytest.raises(ValueError, match="shift must be one of"):
        shifted("gravity_x2")
    assert all(s.summary for s in SHIFTS.values())


def test_evaluate_shifts_writes_one_table(tmp_path: Path) -> None:
    rep = api.evaluate_shifts(baselines=["pd"], shifts=["coulomb_3", "tustin"],
                              seeds=[100, 101], duration=1.0, out=tmp_path, figure=False)
    assert list(rep.reports) == ["in distribution", "coulomb_3", "tustin"]
    assert (tmp_path / "coulomb_3" / "intervals.csv").is_file()
    text = (tmp_path / "shifts.md").read_text()
    assert "| PD (default gains) |" in text and "coulomb_3" in text
    a = rep.reports["in distribution"].intervals["rms_error"]["PD (default gains)"]
    b = rep.reports["coulomb_3"].intervals["rms_error"]["PD (default gains)"]
    assert a.iqm != b.iqm  # 3 N m of friction changes the tracking
    with pytest.raises(ValueError, match="--shift"):
        api.evaluate_shifts(baselines=["pd"], shifts=["nope"], out=tmp_path)


def test_evaluation_does_not_depend_on_the_callers_torch_threads() -> None:
    """The numbers of an agent are those of one torch thread, whatever the caller set (a
    notebook that trained first runs on 1 thread, a fresh process on all cores). On 10 worlds
    the shipped agent's mean tv_rate differs by 0.7 % between 1 and 2 threads when the
    thread count is left to the caller (checked when this test was written)."""
    path = shipped_model()
    model, _ = load_agent(path)
    settings = load_settings(path)
    before = torch.get_num_threads()
    try:
        out = []
        for n in (2, 1):
            torch.set_num_threads(n)
            out.append(run_episodes(model, settings.env_id, settings.env_kwargs,
                                    list(range(100, 110))))
            assert torch.get_num_threads() == n  # restored
    finally:
        torch.set_num_threads(before)
    for k in out[0].metrics:
        np.testing.assert_array_equal(out[0].metrics[k], out[1].metrics[k], err_msg=k)


@pytest.mark.parametrize("argv, needle", [
    (["--baseline", "pd", "--shift", "--scenario", "paper"], "--scenario does not go with"),
    (["--baseline", "pd", "--shift", "gravity"], "--shift must name shifts"),
    (["--baseline", "pd", "--shift", "--json", "x.json"], "--json does not go with"),
])
def test_bad_shift_flags_are_one_line_exit_2(argv, needle, capsys, tmp_path) -> None:
    assert main(["evaluate", *argv, "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert needle in err[-1]
