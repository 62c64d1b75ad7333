"""``twolink tune``: flags -> :class:`tuning.StudySettings` -> :func:`tuning.tune` -> exit code.

Run it again with the same options to resume the same study: ``--trials N`` is the number of
finished trials the study should have in all. The error path is
:func:`twolink_gym.commands.run_command`'s: bad options (flags, files, storages, an ``--out``
that cannot be created, a rerun with other settings) exit with code 2 and one line on stderr;
a study whose trials keep failing (:class:`tuning.study.TrialsFailing`) exits with 1, as does
a run where one of the ``--workers`` processes failed.

This module imports neither optuna nor tqdm at import time: ``twolink --help`` loads it. So
:mod:`tuning.study` and :mod:`tuning.api`, which import optuna, are imported inside the
functions that need them.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from typing import TYPE_CHECKING, Any

from twolink_gym import SCENARIO_NAMES, TRAJECTORIES
from twolink_gym.commands import Command, new_parser, run_command
from twolink_gym.validation import int_arg

from .objective import Ensemble, ObjectiveConfig
from .space import BUILTIN_SPACES, builtin_space, load_space

if TYPE_CHECKING:
    from .study import StudySettings

__all__ = ["COMMAND", "build_parser", "main", "settings_from_args", "tune_options"]

DESCRIPTION = "Tune a controller's gains with the controller in the loop (Optuna)."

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


def _finite(text: str) -> float:
    """An argparse type: a finite number (``must be finite, got 'nan'``); its range is checked
    by the settings it goes into, which name it."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if v != v or v in (float("inf"), float("-inf")):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def build_parser() -> argparse.ArgumentParser:
    """The parser of ``twolink tune``."""
    from .study import SAMPLERS  # noqa: PLC0415  loads optuna: twolink --help must not

    positive, nonneg = int_arg(1), int_arg(0)
    p = new_parser("tune", DESCRIPTION, _EPILOG)
    g = p.add_argument_group("study")
    g.add_argument("--trials", type=positive, default=200,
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
    g.add_argument("--workers", type=positive, default=1,
                   help="worker processes on this machine, sharing its cores (default 1)")
    g.add_argument("--seed", type=nonneg, default=0,
                   help="sampler seed (default 0); give each machine of a shared study its own")
    g.add_argument("--batch", type=positive, default=10,
                   help="trials asked, simulated together, then told (default 10)")
    g.add_argument("--sampler", choices=SAMPLERS, default="tpe",
                   help="tpe (default; multi-objective TPE with --objective multi), random, "
                        "cmaes (single only), nsga2")
    e = p.add_argument_group("ensemble (the worlds every trial is scored on)")
    e.add_argument("--scenarios", nargs="+", default=["paper", "uncertain"],
                   metavar="SCENARIO",
                   help=f"built-in {list(SCENARIO_NAMES)} or .toml files (default paper "
                        "uncertain)")
    e.add_argument("--seeds", type=positive, default=8,
                   help="draws of each randomised scenario (default 8)")
    e.add_argument("--seed-start", type=nonneg, default=0,
                   help="first seed of those draws (default 0)")
    e.add_argument("--holdout-seeds", type=positive, default=20,
                   help="held-out draws for re-scoring the chosen gains (default 20)")
    e.add_argument("--holdout-start", type=nonneg, default=1000,
                   help="first held-out seed (default 1000)")
    e.add_argument("--duration", type=_finite, default=10.0, help="seconds per run (default 10)")
    e.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None,
                   help="reference trajectory (default: the default sinusoid)")
    e.add_argument("--t-start", type=_finite, default=0.0,
                   help="leave t < T out of the metrics, in seconds (default 0)")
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
    r.add_argument("--heartbeat", type=positive, default=10,
                   help="seconds between heartbeats of running trials; a trial silent for 3x "
                        "that is failed and retried (default 10)")
    r.add_argument("--max-retry", type=nonneg, default=3,
                   help="retries of a trial whose worker died (default 3)")
    r.add_argument("--no-report", action="store_true",
                   help="only run the study: no tables, figures or gains file")
    r.add_argument("--no-figures", action="store_true", help="tables and gains, no PNGs")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def settings_from_args(args: argparse.Namespace) -> StudySettings:
    """The :class:`~tuning.study.StudySettings` of parsed options (``ValueError`` if bad)."""
    from .study import StudySettings  # noqa: PLC0415  loads optuna: twolink --help must not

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


def tune_options(args: argparse.Namespace) -> dict[str, Any]:
    """The keyword arguments of :func:`tuning.tune` that parsed options give (all but the
    settings)."""
    return {"trials": args.trials, "out": args.out, "storage": args.storage,
            "study_name": args.study_name, "workers": args.workers, "seed": args.seed,
            "batch": args.batch, "sampler": args.sampler, "heartbeat": args.heartbeat,
            "max_retry": args.max_retry, "report": not args.no_report,
            "figures": not args.no_figures, "progress": not args.no_progress}


def _run(args: argparse.Namespace) -> int:
    """``twolink tune`` on parsed options: 0, or 1 when a worker process failed."""
    import optuna  # noqa: PLC0415  optional: the tuning extra; twolink --help must not load it

    from .api import tune  # noqa: PLC0415  loads optuna: twolink --help must not

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
    warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed")
    result = tune(settings_from_args(args), **tune_options(args))
    if result.report is not None:
        result.report.announce(print)  # the tables on stdout, after the status lines
    return 1 if result.failed_workers else 0


COMMAND = Command("tune", "tune a controller's gains with Optuna, the controller in the loop",
                  build_parser, _run, extra="tuning",
                  requires=("optuna", "cmaes", "psycopg", "tqdm"))
"""``twolink tune`` (the entry point ``tune`` of the group ``twolink.commands``)."""


def main(argv: list[str] | None = None) -> int:
    """``twolink tune`` in-process (tests, notebooks, ``python -m tuning.cli``): the exit code,
    by :func:`twolink_gym.commands.run_command` (2 for bad options, 1 for failing trials or
    workers). Unlike ``twolink tune``, a Ctrl-C is not turned into exit code 130 but raised
    to the caller as KeyboardInterrupt, so that a notebook cell stops."""
    return run_command(COMMAND, argv, catch_interrupt=False)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
