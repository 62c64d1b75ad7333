"""The benchmark scripts run (their numbers are recorded in benchmarks/, never asserted here)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest

from twolink_gym.kernel_audit import audit_lanes

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _run(*args: str) -> str:
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return done.stdout


def test_speed_benchmark_quick_runs():
    out = _run(str(BENCH / "bench_speed.py"), "--quick")
    assert "Acrobot-v1" in out and "solve_ivp" in out and "targets" in out


def test_calibration_benchmark_quick_runs():
    out = _run(str(BENCH / "bench_calibration.py"), "--quick", "--seeds", "2")
    assert "(default)" in out and "`uncertain`, mean of 2 seeds" in out


def test_env_benchmark_quick_runs():
    out = _run(str(BENCH / "bench_envs.py"), "--quick")
    assert "Acrobot-v1" in out and "Pendulum-v1" in out and "bare kernel" in out
    assert out.count("PASS") + out.count("FAIL") == 9  # (a) x 2 and (b) for each of 3 ids


def _module(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, mod)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("argv, flag", [
    (["--seeds", "0"], "--seeds"), (["--seeds", "-3"], "--seeds"), (["--seeds", "x"], "--seeds"),
], ids=["calibration-seeds-zero", "calibration-seeds-negative", "calibration-seeds-not-int"])
def test_calibration_benchmark_rejects_bad_input(argv, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        _module("bench_calibration").main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err


@pytest.mark.parametrize("bench", ["bench_calibration", "bench_reversal"])
@pytest.mark.parametrize("case", ["out-under-a-file", "out-is-a-folder"])
def test_quality_benchmarks_check_out_before_work(bench, case, tmp_path, capsys):
    (tmp_path / "file.txt").write_text("x")
    out = tmp_path / "file.txt" / "T.md" if case == "out-under-a-file" else tmp_path
    with pytest.raises(SystemExit) as exc:
        _module(bench).main(["--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "--out" in err and "Traceback" not in err


_CPUINFO = Path("/proc/cpuinfo")
_AVX2 = _CPUINFO.exists() and "avx2" in _CPUINFO.read_text()


@pytest.mark.skipif(not _AVX2, reason="the audit counts AVX2's 256-bit registers")
def test_vector_audit_finds_the_effects_loops_on_simd_lanes(tmp_path):
    """The noisy sensor sample and the pulses compile to SIMD code (both were left scalar once,
    which no result shows: 4 and 2 ymm registers against hundreds)."""
    out = tmp_path / "audit.json"
    _run(str(BENCH / "vector_audit.py"), "--only", "_sample_noisy,_fx_pulses", "--json",
         str(out))
    functions = json.loads(out.read_text())["functions"]
    assert {f["name"] for f in functions.values()} == {"_sample_noisy", "_fx_pulses"}
    for f in functions.values():
        assert f["ymm"] > 100 and f["packed_double"] > 100, f


def test_vector_audit_names_a_function_it_does_not_audit():
    with pytest.raises(ValueError, match="names: \\['_nope'\\] not audited"):
        audit_lanes(["_sample", "_nope"])
