"""Every controller tuned the same way, then compared tuned against tuned on held-out worlds.

``python -m tuning.compare --out docs/tuning`` runs, one after the other (each resumes if its
study exists; every study uses the default ensemble and objective unless options follow
``--``):

1. ``twolink tune --controller C --trials N --out OUT/C`` for every controller C (default:
   ncsmc, nsmc, smc, blsmc, sta, pd);
2. ``twolink tune --objective multi --trials N --out OUT/ncsmc_multi`` (the Pareto front);

and then writes ``OUT/tuned_vs_tuned.md`` / ``.csv`` / ``.json``: the chosen gains of every
controller, and the paper's NCSMC gains, scored on the same in-study and held-out worlds; and
``OUT/README.md``, an index whose every number is read from those files.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_write_text, ensure_dir, read_settings

__all__ = ["main", "CONTROLLERS"]

CONTROLLERS = ("ncsmc", "nsmc", "smc", "blsmc", "sta", "pd")


def _chosen(out: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    path = out / "summary.json"
    data = read_settings(path, "summary", formats=("json",))
    try:
        row = next((r for r in data["rows"] if r["trial"] == data["chosen_trial"]), None)
        data["settings"]  # noqa: B018 - checked here, read by the callers
    except (KeyError, TypeError) as exc:
        raise ValueError(f"summary {str(path)!r} was not written by twolink tune (missing "
                         f"{exc})") from None
    if row is None:
        raise ValueError(f"{out}: the study chose no gains (every trial diverged?)")
    return data, row


def main(argv: list[str] | None = None) -> int:
    """Entry point: returns the exit code (2 for bad options)."""
    from .cli import _positive_int
    from .cli import main as tune_main

    argv = sys.argv[1:] if argv is None else list(argv)
    extra: list[str] = []
    if "--" in argv:
        i = argv.index("--")
        argv, extra = argv[:i], argv[i + 1:]
    p = argparse.ArgumentParser(prog="python -m tuning.compare", description=__doc__.split(
        "\n")[0])
    p.add_argument("--out", default="docs/tuning", help="output folder (default docs/tuning)")
    p.add_argument("--trials", type=_positive_int, default=200,
                   help="trials per study (default 200)")
    p.add_argument("--controllers", nargs="+", choices=CONTROLLERS, default=list(CONTROLLERS))
    p.add_argument("--no-multi", action="store_true", help="skip the multi-objective study")
    try:
        args = p.parse_args(argv)
    except SystemExit as exc:
        return exc.code if isinstance(exc.code, int) else 2
    out = Path(args.out)
    try:
        ensure_dir(out, "--out")
    except ValueError as exc:
        print(f"tuning.compare: error: {exc}", file=sys.stderr)
        return 2
    commands = []
    for c in args.controllers:
        cmd = ["--controller", c, "--trials", str(args.trials), "--out", str(out / c), *extra]
        commands.append("twolink tune " + " ".join(cmd))
        print(f"\n=== {commands[-1]}", file=sys.stderr)
        code = tune_main(cmd)
        if code != 0:
            return code
    if not args.no_multi:
        cmd = ["--objective", "multi", "--trials", str(args.trials), "--out",
               str(out / "ncsmc_multi"), *extra]
        commands.append("twolink tune " + " ".join(cmd))
        print(f"\n=== {commands[-1]}", file=sys.stderr)
        code = tune_main(cmd)
        if code != 0:
            return code
    try:
        return _compare(out, args.controllers, commands)
    except ValueError as exc:
        print(f"tuning.compare: error: {exc}", file=sys.stderr)
        return 2


def _compare(out: Path, controllers: list[str], commands: list[str]) -> int:
    from twolink_gym import CONTROLLERS as CTRL
    from twolink_gym import Gains

    from .objective import REFERENCE
    from .report import LABELS, rescore, rows_csv, score_table
    from .study import StudySettings

    first, _ = _chosen(out / controllers[0])
    settings = StudySettings.from_dict(first["settings"])
    entries = [("NCSMC, paper's gains", REFERENCE[0], Gains(), None)]
    for c in controllers:
        data, row = _chosen(out / c)
        s = StudySettings.from_dict(data["settings"])
        if s.ensemble != settings.ensemble or s.objective != settings.objective:
            raise ValueError(f"{out / c}: its study used another ensemble or objective than "
                             f"{out / controllers[0]}; they cannot be compared")
        gtype = CTRL[c].gains_type
        assert gtype is not None
        entries.append((f"{LABELS[c]}, tuned", c, gtype.from_dict(row["gains"]), row["trial"]))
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
    atomic_write_text(out / "tuned_vs_tuned.md", text)
    rows_csv(rows, scen, out / "tuned_vs_tuned.csv")
    atomic_write_text(out / "tuned_vs_tuned.json", json.dumps({
        "commands": commands, "settings": settings.to_dict(),
        "rows": [{"label": r.label, "controller": r.controller, "trial": r.trial,
                  "gains": r.gains.to_dict(), "study": r.study.summary(),
                  "holdout": r.holdout.summary()} for r in rows]}, indent=1) + "\n")
    atomic_write_text(out / "README.md", _index(out, controllers, commands, rows, scen))
    print(text)
    return 0


def _index(out: Path, controllers: list[str], commands: list[str], rows: list[Any],
           scen: list[str]) -> str:
    """docs/tuning/README.md: the default NCSMC study on held-out worlds, the Pareto front,
    the tuned-against-tuned table; numbers from the studies' summary.json files."""
    from .report import LABELS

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
              + ", ".join(f"[{LABELS[c]}]({c}/summary.md)" for c in controllers) + ".", ""]
    return "\n".join(lines)


def _holdout_worlds(data: dict[str, Any]) -> dict[str, str]:
    """Scenario -> a description of its held-out worlds, from a summary.json."""
    from .study import StudySettings

    ens = StudySettings.from_dict(data["settings"]).ensemble
    out = {}
    for s, seeds in ens.groups(holdout=True):
        out[s] = (f"{len(seeds)} seeds {seeds[0]}-{seeds[-1]}" if ens.randomised(s)
                  else "deterministic, the in-study world")
    return out


if __name__ == "__main__":
    sys.exit(main())
