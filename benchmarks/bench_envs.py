"""Speed of the Gymnasium envs, beside the bare kernel and Gymnasium's own envs, in ONE run.

Usage::

    python benchmarks/bench_envs.py [--quick] [--json PATH] [--wait-quiet SECONDS]

What is timed (everything in one process, ratios to peers timed in the same run; the 2-core VM
is too noisy for absolute figures to compare across runs):

1. each id (``twolink_gym/Gains-v0``, ``Residual-v0``, ``Torque-v0``, default options, the
   ``paper`` scenario): ``step()`` of a single env through ``gym.make`` (Gymnasium's wrappers
   included) and of ``env.unwrapped``, with a fixed action (the NCSMC baseline's: the paper
   gains as a gains action, the zero residual; on Torque-v0 a constant torque that holds the
   arm near its start, gravity at ``q_d(0)``), episodes reset between timed blocks (untimed);
2. the native vector env (``gym.make_vec(id, num_envs=N, vectorization_mode=
   "vector_entry_point")``) at N = 1, 64 and 1024, blocks shorter than an episode (so no
   autoreset step is timed);
3. the bare kernel doing the same control steps: ``BatchSimulator(controller, "paper",
   n_arms=N)`` with the env's controller, ``step(K)`` in chunks of the env's decision period
   K, with ``record=False`` (the strict reference: physics, sensing and control only) and
   ``record=True`` (the full per-step record);
4. peers: Gymnasium ``Acrobot-v1`` and ``Pendulum-v1``, through ``gym.make`` and unwrapped,
   random actions;
5. rendering: one 400 x 400 ``rgb_array`` frame of :class:`twolink_gym.envs.rendering.ArmRenderer`.

Targets of the envs' speed (PASS/FAIL printed, informational: the script always exits 0):
(a) a single env's ``step()`` through ``gym.make`` costs at most 20 us more than the kernel
time of the control steps it runs (1 arm, ``record=False``, serial); (b) at N = 1024 the
vector env delivers at least 60 % of the bare kernel's control steps/s (``record=False``).

``--wait-quiet S`` waits (up to S s) before each timed item until other processes use < 0.1
cores (:func:`twolink_gym.bench.common.wait_quiet`); each item reports the cores other
processes used while it ran (``other``). Results are recorded in ``benchmarks/ENVS.md``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Any

import gymnasium as gym
import numpy as np

import twolink_gym as tg  # registers the env ids
from twolink_gym.bench import common  # the quiet-machine wait, timing and machine helpers
from twolink_gym.bench.speed import warmup
from twolink_gym.envs.policies import baseline_policy
from twolink_gym.envs.rendering import ArmRenderer
from twolink_gym.files import atomic_write_text, jsonable  # atomic: a kill leaves no half file

IDS = ("twolink_gym/Gains-v0", "twolink_gym/Residual-v0", "twolink_gym/Torque-v0")
TARGET_OVERHEAD_US = 20.0  # (a): single env step() minus the kernel time of its control steps
TARGET_VEC_FRACTION = 0.60  # (b): vector env / bare kernel control steps/s at N = 1024


@dataclass(frozen=True)
class Config:
    quick: bool
    repeats: int
    single_steps: int  # env steps per timed block, single envs (capped below an episode)
    vec_sizes: tuple[int, ...]
    vec_steps: tuple[int, ...]  # env steps per timed block, per vector size
    peer_steps: int  # Acrobot / Pendulum steps per timed block
    render_frames: int


FULL = Config(quick=False, repeats=7, single_steps=400, vec_sizes=(1, 64, 1024),
              vec_steps=(400, 100, 15), peer_steps=5000, render_frames=200)
QUICK = Config(quick=True, repeats=2, single_steps=40, vec_sizes=(1, 8), vec_steps=(40, 10),
               peer_steps=500, render_frames=10)


# --- timing -----------------------------------------------------------------------------------


def _time_blocks(step_block: Callable[[], Any], setup: Callable[[], Any], repeats: int
                 ) -> common.Times:
    """Wall times of ``repeats`` calls of ``step_block`` (each after an untimed ``setup``)."""
    return common.repeat(step_block, repeats, setup=setup)


def _summary(times: common.Times, env_steps: int, control_steps: int) -> dict[str, Any]:
    s = common.summary(times, control_steps)
    s["env_steps"] = env_steps
    s["env_rate"] = env_steps / s["median_s"]
    s["us_per_env_step"] = 1e6 * s["median_s"] / env_steps
    return s


# --- the twolink envs -----------------------------------------------------------------------


def _fixed_action(u: Any) -> np.ndarray:
    """The fixed action of an (unwrapped, reset) env: the NCSMC baseline's where there is one
    (:func:`twolink_gym.envs.policies.baseline_policy`), else (Torque-v0) a torque that holds
    the arm at its start: gravity of the default arm at q_d(0), over the torque scale."""
    space = u.action_space
    try:
        pol = baseline_policy(u, name=u.controller_name)
        return np.asarray(pol.predict(np.zeros(space.shape[:0] + u.observation_space.shape,
                                               dtype=np.float32))[0])
    except ValueError:  # Torque-v0: no gains, no residual
        q0 = u.simulator.trajectories[0].evaluate(0.0)[0].reshape(2)
        g = tg.dynamics.gravity(q0, tg.ArmParams())  # tau = G(q) holds it: M ddq + c + G = tau
        return np.clip(g / u.torque_scale, space.low, space.high).astype(space.dtype)


def _kernel_residual(u: Any, action: np.ndarray) -> np.ndarray:
    """The residual torque [N m] the env puts into the kernel for ``action`` (Torque-v0: the
    torque; Residual-v0: the scaled residual; Gains-v0: none)."""
    if hasattr(u, "torque_scale"):
        return np.asarray(action, dtype=np.float64) * u.torque_scale
    if hasattr(u, "residual_scale"):
        return np.asarray(action, dtype=np.float64) * u.residual_scale
    return np.zeros(2)


def _env_info(u: Any) -> tuple[str, int, int]:
    """(controller name, control steps per env step, env steps per episode) of an env."""
    return str(u.controller_name), int(u.decision_period), int(u.max_steps)


def _warm(env: Any, action: np.ndarray, steps: int = 3) -> None:
    """Untimed first steps: the first calls load compiled code and run Gymnasium's checks."""
    env.reset(seed=1)
    for _ in range(steps):
        env.step(action)


def run_single(env_id: str, cfg: Config) -> dict[str, Any]:
    env = gym.make(env_id)
    env.reset(seed=0)
    u = env.unwrapped
    ctrl, k, ep = _env_info(u)
    action = _fixed_action(u)
    n = min(cfg.single_steps, ep - 1)
    out: dict[str, Any] = {"controller": ctrl, "K": k, "episode_steps": ep, "block": n,
                           "action": action.tolist(), "wrappers": str(env),
                           "residual": _kernel_residual(u, action).tolist()}
    for label, e in (("gym.make", env), ("unwrapped", u)):
        ended = []

        def block(e=e, ended=ended):
            step = e.step
            for _ in range(n):
                _, _, term, trunc, _ = step(action)
                if term or trunc:
                    ended.append(1)
                    e.reset()

        _warm(e, action)
        out[label] = _summary(_time_blocks(block, lambda e=e: e.reset(seed=1), cfg.repeats),
                              n, n * k)
        out[label]["episodes_ended"] = len(ended)
    env.close()
    return out


def run_vector(env_id: str, n_envs: int, steps: int, cfg: Config) -> dict[str, Any]:
    t0 = time.perf_counter()
    venv = gym.make_vec(env_id, num_envs=n_envs, vectorization_mode="vector_entry_point")
    t_make = time.perf_counter() - t0
    probe = gym.make(env_id)
    probe.reset(seed=0)
    action = np.tile(_fixed_action(probe.unwrapped), (n_envs, 1))
    _, k, ep = _env_info(probe.unwrapped)
    probe.close()
    n = min(steps, ep - 1)
    ended = []

    def block():
        step = venv.step
        for _ in range(n):
            _, _, term, trunc, _ = step(action)
            if term.any() or trunc.any():
                ended.append(int(term.sum() + trunc.sum()))

    t0 = time.perf_counter()
    venv.reset(seed=0)
    t_reset = time.perf_counter() - t0
    _warm(venv, action)
    out = _summary(_time_blocks(block, lambda: venv.reset(seed=1), cfg.repeats),
                   n * n_envs, n * n_envs * k)
    out.update({"N": n_envs, "K": k, "block": n, "make_s": t_make, "reset_s": t_reset,
                "episodes_ended": sum(ended)})
    venv.close()
    return out


def run_kernel(controller: str, n_arms: int, k: int, n_chunks: int, cfg: Config,
               record: bool, residual: Any) -> dict[str, Any]:
    sim = tg.BatchSimulator(controller, "paper", n_arms=n_arms)
    res = np.tile(np.asarray(residual, dtype=np.float64), (n_arms, 1))

    def setup():
        sim.reset()
        sim.set_residual(res)  # reset() zeroes it

    def block():
        step = sim.step
        for _ in range(n_chunks):
            step(k, record=record)

    setup()
    for _ in range(3):  # untimed: first calls load the compiled code
        sim.step(k, record=record)
    out = _summary(_time_blocks(block, setup, cfg.repeats), n_chunks * n_arms,
                   n_chunks * n_arms * k)
    out.update({"N": n_arms, "K": k, "block": n_chunks, "parallel": sim.parallel,
                "diverged": int(sim.diverged.sum())})
    return out


# --- peers --------------------------------------------------------------------------------------


def run_peer(env_id: str, cfg: Config) -> dict[str, Any]:
    env = gym.make(env_id)
    env.action_space.seed(0)
    actions = [env.action_space.sample() for _ in range(cfg.peer_steps)]
    out: dict[str, Any] = {"wrappers": str(env)}
    for label, e in (("gym.make", env), ("unwrapped", env.unwrapped)):
        def block(e=e):
            step, reset = e.step, e.reset
            for a in actions:
                _, _, term, trunc, _ = step(a)
                if term or trunc:
                    reset()

        _warm(e, actions[0])
        out[label] = _summary(_time_blocks(block, lambda e=e: e.reset(seed=0), cfg.repeats),
                              cfg.peer_steps, cfg.peer_steps)
    env.close()
    return out


def run_render(cfg: Config) -> dict[str, Any]:
    r = ArmRenderer(tg.ArmParams(), np.array([40.0, 40.0]), "rgb_array", 50)
    rng = np.random.default_rng(0)
    qs = rng.uniform(-3, 3, (cfg.render_frames, 2))
    taus = rng.uniform(-50, 50, (cfg.render_frames, 2))

    def block():
        for q, tau in zip(qs, taus, strict=True):
            r.render(q, q + 0.1, tau, 0.0)

    block()  # untimed

    return _summary(_time_blocks(block, lambda: None, cfg.repeats), cfg.render_frames,
                    cfg.render_frames)


# --- breakdown (--breakdown) ----------------------------------------------------------------------


def run_breakdown(n_arms: int, repeats: int = 15) -> dict[str, dict[str, Any]]:
    """Parts of one env step, timed interleaved (each part 3 calls per repeat), per id.

    Uses the envs' ``engine`` and ``action_map`` and the engine's
    :meth:`~twolink_gym.envs.engine.Engine.post_chunk` (the compiled pass after each chunk).
    """
    out: dict[str, dict[str, Any]] = {}
    for env_id in IDS:
        if n_arms == 1:
            env = gym.make(env_id)
            u = env.unwrapped
            env.reset(seed=1)
            action = _fixed_action(u)
            step = env.step
        else:
            env = gym.make_vec(env_id, num_envs=n_arms, vectorization_mode="vector_entry_point")
            u = env
            env.reset(seed=1)
            probe = gym.make(env_id)
            probe.reset(seed=1)
            action = np.tile(_fixed_action(probe.unwrapped), (n_arms, 1))
            step = env.step
        eng = u.engine
        sim, amap, k = eng.sim, u.action_map, eng.K
        bare = tg.BatchSimulator(eng.base_controller, "paper", n_arms=n_arms,
                                 parallel=sim.parallel)
        res = np.tile(_kernel_residual(u, action[0] if n_arms > 1 else action), (n_arms, 1))

        def bare_reset(bare=bare, res=res):
            bare.reset()
            bare.set_residual(res)  # reset() zeroes it

        bare_reset()
        checked = amap.check(action, None if n_arms == 1 else n_arms)

        parts: dict[str, Callable[[], Any]] = {
            "bare kernel, record=False": lambda bare=bare, k=k: bare.step(k, record=False),
            "env's simulator, record='compact'":
                lambda sim=sim, eng=eng, k=k: sim.step(k, record="compact", out=eng.rec),
            "post_chunk (reward, obs, episode record)": eng.post_chunk,
            "action check": lambda amap=amap, a=action, n=n_arms: amap.check(
                a, None if n == 1 else n),
            "action apply": lambda amap=amap, eng=eng, c=checked: amap.apply(eng, c),
            "engine step (simulator + post_chunk)": eng.step,
            "env step() (through gym.make when N = 1)": lambda step=step, a=action: step(a),
        }
        for f in parts.values():
            f()
        times: dict[str, list[float]] = {p: [] for p in parts}
        for _ in range(repeats):
            if int(eng.pos.max()) + 14 * k > eng.n_total:  # a repeat takes 12 chunks: stay
                env.reset(seed=1)  # inside the episode record (untimed)
                bare_reset()
            if common.QUIET["max_wait_s"] > 0:
                common.wait_quiet(common.QUIET["max_wait_s"])
            for f in parts.values():  # untimed: warm caches and clocks after the wait
                f()
            for p, f in parts.items():
                t0 = time.perf_counter()
                f()
                f()
                f()
                times[p].append((time.perf_counter() - t0) / 3)
        out[env_id] = {p: {"min_us": 1e6 * min(v), "median_us": 1e6 * float(np.median(v))}
                       for p, v in times.items()}
        env.close()
    return out


def print_breakdown(res: dict[int, dict[str, dict[str, Any]]]) -> None:
    for n, per_id in res.items():
        for env_id, parts in per_id.items():
            print(f"{env_id}, N = {n}: us per call, min / median of 15 x 3 calls (each "
                  "repeat after an untimed call of every part)")
            for p, v in parts.items():
                print(f"  {p:<44} {v['min_us']:>10.1f} {v['median_us']:>10.1f}")


# --- report -------------------------------------------------------------------------------------


def _row(item: str, s: dict[str, Any], n: int | str, k: int | str, acro: float,
         kernel_rate: float | None) -> dict[str, Any]:
    return {"item": item, "N": n, "K": k, "us_per_call": 1e6 * s["median_s"] / s["block"]
            if "block" in s else s["us_per_env_step"], "env_rate": s["env_rate"],
            "ctl_rate": s["rate"], "x_acrobot": s["env_rate"] / acro,
            "x_kernel": None if kernel_rate is None else s["rate"] / kernel_rate,
            "other_cores": s["other_cores"]}


def build(results: dict[str, Any], cfg: Config) -> tuple[list[dict[str, Any]], list[dict]]:
    acro = results["peers"]["Acrobot-v1"]["unwrapped"]["env_rate"]
    rows: list[dict[str, Any]] = []
    tgt: list[dict[str, Any]] = []
    for env_id in IDS:
        r = results["envs"][env_id]
        name = env_id.split("/")[1]
        k = r["single"]["K"]
        k1 = r["kernel"][1]
        for label in ("gym.make", "unwrapped"):
            s = dict(r["single"][label], block=r["single"]["block"])
            rows.append(_row(f"{name} single env, {label}", s, 1, k, acro, k1["record=False"]
                             ["rate"]))
        for n in cfg.vec_sizes:
            v = r["vector"][n]
            kn = r["kernel"][n]
            rows.append(_row(f"{name} vector env", v, n, k, acro, kn["record=False"]["rate"]))
            for rec in ("record=False", "record=True"):
                rows.append(_row(f"{name} bare kernel, {rec}", kn[rec], n, k, acro,
                                 kn["record=False"]["rate"]))
        kr = k1["record=False"]
        kernel_us = 1e6 * kr["median_s"] / kr["block"]
        kernel_best = 1e6 * kr["min_s"] / kr["block"]
        for label in ("gym.make", "unwrapped"):
            si = r["single"][label]
            step_us = si["us_per_env_step"]
            step_best = 1e6 * si["min_s"] / si["env_steps"]
            over = step_us - kernel_us
            tgt.append({"target": f"(a) {name} single env step() via {label} <= kernel + "
                                  f"{TARGET_OVERHEAD_US:g} us ({k} control steps)",
                        "value": f"step {step_us:.1f} us, kernel {kernel_us:.1f} us, overhead "
                                 f"{over:.1f} us (medians; best of {si['repeats']}: "
                                 f"{step_best:.1f} - {kernel_best:.1f} = "
                                 f"{step_best - kernel_best:.1f} us)",
                        "pass": over <= TARGET_OVERHEAD_US, "strict": label == "gym.make"})
        nmax = max(cfg.vec_sizes)
        frac = r["vector"][nmax]["rate"] / r["kernel"][nmax]["record=False"]["rate"]
        frac_rec = r["vector"][nmax]["rate"] / r["kernel"][nmax]["record=True"]["rate"]
        tgt.append({"target": f"(b) {name} vector env at N={nmax} >= "
                              f"{100 * TARGET_VEC_FRACTION:.0f} % of the bare kernel's control "
                              f"steps/s (record=False)",
                    "value": f"{100 * frac:.0f} % ({100 * frac_rec:.0f} % of the kernel "
                             f"with record=True)",
                    "pass": frac >= TARGET_VEC_FRACTION, "strict": True})
    for peer in ("Acrobot-v1", "Pendulum-v1"):
        for label in ("gym.make", "unwrapped"):
            s = dict(results["peers"][peer][label], block=results["peers"][peer][label]
                     ["env_steps"])
            rows.append(_row(f"{peer}, {label}", s, 1, "-", acro, None))
    rend = dict(results["render"], block=results["render"]["env_steps"])
    rows.append(_row("ArmRenderer rgb_array frame 400x400", rend, 1, "-", acro, None))
    return rows, tgt


def print_table(rows: list[dict[str, Any]]) -> None:
    head = (f"{'item':<42} {'N':>5} {'K':>3} {'us/call':>10} {'env steps/s':>12} "
            f"{'ctl steps/s':>12} {'x Acrobot':>9} {'x kernel':>8} {'other':>6}")
    print(head)
    print("-" * len(head))
    for r in rows:
        xk = "-" if r["x_kernel"] is None else f"{r['x_kernel']:.2f}"
        other = "-" if r["other_cores"] is None else f"{r['other_cores']:.2f}"
        ctl = "-" if r["K"] == "-" else f"{r['ctl_rate']:,.0f}"
        print(f"{r['item']:<42} {r['N']:>5} {r['K']:>3} {r['us_per_call']:>10.1f} "
              f"{r['env_rate']:>12,.0f} {ctl:>12} {r['x_acrobot']:>9.2f} {xk:>8} {other:>6}")
    print("(us/call: one step() call, of N envs for a vector env, of K control steps for the "
          "kernel; medians.\n x kernel: control steps/s over the bare kernel's with "
          "record=False at the same N and K. 'other': cores\n used by other processes while "
          "the item ran; > 0.1 means noisy.)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"small sizes for a smoke test (N = {QUICK.vec_sizes}, "
                         f"{QUICK.repeats} repeats)")
    ap.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    ap.add_argument("--breakdown", action="store_true",
                    help="only time the parts of one env step (N = 1 and 1024; 64 with "
                         "--quick) from the env core's internals, for profiling")
    ap.add_argument("--wait-quiet", type=float, default=0.0, metavar="SECONDS",
                    help="before each timed item, wait up to SECONDS for the other processes "
                         "to use < 0.1 cores over 1 s (default 0: do not wait)")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    started = datetime.now(timezone.utc).astimezone()
    load_start = os.getloadavg()
    print(f"twolink-gym env benchmark ({'quick' if cfg.quick else 'full'}), "
          f"{started.isoformat(timespec='seconds')}")
    t_all = time.perf_counter()
    warmup()  # numba caches loaded before anything is timed
    common.QUIET["max_wait_s"] = args.wait_quiet
    if args.breakdown:
        sizes = (1, 64) if cfg.quick else (1, 1024)
        res = {n: run_breakdown(n) for n in sizes}
        print(f"load average (1 min) at start {load_start[0]:.2f}, at end "
              f"{os.getloadavg()[0]:.2f}")
        print_breakdown(res)
        if args.json:
            atomic_write_text(args.json, json.dumps(jsonable(res), indent=2) + "\n")
        return 0
    snap0 = common.cpu_snapshot()
    results: dict[str, Any] = {"envs": {}, "peers": {}}
    for env_id in IDS:
        single = run_single(env_id, cfg)
        ctrl, k = single["controller"], single["K"]
        kernel = {}
        for n, steps in zip(cfg.vec_sizes, cfg.vec_steps, strict=True):
            chunks = steps if n > 1 else single["block"]
            kernel[n] = {f"record={rec}": run_kernel(ctrl, n, k, chunks, cfg, rec,
                                                     single["residual"])
                         for rec in (False, True)}
        vector = {n: run_vector(env_id, n, steps, cfg)
                  for n, steps in zip(cfg.vec_sizes, cfg.vec_steps, strict=True)}
        results["envs"][env_id] = {"single": single, "kernel": kernel, "vector": vector}
    for peer in ("Acrobot-v1", "Pendulum-v1"):
        results["peers"][peer] = run_peer(peer, cfg)
    results["render"] = run_render(cfg)
    other = common.other_cores(snap0, common.cpu_snapshot())
    measured_s = time.perf_counter() - t_all
    load_end = os.getloadavg()
    info = common.machine_info()

    print(f"machine: {info['cpu']}, {info['cpu_count']} CPUs, {info['platform']}")
    print(f"python {info['python']}, numpy {info['numpy']}, numba {info['numba']} "
          f"(NUMBA_NUM_THREADS={info['NUMBA_NUM_THREADS']}), gymnasium {info['gymnasium']}, "
          f"git {str(info['git_commit'])[:10]}")
    rows, tgt = build(results, cfg)
    others = [r["other_cores"] for r in rows if r["other_cores"] is not None]
    noisy = [r["item"] for r in rows if (r["other_cores"] or 0.0) > 0.1]
    print(f"load average (1 min) at start {load_start[0]:.2f}, at end {load_end[0]:.2f}; other "
          f"processes used {other if other is None else round(other, 2)} cores on average, up "
          f"to {max(others):.2f} during a timed item; {len(noisy)} of {len(rows)} items above "
          f"0.1" + ("  <- NOISY" if noisy else ""))
    print()
    print_table(rows)
    print()
    for env_id in IDS:
        r = results["envs"][env_id]
        s = r["single"]
        print(f"{env_id}: controller {s['controller']}, K = {s['K']} control steps per env "
              f"step, {s['episode_steps']} env steps per episode; fixed action "
              f"{np.round(s['action'], 3).tolist()}; "
              + ", ".join(f"N={n}: make_vec {v['make_s']:.2f} s, reset {v['reset_s'] * 1e3:.1f} "
                          f"ms" for n, v in r["vector"].items()))
        ended = (s["gym.make"]["episodes_ended"] + s["unwrapped"]["episodes_ended"]
                 + sum(v["episodes_ended"] for v in r["vector"].values()))
        lost = sum(k["diverged"] for kn in r["kernel"].values() for k in kn.values())
        print(f"  episodes that ended inside timed blocks: {ended}; bare-kernel arms that "
              f"diverged: {lost}" + ("  <- the rows of this id time resets or idle arms"
                                     if ended or lost else ""))
    print()
    print("targets:")
    for t in tgt:
        print(f"  {'PASS' if t['pass'] else 'FAIL'}  {t['target']}: {t['value']}")
    print(f"\nmeasured in {measured_s:.1f} s"
          + (f" (of which {common.QUIET['waited_s']:.1f} s waiting for a quiet machine, gave "
             f"up {common.QUIET['gave_up']} times)" if common.QUIET["max_wait_s"] > 0 else ""))
    if args.json:
        doc = {"started": started.isoformat(timespec="seconds"),
               "mode": "quick" if cfg.quick else "full", "config": dataclasses.asdict(cfg),
               "machine": info, "loadavg_start": load_start, "loadavg_end": load_end,
               "other_cores_whole_run": other, "noisy_items": noisy, "wait_quiet": common.QUIET,
               "results": results, "table": rows, "targets": tgt, "measured_s": measured_s}
        atomic_write_text(args.json, json.dumps(jsonable(doc), indent=2) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
