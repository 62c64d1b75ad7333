"""Which unknowns of the paper can reverse its NSMC-versus-NCSMC verdict?

The paper does not give its actuators' friction or inertia, how its velocity filter was
discretised, or which signal the filter acts on. This benchmark changes one of them at a time
from the default ``paper`` scenario, runs NSMC and NCSMC with the paper's gains (k1 = 580,
k2 = 50, Kr = 30, mu1 = mu2 = 40) for 10 s on the default sinusoid (metrics on t >= 0), and
states for each row the three parts of the paper's picture, as defined (with the thresholds
``NSMC_SATURATES``, ``NCSMC_SATURATES_MAX``, ``TV_CUT`` and their reasons) in
:mod:`twolink_gym.verdict`:

1. **NSMC saturates**: joint 1 on the 40 N m limit more than 10 % of the time.
2. **NCSMC cuts tv_rate**: under 1 % saturation and at most 0.9x NSMC's ``tv_rate``, on both
   joints.
3. **NCSMC tracks better**: lower ``rms_error`` than NSMC on both joints.

A run that loses the arm (the scenario's ``[limits]``) fails every part it enters. The
filter-on-the-angle rows are also run with the limits switched off, to show what the arm does
when nothing stops it (peak joint speed in the table).

Each row also runs **PD + gravity** at its default gains, the field's best tracker on the
default rig, and states whether it tracks better than NCSMC by the ranking's rule
(:func:`twolink_gym.verdict.tracks_better`: lower mean ``rms_error`` over the joints). Its
default gains fall into a saturated limit cycle when friction is low; a second table runs PD +
gravity and NCSMC over Coulomb friction alone (the Coulomb rows of the first table and
``FRICTION_SWEEP``) to show where.

A third table runs the paper's verdict against **the loop's effects** (docs/model.md, "The
loop's effects"): a loop delay of 0, 1 and 2 control periods (``[timing] delay_us``), crossed
with the measurement noise of ``LOOP_NOISE`` (white noise on the angle before the Hall
quantisation, in Hall quanta; on the filtered speed the law uses, in rad/s), and 3, 4 and 6
periods without noise, for SMC, NSMC, NCSMC and PD + gravity at their default gains (the
paper's for NSMC and NCSMC). Noisy rows run ``LOOP_SEEDS`` (each seed its own noise) and
count the seeds where each verdict holds; a controller *breaks* where it loses the arm or
tracks worse than ``BREAK_RMS`` on a joint.

    python benchmarks/bench_reversal.py [--out benchmarks/REVERSAL.md] [--duration 10]

``compute_row`` / ``CASES`` are shared with tests/test_claims.py, which pins the verdicts, and
tests/test_verdict.py pins PD + gravity's dependence on friction.
"""

from __future__ import annotations

import argparse
import datetime
import math
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

import twolink_gym as tg
from twolink_gym.errors import InputError
from twolink_gym.files import atomic_write_text, output_file
from twolink_gym.verdict import (
    CONTROLLER_LABELS,
    NCSMC_SATURATES_MAX,
    NSMC_SATURATES,
    TV_CUT,
    Run,
    Verdict,
    run_controller,
    tracks_better,
)

__all__ = ["NSMC_SATURATES", "NCSMC_SATURATES_MAX", "TV_CUT", "NO_LIMITS", "Case", "CASES",
           "CASE_BY_KEY", "FRICTION_SWEEP", "Run", "Row", "FrictionPoint", "run_case",
           "compute_row", "friction_sweep", "table", "friction_table", "main",
           "LoopCase", "LOOP_CASES", "LOOP_SEEDS", "LOOP_CONTROLLERS", "BREAK_RMS", "LoopRow",
           "compute_loop_row", "loop_table"]

NO_LIMITS = {"max_error": math.inf, "max_speed": math.inf}


@dataclass(frozen=True)
class Case:
    """One change from the default ``paper`` scenario (``changes`` as for Scenario.replace)."""

    key: str
    unknown: str
    label: str
    changes: dict[str, dict[str, Any]] = field(default_factory=dict)

    def scenario(self) -> tg.Scenario:
        return tg.get_scenario("paper").replace(**{k: dict(v) for k, v in self.changes.items()})

    @property
    def coulomb(self) -> float | None:
        """The Coulomb friction [N m] this case sets (the default's for ``default``), or None
        if it changes something else."""
        if self.key == "default":
            return float(np.max(self.scenario().actuator.coulomb))
        fc = self.changes.get("actuator", {}).get("coulomb")
        return None if fc is None else float(fc)


def _act(**kw: Any) -> dict[str, dict[str, Any]]:
    return {"actuator": kw}


def _sens(limits: bool = True, **kw: Any) -> dict[str, dict[str, Any]]:
    return {"sensing": kw} if limits else {"sensing": kw, "limits": dict(NO_LIMITS)}


CASES: tuple[Case, ...] = (
    Case("default", "none", "default `paper` (Fc = 1.0 N m, J = 0.214 kg m^2, ZOH, filter on "
         "velocity)"),
    Case("coulomb_0", "Coulomb friction", "Fc = 0 N m", _act(coulomb=0.0)),
    Case("coulomb_0.5", "Coulomb friction", "Fc = 0.5 N m", _act(coulomb=0.5)),
    Case("coulomb_2", "Coulomb friction", "Fc = 2.0 N m", _act(coulomb=2.0)),
    Case("coulomb_3.4", "Coulomb friction", "Fc = 3.4 N m (the gear's breakaway torque)",
         _act(coulomb=3.4)),
    Case("inertia_0.135", "rotor inertia", "J = 0.135 kg m^2 (rotor alone, no wave generator)",
         _act(rotor_inertia=0.135)),
    Case("tustin", "filter discretisation", "Tustin instead of ZOH",
         _sens(discretization="tustin")),
    Case("filter_angle", "filtered signal", "filter on angle and velocity",
         _sens(filter_angle=True)),
    Case("filter_angle_nolimits", "filtered signal",
         "filter on angle and velocity, lost-arm limits off", _sens(False, filter_angle=True)),
    Case("filter_angle_only", "filtered signal", "filter on the angle only (raw velocity)",
         _sens(filter_angle=True, filter_velocity=False)),
    Case("filter_angle_only_nolimits", "filtered signal",
         "filter on the angle only, lost-arm limits off",
         _sens(False, filter_angle=True, filter_velocity=False)),
    Case("no_filter", "filtered signal", "no filter (raw Hall angle, raw backward difference)",
         _sens(filter_velocity=False)),
)
"""The verdict table's rows (tests/test_claims.py pins a verdict for each)."""
CASE_BY_KEY = {c.key: c for c in CASES}

FRICTION_SWEEP: tuple[Case, ...] = tuple(
    Case(f"coulomb_{fc:g}", "Coulomb friction", f"Fc = {fc:g} N m", _act(coulomb=fc))
    for fc in (0.25, 0.75, 0.8, 1.5))
"""Further Coulomb friction levels [N m] for the PD + gravity table only: around PD +
gravity's switch from its limit cycle to smooth tracking (0.75-0.8) and where NCSMC's joint 1
overtakes it (1.5)."""


@dataclass(frozen=True, eq=False)
class Row(Verdict):
    """A case's NSMC and NCSMC runs with the verdict's three parts, and PD + gravity's run."""

    case: Case
    pd: Run | None = None

    @property
    def pd_tracks_better(self) -> bool:
        """PD + gravity tracks better than NCSMC (lower mean rms_error over the joints)."""
        return self.pd is not None and tracks_better(self.pd, self.ncsmc)


def run_case(controller: str, case: Case, duration: float = 10.0) -> Run:
    """``controller`` at its default gains (the paper's, for NSMC and NCSMC) on ``case``'s
    scenario for ``duration`` [s], metrics on t >= 0."""
    return run_controller(controller, case.scenario(), duration)


def compute_row(case: Case | str, duration: float = 10.0) -> Row:
    """Run NSMC, NCSMC and PD + gravity on one case (a Case or its key of ``CASES`` or
    ``FRICTION_SWEEP``) and return the row with its verdicts."""
    c = _case(case)
    scen = c.scenario()
    return Row(run_controller("nsmc", scen, duration), run_controller("ncsmc", scen, duration),
               c, run_controller("pd", scen, duration))


def _case(case: Case | str) -> Case:
    if isinstance(case, Case):
        return case
    by_key = {**CASE_BY_KEY, **{c.key: c for c in FRICTION_SWEEP}}
    if case not in by_key:
        raise InputError(f"case must be one of {sorted(by_key)}, got {case!r}")
    return by_key[case]


@dataclass(frozen=True, eq=False)
class FrictionPoint:
    """PD + gravity and NCSMC at default gains at one Coulomb friction ``coulomb`` [N m]."""

    coulomb: float
    pd: Run
    ncsmc: Run

    @property
    def rms_ratio(self) -> float:
        """PD + gravity's mean rms_error over NCSMC's (inf / nan when a run was lost)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return float(np.float64(self.pd.mean_rms_error) / self.ncsmc.mean_rms_error)

    @property
    def pd_tracks_better(self) -> bool:
        return tracks_better(self.pd, self.ncsmc)


def friction_sweep(rows: list[Row], duration: float = 10.0) -> list[FrictionPoint]:
    """PD + gravity against NCSMC over Coulomb friction: the Coulomb rows of ``rows`` (and the
    default's 1.0 N m) plus the cases of ``FRICTION_SWEEP``, sorted by friction."""
    points = [FrictionPoint(fc, r.pd, r.ncsmc) for r in rows
              if r.pd is not None and (fc := r.case.coulomb) is not None]
    for c in FRICTION_SWEEP:
        scen = c.scenario()
        points.append(FrictionPoint(c.coulomb or 0.0, run_controller("pd", scen, duration),
                                    run_controller("ncsmc", scen, duration)))
    return sorted(points, key=lambda p: p.coulomb)


# --- the verdict against the loop's effects -----------------------------------------------------

LOOP_CONTROLLERS = ("smc", "nsmc", "ncsmc", "pd")
"""The controllers of the loop-effects table, at their default gains (the paper's for NSMC and
NCSMC)."""

LOOP_SEEDS = (0, 1, 2)
"""The seeds of a noisy row: each its own noise (the world's seed keys it, docs/model.md)."""

BREAK_RMS = 0.3
"""A controller breaks where it loses the arm or its ``rms_error`` exceeds this [rad] on a
joint: about 17 degrees, a third above the loosest tracking of the four at the paper's
setting (SMC's joint 2, 0.225 rad)."""

HALL_QUANTUM = float(tg.get_scenario("paper").hall_resolution)
"""The paper scenario's Hall resolution [rad] (1.309 mrad): the unit of the angle noise."""

LOOP_DELAYS = (0, 1, 2)
"""Loop delays of the table [control periods of 1250 us]."""

LOOP_NOISE = (("no noise", 0.0, 0.0), ("angle noise 2 quanta", 2.0, 0.0),
              ("speed noise 0.5 rad/s", 0.0, 0.5), ("both", 2.0, 0.5))
"""(label, angle noise [Hall quanta], speed noise [rad/s]): a standard deviation of two Hall
quanta jitters the angle's edges by a count or two (a noisy encoder line); 0.5 rad/s on the
filtered speed is about three times what the filter leaves of the raw speed's quantum (1.309
rad/s, white over the 1 kHz samples, through the 30 rad/s filter: about 0.16 rad/s)."""


@dataclass(frozen=True)
class LoopCase:
    """One row of the loop-effects table: ``delay_periods`` control periods of loop delay,
    angle noise ``angle_quanta`` [Hall quanta] and speed noise ``speed_noise`` [rad/s]."""

    delay_periods: int
    noise_label: str
    angle_quanta: float
    speed_noise: float

    @property
    def key(self) -> str:
        return f"delay_{self.delay_periods}_{self.noise_label.split()[0]}"

    @property
    def noisy(self) -> bool:
        return self.angle_quanta > 0 or self.speed_noise > 0

    def scenario(self) -> tg.Scenario:
        paper = tg.get_scenario("paper")
        return paper.replace(
            timing={"delay_us": self.delay_periods * paper.timing.control_period_us},
            sensing={"angle_noise": self.angle_quanta * HALL_QUANTUM,
                     "speed_noise": self.speed_noise})


LOOP_BREAK_DELAYS = (3, 4, 6)
"""Longer delays [control periods], without noise: where the controllers break."""

LOOP_CASES: tuple[LoopCase, ...] = tuple(LoopCase(d, lab, a, v) for d in LOOP_DELAYS
                                         for lab, a, v in LOOP_NOISE) + tuple(
    LoopCase(d, *LOOP_NOISE[0]) for d in LOOP_BREAK_DELAYS)
"""The rows of the loop-effects table: every delay of ``LOOP_DELAYS`` with every noise of
``LOOP_NOISE``, then the delays of ``LOOP_BREAK_DELAYS`` without noise."""


@dataclass(frozen=True, eq=False)
class LoopRow:
    """One loop case's runs: ``runs[controller]`` one Run per seed (one seed without noise)."""

    case: LoopCase
    runs: dict[str, list[Run]]

    def verdicts(self) -> list[Verdict]:
        return [Verdict(a, b) for a, b in zip(self.runs["nsmc"], self.runs["ncsmc"],
                                              strict=True)]

    def count(self, part: str) -> int:
        """Seeds where the verdict's ``part`` (a Verdict property) holds."""
        return sum(bool(getattr(v, part)) for v in self.verdicts())

    def broken(self, controller: str) -> int:
        """Seeds where ``controller`` lost the arm or tracked worse than BREAK_RMS."""
        return sum((not r.kept) or bool(np.any(r.rms_error > BREAK_RMS))
                   for r in self.runs[controller])

    def mean(self, controller: str, metric: str) -> np.ndarray:
        """The seeds' mean of a Run field (inf if any seed lost the arm)."""
        return np.mean([np.asarray(getattr(r, metric), float) for r in self.runs[controller]],
                       axis=0)


def compute_loop_row(case: LoopCase, duration: float = 10.0,
                     seeds: tuple[int, ...] = LOOP_SEEDS) -> LoopRow:
    """Every controller of ``LOOP_CONTROLLERS`` on ``case`` (each seed of ``seeds`` when it is
    noisy, seed 0 otherwise)."""
    scen = case.scenario()
    use = seeds if case.noisy else (0,)
    return LoopRow(case, {c: [run_controller(c, scen, duration, seed=sd) for sd in use]
                          for c in LOOP_CONTROLLERS})


# Like the friction table, without outer pipes: the lines starting with "| " are the verdict
# table's alone.
LOOP_HEADER = (
    "delay [periods] | noise | SMC rms [rad] | NSMC rms [rad] | NCSMC rms [rad] "
    "| PD rms [rad] | SMC tv [N m/s] | NSMC tv [N m/s] | NCSMC tv [N m/s] | PD tv [N m/s] "
    "| NSMC sat. | NCSMC sat. | NCSMC / NSMC tv | NSMC saturates | NCSMC cuts tv "
    "| NCSMC tracks better | paper's picture | broken (lost or rms > "
    f"{BREAK_RMS:g} rad)\n"
    "---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: "
    "| :-: | :-: | :-: | :-: | ---"
)


def _count(n: int, of: int) -> str:
    if of == 1:
        return _yes(bool(n))
    return f"**{n}/{of}**" if n == of else f"{n}/{of}"


def format_loop_row(row: LoopRow) -> str:
    """One line of the loop-effects table (seed means; verdicts counted over the seeds)."""
    n = len(row.runs["nsmc"])
    c = row.case
    ratios = np.array([v.tv_ratio for v in row.verdicts()])
    ratio = (_pair(np.mean(ratios, axis=0), ".2f") if np.all(np.isfinite(ratios))
             else "lost")
    broken = [f"{CONTROLLER_LABELS.get(k, k)}" + (f" {b}/{n}" if n > 1 else "")
              for k in LOOP_CONTROLLERS if (b := row.broken(k))]
    cells = [str(c.delay_periods), c.noise_label,
             *(_pair(row.mean(k, "rms_error"), ".3f") for k in LOOP_CONTROLLERS),
             *(_pair(row.mean(k, "tv_rate"), ".0f") for k in LOOP_CONTROLLERS),
             _pair(row.mean("nsmc", "saturation"), ".2f"),
             _pair(row.mean("ncsmc", "saturation"), ".2f"), ratio,
             _count(row.count("nsmc_saturates"), n), _count(row.count("ncsmc_cuts_tv"), n),
             _count(row.count("ncsmc_tracks_better"), n), _count(row.count("holds"), n),
             ", ".join(broken) or "none"]
    return " | ".join(cells)


def loop_table(rows: list[LoopRow]) -> str:
    """The loop-effects table, then notes on lost arms."""
    notes = []
    for r in rows:
        for k in LOOP_CONTROLLERS:
            lost = [f"seed {sd}: {run.lost}" for sd, run in zip(
                LOOP_SEEDS if r.case.noisy else (0,), r.runs[k], strict=True) if run.lost]
            if lost:
                notes.append(f"- delay {r.case.delay_periods}, {r.case.noise_label}: "
                             f"{CONTROLLER_LABELS.get(k, k)} lost the arm ({'; '.join(lost)}).")
    return "\n".join([LOOP_HEADER, *(format_loop_row(r) for r in rows)]) + (
        "\n\n" + "\n".join(notes) if notes else "")


def _pair(x: np.ndarray, fmt: str) -> str:
    return " / ".join("lost" if not np.isfinite(v) else format(v, fmt) for v in x)


def _yes(b: bool) -> str:
    return "**yes**" if b else "no"


HEADER = (
    "| unknown | setting | NSMC rms [rad] | NCSMC rms [rad] | NSMC tv [N m/s] "
    "| NCSMC tv [N m/s] | NSMC sat. | NCSMC sat. | peak speed NSMC / NCSMC [rad/s] "
    "| NSMC saturates | NCSMC cuts tv (both joints) | NCSMC tracks better | paper's picture "
    "| PD rms [rad] | PD tv [N m/s] | PD sat. | PD tracks better than NCSMC (mean rms ratio) |\n"
    "|---|---|---:|---:|---:|---:|---:|---:|---:|:-:|:-:|:-:|:-:|---:|---:|---:|:-:|"
)


def _pd_cells(row: Row) -> list[str]:
    if row.pd is None:
        return ["", "", "", ""]
    pd = row.pd
    ratio = FrictionPoint(0.0, pd, row.ncsmc).rms_ratio
    both_kept = pd.kept and row.ncsmc.kept
    return [_pair(pd.rms_error, ".3f"), _pair(pd.tv_rate, ".0f"), _pair(pd.saturation, ".2f"),
            _yes(row.pd_tracks_better) + (f" ({ratio:.2f})" if both_kept else "")]


def format_row(row: Row) -> str:
    cells = [row.case.unknown, row.case.label,
             _pair(row.nsmc.rms_error, ".3f"), _pair(row.ncsmc.rms_error, ".3f"),
             _pair(row.nsmc.tv_rate, ".0f"), _pair(row.ncsmc.tv_rate, ".0f"),
             _pair(row.nsmc.saturation, ".2f"), _pair(row.ncsmc.saturation, ".2f"),
             f"{row.nsmc.peak_speed:.1f} / {row.ncsmc.peak_speed:.1f}",
             _yes(row.nsmc_saturates),
             _yes(row.ncsmc_cuts_tv) + (f" ({_pair(row.tv_ratio, '.2f')})"
                                        if np.all(np.isfinite(row.tv_ratio)) else ""),
             _yes(row.ncsmc_tracks_better),
             "holds" if row.holds else "**reversed / lost**", *_pd_cells(row)]
    return "| " + " | ".join(cells) + " |"


def lost_notes(rows: list[Row]) -> list[str]:
    out = []
    for r in rows:
        for name, run in (("NSMC", r.nsmc), ("NCSMC", r.ncsmc), ("PD + gravity", r.pd)):
            if run is not None and run.lost:
                out.append(f"- {r.case.label}: {name} lost the arm ({run.lost}).")
    return out


def table(rows: list[Row]) -> str:
    """The verdict table: a header and one row per case, then notes on lost arms."""
    lines = [HEADER, *(format_row(r) for r in rows)]
    notes = lost_notes(rows)
    return "\n".join(lines) + ("\n\n" + "\n".join(notes) if notes else "")


# The friction table is written without outer pipes (valid GitHub Markdown), so that the lines
# starting with "| " are the verdict table's alone.
FRICTION_HEADER = (
    "Fc [N m] | PD rms [rad] | PD tv [N m/s] | PD sat. | NCSMC rms [rad] | NCSMC tv [N m/s] "
    "| NCSMC sat. | PD / NCSMC mean rms | PD tracks better than NCSMC\n"
    "---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | :-:"
)


def friction_table(points: list[FrictionPoint]) -> str:
    """PD + gravity against NCSMC over Coulomb friction, one line per level."""
    lines = [FRICTION_HEADER]
    for p in points:
        lines.append(" | ".join([
            f"{p.coulomb:g}", _pair(p.pd.rms_error, ".3f"), _pair(p.pd.tv_rate, ".0f"),
            _pair(p.pd.saturation, ".2f"), _pair(p.ncsmc.rms_error, ".3f"),
            _pair(p.ncsmc.tv_rate, ".0f"), _pair(p.ncsmc.saturation, ".2f"),
            f"{p.rms_ratio:.2f}" if p.pd.kept and p.ncsmc.kept else "lost",
            _yes(p.pd_tracks_better)]))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the tables (Markdown) to this file")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run (10)")
    ap.add_argument("--no-loop", action="store_true",
                    help="leave out the loop-effects table (delay and noise)")
    args = ap.parse_args(argv)
    if not (args.duration > 0 and math.isfinite(args.duration)):
        ap.error(f"--duration must be a finite number > 0, got {args.duration}")
    if args.out is not None:
        try:  # check the output file before any work (creating its folder if needed)
            output_file(args.out, "--out")
        except ValueError as exc:
            ap.error(str(exc))
    t0 = time.perf_counter()
    rows = [compute_row(c, args.duration) for c in CASES]
    points = friction_sweep(rows, args.duration)
    text = table(rows)
    sweep = friction_table(points)
    loop_rows = [] if args.no_loop else [compute_loop_row(c, args.duration) for c in LOOP_CASES]
    loop = loop_table(loop_rows) if loop_rows else ""
    elapsed = time.perf_counter() - t0
    n_runs = 3 * len(rows) + 2 * len(FRICTION_SWEEP) + sum(
        len(runs) for r in loop_rows for runs in r.runs.values())
    print(text + "\n\n" + sweep + ("\n\n" + loop if loop else ""))
    print(f"\n({elapsed:.1f} s, {n_runs} runs)")
    if args.out:
        cmd = "python benchmarks/bench_reversal.py --out " + args.out
        if args.duration != 10.0:
            cmd += f" --duration {args.duration:g}"
        atomic_write_text(args.out, (
            "# What can reverse the paper's NSMC-versus-NCSMC verdict\n\n"
            f"Made by `{cmd}` on {datetime.date.today().isoformat()} ({elapsed:.1f} s, "
            f"{n_runs} runs). NSMC and NCSMC with the paper's gains, PD + gravity at its "
            f"default gains, default sinusoid, {args.duration:g} s, "
            "metrics on t >= 0. One change at a time from the default `paper` scenario. Cells "
            "are joint 1 / joint 2; tv = `tv_rate`, sat. = `saturation_fraction` (40 N m "
            "limit); \"lost\" = the run lost the arm (the scenario's `[limits]`) and its "
            "metrics are inf. The verdicts (definitions and thresholds in "
            f"`twolink_gym/verdict.py`): NSMC saturates = joint-1 saturation > {NSMC_SATURATES}; "
            f"NCSMC cuts tv = no saturation above {NCSMC_SATURATES_MAX} and tv_rate <= {TV_CUT} "
            "x NSMC's on both joints (the ratios in brackets); NCSMC tracks better = lower "
            "rms_error on both joints. The paper's picture is all three. PD tracks better than "
            "NCSMC = lower rms_error averaged over the joints (the ranking's rule; PD / NCSMC "
            "ratio in brackets).\n\n" + text + "\n\n"
            "## PD + gravity against NCSMC over Coulomb friction\n\n"
            "Both at their default gains (NCSMC: the paper's), Coulomb friction changed alone "
            "(the Coulomb rows above, the default's 1.0 N m, and "
            + ", ".join(f"{c.coulomb:g}" for c in FRICTION_SWEEP) + " N m).\n\n"
            + sweep + "\n" + ("" if not loop else (
                "\n## The verdict against the loop's delay and measurement noise\n\n"
                "SMC, NSMC, NCSMC (the paper's gains) and PD + gravity (default gains) on "
                "`paper` with a loop delay (`[timing] delay_us`, in control periods of "
                "1250 us) and white measurement noise (`[sensing] angle_noise` in Hall quanta "
                f"of {1e3 * HALL_QUANTUM:.3f} mrad, before the quantisation; `speed_noise` on "
                "the filtered speed), docs/model.md \"The loop's effects\". Noisy rows: seeds "
                + ", ".join(str(x) for x in LOOP_SEEDS) + " (each its own noise); cells are "
                "the seeds' means, verdicts count the seeds where they hold (bold: all). "
                f"Broken = lost the arm or rms_error > {BREAK_RMS:g} rad on a joint (the count "
                "of seeds).\n\n" + loop + "\n"))))
    return 0


if __name__ == "__main__":
    sys.exit(main())
