"""Training throughput of SAC and PPO on the native vector env, and where the time goes.

Usage::

    python benchmarks/bench_training.py [--quick] [--json PATH] [--wait-quiet SECONDS]

In ONE process, on ``twolink_gym/Residual-v0`` with the shipped residual settings
(``uncertain`` scenario, 5 N m residual scale, 5 Hz action filter, 8 control steps = 10 ms per
env step), through the SB3 adapter (:func:`twolink_gym.envs.sb3.make_sb3_vec_env` + SB3's
``VecMonitor``), as ``twolink train`` runs it:

1. **env alone**: the adapter stepped with uniform random actions (n_envs 8 and 1), and the
   Gymnasium vector env without the adapter (n_envs 8);
2. **SAC before and after**, side by side: the settings shipped before (:data:`BEFORE`:
   n_envs 8, train_freq 8, gradient_steps 32, batch 256, learning rate 3e-4, 2 x 128 units)
   and the shipped config (``agents/configs/sac_residual.toml``, the five-minute settings:
   batch 128, learning rate 1e-3, 2 x 64 units); then :data:`BEFORE` with one change each
   (batch 128; 2 x 64 units; 2 x 256 units; 2 torch threads), which shows where a gradient
   step's milliseconds go;
3. **SAC, probe settings**, those of an early throughput measurement made while planning
   (n_envs 1, train_freq 64, gradient_steps 32, the rest as :data:`BEFORE`);
4. **PPO, shipped config** (``agents/configs/ppo_residual.toml``: n_envs 16, n_steps 256,
   batch 512, 10 epochs).

Each SAC item first fills ``learning_starts`` steps with random actions (untimed), then times
``model.learn`` for a fixed number of env steps. Time is split by wrapping, on the model
object, the adapter's ``step_wait`` (the **simulation**: one batched kernel call plus the
observation/reward helper and the adapter's conversion) and the algorithm's ``train`` (the
**network updates**: gradient steps, target updates); the **rest** is SB3's own loop (policy
inference for the actions, replay/rollout buffer, VecMonitor, logging). torch runs on 1 thread
(``train.torch_threads`` default) unless an item says otherwise. Env steps are decisions summed
over the arms; control steps = 8 x env steps; "ms per gradient step" is the network updates'
time over the gradient steps taken.

``--wait-quiet S`` waits (up to S s) before each item until other processes use < 0.1 cores
(``twolink_gym.bench.common.wait_quiet``); every item reports the cores other processes used
while it ran.
Results are recorded in ``benchmarks/TRAINING.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from typing import Any

import gymnasium as gym
import numpy as np
import torch  # the rl extra: every run trains SB3 models
from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

from agents.algorithms import build_model
from agents.config import load_config
from agents.vec_env import make_sb3_vec_env
from twolink_gym.bench import common as BS  # the quiet-machine wait and the load measurement
from twolink_gym.files import atomic_write_text  # atomic: a kill leaves no half file

ENV_ID = "twolink_gym/Residual-v0"


def _env_kwargs() -> dict[str, Any]:
    return dict(load_config("sac", "residual").env_kwargs)


class _Timer:
    """Accumulated wall time of calls to a wrapped bound method."""

    def __init__(self, obj: Any, name: str) -> None:
        self.total = 0.0
        self.calls = 0
        inner = getattr(obj, name)

        def wrapped(*a: Any, **k: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return inner(*a, **k)
            finally:
                self.total += time.perf_counter() - t0
                self.calls += 1

        setattr(obj, name, wrapped)


def _measure(fn: Any) -> tuple[float, float | None]:
    """(wall s, other processes' cores meanwhile) of ``fn()``, after the quiet wait."""
    if BS.QUIET["max_wait_s"] > 0:
        BS.wait_quiet(BS.QUIET["max_wait_s"])
    a = BS.cpu_snapshot()
    t0 = time.perf_counter()
    fn()
    wall = time.perf_counter() - t0
    return wall, BS.other_cores(a, BS.cpu_snapshot())


def _adapter(venv: Any) -> Any:
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def bench_env(n_envs: int, steps: int, adapter: bool = True) -> dict[str, Any]:
    """Random actions through the SB3 adapter (or the bare Gymnasium vector env)."""
    kw = {**_env_kwargs(), "episode_metrics": False}
    if adapter:
        env = make_sb3_vec_env(ENV_ID, n_envs, seed=0, **kw)
        env.reset()
    else:
        env = gym.make_vec(ENV_ID, num_envs=n_envs, vectorization_mode="vector_entry_point", **kw)
        env.reset(seed=0)
    acts = np.random.default_rng(0).uniform(-1, 1, (steps, n_envs, 2)).astype(np.float32)
    for a in acts[:10]:  # warm
        env.step(a)

    def go() -> None:
        for a in acts:
            env.step(a)

    wall, other = _measure(go)
    env.close()
    n = steps * n_envs
    return {"item": f"env alone, {'SB3 adapter' if adapter else 'Gymnasium vector env'}, "
                    f"n_envs {n_envs}", "env_steps": n, "wall_s": wall,
            "env_steps_per_s": n / wall, "control_steps_per_s": 8 * n / wall,
            "sim_fraction": 1.0, "update_fraction": 0.0, "other_cores": other}


def bench_algo(algo: str, overrides: list[str], steps: int, label: str) -> dict[str, Any]:
    """``model.learn`` for ``steps`` env steps (SAC: after its random warm-up), split."""
    cfg = load_config(algo, "residual", overrides=overrides)
    torch.set_num_threads(cfg.train.torch_threads)
    venv = VecMonitor(make_sb3_vec_env(ENV_ID, cfg.train.n_envs, seed=0,
                                       **{**cfg.env_kwargs, "episode_metrics": False}))
    model = build_model(cfg, venv)
    warm = 0
    if algo in ("sac", "td3"):
        warm = int(cfg.model.get("learning_starts", 100))
        model.learn(total_timesteps=warm)  # random actions, no updates: untimed
    else:  # one untimed PPO iteration (first torch calls)
        warm = model.n_steps * model.n_envs
        model.learn(total_timesteps=warm)
    sim = _Timer(_adapter(venv), "step_wait")
    upd = _Timer(model, "train")
    start = model.num_timesteps

    def go() -> None:
        model.learn(total_timesteps=steps, reset_num_timesteps=False)

    wall, other = _measure(go)
    n = model.num_timesteps - start
    venv.close()
    m = cfg.model
    return {"item": label, "algo": algo, "n_envs": cfg.train.n_envs,
            "settings": {k: m[k] for k in ("train_freq", "gradient_steps", "batch_size",
                                           "n_steps", "n_epochs") if k in m},
            "net_arch": cfg.policy.get("net_arch"), "env_steps": n, "wall_s": wall,
            "env_steps_per_s": n / wall, "control_steps_per_s": 8 * n / wall,
            "sim_s": sim.total, "update_s": upd.total, "rest_s": wall - sim.total - upd.total,
            "sim_fraction": sim.total / wall, "update_fraction": upd.total / wall,
            "rest_fraction": (wall - sim.total - upd.total) / wall, "update_calls": upd.calls,
            "gradient_steps": upd.calls * int(m.get("gradient_steps", 0)) if algo != "ppo"
            else None,
            "ms_per_gradient_step": (1e3 * upd.total / (upd.calls * int(m["gradient_steps"]))
                                     if algo != "ppo" and upd.calls else None),
            "other_cores": other}


BEFORE = ["train.n_envs=8", "model.train_freq=8", "model.gradient_steps=32",
          "model.batch_size=256", "model.learning_rate=3e-4", "policy.net_arch=[128, 128]",
          "train.torch_threads=1"]
"""The residual SAC settings shipped until the five-minute config (0.5 gradient steps per
transition, 2 x 128 units, batch 256), as overrides of whatever is shipped now."""

VARIANTS = [
    ("batch 128", ["model.batch_size=128"]),
    ("2 x 64 units", ["policy.net_arch=[64, 64]"]),
    ("2 x 256 units", ["policy.net_arch=[256, 256]"]),
    ("2 torch threads", ["train.torch_threads=2"]),
]
"""One change each to :data:`BEFORE`: where a gradient step's time goes."""


def _shipped() -> list[str]:
    """The shipped config's SAC settings, as ``BEFORE``'s overrides."""
    cfg = load_config("sac", "residual")
    m, t = cfg.model, cfg.train
    return [f"train.n_envs={t.n_envs}", f"model.train_freq={m['train_freq']}",
            f"model.gradient_steps={m['gradient_steps']}", f"model.batch_size={m['batch_size']}",
            f"model.learning_rate={m['learning_rate']}",
            f"policy.net_arch={cfg.policy['net_arch']}", f"train.torch_threads={t.torch_threads}"]


def _describe(overrides: list[str]) -> str:
    """``n_envs 8, train_freq 8, ...`` of BEFORE-style overrides."""
    return ", ".join(o.split(".", 1)[1].replace("=", " ") for o in overrides)


def _table(rows: list[dict[str, Any]], ref: float) -> str:
    lines = ["| item | env steps | wall [s] | env steps/s | control steps/s | x env alone "
             "(n_envs 8) | simulation | network updates | rest (SB3 loop, inference) | "
             "ms per gradient step | other cores |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        oc = "n/a" if r["other_cores"] is None else f"{r['other_cores']:.2f}"
        upd = f"{100 * r['update_fraction']:.0f} %"
        rest = f"{100 * r.get('rest_fraction', 0.0):.0f} %"
        lines.append(f"| {r['item']} | {r['env_steps']} | {r['wall_s']:.2f} | "
                     f"{r['env_steps_per_s']:,.0f} | {r['control_steps_per_s']:,.0f} | "
                     f"{r['env_steps_per_s'] / ref:.3f} | {100 * r['sim_fraction']:.0f} % | "
                     f"{upd} | {rest} | {_ms(r)} | {oc} |")
    return "\n".join(lines)


def _ms(row: dict[str, Any]) -> str:
    v = row.get("ms_per_gradient_step")
    return "" if v is None else f"{v:.2f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="tiny step counts (a smoke run)")
    ap.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    ap.add_argument("--wait-quiet", type=float, default=0.0, metavar="SECONDS",
                    help="wait up to S s before each item for a quiet machine")
    args = ap.parse_args(argv)
    BS.QUIET["max_wait_s"] = args.wait_quiet
    q = args.quick
    t0 = time.perf_counter()
    snap = BS.cpu_snapshot()
    rows = [
        bench_env(8, 50 if q else 2000),
        bench_env(8, 50 if q else 2000, adapter=False),
        bench_env(1, 50 if q else 4000),
    ]
    sac_small = ["model.learning_starts=256"] if q else []
    rows.append(bench_algo("sac", sac_small + BEFORE, 256 if q else 6000,
                           "SAC, the config shipped before (" + _describe(BEFORE) + ")"))
    rows.append(bench_algo("sac", sac_small, 256 if q else 12000,
                           "SAC, shipped config (" + _describe(_shipped()) + ")"))
    for label, extra in VARIANTS:
        rows.append(bench_algo("sac", sac_small + BEFORE + extra, 256 if q else 4000,
                               f"SAC, before but {label}"))
    probe = ["train.n_envs=1", "model.train_freq=64", "model.gradient_steps=32"]
    rows.append(bench_algo("sac", BEFORE + probe + (["model.learning_starts=128"] if q else []),
                           128 if q else 2048,
                           "SAC, probe settings (n_envs 1, train_freq 64, gradient_steps 32)"))
    ppo_small = ["model.n_steps=32", "model.batch_size=256", "model.n_epochs=2"] if q else []
    rows.append(bench_algo("ppo", ppo_small, 1024 if q else 16384,
                           "PPO, shipped config (n_envs 16, n_steps 256, batch 512, 10 epochs)"))
    ref = rows[0]["env_steps_per_s"]
    other = BS.other_cores(snap, BS.cpu_snapshot())
    print(f"# Training throughput on {ENV_ID} (residual settings of sac_residual.toml), "
          f"{datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC{' (quick)' if q else ''}\n")
    print(_table(rows, ref))
    print(f"\nwhole run {time.perf_counter() - t0:.0f} s; other processes used "
          f"{other if other is None else round(other, 2)} cores on average"
          + (f" ({BS.QUIET['waited_s']:.0f} s waiting for a quiet machine, gave up "
             f"{BS.QUIET['gave_up']} times)" if args.wait_quiet else ""))
    if args.json:
        info = {**BS.machine_info(), "torch": torch.__version__,
                "torch_threads": torch.get_num_threads()}
        atomic_write_text(args.json, json.dumps({"rows": rows, "machine": info,
                                                 "other_cores_whole_run": other,
                                                 "wait_quiet": BS.QUIET}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
