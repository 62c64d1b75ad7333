"""How long ``twolink identify`` takes on a 30 s log, and how close it gets, on ten worlds.

Each world is the ``paper`` scenario with known actuator parameters and payload (Coulomb
friction 0-3.5 N m, rotor inertia 0.1-0.4 kg m^2, payload 0-0.3 kg, viscous 0.05-0.4 N m s/rad,
two of them different per joint), run for 30 s under NCSMC or PD + gravity on the excitation of
``twolink identify --design`` (designed for the nominal arm: the user does not know the truth),
logged as a rig would log it (Hall-quantised angles, applied torques). The identification is
the command's (linear fit, refinement, held-out check, verdict, figures). Printed and recorded
per world: the wall time of the fit, of the refinement and of the whole command [s], each
parameter's relative error (payload: absolute, in kg), the held-out angle error of the fitted
and of the base scenario, and whether the verdict on the fitted rig equals the true world's.

``--three-logs``: the rigid model's case instead -- three 10 s logs at 500 Hz of one general
arm (distributed links, a motor's mass at the elbow, payload, per-joint friction; two runs
about the horizontal, one about the hanging position, PD + gravity on the designed
excitations, Hall-quantised angles), written as CSV files and fitted together by
``identify(LOGS, ...)`` with its defaults (least squares, refinement, the held-out 20 % of
each, verdict, figures), ``--repeats`` times after one untimed warm-up call. Recorded: the
wall time of each call (median, min, max), the process CPU time, the cores other processes
used meanwhile and the load average, the time per step, and the fitted base parameters'
errors. With ``--out`` it replaces (or appends) its own section of the file, keeping the rest.

    python benchmarks/bench_identify.py [--out benchmarks/IDENTIFY.md] [--quick]
    python benchmarks/bench_identify.py --three-logs [--repeats 5] [--out benchmarks/IDENTIFY.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import math
import os
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import twolink_gym as tg
from twolink_gym.bench.common import cpu_model, cpu_snapshot, git_commit, other_cores
from twolink_gym.files import atomic_write_text, output_file
from twolink_gym.identify import identify
from twolink_gym.identify.baseparams import BASE_NAMES, base_of_scenario
from twolink_gym.identify.design import design_excitation
from twolink_gym.identify.regressor import PARAM_NAMES
from twolink_gym.riglog import log_from_rollout, write_log
from twolink_gym.verdict import paper_verdict

DURATION = 30.0
"""Seconds of each log."""


@dataclass(frozen=True)
class World:
    """A rig with known parameters: per joint rotor inertia [kg m^2], viscous [N m s/rad] and
    Coulomb [N m] friction (a number: both joints), the tip payload [kg], and the controller
    that ran the logged excitation."""

    name: str
    rotor_inertia: float | tuple[float, float]
    viscous: float | tuple[float, float]
    coulomb: float | tuple[float, float]
    payload: float
    controller: str = "ncsmc"

    def scenario(self) -> tg.Scenario:
        """The ``paper`` scenario with these parameters."""
        return tg.get_scenario("paper").replace(
            name=self.name, payload=self.payload,
            actuator=dict(rotor_inertia=self.rotor_inertia, viscous=self.viscous,
                          coulomb=self.coulomb))

    def truth(self) -> dict[str, float]:
        """The true value of every parameter of ``PARAM_NAMES``."""
        out = {"payload": float(self.payload)}
        for field in ("rotor_inertia", "viscous", "coulomb"):
            pair = np.broadcast_to(np.asarray(getattr(self, field), dtype=float), (2,))
            for j in range(2):
                out[f"{field}_{j + 1}"] = float(pair[j])
        return out


WORLDS: tuple[World, ...] = (
    World("w01-ncsmc", 0.30, 0.20, 2.0, 0.20, "ncsmc"),
    World("w02-ncsmc-frictionless", 0.10, 0.10, 0.0, 0.00, "ncsmc"),
    World("w03-ncsmc-heavy", 0.40, 0.30, 3.5, 0.30, "ncsmc"),
    World("w04-pd-default", 0.214, 0.30, 1.0, 0.10, "pd"),
    World("w05-ncsmc-light", 0.15, 0.15, 0.5, 0.05, "ncsmc"),
    World("w06-pd", 0.25, 0.40, 3.0, 0.25, "pd"),
    World("w07-pd", 0.35, 0.10, 1.5, 0.00, "pd"),
    World("w08-pd", 0.10, 0.25, 2.5, 0.30, "pd"),
    World("w09-ncsmc-per-joint", (0.20, 0.30), (0.20, 0.30), (1.0, 2.0), 0.15, "ncsmc"),
    World("w10-pd-per-joint", (0.40, 0.15), (0.05, 0.20), (0.0, 3.0), 0.20, "pd"),
)
"""The ten worlds (tests/test_identify.py runs some of them)."""

ABS_FLOOR: dict[str, float] = {"rotor_inertia": 0.005, "viscous": 0.01, "coulomb": 0.05,
                               "payload": 0.01}
"""Where the truth is zero or small, an error below this counts as within tolerance: kg m^2,
N m s/rad, N m, kg."""


def excitation(duration: float = DURATION) -> tg.Trajectory:
    """The designed excitation for the nominal ``paper`` arm (seed 0)."""
    return design_excitation(duration, scenario="paper", seed=0)


def make_log(world: World, path: str | os.PathLike[str], duration: float = DURATION,
             trajectory: tg.Trajectory | None = None) -> Path:
    """Run ``world`` for ``duration`` [s] on the excitation and write the rig's log."""
    traj = excitation(duration) if trajectory is None else trajectory
    r = tg.simulate(world.controller, scenario=world.scenario(), duration=duration,
                    trajectory=traj)
    if r.diverged:
        raise RuntimeError(f"{world.name}: the arm was lost ({r.diverged_reason})")
    return write_log(path, log_from_rollout(r))


def errors(world: World, fitted: dict[str, float]) -> dict[str, float]:
    """Per parameter: the relative error of the fitted value (the absolute one [kg] for the
    payload, and where the truth is 0)."""
    out = {}
    for name, true in world.truth().items():
        err = fitted[name] - true
        out[name] = err if name == "payload" or true == 0 else err / true
    return out


def within(world: World, fitted: dict[str, float], rel: float = 0.05) -> dict[str, bool]:
    """Per parameter: within ``rel`` of the truth (payload: within 0.01 kg), or within the
    absolute floor :data:`ABS_FLOOR` of its kind."""
    out = {}
    for name, true in world.truth().items():
        kind = name.rsplit("_", 1)[0] if name != "payload" else "payload"
        err = abs(fitted[name] - true)
        tol = ABS_FLOOR["payload"] if name == "payload" else max(rel * abs(true),
                                                                 ABS_FLOOR[kind])
        out[name] = bool(err <= tol)
    return out


def run_world(world: World, folder: Path, trajectory: tg.Trajectory) -> dict:
    log = make_log(world, folder / f"{world.name}.csv", trajectory=trajectory)
    t0 = time.perf_counter()
    res = identify(log, folder / world.name, model="point-mass")
    wall = time.perf_counter() - t0
    fitted = res.parameters
    true_verdict = paper_verdict(world.scenario())
    true_v = true_verdict.parts
    diff = []
    if res.verdict is not None:
        for part, ok in true_v.items():
            if res.verdict.parts[part] != ok:
                diff.append(f"{part} {'holds' if ok else 'fails'} on the true world, not on the "
                            f"fitted one (NCSMC/NSMC tv_rate "
                            f"{_pair(true_verdict.tv_ratio)} vs {_pair(res.verdict.tv_ratio)}, "
                            f"rms_error {_pair(true_verdict.rms_ratio)} vs "
                            f"{_pair(res.verdict.rms_ratio)}, NSMC saturation "
                            f"{_pair(true_verdict.nsmc.saturation)} vs "
                            f"{_pair(res.verdict.nsmc.saturation)})")
    return {"world": world, "seconds": wall, "fit": res.seconds.get("linear_fit", 0.0),
            "refine": res.seconds.get("refine", 0.0), "errors": errors(world, fitted),
            "within": within(world, fitted), "rms_fit": res.rms_fitted,
            "rms_base": res.rms_base,
            "verdict_same": res.verdict is not None and res.verdict.parts == true_v,
            "verdict_diff": diff}


def _pair(x: np.ndarray) -> str:
    return " / ".join(f"{v:.3f}" for v in np.asarray(x, dtype=float))


def _cell(name: str, err: float, ok: bool) -> str:
    text = f"{err * 1e3:+.1f} g" if name == "payload" else f"{100 * err:+.1f} %"
    return text if ok else f"**{text}**"


def table(rows: list[dict]) -> str:
    short = {"rotor_inertia_1": "J1", "rotor_inertia_2": "J2", "viscous_1": "b1",
             "viscous_2": "b2", "coulomb_1": "Fc1", "coulomb_2": "Fc2", "payload": "m_p"}
    head = ("| world | ctrl | fit [s] | refine [s] | total [s] | "
            + " | ".join(short[n] for n in PARAM_NAMES)
            + " | held-out fitted / base [mrad] | verdict same |")
    lines = [head, "|---|---|---:|---:|---:|" + "---:|" * len(PARAM_NAMES) + "---|---|"]
    for r in rows:
        w = r["world"]
        cells = [_cell(n, r["errors"][n], r["within"][n]) for n in PARAM_NAMES]
        held = (f"{np.max(r['rms_fit']) * 1e3:.2f} / {np.max(r['rms_base']) * 1e3:.1f}")
        lines.append(f"| {w.name} | {w.controller} | {r['fit']:.2f} | {r['refine']:.1f} "
                     f"| {r['seconds']:.1f} | " + " | ".join(cells)
                     + f" | {held} | {'yes' if r['verdict_same'] else '**no**'} |")
    return "\n".join(lines)


# --- three logs of one general arm, fitted together ----------------------------------------------

MULTI_SECONDS = 10.0
"""Seconds of each of the three logs."""
MULTI_PERIOD_US = 2000
"""Their control period [us] (500 Hz)."""
MULTI_TITLE = "## Three 10 s logs at 500 Hz of one general arm, fitted together"
"""The heading of this case's section of benchmarks/IDENTIFY.md."""
MULTI_RUNS = ((0, math.pi / 2), (1, math.pi / 2), (2, math.pi))
"""(design seed, q1 the excitation swings about [rad]) of each log."""


def multi_truth() -> tg.Scenario:
    """The general arm: link 1 with a motor's mass at the elbow (centre of mass 2/3 along),
    link 2 with its centre of mass short of the middle, link inertias, a 0.1 kg payload, per
    joint rotor inertia and friction, at 500 Hz. Its controller reads the exact state (with
    the paper's Hall sensing, this light arm's small rotor inertia makes the default PD and
    NCSMC gains unstable at 500 Hz); the logs are Hall-quantised (:func:`multi_logs`)."""
    p = tg.get_scenario("paper")
    arm = p.arm.replace(L1=0.30, L2=0.30, m1=1.5, lc1=0.20, I1=0.02, m2=0.5, lc2=0.12,
                        I2=0.004)
    return p.replace(name="general-arm", arm=arm, payload=0.1,
                     actuator=dict(rotor_inertia=(0.05, 0.02), viscous=(0.2, 0.1),
                                   coulomb=(0.6, 0.3)),
                     timing=dict(control_period_us=MULTI_PERIOD_US),
                     sensing=dict(mode="exact"))


def multi_base() -> tg.Scenario:
    """The user's guess of the arm: the right lengths, masses 20-30 % off, centres of mass at
    mid-link, no link inertia, the paper's actuator friction and a small rotor inertia."""
    p = tg.get_scenario("paper")
    arm = p.arm.replace(L1=0.30, L2=0.30, m1=1.2, m2=0.65, lc1=0.15, lc2=0.15)
    return p.replace(name="general-arm-guess", arm=arm,
                     actuator=dict(rotor_inertia=0.03, viscous=0.3, coulomb=1.0))


def multi_logs(folder: Path) -> list[Path]:
    """The three logs (:data:`MULTI_RUNS`) of :func:`multi_truth` under PD + gravity, the
    angles floored to the paper's Hall quantum, as CSV files in ``folder``."""
    truth, base = multi_truth(), multi_base()
    res = base.hall_resolution
    paths = []
    for seed, swing in MULTI_RUNS:
        traj = design_excitation(MULTI_SECONDS, scenario=base, seed=seed, period=2.5)
        r = tg.simulate("pd", scenario=truth, duration=MULTI_SECONDS,
                        trajectory=traj.replace(offset=(swing, 0.0)))
        if r.diverged:
            raise RuntimeError(f"log {seed}: the arm was lost ({r.diverged_reason})")
        lg = log_from_rollout(r)
        lg = dataclasses.replace(lg, q=res * np.floor(lg.q / res))
        paths.append(write_log(folder / f"general-{seed}.csv", lg))
    return paths


def run_multi(repeats: int) -> dict:
    """Fit the three logs together ``repeats`` times (after one untimed warm-up); per call
    the wall and process CPU time [s], the cores other processes used meanwhile, the load
    average after, the seconds per step; the last call's parameter errors."""
    truth = base_of_scenario(multi_truth())
    base = multi_base()
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_identify-multi-") as tmp:
        folder = Path(tmp)
        logs = multi_logs(folder)
        t0 = time.perf_counter()
        identify(logs, folder / "warm-up", scenario=base)
        warm = time.perf_counter() - t0
        for k in range(repeats):
            a = cpu_snapshot()
            res = identify(logs, folder / f"run-{k}", scenario=base)
            b = cpu_snapshot()
            runs.append({"wall": b[2] - a[2], "cpu": b[1] - a[1],
                         "other_cores": other_cores(a, b), "load": os.getloadavg()[0],
                         "steps": dict(res.seconds)})
            print(f"run {k + 1}/{repeats}: {runs[-1]['wall']:.1f} s wall, "
                  f"{runs[-1]['cpu']:.1f} s CPU", flush=True)
    values = res.values
    err = {n: float(v / t - 1.0) for n, v, t in zip(BASE_NAMES, values, truth, strict=True)}
    return {"runs": runs, "warm_up_s": warm, "errors": err,
            "rms_fitted": res.rms_fitted, "rms_base": res.rms_base,
            "warnings": list(res.warnings)}


def _stats(xs: list[float]) -> str:
    return (f"median {statistics.median(xs):.1f}, min {min(xs):.1f}, max {max(xs):.1f}")


def multi_section(m: dict, command: str) -> str:
    """This case's Markdown section."""
    runs = m["runs"]
    walls, cpus = [r["wall"] for r in runs], [r["cpu"] for r in runs]
    others = [r["other_cores"] for r in runs if r["other_cores"] is not None]
    loads = [r["load"] for r in runs]
    steps = sorted({s for r in runs for s in r["steps"]} - {"total"})
    step_line = ", ".join(f"{s} {statistics.median([r['steps'].get(s, 0.0) for r in runs]):.2f}"
                          for s in steps)
    head = "| call | wall [s] | process CPU [s] | other processes [cores] | load avg (1 min) |"
    rows = [head, "|---:|---:|---:|---:|---:|"]
    for k, r in enumerate(runs):
        oc = "n/a" if r["other_cores"] is None else f"{r['other_cores']:.2f}"
        rows.append(f"| {k + 1} | {r['wall']:.1f} | {r['cpu']:.1f} | {oc} | {r['load']:.1f} |")
    errs = " | ".join(f"{100 * e:+.1f} %" for e in m["errors"].values())
    verdict = "under" if statistics.median(walls) < 30.0 else "**over**"
    return (
        f"{MULTI_TITLE}\n\n"
        f"Made by `{command}` on {datetime.date.today().isoformat()} (commit "
        f"{(git_commit() or 'unknown')[:10]}; {cpu_model()}, os.cpu_count() = "
        f"{os.cpu_count()}). **The machine was shared** with other engineers' jobs while it "
        "ran: the other processes' load is given per call (cores busy with something else, "
        "from /proc/stat; the machine has 2), and the process CPU time, which the load "
        "inflates far less than the wall time, next to it.\n\n"
        f"Three {MULTI_SECONDS:g} s logs at {1e6 / MULTI_PERIOD_US:g} Hz of one general arm "
        "(`multi_truth()` in the script: L = 0.30 / 0.30 m, m = 1.5 / 0.5 kg, lc = 0.20 / "
        "0.12 m, I = 0.02 / 0.004 kg m^2, payload 0.1 kg, rotor inertia 0.05 / 0.02 kg m^2, "
        "viscous 0.2 / 0.1 N m s/rad, Coulomb 0.6 / 0.3 N m), PD + gravity on designed "
        "excitations (seeds 0, 1, 2, base period 2.5 s; two about the horizontal, one about "
        "the hanging position), the controller reading the exact state, the logged angles "
        "Hall-quantised (1.31 mrad), written as CSV files; fitted together "
        "from a guess 20-30 % off (`multi_base()`) by `identify(LOGS, OUT, scenario=base)` "
        "with its defaults: reading the logs, least squares, refinement, the held-out 20 % of "
        "each, the verdict and the ranking on the fitted arm, report and figures. "
        f"{len(runs)} timed calls in one process after an untimed warm-up call "
        f"({m['warm_up_s']:.1f} s; numba's compiled kernels were already in its on-disk "
        "cache).\n\n"
        + "\n".join(rows) + "\n\n"
        f"Wall time [s]: {_stats(walls)}; process CPU time [s]: {_stats(cpus)}; other "
        f"processes: {_stats(others) if others else 'n/a'} cores; load average "
        f"{_stats(loads)}. Median seconds per step: {step_line}. The median wall time is "
        f"{verdict} the 30 s target.\n\n"
        "Fitted base parameters (last call), relative error:\n\n"
        "| " + " | ".join(BASE_NAMES) + " |\n|" + "---:|" * len(BASE_NAMES) + "\n"
        f"| {errs} |\n\n"
        f"Held-out RMS angle error joint 1 / 2: fitted {_pair(m['rms_fitted'] * 1e3)} mrad, "
        f"base {_pair(m['rms_base'] * 1e3)} mrad. Warnings: "
        + ("; ".join(m["warnings"]) if m["warnings"] else "none") + ".\n"
    )


def sections(text: str) -> list[str]:
    """The run sections (from a line starting ``## `` to the next) of a benchmark file."""
    parts = text.split("\n## ")
    return ["## " + p.rstrip("\n") + "\n" for p in parts[1:]]


def update_section(path: str, section: str) -> None:
    """Replace the section with ``section``'s heading in the file at ``path`` (or append it),
    keeping everything else."""
    title = section.splitlines()[0]
    old = Path(path).read_text() if Path(path).exists() else ""
    head = old.split("\n## ")[0].rstrip("\n") + "\n" if old else ""
    kept = [s for s in sections(old) if s.splitlines()[0] != title]
    atomic_write_text(path, "\n".join([head, *kept, section]).lstrip("\n"))


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the table (Markdown) to this file")
    ap.add_argument("--quick", action="store_true", help="two worlds (smoke test)")
    ap.add_argument("--three-logs", action="store_true",
                    help="the rigid model's case: three 10 s logs at 500 Hz fitted together")
    ap.add_argument("--repeats", type=int, default=5,
                    help="timed calls of the --three-logs case (default 5)")
    args = ap.parse_args(argv)
    if args.repeats < 1:
        ap.error(f"--repeats must be an integer >= 1, got {args.repeats}")
    if args.out is not None:
        try:  # check the output file before any work (creating its folder if needed)
            output_file(args.out, "--out")
        except ValueError as exc:
            ap.error(str(exc))
    if args.three_logs:
        m = run_multi(args.repeats)
        command = "python benchmarks/bench_identify.py --three-logs --repeats " + str(
            args.repeats) + (f" --out {args.out}" if args.out else "")
        section = multi_section(m, command)
        print(section)
        if args.out:
            update_section(args.out, section)
        return
    worlds = WORLDS[:2] if args.quick else WORLDS
    traj = excitation()
    t0 = time.perf_counter()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_identify-") as tmp:
        for w in worlds:
            rows.append(run_world(w, Path(tmp), traj))
            r = rows[-1]
            print(f"{w.name}: {r['seconds']:.1f} s, all within tolerance: "
                  f"{all(r['within'].values())}", flush=True)
    text = table(rows)
    total = time.perf_counter() - t0
    n_ok = sum(all(r["within"].values()) for r in rows)
    summary = (f"{n_ok} of {len(rows)} worlds with every parameter within 5 % (payload "
               f"0.01 kg; where the truth is small, within {ABS_FLOOR['rotor_inertia']} kg m^2, "
               f"{ABS_FLOOR['viscous']} N m s/rad, {ABS_FLOOR['coulomb']} N m); median time "
               f"{np.median([r['seconds'] for r in rows]):.1f} s, max "
               f"{max(r['seconds'] for r in rows):.1f} s; "
               f"verdict on the fitted rig = the true world's in "
               f"{sum(r['verdict_same'] for r in rows)} of {len(rows)}.")
    notes = [f"- {r['world'].name}: {d}" for r in rows for d in r["verdict_diff"]]
    if notes:
        summary += ("\n\nWhere the verdicts differ (true vs fitted, joint 1 / joint 2): a part "
                    "that sits within a few per cent of its threshold on the true world flips "
                    "with parameter errors of about 1 %:\n\n" + "\n".join(notes))
    print(text)
    print(summary)
    print(f"\n({total:.1f} s)")
    if args.out:
        stamp = datetime.date.today().isoformat()
        old = Path(args.out).read_text() if Path(args.out).exists() else ""
        atomic_write_text(
            args.out,
            "# twolink identify on ten known worlds\n\n"
            f"Made by `python benchmarks/bench_identify.py --out {args.out}` on {stamp} "
            f"(os.cpu_count() = {os.cpu_count()}; other work on the machine inflates the "
            "times). Each world: the `paper` scenario with the actuator parameters and payload "
            "below, 30 s of the `twolink identify --design` excitation (seed 0, designed for the "
            "nominal arm) under the named controller, logged as a rig logs (Hall-quantised "
            "angles, applied torques), then `identify` with its defaults (linear fit on the "
            "first 80 %, refinement by simulation, held-out check on the last 20 %, verdict, "
            "figures). Times: the linear fit, the refinement and the whole call [s]. Errors: "
            "relative (payload m_p: absolute, in g; where the truth is 0: absolute); **bold**: "
            "outside tolerance. Held-out: the larger joint's RMS angle error of the fitted and "
            "of the base scenario, replayed in 0.5 s windows. Verdict same: the three parts of "
            "the paper's verdict on the fitted scenario equal those on the true world.\n\n"
            "| world | J [kg m^2] | b [N m s/rad] | Fc [N m] | m_p [kg] |\n|---|---|---|---|---|\n"
            + "\n".join(f"| {w.name} | {w.rotor_inertia} | {w.viscous} | {w.coulomb} "
                        f"| {w.payload} |" for w in worlds)
            + "\n\n" + text + "\n\n" + summary + "\n"
            + "".join("\n" + sec for sec in sections(old)),  # the other cases' sections
        )


if __name__ == "__main__":
    main()
