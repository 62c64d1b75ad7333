"""Scores over training seeds and worlds: the interquartile mean and bootstrap intervals.

One training seed says little in RL. The field's practice since Agarwal et al., "Deep
Reinforcement Learning at the Edge of the Statistical Precipice" (NeurIPS 2021), and their
``rliable`` package, is to report an aggregate over all runs -- the **interquartile mean**
(IQM: the mean of the middle 50 % of the scores, robust to a failed seed and less noisy than
the median) -- with a **95 % stratified bootstrap confidence interval**.

Here a policy's scores form a matrix ``(runs, worlds)``: one row per trained model (training
seed; a baseline controller has one row), one column per held-out world, each entry one
episode's metric averaged over the two joints (``rms_error`` [rad], ``tv_rate`` [N m/s]).
:func:`interval_estimates` calls ``rliable.library.get_interval_estimates`` with
``rliable.metrics.aggregate_iqm`` and ``task_bootstrap=True``: each bootstrap replicate draws
the worlds with replacement and, within each drawn world, the runs with replacement (strata =
worlds). The interval therefore covers both which worlds were drawn and which seeds trained
the models; a baseline (one run, deterministic) gets the worlds' part only. Lower is better
for both metrics.

The bootstrap is seeded (``seed``): the same scores give the same intervals, bit for bit.
(rliable 1.2 draws from numpy's global generator whatever ``random_state`` it is given, so
:func:`interval_estimates` seeds that one for the call and restores its state after.)
"""

from __future__ import annotations

import csv
import io
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy.stats import trim_mean

from twolink_gym.errors import InputError

__all__ = ["Interval", "iqm", "interval_estimates", "plot_intervals", "policy_intervals",
           "interval_table", "interval_csv", "score_matrices", "BOOTSTRAP_REPS",
           "BOOTSTRAP_SEED", "METRICS"]

METRICS = ("rms_error", "tv_rate")
"""The metrics aggregated (each episode's mean over the two joints)."""
UNITS = {"rms_error": "rad", "tv_rate": "N·m/s"}

BOOTSTRAP_REPS = 2000
"""Bootstrap replicates per interval (rliable's default is 50 000; 2 000 keep the 95 % bounds
within about 1 % of the score's spread at a fraction of the time)."""
BOOTSTRAP_SEED = 0
"""The bootstrap's seed by default."""


@dataclass(frozen=True)
class Interval:
    """A point estimate (``iqm``) with its 95 % interval ``[low, high]``, over ``runs``
    models x ``worlds`` episodes."""

    iqm: float
    low: float
    high: float
    runs: int
    worlds: int
    diverged: int = 0

    def text(self, fmt: str = ".4g") -> str:
        """``0.0412 [0.0380, 0.0450]`` (``diverged in 2 episodes`` for a policy that lost
        the arm: its scores are inf and not bootstrapped)."""
        if self.diverged:
            return f"diverged in {self.diverged} episode{'s' if self.diverged > 1 else ''}"
        return f"{self.iqm:{fmt}} [{self.low:{fmt}}, {self.high:{fmt}}]"

    def to_dict(self) -> dict[str, float | int | None]:
        """The interval as JSON values: ``iqm``, ``ci_low``, ``ci_high`` (None where not
        finite) and the counts ``runs``, ``worlds``, ``diverged``."""

        def num(x: float) -> float | None:
            return x if np.isfinite(x) else None

        return {"iqm": num(self.iqm), "ci_low": num(self.low), "ci_high": num(self.high),
                "runs": self.runs, "worlds": self.worlds, "diverged": self.diverged}


def iqm(scores: np.ndarray) -> float:
    """The interquartile mean of all entries of ``scores``: the mean of the entries between
    the 25th and 75th percentiles, as ``scipy.stats.trim_mean(x, 0.25)`` (rliable's
    ``aggregate_iqm``): with n entries, the int(0.25 n) smallest and largest are dropped."""
    return float(trim_mean(np.asarray(scores, dtype=np.float64).reshape(-1), 0.25))


def _matrix(name: str, scores: Any) -> np.ndarray:
    m = np.asarray(scores, dtype=np.float64)
    if m.ndim != 2 or m.shape[0] < 1 or m.shape[1] < 1:
        raise InputError(f"scores of {name!r} must be a (runs, worlds) matrix, got shape "
                         f"{m.shape}")
    if np.isnan(m).any():
        raise InputError(f"scores of {name!r} hold NaN")
    return m


def interval_estimates(scores: Mapping[str, Any], *, reps: int = BOOTSTRAP_REPS,
                       seed: int = BOOTSTRAP_SEED) -> dict[str, Interval]:
    """The IQM and its 95 % stratified bootstrap interval of every policy's ``(runs, worlds)``
    score matrix (module docstring), by name. All matrices must have the same worlds
    (columns). A matrix with inf entries (diverged episodes) is not bootstrapped: its
    :class:`Interval` is inf with the count in ``diverged``."""
    from rliable import library as rly  # noqa: PLC0415  optional: the rl extra
    from rliable import metrics  # noqa: PLC0415  optional: the rl extra

    mats = {name: _matrix(name, s) for name, s in scores.items()}
    widths = {m.shape[1] for m in mats.values()}
    if len(widths) > 1:
        raise InputError(f"every policy must be scored on the same worlds, got "
                         f"{ {k: m.shape[1] for k, m in mats.items()} }")
    out = {}
    for name, m in mats.items():  # one seeded bootstrap per policy: independent of the others
        lost = int((~np.isfinite(m)).sum())
        if lost:
            out[name] = Interval(np.inf, np.inf, np.inf, m.shape[0], m.shape[1], lost)
            continue
        # rliable 1.2's StratifiedBootstrap draws its indices from numpy's global generator
        # (np.random.choice), not from its random_state: seed that one for the call and put
        # its state back, so the intervals are reproducible and nothing else is disturbed.
        saved = np.random.get_state()  # noqa: NPY002 - rliable draws from the legacy global
        try:
            np.random.seed(seed)  # noqa: NPY002
            with warnings.catch_warnings():  # arch: "random_state is deprecated"
                warnings.simplefilter("ignore", FutureWarning)
                point, ci = rly.get_interval_estimates(
                    {name: m}, lambda x: np.array([metrics.aggregate_iqm(x)]), reps=reps,
                    task_bootstrap=True, random_state=np.random.RandomState(seed))
        finally:
            np.random.set_state(saved)  # noqa: NPY002
        out[name] = Interval(iqm=float(point[name][0]), low=float(ci[name][0, 0]),
                             high=float(ci[name][1, 0]), runs=m.shape[0], worlds=m.shape[1])
    return out


def plot_intervals(intervals: Mapping[str, Mapping[str, Interval]], path: str | Path, *,
                   title: str = "", units: Mapping[str, str] | None = None,
                   highlight: Sequence[str] = ()) -> Path:
    """An interval plot: one panel per metric (``intervals[metric][policy]``), each policy's
    IQM as a dot with its 95 % interval as a bar (rliable's style), written to ``path``."""
    # matplotlib (~0.35 s) only when a figure is drawn; no pyplot: no global backend or state
    import matplotlib.style  # noqa: PLC0415  lazy: import cost, only for a figure
    from matplotlib.figure import Figure  # noqa: PLC0415  lazy: import cost, only for a figure

    metrics_ = list(intervals)
    names = list(next(iter(intervals.values())))
    ys = np.arange(len(names))[::-1]
    with matplotlib.style.context("default"):
        fig = Figure(figsize=(4.2 * len(metrics_) + 2.5, 0.9 + 0.42 * len(names)))
        axes = fig.subplots(1, len(metrics_), squeeze=False, sharey=True)
        for ax, metric in zip(axes[0], metrics_, strict=True):
            for y, name in zip(ys, names, strict=True):
                iv = intervals[metric][name]
                if iv.diverged:
                    continue
                color = "tab:red" if name in highlight else "tab:blue"
                ax.plot([iv.low, iv.high], [y, y], color=color, lw=6, alpha=0.45,
                        solid_capstyle="butt")
                ax.plot([iv.iqm], [y], "|", color="k", ms=14, mew=2)
            ax.set_yticks(ys, names)
            unit = (units or {}).get(metric, "")
            ax.set_xlabel(f"IQM of {metric}" + (f" [{unit}]" if unit else "")
                          + " (lower is better)")
            ax.grid(axis="x", alpha=0.3)
        if title:
            fig.suptitle(title)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
    return Path(path)


def score_matrices(results: Mapping[str, Any], members: Sequence[str]) -> dict[str, np.ndarray]:
    """Per metric the ``(runs, worlds)`` matrix of the policies ``members`` (names in
    ``results``, each an :class:`agents.episodes.EpisodeResults` on the same worlds): each
    episode's metric averaged over the joints."""
    return {k: np.stack([np.asarray(results[n].metrics[k]).mean(axis=-1) for n in members])
            for k in METRICS}


def policy_intervals(results: Mapping[str, Any], groups: Mapping[str, Sequence[str]], *,
                     reps: int = BOOTSTRAP_REPS, seed: int = BOOTSTRAP_SEED
                     ) -> dict[str, dict[str, Interval]]:
    """``{metric: {policy: Interval}}`` for every policy of ``groups`` (policy name -> the
    names of its runs in ``results``: one per training seed, or one for a baseline)."""
    mats = {g: score_matrices(results, members) for g, members in groups.items()}
    return {k: interval_estimates({g: m[k] for g, m in mats.items()}, reps=reps, seed=seed)
            for k in METRICS}


def interval_table(intervals: Mapping[str, Mapping[str, Interval]]) -> str:
    """Markdown: per policy its runs and, per metric, the IQM with its 95 % interval."""
    names = list(next(iter(intervals.values())))
    head = "| policy | runs × worlds | " + " | ".join(
        f"{k} IQM [95 % CI] [{UNITS.get(k, '')}]" for k in intervals) + " |"
    lines = [head, "|---|---:|" + "---:|" * len(intervals)]
    for name in names:
        first = next(iter(intervals.values()))[name]
        cells = " | ".join(intervals[k][name].text() for k in intervals)
        lines.append(f"| {name} | {first.runs} × {first.worlds} | {cells} |")
    return "\n".join(lines) + "\n"


def interval_csv(intervals: Mapping[str, Mapping[str, Interval]]) -> str:
    """CSV: policy, runs, worlds, then per metric iqm, ci_low, ci_high, diverged."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["policy", "runs", "worlds"] + [f"{k}_{c}" for k in intervals
                                               for c in ("iqm", "ci_low", "ci_high",
                                                         "diverged")])
    for name in next(iter(intervals.values())):
        first = next(iter(intervals.values()))[name]
        row: list[Any] = [name, first.runs, first.worlds]
        for k in intervals:
            iv = intervals[k][name]
            row += [repr(iv.iqm), repr(iv.low), repr(iv.high), iv.diverged]
        w.writerow(row)
    return buf.getvalue()
