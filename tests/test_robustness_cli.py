"""``twolink robustness`` (agents/robustness.py): the quick protocol end to end through the
command with controllers, tuned gains and the shipped agent; robustness.json and the
leaderboard consistent with the metrics and the bounds; bad arguments one line, exit 2."""

from __future__ import annotations

import contextlib
import json
import re
from importlib.metadata import EntryPoint
from pathlib import Path

import numpy as np
import pytest
import tomllib

from twolink_gym.commands import Command
from twolink_gym.robustness import get_protocol

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

from agents import robustness as cmd

ROOT = Path(__file__).resolve().parents[1]


def test_the_entry_point_in_pyproject_is_the_command():
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["entry-points"]
    spec = eps["twolink.commands"]["robustness"]
    loaded = EntryPoint(name="robustness", value=spec, group="twolink.commands").load()
    assert isinstance(loaded, Command) and loaded.name == "robustness"


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("rob")
    # the gains path is relative to the repository (and names the policy): run from there,
    # whatever folder an earlier test left the process in
    with contextlib.chdir(ROOT):
        rc = cmd.main(["--quick", "--controllers", "ncsmc,pd", "--gains",
                       "ncsmc=docs/tuning/ncsmc/best_gains.json", "--model", "shipped",
                       "--out", str(out), "--no-progress"])
    return rc, out


def test_quick_protocol_end_to_end(quick_run):
    rc, out = quick_run
    assert rc == 0
    names = {p.name for p in out.iterdir()}
    assert {"robustness.json", "leaderboard.md", "model.png", "coulomb.png", "payload.png",
            "sensor_period.png"} <= names
    assert all((out / f"{c}.png").read_bytes()[:4] == b"\x89PNG"
               for c in ("model", "coulomb", "payload", "sensor_period"))
    data = json.loads((out / "robustness.json").read_text())
    quick = get_protocol("quick")
    assert data["format"] == "twolink-robustness/1"
    assert data["protocol"]["sha256"] == quick.sha256 and data["protocol"]["version"] == 1
    assert {"twolink-gym", "numpy", "torch", "python"} <= set(data["versions"])
    assert data["command"].startswith("twolink robustness --quick")
    kinds = {p["name"]: p["kind"] for p in data["policies"]}
    assert kinds == {"NCSMC (default gains)": "controller", "PD + gravity (default gains)":
                     "controller", "NCSMC (docs/tuning/ncsmc/best_gains.json)": "controller",
                     "SAC residual (residual_sac)": "agent"}
    # sources as asked on the command line, not this machine's install paths
    sources = {p["name"]: p["source"] for p in data["policies"]}
    assert sources["SAC residual (residual_sac)"] == "shipped"
    assert sources["NCSMC (docs/tuning/ncsmc/best_gains.json)"] == \
        "docs/tuning/ncsmc/best_gains.json"


def test_json_scores_follow_from_its_metrics_and_the_bounds(quick_run):
    _, out = quick_run
    data = json.loads((out / "robustness.json").read_text())
    bounds = data["protocol"]["bounds"]
    n_levels = sum(len(s["levels"]) for c in data["protocol"]["criteria"] for s in c["sweeps"])
    overall = []
    for pol in data["policies"]:
        assert len(pol["levels"]) == n_levels
        per = {}
        for lv in pol["levels"]:
            rms = max(lv["metrics"]["rms_error"]) if None not in lv["metrics"]["rms_error"] \
                else float("inf")
            tv = max(lv["metrics"]["tv_rate"]) if None not in lv["metrics"]["tv_rate"] \
                else float("inf")
            ok = lv["diverged"] == 0 and rms <= bounds["rms_error"] and tv <= bounds["tv_rate"]
            assert lv["passed"] == ok
            per.setdefault(lv["criterion"], []).append(ok)
        assert pol["scores"] == pytest.approx({k: np.mean(v) for k, v in per.items()})
        assert pol["overall"] == pytest.approx(np.mean(list(pol["scores"].values())))
        overall.append(pol["overall"])
    assert overall == sorted(overall, reverse=True)
    assert [p["rank"] for p in data["policies"]] == list(range(1, len(overall) + 1))


def test_the_agents_metrics_are_its_episodes(quick_run):
    """The shipped agent's level = run_episodes on that level's scenario, alone."""
    _, out = quick_run
    data = json.loads((out / "robustness.json").read_text())
    agent = next(p for p in data["policies"] if p["kind"] == "agent")
    lv = next(x for x in agent["levels"] if x["field"] == "payload" and x["value"] == 1.0)
    quick = get_protocol("quick")
    pt = next(p for p in quick.criterion("payload").points if p.value == 1.0)
    pol = cmd.agent_policy("shipped")
    got = pol.run(pt.scenario, quick.seeds, quick.duration, quick.trajectory)
    assert lv["metrics"]["rms_error"] == pytest.approx(got.metrics["rms_error"].mean(axis=0),
                                                       rel=1e-12)


def test_leaderboard_rows_are_the_json_scores(quick_run):
    _, out = quick_run
    data = json.loads((out / "robustness.json").read_text())
    text = (out / "leaderboard.md").read_text()
    rows = [line for line in text.splitlines() if re.match(r"^\| \d+ \|", line)]
    assert len(rows) == len(data["policies"])
    crits = [c["name"] for c in data["protocol"]["criteria"]]
    for row, pol in zip(rows, data["policies"], strict=True):
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[0] == str(pol["rank"]) and cells[1] == pol["name"]
        assert cells[2] == f"{pol['overall']:.2f}"
        for k, name in enumerate(crits):
            assert cells[3 + k] == f"{pol['scores'][name]:.2f}"
    assert f"`{data['protocol']['sha256'][:16]}" in text


@pytest.mark.parametrize(("argv", "words"), [
    (["--quick", "--protocol", "x.toml"], "does not go with --protocol"),
    (["--controllers", "lqr"], "--controllers must be a comma list"),
    (["--gains", "ncsmc"], "--gains must be CONTROLLER=FILE"),
    (["--gains", "passive=x.json"], "--gains must be CONTROLLER=FILE"),
    (["--gains", "ncsmc=missing.json"], "--gains"),
    (["--protocol", "missing.toml"], "--protocol"),
    (["--model", "no/such/model"], "--model"),
    (["--controllers", "pd,pd"], "twice"),
])
def test_bad_arguments_are_one_line(argv, words, capsys, tmp_path):
    rc = cmd.main([*argv, "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2
    assert words in err[-1] and err[-1].startswith("twolink robustness: error:"), err
