"""The paper's verdict and the field's ranking, on any scenario.

The paper (Rahmani & Swapnil) concludes three things about NSMC and NCSMC with its gains
(k1 = 580, k2 = 50, Kr = 30, mu1 = mu2 = 40). :func:`paper_verdict` runs both on a scenario
(metrics on the whole run, t >= 0) and states each part, True or False, with the numbers
behind it:

1. **NSMC saturates**: NSMC keeps the arm and its joint-1 torque sits on the torque limit more
   than :data:`NSMC_SATURATES` (10 %) of the time. Where NSMC falls into its limit cycle between
   the limits it saturates 24-55 % of the time (benchmarks/CALIBRATION.md); where friction
   damps the cycle, at most 1 %. 10 % lies between, a factor 2.4 below the one and 10 above the
   other.
2. **NCSMC cuts tv_rate**: both keep the arm, NCSMC saturates less than
   :data:`NCSMC_SATURATES_MAX` (1 %) of the time on both joints (the paper: the torque no
   longer hits the limit), and its ``tv_rate`` is at most :data:`TV_CUT` (0.9) times NSMC's on
   BOTH joints. The 10 % margin keeps a difference that a small change of friction flips
   (ratios 0.93-1.03 at 0.5 N m of Coulomb friction) from counting.
3. **NCSMC tracks better**: NCSMC keeps the arm and its ``rms_error`` is below NSMC's on both
   joints (or NSMC loses the arm).

A run that loses the arm (the scenario's ``[limits]``) fails every part it enters.

:func:`rank_controllers` runs every controller that has gains (those of ``twolink
reproduce``: SMC, NSMC, NCSMC, BL-SMC, super-twisting, PD + gravity) at its default gains, with
the same calls as ``twolink reproduce`` (so the metrics are the same, bit for bit), and sorts
them by :func:`rank_key`: arms kept first, by mean ``rms_error`` over the joints, ties by mean
``tv_rate``; lost arms last, the one that lasted longest first. :func:`tracks_better` is the
same rule for two runs. :func:`ranking_markdown` and :func:`verdict_markdown` give the tables.

Used by ``benchmarks/bench_reversal.py`` (one change at a time from the ``paper`` scenario)
and meant for a report on a calibrated rig.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .controllers import CONTROLLER_LABELS
from .errors import InputError
from .reproduce import EXTRA_CONTROLLERS, PAPER_CONTROLLERS
from .rollout import Rollout, simulate
from .scenarios import Scenario, get_scenario

__all__ = ["NSMC_SATURATES", "NCSMC_SATURATES_MAX", "TV_CUT", "RANKED_CONTROLLERS", "Run",
           "Verdict", "run_controller", "paper_verdict", "tracks_better", "rank_key",
           "rank_controllers", "ranking_markdown", "verdict_markdown"]

NSMC_SATURATES = 0.10
"""NSMC's joint-1 saturation fraction above this (a fraction of the run): "NSMC saturates"."""
NCSMC_SATURATES_MAX = 0.01
"""NCSMC's saturation fraction below this on both joints: "NCSMC does not saturate"."""
TV_CUT = 0.90
"""NCSMC's ``tv_rate`` at most this times NSMC's on both joints: "NCSMC cuts tv_rate"."""
RANKED_CONTROLLERS: tuple[str, ...] = (*PAPER_CONTROLLERS, *EXTRA_CONTROLLERS)
"""The controllers :func:`rank_controllers` runs: every one with gains, as ``twolink
reproduce`` runs them (the paper's three, then BL-SMC, super-twisting, PD + gravity)."""

ScenarioSpec = str | Path | Scenario


@dataclass(frozen=True, eq=False)
class Run:
    """One controller's run: per-joint metrics (``inf`` when the arm was lost).

    ``rms_error`` (2,) [rad], ``tv_rate`` (2,) [N m/s], ``saturation`` (2,) the fraction of
    the window on the torque limit; ``peak_speed`` the largest joint speed reached [rad/s];
    ``lost`` None, or "reason at t s" for a run that lost the arm, at ``lost_at`` [s];
    ``metrics`` the rollout's whole metrics dict, unchanged.
    """

    controller: str
    rms_error: np.ndarray
    tv_rate: np.ndarray
    saturation: np.ndarray
    peak_speed: float
    lost: str | None
    lost_at: float | None = None
    metrics: dict[str, Any] = field(default_factory=dict, repr=False)

    @classmethod
    def from_rollout(cls, controller: str, r: Rollout) -> Run:
        """The run of ``controller`` (its registry name) summarised from its rollout."""
        m = r.metrics
        lost_at = None if not r.diverged or r.diverged_at is None else float(r.diverged_at)
        lost = None if not r.diverged else f"{r.diverged_reason} at {lost_at:.2f} s"
        return cls(controller, np.asarray(m["rms_error"], float),
                   np.asarray(m["tv_rate"], float), np.asarray(m["saturation_fraction"], float),
                   float(np.max(np.abs(r.dq))) if len(r.dq) else 0.0, lost, lost_at, m)

    @property
    def label(self) -> str:
        """The controller's display label (``CONTROLLER_LABELS``)."""
        return CONTROLLER_LABELS.get(self.controller, self.controller)

    @property
    def kept(self) -> bool:
        """True if the run kept the arm (within the scenario's limits to the end)."""
        return self.lost is None

    @property
    def mean_rms_error(self) -> float:
        """``rms_error`` averaged over the two joints [rad] (inf when lost)."""
        return float(np.mean(self.rms_error))

    @property
    def mean_tv_rate(self) -> float:
        """``tv_rate`` averaged over the two joints [N m/s] (inf when lost)."""
        return float(np.mean(self.tv_rate))


def run_controller(controller: str, scenario: ScenarioSpec = "paper", duration: float = 10.0,
                   *, t_start: float = 0.0, seed: int | None = 0) -> Run:
    """``controller`` (a registry name) at its default gains on ``scenario`` for ``duration``
    [s], metrics on ``t >= t_start`` [s]; ``seed`` realises the scenario (as ``simulate``)."""
    r = simulate(controller, scenario=get_scenario(scenario), duration=duration,
                 t_start=t_start, seed=seed)
    return Run.from_rollout(controller, r)


@dataclass(frozen=True, eq=False)
class Verdict:
    """NSMC's and NCSMC's runs with the paper's gains and the three parts (module docstring)."""

    nsmc: Run
    ncsmc: Run

    @property
    def nsmc_saturates(self) -> bool:
        """Part 1: NSMC keeps the arm and saturates joint 1 more than ``NSMC_SATURATES``."""
        return self.nsmc.kept and bool(self.nsmc.saturation[0] > NSMC_SATURATES)

    @property
    def tv_ratio(self) -> np.ndarray:
        """NCSMC's ``tv_rate`` over NSMC's, per joint (nan where a run was lost)."""
        with np.errstate(invalid="ignore"):  # lost runs: inf / inf -> nan
            return np.asarray(self.ncsmc.tv_rate / self.nsmc.tv_rate)

    @property
    def rms_ratio(self) -> np.ndarray:
        """NCSMC's ``rms_error`` over NSMC's, per joint (nan where a run was lost)."""
        with np.errstate(invalid="ignore"):
            return np.asarray(self.ncsmc.rms_error / self.nsmc.rms_error)

    @property
    def ncsmc_cuts_tv(self) -> bool:
        """Part 2: both keep the arm, NCSMC saturates less than ``NCSMC_SATURATES_MAX`` and its
        ``tv_rate`` is at most ``TV_CUT`` times NSMC's, on both joints."""
        return (self.nsmc.kept and self.ncsmc.kept
                and bool(np.all(self.ncsmc.saturation < NCSMC_SATURATES_MAX))
                and bool(np.all(self.tv_ratio <= TV_CUT)))

    @property
    def ncsmc_tracks_better(self) -> bool:
        """Part 3: NCSMC keeps the arm with lower ``rms_error`` than NSMC on both joints (or
        NSMC loses it)."""
        return self.ncsmc.kept and (not self.nsmc.kept or bool(np.all(self.rms_ratio < 1.0)))

    @property
    def holds(self) -> bool:
        """The paper's whole picture: all three parts."""
        return self.nsmc_saturates and self.ncsmc_cuts_tv and self.ncsmc_tracks_better

    @property
    def parts(self) -> dict[str, bool]:
        """The three parts by name: ``nsmc_saturates``, ``ncsmc_cuts_tv``,
        ``ncsmc_tracks_better``."""
        return {"nsmc_saturates": self.nsmc_saturates, "ncsmc_cuts_tv": self.ncsmc_cuts_tv,
                "ncsmc_tracks_better": self.ncsmc_tracks_better}

    def to_dict(self) -> dict[str, Any]:
        """A JSON-able summary: the parts, the thresholds and the numbers behind them
        (non-finite numbers as None; ``lost`` None or the reason)."""
        def num(x: np.ndarray) -> list[float | None]:
            return [float(v) if math.isfinite(v) else None for v in np.asarray(x, float)]

        runs = {name: {"rms_error": num(run.rms_error), "tv_rate": num(run.tv_rate),
                       "saturation_fraction": num(run.saturation), "lost": run.lost}
                for name, run in (("nsmc", self.nsmc), ("ncsmc", self.ncsmc))}
        return {**self.parts, "holds": self.holds, **runs,
                "tv_ratio": num(self.tv_ratio), "rms_ratio": num(self.rms_ratio),
                "thresholds": {"nsmc_saturates": NSMC_SATURATES,
                               "ncsmc_saturates_max": NCSMC_SATURATES_MAX, "tv_cut": TV_CUT}}


def paper_verdict(scenario: ScenarioSpec = "paper", duration: float = 10.0, *,
                  seed: int | None = 0) -> Verdict:
    """NSMC and NCSMC with the paper's gains (their defaults) on ``scenario`` (a built-in name,
    a .toml file or a Scenario) for ``duration`` [s], metrics on t >= 0: the three parts of
    the paper's verdict (module docstring). ``seed`` realises the scenario.

    Examples

    >>> from twolink_gym.verdict import paper_verdict
    >>> v = paper_verdict("paper")                 # two 10 s runs
    >>> v.parts
    {'nsmc_saturates': True, 'ncsmc_cuts_tv': True, 'ncsmc_tracks_better': True}
    >>> v.holds
    True
    >>> v.nsmc.saturation.round(2).tolist()        # part 1: NSMC on the torque limit
    [0.47, 0.0]
    >>> v.tv_ratio.round(2).tolist(), v.rms_ratio.round(2).tolist()   # NCSMC / NSMC
    ([0.71, 0.46], [0.26, 0.36])
    """
    scen = get_scenario(scenario)
    return Verdict(run_controller("nsmc", scen, duration, seed=seed),
                   run_controller("ncsmc", scen, duration, seed=seed))


def rank_key(run: Run) -> tuple[int, float, float, str]:
    """The ranking's sort key: kept arms first, by mean ``rms_error`` [rad], then mean
    ``tv_rate`` [N m/s]; lost arms last, the one lost latest first; then by name."""
    if run.kept:
        return (0, run.mean_rms_error, run.mean_tv_rate, run.controller)
    return (1, -(run.lost_at if run.lost_at is not None else 0.0), 0.0, run.controller)


def tracks_better(a: Run, b: Run) -> bool:
    """True if ``a`` tracks better than ``b`` by the ranking's rule: ``a`` keeps the arm and
    either ``b`` loses it or ``a``'s mean ``rms_error`` over the joints is lower."""
    return a.kept and (not b.kept or a.mean_rms_error < b.mean_rms_error)


def rank_controllers(scenario: ScenarioSpec = "paper", duration: float = 10.0,
                     t_start: float = 0.0, *, controllers: Sequence[str] = RANKED_CONTROLLERS,
                     seed: int | None = 0) -> list[Run]:
    """Every controller of ``controllers`` at its default gains on ``scenario`` for ``duration``
    [s], metrics on ``t >= t_start`` [s], sorted best first by :func:`rank_key`.

    The runs are the calls ``twolink reproduce`` makes (``simulate(name, scenario=...,
    duration=..., t_start=...)``, seed 0), so each :attr:`Run.metrics` equals its table's.
    """
    scen = get_scenario(scenario)
    if isinstance(controllers, str) or not controllers:
        raise InputError(f"controllers must be a non-empty list of names, got {controllers!r}")
    runs = [run_controller(c, scen, duration, t_start=t_start, seed=seed) for c in controllers]
    return sorted(runs, key=rank_key)


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else "lost"


def _pair(x: np.ndarray, spec: str) -> str:
    return " / ".join(_fmt(float(v), spec) for v in x)


def ranking_markdown(ranking: Sequence[Run]) -> str:
    """The ranking as a Markdown table, in the given order: mean ``rms_error`` [rad] and
    ``tv_rate`` [N m/s] over the joints, per-joint saturation fractions, and the lost arms."""
    lines = ["| rank | controller | rms_error, mean [rad] | tv_rate, mean [N m/s] "
             "| saturation j1 / j2 | arm |",
             "|---:|---|---:|---:|---:|---|"]
    for i, r in enumerate(ranking, 1):
        lines.append(f"| {i} | {r.label} | {_fmt(r.mean_rms_error, '.4f')} "
                     f"| {_fmt(r.mean_tv_rate, '.0f')} | {_pair(r.saturation, '.2f')} "
                     f"| {'kept' if r.kept else 'lost: ' + str(r.lost)} |")
    return "\n".join(lines)


def verdict_markdown(verdict: Verdict) -> str:
    """The three parts as a Markdown table, each with the numbers behind it (joint 1 / 2)."""
    v, n, c = verdict, verdict.nsmc, verdict.ncsmc

    def yes(b: bool) -> str:
        return "**holds**" if b else "does not hold"

    lost = "".join(f"; {r.label} lost the arm ({r.lost})" for r in (n, c) if not r.kept)
    rows = [
        ("NSMC saturates", v.nsmc_saturates,
         f"NSMC on the limit {_pair(n.saturation, '.2f')} of the time (joint 1 > "
         f"{NSMC_SATURATES:g})"),
        ("NCSMC cuts tv_rate", v.ncsmc_cuts_tv,
         f"NCSMC / NSMC tv_rate {_pair(v.tv_ratio, '.2f')} (<= {TV_CUT:g} on both joints), "
         f"NCSMC on the limit {_pair(c.saturation, '.2f')} (< {NCSMC_SATURATES_MAX:g})"),
        ("NCSMC tracks better", v.ncsmc_tracks_better,
         f"NCSMC / NSMC rms_error {_pair(v.rms_ratio, '.2f')} (< 1 on both joints); rms_error "
         f"NSMC {_pair(n.rms_error, '.3f')} rad, NCSMC {_pair(c.rms_error, '.3f')} rad"),
    ]
    lines = ["| part of the paper's verdict | on this scenario | numbers (joint 1 / joint 2) |",
             "|---|---|---|"]
    lines += [f"| {name} | {yes(ok)} | {text} |" for name, ok, text in rows]
    return "\n".join(lines) + (f"\n\n(nan / lost: {lost[2:]}.)" if lost else "")
