"""The library entry of a study: :func:`tune` runs (or resumes) one and returns a
:class:`TuneResult`; ``twolink tune`` is a thin wrapper around it.

>>> from tuning import Ensemble, tune
>>> result = tune(controller="ncsmc", ensemble=Ensemble(n_seeds=2, duration=2.0),
...               trials=20, out="tune_ncsmc")                       # doctest: +SKIP
>>> result.best_gains, result.complete                               # doctest: +SKIP
(Gains(k1=..., ...), 20)

Rerunning with the same arguments resumes the same study (``trials`` is the number of
finished trials it should have in all). Every file of the output folder and every status
line is what ``twolink tune`` writes and prints (the status lines go to ``log``: stderr by
default). Optuna's own logging is left as the caller set it (``twolink tune`` sets it to
WARNING).

This module imports optuna (through :mod:`tuning.study`): :mod:`tuning.cli`, which ``twolink
--help`` loads, imports it when the command runs.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import optuna
from tqdm.auto import tqdm

from twolink_gym import GainSet
from twolink_gym.errors import InputError
from twolink_gym.files import ensure_dir
from twolink_gym.validation import check_choice, check_int

from .objective import Ensemble, ObjectiveConfig
from .report import ReportResult, Row, choose, write_report
from .space import builtin_space
from .storage import resolve_storage
from .study import SAMPLERS, StudySettings, Timing, study_counts
from .workers import (
    WorkerSpec,
    open_worker,
    set_numba_threads,
    start_workers,
    threads_per_worker,
    wait_workers,
)

__all__ = ["TuneResult", "stderr_log", "tune"]


def stderr_log(line: str) -> None:
    """The default ``log`` of :func:`tune`: one line on stderr."""
    print(line, file=sys.stderr)


@dataclass(frozen=True)
class TuneResult:
    """What :func:`tune` did and found.

    ``study``: the Optuna study (all its trials, this run's and earlier ones); ``settings``;
    ``study_name`` and ``storage`` (what ``--storage`` / ``optuna-dashboard`` take);
    ``best_trial`` and ``best_gains`` (the controller's gains object): the trial of least cost,
    or for a multi-objective study the Pareto member of least J = T + w C
    (:func:`tuning.report.choose`; None when every trial diverged); ``pareto_gains``: trial
    number -> gains of every Pareto member (just the best trial for a single objective);
    ``report``: the tables :func:`tuning.report.write_report` computed (rows with in-study and
    held-out scores, the markdown; None when ``report=False``); ``timing``: where this
    process's time went [s]; ``counts``: the study's trials by state after the run and
    ``new`` the trials finished during it (all workers); ``failed_workers``: the worker
    processes (1-based) that exited with an error; ``out`` and ``files``: the output folder
    and the files the report wrote.
    """

    study: optuna.Study
    settings: StudySettings
    study_name: str
    storage: str
    best_trial: int | None
    best_gains: GainSet | None
    pareto_gains: dict[int, GainSet]
    report: ReportResult | None
    timing: Timing
    counts: dict[str, int]
    new: int
    failed_workers: tuple[int, ...]
    out: Path
    files: tuple[Path, ...] = field(default=())

    @property
    def complete(self) -> int:
        """Finished (COMPLETE) trials of the study, penalised diverged ones included."""
        return self.counts["complete"]

    @property
    def errors(self) -> int:
        """Trials of the study failed by a simulation error or a NaN score."""
        return self.counts["errors"]

    @property
    def rows(self) -> list[Row]:
        """The report's rows (paper's NCSMC, defaults, tuned gains), or [] without a report."""
        return list(self.report.rows) if self.report is not None else []

    @property
    def holdout(self) -> dict[str, float | None]:
        """Label -> held-out cost J of each row of the report (None: diverged)."""
        return {r.label: r.holdout.summary()["cost"] for r in self.rows}


def _settings(settings: StudySettings | None, controller: str | None,
              ensemble: Ensemble | None, objective: ObjectiveConfig | None) -> StudySettings:
    if settings is None:
        return StudySettings(space=builtin_space(controller or "ncsmc"),
                             ensemble=Ensemble() if ensemble is None else ensemble,
                             objective=ObjectiveConfig() if objective is None else objective)
    if not isinstance(settings, StudySettings):
        raise InputError(f"settings must be a tuning.StudySettings, got "
                         f"{type(settings).__name__}")
    given = [n for n, v in (("controller", controller), ("ensemble", ensemble),
                            ("objective", objective)) if v is not None]
    if given:
        raise InputError(f"give either settings or {', '.join(given)}, not both (the settings "
                         "already hold the controller's space, the ensemble and the objective)")
    return settings


def tune(settings: StudySettings | None = None, *, controller: str | None = None,
         ensemble: Ensemble | None = None, objective: ObjectiveConfig | None = None,
         trials: int = 200, out: str | Path = "tune_results", storage: str | None = None,
         study_name: str | None = None, workers: int = 1, seed: int = 0, batch: int = 10,
         sampler: str = "tpe", heartbeat: int = 10, max_retry: int = 3, report: bool = True,
         figures: bool = True, progress: bool = False,
         log: Callable[[str], None] | None = stderr_log) -> TuneResult:
    """Run the study until it has ``trials`` finished trials (resuming it if it exists), then
    (``report``) write its tables, gains files and figures into ``out``.

    The study is ``settings`` (a :class:`tuning.StudySettings`), or the built-in search space
    of ``controller`` (default ``"ncsmc"``) with ``ensemble`` and ``objective`` (defaults:
    :class:`tuning.Ensemble`, :class:`tuning.ObjectiveConfig`). ``out``: the output folder
    (and the default SQLite study ``out/study.db``); ``storage``: a database URL or a journal
    file path instead; ``study_name`` (default ``<controller>-<objective kind>``);
    ``workers`` processes on this machine; ``seed`` of the sampler (one worker: the same seed
    gives the same study, bit for bit); ``batch`` trials asked, simulated together and told;
    ``sampler``: ``tpe``, ``random``, ``cmaes`` or ``nsga2``; ``heartbeat`` [s] between beats
    of running trials (a trial silent for 3 x that is failed and retried up to ``max_retry``
    times); ``figures``: the PNGs of the report; ``progress``: a progress bar on stderr;
    ``log``: where the status lines go (None: nowhere).

    Raises ``ValueError`` for bad settings, options, storages or folders (before any trial),
    and :class:`tuning.study.TrialsFailing` when trials keep failing. Example::

        from tuning import Ensemble, tune
        r = tune(controller="ncsmc", trials=50, out="tune_ncsmc",
                 ensemble=Ensemble(scenarios=("paper", "uncertain"), n_seeds=4))
        r.best_gains.save("ncsmc_tuned.json")
        print(r.report.markdown)

    Examples

    A tiny study (10 trials on two 2 s worlds, under a second) in a temporary folder:

    >>> import tempfile
    >>> from tuning import Ensemble, tune
    >>> r = tune(controller="ncsmc", trials=10, out=tempfile.mkdtemp(), log=None,
    ...          ensemble=Ensemble(n_seeds=1, holdout_seeds=1, duration=2.0), figures=False)
    >>> r.complete, r.new, r.best_trial
    (10, 10, 6)
    >>> {label: round(cost, 3) for label, cost in r.holdout.items()}   # held-out J = T + C
    {"NCSMC, paper's gains": 2.0, 'NCSMC, tuned': 1.933}
    >>> sorted(f.name for f in r.files)                                # the report
    ['best_gains.json', 'summary.csv', 'summary.json', 'summary.md', 'trials.csv']
    """
    say = log if log is not None else (lambda _line: None)
    settings = _settings(settings, controller, ensemble, objective)
    trials = check_int("trials", trials, low=1)
    workers = check_int("workers", workers, low=1)
    seed = check_int("seed", seed, low=0)
    batch = check_int("batch", batch, low=1)
    max_retry = check_int("max_retry", max_retry, low=0)
    check_choice("sampler", sampler, SAMPLERS)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
        out_dir = ensure_dir(out, "--out")
        spec = resolve_storage(storage, out_dir)
        name = study_name or f"{settings.controller}-{settings.objective.kind}"
        worker = open_worker(spec, name, settings, seed=seed, sampler=sampler, batch=batch,
                             heartbeat=heartbeat, max_retry=max_retry)
        study = worker.study
        before = study_counts(study)
        verb = "resuming" if before["complete"] else "new"
        say(f"{verb} study {name!r} in {spec.display}: {before['complete']} of {trials} "
            f"trials finished; {settings.controller}, {settings.objective.kind}-objective, "
            f"{len(worker.objective.worlds)} worlds")
        say(f"watch it live: optuna-dashboard {spec.display}")
        procs = []
        if workers > 1:
            threads = threads_per_worker(workers)
            set_numba_threads(threads)
            wdir = out_dir / "workers"
            wdir.mkdir(exist_ok=True)
            wspec = WorkerSpec(storage_url=spec.url, storage_journal=spec.journal,
                               study_name=name, settings=settings.to_dict(), trials=trials,
                               batch=batch, seed=seed, sampler=sampler, heartbeat=heartbeat,
                               max_retry=max_retry, threads=threads)
            procs = start_workers(wspec.save(wdir / "spec.json"), workers, wdir)
        bar = _progress_bar(progress, trials, min(before["complete"], trials), name)
        try:
            timing = worker.run(trials, batch=batch,
                                on_batch=None if bar is None else bar.update_to)
        finally:
            if bar is not None:
                bar.close()
            codes = wait_workers(procs) if procs else []
        failed_workers = tuple(i + 1 for i, c in enumerate(codes) if c != 0)
        if failed_workers:
            say(f"warning: worker(s) {list(failed_workers)} exited with an error; see "
                f"{out_dir / 'workers'}/worker_<i>.log")
        after = study_counts(study)
        t = timing.as_dict()
        new = after["complete"] - before["complete"]
        say(f"study {name!r}: {after['complete']} trials finished ({new} new, "
            f"{timing.told} by this process, in {t['total_s']:.1f} s = simulation "
            f"{t['simulation_s']:.1f} + sampler {t['sampler_s']:.1f} + storage "
            f"{t['storage_s']:.1f} + waiting {t['waiting_s']:.1f})")
        if after["errors"]:
            say(f"warning: {after['errors']} trial(s) of the study failed with an error in the "
                "simulation or a NaN score; no value of theirs was told to the sampler "
                f"(reasons: user attribute tuning:fail_reason, column fail_reason of "
                f"{out_dir / 'trials.csv'})")
        result = None
        if report:
            result = write_report(study, settings, out_dir, storage=spec.display,
                                  figures=figures, log=None,
                                  extra={"timing_this_process": t, "workers": workers})
    best, pareto = choose(study, settings)
    return TuneResult(
        study=study, settings=settings, study_name=name, storage=spec.display,
        best_trial=None if best is None else best.number,
        best_gains=None if best is None else settings.space.gains(best.params),
        pareto_gains={p.number: settings.space.gains(p.params) for p in pareto},
        report=result, timing=timing, counts=after, new=new, failed_workers=failed_workers,
        out=out_dir, files=tuple(result.files) if result is not None else ())


class _Bar:
    """A tqdm progress bar of finished trials."""

    def __init__(self, total: int, initial: int, desc: str) -> None:
        self.total = total
        self.bar = tqdm(total=total, initial=initial, unit="trial", desc=desc,
                        file=sys.stderr)

    def update_to(self, n: int) -> None:
        self.bar.update(min(n, self.total) - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def _progress_bar(progress: bool, total: int, initial: int, desc: str) -> _Bar | None:
    return _Bar(total, initial, desc) if progress else None
