"""What a finished study leaves behind: tables, figures, held-out scores and gains files.

:func:`write_report` picks the chosen gains -- the best trial (single-objective), or the whole
Pareto set of the non-diverged trials with the member of least single-objective cost
J = T + w C as the chosen one (multi-objective) -- and re-scores them on the ensemble's
held-out worlds (seeds never used in the study), beside the paper's NCSMC gains and the
controller's own defaults on the same worlds. It writes into the output folder:

- ``summary.md`` / ``summary.csv`` / ``summary.json``: the in-study and held-out tables;
- ``best_gains.json``: the chosen gains (``Gains.load``, ``simulate(gains=...)``,
  ``twolink simulate --gains``, ``twolink reproduce --gains`` read it); for a multi-objective
  study also ``pareto/trial_<n>.json`` for every Pareto member;
- ``trials.csv``: every trial (state, values, parameters, divergence);
- ``history.png``, ``importances.png`` and, multi-objective, ``pareto_front.png``
  (``optuna.visualization.matplotlib``, inside a matplotlib style context and the Agg backend).

Every file is written atomically (:mod:`twolink_gym.files`: a temporary file beside it, then a
rename): a report that fails or is killed half-way leaves each file whole, old or new.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import optuna
from optuna.trial import TrialState

from twolink_gym import CONTROLLERS, Gains, GainSet
from twolink_gym.controllers import CONTROLLER_LABELS
from twolink_gym.files import atomic_output, atomic_write_text, ensure_dir

from .objective import REFERENCE, Objective, Score
from .study import FAIL_REASON_ATTR, SCORE_ATTR, StudySettings, finished_trials, study_counts

__all__ = ["Row", "ReportResult", "choose", "controller_label", "rescore", "score_table",
           "write_report", "trials_table", "save_gains", "rows_csv"]



def controller_label(name: str) -> str:
    """A controller's display label (:data:`twolink_gym.controllers.CONTROLLER_LABELS`; the
    name itself for one without a label)."""
    return CONTROLLER_LABELS.get(name, name)


@dataclass
class Row:
    """One gain set of a table: where it comes from, its gains and its in-study and held-out
    scores."""

    label: str
    controller: str
    gains: GainSet
    trial: int | None
    study: Score
    holdout: Score


@dataclass
class ReportResult:
    """What :func:`write_report` computed and wrote: the ``rows`` of its tables (the paper's
    NCSMC gains, the controller's defaults, the tuned gains: in-study and held-out scores),
    the ``chosen`` row (None when every trial diverged), the ``files`` written and the
    ``markdown`` of ``summary.md``."""

    rows: list[Row]
    chosen: Row | None
    files: list[Path]
    markdown: str

    def announce(self, log: Callable[[str], None]) -> None:
        """Pass the markdown, then the line listing the files written, to ``log``."""
        log(self.markdown)
        log("wrote " + ", ".join(str(f) for f in self.files))


def _diverged(t: Any) -> bool:
    return bool(t.user_attrs.get(SCORE_ATTR, {}).get("diverged", True))


def choose(study: Any, settings: StudySettings) -> tuple[Any | None, list[Any]]:
    """(the chosen trial, the Pareto set) among the finished, non-diverged trials.

    Single-objective: the trial of least cost (the Pareto set is just it). Multi-objective:
    the non-dominated trials in order of tracking; the chosen one has the least J = T + w C.
    """
    ok = [t for t in finished_trials(study) if not _diverged(t)]
    if not ok:
        return None, []
    if settings.objective.kind == "single":
        best = min(ok, key=lambda t: (t.values[0], t.number))
        return best, [best]
    pareto = []
    for t in ok:
        dominated = any(all(o <= v for o, v in zip(u.values, t.values, strict=True))
                        and any(o < v for o, v in zip(u.values, t.values, strict=True))
                        for u in ok)
        if not dominated:
            pareto.append(t)
    pareto.sort(key=lambda t: (t.values[0], t.number))
    w = settings.objective.weight
    best = min(pareto, key=lambda t: (t.values[0] + w * t.values[1], t.number))
    return best, pareto


def rescore(settings: StudySettings, references: dict[str, Any] | None,
            entries: list[tuple[str, str, GainSet, int | None]]) -> list[Row]:
    """Score ``(label, controller, gains, trial)`` entries on the study's and the held-out
    worlds (one batch per controller and world set)."""
    study_obj: dict[str, Objective] = {}
    hold_obj: dict[str, Objective] = {}
    scores: dict[int, tuple[Score, Score]] = {}
    by_ctrl: dict[str, list[int]] = {}
    for i, (_, ctrl, _, _) in enumerate(entries):
        by_ctrl.setdefault(ctrl, []).append(i)
    hold_refs = None
    for ctrl, idx in by_ctrl.items():
        s_obj = study_obj.setdefault(ctrl, Objective(ctrl, settings.ensemble, settings.objective,
                                                     references=references))
        if hold_refs is None:
            h_obj = Objective(ctrl, settings.ensemble, settings.objective, holdout=True)
            hold_refs = {k: v.tolist() for k, v in h_obj.references.items()}
        else:
            h_obj = Objective(ctrl, settings.ensemble, settings.objective, holdout=True,
                              references=hold_refs)
        hold_obj[ctrl] = h_obj
        gains = [entries[i][2] for i in idx]
        for i, a, b in zip(idx, s_obj.score(gains), h_obj.score(gains), strict=True):
            scores[i] = (a, b)
    return [Row(label, ctrl, g, trial, *scores[i])
            for i, (label, ctrl, g, trial) in enumerate(entries)]


def _fmt(x: float | None, nd: int = 3) -> str:
    if x is None or not math.isfinite(x):
        return "diverged"
    return f"{x:.{nd}g}" if abs(x) < 1000 else f"{x:.0f}"


def score_table(rows: list[Row], which: str, scenarios: list[str], settings: StudySettings
                ) -> str:
    """A markdown table of the rows' ``which`` ('study' or 'holdout') scores."""
    w = settings.objective.weight
    head = ["gains", "trial", f"cost J = T + {w:g} C", "tracking T", "chattering C"]
    for s in scenarios:
        head += [f"{s}: rms_error [rad]", f"{s}: tv_rate [N·m/s]"]
    head.append("diverged worlds")
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * 2 + "---:|" * (len(head) - 2)]
    for r in rows:
        sc: Score = getattr(r, which)
        cells = [r.label, "" if r.trial is None else str(r.trial), _fmt(sc.cost, 4),
                 _fmt(sc.tracking), _fmt(sc.chattering)]
        for s in scenarios:
            m = sc.scenario_means[s]
            cells += [f"{m['rms_error']:.4f}" if math.isfinite(m["rms_error"]) else "inf",
                      f"{m['tv_rate']:.1f}" if math.isfinite(m["tv_rate"]) else "inf"]
        cells.append(str(len(sc.reasons)))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _beats(row: Row, ref: Row, which: str) -> dict[str, bool]:
    """Per scenario: lower mean rms_error AND lower mean tv_rate than ``ref``."""
    a, b = getattr(row, which), getattr(ref, which)
    return {s: (not a.diverged and a.scenario_means[s]["rms_error"]
                < b.scenario_means[s]["rms_error"]
                and a.scenario_means[s]["tv_rate"] < b.scenario_means[s]["tv_rate"])
            for s in a.scenario_means}


def _row_json(r: Row) -> dict[str, Any]:
    out: dict[str, Any] = {"label": r.label, "controller": r.controller, "trial": r.trial,
                           "gains": r.gains.to_dict()}
    for which in ("study", "holdout"):
        sc: Score = getattr(r, which)
        d = sc.summary()
        d["rms_error_per_world"] = np.where(np.isfinite(sc.rms_error), sc.rms_error,
                                            -1.0).tolist()
        d["tv_rate_per_world"] = np.where(np.isfinite(sc.tv_rate), sc.tv_rate, -1.0).tolist()
        out[which] = d
    return out


def save_gains(gains: GainSet, path: Path) -> Path:
    """``gains.save(path)`` (JSON or TOML by suffix), atomically."""
    with atomic_output(path, "gains file") as tmp:
        gains.save(tmp)
    return path


def rows_csv(rows: list[Row], scenarios: list[str], path: Path) -> None:
    """The rows' scores, in-study and held out, one line per scenario, as CSV at ``path``."""
    scen = scenarios
    with io.StringIO(newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["worlds", "label", "controller", "trial", "cost", "tracking",
                     "chattering", "scenario", "rms_error_rad", "tv_rate_Nm_per_s",
                     "diverged_worlds"])
        for r in rows:
            for which in ("study", "holdout"):
                sc = getattr(r, which)
                for s in scen:
                    m = sc.scenario_means[s]
                    wr.writerow([which, r.label, r.controller, r.trial, sc.cost, sc.tracking,
                                 sc.chattering, s, m["rms_error"], m["tv_rate"],
                                 len(sc.reasons)])
        atomic_write_text(path, f.getvalue())


def trials_table(study: Any, path: Path) -> None:
    """Every trial as CSV: number, state, values, the score's summary, why it failed (a
    simulation error or a NaN score), parameters."""
    trials = study.get_trials(deepcopy=False)
    names = sorted({p for t in trials for p in t.params})
    n_obj = len(study.directions)
    with io.StringIO(newline="") as f:
        wr = csv.writer(f)
        wr.writerow(["number", "state"] + [f"value_{i}" for i in range(n_obj)]
                    + ["cost", "tracking", "chattering", "diverged", "diverged_reason",
                       "fail_reason"] + names)
        for t in sorted(trials, key=lambda t: t.number):
            s = t.user_attrs.get(SCORE_ATTR, {})
            why = "; ".join(f"{d['world']}: {d['reason']}" for d in s.get("diverged_worlds", []))
            vals = list(t.values) if t.values is not None else [""] * n_obj
            wr.writerow([t.number, t.state.name] + vals
                        + [s.get("cost"), s.get("tracking"), s.get("chattering"),
                           s.get("diverged", ""), why, t.user_attrs.get(FAIL_REASON_ATTR, "")]
                        + [t.params.get(n, "") for n in names])
        atomic_write_text(path, f.getvalue())


def _figures(study: Any, settings: StudySettings, out: Path) -> list[Path]:
    # matplotlib (~0.35 s to import) only when figures are drawn; the backend set before pyplot
    import matplotlib  # noqa: PLC0415  figures only

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415  figures only
    from optuna.visualization import matplotlib as ovm  # noqa: PLC0415  figures only

    ok = [t for t in finished_trials(study) if not _diverged(t)]
    if len(ok) < 2:
        return []
    w = settings.objective.weight
    multi = settings.objective.kind == "multi"

    def cost(t: Any) -> float:  # J = T + w C; penalised (diverged) trials are left out
        if _diverged(t) or t.values is None:
            return float("nan")
        return t.values[0] + w * t.values[1] if multi else t.values[0]

    def log_cost(t: Any) -> float:
        c = cost(t)
        return math.log10(c) if c > 0 else float("nan")

    files = []
    label = f"cost J = T + {w:g} C  (paper's NCSMC: {1 + w:g})"
    verbosity = optuna.logging.get_verbosity()
    optuna.logging.set_verbosity(optuna.logging.ERROR)  # "trial omitted" for every diverged one
    try:
        with warnings.catch_warnings(), plt.style.context("default"):
            warnings.simplefilter("ignore")  # optuna's ExperimentalWarning for the plots
            ax = ovm.plot_optimization_history(study, target=cost, target_name=label)
            ax.set_yscale("log")
            ax.axhline(1 + w, color="k", lw=0.8, ls="--", label="paper's NCSMC gains")
            _title(ax, f"{controller_label(settings.controller)}: optimisation "
                   "history (diverged trials not shown)")
            files.append(_save(ax, out / "history.png"))
            if len(ok) >= 4:
                ax = ovm.plot_param_importances(study, target=log_cost,
                                                target_name="log10 cost J")
                _title(ax, "Parameter importances for log10 J (PED-ANOVA)")
                files.append(_save(ax, out / "importances.png"))
            if multi:
                ax = ovm.plot_pareto_front(
                    study, target_names=settings.objective.names(),
                    targets=lambda t: (t.values[0], t.values[1]) if not _diverged(t)
                    else (float("nan"), float("nan")))
                ax.plot([1.0], [1.0], marker="*", ms=14, color="k", ls="none",
                        label="paper's NCSMC gains")
                ax.set_xscale("log")
                ax.set_yscale("log")
                _title(ax, "Pareto front (in-study worlds; diverged trials not shown)")
                files.append(_save(ax, out / "pareto_front.png"))
    finally:
        optuna.logging.set_verbosity(verbosity)
    return files


def _title(ax: Any, text: str) -> None:
    """Our title in place of optuna's, and the legend inside the axes."""
    for loc in ("left", "center", "right"):
        ax.set_title("", loc=loc)
    ax.set_title(text, loc="left", fontsize=11)
    if ax.get_legend() is not None or ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8, framealpha=0.8)


def _save(ax: Any, path: Path) -> Path:
    import matplotlib.pyplot as plt  # noqa: PLC0415  figures only

    fig = ax.figure
    fig.set_size_inches(8, 5)
    fig.tight_layout()
    try:
        with atomic_output(path, "figure") as tmp:
            fig.savefig(tmp, dpi=110)
    finally:
        plt.close(fig)
    return path


def write_report(study: Any, settings: StudySettings, out: str | Path, *,
                 storage: str = "", figures: bool = True, extra: dict[str, Any] | None = None,
                 log: Callable[[str], None] | None = print) -> ReportResult:
    """Write the tables, gains files and figures of ``study`` into ``out`` (module doc); pass
    the markdown and the list of files to ``log`` (None: keep quiet)."""
    out = ensure_dir(out, "out")
    ctrl = settings.controller
    gtype = CONTROLLERS[ctrl].gains_type
    assert gtype is not None
    best, pareto = choose(study, settings)
    entries: list[tuple[str, str, GainSet, int | None]] = [
        ("NCSMC, paper's gains", REFERENCE[0], Gains(), None)]
    if ctrl != REFERENCE[0]:
        entries.append((f"{controller_label(ctrl)}, default gains", ctrl, gtype(), None))
    members = pareto if settings.objective.kind == "multi" else ([best] if best else [])
    for t in members:
        tag = " (chosen)" if settings.objective.kind == "multi" and t is best else ""
        entries.append((f"{controller_label(ctrl)}, tuned{tag}", ctrl,
                        settings.space.gains(t.params), t.number))
    refs = study.user_attrs.get("tuning:references")
    rows = rescore(settings, refs, entries)
    chosen = next((r for r in rows if best is not None and r.trial == best.number), None)
    files: list[Path] = []
    if chosen is not None:
        files.append(save_gains(chosen.gains, out / "best_gains.json"))
        if settings.objective.kind == "multi":
            (out / "pareto").mkdir(exist_ok=True)
            for r in rows:
                if r.trial is not None:
                    files.append(save_gains(r.gains, out / "pareto" / f"trial_{r.trial:04d}.json"))
    scen = list(settings.ensemble.scenarios)
    counts = study_counts(study)
    ens = settings.ensemble
    retried = sum(1 for t in study.get_trials(deepcopy=False)
                  if "failed_trial" in t.system_attrs and t.state == TrialState.COMPLETE)
    md = [f"# {controller_label(ctrl)} tuned: study `{study.study_name}`", "",
          f"- storage: `{storage}`",
          f"- objective: {settings.objective.kind}, weight w = {settings.objective.weight:g}, "
          f"aggregate {settings.objective.aggregate}"
          + (f" (alpha = {settings.objective.cvar_alpha:g})"
             if settings.objective.aggregate == "cvar" else "")
          + f", divergence penalty {settings.objective.penalty:g}",
          f"- search space: {settings.space.describe()}",
          f"- worlds: {', '.join(f'{s} seeds {list(sd)}' for s, sd in ens.groups())}; "
          f"held-out: {', '.join(f'{s} seeds {sd[0]}..{sd[-1]}' for s, sd in ens.groups(True))}"
          f"; {ens.duration:g} s runs, metrics on t >= {ens.t_start:g} s",
          f"- trials: {counts['complete']} complete, {counts['failed']} failed ("
          + (f"{counts['errors']} by a simulation error or a NaN score, see fail_reason in "
             "trials.csv; the others " if counts["errors"] else "")
          + f"stale, retried: {retried}), {counts['surplus']} surplus, "
          f"{counts['running']} running",
          "",
          "T and C are the mean over joints of rms_error and tv_rate relative to the paper's "
          "NCSMC on the same world, aggregated over worlds; rms_error and tv_rate columns are "
          "means over that scenario's worlds and both joints.", ""]
    md += ["## In-study worlds", "", score_table(rows, "study", scen, settings), "",
           "## Held-out worlds (seeds never used in the study)", "",
           score_table(rows, "holdout", scen, settings), ""]
    verdict: dict[str, Any] = {}
    if chosen is not None:
        verdict = {"study": _beats(chosen, rows[0], "study"),
                   "holdout": _beats(chosen, rows[0], "holdout")}
        yes = all(verdict["holdout"].values())
        md += [f"Chosen gains (trial {chosen.trial}, `best_gains.json`): "
               f"`{json.dumps(chosen.gains.to_dict())}`.", "",
               "On the held-out worlds they have a lower mean rms_error *and* a lower mean "
               "tv_rate than the paper's NCSMC gains on "
               + ", ".join(f"{s}: {'yes' if v else 'no'}" for s, v in verdict["holdout"].items())
               + (" (all scenarios)." if yes else "."), ""]
    else:
        md += ["No trial finished without diverging: no gains were chosen.", ""]
    markdown = "\n".join(md)
    files.append(atomic_write_text(out / "summary.md", markdown))
    files.append(atomic_write_text(out / "summary.json", json.dumps({
        "study": study.study_name, "storage": storage, "settings": settings.to_dict(),
        "counts": counts, "retried": retried, "chosen_trial": None if chosen is None
        else chosen.trial, "beats_paper_ncsmc": verdict,
        "rows": [_row_json(r) for r in rows], **(extra or {})}, indent=1) + "\n"))
    files.append(out / "summary.csv")
    rows_csv(rows, scen, files[-1])
    files.append(out / "trials.csv")
    trials_table(study, files[-1])
    if figures:
        files += _figures(study, settings, out)
    result = ReportResult(rows=rows, chosen=chosen, files=files, markdown=markdown)
    if log is not None:
        result.announce(log)
    return result

