"""Timing and machine-load helpers shared by the benchmarks.

A 2-core VM is noisy, so every benchmark measures its items in one process and reports, next
to each wall time, how many cores *other* processes used meanwhile (from Linux ``/proc/stat``;
``None`` elsewhere). ``--wait-quiet S`` (all benchmarks) waits up to S seconds before each item
for a quiet second; its bookkeeping is the module-level :data:`QUIET` dictionary, which the
benchmarks write into their JSON as ``wait_quiet``.

Used by :mod:`twolink_gym.bench.speed` and the scripts in ``benchmarks/``.
"""

from __future__ import annotations

import gc
import os
import platform
import statistics
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numba

from ..files import package_versions

__all__ = ["QUIET", "CpuSnapshot", "Times", "cpu_model", "cpu_snapshot", "git_commit",
           "machine_info", "other_cores", "repeat", "summary", "timed",
           "wait_quiet"]

CpuSnapshot = tuple[float | None, float, float]
"""(machine busy CPU s incl. steal or None without /proc/stat, this process's CPU s, wall s)."""

QUIET: dict[str, float] = {"max_wait_s": 0.0, "waited_s": 0.0, "gave_up": 0}
"""``--wait-quiet`` bookkeeping: set ``max_wait_s`` (> 0 turns the wait on); :func:`wait_quiet`
adds the seconds it waited to ``waited_s`` and counts in ``gave_up`` the waits that ended
without a quiet window."""


def timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    """Call ``fn()`` once; return (wall time in s, its result)."""
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


class Times(list[float]):
    """Wall times [s], plus the CPU the rest of the machine used meanwhile (in cores)."""

    other_cores: float | None = None


def cpu_snapshot() -> CpuSnapshot:
    """(machine busy CPU s incl. steal, this process's CPU s, wall s), Linux /proc/stat.

    The first element is None where ``/proc/stat`` cannot be read.
    """
    busy = None
    try:
        with open("/proc/stat") as f:
            v = [int(x) for x in f.readline().split()[1:9]]
        busy = (v[0] + v[1] + v[2] + v[5] + v[6] + v[7]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError, AttributeError):
        pass
    t = os.times()
    return busy, t.user + t.system, time.perf_counter()


def other_cores(a: CpuSnapshot, b: CpuSnapshot) -> float | None:
    """Average number of cores busy with something else than this process between a and b.

    None when either snapshot lacks the machine figure or no wall time passed.
    """
    if a[0] is None or b[0] is None or b[2] <= a[2]:
        return None
    return max(0.0, ((b[0] - a[0]) - (b[1] - a[1])) / (b[2] - a[2]))


def wait_quiet(max_wait: float, window: float = 1.0, threshold: float = 0.1) -> float | None:
    """Wait (up to ``max_wait`` s) until other processes use < ``threshold`` cores for a window.

    Returns the other processes' load in the last window (None without /proc/stat), and
    updates :data:`QUIET` (``waited_s``, ``gave_up``).
    """
    t0 = time.perf_counter()
    while True:
        a = cpu_snapshot()
        time.sleep(window)
        other = other_cores(a, cpu_snapshot())
        waited = time.perf_counter() - t0
        if other is None or other < threshold or waited >= max_wait:
            QUIET["waited_s"] += waited
            QUIET["gave_up"] += int(other is not None and other >= threshold)
            return other


def repeat(fn: Callable[[], Any], repeats: int, setup: Callable[[], Any] | None = None
           ) -> Times:
    """Wall times of ``repeats`` calls of ``fn`` (``setup`` untimed before each), gc off.

    Waits for a quiet machine first when ``QUIET["max_wait_s"]`` > 0; the result's
    ``other_cores`` is the other processes' load over all the repeats.
    """
    times = Times()
    if QUIET["max_wait_s"] > 0:
        wait_quiet(QUIET["max_wait_s"])
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        snap = cpu_snapshot()
        for _ in range(repeats):
            if setup is not None:
                setup()
            times.append(timed(fn)[0])
        times.other_cores = other_cores(snap, cpu_snapshot())
    finally:
        if was_enabled:
            gc.enable()
    return times


def summary(times: list[float], steps: int, unit: str = "control") -> dict[str, Any]:
    """Median, min and max of ``times`` and the rates ``steps`` / median and / min.

    ``unit`` names what a step is ("control": a 1.25 ms control step, "env": an env step);
    ``other_cores`` is copied from a :class:`Times` (None for a plain list).
    """
    med, best = statistics.median(times), min(times)
    return {"steps": steps, "unit": unit, "repeats": len(times), "median_s": med,
            "min_s": best, "max_s": max(times), "rate": steps / med, "rate_best": steps / best,
            "times_s": list(times), "other_cores": getattr(times, "other_cores", None)}


def cpu_model() -> str:
    """The CPU's model name from /proc/cpuinfo (else ``platform.processor()`` or "unknown")."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def git_commit() -> str | None:
    """The checked-out commit of the git work tree holding this package, or None."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def machine_info() -> dict[str, Any]:
    """Platform, CPU, library versions (:func:`twolink_gym.files.package_versions`: by
    distribution name, ``twolink-gym``, ``numpy``, ..., and ``python``), numba threading and
    cache settings, git commit."""
    affinity: int | None
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = None
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = None
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu": cpu_model(),
        "cpu_count": os.cpu_count(), "cpu_affinity": affinity,
        **package_versions("twolink-gym", "numpy", "numba", "scipy", "gymnasium"),
        # numba.config sets its settings at import time, from the environment
        "NUMBA_NUM_THREADS": numba.config.NUMBA_NUM_THREADS,  # type: ignore[attr-defined]  # set at run time
        "numba_num_threads_used": numba.get_num_threads(), "numba_threading_layer": layer,
        "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR") or None,
        "NUMBA_DISABLE_JIT": bool(numba.config.DISABLE_JIT),  # type: ignore[attr-defined]  # set at run time
        "git_commit": git_commit(),
    }
