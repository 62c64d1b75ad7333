"""``twolink export`` (agents/export_cli.py): the command over the C and portable exports.

The exports themselves are checked in tests/test_export_c.py (controllers in the loop),
tests/test_export_residual.py (the residual controller) and tests/test_portable_agents.py
(safetensors, JSON, ONNX). Here: the command writes what it says, and bad input ends in one
line on stderr and exit code 2.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import pytest

from twolink_gym import Gains
from twolink_gym.cli import main
from twolink_gym.export import find_compiler

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="needs the system C compiler")


@needs_cc
def test_export_controller_writes_c_that_builds_and_runs(tmp_path, capsys):
    gains = tmp_path / "g.json"
    Gains(k1=400.0, mu2=(20.0, 30.0)).save(gains)
    out = tmp_path / "dep"
    assert main(["export", "--controller", "ncsmc", "--gains", str(gains), "--out",
                 str(out)]) == 0
    printed = capsys.readouterr().out
    names = {"twolink_controller.h", "twolink_controller.c", "example.c", "README.txt"}
    assert names <= {p.name for p in out.iterdir()}
    assert str(gains) in (out / "twolink_controller.c").read_text()  # where the gains came from
    build = printed.split("build (in ")[1].split("): ", 1)[1].strip()
    run = subprocess.run(build, shell=True, cwd=out, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr


@needs_cc
def test_export_float32_uses_float(tmp_path):
    out = tmp_path / "dep"
    assert main(["export", "--controller", "pd", "--float32", "--out", str(out)]) == 0
    assert "typedef float twolink_real;" in (out / "twolink_controller.h").read_text()


@needs_cc
def test_export_shipped_model_writes_portable_files_and_c(tmp_path, capsys):
    pytest.importorskip("onnxruntime")
    out = tmp_path / "dep"
    assert main(["export", "--model", "shipped", "--out", str(out)]) == 0
    names = {p.name for p in out.iterdir()}
    assert {"agent.safetensors", "agent.json", "policy.onnx", "twolink_controller.c",
            "twolink_residual.c", "twolink_residual.h"} <= names
    assert json.loads((out / "agent.json").read_text())["env"] == "residual"
    printed = capsys.readouterr().out
    build = printed.split("build (in ")[1].split("): ", 1)[1].split("  (")[0]
    run = subprocess.run(build, shell=True, cwd=out, capture_output=True, text=True, check=False)
    assert run.returncode == 0, run.stderr


def _write(tmp: Path, name: str, text: str) -> str:
    p = tmp / name
    p.write_text(text)
    return str(p)


CASES = [
    ("no-target", ["--out", "{d}/o"], "one of the arguments --controller --model is required"),
    ("both-targets", ["--controller", "pd", "--model", "shipped", "--out", "{d}/o"],
     "not allowed with argument"),
    ("unknown-controller", ["--controller", "lqr", "--out", "{d}/o"], "--controller"),
    ("passive-has-no-gains", ["--controller", "passive", "--out", "{d}/o"], "--controller"),
    ("gains-missing-file", ["--controller", "ncsmc", "--gains", "{d}/nope.json", "--out",
                            "{d}/o"], "--gains"),
    ("gains-nan", ["--controller", "ncsmc", "--gains", "{d}/nan.toml", "--out", "{d}/o"],
     "--gains"),
    ("gains-negative", ["--controller", "ncsmc", "--gains", "{d}/neg.toml", "--out", "{d}/o"],
     "--gains"),
    ("scenario-unknown", ["--controller", "pd", "--scenario", "mars", "--out", "{d}/o"],
     "--scenario"),
    ("out-is-a-file", ["--controller", "pd", "--out", "{d}/nan.toml"], "--out"),
    ("out-takes-no-files", ["--controller", "pd", "--out", "/proc/twolink"], "--out"),
    ("model-missing", ["--model", "{d}/none.zip", "--out", "{d}/o"], "--model"),
    ("model-truncated-json", ["--model", "{d}/trunc.zip", "--out", "{d}/o"], "--model"),
    ("model-with-gains", ["--model", "shipped", "--gains", "{d}/neg.toml", "--out", "{d}/o"],
     "--gains and --scenario go with --controller"),
]


@pytest.mark.parametrize("argv,needle", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, argv, needle):
    _write(tmp_path, "nan.toml", "k1 = nan\n")
    _write(tmp_path, "neg.toml", "k1 = -5.0\n")
    _write(tmp_path, "trunc.zip", "PK")
    _write(tmp_path, "trunc.json", '{"format": ')
    code = main(["export", *[a.format(d=tmp_path) for a in argv]])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert err and err[-1].startswith("twolink export: error: "), err
    assert needle in err[-1], err[-1]
    assert not (tmp_path / "o" / "twolink_controller.c").exists()


def test_missing_compiler_is_a_clear_error(monkeypatch):
    monkeypatch.setenv("PATH", "")
    with pytest.raises(ValueError, match="compiler"):
        find_compiler()
