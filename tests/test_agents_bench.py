"""benchmarks/bench_training.py runs in its quick mode (its numbers live in TRAINING.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

BENCH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_training.py"


def test_training_benchmark_quick_runs(tmp_path: Path) -> None:
    out = tmp_path / "b.json"
    done = subprocess.run([sys.executable, str(BENCH), "--quick", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    for text in ("env alone", "SAC, shipped config", "SAC, probe settings", "PPO, shipped",
                 "network updates"):
        assert text in done.stdout
    rows = json.loads(out.read_text())["rows"]
    for r in rows:
        assert r["env_steps"] > 0 and r["env_steps_per_s"] > 0
        if "sim_s" in r:  # the split adds up to the wall time
            assert 0 <= r["sim_s"] and 0 <= r["update_s"]
            assert r["sim_s"] + r["update_s"] <= r["wall_s"]
