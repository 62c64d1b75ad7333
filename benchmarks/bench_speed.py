"""Speed benchmark of the twolink-gym rollout kernel, beside peers measured in the same run.

Usage::

    python benchmarks/bench_speed.py [--quick] [--json PATH] [--cold-compile] [--wait-quiet S]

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
   kernel's rollout -- and a pure-Python RK4 loop on the kernel's own grid.

Each item also reports how many cores other processes used while it ran (``other``, from
``/proc/stat``); ``--wait-quiet S`` waits up to S seconds before each item for a quiet second.
The table gives wall time, steps/s and the ratios to ``Acrobot-v1`` (unwrapped) env steps/s and
to ``solve_ivp`` control steps/s. PASS/MISS against the issue's targets is informational: the
script always exits 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import math
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

CONTROL_PERIOD = 1.25e-3  # s, the scenarios' 800 Hz control rate
PLANT_STEP = 250e-6  # s, the kernel's RK4 step without the current loop
TARGET_SINGLE_MS = 10.0  # issue: one 10 s paper rollout in < 10 ms ...
TARGET_SINGLE_RATE = 800_000.0  # ... i.e. >= 800k control steps/s on one core
TARGET_BATCH_RATE = 1_500_000.0  # issue: a batch of 1024 at >= 1.5M control steps/s, both cores


@dataclass(frozen=True)
class Config:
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
        return int(round(self.duration / CONTROL_PERIOD))


FULL = Config(quick=False, repeats=20, duration=10.0, n_arms=1024, batch_repeats=3,
              eval_block=256, acrobot_steps=20_000, acrobot_repeats=5, peer_duration=10.0)
QUICK = Config(quick=True, repeats=3, duration=10.0, n_arms=64, batch_repeats=1, eval_block=64,
               acrobot_steps=2_000, acrobot_repeats=2, peer_duration=0.5)


# --- timing helpers ------------------------------------------------------------------------------


def _timed(fn: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, out


class Times(list):
    """Wall times [s], plus the CPU the rest of the machine used meanwhile (in cores)."""

    other_cores: float | None = None


def _cpu_snapshot() -> tuple[float | None, float, float]:
    """(machine busy CPU s incl. steal, this process's CPU s, wall s), Linux /proc/stat."""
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
    """Average number of cores busy with something else than this process between a and b."""
    if a[0] is None or b[0] is None or b[2] <= a[2]:
        return None
    return max(0.0, ((b[0] - a[0]) - (b[1] - a[1])) / (b[2] - a[2]))


QUIET = {"max_wait_s": 0.0, "waited_s": 0.0, "gave_up": 0}  # --wait-quiet bookkeeping


def wait_quiet(max_wait: float, window: float = 1.0, threshold: float = 0.1) -> float | None:
    """Wait (up to ``max_wait`` s) until other processes use < ``threshold`` cores for a window.

    Returns the other processes' load in the last window (None without /proc/stat).
    """
    t0 = time.perf_counter()
    while True:
        a = _cpu_snapshot()
        time.sleep(window)
        other = _other_cores(a, _cpu_snapshot())
        waited = time.perf_counter() - t0
        if other is None or other < threshold or waited >= max_wait:
            QUIET["waited_s"] += waited
            QUIET["gave_up"] += int(other is not None and other >= threshold)
            return other


def _repeat(fn: Callable[[], Any], repeats: int, setup: Callable[[], Any] | None = None
            ) -> Times:
    """Wall times of ``repeats`` calls of ``fn`` (``setup`` untimed before each), gc off."""
    times = Times()
    if QUIET["max_wait_s"] > 0:
        wait_quiet(QUIET["max_wait_s"])
    was_enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        snap = _cpu_snapshot()
        for _ in range(repeats):
            if setup is not None:
                setup()
            times.append(_timed(fn)[0])
        times.other_cores = _other_cores(snap, _cpu_snapshot())
    finally:
        if was_enabled:
            gc.enable()
    return times


def _summary(times: list[float], steps: int, unit: str = "control") -> dict[str, Any]:
    med, best = statistics.median(times), min(times)
    return {"steps": steps, "unit": unit, "repeats": len(times), "median_s": med,
            "min_s": best, "max_s": max(times), "rate": steps / med, "rate_best": steps / best,
            "times_s": list(times), "other_cores": getattr(times, "other_cores", None)}


# --- machine and numba cache ---------------------------------------------------------------------


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git_commit() -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).resolve().parent, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip() or None


def machine_info() -> dict[str, Any]:
    import gymnasium
    import numba
    import scipy

    import twolink_gym

    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        affinity = None
    try:
        layer = numba.threading_layer()
    except ValueError:  # no parallel function has run yet
        layer = None
    return {
        "platform": platform.platform(), "machine": platform.machine(), "cpu": _cpu_model(),
        "cpu_count": os.cpu_count(), "cpu_affinity": affinity,
        "python": platform.python_version(), "numpy": np.__version__,
        "numba": numba.__version__, "scipy": scipy.__version__,
        "gymnasium": gymnasium.__version__, "twolink_gym": twolink_gym.__version__,
        "NUMBA_NUM_THREADS": numba.config.NUMBA_NUM_THREADS,
        "numba_num_threads_used": numba.get_num_threads(), "numba_threading_layer": layer,
        "NUMBA_CACHE_DIR": os.environ.get("NUMBA_CACHE_DIR") or None,
        "NUMBA_DISABLE_JIT": bool(numba.config.DISABLE_JIT), "git_commit": _git_commit(),
    }


def _cache_stats() -> dict[str, dict[str, int]]:
    """numba on-disk cache hits/misses of every compiled function of the package used so far."""
    from numba.core.dispatcher import Dispatcher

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


def warmup() -> dict[str, Any]:
    """First calls of everything the benchmark uses; each triggers loading or compiling."""
    t_import, tg = _timed(lambda: __import__("twolink_gym"))
    first: dict[str, float] = {"import twolink_gym": t_import}

    def ctor():
        return tg.BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False)

    first["BatchSimulator(1 arm) + reset"], sim = _timed(ctor)
    first["step, serial kernel"], _ = _timed(lambda: sim.step(2))
    psim = tg.BatchSimulator("ncsmc", "paper", n_arms=8, parallel=True)
    first["step, parallel kernel"], _ = _timed(lambda: psim.step(2, record=False))
    first["simulate(ideal, 0.1 s) + metrics"], _ = _timed(
        lambda: tg.simulate("ncsmc", scenario="ideal", duration=0.1))
    first["NCSMC().torque"], _ = _timed(
        lambda: tg.NCSMC().torque([0.0, 0.0], [0.0, 0.0], [0.1, 0.1], [0.0, 0.0], [0.0, 0.0]))
    stats = _cache_stats()
    hits = sum(v["hits"] for v in stats.values())
    misses = sum(v["misses"] for v in stats.values())
    return {"first_call_s": first, "total_s": sum(first.values()), "cache": stats,
            "cache_hits": hits, "cache_misses": misses,
            "cache_hit": hits > 0 and misses == 0}


def cold_compile() -> dict[str, Any]:
    """Re-run :func:`warmup` in a subprocess with an empty, temporary numba cache directory."""
    with tempfile.TemporaryDirectory(prefix="twolink-numba-cache-") as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        t0 = time.perf_counter()
        out = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--warmup-only"],
                             capture_output=True, text=True, env=env, check=False)
        wall = time.perf_counter() - t0
    if out.returncode != 0:
        return {"error": out.stderr[-2000:], "process_wall_s": wall}
    res = json.loads(out.stdout.strip().splitlines()[-1])
    res["process_wall_s"] = wall
    return res


# --- the closed loop in plain Python (independent of the package's code) ------------------------


class PlainLoop:
    """The ideal-scenario closed loop re-written from the paper's equations in plain Python.

    Plant: Appendix A arm (Lagrange Coriolis), no actuator, friction or torque limit. The
    controller reads the exact state at each control step. NCSMC (alpha = 1, switching on
    sign(e)) or PD + gravity compensation, with the controller's model equal to the plant.
    """

    def __init__(self, law: str = "ncsmc") -> None:
        import twolink_gym as tg

        arm = tg.ArmParams()
        self.L1, self.L2, self.m1, self.m2, self.g = arm.L1, arm.L2, arm.m1, arm.m2, arm.g
        self.law = law
        if law == "ncsmc":
            gn = tg.Gains()
            self.k1, self.k2, self.kr = float(gn.k1), float(gn.k2), float(gn.Kr)
            self.mu1, self.mu2 = float(gn.mu1), float(gn.mu2)
        else:
            gp = tg.PDGains()
            self.kp, self.kd = float(gp.Kp), float(gp.Kd)

    def _gravity(self, q1, q2):
        g2 = -self.m2 * self.g * self.L2 * math.sin(q1 + q2)
        return -(self.m1 + self.m2) * self.g * self.L1 * math.sin(q1) + g2, g2

    def _mcg(self, q1, q2, dq1, dq2):
        h = self.m2 * self.L1 * self.L2
        c, s = math.cos(q2), math.sin(q2)
        m22 = self.m2 * self.L2 * self.L2
        m12 = m22 + h * c
        m11 = (self.m1 + self.m2) * self.L1 * self.L1 + m22 + 2.0 * h * c
        c1 = -h * s * (2.0 * dq1 * dq2 + dq2 * dq2)
        c2 = h * s * dq1 * dq1
        g1, g2 = self._gravity(q1, q2)
        return m11, m12, m22, c1 + g1, c2 + g2

    def accel(self, q1, q2, dq1, dq2, t1, t2):
        m11, m12, m22, n1, n2 = self._mcg(q1, q2, dq1, dq2)
        r1, r2 = t1 - n1, t2 - n2
        inv = 1.0 / (m11 * m22 - m12 * m12)
        return (m22 * r1 - m12 * r2) * inv, (m11 * r2 - m12 * r1) * inv

    def rhs(self, t, x, t1, t2):
        a1, a2 = self.accel(x[0], x[1], x[2], x[3], t1, t2)
        return [x[2], x[3], a1, a2]

    def torque(self, q, dq, qd, dqd, ddqd):
        """Torque on the exact state. With alpha = 1 and switching on sign(e) (Eq. 11) the
        NCSMC law does not depend on the surface integral, so there is no controller state."""
        e = (qd[0] - q[0], qd[1] - q[1])
        de = (dqd[0] - dq[0], dqd[1] - dq[1])
        if self.law == "pd":
            g1, g2 = self._gravity(q[0], q[1])
            return self.kp * e[0] + self.kd * de[0] + g1, self.kp * e[1] + self.kd * de[1] + g2
        u = [0.0, 0.0]
        for j in range(2):
            lin = self.k1 * e[j] + self.k2 * de[j]
            sw = float((e[j] > 0) - (e[j] < 0))
            u[j] = ddqd[j] + lin + self.kr * sw - self.mu1 * e[j] - self.mu2 * de[j]
        m11, m12, m22, n1, n2 = self._mcg(q[0], q[1], dq[0], dq[1])
        return m11 * u[0] + m12 * u[1] + n1, m12 * u[0] + m22 * u[1] + n2


def _reference(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    import twolink_gym as tg

    return tg.Sinusoid().evaluate(np.arange(n) * CONTROL_PERIOD)


def run_solve_ivp(law: str, n: int) -> dict[str, Any]:
    """The closed loop with scipy's RK45 across each control period, torque held."""
    from scipy.integrate import solve_ivp

    loop = PlainLoop(law)
    qd, dqd, ddqd = _reference(n)
    qd_l, dqd_l, ddqd_l = qd.tolist(), dqd.tolist(), ddqd.tolist()
    x = np.array([qd[0, 0], qd[0, 1], dqd[0, 0], dqd[0, 1]])
    qs, dqs, taus = np.empty((n, 2)), np.empty((n, 2)), np.empty((n, 2))
    nfev = 0

    def go():
        nonlocal x, nfev
        for k in range(n):
            qs[k], dqs[k] = x[:2], x[2:]
            xl = x.tolist()
            t1, t2 = loop.torque(xl[:2], xl[2:], qd_l[k], dqd_l[k], ddqd_l[k])
            taus[k] = t1, t2
            sol = solve_ivp(loop.rhs, (k * CONTROL_PERIOD, (k + 1) * CONTROL_PERIOD), x,
                            method="RK45", rtol=1e-8, atol=1e-10, args=(t1, t2))
            nfev += sol.nfev
            x = sol.y[:, -1]

    times = _repeat(go, 1)
    return {"timing": _summary(times, n), "q": qs, "dq": dqs, "tau": taus, "x_final": x,
            "nfev_per_step": nfev / n}


def run_pure_python_rk4(n: int) -> dict[str, Any]:
    """The closed loop on the kernel's own grid (5 RK4 steps of 250 us per control step)."""
    loop = PlainLoop("ncsmc")
    qd, dqd, ddqd = _reference(n)
    qd_l, dqd_l, ddqd_l = qd.tolist(), dqd.tolist(), ddqd.tolist()
    sub = int(round(CONTROL_PERIOD / PLANT_STEP))
    h, hh = PLANT_STEP, 0.5 * PLANT_STEP
    qs = np.empty((n, 2))
    state = [float(qd[0, 0]), float(qd[0, 1]), float(dqd[0, 0]), float(dqd[0, 1])]

    def go():
        q1, q2, v1, v2 = state
        acc = loop.accel
        for k in range(n):
            qs[k] = q1, q2
            t1, t2 = loop.torque((q1, q2), (v1, v2), qd_l[k], dqd_l[k], ddqd_l[k])
            for _ in range(sub):
                a1, a2 = acc(q1, q2, v1, v2, t1, t2)
                b1, b2 = acc(q1 + hh * v1, q2 + hh * v2, v1 + hh * a1, v2 + hh * a2, t1, t2)
                bq1, bq2 = v1 + hh * a1, v2 + hh * a2
                c1, c2 = acc(q1 + hh * bq1, q2 + hh * bq2, v1 + hh * b1, v2 + hh * b2, t1, t2)
                cq1, cq2 = v1 + hh * b1, v2 + hh * b2
                d1, d2 = acc(q1 + h * cq1, q2 + h * cq2, v1 + h * c1, v2 + h * c2, t1, t2)
                dq1, dq2 = v1 + h * c1, v2 + h * c2
                s = h / 6.0
                q1, q2 = (q1 + s * (v1 + 2.0 * (bq1 + cq1) + dq1),
                          q2 + s * (v2 + 2.0 * (bq2 + cq2) + dq2))
                v1, v2 = v1 + s * (a1 + 2.0 * (b1 + c1) + d1), v2 + s * (a2 + 2.0 * (b2 + c2) + d2)
        state[:] = [q1, q2, v1, v2]

    times = _repeat(go, 1)
    return {"timing": _summary(times, n), "q": qs, "x_final": np.array(state)}


def _kernel_ideal(controller: str, n: int) -> dict[str, np.ndarray]:
    """The package's ideal-scenario rollout: records q(t_k) and the state after the last step."""
    import twolink_gym as tg

    run = tg.simulate(controller, scenario="ideal", duration=n * CONTROL_PERIOD)
    sim = tg.BatchSimulator(controller, "ideal", n_arms=1, parallel=False)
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
            "max_abs_tracking_error": float(np.abs(_reference(len(q))[0] - q).max())}


def _torque_spot_check(q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> float:
    """Max |torque difference| between PlainLoop's NCSMC and NCSMC().torque on the same states."""
    import twolink_gym as tg

    n = q.shape[0]
    qd, dqd, ddqd = _reference(n)
    ctrl, state = tg.NCSMC(), np.zeros((1, 4))
    worst = 0.0
    for k in range(n):
        t, _ = ctrl.torque(q[k], dq[k], qd[k], dqd[k], ddqd[k], state=state, dt=CONTROL_PERIOD)
        worst = max(worst, float(np.abs(np.asarray(t).reshape(2) - tau[k]).max()))
    return worst


# --- Acrobot -------------------------------------------------------------------------------------


def run_acrobot(cfg: Config) -> dict[str, Any]:
    import gymnasium as gym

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

        times = _repeat(go, cfg.acrobot_repeats)
        out[label] = _summary(times, cfg.acrobot_steps, unit="env")
        out[label]["resets"] = resets
    env.close()
    return out


# --- twolink measurements ------------------------------------------------------------------------


def run_single(cfg: Config) -> dict[str, Any]:
    import twolink_gym as tg

    n = cfg.n_steps
    out: dict[str, Any] = {}
    for scen in ("paper", "ideal"):
        sim = tg.BatchSimulator("ncsmc", scen, n_arms=1, parallel=False)
        for record in ((True, False) if scen == "paper" else (True,)):
            times = _repeat(lambda sim=sim, r=record: sim.step(n, record=r), cfg.repeats,
                            setup=sim.reset)
            out[f"{scen}, record={record}"] = _summary(times, n)
    times = _repeat(lambda: tg.simulate("ncsmc", scenario="paper", duration=cfg.duration),
                    cfg.repeats)
    out["simulate(paper)"] = _summary(times, n)
    times = _repeat(lambda: tg.BatchSimulator("ncsmc", "paper", n_arms=1, parallel=False),
                    cfg.repeats)
    out["BatchSimulator(1 arm) construction"] = _summary(times, 0)
    return out


def _batch_gains(n_arms: int) -> list[Any]:
    import twolink_gym as tg

    rng = np.random.default_rng(0)
    scale = rng.uniform(0.5, 1.5, size=(n_arms, 2))
    k1 = float(tg.Gains().k1)
    return [tg.Gains(k1=(k1 * a, k1 * b)) for a, b in scale]


def run_batch(cfg: Config) -> dict[str, Any]:
    import numba

    import twolink_gym as tg
    from twolink_gym import _layout as L

    n, n_arms = cfg.n_steps, cfg.n_arms
    gains = _batch_gains(n_arms)
    out: dict[str, Any] = {}
    t_ctor, sim = _timed(lambda: tg.BatchSimulator([tg.NCSMC(gains=g) for g in gains], "paper",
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
            times = _repeat(go, repeats, setup=sim.reset)
        finally:
            numba.set_num_threads(threads)
        res = _summary(times, done_total[-1])
        res["diverged"] = int(sim.diverged.sum())
        res["threads"] = n_threads
        out[label] = res
    held: list[Any] = []
    times = _repeat(lambda: held.append(tg.evaluate(
        "ncsmc", gains=gains, scenario="paper", duration=cfg.duration, block=cfg.eval_block)), 1)
    out["evaluate"] = _summary(times, n * n_arms)
    out["evaluate"]["diverged"] = int(held[0].diverged.sum())
    # what evaluate() spends on one block, through the public API
    blk = gains[:cfg.eval_block]
    t_c, bsim = _timed(lambda: tg.BatchSimulator([tg.NCSMC(gains=g) for g in blk], "paper",
                                                 parallel=True))
    t_s, (rec, _) = _timed(lambda: bsim.step(n, record=True))
    bsim.reset()
    t_r, _ = _timed(lambda: bsim.step(n, record=False))

    def metrics():  # as evaluate() reduces a block (record columns from the kernel's layout)
        return tg.compute_metrics(rec[0, :, L.R_T], rec[:, :, L.R_Q:L.R_Q + 2],
                                  rec[:, :, L.R_QD:L.R_QD + 2], rec[:, :, L.R_TAU:L.R_TAU + 2],
                                  tau_limit=bsim.torque_limit)

    t_m, _ = _timed(metrics)
    out["evaluate_block_breakdown"] = {
        "block": len(blk), "construction_s": t_c, "step_record_true_s": t_s,
        "step_record_false_s": t_r, "compute_metrics_s": t_m,
        "record_bytes": int(rec.nbytes),
    }
    return out


def run_peers(cfg: Config) -> dict[str, Any]:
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


def build_rows(single, batch, peers) -> list[dict[str, Any]]:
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


def targets(single, batch, cfg: Config) -> list[dict[str, Any]]:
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


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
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
        print(json.dumps(_jsonable(warmup())))
        return 0

    cfg = QUICK if args.quick else FULL
    started = datetime.now(timezone.utc).astimezone()
    load_start = os.getloadavg()
    print(f"twolink-gym speed benchmark ({'quick' if cfg.quick else 'full'}), "
          f"{started.isoformat(timespec='seconds')}")
    wu = warmup()
    QUIET["max_wait_s"] = args.wait_quiet
    t_all0 = time.perf_counter()
    snap0 = _cpu_snapshot()
    single = run_single(cfg)
    batch = run_batch(cfg)
    peers = run_peers(cfg)
    other = _other_cores(snap0, _cpu_snapshot())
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
    if args.cold_compile:
        cold = cold_compile()
        if "error" in cold:
            print(f"cold compile failed: {cold['error']}")
        else:
            print(f"cold compile (empty NUMBA_CACHE_DIR, subprocess): first calls "
                  f"{cold['total_s']:.1f} s ({cold['cache_misses']} cache misses), process "
                  f"{cold['process_wall_s']:.1f} s")
            for k, v in cold["first_call_s"].items():
                print(f"  {k:<40} {v:9.2f} s")

    if args.json:
        doc = {"started": started.isoformat(timespec="seconds"), "mode": "quick" if cfg.quick
               else "full", "config": dataclasses.asdict(cfg), "machine": info,
               "loadavg_start": load_start, "loadavg_end": load_end,
               "other_cores_whole_run": other,
               "noisy_items": noisy, "wait_quiet": QUIET,
               "warmup": wu,
               "cold_compile": cold, "single": single, "batch": batch, "peers": peers,
               "table": rows, "targets": tg_res, "measured_s": measured_s}
        from twolink_gym.files import atomic_write_text  # a kill leaves no half file
        atomic_write_text(args.json, json.dumps(_jsonable(doc), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
