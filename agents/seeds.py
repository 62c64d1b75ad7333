"""Training seeds as an axis: one run per seed (``twolink train --seeds 0-4``), and their folder.

:func:`train_seeds` trains the same config once per seed, each run in its own folder
``OUT/seed_<S>/`` exactly as ``twolink train --seed S --out OUT/seed_<S>`` would (same files,
same model: the seed is the only difference), and writes ``OUT/seeds.json``: every seed's kept
model and validation scores, and the **median seed** -- the run whose validation score is the
median of all (the lower median for an even count). The validation score of a run is its kept
model's value under the run's selection rule (:mod:`agents.selection`, ``train.selection``):
the mean validation ``rms_error`` for ``"tracking"``, J = rms/rms_ref + tv/tv_ref for
``"cost"``. A shipped agent is the median seed's, not the best one's: the best of five is an
optimistic draw.

``jobs``: with 1 the runs go one after the other in this process; with more, each run is a
child process (``python -m twolink_gym.cli train ...``, its output in
``OUT/seed_<S>/train.log``), ``jobs`` at a time, and numba gets ``cores // jobs`` threads in
each (torch its ``train.torch_threads``). Both give the same models: numba's parallel kernel is
bit for bit its serial one, and torch runs on a fixed number of threads.

A folder with ``seeds.json`` is what ``twolink evaluate --model OUT`` takes as one policy
over seeds (:func:`seed_models`).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any

from twolink_gym.commands import CommandFailed
from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, ensure_dir, read_settings
from twolink_gym.validation import check_int

from . import training
from .config import resolve_config, with_overrides

__all__ = ["SEEDS_FILE", "MultiSeedRun", "SeedRun", "SeedRunFailed", "median_seed",
           "record_seeds", "seed_models", "train_seeds"]

SEEDS_FILE = "seeds.json"


class SeedRunFailed(RuntimeError, CommandFailed):
    """A seed's child process failed (``twolink train --seeds --jobs N``): one line naming its
    log, exit code 1; the runs still going are stopped."""


@dataclass(frozen=True)
class SeedRun:
    """One seed's run: its folder, its ``summary.json`` and the wall time of its command."""

    seed: int
    out: Path
    summary: dict[str, Any]
    wall_s: float

    @property
    def best(self) -> Path:
        """The kept model (``best_model``: ``.zip`` + ``.json``)."""
        return self.out / "best_model"

    @property
    def score(self) -> float:
        """The validation score of the kept model by the run's ``train.selection`` rule
        (:mod:`agents.selection`; lower is better): ``"tracking"``, its mean validation
        rms_error [rad]; ``"cost"``, its rms_error and tv_rate relative to the baseline's,
        summed (J = T + C). The baseline's when no checkpoint was kept."""
        ref = self.summary["baseline_validation"]
        kept = self.summary.get("kept") or {}
        rms = float(kept.get("val_rms_error", ref["rms_error"]))
        tv = float(kept.get("val_tv_rate", ref["tv_rate"]))
        if self.selection == "cost":
            return rms / float(ref["rms_error"]) + tv / float(ref["tv_rate"])
        return rms

    @cached_property
    def selection(self) -> str:
        """The run's ``train.selection`` (from its ``config.toml``, read on first use)."""
        cfg = read_settings(self.out / "config.toml", "--out", formats=("toml",))
        return str(cfg.get("train", {}).get("selection", "tracking"))


@dataclass(frozen=True)
class MultiSeedRun:
    """What :func:`train_seeds` trained: the runs by seed, the median seed, ``seeds.json``."""

    out: Path
    runs: tuple[SeedRun, ...]
    median: int
    jobs: int
    wall_s: float
    path: Path

    @property
    def seeds(self) -> tuple[int, ...]:
        """The training seeds, in the order they were run."""
        return tuple(r.seed for r in self.runs)

    def run(self, seed: int) -> SeedRun:
        """The run of ``seed``."""
        for r in self.runs:
            if r.seed == seed:
                return r
        raise KeyError(seed)


def median_seed(scores: dict[int, float]) -> int:
    """The seed whose score is the median (the lower median of an even count; ties broken by
    the smaller seed)."""
    if not scores:
        raise InputError("median_seed needs at least one seed")
    order = sorted(scores, key=lambda s: (scores[s], s))
    return order[(len(order) - 1) // 2]


def _child_argv(seed: int, out: Path, args: dict[str, Any]) -> list[str]:
    """``twolink train`` flags of one seed's run."""
    argv = ["train"]
    for flag, key in (("--config", "config"), ("--env", "env"), ("--algo", "algo"),
                      ("--steps", "steps"), ("--n-envs", "n_envs")):
        if args.get(key) is not None:
            argv += [flag, str(args[key])]
    for o in args.get("overrides", ()):
        argv += ["--set", o]
    argv += ["--seed", str(seed), "--out", str(out), "--no-progress"]
    return argv


def train_seeds(seeds: Sequence[int], out: str | Path, *, jobs: int = 1,
                config: str | Path | None = None, algo: str | None = None,
                env: str | None = None, steps: int | None = None, n_envs: int | None = None,
                overrides: Sequence[str] = (), progress: bool | None = False,
                verbose: int = 0, command: str | None = None) -> MultiSeedRun:
    """Train one run per seed into ``out/seed_<S>`` (module docstring) and write
    ``out/seeds.json``. The other arguments are those of :func:`agents.train` (a config file
    path, not an object, so that child processes can read it), checked before any run (a
    bad setting is a ``ValueError``, :func:`agents.config.resolve_config`). A run that fails
    stops the rest (:class:`SeedRunFailed` naming its log)."""
    seeds = [check_int(f"seeds[{i}]", s, low=0) for i, s in enumerate(seeds)]
    if not seeds or len(set(seeds)) != len(seeds):
        raise InputError(f"--seeds must hold distinct seeds, got {seeds}")
    jobs = check_int("--jobs", jobs, low=1)
    check_int("verbose", verbose, low=0, high=2)
    # the settings are checked here, once, before any run (child processes would each fail)
    cfg = resolve_config(config, algo=algo, env=env, steps=steps, n_envs=n_envs,
                         overrides=overrides, progress=progress)
    root = ensure_dir(out, "--out")
    args = {"config": config, "algo": algo, "env": env, "steps": steps, "n_envs": n_envs,
            "overrides": list(overrides)}
    t0 = time.perf_counter()
    walls: dict[int, float] = {}
    if jobs == 1:
        for s in seeds:
            t1 = time.perf_counter()
            training.train(with_overrides(cfg, [f"train.seed={s}"]), root / f"seed_{s}",
                           command=_seed_command(command, s, root), verbose=verbose)
            walls[s] = time.perf_counter() - t1
    else:
        walls = _in_processes(seeds, root, jobs, args)
    return record_seeds(root, walls, jobs=jobs, wall_s=time.perf_counter() - t0,
                        command=command)


def record_seeds(root: str | Path, walls: dict[int, float], *, jobs: int, wall_s: float,
                 command: str | None) -> MultiSeedRun:
    """Read the finished runs ``root/seed_<S>`` (``walls``: seed -> wall time of its run [s]),
    pick the median seed and write ``root/seeds.json`` (what :func:`train_seeds` ends
    with)."""
    root = Path(root)
    seeds = list(walls)
    runs = tuple(SeedRun(seed=s, out=root / f"seed_{s}", summary=_summary(root / f"seed_{s}"),
                         wall_s=walls[s]) for s in seeds)
    med = median_seed({r.seed: r.score for r in runs})
    data = {"format": "twolink-seeds/1", "command": command, "jobs": jobs, "wall_s": wall_s,
            "median_seed": med, "score": {"tracking": "kept model's mean validation rms_error "
                                                      "[rad]",
                                          "cost": "kept model's validation rms_error / "
                                                  "baseline's + tv_rate / baseline's"
                                          }[runs[0].selection],
            "runs": [{"seed": r.seed, "folder": r.out.name, "wall_s": r.wall_s,
                      "score": r.score, "kept": r.summary.get("kept"),
                      "baseline_validation": r.summary.get("baseline_validation")}
                     for r in runs]}
    path = atomic_write_text(root / SEEDS_FILE, json.dumps(data, indent=1) + "\n", "--out")
    return MultiSeedRun(out=root, runs=runs, median=med, jobs=jobs, wall_s=wall_s, path=path)


def _seed_command(command: str | None, seed: int, root: Path) -> str | None:
    """The command recorded in one seed's agents: the multi-seed command and its seed."""
    return None if command is None else f"{command}  # seed {seed} -> {root / f'seed_{seed}'}"


def _summary(run_dir: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    return data


def _in_processes(seeds: list[int], root: Path, jobs: int, args: dict[str, Any]
                  ) -> dict[int, float]:
    """Run the seeds as child processes, ``jobs`` at a time; their wall times."""
    env = dict(os.environ)
    env["NUMBA_NUM_THREADS"] = str(max(1, (os.cpu_count() or 1) // jobs))
    pending = list(seeds)
    running: dict[int, tuple[subprocess.Popen[bytes], float, Any]] = {}
    walls: dict[int, float] = {}
    try:
        while pending or running:
            while pending and len(running) < jobs:
                s = pending.pop(0)
                run_dir = ensure_dir(root / f"seed_{s}", "--out")
                log = open(run_dir / "train.log", "wb")  # noqa: SIM115 - closed when it ends
                proc = subprocess.Popen(
                    [sys.executable, "-m", "twolink_gym.cli",
                     *_child_argv(s, run_dir, args)], stdout=log, stderr=subprocess.STDOUT,
                    env=env)
                running[s] = (proc, time.perf_counter(), log)
            time.sleep(0.2)
            for s, (proc, t1, log) in list(running.items()):
                if proc.poll() is None:
                    continue
                log.close()
                del running[s]
                walls[s] = time.perf_counter() - t1
                if proc.returncode != 0:
                    tail = (root / f"seed_{s}" / "train.log").read_text(errors="replace")
                    last = tail.strip().splitlines()[-1:] or [""]
                    raise SeedRunFailed(f"the run of seed {s} failed (exit {proc.returncode}): "
                                        f"{last[0]} (log: {root / f'seed_{s}' / 'train.log'})")
    finally:
        for proc, _, log in running.values():
            proc.terminate()
            proc.wait()
            log.close()
    return walls


def seed_models(folder: str | Path) -> list[Path] | None:
    """The kept models of a multi-seed folder (one with ``seeds.json``), in seed order, or
    None for any other path."""
    path = Path(folder) / SEEDS_FILE
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
        return [Path(folder) / r["folder"] / "best_model" for r in data["runs"]]
    except (ValueError, KeyError, TypeError) as exc:
        raise InputError(f"--model {folder}: {SEEDS_FILE} is not a twolink train --seeds "
                         f"record ({exc})") from None
