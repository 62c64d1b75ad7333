"""N worker processes on one study (``twolink tune --workers N``).

The command's own process creates the study (so that workers never race to create it: a new
SQLite file would not survive that), writes a :class:`WorkerSpec` as JSON, starts N - 1
processes ``python -m tuning.workers SPEC INDEX`` and then works as worker 0 itself. Every
worker, the command's own process included, opens the study with :func:`open_worker` (its
sampler seeded for that worker, :func:`sampler_seed`) and runs :func:`tuning.study.run_worker`
(:meth:`Worker.run`) until the study has its trials. The cores are shared out: each worker's
numba kernel runs on ``cores // N`` threads (at least one). On other machines, run the same
``twolink tune`` command against the same database URL instead: each such process is a
worker of its own.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numba
import optuna

from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, read_settings

from .heartbeat import Heartbeat
from .objective import Objective
from .storage import StorageSpec, open_storage
from .study import StudySettings, Timing, TrialsFailing, make_sampler, open_study, run_worker

__all__ = ["Worker", "WorkerSpec", "main", "open_worker", "run_spec", "sampler_seed",
           "set_numba_threads", "start_workers", "threads_per_worker", "wait_workers"]


@dataclass(frozen=True)
class WorkerSpec:
    """Everything a worker needs to join a study (JSON-serialisable)."""

    storage_url: str | None
    storage_journal: str | None
    study_name: str
    settings: dict[str, Any]
    trials: int
    batch: int
    seed: int
    sampler: str
    heartbeat: int
    max_retry: int
    threads: int

    def save(self, path: str | Path) -> Path:
        """Write the spec as JSON, atomically (a worker never reads half a file)."""
        return atomic_write_text(path, json.dumps(asdict(self), indent=1) + "\n",
                                 name="worker spec")

    @classmethod
    def load(cls, path: str | Path) -> WorkerSpec:
        """Read a spec written by :meth:`save` (``ValueError`` if it is missing or bad)."""
        data = read_settings(path, "worker spec", formats=("json",))
        names = {f.name for f in fields(cls)}
        if set(data) != names:
            raise InputError(f"worker spec {str(path)!r}: keys must be {sorted(names)}, got "
                             f"{sorted(data)}")
        return cls(**data)


def sampler_seed(seed: int, index: int, n_existing: int) -> int:
    """The sampler seed of worker ``index`` joining a study that already has ``n_existing``
    trials: distinct per worker, and per resume (a resumed study must not replay the random
    start-up draws of the first run); equal to ``seed + n_existing`` for worker 0."""
    return (seed + 100_003 * index + n_existing) % (2**32)


def available_cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def set_numba_threads(threads: int) -> None:
    """Run this process's numba kernels on ``threads`` threads (at most numba's maximum)."""
    top = numba.config.NUMBA_NUM_THREADS  # type: ignore[attr-defined]  # set at run time
    numba.set_num_threads(min(threads, top))


def threads_per_worker(workers: int) -> int:
    """Numba threads of each of ``workers`` workers sharing this machine's cores (>= 1)."""
    return max(1, available_cores() // max(1, workers))


@dataclass(frozen=True)
class Worker:
    """One worker's hold on a study: the storage, the study (its sampler seeded for this
    worker), its settings, the objective and the heartbeat (:func:`open_worker`)."""

    storage: Any
    study: optuna.Study
    settings: StudySettings
    objective: Objective
    heartbeat: Heartbeat

    def run(self, trials: int, *, batch: int = 10,
            on_batch: Callable[[int], None] | None = None) -> Timing:
        """:func:`tuning.study.run_worker` until the study has ``trials`` finished trials
        (``on_batch(n_finished)`` after every batch)."""
        return run_worker(self.study, self.objective, self.settings.space, trials,
                          heartbeat=self.heartbeat, batch=batch, on_batch=on_batch)


def open_worker(spec: StorageSpec, study_name: str, settings: StudySettings, *,
                index: int = 0, seed: int = 0, sampler: str = "tpe", batch: int = 10,
                heartbeat: int = 10, max_retry: int = 3, create: bool = True) -> Worker:
    """Open the storage ``spec``, create or load the study, and seed its sampler for worker
    ``index`` (:func:`sampler_seed`): what every worker does before its first
    batch, the command's own process (``create=True``) and ``--workers N``'s others alike.
    ``heartbeat`` [s] between beats; ``max_retry`` retries of a trial whose worker died."""
    storage = open_storage(spec, heartbeat=heartbeat, max_retry=max_retry)
    study, objective = open_study(storage, study_name, settings, create=create)
    n_existing = len(study.get_trials(deepcopy=False))
    study.sampler = make_sampler(sampler, sampler_seed(seed, index, n_existing),
                                 settings.objective, batch)
    return Worker(storage, study, settings, objective,
                  Heartbeat(storage, heartbeat, max_retry=max_retry))


def start_workers(spec_path: Path, n: int, log_dir: Path) -> list[tuple[subprocess.Popen, Any]]:
    """Start workers 1..n-1 (worker 0 is the caller); their output goes to log files."""
    env = dict(os.environ)
    spec = WorkerSpec.load(spec_path)
    env["NUMBA_NUM_THREADS"] = str(spec.threads)
    procs = []
    for i in range(1, n):
        logf = (log_dir / f"worker_{i}.log").open("w")
        p = subprocess.Popen([sys.executable, "-m", "tuning.workers", str(spec_path), str(i)],
                             stdout=logf, stderr=subprocess.STDOUT, env=env)
        procs.append((p, logf))
    return procs


def wait_workers(procs: list[tuple[subprocess.Popen, Any]], timeout: float | None = None
                 ) -> list[int]:
    """Wait for the workers; their exit codes."""
    codes = []
    t0 = time.monotonic()
    for p, logf in procs:
        left = None if timeout is None else max(0.0, timeout - (time.monotonic() - t0))
        codes.append(p.wait(timeout=left))
        logf.close()
    return codes


def run_spec(spec: WorkerSpec, index: int, on_batch: Callable[[int], None] | None = None
             ) -> dict[str, Any]:
    """Join the study of ``spec`` as worker ``index`` and work until it is done; this worker's
    timing (:meth:`tuning.study.Timing.as_dict`, seconds) with its index."""
    set_numba_threads(spec.threads)
    worker = open_worker(StorageSpec(url=spec.storage_url, journal=spec.storage_journal),
                         spec.study_name, StudySettings.from_dict(spec.settings), index=index,
                         seed=spec.seed, sampler=spec.sampler, batch=spec.batch,
                         heartbeat=spec.heartbeat, max_retry=spec.max_retry, create=False)
    timing = worker.run(spec.trials, batch=spec.batch, on_batch=on_batch)
    return {"worker": index, **timing.as_dict()}


def main(argv: list[str] | None = None) -> int:
    """``python -m tuning.workers SPEC.json INDEX``: one worker process."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m tuning.workers SPEC.json INDEX", file=sys.stderr)
        return 2
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
    try:
        result = run_spec(WorkerSpec.load(args[0]), int(args[1]))
    except (ValueError, TrialsFailing) as exc:
        print(f"tuning.workers: error: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2 if isinstance(exc, ValueError) else 1
    print(json.dumps(result), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
