"""Kernel speed of this checkout against another commit, timed alternately in one session.

On a shared VM the host moves single figures by 1.5x between runs minutes apart; timing the
two kernels alternately, in separate processes that each load their own numba cache, is what
separates a change from that noise::

    python benchmarks/bench_ab.py f2ddd9c            # base commit, default 2 rounds x 7 repeats

Each round runs the base tree, then this tree. Each process times a 1-arm `paper` rollout
(``BatchSimulator.step(8000, record=False)``, 1 core) and a 256-arm `uncertain` batch of 2000
control steps on numba's threads, and prints minima and medians. The base commit is unpacked
with ``git archive`` into a temporary folder (its first run compiles its kernel: a few seconds).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

PROBE = r"""
import sys, time
import numpy as np
sys.path.insert(0, sys.argv[1])
import twolink_gym as tg
one = tg.BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)
one.reset(); one.step(100)
big = tg.BatchSimulator("ncsmc", "uncertain", n_arms=256, seeds=list(range(256)), parallel=True)
big.reset(); big.step(10, record=False)
ts, tb = [], []
for _ in range(int(sys.argv[2])):
    one.reset(); t = time.perf_counter(); one.step(8000, record=False)
    ts.append(time.perf_counter() - t)
    big.reset(); t = time.perf_counter(); big.step(2000, record=False)
    tb.append(time.perf_counter() - t)
print(f"1 arm x 8000: min {min(ts) * 1e3:.2f} ms, median {np.median(ts) * 1e3:.2f} ms; "
      f"256 arms x 2000: min {min(tb) * 1e3:.1f} ms, median {np.median(tb) * 1e3:.1f} ms")
"""


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("base", help="the commit to compare with (any git revision)")
    p.add_argument("--rounds", type=int, default=2, help="base/this pairs (default 2)")
    p.add_argument("--repeats", type=int, default=7, help="timings per process (default 7)")
    args = p.parse_args(argv)
    if args.rounds < 1 or args.repeats < 1:
        p.error("--rounds and --repeats must be >= 1")
    with tempfile.TemporaryDirectory() as tmp:
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", args.base],
                                 capture_output=True, check=False)
        if archive.returncode != 0:
            p.error(f"git archive {args.base} failed: {archive.stderr.decode().strip()}")
        subprocess.run(["tar", "-x", "-C", tmp], input=archive.stdout, check=True)
        for r in range(args.rounds):
            for label, tree in ((f"base {args.base}", tmp), ("this checkout", str(ROOT))):
                out = subprocess.run([sys.executable, "-c", PROBE, tree, str(args.repeats)],
                                     capture_output=True, text=True, check=True, cwd=tmp)
                print(f"round {r + 1}, {label:22s} {out.stdout.strip()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
