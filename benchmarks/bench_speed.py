"""Speed benchmark of the twolink-gym rollout kernel, beside peers measured in the same run.

Usage::

    python benchmarks/bench_speed.py [--quick] [--json PATH] [--cold-compile] [--wait-quiet S]

The same as ``twolink bench``: the benchmark is :mod:`twolink_gym.bench.speed` (its docstring
says what is measured); this script also times ``import twolink_gym`` for the warm-up table.
"""

from __future__ import annotations

import sys
import time

_t0 = time.perf_counter()
import twolink_gym  # noqa: E402, F401 - timed: the first item of the warm-up table

IMPORT_S = time.perf_counter() - _t0

from twolink_gym.bench.speed import main  # noqa: E402

if __name__ == "__main__":
    sys.exit(main(import_s=IMPORT_S))
