"""``twolink tune``: tune a controller's gains with the controller in the loop (Optuna).

Run it again with the same options to resume the same study: ``--trials N`` is the number of
finished trials the study should have in all. Bad options (flags, files, storages, an
``--out`` that cannot be created, a rerun with other settings) exit with code 2 and one line on
stderr; a study whose trials keep failing (:class:`tuning.study.TrialsFailing`) exits with 1.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["main", "build_parser", "settings_from_args"]

_EPILOG = """\
examples:
  twolink tune --trials 200 --out tune_ncsmc
  twolink tune --objective multi --trials 200 --out tune_ncsmc_multi
  twolink tune --controller pd --trials 200 --out tune_pd
  twolink tune --storage postgresql://user@db-host:5432/optuna --study-name big --trials 2000
  optuna-dashboard sqlite:///tune_ncsmc/study.db      # watch a study live

The cost (single objective) is J = T + w C with T, C the tracking (rms_error) and chattering
(tv_rate) relative to the paper's NCSMC gains on the same world, mean over joints, aggregated
over the worlds (mean or CVaR). The paper's NCSMC gains score 1 + w.
"""


def _int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``low``, else a message naming the range."""

    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}"
                                             ) from None
        if v < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {v}")
        return v

    return parse


_positive_int = _int_at_least(1)
_nonneg_int = _int_at_least(0)


def _finite(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    from twolink_gym import SCENARIO_NAMES, TRAJECTORIES

    from .space import BUILTIN_SPACES
    from .study import SAMPLERS

    p = argparse.ArgumentParser(
        prog="twolink tune", description=__doc__.splitlines()[0], epilog=_EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter)
    g = p.add_argument_group("study")
    g.add_argument("--trials", type=_positive_int, default=200,
                   help="finished trials the study should have in all (default 200)")
    g.add_argument("--out", default="tune_results",
                   help="output folder: the default SQLite study, tables, figures, gains "
                        "(default tune_results)")
    g.add_argument("--controller", choices=BUILTIN_SPACES, default=None,
                   help="controller to tune (default ncsmc, or the one of --space)")
    g.add_argument("--objective", choices=("single", "multi"), default="single",
                   help="single: the cost J; multi: (tracking, chattering), a Pareto front "
                        "(default single)")
    g.add_argument("--space", default=None, metavar="FILE",
                   help="search space TOML (default: tuning/spaces/<controller>.toml)")
    g.add_argument("--storage", default=None, metavar="URL|FILE",
                   help="Optuna storage URL (sqlite:///..., postgresql://..., mysql://...) or "
                        "a journal file path (default: sqlite:///OUT/study.db)")
    g.add_argument("--study-name", default=None,
                   help="study name in the storage (default <controller>-<objective>)")
    g.add_argument("--workers", type=_positive_int, default=1,
                   help="worker processes on this machine, sharing its cores (default 1)")
    g.add_argument("--seed", type=_nonneg_int, default=0,
                   help="sampler seed (default 0); give each machine of a shared study its own")
    g.add_argument("--batch", type=_positive_int, default=10,
                   help="trials asked, simulated together, then told (default 10)")
    g.add_argument("--sampler", choices=SAMPLERS, default="tpe",
                   help="tpe (default; multi-objective TPE with --objective multi), random, "
                        "cmaes (single only), nsga2")
    e = p.add_argument_group("ensemble (the worlds every trial is scored on)")
    e.add_argument("--scenarios", nargs="+", default=["paper", "uncertain"],
                   metavar="SCENARIO",
                   help=f"built-in {list(SCENARIO_NAMES)} or .toml files (default paper "
                        "uncertain)")
    e.add_argument("--seeds", type=_positive_int, default=8,
                   help="draws of each randomised scenario (default 8)")
    e.add_argument("--seed-start", type=_nonneg_int, default=0,
                   help="first seed of those draws (default 0)")
    e.add_argument("--holdout-seeds", type=_positive_int, default=20,
                   help="held-out draws for re-scoring the chosen gains (default 20)")
    e.add_argument("--holdout-start", type=_nonneg_int, default=1000,
                   help="first held-out seed (default 1000)")
    e.add_argument("--duration", type=_finite, default=10.0, help="seconds per run (default 10)")
    e.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None,
                   help="reference trajectory (default: the default sinusoid)")
    e.add_argument("--t-start", type=_finite, default=0.0,
                   help="leave t < T out of the metrics (default 0)")
    o = p.add_argument_group("objective")
    o.add_argument("--weight", type=_finite, default=1.0,
                   help="w, the weight of chattering in J = T + w C (default 1)")
    o.add_argument("--aggregate", choices=("mean", "cvar"), default="mean",
                   help="over worlds: mean, or CVaR of the worst --cvar-alpha (default mean)")
    o.add_argument("--cvar-alpha", type=_finite, default=0.25,
                   help="fraction of worst worlds for --aggregate cvar (default 0.25)")
    o.add_argument("--penalty", type=_finite, default=1000.0,
                   help="every objective value of a trial with a diverged world (default 1000)")
    r = p.add_argument_group("robustness and output")
    r.add_argument("--heartbeat", type=_positive_int, default=10,
                   help="seconds between heartbeats of running trials; a trial silent for 3x "
                        "that is failed and retried (default 10)")
    r.add_argument("--max-retry", type=_nonneg_int, default=3,
                   help="retries of a trial whose worker died (default 3)")
    r.add_argument("--no-report", action="store_true",
                   help="only run the study: no tables, figures or gains file")
    r.add_argument("--no-figures", action="store_true", help="tables and gains, no PNGs")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def settings_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~tuning.study.StudySettings` of parsed options (``ValueError`` if bad)."""
    from .objective import Ensemble, ObjectiveConfig
    from .space import builtin_space, load_space
    from .study import StudySettings

    if args.space is not None:
        space = load_space(args.space, controller=args.controller)
    else:
        space = builtin_space(args.controller or "ncsmc")
    ens = Ensemble(scenarios=tuple(args.scenarios), n_seeds=args.seeds,
                   seed_start=args.seed_start, holdout_seeds=args.holdout_seeds,
                   holdout_start=args.holdout_start, duration=args.duration,
                   trajectory=args.trajectory, t_start=args.t_start)
    obj = ObjectiveConfig(kind=args.objective, weight=args.weight, aggregate=args.aggregate,
                          cvar_alpha=args.cvar_alpha, penalty=args.penalty)
    return StudySettings(space=space, ensemble=ens, objective=obj)


def _run(args: argparse.Namespace) -> int:
    import optuna
    from tqdm.auto import tqdm

    from twolink_gym.files import ensure_dir

    from .heartbeat import Heartbeat
    from .report import write_report
    from .storage import open_storage, resolve_storage
    from .study import make_sampler, open_study, run_worker, study_counts
    from .workers import (
        WorkerSpec,
        sampler_seed,
        start_workers,
        threads_per_worker,
        wait_workers,
    )

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
    settings = settings_from_args(args)
    out = ensure_dir(args.out, "--out")
    spec = resolve_storage(args.storage, out)
    name = args.study_name or f"{settings.controller}-{settings.objective.kind}"
    storage = open_storage(spec, heartbeat=args.heartbeat, max_retry=args.max_retry)
    study, objective = open_study(storage, name, settings)
    before = study_counts(study)
    study.sampler = make_sampler(args.sampler,
                                 sampler_seed(args.seed, 0, len(study.get_trials(
                                     deepcopy=False))), settings.objective, args.batch)
    verb = "resuming" if before["complete"] else "new"
    print(f"{verb} study {name!r} in {spec.display}: {before['complete']} of {args.trials} "
          f"trials finished; {settings.controller}, {settings.objective.kind}-objective, "
          f"{len(objective.worlds)} worlds", file=sys.stderr)
    print(f"watch it live: optuna-dashboard {spec.display}", file=sys.stderr)
    threads = threads_per_worker(args.workers)
    procs = []
    if args.workers > 1:
        import numba

        numba.set_num_threads(min(threads, numba.config.NUMBA_NUM_THREADS))
        wdir = out / "workers"
        wdir.mkdir(exist_ok=True)
        wspec = WorkerSpec(storage_url=spec.url, storage_journal=spec.journal, study_name=name,
                           settings=settings.to_dict(), trials=args.trials, batch=args.batch,
                           seed=args.seed, sampler=args.sampler, heartbeat=args.heartbeat,
                           max_retry=args.max_retry, threads=threads)
        procs = start_workers(wspec.save(wdir / "spec.json"), args.workers, wdir)
    bar = tqdm(total=args.trials, initial=min(before["complete"], args.trials), unit="trial",
               desc=name, disable=args.no_progress, file=sys.stderr)

    def on_batch(n: int) -> None:
        bar.update(min(n, args.trials) - bar.n)

    try:
        hb = Heartbeat(storage, args.heartbeat, max_retry=args.max_retry)
        timing = run_worker(study, objective, settings.space, args.trials, heartbeat=hb,
                            batch=args.batch, on_batch=on_batch)
    finally:
        bar.close()
        codes = wait_workers(procs) if procs else []
    failed_workers = [i + 1 for i, c in enumerate(codes) if c != 0]
    if failed_workers:
        print(f"warning: worker(s) {failed_workers} exited with an error; see "
              f"{out / 'workers'}/worker_<i>.log", file=sys.stderr)
    after = study_counts(study)
    t = timing.as_dict()
    new = after["complete"] - before["complete"]
    print(f"study {name!r}: {after['complete']} trials finished ({new} new, "
          f"{timing.told} by this process, in {t['total_s']:.1f} s = simulation "
          f"{t['simulation_s']:.1f} + sampler {t['sampler_s']:.1f} + storage "
          f"{t['storage_s']:.1f} + waiting {t['waiting_s']:.1f})", file=sys.stderr)
    if after["errors"]:
        print(f"warning: {after['errors']} trial(s) of the study failed with an error in the "
              "simulation or a NaN score; no value of theirs was told to the sampler (reasons: "
              f"user attribute tuning:fail_reason, column fail_reason of {out / 'trials.csv'})",
              file=sys.stderr)
    if not args.no_report:
        write_report(study, settings, out, storage=spec.display, figures=not args.no_figures,
                     extra={"timing_this_process": t, "workers": args.workers})
    return 1 if failed_workers else 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of ``twolink tune``: returns the exit code (2 for bad options)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a bad option (2, message printed)
        return exc.code if isinstance(exc.code, int) else 2
    from .study import TrialsFailing

    try:
        return _run(args)
    except ValueError as exc:
        print(f"twolink tune: error: {_one_line(exc)}", file=sys.stderr)
        return 2
    except TrialsFailing as exc:
        print(f"twolink tune: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    """The message on one line (TOML and driver errors can span several)."""
    return " ".join(str(exc).split())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
