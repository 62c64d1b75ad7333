"""Speed benchmark of ``twolink tune``: the default 200-trial study, beside peers in the same run.

Usage::

    python benchmarks/bench_tuning.py [--quick] [--json PATH] [--wait-quiet S]

Everything runs in ONE process, one item after the other (``--wait-quiet S`` waits up to S
seconds before each for a quiet second, with the helper of ``twolink_gym.bench.common``;
every item reports how many cores other processes used meanwhile):

1. warm-up: importing the packages and the first ``evaluate`` (numba loads its cache);
2. **the default study**: the settings of ``twolink tune --trials 200`` (NCSMC, the built-in
   space, ``paper`` + 8 ``uncertain`` worlds of 10 s, J = T + C, TPE, batches of 10) on the
   default SQLite storage in a fresh folder: creating the study (with the references) and
   running it, the wall time split into simulation (``evaluate``), sampler (inside TPE) and
   storage (the rest: the worker's reads and writes of the study, its in-memory copy,
   heartbeats; ``tuning.mirror``), with a table of the storage calls per trial (how many of
   each kind, their wall and CPU time: CPU time is the figure to compare between runs on a
   machine that other jobs share);
3. peer, same run: the plain Optuna loop, ``study.optimize`` with one ``evaluate`` call per
   trial (no batching), same objective, sampler and SQLite storage, for the first
   ``--peer-trials`` trials; compared with the time the batched study took for as many;
4. peer, same run: the same batched study on a journal file instead of SQLite;
5. the report of the study (held-out re-scoring, tables, figures), timed apart.

The project's tuning target -- the default 200-trial study in under 10 s on this 2-core
machine (it was 30 s before the SIMD kernel) -- is printed as PASS/MISS, informational: the
script always exits 0.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import warnings
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

# E402: the imports below are timed (IMPORT_S), part of the warm-up item
_t0 = time.perf_counter()
import optuna  # noqa: E402

import twolink_gym as tg  # noqa: E402
from tuning import Ensemble, ObjectiveConfig, StudySettings, builtin_space  # noqa: E402
from tuning.heartbeat import Heartbeat  # noqa: E402
from tuning.objective import Objective  # noqa: E402
from tuning.report import write_report  # noqa: E402
from tuning.storage import open_storage, resolve_storage  # noqa: E402
from tuning.study import make_sampler, open_study, run_worker  # noqa: E402
from tuning.workers import sampler_seed  # noqa: E402
from twolink_gym.bench.common import (  # noqa: E402 - the quiet-machine helpers, shared
    QUIET,
    cpu_snapshot,
    machine_info,
    other_cores,
    wait_quiet,
)
from twolink_gym.files import atomic_write_text  # noqa: E402 - a kill leaves no half file

IMPORT_S = time.perf_counter() - _t0  # import optuna, tuning, twolink_gym: part of warm-up

TARGET_S = 10.0

STORAGE_CALLS = ("create_new_trial", "set_trial_user_attr", "set_trial_state_values",
                 "set_trial_param", "set_trial_system_attr", "record_heartbeat",
                 "get_trial_id_from_study_id_trial_number", "get_trial")
"""The storage methods (of optuna.storages.BaseStorage) counted in the call table: those the
worker calls on its storage object (tuning.mirror, tuning.heartbeat), beside its reads of the
study (``study.get_trials``)."""


@dataclass(frozen=True)
class Config:
    quick: bool
    trials: int
    seeds: int
    duration: float
    peer_trials: int


FULL = Config(quick=False, trials=200, seeds=8, duration=10.0, peer_trials=50)
QUICK = Config(quick=True, trials=20, seeds=2, duration=2.0, peer_trials=10)


class Item:
    """Times a block and the other processes' CPU meanwhile."""

    def __init__(self, name: str) -> None:
        self.name = name
        self.other: float | None = None
        self.wall = 0.0

    def __enter__(self) -> Item:
        if QUIET["max_wait_s"] > 0:
            wait_quiet(QUIET["max_wait_s"])
        self._snap = cpu_snapshot()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.wall = time.perf_counter() - self.t0
        self.other = other_cores(self._snap, cpu_snapshot())


def _settings(cfg: Config) -> Any:
    return StudySettings(space=builtin_space("ncsmc"),
                         ensemble=Ensemble(n_seeds=cfg.seeds, duration=cfg.duration),
                         objective=ObjectiveConfig())


class CallMeter:
    """Counts the calls of some methods of some objects, with their wall and CPU time (of the
    calling thread); the methods are wrapped on the instances, their classes left alone."""

    def __init__(self) -> None:
        self.calls: dict[str, int] = {}
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}

    def wrap(self, obj: Any, name: str, label: str) -> None:
        method = getattr(obj, name)

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return method(*args, **kwargs)
            finally:
                self.calls[label] = self.calls.get(label, 0) + 1
                self.wall[label] = self.wall.get(label, 0.0) + time.perf_counter() - t0
                self.cpu[label] = self.cpu.get(label, 0.0) + time.thread_time() - c0

        setattr(obj, name, timed)

    def rows(self, trials: int) -> list[dict[str, Any]]:
        """Per call kind, most wall time first: calls, wall and CPU ms per trial."""
        return [{"call": k, "calls_per_trial": self.calls[k] / trials,
                 "wall_ms_per_trial": 1e3 * self.wall[k] / trials,
                 "cpu_ms_per_trial": 1e3 * self.cpu[k] / trials}
                for k in sorted(self.calls, key=lambda k: -self.wall[k])]


def run_study(cfg: Config, folder: Path, journal: bool) -> dict[str, Any]:
    """The batched study as ``twolink tune`` runs it (minus the report)."""
    settings = _settings(cfg)
    stamps: list[tuple[int, float]] = []
    with Item("study") as it:
        spec = resolve_storage(str(folder / "study.log") if journal else None, folder)
        storage = open_storage(spec)
        study, objective = open_study(storage, "ncsmc-single", settings)
        study.sampler = make_sampler("tpe", sampler_seed(0, 0, len(study.get_trials())),
                                     settings.objective, 10)
        t_created = time.perf_counter() - it.t0
        meter = CallMeter()  # the worker's storage calls (not those of creating the study)
        for name in STORAGE_CALLS:
            if hasattr(storage, name):  # a journal storage has no record_heartbeat
                meter.wrap(storage, name, f"storage.{name}")
        meter.wrap(study, "get_trials", "study.get_trials (a read)")
        t0 = time.perf_counter()
        timing = run_worker(study, objective, settings.space, cfg.trials,
                            heartbeat=Heartbeat(storage, 10),
                            on_batch=lambda n: stamps.append((n, time.perf_counter() - t0)))
    n_sim = cfg.trials * len(objective.worlds)
    return {"wall_s": it.wall, "other_cores": it.other, "create_s": t_created,
            "create_sim_s": objective.sim_seconds - timing.simulation, **timing.as_dict(),
            "stamps": stamps, "runs_simulated": n_sim, "worlds": len(objective.worlds),
            "storage": spec.display, "calls": meter.rows(cfg.trials), "study": study,
            "settings": settings}


def run_plain_optimize(cfg: Config, folder: Path) -> dict[str, Any]:
    """Peer: Optuna's own loop, one evaluate() call per trial, same sampler and storage."""
    settings = _settings(cfg)
    folder.mkdir(parents=True, exist_ok=True)
    with Item("plain optimize") as it:
        objective = Objective("ncsmc", settings.ensemble, settings.objective)
        study = optuna.create_study(storage=f"sqlite:///{folder / 'plain.db'}",
                                    sampler=make_sampler("tpe", 0, settings.objective, 10))
        dists = settings.space.distributions()
        study.enqueue_trial(settings.space.params(settings.space.gains_type()))

        def fn(trial: Any) -> float:
            params = {k: trial.suggest_float(k, d.low, d.high, log=d.log)
                      for k, d in dists.items()}
            return objective.score([settings.space.gains(params)])[0].values[0]

        study.optimize(fn, n_trials=cfg.peer_trials)
    return {"wall_s": it.wall, "other_cores": it.other, "trials": cfg.peer_trials,
            "simulation_s": objective.sim_seconds}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true",
                    help=f"a smoke test ({QUICK.trials} trials, {QUICK.seeds} seeds, "
                         f"{QUICK.duration:g} s runs)")
    ap.add_argument("--json", metavar="PATH", help="write every number here")
    ap.add_argument("--wait-quiet", type=float, default=0.0, metavar="SECONDS",
                    help="before each item, wait up to SECONDS for other processes to use "
                         "< 0.1 cores over 1 s (default 0)")
    args = ap.parse_args(argv)
    cfg = QUICK if args.quick else FULL
    QUIET["max_wait_s"] = args.wait_quiet
    started = datetime.now(timezone.utc).astimezone()
    load_start = os.getloadavg()
    print(f"twolink tune benchmark ({'quick' if cfg.quick else 'full'}), "
          f"{started.isoformat(timespec='seconds')}")

    with Item("warm-up") as wu:
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        warnings.simplefilter("ignore")
        tg.evaluate("ncsmc", [tg.Gains()], "uncertain", seeds=[0], duration=0.5)
    wu.wall += IMPORT_S  # the packages were imported above, timed

    tmp = Path(tempfile.mkdtemp(prefix="bench-tuning-"))
    study = run_study(cfg, tmp / "sqlite", journal=False)
    plain = run_plain_optimize(cfg, tmp / "plain")
    journal = run_study(cfg, tmp / "journal", journal=True)
    with Item("report") as rep:
        write_report(study["study"], study["settings"], tmp / "sqlite",
                     storage=study["storage"], log=None)
    load_end = os.getloadavg()
    info = machine_info()

    def at(stamps: list[tuple[int, float]], n: int) -> float:
        return next(t for k, t in stamps if k >= n)

    per_batched = at(study["stamps"], cfg.peer_trials) / cfg.peer_trials
    per_plain = plain["wall_s"] / cfg.peer_trials
    print(f"machine: {info['cpu']}, {info['cpu_count']} CPUs (affinity {info['cpu_affinity']}),"
          f" numba {info['numba']} ({info['NUMBA_NUM_THREADS']} threads)")
    print(f"load average (1 min) at start {load_start[0]:.2f}, at end {load_end[0]:.2f}")
    print()
    print("| item | wall [s] | simulation | sampler | storage | other cores |")
    print("|---|---:|---:|---:|---:|---:|")

    def oc(x: float | None) -> str:
        return "n/a" if x is None else f"{x:.2f}"

    print(f"| warm-up (imports, numba cache load) | {wu.wall:.2f} | | | | {oc(wu.other)} |")
    for label, s in ((f"**default study, {cfg.trials} trials, SQLite**", study),
                     ("same study, journal file", journal)):
        print(f"| {label} | {s['wall_s']:.2f} | {s['simulation_s'] + s['create_sim_s']:.2f} | "
              f"{s['sampler_s']:.2f} | {s['storage_s'] + s['create_s'] - s['create_sim_s']:.2f}"
              f" | {oc(s['other_cores'])} |")
    print(f"| plain study.optimize, {cfg.peer_trials} trials, 1 evaluate per trial | "
          f"{plain['wall_s']:.2f} | {plain['simulation_s']:.2f} | | | {oc(plain['other_cores'])} "
          f"|")
    print(f"| report (held-out re-scoring, tables, figures) | {rep.wall:.2f} | | | | "
          f"{oc(rep.other)} |")
    print()
    s = study
    print(f"default study: {s['runs_simulated']} runs of {cfg.duration:g} s ({s['worlds']} "
          f"worlds x {cfg.trials} trials) in {s['simulation_s']:.2f} s of simulation = "
          f"{1e3 * s['simulation_s'] / s['runs_simulated']:.2f} ms per run; creating the study "
          f"{s['create_s']:.2f} s (of which references {s['create_sim_s']:.2f} s); "
          f"{s['batches']} batches")
    print(f"per trial: batched {1e3 * per_batched:.0f} ms (first {cfg.peer_trials} trials), "
          f"plain optimize {1e3 * per_plain:.0f} ms: batched is {per_plain / per_batched:.2f}x "
          "faster")
    print(f"storage: SQLite {1e3 * s['storage_s'] / cfg.trials:.1f} ms per trial, journal file "
          f"{1e3 * journal['storage_s'] / cfg.trials:.1f} ms per trial")
    for label, x in (("the default study (SQLite)", s), ("the journal file's study", journal)):
        print()
        print(f"storage calls of {label}, per trial:")
        print()
        print("| call | calls | wall [ms] | CPU [ms] |")
        print("|---|---:|---:|---:|")
        for r in x["calls"]:
            print(f"| {r['call']} | {r['calls_per_trial']:.2f} | "
                  f"{r['wall_ms_per_trial']:.2f} | {r['cpu_ms_per_trial']:.2f} |")
    print()
    ok = s["wall_s"] < TARGET_S
    print(f"target (informational): {'PASS' if ok else 'MISS'}  default {cfg.trials}-trial "
          f"study < {TARGET_S:g} s: {s['wall_s']:.1f} s"
          + ("" if not cfg.quick else " (quick mode: not the target's size)"))
    if QUIET["max_wait_s"] > 0:
        print(f"waited {QUIET['waited_s']:.1f} s for a quiet machine, gave up "
              f"{QUIET['gave_up']} times")
    if args.json:
        def clean(d: dict[str, Any]) -> dict[str, Any]:
            return {k: v for k, v in d.items() if k not in ("study", "settings")}

        doc = {"started": started.isoformat(timespec="seconds"), "config": cfg.__dict__,
               "machine": info, "loadavg_start": load_start, "loadavg_end": load_end,
               "warmup": {"wall_s": wu.wall, "other_cores": wu.other},
               "study_sqlite": clean(study), "study_journal": clean(journal),
               "plain_optimize": plain, "report": {"wall_s": rep.wall, "other_cores": rep.other},
               "per_trial_ms": {"batched": 1e3 * per_batched, "plain": 1e3 * per_plain},
               "target_pass": ok, "wait_quiet": QUIET}
        atomic_write_text(args.json, json.dumps(doc, indent=1, default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
