"""benchmarks/bench_ab.py: its argument handling, its tables, and its probe on this tree (tiny)."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from dataclasses import asdict, replace
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "benchmarks" / "bench_ab.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_ab", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_ab", mod)
    spec.loader.exec_module(mod)
    return mod


ab = _module()


def test_items_parse_by_name_number_or_all():
    assert ab.parse_items("all") == ab.ITEMS
    assert ab.parse_items("vector,1") == ("kernel", "vector")
    assert ab.parse_items(" rollout , 3 ") == ("rollout", "evaluate")
    for bad in ("", "5", "kernels"):
        with pytest.raises(ValueError):
            ab.parse_items(bad)


def test_thread_settings():
    assert ab.thread_settings(1, ("1", "2")) == [("1", False, 1)]
    assert ab.thread_settings(90, ("1", "2", "1p")) == [("1", False, 1), ("2", True, 2),
                                                        ("1p", True, 1)]


def test_cpu_flags_from_cpuinfo_text():
    info = ab.cpu_info("processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu avx avx2 fma\n"
                       "processor\t: 1\nmodel name\t: Other\nflags\t\t: fpu\n")
    assert info["model"] == "Some CPU"
    assert info["simd"]["avx2"] and info["simd"]["fma"] and not info["simd"]["avx512f"]


@pytest.mark.parametrize("argv, flag", [
    (["HEAD", "--items", "nothing"], "unknown item"), (["HEAD", "--rounds", "0"], "--rounds"),
    (["HEAD", "--threads", "x"], "--threads"), (["no-such-revision-xyz"], "not a commit"),
], ids=["items", "rounds", "threads", "revision"])
def test_bad_arguments_exit_2(argv, flag, capsys):
    with pytest.raises(SystemExit) as exc:
        ab.main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert flag in err and "Traceback" not in err


def _row(key, times, **kw):
    return {"key": key, "label": key, "times": times, "other_cores": 0.0, "diverged": 0, **kw}


def test_tables_pool_rounds_and_give_ratios_of_best_rates():
    kern = dict(controller="pd", scenario="paper", N=1, threads="1", n_steps=100,
                control_steps=100)
    procs = []
    for r, (tb, tt) in enumerate(((1.0, 0.5), (1.2, 0.25))):
        for tree, t in (("base", tb), ("this", tt)):
            items = {"kernel": [_row("k", [t, 2 * t], **kern)],
                     "vector": [_row("v", [t], kernel_times=[t / 2], env_id="x/E-v0", N=4,
                                     K=2, block=5, env_steps=20, control_steps=40)]}
            if tree == "this" and r == 1:
                items["kernel"].append({"key": "k2", "label": "k2", "error": "boom", **kern})
            procs.append({"round": r + 1, "tree": tree, "result": {"items": items}})
    pooled = ab.pool(procs)
    stat = pooled["kernel"]["k"]
    assert stat["base"].best == 1.0 and stat["this"].best == 0.25
    assert stat["this"].spread == pytest.approx(1.0)  # per-process bests 0.5 and 0.25
    lines, rows = ab.build_tables(pooled)
    text = "\n".join(lines)
    k = next(r for r in rows if r["key"] == "k")
    assert k["ratio"] == pytest.approx(4.0) and "4.00x" in text
    assert "boom" in text and "base: not run" in text  # the failed row, shown with its error
    v = next(r for r in rows if r["key"] == "v")
    assert v["this_x_kernel"] == pytest.approx(0.5) and v["ratio"] == pytest.approx(4.0)


def test_probe_runs_on_this_tree(tmp_path):
    """The probe, tiny, against this checkout: every item, no row failing."""
    plan = replace(ab.Plan(), controllers=("pd",), scenarios=("paper",), sizes=(1, 8),
                   threads=("1", "2"), arm_steps=64, repeats=1, rollout_repeats=1,
                   eval_seeds=(2,), eval_repeats=(1,), duration=0.5, vector_n=2,
                   vector_arm_steps=64)
    (tmp_path / "plan.json").write_text(json.dumps(asdict(plan)))
    done = subprocess.run([sys.executable, str(SCRIPT), "--probe", str(ROOT),
                           str(tmp_path / "plan.json"), str(tmp_path / "out.json")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    res = json.loads((tmp_path / "out.json").read_text())
    assert Path(res["twolink_gym"]) == ROOT / "twolink_gym" and len(res["source_sha256"]) == 16
    rows = [r for item in res["items"].values() for r in item]
    assert not [r for r in rows if r.get("error")], rows
    assert {k: len(v) for k, v in res["items"].items()} == {
        "kernel": 3, "rollout": 3, "evaluate": 1, "vector": 2}
    assert all(len(r["times"]) == 1 and r["times"][0] > 0 for r in rows)
