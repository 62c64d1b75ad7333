"""Which unknowns of the paper can reverse its NSMC-versus-NCSMC verdict?

The paper does not give its actuators' friction or inertia, how its velocity filter was
discretised, or which signal the filter acts on. This benchmark changes one of them at a time
from the default ``paper`` scenario, runs NSMC and NCSMC with the paper's gains (k1 = 580,
k2 = 50, Kr = 30, mu1 = mu2 = 40) for 10 s on the default sinusoid (metrics on t >= 0), and
states for each row the three parts of the paper's picture:

1. **NSMC saturates**: NSMC keeps the arm and its joint-1 torque sits on the 40 N m limit more
   than ``NSMC_SATURATES`` (10 %) of the time. Where NSMC falls into its limit cycle between the
   limits it saturates 24-55 % of the time (benchmarks/CALIBRATION.md); where friction damps
   the cycle, at most 1 %. 10 % lies between, a factor 2.4 below the one and 10 above the other.
2. **NCSMC cuts tv_rate**: NCSMC keeps the arm, saturates less than ``NCSMC_SATURATES_MAX`` (1 %)
   of the time on both joints (the paper: the torque no longer hits the limit), and its
   ``tv_rate`` is at most ``TV_CUT`` (0.9) times NSMC's on BOTH joints. The 10 % margin keeps a
   difference that a small change of friction flips (ratios 0.93-1.03 at 0.5 N m) from counting.
3. **NCSMC tracks better**: NCSMC keeps the arm and its ``rms_error`` is below NSMC's on both
   joints.

A run that loses the arm (the scenario's ``[limits]``) fails every part it enters. The
filter-on-the-angle rows are also run with the limits switched off, to show what the arm does
when nothing stops it (peak joint speed in the table).

    python benchmarks/bench_reversal.py [--out benchmarks/REVERSAL.md]

``compute_row`` / ``CASES`` are shared with tests/test_claims.py, which pins the verdicts.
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
from twolink_gym.files import atomic_write_text, output_file

NSMC_SATURATES = 0.10       # NSMC's joint-1 saturation fraction above this: "NSMC saturates"
NCSMC_SATURATES_MAX = 0.01  # NCSMC's saturation fraction below this on both joints: "it does not"
TV_CUT = 0.90               # NCSMC tv_rate <= TV_CUT x NSMC's on both joints: "cuts tv_rate"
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
CASE_BY_KEY = {c.key: c for c in CASES}


@dataclass(frozen=True)
class Run:
    """One controller's run of a case: per-joint metrics (inf when lost) and the peak speed."""

    rms_error: np.ndarray
    tv_rate: np.ndarray
    saturation: np.ndarray
    peak_speed: float
    lost: str | None  # None, or "reason at t s"


@dataclass(frozen=True)
class Row:
    """A case's NSMC and NCSMC runs and the three verdicts (module docstring)."""

    case: Case
    nsmc: Run
    ncsmc: Run

    @property
    def nsmc_saturates(self) -> bool:
        return self.nsmc.lost is None and bool(self.nsmc.saturation[0] > NSMC_SATURATES)

    @property
    def tv_ratio(self) -> np.ndarray:
        with np.errstate(invalid="ignore"):  # lost runs: inf / inf -> nan, shown as "lost"
            return self.ncsmc.tv_rate / self.nsmc.tv_rate

    @property
    def rms_ratio(self) -> np.ndarray:
        with np.errstate(invalid="ignore"):
            return self.ncsmc.rms_error / self.nsmc.rms_error

    @property
    def ncsmc_cuts_tv(self) -> bool:
        both_kept = self.nsmc.lost is None and self.ncsmc.lost is None
        return (both_kept and bool(np.all(self.ncsmc.saturation < NCSMC_SATURATES_MAX))
                and bool(np.all(self.tv_ratio <= TV_CUT)))

    @property
    def ncsmc_tracks_better(self) -> bool:
        return self.ncsmc.lost is None and (
            self.nsmc.lost is not None or bool(np.all(self.rms_ratio < 1.0)))

    @property
    def holds(self) -> bool:
        """The paper's whole picture: all three verdicts."""
        return self.nsmc_saturates and self.ncsmc_cuts_tv and self.ncsmc_tracks_better


def run_case(controller: str, case: Case, duration: float = 10.0) -> Run:
    """NSMC or NCSMC with the paper's gains on ``case``'s scenario for ``duration`` [s]."""
    r = tg.simulate(controller, scenario=case.scenario(), duration=duration)
    m = r.metrics
    lost = None if not r.diverged else f"{r.diverged_reason} at {r.diverged_at:.2f} s"
    return Run(np.asarray(m["rms_error"], float), np.asarray(m["tv_rate"], float),
               np.asarray(m["saturation_fraction"], float),
               float(np.max(np.abs(r.dq))) if len(r.dq) else 0.0, lost)


def compute_row(case: Case | str, duration: float = 10.0) -> Row:
    """Run NSMC and NCSMC on one case (a Case or its key) and return the row with its verdicts."""
    c = CASE_BY_KEY[case] if isinstance(case, str) else case
    return Row(c, run_case("nsmc", c, duration), run_case("ncsmc", c, duration))


def _pair(x: np.ndarray, fmt: str) -> str:
    return " / ".join("lost" if not np.isfinite(v) else format(v, fmt) for v in x)


def _yes(b: bool) -> str:
    return "**yes**" if b else "no"


HEADER = (
    "| unknown | setting | NSMC rms [rad] | NCSMC rms [rad] | NSMC tv [N m/s] "
    "| NCSMC tv [N m/s] | NSMC sat. | NCSMC sat. | peak speed NSMC / NCSMC [rad/s] "
    "| NSMC saturates | NCSMC cuts tv (both joints) | NCSMC tracks better | paper's picture |\n"
    "|---|---|---:|---:|---:|---:|---:|---:|---:|:-:|:-:|:-:|:-:|"
)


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
             "holds" if row.holds else "**reversed / lost**"]
    return "| " + " | ".join(cells) + " |"


def lost_notes(rows: list[Row]) -> list[str]:
    out = []
    for r in rows:
        for name, run in (("NSMC", r.nsmc), ("NCSMC", r.ncsmc)):
            if run.lost:
                out.append(f"- {r.case.label}: {name} lost the arm ({run.lost}).")
    return out


def table(rows: list[Row]) -> str:
    lines = [HEADER, *(format_row(r) for r in rows)]
    notes = lost_notes(rows)
    return "\n".join(lines) + ("\n\n" + "\n".join(notes) if notes else "")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the table (Markdown) to this file")
    ap.add_argument("--duration", type=float, default=10.0, help="seconds per run (10)")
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
    text = table(rows)
    elapsed = time.perf_counter() - t0
    print(text)
    print(f"\n({elapsed:.1f} s, {2 * len(rows)} runs)")
    if args.out:
        cmd = "python benchmarks/bench_reversal.py --out " + args.out
        if args.duration != 10.0:
            cmd += f" --duration {args.duration:g}"
        atomic_write_text(args.out, (
            "# What can reverse the paper's NSMC-versus-NCSMC verdict\n\n"
            f"Made by `{cmd}` on {datetime.date.today().isoformat()} ({elapsed:.1f} s). "
            f"NSMC and NCSMC with the paper's gains, default sinusoid, {args.duration:g} s, "
            "metrics on t >= 0. One change at a time from the default `paper` scenario. Cells "
            "are joint 1 / joint 2; tv = `tv_rate`, sat. = `saturation_fraction` (40 N m "
            "limit); \"lost\" = the run lost the arm (the scenario's `[limits]`) and its "
            "metrics are inf. The verdicts (definitions and thresholds in the script's "
            f"docstring): NSMC saturates = joint-1 saturation > {NSMC_SATURATES}; NCSMC cuts "
            f"tv = no saturation above {NCSMC_SATURATES_MAX} and tv_rate <= {TV_CUT} x NSMC's "
            "on both joints (the ratios in brackets); NCSMC tracks better = lower rms_error "
            "on both joints. The paper's picture is all three.\n\n" + text + "\n"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
