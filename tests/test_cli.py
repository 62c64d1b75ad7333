"""The `twolink` command line: reproduce writes its figures and tables; errors exit 2.

The bad inputs themselves are tabled in tests/test_bad_input.py."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from twolink_gym import Gains, simulate
from twolink_gym.cli import main
from twolink_gym.scenarios import Scenario


def test_reproduce_writes_figures_and_tables(tmp_path, capsys):
    out = tmp_path / "res"
    assert main(["reproduce", "--out", str(out), "--duration", "1.0"]) == 0
    for name in ("fig7_tracking.png", "fig8_error.png", "fig9_torque.png"):
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert sorted(p.name for p in out.iterdir()) == sorted(  # no temporary left behind
        [f"fig{i}.png" for i in ("7_tracking", "8_error", "9_torque")]
        + [f"metrics_{s}.{e}" for s in ("paper", "ideal") for e in ("md", "csv", "json")])
    printed = capsys.readouterr().out
    assert "[ 1/12]" in printed and "Scenario 'ideal'" in printed
    for scen in ("paper", "ideal"):
        md = (out / f"metrics_{scen}.md").read_text()
        assert "| NCSMC | 1 |" in md and "tv_rate" in md
        rows = list(csv.DictReader((out / f"metrics_{scen}.csv").open()))
        assert len(rows) == 12  # 6 controllers x 2 joints
        data = json.loads((out / f"metrics_{scen}.json").read_text())
        assert set(data["metrics"]) == {"smc", "nsmc", "ncsmc", "blsmc", "sta", "pd"}
    # the table holds the same numbers as a direct simulate() call
    direct = simulate("ncsmc", scenario="paper", duration=1.0).metrics["tv_rate"]
    stored = json.loads((out / "metrics_paper.json").read_text())["metrics"]["ncsmc"]["tv_rate"]
    np.testing.assert_allclose(stored, direct, rtol=0, atol=0)


def test_reproduce_takes_a_scenario_file_and_names_its_tables_after_it(tmp_path):
    Scenario().replace(name="heavy", payload=0.2).save(tmp_path / "heavy.toml")
    out = tmp_path / "res"
    assert main(["reproduce", "--out", str(out), "--duration", "0.3", "--no-baselines",
                 "--scenarios", str(tmp_path / "heavy.toml")]) == 0
    data = json.loads((out / "metrics_heavy.json").read_text())
    ref = simulate("ncsmc", scenario=str(tmp_path / "heavy.toml"), duration=0.3)
    assert data["metrics"]["ncsmc"]["tv_rate"] == ref.metrics["tv_rate"].tolist()
    assert not (tmp_path / "heavy.toml.md").exists()  # the tables stay in --out


def test_simulate_command_with_gains_file(tmp_path, capsys):
    gfile = tmp_path / "g.toml"
    Gains(k1=400.0, mu2=(20.0, 30.0)).save(gfile)
    jfile, nfile = tmp_path / "m.json", tmp_path / "r.npz"
    code = main(["simulate", "ncsmc", "--gains", str(gfile), "--duration", "0.5",
                 "--json", str(jfile), "--npz", str(nfile)])
    assert code == 0
    assert "| ncsmc | 1 |" in capsys.readouterr().out
    ref = simulate("ncsmc", gains=Gains(k1=400.0, mu2=(20.0, 30.0)), duration=0.5)
    assert json.loads(jfile.read_text())["tv_rate"] == ref.metrics["tv_rate"].tolist()
    np.testing.assert_array_equal(np.load(nfile)["tau"], ref.tau)


def test_bad_input_exits_with_message(capsys):
    # argparse checks the number's range; main returns its exit code (one path for every
    # subcommand, twolink_gym.commands.run_command) instead of raising SystemExit
    assert main(["simulate", "ncsmc", "--duration", "-1"]) == 2
    assert "--duration" in capsys.readouterr().err
    assert main(["simulate", "ncsmc", "--scenario", "nope"]) == 2
    assert capsys.readouterr().err.startswith("twolink simulate: error: --scenario")
    assert main(["simulate", "nope"]) == 2  # argparse rejects an unknown controller name


def test_outputs_are_written_atomically(tmp_path):
    """--json/--npz leave only their files: the temporaries are renamed away."""
    assert main(["simulate", "ncsmc", "--duration", "0.3", "--json", str(tmp_path / "m.json"),
                 "--npz", str(tmp_path / "r.npz")]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.json", "r.npz"]


def _twolink_script() -> str:
    """The ``twolink`` console script ``pip install -e .`` put beside this Python."""
    bindir = str(Path(sys.executable).parent)
    found = shutil.which("twolink", path=os.pathsep.join([bindir, os.environ.get("PATH", "")]))
    assert found is not None, (f"the twolink console script is not installed in {bindir} or on "
                               "PATH; run pip install -e .")
    return found


def test_console_script_is_installed_and_runs(tmp_path):
    script = _twolink_script()
    done = subprocess.run([script, "simulate", "ncsmc", "--duration", "0.2"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "| ncsmc | 1 |" in done.stdout and "| ncsmc | 2 |" in done.stdout
    assert "rms_error" in done.stdout and "duration 0.2 s" in done.stdout
    bad = subprocess.run([script, "simulate", "ncsmc", "--gains", "missing.toml"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert bad.stderr.splitlines() == ["twolink simulate: error: --gains: no such file "
                                       "'missing.toml'"]


def test_bench_forwards_its_checked_flags_to_the_benchmark(tmp_path, monkeypatch):
    seen = {}

    def fake_run_speed_benchmark(**kwargs):
        seen.update(kwargs)
        return {}

    monkeypatch.setattr("twolink_gym.cli.run_speed_benchmark", fake_run_speed_benchmark)
    assert main(["bench", "--quick", "--json", str(tmp_path / "b.json"), "--wait-quiet",
                 "2.5"]) == 0
    assert seen == {"quick": True, "json_path": tmp_path / "b.json", "cold_compile": False,
                    "wait_quiet": 2.5}
    assert isinstance(seen["json_path"], Path)
    seen.clear()
    assert main(["bench", "--cold-compile"]) == 0
    assert seen == {"quick": False, "json_path": None, "cold_compile": True, "wait_quiet": 0.0}


def test_a_failing_figure_write_leaves_the_old_results_whole(tmp_path, monkeypatch, capsys):
    """Fault injection: savefig dies half-way; the old figure stays, no temporary is left."""
    out = tmp_path / "res"
    args = ["reproduce", "--out", str(out), "--duration", "0.3", "--no-baselines",
            "--scenarios", "ideal"]
    assert main(args) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def dies_half_way(self, fname, **kwargs):
        Path(fname).write_bytes(b"\x89PNG half a fig")
        raise OSError("disk full (injected)")

    monkeypatch.setattr(Figure, "savefig", dies_half_way)
    assert main(args) == 1  # the machine's error: one line, exit 1 (not bad input, not a bug)
    assert "twolink reproduce: error: disk full (injected)" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
