"""``twolink train`` and ``twolink evaluate``: the :class:`~twolink_gym.commands.Command`
objects of the entry points ``agents.cli:TRAIN`` and ``agents.cli:EVALUATE``.

Each parses its flags and calls the library (:func:`agents.train`, :func:`agents.evaluate`,
in :mod:`agents.api`); errors go through :func:`twolink_gym.commands.run_command`: exit code 2
and one line on stderr for bad flags, values or files (after argparse's usage line for
argparse's own errors and for flags that do not go together), 1 when an evaluated policy
diverged, 130 when interrupted. ``twolink train --resume OUT`` continues the killed run in OUT
from its newest complete checkpoint (:mod:`agents.checkpoints`).

This module imports neither torch nor stable-baselines3 (``twolink --help`` works without
them; :mod:`agents.api` loads none of them either): the commands import them when they run.
"""

from __future__ import annotations

import argparse
from typing import Any

from twolink_gym.commands import Command, UsageError, new_parser, run_command
from twolink_gym.validation import int_arg

from .api import evaluate, evaluate_shifts, train
from .config import ALGOS, ENV_IDS, parse_seeds
from .seeds import train_seeds

__all__ = ["EVALUATE", "TRAIN", "build_evaluate_parser", "build_train_parser",
           "evaluate_main", "train_main"]

RL_MODULES = ("torch", "stable_baselines3", "tqdm", "rich", "tensorboard", "rliable")
"""The top-level modules of the ``rl`` extra the two commands need."""


# --- twolink train ----------------------------------------------------------------------------


def build_train_parser() -> argparse.ArgumentParser:
    """The flags of ``twolink train``."""
    p = new_parser("train", (
        "Train a stable-baselines3 agent on a twolink env (native vector env through the SB3 "
        "adapter), with validation on held-out worlds and model selection."))
    p.add_argument("--env", choices=sorted(ENV_IDS),
                   help="residual (torque added to NCSMC), gains (NCSMC's gains), torque "
                        "(default: the --config's, else residual)")
    p.add_argument("--algo", choices=ALGOS, help="default: the --config's, else sac")
    p.add_argument("--config", help="a config TOML (default: agents/configs/<algo>_<env>.toml)")
    p.add_argument("--steps", type=int_arg(1),
                   help="env steps in all (default: the config's)")
    p.add_argument("--seed", type=int_arg(0),
                   help="the one seed of the run (default: the config's)")
    p.add_argument("--seeds", metavar="SEEDS",
                   help="train one run per seed, e.g. 0-4 or 0,3,7, each in OUT/seed_<S>, and "
                        "write OUT/seeds.json with the median seed (instead of --seed)")
    p.add_argument("--jobs", type=int_arg(1),
                   help="with --seeds: runs at a time, as separate processes (default 1: one "
                        "after the other in this process)")
    p.add_argument("--n-envs", type=int_arg(1),
                   help="arms of the vector env (default: the config's)")
    p.add_argument("--out", help="output folder (default: runs/<algo>_<env>_seed<S>)")
    p.add_argument("--resume", metavar="OUT",
                   help="continue the run in folder OUT (its --out) from its newest complete "
                        "checkpoint to its train.steps, with its config.toml; only "
                        "--no-progress and --verbose go with it")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="TABLE.KEY=VALUE",
                   help="override a config entry, the value in TOML syntax (repeatable), e.g. "
                        "--set model.gamma=0.98 --set env_kwargs.residual_scale=3.0")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--verbose", type=int, default=0, choices=(0, 1, 2), help="SB3 verbosity")
    return p


def _train(args: argparse.Namespace) -> int:
    """Run ``twolink train`` on parsed flags; print the run's summary."""
    command = args.command_line
    progress = False if args.no_progress else None
    if args.jobs is not None and args.seeds is None:
        raise UsageError("--jobs goes with --seeds")
    if args.seeds is not None:
        return _train_seeds(args, progress)
    if args.resume is not None:
        given = [f"--{k.replace('_', '-')}" for k in ("env", "algo", "config", "steps", "seed",
                                                      "n_envs", "out")
                 if getattr(args, k) is not None] + (["--set"] if args.overrides else [])
        if given:
            raise UsageError(f"--resume continues a run with its own config.toml; it does "
                             f"not take {', '.join(given)}")
        run = train(out=args.resume, resume=True, progress=progress, verbose=args.verbose,
                    command=command)
    else:
        run = train(args.config, algo=args.algo, env=args.env, steps=args.steps,
                    seed=args.seed, n_envs=args.n_envs, out=args.out,
                    overrides=args.overrides, progress=progress, verbose=args.verbose,
                    command=command)
    _print_run(run)
    return 0


def _train_seeds(args: argparse.Namespace, progress: bool | None) -> int:
    """``twolink train --seeds``: one run per seed (:func:`agents.seeds.train_seeds`)."""
    for flag, value in (("--seed", args.seed), ("--resume", args.resume)):
        if value is not None:
            raise UsageError(f"--seeds does not go with {flag}")
    seeds = parse_seeds(args.seeds, "--seeds")
    out = args.out or f"runs/{args.algo or 'sac'}_{args.env or 'residual'}_seeds{args.seeds}"
    multi = train_seeds(seeds, out, jobs=args.jobs or 1, config=args.config, algo=args.algo,
                        env=args.env, steps=args.steps, n_envs=args.n_envs,
                        overrides=args.overrides, progress=progress, verbose=args.verbose,
                        command=args.command_line)
    print(f"trained {len(multi.runs)} seeds in {multi.wall_s / 60:.1f} min "
          f"({multi.jobs} at a time)")
    for r in multi.runs:
        kept = r.summary.get("kept") or {}
        ref = r.summary["baseline_validation"]
        tv = kept.get("val_tv_rate", ref["tv_rate"])
        print(f"  seed {r.seed}: kept step {kept.get('timesteps', 0)}, validation mean "
              f"rms_error {r.score:.4g} rad ({100 * (r.score / ref['rms_error'] - 1):+.1f} %), "
              f"tv_rate {tv:.4g} N m/s ({100 * (tv / ref['tv_rate'] - 1):+.1f} %), "
              f"{r.wall_s / 60:.1f} min")
    med = multi.run(multi.median)
    print(f"median seed (validation score, {med.selection} rule): {multi.median} -> "
          f"{med.best}; wrote {multi.path}")
    return 0


def _print_run(run: Any) -> None:
    """The four lines ``twolink train`` prints about a finished :class:`~agents.TrainRun`."""
    best, ref = run.kept_row, run.baseline
    cfg = run.config
    print(f"trained {cfg.algo.upper()} on {cfg.env_id} for {run.rows[-1]['timesteps']} env "
          f"steps in {run.wall_s / 60:.1f} min (validation {run.eval_s:.0f} s)")
    print(f"validation baseline ({ref['name']}): mean rms_error {ref['rms_error']:.4g} rad, "
          f"mean tv_rate {ref['tv_rate']:.4g} N m/s")
    if best:
        print(f"kept model (step {best['timesteps']}): mean rms_error {best['val_rms_error']:.4g}"
              f" rad ({100 * (best['val_rms_error'] / ref['rms_error'] - 1):+.1f} %), mean "
              f"tv_rate {best['val_tv_rate']:.4g} N m/s "
              f"({100 * (best['val_tv_rate'] / ref['tv_rate'] - 1):+.1f} %)")
    print(f"wrote {run.best}.zip (+ .json), {run.final}.zip, {run.curve}, {run.figure}, "
          f"{run.out / 'tb'}")


# --- twolink evaluate -------------------------------------------------------------------------


def build_evaluate_parser() -> argparse.ArgumentParser:
    """The flags of ``twolink evaluate``."""
    p = new_parser("evaluate", (
        "Evaluate trained agents and baseline controllers on held-out worlds, beside NCSMC "
        "with the paper's gains: tables (Markdown, CSV, JSON) and a figure."))
    p.add_argument("--model", action="append", default=[], metavar="PATH",
                   help="a trained agent: NAME.zip with NAME.json beside it (loading it runs "
                        "pickled code: trusted files only), or a portable agent of twolink "
                        "export (DIR/agent.safetensors or DIR: no pickle); 'shipped' and "
                        "'shipped-portable' are the residual agent shipped with the package. "
                        "Repeatable")
    p.add_argument("--baseline", action="append", default=[], metavar="NAME[=GAINS]",
                   help="a baseline controller: ncsmc, nsmc, smc, pd (or blsmc, sta), with its "
                        "default gains or NAME=FILE for a gains file. Repeatable")
    p.add_argument("--gains", help="a gains file (JSON/TOML, e.g. written by twolink tune) for "
                                   "a single --baseline")
    p.add_argument("--scenario", help="scenario of the worlds (default: the model's; without "
                                      "a model: paper)")
    p.add_argument("--seeds", default="100-109",
                   help="held-out worlds: a range '100-109' or a list '1,5,9'; each is one "
                        "episode's scenario_seed (default: 100-109)")
    p.add_argument("--decision-period", type=int, default=8,
                   help="without --model: control steps per env step of the baseline's env "
                        "(sets the env return's scale; default 8)")
    p.add_argument("--duration", type=float, help="episode length [s] (default: the model's, "
                                                  "else 10)")
    p.add_argument("--out", default="evaluation", help="output folder (default: evaluation)")
    p.add_argument("--json", help="also write the summary JSON (name, mean rms_error and "
                                  "tv_rate per joint of each policy) here")
    p.add_argument("--figure-seed", type=int, help="the episode in the figure (default: the "
                                                   "first seed)")
    p.add_argument("--no-figure", action="store_true", help="no figure")
    p.add_argument("--allow-training-worlds", action="store_true",
                   help="evaluate even on worlds the agent was trained or validated on")
    p.add_argument("--shift", nargs="?", const="all", metavar="NAMES",
                   help="also evaluate off the training distribution: on --shift-base and on "
                        "each of its shifts (all, or a comma list of coulomb_0.2, coulomb_3, "
                        "payload_0.5, disturbance_x2, sensor_2.5ms, tustin), each into "
                        "OUT/<shift>/, with the table OUT/shifts.md")
    p.add_argument("--shift-base", default="uncertain",
                   help="the scenario the shifts change (default: uncertain)")
    return p


def _evaluate(args: argparse.Namespace) -> int:
    """Run ``twolink evaluate`` on parsed flags; print the summary table and the files."""
    if not args.model and not args.baseline:
        raise UsageError("give --model PATH and/or --baseline NAME")
    if args.shift is not None:
        return _evaluate_shifts(args)
    report = evaluate(args.model, args.baseline, gains=args.gains or None,
                      scenario=args.scenario, seeds=args.seeds, duration=args.duration,
                      decision_period=args.decision_period, out=args.out,
                      summary_json=args.json or None, figure=not args.no_figure,
                      figure_seed=args.figure_seed,
                      allow_training_worlds=args.allow_training_worlds,
                      command=args.command_line)
    print(report.table)
    print(report.interval_table)
    print("wrote " + ", ".join(str(p) for k, p in report.paths.items() if k != "json")
          + (f", {args.json}" if args.json else ""))
    return 1 if report.diverged else 0


def _evaluate_shifts(args: argparse.Namespace) -> int:
    """``twolink evaluate --shift``: the base scenario and its shifts."""
    if args.scenario is not None:
        raise UsageError("--scenario does not go with --shift (use --shift-base)")
    if args.json is not None:
        raise UsageError("--json does not go with --shift (each family writes its "
                         "results.json; the table is OUT/shifts.csv)")
    names = None if args.shift == "all" else [n.strip() for n in args.shift.split(",")
                                               if n.strip()]
    rep = evaluate_shifts(args.model, args.baseline, shifts=names, base=args.shift_base,
                          out=args.out, figure=not args.no_figure, gains=args.gains or None,
                          seeds=args.seeds, duration=args.duration,
                          decision_period=args.decision_period,
                          figure_seed=args.figure_seed,
                          allow_training_worlds=args.allow_training_worlds,
                          command=args.command_line)
    print(rep.table)
    print("wrote " + ", ".join(str(p) for p in rep.paths.values()) + f" and {len(rep.reports)} "
          f"folders in {args.out}")
    return 1 if rep.diverged else 0


# --- the commands -----------------------------------------------------------------------------


TRAIN = Command(
    name="train", summary="train an SB3 agent (residual, gains, torque) with validation",
    build_parser=build_train_parser, run=_train, extra="rl", requires=RL_MODULES)
"""``twolink train``."""

EVALUATE = Command(
    name="evaluate", summary="evaluate agents and baseline controllers on held-out worlds",
    build_parser=build_evaluate_parser, run=_evaluate, extra="rl",
    requires=RL_MODULES)
"""``twolink evaluate``."""


def train_main(argv: list[str] | None = None) -> int:
    """``twolink train ...``; returns the exit code."""
    return run_command(TRAIN, argv)


def evaluate_main(argv: list[str] | None = None) -> int:
    """``twolink evaluate ...``; returns the exit code."""
    return run_command(EVALUATE, argv)
