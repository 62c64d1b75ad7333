"""Speed benchmark of the twolink-gym rollout kernel, beside peers measured in the same run.

Usage::

    twolink bench [--quick] [--json PATH] [--cold-compile] [--wait-quiet S]
    python benchmarks/bench_speed.py [--quick] [--json PATH] [--cold-compile] [--wait-quiet S]

or :func:`run_speed_benchmark` from Python.

Everything is measured in ONE process and ONE run, and reported as ratios to peers timed in
that same run (a 2-core VM is too noisy for absolute figures to compare across runs):

1. warm-up: the first calls that load (or compile) the numba kernels, timed on their own, with
   whether numba's on-disk cache was hit (``--cold-compile`` also times a compile from an empty
   cache, in a subprocess with a temporary ``NUMBA_CACHE_DIR``, after all measurements);
2. single rollouts: ``BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False).step(8000)``
   (10 s = 8000 control steps = 40,000 RK4 steps, with Hall sensing and the velocity filter),
   with and without recording, the "ideal" scenario, and ``simulate()`` end to end;
3. a batch of arms with different gains (k1 scaled by U(0.5, 1.5) per joint): the kernel alone
   on all cores and on one, its construction, and ``evaluate()`` end to end with a breakdown;
4. peers: Gymnasium ``Acrobot-v1`` (wrapped and ``env.unwrapped``), scipy ``solve_ivp`` (RK45,
   rtol 1e-8, atol 1e-10) on the same closed loop (ideal scenario, NCSMC with the paper gains,
   default sinusoid, torque held over each 1.25 ms control period) -- checked against the
   kernel's rollout -- and a pure-Python RK4 loop on the kernel's own grid (both loops are in
   :mod:`twolink_gym.bench.reference`).

Each item also reports how many cores other processes used while it ran (``other``, from
``/proc/stat``); ``--wait-quiet S`` waits up to S seconds before each item for a quiet second.
The table gives wall time, steps/s and the ratios to ``Acrobot-v1`` (unwrapped) env steps/s and
to ``solve_ivp`` control steps/s. PASS/MISS against the project's speed targets (one 10 s
paper rollout in < 10 ms on one core; a batch of 1024 arms at >= 1.5 M control steps/s on both
cores) is informational: the benchmark always exits 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import gymnasium as gym
import numba
import numpy as np
from numba.core.dispatcher import Dispatcher

from .. import layout as L
from ..controllers import NCSMC
from ..files import atomic_write_text, jsonable
from ..metrics import compute_metrics
from ..params import Gains
from ..rollout import BatchSimulator, evaluate, simulate
from .common import (
    QUIET,
    cpu_snapshot,
    machine_info,
    other_cores,
    repeat,
    summary,
    timed,
)
from .reference import CONTROL_PERIOD, reference, run_pure_python_rk4, run_solve_ivp

__all__ = ["FULL", "QUICK", "Config", "build_rows", "main", "print_table", "run_acrobot",
           "run_batch", "run_peers", "run_single", "run_speed_benchmark", "targets",
           "time_cold_compile", "warmup"]

# the project's speed targets
TARGET_SINGLE_MS = 10.0  # one 10 s paper rollout in < 10 ms ...
TARGET_SINGLE_RATE = 800_000.0  # ... i.e. >= 800k control steps/s on one core
TARGET_BATCH_RATE = 1_500_000.0  # a batch of 1024 at >= 1.5M control steps/s, both cores


@dataclass(frozen=True)
class Config:
    """The sizes of one run: :data:`FULL` (the default) or :data:`QUICK` (``--quick``)."""

    quick: bool
    repeats: int  # single-rollout repeats
    duration: float  # s, single and batch rollouts
    n_arms: int
    batch_repeats: int  # parallel kernel repeats (serial and evaluate run once)
    eval_block: int  # evaluate()'s block size (its default, 256)
    acrobot_steps: int
    acrobot_repeats: int
    peer_duration: float  # s, the solve_ivp / pure-Python horizon

    @property
    def n_steps(self) -> int:
        """Control steps of the single and batch rollouts."""
        return int(round(self.duration / CONTROL_PERIOD))


FULL = Config(quick=False, repeats=20, duration=10.0, n_arms=1024, batch_repeats=3,
              eval_block=256, acrobot_steps=20_000, acrobot_repeats=5, peer_duration=10.0)
QUICK = Config(quick=True, repeats=3, duration=10.0, n_arms=64, batch_repeats=1, eval_block=64,
               acrobot_steps=2_000, acrobot_repeats=2, peer_duration=0.5)


def _cache_stats() -> dict[str, dict[str, int]]:
    """numba on-disk cache hits/misses of every compiled function of the package used so far."""
    out: dict[str, dict[str, int]] = {}
    seen: set[int] = set()
    for modname, mod in sorted(sys.modules.items()):
        if not modname.startswith("twolink_gym") or mod is None:
            continue
        for name, obj in sorted(vars(mod).items()):
            if not isinstance(obj, Dispatcher) or id(obj) in seen:
                continue
            seen.add(id(obj))
            st = obj.stats
            hits, misses = sum(st.cache_hits.values()), sum(st.cache_misses.values())
            if hits or misses:
                out[f"{modname}.{name}"] = {"hits": hits, "misses": misses}
    return out


def warmup(import_s: float | None = None) -> dict[str, Any]:
    """First calls of everything the benchmark uses; each triggers loading or compiling.

    ``import_s``: how long ``import twolink_gym`` took, if the caller timed it before
    importing this module (which imports the package); None times the import here, which is
    about 0 when the package is already imported.
    """
    t_import, _ = timed(lambda: __import__("twolink_gym"))
    if import_s is not None:
        t_import = import_s
    first: dict[str, float] = {"import twolink_gym": t_import}

    def ctor() -> Any:
        return BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)

    first["BatchSimulator(1 arm) + reset"], sim = timed(ctor)
    first["step, serial kernel"], _ = timed(lambda: sim.step(2))
    psim = BatchSimulator("ncsmc", "paper", n_arms=8, parallel=True)
    first["step, parallel kernel"], _ = timed(lambda: psim.step(2, record=False))
    first["simulate(ideal, 0.1 s) + metrics"], _ = timed(
        lambda: simulate("ncsmc", scenario="ideal", duration=0.1))
    first["NCSMC().torque"], _ = timed(
        lambda: NCSMC().torque([0.0, 0.0], [0.0, 0.0], [0.1, 0.1], [0.0, 0.0], [0.0, 0.0]))
    stats = _cache_stats()
    hits = sum(v["hits"] for v in stats.values())
    misses = sum(v["misses"] for v in stats.values())
    return {"first_call_s": first, "total_s": sum(first.values()), "cache": stats,
            "cache_hits": hits, "cache_misses": misses,
            "cache_hit": hits > 0 and misses == 0}


# the child of time_cold_compile: times the package's import too, then prints one JSON line
_COLD_CHILD = """\
import json, time
t0 = time.perf_counter()
import twolink_gym
t = time.perf_counter() - t0
from twolink_gym.bench.speed import warmup
from twolink_gym.files import jsonable
print(json.dumps(jsonable(warmup(import_s=t))))
"""


def time_cold_compile() -> dict[str, Any]:
    """Re-run :func:`warmup` in a subprocess with an empty, temporary numba cache directory."""
    with tempfile.TemporaryDirectory(prefix="twolink-numba-cache-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, "-c", _COLD_CHILD], capture_output=True,
                             text=True, env=env, check=False)
        wall = time.perf_counter() - t0
    if out.returncode != 0:
        return {"error": out.stderr[-2000:], "process_wall_s": wall}
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_wall_s"] = wall
    return res


# --- agreement of the plain-Python loops with the kernel ----------------------------------------


def _kernel_ideal(controller: str, n: int) -> dict[str, np.ndarray]:
    """The package's ideal-scenario rollout: records q(t_k) and the state after the last step."""
    run = simulate(controller, scenario="ideal", duration=n * CONTROL_PERIOD)
    sim = BatchSimulator(controller, "ideal", n_arms=1, parallel=False)
    sim.reset()
    sim.step(n, record=False)
    return {"q": run.q, "dq": run.dq, "tau": run.tau,
            "x_final": np.concatenate([sim.q[0], sim.dq[0]])}


def _agreement(ref: dict[str, np.ndarray], q: np.ndarray, x_final: np.ndarray,
               n_short: int) -> dict[str, float]:
    d = np.abs(ref["q"] - q).max(axis=1)
    return {"max_abs_q_diff": float(d.max()),
            "max_abs_q_diff_first_0.5s": float(d[:n_short].max()),
            "final_abs_q_diff": float(np.abs(ref["x_final"][:2] - x_final[:2]).max()),
            "final_abs_dq_diff": float(np.abs(ref["x_final"][2:] - x_final[2:]).max()),
            "max_abs_tracking_error": float(np.abs(reference(len(q))[0] - q).max())}


def _torque_spot_check(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> float:
    """Max |torque difference| between PlainLoop's NCSMC and NCSMC().torque on the same states."""
    n = q.shape[0]
    qd, dqd, ddqd = reference(n)
    ctrl, state = NCSMC(), np.zeros((1, 4))
    worst = 0.0
    for k in range(n):
        t, _ = ctrl.torque(q[k], dq[k], qd[k], dqd[k], ddqd[k], state=state, dt=CONTROL_PERIOD)
        worst = max(worst, float(np.abs(np.asarray(t).reshape(2) - tau[k]).max()))
    return worst


# --- Acrobot -------------------------------------------------------------------------------------


def run_acrobot(cfg: Config) -> dict[str, Any]:
    """Gymnasium's ``Acrobot-v1``: ``env.step`` timings, wrapped and ``env.unwrapped``."""
    env = gym.make("Acrobot-v1")
    env.reset(seed=0)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(cfg.acrobot_steps)]
    out: dict[str, Any] = {"wrappers": str(env)}
    for label, e in (("wrapped", env), ("unwrapped", env.unwrapped)):
        e.reset(seed=0)
        resets = 0

        def go(e=e):
            nonlocal resets
            step, reset = e.step, e.reset
            for a in actions:
                _, _, term, trunc, _ = step(a)
                if term or trunc:
                    reset()
                    resets += 1

        times = repeat(go, cfg.acrobot_repeats)
        out[label] = summary(times, cfg.acrobot_steps, unit="env")
        out[label]["resets"] = resets
    env.close()
    return out


# --- twolink measurements ------------------------------------------------------------------------


def run_single(cfg: Config) -> dict[str, Any]:
    """Single rollouts on one core: ``BatchSimulator.step``, ``simulate()``, construction."""
    n = cfg.n_steps
    out: dict[str, Any] = {}
    for scen in ("paper", "ideal"):
        sim = BatchSimulator("ncsmc", scen, n_arms=1, parallel=False)
        for record in ((True, False) if scen == "paper" else (True,)):
            times = repeat(functools.partial(sim.step, n, record=record), cfg.repeats,
                           setup=sim.reset)
            out[f"{scen}, record={record}"] = summary(times, n)
    times = repeat(lambda: simulate("ncsmc", scenario="paper", duration=cfg.duration),
                   cfg.repeats)
    out["simulate(paper)"] = summary(times, n)
    times = repeat(lambda: BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False),
                   cfg.repeats)
    out["BatchSimulator(1 arm) construction"] = summary(times, 0)
    return out


def _batch_gains(n_arms: int) -> list[Any]:
    rng = np.random.default_rng(0)
    scale = rng.uniform(0.5, 1.5, size=(n_arms, 2))
    k1 = float(np.asarray(Gains().k1))  # the default: one value for both joints
    return [Gains(k1=(k1 * a, k1 * b)) for a, b in scale]


def run_batch(cfg: Config) -> dict[str, Any]:
    """A batch of arms with different gains: the kernel, ``evaluate()`` and its breakdown."""
    n, n_arms = cfg.n_steps, cfg.n_arms
    gains = _batch_gains(n_arms)
    out: dict[str, Any] = {}
    t_ctor, sim = timed(lambda: BatchSimulator([NCSMC(gains=g) for g in gains], "paper",
                                                  parallel=True))
    out["construction_s"] = t_ctor
    threads = numba.get_num_threads()
    # the parallel kernel on all threads, on one thread (same code: isolates the threading
    # gain from code-generation differences), and the serial kernel
    for label, parallel, n_threads, repeats in (
            ("kernel, parallel=True", True, threads, cfg.batch_repeats),
            ("kernel, parallel=True, 1 thread", True, 1, 1),
            ("kernel, parallel=False", False, threads, 1)):
        sim.parallel = parallel
        numba.set_num_threads(n_threads)
        done_total: list[int] = []

        def go(sim=sim, done_total=done_total):
            _, done = sim.step(n, record=False)
            done_total.append(int(done.sum()))

        try:
            times = repeat(go, repeats, setup=sim.reset)
        finally:
            numba.set_num_threads(threads)
        res = summary(times, done_total[-1])
        res["diverged"] = int(sim.diverged.sum())
        res["threads"] = n_threads
        out[label] = res
    held: list[Any] = []
    times = repeat(lambda: held.append(evaluate(
        "ncsmc", gains=gains, scenario="paper", duration=cfg.duration, block=cfg.eval_block)), 1)
    out["evaluate"] = summary(times, n * n_arms)
    out["evaluate"]["diverged"] = int(held[0].diverged.sum())
    # what evaluate() spends on one block, through the public API
    blk = gains[:cfg.eval_block]
    t_c, bsim = timed(lambda: BatchSimulator([NCSMC(gains=g) for g in blk], "paper",
                                                parallel=True))
    t_s, (rec, _) = timed(lambda: bsim.step(n, record=True))
    bsim.reset()
    t_r, _ = timed(lambda: bsim.step(n, record=False))

    def metrics():  # as evaluate() reduces a block (record columns from the kernel's layout)
        return compute_metrics(rec[0, :, L.R_T], rec[:, :, L.R_Q:L.R_Q + 2],
                                  rec[:, :, L.R_QD:L.R_QD + 2], rec[:, :, L.R_TAU:L.R_TAU + 2],
                                  tau_limit=bsim.torque_limit)

    t_m, _ = timed(metrics)
    out["evaluate_block_breakdown"] = {
        "block": len(blk), "construction_s": t_c, "step_record_true_s": t_s,
        "step_record_false_s": t_r, "compute_metrics_s": t_m,
        "record_bytes": int(rec.nbytes),
    }
    return out


def run_peers(cfg: Config) -> dict[str, Any]:
    """Acrobot-v1, and the plain-Python loops timed and checked against the kernel."""
    n = int(round(cfg.peer_duration / CONTROL_PERIOD))
    n_short = min(n, int(round(0.5 / CONTROL_PERIOD)))
    out: dict[str, Any] = {"acrobot": run_acrobot(cfg), "horizon_s": n * CONTROL_PERIOD}
    for law in ("ncsmc", "pd"):
        ref = _kernel_ideal(law, n)
        res = run_solve_ivp(law, n)
        agree = _agreement(ref, res["q"], res["x_final"], n_short)
        if law == "ncsmc":
            agree["max_abs_tau_diff_vs_NCSMC.torque"] = _torque_spot_check(res["q"], res["dq"],
                                                                           res["tau"])
        out[f"solve_ivp {law}"] = {"timing": res["timing"], "agreement": agree,
                                   "nfev_per_control_step": res["nfev_per_step"]}
    ref = _kernel_ideal("ncsmc", n)
    res = run_pure_python_rk4(n)
    out["pure-Python RK4 ncsmc"] = {"timing": res["timing"],
                                    "agreement": _agreement(ref, res["q"], res["x_final"],
                                                            n_short)}
    return out


# --- report --------------------------------------------------------------------------------------


def _fmt_rate(r: float) -> str:
    return f"{r:,.0f}"


def build_rows(single: dict[str, Any], batch: dict[str, Any], peers: dict[str, Any]
               ) -> list[dict[str, Any]]:
    """The table's rows, with the ratios to Acrobot-v1 (unwrapped) and to ``solve_ivp``."""
    acro = peers["acrobot"]["unwrapped"]["rate"]
    ivp = peers["solve_ivp ncsmc"]["timing"]["rate"]
    rows = []

    def add(item, s, cores):
        rows.append({"item": item, "cores": cores, "wall_ms": 1e3 * s["median_s"],
                     "wall_min_ms": 1e3 * s["min_s"], "steps": s["steps"], "unit": s["unit"],
                     "rate": s["rate"], "rate_best": s["rate_best"], "x_acrobot": s["rate"] / acro,
                     "x_solve_ivp": s["rate"] / ivp, "other_cores": s["other_cores"]})

    add("single paper rollout: step(8000), record=True", single["paper, record=True"], 1)
    add("single paper rollout: step(8000), record=False", single["paper, record=False"], 1)
    add("single ideal rollout: step(8000), record=True", single["ideal, record=True"], 1)
    add("simulate('ncsmc', 'paper', 10 s) end to end", single["simulate(paper)"], 1)
    add("batch kernel, parallel=True, record=False", batch["kernel, parallel=True"], 2)
    add("batch kernel, parallel=True, 1 thread, record=False",
        batch["kernel, parallel=True, 1 thread"], 1)
    add("batch kernel, parallel=False, record=False", batch["kernel, parallel=False"], 1)
    add("batch evaluate() end to end (metrics)", batch["evaluate"], 2)
    add("Acrobot-v1 env.step (wrapped)", peers["acrobot"]["wrapped"], 1)
    add("Acrobot-v1 env.unwrapped.step", peers["acrobot"]["unwrapped"], 1)
    add("scipy solve_ivp RK45 closed loop (ideal, NCSMC)", peers["solve_ivp ncsmc"]["timing"], 1)
    add("scipy solve_ivp RK45 closed loop (ideal, PD)", peers["solve_ivp pd"]["timing"], 1)
    add("pure-Python RK4 closed loop (ideal, NCSMC)", peers["pure-Python RK4 ncsmc"]["timing"], 1)
    return rows


def print_table(rows: list[dict[str, Any]], n_arms: int) -> None:
    """Print the rows of :func:`build_rows` as a fixed-width table."""
    head = (f"{'item':<58} {'cores':>5} {'wall ms (med/min)':>20} {'steps':>10} "
            f"{'steps/s (median)':>17} {'x Acrobot':>10} {'x solve_ivp':>12} {'other':>6}")
    print(head)
    print("-" * len(head))
    for r in rows:
        item = r["item"].replace("batch", f"batch {n_arms}")
        unit = "env" if r["unit"] == "env" else "ctl"
        wall = f"{r['wall_ms']:.1f}/{r['wall_min_ms']:.1f}"
        other = "-" if r["other_cores"] is None else f"{r['other_cores']:.2f}"
        print(f"{item:<58} {r['cores']:>5} {wall:>20} {r['steps']:>10,} "
              f"{_fmt_rate(r['rate']) + ' ' + unit:>17} {r['x_acrobot']:>10.1f} "
              f"{r['x_solve_ivp']:>12.1f} {other:>6}")
    print("(steps: 'ctl' = control steps of 1.25 ms, each 5 RK4 steps of 250 us; 'env' = one "
          "Acrobot step of 0.2 s, one RK4 step.\n Ratios use medians. 'other': cores busy with "
          "other processes (or VM steal) while that item ran; > 0.1 means it is noisy.)")


def targets(single: dict[str, Any], batch: dict[str, Any], cfg: Config) -> list[dict[str, Any]]:
    """The speed targets, each with the measured value and whether it passed."""
    s = single["paper, record=True"]
    sim = single["simulate(paper)"]
    b = batch["kernel, parallel=True"]
    ev = batch["evaluate"]
    note = "" if not cfg.quick else " [--quick: reduced sizes]"
    return [
        {"target": f"single 10 s paper rollout < {TARGET_SINGLE_MS:g} ms "
                   f"(>= {TARGET_SINGLE_RATE:,.0f} steps/s, 1 core): BatchSimulator.step",
         "value": f"{1e3 * s['median_s']:.2f} ms, {_fmt_rate(s['rate'])} steps/s",
         "pass": 1e3 * s["median_s"] < TARGET_SINGLE_MS and s["rate"] >= TARGET_SINGLE_RATE},
        {"target": "  same, simulate() end to end (metrics + Python overhead)",
         "value": f"{1e3 * sim['median_s']:.2f} ms, {_fmt_rate(sim['rate'])} steps/s",
         "pass": 1e3 * sim["median_s"] < TARGET_SINGLE_MS},
        {"target": f"batch of {cfg.n_arms} >= {TARGET_BATCH_RATE:,.0f} steps/s on both cores: "
                   f"kernel (record=False){note}",
         "value": f"{_fmt_rate(b['rate'])} steps/s", "pass": b["rate"] >= TARGET_BATCH_RATE},
        {"target": f"  same, evaluate() end to end{note}",
         "value": f"{_fmt_rate(ev['rate'])} steps/s", "pass": ev["rate"] >= TARGET_BATCH_RATE},
    ]


def run_speed_benchmark(quick: bool = False, json_path: str | os.PathLike[str] | None = None,
                        cold_compile: bool = False, wait_quiet: float = 0.0,
                        import_s: float | None = None) -> dict[str, Any]:
    """Run the speed benchmark, print its report, and return every number.

    ``quick``: the :data:`QUICK` sizes (a smoke test) instead of :data:`FULL`. ``json_path``:
    also write the returned document there as JSON (atomically; the caller checks the path).
    ``cold_compile``: at the end, also time compiling from an empty numba cache (in a
    subprocess). ``wait_quiet``: before each measurement, wait up to that many seconds for the
    other processes to use < 0.1 cores over 1 s (0: do not wait). ``import_s``: the time
    ``import twolink_gym`` took, if the caller measured it (see :func:`warmup`).

    Returns the document with the keys ``started``, ``mode``, ``config``, ``machine``,
    ``loadavg_start``, ``loadavg_end``, ``other_cores_whole_run``, ``noisy_items``,
    ``wait_quiet``, ``warmup``, ``cold_compile``, ``single``, ``batch``, ``peers``, ``table``,
    ``targets`` and ``measured_s`` (JSON types only).
    """
    QUIET.update(max_wait_s=0.0, waited_s=0.0, gave_up=0)  # each run counts its own waits
    cfg = QUICK if quick else FULL
    started = datetime.now(timezone.utc).astimezone()
    load_start = os.getloadavg()
    print(f"twolink-gym speed benchmark ({'quick' if cfg.quick else 'full'}), "
          f"{started.isoformat(timespec='seconds')}")
    wu = warmup(import_s)
    QUIET["max_wait_s"] = wait_quiet
    t_all0 = time.perf_counter()
    snap0 = cpu_snapshot()
    single = run_single(cfg)
    batch = run_batch(cfg)
    peers = run_peers(cfg)
    other = other_cores(snap0, cpu_snapshot())
    measured_s = time.perf_counter() - t_all0
    load_end = os.getloadavg()
    info = machine_info()

    print(f"machine: {info['cpu']}, {info['cpu_count']} CPUs (affinity {info['cpu_affinity']}), "
          f"{info['platform']}")
    print(f"python {info['python']}, numpy {info['numpy']}, numba {info['numba']} "
          f"({info['numba_threading_layer']} layer, NUMBA_NUM_THREADS="
          f"{info['NUMBA_NUM_THREADS']}), scipy {info['scipy']}, gymnasium {info['gymnasium']}")
    rows = build_rows(single, batch, peers)
    others = [r["other_cores"] for r in rows if r["other_cores"] is not None]
    noisy = [r["item"] for r in rows if (r["other_cores"] or 0.0) > 0.1]
    print(f"load average (1 min) at start {load_start[0]:.2f}, at end {load_end[0]:.2f}; "
          + (f"other processes used up to {max(others):.2f} cores during the timed items, "
             f"{len(noisy)} of {len(rows)} items above 0.1" if others else "no /proc/stat")
          + ("  <- NOISY: rerun on a quieter machine" if noisy else ""))
    print()
    print(f"warm-up (first calls) {wu['total_s']:.2f} s; numba on-disk cache "
          f"{'HIT' if wu['cache_hit'] else 'MISS (compiled)'} "
          f"({wu['cache_hits']} hits, {wu['cache_misses']} misses)")
    for k, v in wu["first_call_s"].items():
        print(f"  {k:<40} {1e3 * v:9.1f} ms")
    print()
    print_table(rows, cfg.n_arms)
    print()
    ctor1 = single["BatchSimulator(1 arm) construction"]["median_s"]
    bd = batch["evaluate_block_breakdown"]
    print(f"construction: BatchSimulator(1 arm) {1e3 * ctor1:.2f} ms; "
          f"BatchSimulator({cfg.n_arms} arms) {batch['construction_s']:.2f} s")
    print(f"evaluate() one block of {bd['block']}: construction {bd['construction_s']:.2f} s, "
          f"step record=True {bd['step_record_true_s']:.2f} s (record=False "
          f"{bd['step_record_false_s']:.2f} s), compute_metrics {bd['compute_metrics_s']:.2f} s, "
          f"record {bd['record_bytes'] / 2**20:.0f} MiB")
    par, ser = batch["kernel, parallel=True"], batch["kernel, parallel=False"]
    one = batch["kernel, parallel=True, 1 thread"]
    print(f"core scaling (batch kernel): parallel {par['threads']} threads / parallel 1 thread "
          f"{par['rate'] / one['rate']:.2f}x, parallel / serial kernel "
          f"{par['rate'] / ser['rate']:.2f}x; diverged arms: {par['diverged']}")
    print()
    print(f"agreement with the kernel's ideal-scenario rollout over {peers['horizon_s']:g} s "
          f"(control samples):")
    for key in ("solve_ivp ncsmc", "solve_ivp pd", "pure-Python RK4 ncsmc"):
        a = peers[key]["agreement"]
        extra = ""
        if "nfev_per_control_step" in peers[key]:
            extra = f", {peers[key]['nfev_per_control_step']:.2f} RHS evals/control step"
        print(f"  {key:<22} max|q diff| {a['max_abs_q_diff']:.2e} rad (first 0.5 s "
              f"{a['max_abs_q_diff_first_0.5s']:.2e}), final |q| {a['final_abs_q_diff']:.2e}, "
              f"final |dq/dt| {a['final_abs_dq_diff']:.2e} rad/s{extra}")
    tau_d = peers["solve_ivp ncsmc"]["agreement"]["max_abs_tau_diff_vs_NCSMC.torque"]
    print(f"  plain-Python NCSMC vs twolink_gym.NCSMC().torque on the same states: "
          f"max |tau diff| {tau_d:.2e} N m")
    print()
    tg_res = targets(single, batch, cfg)
    print("targets (informational):")
    for t in tg_res:
        print(f"  {'PASS' if t['pass'] else 'MISS'}  {t['target']}: {t['value']}")
    print(f"\nmeasured in {measured_s:.1f} s"
          + (f" (of which {QUIET['waited_s']:.1f} s waiting for a quiet machine, gave up "
             f"{QUIET['gave_up']} times)" if QUIET["max_wait_s"] > 0 else ""))

    cold = None
    if cold_compile:
        cold = time_cold_compile()
        if "error" in cold:
            print(f"cold compile failed: {cold['error']}")
        else:
            print(f"cold compile (empty NUMBA_CACHE_DIR, subprocess): first calls "
                  f"{cold['total_s']:.1f} s ({cold['cache_misses']} cache misses), process "
                  f"{cold['process_wall_s']:.1f} s")
            for k, v in cold["first_call_s"].items():
                print(f"  {k:<40} {v:9.2f} s")

    doc = jsonable({
        "started": started.isoformat(timespec="seconds"),
        "mode": "quick" if cfg.quick else "full", "config": dataclasses.asdict(cfg),
        "machine": info, "loadavg_start": load_start, "loadavg_end": load_end,
        "other_cores_whole_run": other, "noisy_items": noisy, "wait_quiet": QUIET,
        "warmup": wu, "cold_compile": cold, "single": single, "batch": batch, "peers": peers,
        "table": rows, "targets": tg_res, "measured_s": measured_s})
    if json_path is not None:  # atomically: a kill leaves no half file
        atomic_write_text(json_path, json.dumps(doc, indent=2) + "\n")
        print(f"wrote {json_path}")
    return doc


def main(argv: list[str] | None = None, import_s: float | None = None) -> int:
    """The command line of ``benchmarks/bench_speed.py`` (and of ``python -m`` this module).

    ``import_s``: how long the script's ``import twolink_gym`` took (see :func:`warmup`).
    """
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"small sizes for a smoke test ({QUICK.n_arms} arms, "
                         f"{QUICK.repeats} repeats, {QUICK.peer_duration:g} s peers)")
    ap.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    ap.add_argument("--cold-compile", action="store_true",
                    help="also time compiling from an empty numba cache (subprocess, at the end)")
    ap.add_argument("--wait-quiet", type=float, default=0.0, metavar="SECONDS",
                    help="before each measurement, wait up to SECONDS for the other processes "
                         "to use < 0.1 cores over 1 s (default 0: do not wait)")
    ap.add_argument("--warmup-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)

    if args.warmup_only:  # child of --cold-compile: one JSON line on stdout
        print(json.dumps(jsonable(warmup(import_s))))
        return 0
    run_speed_benchmark(quick=args.quick, json_path=args.json, cold_compile=args.cold_compile,
                        wait_quiet=args.wait_quiet, import_s=import_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
