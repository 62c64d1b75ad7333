"""Speed of this checkout against another commit, side by side, timed alternately in one session.

On a shared VM the host moves single figures by 1.5x between runs minutes apart; timing the
two trees alternately, in separate processes that each load their own numba cache, is what
separates a change from that noise. Usage::

    python benchmarks/bench_ab.py BASE [--rounds R] [--repeats K] [--items LIST] [--quick]
                                       [--json PATH] [--controllers ...] [--scenarios ...]
                                       [--sizes ...] [--threads ...] [--arm-steps S]
                                       [--eval-seeds ...] [--wait-quiet S] [--verbose]

    python benchmarks/bench_ab.py HEAD --quick          # smoke test: ratios ~ 1
    python benchmarks/bench_ab.py HEAD --json ab.json   # the kernel rewrite against HEAD
    python benchmarks/bench_ab.py f2ddd9c --items kernel,rollout --sizes 1,1024

``BASE`` is any git revision; it is unpacked with ``git archive`` into a temporary folder (its
first process compiles its numba kernels, ~20 s, untimed). "this" is the working tree of this
checkout, uncommitted changes included. Each round runs one process on the base tree, then one
on this tree; every process runs the same probe code (this file, ``--probe`` mode) against the
public API only (``BatchSimulator``, ``simulate``, ``evaluate``, the Gymnasium vector envs), so
the probe works on both trees. The items (``--items``, default all):

1. ``kernel``: control steps/s of ``BatchSimulator(controller, scenario, n_arms=N,
   seeds=range(N), parallel=...)`` doing ``step(n, record=False)`` (``reset()`` before each
   repeat, untimed), for each controller (default pd, ncsmc, smc), scenario (paper, uncertain),
   N (1, 90, 1024, 8192) and thread setting (``1``: ``parallel=False``, serial; ``2``:
   ``parallel=True`` on 2 numba threads; ``1p``: ``parallel=True`` on 1 thread; N = 1 runs
   serial only). n = ceil(arm-steps / N) control steps per call, arm-steps = 300k by default
   (~0.3-0.5 s per call at the old kernel's ~0.7 M control steps/s per core);
2. ``rollout``: one 10 s rollout: ``simulate("ncsmc", scenario="paper")`` end to end (record
   and metrics included), and ``BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)``
   doing ``step(8000)`` with ``record=False`` and ``record=True`` (800 Hz: 8000 steps = 10 s);
3. ``evaluate``: ``evaluate(c, scenario=s, seeds=range(S), duration=10)`` end to end
   (metrics included) for each controller c and scenario s of the kernel item and S = 90 and
   1024, on all numba threads; its control steps/s;
4. ``vector``: ``gym.make_vec(id, num_envs=1024, vectorization_mode="vector_entry_point")`` for
   ``twolink_gym/Gains-v0`` and ``Residual-v0`` stepping seeded random actions (episodes reset
   between repeats, untimed; blocks shorter than an episode), on all numba threads; env steps/s,
   control steps/s, and the ratio to the bare kernel (``BatchSimulator`` with the env's
   controller, ``paper``, ``step(K, record=False)`` in chunks of the env's decision period K)
   timed interleaved with it in the same process.

Each table row gives, per tree, the best and the median over all repeats of all rounds (rates
use the best time: rate = steps / time), the ratio this/base of the best rates (> 1: this is
faster), ``spread`` (how far apart the per-process bests of one tree are, the larger of the two
trees: the run's own noise; ratios inside it mean nothing) and ``other`` (cores other processes
used while the row was timed, from /proc/stat, the larger of the trees; > 0.1 is a busy
machine). Repeats: ``--repeats`` K (default 3) for the kernel, evaluate at 90 seeds and the
vector envs; 5K for the short rollouts; K - 2 (at least 1) for evaluate at 1024 seeds.
The kernel item builds one simulator per (controller, scenario, N) and switches its public
``parallel`` attribute between thread settings (``--rebuild``: a new one per setting); its
building, the warm-up steps and the resets are untimed but make most of the item's wall time.

``--quick``: kernel at N = 1 and 1024, pd and ncsmc on paper; evaluate at 90 seeds; 1 round,
2 repeats (about a minute at the old speed). The default run takes under ~10 minutes at the
old speed on a 2-core VM (the base half dominates once this tree is faster). ``--json PATH``
writes every time, the plan and the machine. ``--wait-quiet S`` waits (up to S s) before
each row until other processes use < 0.1 cores (it cannot help when the host, not the VM, is
busy: the ``other`` column sees only this VM). The script exits 0 unless a process failed (a
row that failed is shown with its error and does not fail the run).
"""

from __future__ import annotations

import argparse
import gc
import hashlib
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
ITEMS = ("kernel", "rollout", "evaluate", "vector")
SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512dq", "avx512vl", "avx512bw")
VECTOR_IDS = ("twolink_gym/Gains-v0", "twolink_gym/Residual-v0")


@dataclass(frozen=True)
class Plan:
    """What every probe process measures (sent to it as JSON)."""

    items: tuple[str, ...] = ITEMS
    controllers: tuple[str, ...] = ("pd", "ncsmc", "smc")
    scenarios: tuple[str, ...] = ("paper", "uncertain")
    sizes: tuple[int, ...] = (1, 90, 1024, 8192)
    threads: tuple[str, ...] = ("1", "2")
    arm_steps: int = 300_000  # N * n per kernel call
    repeats: int = 3
    rollout_repeats: int = 15
    eval_seeds: tuple[int, ...] = (90, 1024)
    eval_repeats: tuple[int, ...] = (3, 1)
    duration: float = 10.0
    vector_ids: tuple[str, ...] = VECTOR_IDS
    vector_n: int = 1024
    vector_arm_steps: int = 300_000  # N * K * env steps per timed block
    wait_quiet: float = 0.0  # before each row, wait up to this many s for a quiet machine
    reuse_sim: bool = True  # kernel item: one simulator per (controller, scenario, N)


QUICK = dict(controllers=("pd", "ncsmc"), scenarios=("paper",), sizes=(1, 1024), repeats=2,
             rollout_repeats=5, eval_seeds=(90,), eval_repeats=(2,))


# --- the probe (runs in a child process, against one tree) ----------------------------------


def _cpu_snapshot() -> tuple[float | None, float, float]:
    """(machine busy CPU s from /proc/stat or None, this process's CPU s, wall s).

    The same as ``twolink_gym.bench.common.cpu_snapshot``, repeated on purpose: the probe runs
    against any base commit, including ones from before that module existed.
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


def _other_cores(a: tuple[float | None, float, float], b: tuple[float | None, float, float]
                 ) -> float | None:
    """Cores busy with other processes than this one between snapshots a and b."""
    if a[0] is None or b[0] is None or b[2] <= a[2]:
        return None
    return max(0.0, ((b[0] - a[0]) - (b[1] - a[1])) / (b[2] - a[2]))


WAIT = {"max_s": 0.0, "waited_s": 0.0, "gave_up": 0}  # the probe's --wait-quiet bookkeeping


def _wait_quiet(max_wait: float, window: float = 1.0, threshold: float = 0.1) -> None:
    """Wait (up to ``max_wait`` s) until other processes use < ``threshold`` cores for a
    ``window``; the time waited goes to :data:`WAIT`."""
    t0 = time.perf_counter()
    while True:
        a = _cpu_snapshot()
        time.sleep(window)
        other = _other_cores(a, _cpu_snapshot())
        waited = time.perf_counter() - t0
        if other is None or other < threshold or waited >= max_wait:
            WAIT["waited_s"] += waited
            WAIT["gave_up"] += int(other is not None and other >= threshold)
            return


def _timed_repeats(fns: dict[str, Callable[[], Any]], setups: dict[str, Callable[[], Any]],
                   repeats: int) -> tuple[dict[str, list[float]], float | None]:
    """Wall times of each of ``fns`` (each after its untimed setup), interleaved per repeat,
    garbage collection off; and the cores other processes used meanwhile. Waits for a quiet
    machine first when ``WAIT["max_s"]`` > 0."""
    times: dict[str, list[float]] = {k: [] for k in fns}
    if WAIT["max_s"] > 0:
        _wait_quiet(WAIT["max_s"])
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        snap = _cpu_snapshot()
        for _ in range(repeats):
            for k, fn in fns.items():
                setups[k]()
                t0 = time.perf_counter()
                fn()
                times[k].append(time.perf_counter() - t0)
        other = _other_cores(snap, _cpu_snapshot())
    finally:
        if was:
            gc.enable()
    return times, other


def _set_threads(numba: Any, n: int) -> None:
    numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))


def _guard(row: dict[str, Any], fn: Callable[[], dict[str, Any]], verbose: bool
           ) -> dict[str, Any]:
    """``row`` updated with ``fn()``'s numbers, or with the error it raised (the probe goes on:
    a tree half-way through a rewrite may fail one item and pass the rest)."""
    t0 = time.perf_counter()
    try:
        row.update(fn())
    except Exception as exc:  # noqa: BLE001 - reported in the table and the JSON
        row["error"] = f"{type(exc).__name__}: {exc}"
    row["row_s"] = time.perf_counter() - t0  # the row's wall time, building included
    if verbose:
        best = min(row["times"]) if row.get("times") else None
        print(f"  [{time.perf_counter() - t0:6.2f} s] {row['label']}: "
              f"{row.get('error') or f'best {best:.4f} s'}", file=sys.stderr, flush=True)
    return row


def thread_settings(n_arms: int, threads: Sequence[str]) -> list[tuple[str, bool, int]]:
    """(label, parallel, numba threads) of each thread setting that applies to ``n_arms``.

    ``"1"``: serial (``parallel=False``); ``"T"`` (T > 1): ``parallel=True`` on T threads;
    ``"Tp"``: ``parallel=True`` on T threads (so ``"1p"`` is the parallel kernel on 1 thread).
    One arm runs serial only.
    """
    if n_arms == 1:
        return [("1", False, 1)]
    out = []
    for t in threads:
        par = t.endswith("p")
        n = int(t.rstrip("p"))
        out.append((t, par or n > 1, n))
    return out


def probe_kernel(tg: Any, numba: Any, plan: Plan, verbose: bool) -> list[dict[str, Any]]:
    rows = []
    for ctrl in plan.controllers:
        for scen in plan.scenarios:
            for n_arms in plan.sizes:
                sims: list[Any] = []  # the (ctrl, scen, N) simulator, built once when reused
                for tlabel, par, nthr in thread_settings(n_arms, plan.threads):
                    n = max(1, math.ceil(plan.arm_steps / n_arms))
                    key = f"{ctrl}/{scen}/N={n_arms}/threads={tlabel}"
                    row: dict[str, Any] = {
                        "key": key, "label": key, "controller": ctrl, "scenario": scen,
                        "N": n_arms, "threads": tlabel, "parallel": par, "n_steps": n,
                        "control_steps": n_arms * n}

                    def run(ctrl=ctrl, scen=scen, n_arms=n_arms, par=par, nthr=nthr, n=n,
                            sims=sims, row=row):
                        if nthr > numba.config.NUMBA_NUM_THREADS:
                            raise RuntimeError(f"numba has {numba.config.NUMBA_NUM_THREADS} "
                                               f"threads, {nthr} asked")
                        _set_threads(numba, nthr)
                        t0 = time.perf_counter()
                        if sims and plan.reuse_sim and hasattr(sims[0], "parallel"):
                            sim = sims[0]
                            sim.parallel = par  # the public switch step() reads
                            row["reused"] = True
                        else:
                            sim = tg.BatchSimulator(ctrl, scen, n_arms=n_arms,
                                                    seeds=list(range(n_arms)), parallel=par)
                            sims[:] = [sim]
                        row["build_s"] = time.perf_counter() - t0
                        sim.step(min(n, 20), record=False)  # untimed: loads the kernel
                        done: list[Any] = []
                        times, other = _timed_repeats(
                            {"k": lambda: done.append(sim.step(n, record=False)[1])},
                            {"k": sim.reset}, plan.repeats)
                        lost = max(int((d < n).sum()) for d in done)
                        return {"times": times["k"], "other_cores": other, "diverged": lost}

                    rows.append(_guard(row, run, verbose))
    return rows


def probe_rollout(tg: Any, numba: Any, plan: Plan, verbose: bool) -> list[dict[str, Any]]:
    _set_threads(numba, 1)
    period = tg.get_scenario("paper").control_period
    n = round(plan.duration / period)
    rows = []

    def sim_run():
        run = tg.simulate("ncsmc", scenario="paper", duration=plan.duration)  # untimed warm
        times, other = _timed_repeats(
            {"k": lambda: tg.simulate("ncsmc", scenario="paper", duration=plan.duration)},
            {"k": lambda: None}, plan.rollout_repeats)
        return {"times": times["k"], "other_cores": other, "diverged": int(bool(run.diverged))}

    rows.append(_guard({"key": "simulate", "label": f"simulate('ncsmc', 'paper'), "
                        f"{plan.duration:g} s", "control_steps": n}, sim_run, verbose))
    for rec in (False, True):
        def step_run(rec=rec):
            sim = tg.BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)
            sim.step(20, record=rec)
            done: list[Any] = []
            times, other = _timed_repeats({"k": lambda: done.append(sim.step(n, record=rec)[1])},
                                          {"k": sim.reset}, plan.rollout_repeats)
            return {"times": times["k"], "other_cores": other,
                    "diverged": max(int((d < n).sum()) for d in done)}

        rows.append(_guard({"key": f"step/record={rec}",
                            "label": f"BatchSimulator N=1 step({n}, record={rec})",
                            "control_steps": n}, step_run, verbose))
    return rows


def probe_evaluate(tg: Any, numba: Any, plan: Plan, verbose: bool) -> list[dict[str, Any]]:
    _set_threads(numba, numba.config.NUMBA_NUM_THREADS)
    rows = []
    for c in plan.controllers:
        for s in plan.scenarios:
            n = round(plan.duration / tg.get_scenario(s).control_period)
            tg.evaluate(c, scenario=s, seeds=[0, 1], duration=0.5)  # untimed: loads the kernel
            for n_seeds, reps in zip(plan.eval_seeds, plan.eval_repeats, strict=True):
                def run(c=c, s=s, n_seeds=n_seeds, reps=reps):
                    out: list[Any] = []
                    times, other = _timed_repeats(
                        {"k": lambda: out.append(tg.evaluate(
                            c, scenario=s, seeds=list(range(n_seeds)),
                            duration=plan.duration))},
                        {"k": lambda: None}, reps)
                    return {"times": times["k"], "other_cores": other,
                            "diverged": max(int(r.diverged.sum()) for r in out),
                            "tv_rate_mean": float(out[-1].mean("tv_rate")[0])}

                rows.append(_guard({"key": f"evaluate/{c}/{s}/S={n_seeds}",
                                    "label": f"evaluate('{c}', '{s}', {n_seeds} seeds, "
                                             f"{plan.duration:g} s)",
                                    "seeds": n_seeds, "control_steps": n_seeds * n,
                                    "threads": numba.config.NUMBA_NUM_THREADS}, run, verbose))
    return rows


def probe_vector(tg: Any, numba: Any, plan: Plan, verbose: bool) -> list[dict[str, Any]]:
    # the probe process only, after run_probe put the tree under test on sys.path
    import gymnasium as gym  # noqa: PLC0415  in the probe only (the driver needs none)
    import numpy as np  # noqa: PLC0415  in the probe only (the driver needs none)

    _set_threads(numba, numba.config.NUMBA_NUM_THREADS)
    n_envs = plan.vector_n
    rows = []
    for env_id in plan.vector_ids:
        name = env_id.split("/")[-1]
        row: dict[str, Any] = {"key": f"vector/{name}", "label": f"{name} vector env",
                               "env_id": env_id, "N": n_envs}

        def run(env_id=env_id, row=row):
            venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point")
            try:
                u = getattr(venv, "unwrapped", venv)
                k = int(getattr(venv, "decision_period", None) or u.decision_period)
                ctrl = str(getattr(venv, "controller_name", None) or u.controller_name)
                single = gym.make(env_id)
                episode = int(getattr(single.unwrapped, "max_steps", 0) or 10**9)
                single.close()
                block = max(1, min(math.ceil(plan.vector_arm_steps / (n_envs * k)), episode - 5))
                venv.action_space.seed(0)
                actions = [np.asarray(venv.action_space.sample()) for _ in range(block)]
                venv.reset(seed=1)
                for a in actions[:3]:  # untimed: loads compiled code, Gymnasium's checks
                    venv.step(a)
                ended: list[int] = []

                def env_block():
                    step = venv.step
                    for a in actions:
                        _, _, term, trunc, _ = step(a)
                        ended.append(int(np.sum(term) + np.sum(trunc)))

                sim = tg.BatchSimulator(ctrl, "paper", n_arms=n_envs)
                sim.step(k, record=False)
                done: list[Any] = []

                def kernel_block():
                    step = sim.step
                    for _ in range(block):
                        done.append(step(k, record=False)[1])

                times, other = _timed_repeats({"env": env_block, "kernel": kernel_block},
                                              {"env": lambda: venv.reset(seed=1),
                                               "kernel": sim.reset}, plan.repeats)
            finally:
                venv.close()
            row.update(controller=ctrl, K=k, block=block, env_steps=n_envs * block,
                       control_steps=n_envs * block * k, parallel=bool(sim.parallel))
            return {"times": times["env"], "kernel_times": times["kernel"],
                    "other_cores": other, "episodes_ended": sum(ended),
                    "diverged": max(int((d < k).sum()) for d in done)}

        rows.append(_guard(row, run, verbose))
    return rows


PROBES = {"kernel": probe_kernel, "rollout": probe_rollout, "evaluate": probe_evaluate,
          "vector": probe_vector}


def run_probe(tree: str, plan: Plan, verbose: bool = False) -> dict[str, Any]:
    """Every item of ``plan`` measured on the ``twolink_gym`` of ``tree`` (this process)."""
    t0 = time.perf_counter()
    here = str(Path(__file__).resolve().parent)
    sys.path[:] = [tree] + [p for p in sys.path if p not in ("", here, tree)]
    # timed (import_s), and twolink_gym from the tree under test: imported only now
    import numba  # noqa: PLC0415  timed in import_s, after sys.path is set
    import numpy as np  # noqa: PLC0415  timed in import_s, after sys.path is set

    import twolink_gym as tg  # noqa: PLC0415  the tree under test's, after sys.path is set

    pkg = Path(tg.__file__).resolve().parent
    if pkg.parent != Path(tree).resolve():
        raise RuntimeError(f"imported twolink_gym from {pkg}, not from the tree {tree}")
    digest = hashlib.sha256()
    for f in sorted(pkg.rglob("*.py")):  # what this process ran: the tree may be edited meanwhile
        digest.update(str(f.relative_to(pkg)).encode() + b"\0" + f.read_bytes())
    out: dict[str, Any] = {"tree": tree, "twolink_gym": str(pkg),
                           "source_sha256": digest.hexdigest()[:16], "import_s":
                           time.perf_counter() - t0, "numba": numba.__version__,
                           "numpy": np.__version__, "python": platform.python_version(),
                           "NUMBA_NUM_THREADS": numba.config.NUMBA_NUM_THREADS, "items": {}}
    try:
        import llvmlite.binding as llvm  # noqa: PLC0415  in the probe only, informational

        out["llvm_cpu"] = llvm.get_host_cpu_name()
    except Exception:  # noqa: BLE001 - informational only
        out["llvm_cpu"] = None
    WAIT["max_s"] = plan.wait_quiet
    for item in plan.items:
        t_item = time.perf_counter()
        try:
            out["items"][item] = PROBES[item](tg, numba, plan, verbose)
        except Exception as exc:  # noqa: BLE001 - the item failed before its first row
            out["items"][item] = [{"key": f"{item}/setup", "label": f"{item} (setup)",
                                   "error": f"{type(exc).__name__}: {exc}"}]
        out.setdefault("item_s", {})[item] = time.perf_counter() - t_item
    try:
        out["threading_layer"] = numba.threading_layer()
    except ValueError:  # no parallel function ran
        out["threading_layer"] = None
    out["wall_s"] = time.perf_counter() - t0
    out["wait_quiet"] = dict(WAIT)
    return out


def _plan_from_json(text: str) -> Plan:
    d = json.loads(text)
    return Plan(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


# --- the driver -------------------------------------------------------------------------------


def cpu_info(text: str | None = None) -> dict[str, Any]:
    """CPU model, logical CPUs and which SIMD flags /proc/cpuinfo lists (``text``: its
    contents, for tests)."""
    if text is None:
        try:
            text = Path("/proc/cpuinfo").read_text()
        except OSError:
            text = ""
    model, flags = None, None
    for line in text.splitlines():
        key, _, val = line.partition(":")
        if key.strip() == "model name" and model is None:
            model = val.strip()
        elif key.strip() in ("flags", "Features") and flags is None:
            flags = set(val.split())
    flags = flags or set()
    return {"model": model or platform.processor() or "unknown", "cpus": os.cpu_count(),
            "simd": {f: f in flags for f in SIMD_FLAGS}}


def parse_items(text: str) -> tuple[str, ...]:
    """``"kernel,rollout"``, ``"1,3"`` or ``"all"`` -> item names, in the order of ITEMS."""
    chosen = set()
    for tok in (t.strip().lower() for t in text.split(",") if t.strip()):
        if tok == "all":
            chosen.update(ITEMS)
        elif tok.isdigit() and 1 <= int(tok) <= len(ITEMS):
            chosen.add(ITEMS[int(tok) - 1])
        elif tok in ITEMS:
            chosen.add(tok)
        else:
            raise ValueError(f"unknown item {tok!r}: choose from {', '.join(ITEMS)} or 1-4")
    if not chosen:
        raise ValueError("--items names no item")
    return tuple(i for i in ITEMS if i in chosen)


def _csv(conv: Callable[[str], Any]) -> Callable[[str], tuple[Any, ...]]:
    def parse(text: str) -> tuple[Any, ...]:
        vals = tuple(conv(t.strip()) for t in text.split(",") if t.strip())
        if not vals:
            raise argparse.ArgumentTypeError("empty list")
        return vals
    return parse


def _positive_int(text: str) -> int:
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _thread_token(text: str) -> str:
    t = text.strip().lower()
    if not t.rstrip("p").isdigit() or int(t.rstrip("p")) < 1 or t.count("p") > 1:
        raise argparse.ArgumentTypeError(f"thread setting {text!r}: 1, 2, ... or 1p, 2p, ...")
    return t


@dataclass
class Stat:
    """One row of one tree, pooled over its processes (rounds)."""

    times: list[float] = field(default_factory=list)
    bests: list[float] = field(default_factory=list)  # per process
    kernel_times: list[float] = field(default_factory=list)
    others: list[float] = field(default_factory=list)
    diverged: int = 0
    ended: int = 0
    errors: list[str] = field(default_factory=list)
    row: dict[str, Any] = field(default_factory=dict)

    def add(self, r: dict[str, Any]) -> None:
        self.row = self.row or r
        if r.get("error"):
            self.errors.append(r["error"])
            return
        self.times += r["times"]
        self.bests.append(min(r["times"]))
        self.kernel_times += r.get("kernel_times", [])
        if r.get("other_cores") is not None:
            self.others.append(r["other_cores"])
        self.diverged = max(self.diverged, int(r.get("diverged") or 0))
        self.ended += int(r.get("episodes_ended") or 0)

    @property
    def ok(self) -> bool:
        return bool(self.times)

    @property
    def best(self) -> float:
        return min(self.times)

    @property
    def median(self) -> float:
        return statistics.median(self.times)

    @property
    def spread(self) -> float | None:
        return max(self.bests) / min(self.bests) - 1 if len(self.bests) > 1 else None


def pool(processes: list[dict[str, Any]]) -> dict[str, dict[str, dict[str, Stat]]]:
    """item -> row key -> tree ("base"/"this") -> Stat, over every finished process."""
    out: dict[str, dict[str, dict[str, Stat]]] = {}
    for p in processes:
        res = p.get("result")
        if not res:
            continue
        for item, rows in res["items"].items():
            for r in rows:
                out.setdefault(item, {}).setdefault(r["key"], {}).setdefault(
                    p["tree"], Stat()).add(r)
    return out


def _fmt_rate(x: float | None) -> str:
    return "-" if x is None else f"{x / 1e6:.3f}"


def _ratio(b: Stat | None, t: Stat | None, steps: float) -> tuple[float | None, str]:
    if b is None or t is None or not b.ok or not t.ok:
        return None, "-"
    r = b.best / t.best  # the same steps: rate ratio this/base
    return r, f"{r:.2f}x"


def _noise(b: Stat | None, t: Stat | None) -> tuple[str, str]:
    spreads = [s.spread for s in (b, t) if s is not None and s.spread is not None]
    others = [o for s in (b, t) if s is not None for o in s.others]
    return (f"{100 * max(spreads):.0f}%" if spreads else "-",
            f"{max(others):.2f}" if others else "-")


def _flags(b: Stat | None, t: Stat | None) -> str:
    notes = []
    for name, s in (("base", b), ("this", t)):
        if s is None:
            notes.append(f"{name}: not run")
        elif s.errors:
            notes.append(f"{name}: {s.errors[0][:70]}")
        elif s.diverged:
            notes.append(f"{name}: {s.diverged} arm(s) lost")
    return "  ! " + "; ".join(notes) if notes else ""


def _cells(s: Stat | None, steps: float, as_time: bool) -> list[str]:
    if s is None or not s.ok:
        return ["-", "-"]
    if as_time:
        return [f"{1e3 * s.best:.2f}", f"{1e3 * s.median:.2f}"]
    return [_fmt_rate(steps / s.best), _fmt_rate(steps / s.median)]


def build_tables(pooled: dict[str, dict[str, dict[str, Stat]]]) -> tuple[list[str],
                                                                             list[dict]]:
    """The printed tables (lines) and their rows as dicts (for the JSON)."""
    lines: list[str] = []
    rows: list[dict[str, Any]] = []
    head_tail = f"{'this/base':>9} {'spread':>6} {'other':>5}"

    def summary_row(item: str, key: str, b: Stat | None, t: Stat | None, steps: float,
                    extra: dict[str, Any] | None = None) -> dict[str, Any]:
        d: dict[str, Any] = {"item": item, "key": key, "control_steps": steps}
        for name, s in (("base", b), ("this", t)):
            if s is not None and s.ok:
                d[name] = {"best_s": s.best, "median_s": s.median, "rate_best": steps / s.best,
                           "rate_median": steps / s.median, "repeats": len(s.times),
                           "process_bests_s": s.bests, "spread": s.spread,
                           "other_cores_max": max(s.others) if s.others else None,
                           "diverged": s.diverged}
            elif s is not None:
                d[name] = {"errors": s.errors}
        d["ratio"] = _ratio(b, t, steps)[0]
        d.update(extra or {})
        rows.append(d)
        return d

    if "kernel" in pooled:
        lines += ["1. kernel: BatchSimulator(c, s, n_arms=N, seeds=range(N)).step(n, "
                  "record=False); M control steps/s (best, median)",
                  f"{'controller':<10} {'scenario':<9} {'N':>5} {'thr':>3} {'n':>6} | "
                  f"{'base':>7} {'med':>7} | {'this':>7} {'med':>7} | {head_tail}"]
        for key, trees in pooled["kernel"].items():
            b, t = trees.get("base"), trees.get("this")
            r = (b or t).row
            steps = r.get("control_steps", 0)
            summary_row("kernel", key, b, t, steps)
            sp, ot = _noise(b, t)
            lines.append(f"{r['controller']:<10} {r['scenario']:<9} {r['N']:>5} "
                         f"{r['threads']:>3} {r['n_steps']:>6} | "
                         + " ".join(f"{c:>7}" for c in _cells(b, steps, False)) + " | "
                         + " ".join(f"{c:>7}" for c in _cells(t, steps, False)) + " | "
                         f"{_ratio(b, t, steps)[1]:>9} {sp:>6} {ot:>5}{_flags(b, t)}")
        lines.append("")
    if "rollout" in pooled:
        lines += ["2. one 10 s rollout, 1 thread: wall ms (best, median) and M control "
                  "steps/s (best)",
                  f"{'item':<48} | {'base ms':>8} {'med':>8} {'Mcs/s':>6} | {'this ms':>8} "
                  f"{'med':>8} {'Mcs/s':>6} | {head_tail}"]
        for key, trees in pooled["rollout"].items():
            b, t = trees.get("base"), trees.get("this")
            r = (b or t).row
            steps = r.get("control_steps", 0)
            summary_row("rollout", key, b, t, steps)
            sp, ot = _noise(b, t)
            cb, ct = _cells(b, steps, True), _cells(t, steps, True)
            rb = _fmt_rate(steps / b.best) if b is not None and b.ok else "-"
            rt = _fmt_rate(steps / t.best) if t is not None and t.ok else "-"
            lines.append(f"{r['label']:<48} | {cb[0]:>8} {cb[1]:>8} {rb:>6} | {ct[0]:>8} "
                         f"{ct[1]:>8} {rt:>6} | {_ratio(b, t, steps)[1]:>9} {sp:>6} "
                         f"{ot:>5}{_flags(b, t)}")
        lines.append("")
    if "evaluate" in pooled:
        lines += ["3. evaluate end to end (metrics included), all threads: wall s (best, "
                  "median) and M control steps/s (best, median)",
                  f"{'item':<48} | {'base s':>7} {'med':>7} {'Mcs/s':>6} {'med':>6} | "
                  f"{'this s':>7} {'med':>7} {'Mcs/s':>6} {'med':>6} | {head_tail}"]
        for key, trees in pooled["evaluate"].items():
            b, t = trees.get("base"), trees.get("this")
            r = (b or t).row
            steps = r.get("control_steps", 0)
            summary_row("evaluate", key, b, t, steps)
            sp, ot = _noise(b, t)
            cells = []
            for s in (b, t):
                if s is None or not s.ok:
                    cells.append(f"{'-':>7} {'-':>7} {'-':>6} {'-':>6}")
                else:
                    cells.append(f"{s.best:>7.2f} {s.median:>7.2f} "
                                 f"{_fmt_rate(steps / s.best):>6} "
                                 f"{_fmt_rate(steps / s.median):>6}")
            lines.append(f"{r['label']:<48} | {cells[0]} | {cells[1]} | "
                         f"{_ratio(b, t, steps)[1]:>9} {sp:>6} {ot:>5}{_flags(b, t)}")
        lines.append("")
    if "vector" in pooled:
        lines += ["4. vector envs, random actions, all threads: k env steps/s and M control "
                  "steps/s (best); kernel: the bare kernel's M control steps/s in step(K) chunks "
                  "in the same process (best); xkern: env over kernel",
                  f"{'env':<12} {'N':>5} {'K':>3} {'blk':>4} | {'kenv/s':>7} {'Mcs/s':>6} "
                  f"{'kernel':>6} {'xkern':>5} | {'kenv/s':>7} {'Mcs/s':>6} {'kernel':>6} "
                  f"{'xkern':>5} | {head_tail}"]
        for key, trees in pooled["vector"].items():
            b, t = trees.get("base"), trees.get("this")
            r = (b or t).row
            steps = r.get("control_steps", 0)
            envs = r.get("env_steps", 0)
            extra: dict[str, Any] = {"env_steps": envs}
            cells = []
            for name, s in (("base", b), ("this", t)):
                if s is None or not s.ok:
                    cells.append(f"{'-':>7} {'-':>6} {'-':>6} {'-':>5}")
                    continue
                xk = min(s.kernel_times) / s.best if s.kernel_times else None
                extra[f"{name}_env_rate_best"] = envs / s.best
                extra[f"{name}_kernel_rate_best"] = (steps / min(s.kernel_times)
                                                     if s.kernel_times else None)
                extra[f"{name}_x_kernel"] = xk
                extra[f"{name}_episodes_ended"] = s.ended
                kr = _fmt_rate(extra[f"{name}_kernel_rate_best"])
                cells.append(f"{envs / s.best / 1e3:>7.1f} {_fmt_rate(steps / s.best):>6} "
                             f"{kr:>6} " + (f"{xk:>5.2f}" if xk is not None else f"{'-':>5}"))
            summary_row("vector", key, b, t, steps, extra)
            sp, ot = _noise(b, t)
            name = r.get("env_id", key).split("/")[-1]
            lines.append(f"{name:<12} {r.get('N', '-'):>5} {r.get('K', '-'):>3} "
                         f"{r.get('block', '-'):>4} | {cells[0]} | {cells[1]} | "
                         f"{_ratio(b, t, steps)[1]:>9} {sp:>6} {ot:>5}{_flags(b, t)}")
        ended = {n: sum(s.ended for s in (tr.get(n) for tr in pooled["vector"].values())
                        if s is not None) for n in ("base", "this")}
        lines.append(f"(episodes that ended inside timed blocks, autoreset included: base "
                     f"{ended['base']}, this {ended['this']})")
        lines.append("")
    return lines, rows


def _git(*args: str) -> str | None:
    done = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True,
                          check=False)
    return done.stdout.strip() if done.returncode == 0 else None


def _run_process(tree: str, plan_path: str, out_path: str, verbose: bool, timeout: float
                 ) -> tuple[int, str, dict[str, Any] | None]:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--probe", tree, plan_path, out_path]
    if verbose:
        cmd.append("--verbose")
    try:
        done = subprocess.run(cmd, cwd=tree, stdout=subprocess.PIPE,
                              stderr=None if verbose else subprocess.PIPE, text=True,
                              timeout=timeout, check=False)
    except subprocess.TimeoutExpired:
        return -1, f"timed out after {timeout:g} s", None
    err = done.stderr or ""
    if done.returncode != 0 or not Path(out_path).is_file():
        return done.returncode, err.strip()[-2000:], None
    return 0, err.strip()[-2000:], json.loads(Path(out_path).read_text())


def _eval_repeats(k: int, seeds: Sequence[int]) -> tuple[int, ...]:
    """Repeats per process of evaluate at each seed count: ``k`` up to 128 seeds (one block),
    ``k - 2`` (at least 1) above (1024 seeds take ~10-20 s at the old speed)."""
    return tuple(k if s <= 128 else max(1, k - 2) for s in seeds)


def build_plan(args: argparse.Namespace) -> Plan:
    plan = Plan(**QUICK) if args.quick else Plan()
    changes: dict[str, Any] = {"items": args.items, "wait_quiet": max(0.0, args.wait_quiet)}
    for name in ("controllers", "scenarios", "sizes", "threads"):
        if getattr(args, name) is not None:
            changes[name] = getattr(args, name)
    if args.rebuild:
        changes["reuse_sim"] = False
    if args.arm_steps is not None:
        changes["arm_steps"] = changes["vector_arm_steps"] = args.arm_steps
    if args.repeats is not None:
        k = args.repeats
        changes.update(repeats=k, rollout_repeats=5 * k,
                       eval_repeats=_eval_repeats(k, plan.eval_seeds))
    if args.eval_seeds is not None:
        k = changes.get("repeats", plan.repeats)
        changes.update(eval_seeds=args.eval_seeds,
                       eval_repeats=_eval_repeats(k, args.eval_seeds))
    return replace(plan, **changes)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["--probe"]:  # child process: one tree, results to a JSON file
        tree, plan_path, out_path = argv[1:4]
        res = run_probe(tree, _plan_from_json(Path(plan_path).read_text()),
                        verbose="--verbose" in argv[4:])
        Path(out_path).write_text(json.dumps(res, indent=1) + "\n")
        return 0
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="Items: 1 kernel, 2 rollout, 3 evaluate, 4 vector "
                                       "(see the module docstring).")
    p.add_argument("base", help="the commit to compare with (any git revision, e.g. HEAD)")
    p.add_argument("--rounds", type=_positive_int, default=None,
                   help="base/this process pairs (default 2; 1 with --quick)")
    p.add_argument("--repeats", type=_positive_int, default=None,
                   help="timings per row per process (default 3; 2 with --quick)")
    p.add_argument("--items", type=str, default="all",
                   help="comma list of kernel,rollout,evaluate,vector (or 1-4, or all)")
    p.add_argument("--quick", action="store_true",
                   help="N = 1 and 1024, pd and ncsmc on paper, evaluate at 90 seeds, 1 round, "
                        "2 repeats")
    p.add_argument("--json", metavar="PATH", help="write every number here")
    p.add_argument("--controllers", type=_csv(str),
                   help="kernel and evaluate items: e.g. pd,ncsmc,smc")
    p.add_argument("--scenarios", type=_csv(str),
                   help="kernel and evaluate items: e.g. paper,uncertain")
    p.add_argument("--sizes", type=_csv(_positive_int), help="kernel item: e.g. 1,90,1024,8192")
    p.add_argument("--threads", type=_csv(_thread_token),
                   help="kernel item: 1 (serial), 2 (parallel, 2 threads), 1p (parallel, 1 "
                        "thread); default 1,2")
    p.add_argument("--rebuild", action="store_true",
                   help="kernel item: build a new simulator for each thread setting (default: "
                        "one per controller, scenario and N, switching its parallel attribute; "
                        "a 8192-arm uncertain batch takes 5-8 s to build)")
    p.add_argument("--arm-steps", type=_positive_int, default=None,
                   help="N * n per kernel call and per vector-env block (default 300000)")
    p.add_argument("--eval-seeds", type=_csv(_positive_int), default=None,
                   help="evaluate item: seed counts (default 90,1024; 90 with --quick)")
    p.add_argument("--wait-quiet", type=float, default=0.0, metavar="SECONDS",
                   help="before each row, wait up to SECONDS for other processes to use < 0.1 "
                        "cores over 1 s (default 0: do not wait)")
    p.add_argument("--timeout", type=float, default=3600.0,
                   help="seconds one probe process may take (default 3600)")
    p.add_argument("--verbose", action="store_true", help="each row's time as it is measured")
    args = p.parse_args(argv)
    try:
        args.items = parse_items(args.items)
    except ValueError as exc:
        p.error(str(exc))
    rounds = args.rounds or (1 if args.quick else 2)
    plan = build_plan(args)
    if args.json:
        jp = Path(args.json)
        if jp.is_dir() or not jp.parent.is_dir():
            p.error(f"--json {args.json}: not a file in an existing folder")
    base_sha = _git("rev-parse", "--verify", f"{args.base}^{{commit}}")
    if base_sha is None:
        p.error(f"{args.base!r} is not a commit of {ROOT}")
    started = datetime.now(timezone.utc).astimezone()
    head = _git("rev-parse", "HEAD")
    dirty = bool(_git("status", "--porcelain", "--untracked-files=no"))
    cpu = cpu_info()
    load0 = os.getloadavg()
    print(f"bench_ab {started.isoformat(timespec='seconds')}: base {args.base} "
          f"({base_sha[:10]}) vs this checkout ({(head or '?')[:10]}"
          f"{', uncommitted changes' if dirty else ''}); {rounds} round(s), items "
          f"{', '.join(plan.items)}", flush=True)
    processes: list[dict[str, Any]] = []
    t_all = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="bench_ab_") as tmp:
        base_tree = Path(tmp) / "base"
        base_tree.mkdir()
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", base_sha],
                                 capture_output=True, check=False)
        if archive.returncode != 0:
            p.error(f"git archive {args.base} failed: {archive.stderr.decode().strip()}")
        subprocess.run(["tar", "-x", "-C", str(base_tree)], input=archive.stdout, check=True)
        plan_path = Path(tmp) / "plan.json"
        plan_path.write_text(json.dumps(asdict(plan)))
        for r in range(rounds):
            for tree_name, tree in (("base", str(base_tree)), ("this", str(ROOT))):
                out_path = Path(tmp) / f"r{r}_{tree_name}.json"
                t0 = time.perf_counter()
                rc, err, res = _run_process(tree, str(plan_path), str(out_path), args.verbose,
                                            args.timeout)
                wall = time.perf_counter() - t0
                processes.append({"round": r + 1, "tree": tree_name, "returncode": rc,
                                  "wall_s": wall, "stderr_tail": err, "result": res})
                if res is None:
                    print(f"round {r + 1}/{rounds} {tree_name}: FAILED (exit {rc}) after "
                          f"{wall:.1f} s\n{err}", flush=True)
                    continue
                n_err = sum(1 for rows in res["items"].values() for x in rows if x.get("error"))
                items = ", ".join(f"{k} {v:.1f} s" for k, v in res.get("item_s", {}).items())
                waited = res.get("wait_quiet", {}).get("waited_s", 0.0)
                print(f"round {r + 1}/{rounds} {tree_name}: {wall:.1f} s (sources "
                      f"{res.get('source_sha256', '?')[:8]}, import "
                      f"{res['import_s']:.1f} s; {items}"
                      + (f"; waited {waited:.0f} s for quiet" if waited else "") + ")"
                      + (f", {n_err} row(s) failed" if n_err else ""), flush=True)
    total = time.perf_counter() - t_all
    load1 = os.getloadavg()
    done = [x["result"] for x in processes if x["result"]]
    info = done[0] if done else {}
    simd = " ".join(f"{f}{'+' if v else '-'}" for f, v in cpu["simd"].items())
    print()
    print(f"machine: {cpu['model']}, {cpu['cpus']} CPUs; SIMD flags: {simd}; LLVM host CPU "
          f"{info.get('llvm_cpu')}")
    print(f"python {info.get('python')}, numpy {info.get('numpy')}, numba {info.get('numba')} "
          f"(NUMBA_NUM_THREADS={info.get('NUMBA_NUM_THREADS')}, threading layer "
          f"{info.get('threading_layer')}); load average (1 min) {load0[0]:.2f} at start, "
          f"{load1[0]:.2f} at end; total {total:.0f} s")
    print("best / med: best and median over all repeats of all rounds; this/base: ratio of "
          "the best rates (> 1: this is faster);\nspread: how far apart one tree's per-process "
          "bests are (the larger tree; noise); other: cores other processes used (max)")
    print()
    for name in ("base", "this"):
        versions = {x["result"].get("source_sha256") for x in processes
                    if x["result"] and x["tree"] == name}
        if len(versions) > 1:
            print(f"WARNING: the {name} tree's twolink_gym sources changed between rounds "
                  f"({len(versions)} versions): its rows pool different code\n")
    pooled = pool(processes)
    lines, rows = build_tables(pooled)
    print("\n".join(lines))
    failed = [x for x in processes if x["result"] is None]
    if args.json:
        from_env = {k: os.environ.get(k) for k in ("NUMBA_NUM_THREADS", "NUMBA_CACHE_DIR",
                                                   "NUMBA_THREADING_LAYER", "OMP_NUM_THREADS")}
        data = {"started": started.isoformat(timespec="seconds"), "argv": argv,
                "base": args.base, "base_commit": base_sha, "this_head": head,
                "this_dirty": dirty, "rounds": rounds, "plan": asdict(plan), "cpu": cpu,
                "platform": platform.platform(), "environment": from_env,
                "loadavg_start": load0, "loadavg_end": load1, "total_s": total,
                "summary": rows, "processes": processes}
        tmp_json = Path(args.json + ".tmp")
        tmp_json.write_text(json.dumps(data, indent=1) + "\n")
        tmp_json.replace(args.json)
        print(f"wrote {args.json}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
