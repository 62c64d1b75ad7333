"""Every controller tuned the same way, then compared tuned against tuned on held-out worlds.

:func:`compare` (or ``python -m tuning.compare --out docs/tuning``) runs, one after the other
(each resumes if its study exists; every study uses the default ensemble and objective unless
told otherwise: keyword arguments of :func:`compare`, or ``twolink tune`` flags after ``--``):

1. the study of every controller C (default: ncsmc, nsmc, smc, blsmc, sta, pd), as
   ``twolink tune --controller C --trials N --out OUT/C`` would;
2. the multi-objective NCSMC study (the Pareto front), as
   ``twolink tune --objective multi --trials N --out OUT/ncsmc_multi`` would;

and then writes ``OUT/tuned_vs_tuned.md`` / ``.csv`` / ``.json``: the chosen gains of every
controller, and the paper's NCSMC gains, scored on the same in-study and held-out worlds; and
``OUT/README.md``, an index whose every number is read from those files. The files record
the ``twolink tune`` command of each study. :func:`compare` runs each study with
:func:`tuning.tune`; the command line runs exactly the recorded commands (its flags after
``--`` are ``twolink tune`` flags, passed on as written).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from twolink_gym import CONTROLLERS as CTRL
from twolink_gym import Gains, GainSet
from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, ensure_dir, read_settings
from twolink_gym.validation import check_int, int_arg

from . import cli as tune_cli
from .api import TuneResult, stderr_log, tune
from .objective import REFERENCE, Ensemble, ObjectiveConfig
from .report import Row, controller_label, rescore, rows_csv, score_table
from .space import builtin_space
from .study import StudySettings

__all__ = ["CONTROLLERS", "CompareResult", "compare_controllers", "main"]

CONTROLLERS = ("ncsmc", "nsmc", "smc", "blsmc", "sta", "pd")


@dataclass(frozen=True)
class CompareResult:
    """What :func:`compare` wrote: the ``rows`` of the tuned-against-tuned table (the paper's
    NCSMC gains, then each controller's chosen gains, in-study and held-out scores), its
    ``markdown``, the ``commands`` of the studies, the ``files`` written into ``out``, and
    ``studies``: folder name -> :class:`tuning.TuneResult` of each study it ran."""

    out: Path
    rows: list[Row]
    markdown: str
    commands: tuple[str, ...]
    files: tuple[Path, ...]
    studies: dict[str, TuneResult] = field(default_factory=dict)


@dataclass(frozen=True)
class _Plan:
    """One study: its folder under ``out``, controller, objective kind and the arguments of
    the equivalent ``twolink tune`` command."""

    folder: str
    controller: str
    kind: str
    argv: tuple[str, ...]

    @property
    def command(self) -> str:
        return "twolink tune " + " ".join(self.argv)


def _plans(out: Path, trials: int, controllers: Sequence[str], multi: bool,
           extra: Sequence[str]) -> list[_Plan]:
    plans = [_Plan(c, c, "single", ("--controller", c, "--trials", str(trials), "--out",
                                    str(out / c), *extra)) for c in controllers]
    if multi:
        plans.append(_Plan("ncsmc_multi", "ncsmc", "multi",
                           ("--objective", "multi", "--trials", str(trials), "--out",
                            str(out / "ncsmc_multi"), *extra)))
    return plans


def _num(x: float) -> str:
    text = repr(float(x))
    return text[:-2] if text.endswith(".0") else text


def _flags(ensemble: Ensemble, objective: ObjectiveConfig, options: dict[str, Any]
           ) -> list[str]:
    """The ``twolink tune`` flags of the settings and options that are not the defaults."""
    flags: list[str] = []
    e0, o0 = Ensemble(), ObjectiveConfig()
    if ensemble.scenarios != e0.scenarios:
        flags += ["--scenarios", *ensemble.scenarios]
    for attr, flag in (("n_seeds", "--seeds"), ("seed_start", "--seed-start"),
                       ("holdout_seeds", "--holdout-seeds"), ("holdout_start", "--holdout-start"),
                       ("duration", "--duration"), ("trajectory", "--trajectory"),
                       ("t_start", "--t-start")):
        v = getattr(ensemble, attr)
        if v != getattr(e0, attr):
            flags += [flag, _num(v) if isinstance(v, float) else str(v)]
    for attr, flag in (("weight", "--weight"), ("aggregate", "--aggregate"),
                       ("cvar_alpha", "--cvar-alpha"), ("penalty", "--penalty")):
        v = getattr(objective, attr)
        if v != getattr(o0, attr):
            flags += [flag, _num(v) if isinstance(v, float) else str(v)]
    defaults = {"workers": 1, "seed": 0, "batch": 10, "sampler": "tpe", "heartbeat": 10,
                "max_retry": 3}
    for name, default in defaults.items():
        if options[name] != default:
            flags += ["--" + name.replace("_", "-"), str(options[name])]
    if not options["figures"]:
        flags.append("--no-figures")
    return flags


def _run_all(out: Path, plans: list[_Plan], run: Callable[[_Plan], int],
             log: Callable[[str], None]) -> int:
    """Run the plans in order, each announced by its command; the first non-zero exit code
    (0 when every study went through)."""
    for plan in plans:
        log(f"\n=== {plan.command}")
        code = run(plan)
        if code != 0:
            return code
    return 0


def compare_controllers(out: str | Path = "docs/tuning", *, trials: int = 200,
            controllers: Sequence[str] = CONTROLLERS, multi: bool = True,
            ensemble: Ensemble | None = None, objective: ObjectiveConfig | None = None,
            workers: int = 1, seed: int = 0, batch: int = 10, sampler: str = "tpe",
            heartbeat: int = 10, max_retry: int = 3, figures: bool = True,
            progress: bool = False, log: Callable[[str], None] | None = None
            ) -> CompareResult:
    """Tune every controller of ``controllers`` (and, ``multi``, the multi-objective NCSMC
    study) with :func:`tuning.tune` into ``out/<controller>`` (``out/ncsmc_multi``), then write
    the tuned-against-tuned tables and the index into ``out`` (module doc).

    ``trials`` per study; ``ensemble`` and ``objective`` (defaults: :class:`tuning.Ensemble`,
    :class:`tuning.ObjectiveConfig`; the objective's kind is set per study) and the other
    options are :func:`tuning.tune`'s, the same for every study. ``log``: the status lines
    (default: stderr). Raises ``ValueError`` for bad options or a study that chose no gains,
    :class:`tuning.study.TrialsFailing` when a study's trials keep failing. Example::

        from tuning import Ensemble, compare_controllers
        r = compare_controllers("cmp", trials=50, controllers=("ncsmc", "pd"), multi=False,
                    ensemble=Ensemble(n_seeds=4))
        print(r.markdown)
    """
    say = log if log is not None else stderr_log
    trials = check_int("trials", trials, low=1)
    controllers = _check_controllers(controllers)
    ensemble = Ensemble() if ensemble is None else ensemble
    objective = ObjectiveConfig() if objective is None else objective
    options: dict[str, Any] = {"workers": workers, "seed": seed, "batch": batch,
                               "sampler": sampler, "heartbeat": heartbeat,
                               "max_retry": max_retry, "figures": figures}
    out_dir = ensure_dir(out, "out")
    plans = _plans(out_dir, trials, controllers, multi, _flags(ensemble, objective, options))
    studies: dict[str, TuneResult] = {}

    def run(plan: _Plan) -> int:
        settings = StudySettings(space=builtin_space(plan.controller), ensemble=ensemble,
                                 objective=dataclasses.replace(objective, kind=plan.kind))
        studies[plan.folder] = tune(settings, trials=trials, out=out_dir / plan.folder,
                                    progress=progress, log=say, **options)
        return 1 if studies[plan.folder].failed_workers else 0

    code = _run_all(out_dir, plans, run, say)
    if code != 0:
        raise ValueError(f"{out_dir / plans[len(studies) - 1].folder}: a worker process of the "
                         "study failed (see its workers/ folder); the comparison needs every "
                         "study finished")
    result = _tabulate(out_dir, controllers, [p.command for p in plans])
    return dataclasses.replace(result, studies=studies)


def _check_controllers(controllers: Sequence[str]) -> list[str]:
    if isinstance(controllers, str) or not controllers or \
            any(c not in CONTROLLERS for c in controllers):
        raise InputError(f"controllers must be a non-empty list of {list(CONTROLLERS)}, got "
                         f"{controllers!r}")
    return list(controllers)


def _chosen(out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    path = out / "summary.json"
    data = read_settings(path, "summary", formats=("json",))
    try:
        row = next((r for r in data["rows"] if r["trial"] == data["chosen_trial"]), None)
        data["settings"]  # noqa: B018 - checked here, read by the callers
    except (KeyError, TypeError) as exc:
        raise InputError(f"summary {str(path)!r} was not written by twolink tune (missing "
                         f"{exc})") from None
    if row is None:
        raise ValueError(f"{out}: the study chose no gains (every trial diverged?)")
    return data, row


def main(argv: list[str] | None = None) -> int:
    """``python -m tuning.compare [--out DIR] [--trials N] [--controllers C ...] [--no-multi]
    [-- TUNE FLAGS]``: runs each study's ``twolink tune`` command (:func:`tuning.cli.main`),
    then writes the tables and prints them; the exit code (2 for bad options, a study's own
    code when it did not go through)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(prog="python -m tuning.compare",
                                description=__doc__.split("\n")[0])
    p.add_argument("--out", default="docs/tuning", help="output folder (default docs/tuning)")
    p.add_argument("--trials", type=int_arg(1), default=200,
                   help="trials per study (default 200)")
    p.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    p.add_argument("--no-multi", action="store_true", help="skip the multi-objective study")
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    try:
        out = ensure_dir(args.out, "--out")
        plans = _plans(Path(args.out), args.trials, args.controllers, not args.no_multi, extra)
        # tune_cli.main looked up at each call: a test stands in for it
        code = _run_all(out, plans, lambda plan: tune_cli.main(list(plan.argv)),
                        lambda line: print(line, file=sys.stderr))
        if code != 0:
            return code
        result = _tabulate(Path(args.out), args.controllers, [p.command for p in plans])
    except ValueError as exc:
        print(f"tuning.compare: error: {exc}", file=sys.stderr)
        return 2
    print(result.markdown)
    return 0


def _tabulate(out: Path, controllers: list[str], commands: list[str]) -> CompareResult:
    """Re-score every study's chosen gains on the same worlds; write the tables and the
    index."""
    first, _ = _chosen(out / controllers[0])
    settings = StudySettings.from_dict(first["settings"])
    entries: list[tuple[str, str, GainSet, int | None]] = [
        ("NCSMC, paper's gains", REFERENCE[0], Gains(), None)]
    for c in controllers:
        data, row = _chosen(out / c)
        s = StudySettings.from_dict(data["settings"])
        if s.ensemble != settings.ensemble or s.objective != settings.objective:
            raise InputError(f"{out / c}: its study used another ensemble or objective than "
                             f"{out / controllers[0]}; they cannot be compared")
        gtype = CTRL[c].gains_type
        assert gtype is not None
        entries.append((f"{controller_label(c)}, tuned", c, gtype.from_dict(row["gains"]),
                        row["trial"]))
    rows = rescore(settings, None, entries)  # references recomputed: the same worlds
    scen = list(settings.ensemble.scenarios)
    md = ["# Tuned against tuned", "",
          "Every controller tuned by the same default study (200 trials, same worlds, same "
          f"cost J = T + {settings.objective.weight:g} C normalised by the paper's NCSMC on "
          "each world), then re-scored here on the same worlds and on held-out ones. Made by "
          "`python -m tuning.compare --out docs/tuning`, which ran:", "",
          *[f"    {c}" for c in commands], "",
          "## In-study worlds", "", score_table(rows, "study", scen, settings), "",
          "## Held-out worlds (seeds never used in the studies)", "",
          score_table(rows, "holdout", scen, settings), ""]
    md += ["Chosen gains:", ""]
    for r in rows[1:]:
        md.append(f"- {r.label} (trial {r.trial}): `{json.dumps(r.gains.to_dict())}`")
    md.append("")
    text = "\n".join(md)
    files = [atomic_write_text(out / "tuned_vs_tuned.md", text)]
    files.append(out / "tuned_vs_tuned.csv")
    rows_csv(rows, scen, files[-1])
    files.append(atomic_write_text(out / "tuned_vs_tuned.json", json.dumps({
        "commands": commands, "settings": settings.to_dict(),
        "rows": [{"label": r.label, "controller": r.controller, "trial": r.trial,
                  "gains": r.gains.to_dict(), "study": r.study.summary(),
                  "holdout": r.holdout.summary()} for r in rows]}, indent=1) + "\n"))
    files.append(atomic_write_text(out / "README.md",
                                   _index(out, controllers, commands, rows, scen)))
    return CompareResult(out=out, rows=rows, markdown=text, commands=tuple(commands),
                         files=tuple(files))


def _index(out: Path, controllers: list[str], commands: list[str], rows: list[Any],
           scen: list[str]) -> str:
    """docs/tuning/README.md: the default NCSMC study on held-out worlds, the Pareto front,
    the tuned-against-tuned table; numbers from the studies' summary.json files."""
    lines = ["# Tuning results", "",
             "Everything here is made by `python -m tuning.compare --out docs/tuning` (about "
             "5 minutes on 2 cores), which ran these commands one after the other:", "",
             *[f"    {c}" for c in commands], ""]
    if (out / "ncsmc" / "summary.json").exists():
        data, chosen = _chosen(out / "ncsmc")
        paper = data["rows"][0]
        hold = _holdout_worlds(data)
        lines += ["## The default NCSMC study", "",
                  "`twolink tune --trials 200 --out docs/tuning/ncsmc`: the paper's NCSMC gains "
                  f"against the chosen trial {chosen['trial']}, re-scored on held-out worlds "
                  "(means over the worlds and both joints; "
                  + ", ".join(f"`{s}`: {v}" for s, v in hold.items()) + "):", "",
                  "| NCSMC gains | " + " | ".join(f"{s}: rms_error [rad] | {s}: tv_rate [N·m/s]"
                                                   for s in scen) + " |",
                  "|---|" + "---:|" * (2 * len(scen))]
        for label, r in (("paper's (k1 = 580, k2 = 50, Kr = 30, mu1 = mu2 = 40)", paper),
                         (f"tuned, trial {chosen['trial']}", chosen)):
            cells = []
            for s in scen:
                m = r["holdout"]["scenarios"][s]
                cells += [f"{m['rms_error']:.4f}", f"{m['tv_rate']:.1f}"]
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
        verdict = data["beats_paper_ncsmc"]["holdout"]
        lines += ["", "Lower mean rms_error *and* lower mean tv_rate on the held-out worlds: "
                  + ", ".join(f"{s}: {'yes' if v else 'no'}" for s, v in verdict.items())
                  + f". Tuned gains: `{json.dumps(chosen['gains'])}` "
                  "([best_gains.json](ncsmc/best_gains.json), "
                  "`twolink reproduce --gains docs/tuning/ncsmc/best_gains.json` shows them "
                  "beside the paper's). Full tables: [ncsmc/summary.md](ncsmc/summary.md); "
                  "[optimisation history](ncsmc/history.png), "
                  "[parameter importances](ncsmc/importances.png).", ""]
    if (out / "ncsmc_multi" / "summary.json").exists():
        data, chosen = _chosen(out / "ncsmc_multi")
        n = sum(1 for r in data["rows"] if r["trial"] is not None)
        lines += ["## Multi-objective NCSMC: the Pareto front", "",
                  "![Pareto front](ncsmc_multi/pareto_front.png)", "",
                  f"`twolink tune --objective multi --trials 200 --out docs/tuning/ncsmc_multi`:"
                  f" {n} Pareto-optimal trials (tracking T, chattering C relative to the "
                  "paper's NCSMC, which sits at (1, 1)); each is re-scored on the held-out "
                  "worlds in [ncsmc_multi/summary.md](ncsmc_multi/summary.md) and has its "
                  "gains file in `ncsmc_multi/pareto/`. The chosen one (least T + C) is trial "
                  f"{chosen['trial']}: held-out T = {chosen['holdout']['tracking']:.3f}, "
                  f"C = {chosen['holdout']['chattering']:.3f}.", ""]
    lines += ["## Tuned against tuned (held-out worlds)", "",
              "Each controller's chosen gains from its own 200-trial study, same worlds and "
              "cost; the in-study table and the gains are in "
              "[tuned_vs_tuned.md](tuned_vs_tuned.md).", "",
              "| controller | trial | cost J | tracking T | chattering C | "
              + " | ".join(f"{s}: rms_error [rad] | {s}: tv_rate [N·m/s]" for s in scen)
              + " |", "|---|---|" + "---:|" * (3 + 2 * len(scen))]
    for r in rows:
        h = r.holdout
        cells = [r.label, "" if r.trial is None else str(r.trial), f"{h.cost:.3f}",
                 f"{h.tracking:.3f}", f"{h.chattering:.3f}"]
        for s in scen:
            m = h.scenario_means[s]
            cells += [f"{m['rms_error']:.4f}", f"{m['tv_rate']:.1f}"]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Per-controller studies: "
              + ", ".join(f"[{controller_label(c)}]({c}/summary.md)" for c in controllers)
              + ".", ""]
    return "\n".join(lines)


def _holdout_worlds(data: dict[str, Any]) -> dict[str, str]:
    """Scenario -> a description of its held-out worlds, from a summary.json."""
    ens = StudySettings.from_dict(data["settings"]).ensemble
    out = {}
    for s, seeds in ens.groups(holdout=True):
        out[s] = (f"{len(seeds)} seeds {seeds[0]}-{seeds[-1]}" if ens.randomised(s)
                  else "deterministic, the in-study world")
    return out


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
