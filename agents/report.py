"""Tables, JSON and figures of an evaluation (:func:`agents.episodes.evaluate_policies`).

Written into the output folder by :func:`write_report`:

- ``table.md``: per policy and joint the metrics of docs/design.md §5 averaged over the
  held-out episodes, then a summary (mean over joints and episodes of ``rms_error`` and
  ``tv_rate``, their change against the reference row, and the mean env return with its parts);
- ``table.csv``: the same per-joint means at full precision; ``episodes.csv``: every episode;
- ``results.json``: everything above as data;
- ``episode.png``: tracking error and applied torque of each policy on one episode
  (``record_seed``), against the reference.

:func:`summary_json` gives the ``--json FILE`` content: for each policy its name and its mean
``rms_error`` and ``tv_rate`` per joint.
"""

from __future__ import annotations

import csv
import io
import itertools
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from twolink_gym.errors import InputError
from twolink_gym.files import atomic_output, atomic_write_text, ensure_dir
from twolink_gym.metrics import METRIC_KEYS, METRIC_UNITS, metrics_table

from .aggregate import (
    BOOTSTRAP_REPS,
    BOOTSTRAP_SEED,
    interval_csv,
    interval_table,
    plot_intervals,
)
from .episodes import REWARD_PARTS, EpisodeResults

__all__ = ["summary_json", "summary_table", "write_report", "plot_episode"]


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def summary_json(results: Mapping[str, EpisodeResults], extra: dict[str, Any] | None = None
                 ) -> dict[str, Any]:
    """``{"seeds": [...], "policies": [{"name", "rms_error": [j1, j2], "tv_rate": [j1, j2],
    ...}]}`` (means over the episodes; a diverged episode makes its policy's means inf, written
    as null)."""
    pols = []
    for name, r in results.items():
        pols.append({
            "name": name,
            "rms_error": [_finite(v) for v in r.mean("rms_error")],
            "tv_rate": [_finite(v) for v in r.mean("tv_rate")],
            "mean_rms_error": _finite(r.overall("rms_error")),
            "mean_tv_rate": _finite(r.overall("tv_rate")),
            "diverged": int(r.diverged.sum()),
        })
    seeds = next(iter(results.values())).seeds if results else ()
    out = {"seeds": list(seeds), "policies": pols}
    if extra:
        out.update(extra)
    return out


def _change(x: float, ref: float) -> str:
    if not (np.isfinite(x) and np.isfinite(ref)) or ref == 0:
        return "n/a"
    return f"{100.0 * (x / ref - 1.0):+.1f} %"


def summary_table(results: Mapping[str, EpisodeResults], reference: str) -> str:
    """Markdown: mean rms_error and tv_rate (joints and episodes), change vs ``reference``,
    mean env return and its parts, diverged episodes."""
    ref = results[reference]
    rr, rt = ref.overall("rms_error"), ref.overall("tv_rate")
    head = ("| policy | mean rms_error [rad] | vs ref | mean tv_rate [N·m/s] | vs ref | "
            "env return | " + " | ".join(f"{p}" for p in REWARD_PARTS) + " | diverged |")
    lines = [head, "|---|---:|---:|---:|---:|---:|" + "---:|" * len(REWARD_PARTS) + "---:|"]
    for name, r in results.items():
        er, et = r.overall("rms_error"), r.overall("tv_rate")
        parts = " | ".join(f"{r.parts[p].mean():.1f}" for p in REWARD_PARTS)
        lines.append(f"| {name} | {er:.4g} | {_change(er, rr)} | {et:.4g} | {_change(et, rt)} | "
                     f"{r.returns.mean():.1f} ± {r.returns.std():.1f} | {parts} | "
                     f"{int(r.diverged.sum())}/{len(r.seeds)} |")
    return "\n".join(lines) + "\n"


def _mean_rows(results: Mapping[str, EpisodeResults], duration: float | None
               ) -> dict[str, dict[str, Any]]:
    rows = {}
    for name, r in results.items():
        m: dict[str, Any] = {k: r.mean(k) for k in METRIC_KEYS}
        if duration is not None:
            m["t_start"] = 0.0
            m["duration"] = duration
        rows[name] = m
    return rows


def _episodes_csv(results: Mapping[str, EpisodeResults]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["policy", "scenario_seed", "joint"] + [f"{k} [{METRIC_UNITS[k]}]"
                                                       for k in METRIC_KEYS]
               + ["return"] + [f"r_{p}" for p in REWARD_PARTS] + ["diverged", "reason"])
    for name, r in results.items():
        for s, seed in enumerate(r.seeds):
            for j in range(2):
                w.writerow([name, seed, j + 1] + [repr(float(r.metrics[k][s, j]))
                                                  for k in METRIC_KEYS]
                           + [repr(float(r.returns[s]))]
                           + [repr(float(r.parts[p][s])) for p in REWARD_PARTS]
                           + [int(r.diverged[s]), r.reasons[s] or ""])
    return buf.getvalue()


def plot_episode(results: Mapping[str, EpisodeResults], reference: str, path: Path,
                 title: str = "") -> Path:
    """Tracking error (true angles) and applied torque per joint of every policy on the
    recorded episode, the reference in grey behind."""
    # matplotlib (~0.35 s) only when a figure is drawn; no pyplot: no global backend or state
    import matplotlib.style  # noqa: PLC0415  lazy: import cost, only for a figure
    from matplotlib.figure import Figure  # noqa: PLC0415  lazy: import cost, only for a figure

    recs = {n: r.record for n, r in results.items() if r.record is not None}
    if reference not in recs:
        raise InputError("plot_episode: the reference policy has no recorded episode")
    with matplotlib.style.context("default"):
        fig = Figure(figsize=(11, 6.5))
        axes = fig.subplots(2, 2, sharex=True)
        styles = {reference: {"color": "0.55", "lw": 1.0, "zorder": 1}}
        colors = itertools.cycle(["tab:blue", "tab:red", "tab:green", "tab:purple",
                                  "tab:orange", "tab:brown", "tab:pink", "tab:olive",
                                  "tab:cyan", "black"])
        for name, rec in recs.items():
            st = styles.get(name) or {"color": next(colors), "lw": 0.8, "zorder": 2}
            for j in range(2):
                axes[0, j].plot(rec["t"], 1e3 * rec["error"][:, j], label=name, **st)
                axes[1, j].plot(rec["t"], rec["tau"][:, j], label=name, **st)
        for j in range(2):
            axes[0, j].set_title(f"joint {j + 1}")
            axes[0, j].set_ylabel("tracking error q_d - q [mrad]")
            axes[1, j].set_ylabel("applied torque [N·m]")
            axes[1, j].set_xlabel("t [s]")
            for a in axes[:, j]:
                a.grid(alpha=0.3)
        axes[0, 0].legend(loc="best", fontsize=8)
        seed = results[reference].record_seed
        fig.suptitle((title + " " if title else "") + f"(episode with scenario_seed {seed})")
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path, "figure") as tmp:
            fig.savefig(tmp, dpi=110)
    return path


def write_report(results: Mapping[str, EpisodeResults], reference: str, out: str | Path, *,
                 header: str = "", duration: float | None = None,
                 meta: dict[str, Any] | None = None, figure: bool = True) -> dict[str, Path]:
    """Write table.md, table.csv, episodes.csv, results.json (and episode.png) into ``out``,
    each file atomically (temporary file, then rename)."""
    out = ensure_dir(out, "--out")
    rows = _mean_rows(results, duration)
    seeds = next(iter(results.values())).seeds
    md = []
    if header:
        md += [header, ""]
    md += [f"Held-out worlds: scenario_seed {_seed_text(seeds)} ({len(seeds)} episodes); "
           f"reference row: {reference}.", "",
           summary_table(results, reference), "Per joint, mean over the episodes:", "",
           metrics_table(rows, fmt="markdown")]
    paths = {"table.md": out / "table.md", "table.csv": out / "table.csv",
             "episodes.csv": out / "episodes.csv", "results.json": out / "results.json"}
    atomic_write_text(paths["table.md"], "\n".join(md), "--out")
    atomic_write_text(paths["table.csv"], metrics_table(rows, fmt="csv"), "--out")
    atomic_write_text(paths["episodes.csv"], _episodes_csv(results), "--out")
    full = summary_json(results, {"reference": reference, **(meta or {})})
    for p in full["policies"]:
        r = results[p["name"]]
        p["metrics"] = {k: [_finite(v) for v in r.mean(k)] for k in METRIC_KEYS}
        p["return"] = float(r.returns.mean())
        p["return_parts"] = {k: float(r.parts[k].mean()) for k in REWARD_PARTS}
    atomic_write_text(paths["results.json"], json.dumps(full, indent=1) + "\n", "--out")
    if figure:
        paths["episode.png"] = plot_episode(results, reference, out / "episode.png",
                                            title=header.lstrip("# ").split("\n")[0])
    return paths


def _seed_text(seeds: tuple[int, ...]) -> str:
    if len(seeds) > 2 and list(seeds) == list(range(seeds[0], seeds[0] + len(seeds))):
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(str(s) for s in seeds)


def write_intervals(intervals: Mapping[str, Mapping[str, Any]], out: str | Path, *,
                    figure: bool = True, title: str = "", highlight: Sequence[str] = ()
                    ) -> dict[str, Path]:
    """Write ``intervals.md``, ``intervals.csv`` (and ``intervals.png``) into ``out``: the IQM
    of each policy over runs x worlds with its 95 % stratified bootstrap interval
    (:mod:`agents.aggregate`)."""
    out = ensure_dir(out, "--out")
    md = [f"IQM over runs (training seeds; 1 for a baseline) x worlds, each episode's metric "
          f"averaged over the joints, with its 95 % stratified bootstrap interval (worlds "
          f"resampled, and runs within each world; rliable, {BOOTSTRAP_REPS} replicates, "
          f"seed {BOOTSTRAP_SEED}).", "", interval_table(intervals)]
    paths = {"intervals.md": atomic_write_text(out / "intervals.md", "\n".join(md), "--out"),
             "intervals.csv": atomic_write_text(out / "intervals.csv", interval_csv(intervals),
                                                "--out")}
    if figure:
        path = out / "intervals.png"
        with atomic_output(path, "figure") as tmp:
            plot_intervals(intervals, tmp, title=title,
                           units={"rms_error": "rad", "tv_rate": "N·m/s"}, highlight=highlight)
        paths["intervals.png"] = path
    return paths
