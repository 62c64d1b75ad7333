"""How to read a rig log with late rows: resampled onto a uniform grid, or kept at its rows.

A rig written independently of the reader (tests/rig_writer.py: the project's arm with known
rotor inertia, viscous and Coulomb friction, a PD + gravity around a Fourier reference at
500 Hz, a clock 45 ppm fast, some updates 1.5 to 2.5 periods late) logs 20 s. Each log is
conditioned six ways, and each way is scored on what identification sees:

- ``cubic+mean`` (what ``read_log`` does): the angles interpolated onto the grid by the cubic
  through the 4 nearest rows, the torque the mean of the held torque over each grid step;
- ``linear+mean``, ``cubic+sample``, ``linear+sample``: the linear interpolant, and/or the torque
  in force at each grid instant;
- ``rows as regular``: every row kept at its own values, the rows taken as one period apart
  (what a fit that needs a uniform grid makes of a log kept at its own instants);
- ``no late rows``: the same rig logged without late rows (the floor).

Scores: the angle error against the true angle at the log's instants (RMS and max, urad); the
torque error per grid step (the RMS of its mean minus the true held torque's mean over the step,
N m); the **replay residual** at the true parameters: every 0.5 s window replayed open loop
from the true state with the log's torques, minus the log's angles (RMS, urad: what the
refinement by simulation fits, zero for a perfect log); and the **linear fit**'s largest
parameter error (``twolink_gym.identify.fit.fit_linear`` on the log, the `paper` arm at 500 Hz,
no latency).

    python benchmarks/bench_logtime.py [--out benchmarks/LOGTIME.md] [--quick]
"""

from __future__ import annotations

import argparse
import datetime
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

import twolink_gym as tg
from twolink_gym.files import atomic_write_text, output_file
from twolink_gym.identify.fit import fit_linear
from twolink_gym.logtime import hold_mean, interpolate, plan_time
from twolink_gym.riglog import RigLog

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
try:
    import rig_writer as W
finally:
    sys.path.remove(str(ROOT / "tests"))

DURATION = 20.0
"""Seconds of each log."""
WINDOW_S = 0.5
"""The replay windows [s] (as the refinement's)."""
HALL = 2.0 * np.pi / (6 * 8 * 100)
"""The paper's Hall resolution [rad]."""


@dataclass(frozen=True)
class Case:
    """A rig log to condition: its name and the writer's spec."""

    name: str
    spec: W.RigSpec


CASES: tuple[Case, ...] = (
    Case("timer, 18 late / 10 s", W.RigSpec(duration=DURATION, late=36, seed=1)),
    Case("timer, 1 % late", W.RigSpec(duration=DURATION, late=100, seed=2)),
    Case("sleep, 18 late / 10 s, 1 us jitter",
         W.RigSpec(duration=DURATION, late=36, schedule="sleep", jitter=1e-6, seed=3)),
    Case("timer, 1 % late, Hall 1.3 mrad",
         W.RigSpec(duration=DURATION, late=100, resolution=HALL, seed=4)),
)
"""The logs scored."""

OPTIONS = ("cubic+mean", "linear+mean", "cubic+sample", "linear+sample", "rows as regular",
           "no late rows")
"""The ways a log is conditioned (module docstring)."""

NAMES = ("rotor_inertia_1", "rotor_inertia_2", "viscous_1", "viscous_2", "coulomb_1",
         "coulomb_2")


def truth(spec: W.RigSpec) -> dict[str, float]:
    """The rig's true parameters by fit name."""
    out = {"payload": 0.0}
    for f in ("rotor_inertia", "viscous", "coulomb"):
        for j in range(2):
            out[f"{f}_{j + 1}"] = float(getattr(spec, f)[j])
    return out


def base_scenario(spec: W.RigSpec) -> tg.Scenario:
    """The `paper` arm at the rig's period, exact or Hall sensing as the rig reads."""
    sensing = {"mode": "hall"} if spec.resolution > 0 else {"mode": "exact"}
    return tg.get_scenario("paper").replace(
        timing={"control_period_us": int(round(spec.period * 1e6))}, sensing=sensing)


def condition(run: W.RigRun, option: str) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray]:
    """(grid t, the instants the rows stand for (true log-clock times), q, tau) of ``run``'s
    log conditioned by ``option`` (not ``no late rows``)."""
    t = run.columns["t"]
    q = np.column_stack([run.columns["q1"], run.columns["q2"]])
    tau = np.column_stack([run.columns["tau1"], run.columns["tau2"]])
    plan = plan_time(t, "LOG", min_rows=200, min_duration=2.0)
    period = plan.period.value
    if option == "rows as regular":
        grid = t[0] + period * np.arange(t.size)
        return grid, t, q, tau
    grid = plan.grids[0]
    assert grid is not None and len(plan.kept) == 1
    angles, torque = option.split("+")
    return (grid, grid, interpolate(t, q, grid, angles),
            hold_mean(t, tau, grid, period, torque))


def scores(run: W.RigRun, grid: np.ndarray, where: np.ndarray, q: np.ndarray,
           tau: np.ndarray) -> dict[str, float]:
    """The scores of one conditioned log (module docstring). ``where``: the log-clock instant
    each row stands for (the grid's own, or the instant the row was taken at)."""
    spec = run.spec
    period = float(np.median(np.diff(grid)))
    q_true, _ = run.state_at(grid)
    err = q - q_true
    # the true held torque's mean over each grid step [grid_k, grid_k + period), by midpoints
    sub = 64
    fine = grid[:, None] + period * (np.arange(sub) + 0.5)[None, :] / sub
    tau_true = run.torque_at(fine.ravel()).reshape(grid.size, sub, 2).mean(axis=1)
    rows = int(round(WINDOW_S / period))
    starts = np.arange(0, grid.size - rows - 1, rows)
    # replay from the true state at the instant the window's first row stands for
    sim = W.replay(run, grid, tau, starts, rows, start_times=where[starts])
    idx = starts[:, None] + np.arange(rows + 1)[None, :]
    resid = sim - q[idx]
    base = base_scenario(spec)
    log = RigLog(t=grid, q=q, tau=tau)
    lin = fit_linear(log, base, latency=0.0)
    true = truth(spec)
    rel = [abs(float(lin.theta[list(lin.names).index(n)]) / true[n] - 1.0) for n in NAMES]
    return {"angle_rms_urad": 1e6 * float(np.sqrt(np.mean(err ** 2))),
            "angle_max_urad": 1e6 * float(np.max(np.abs(err))),
            "torque_rms": float(np.sqrt(np.mean((tau - tau_true) ** 2))),
            "replay_rms_urad": 1e6 * float(np.sqrt(np.mean(resid ** 2))),
            "fit_max_rel": float(max(rel)),
            "fit_worst": NAMES[int(np.argmax(rel))]}


def run_case(case: Case) -> dict[str, dict[str, float]]:
    """Every option's scores on ``case``."""
    run = W.run_rig(case.spec)
    out = {}
    for option in OPTIONS[:-1]:
        out[option] = scores(run, *condition(run, option))
    ref = W.run_rig(replace(case.spec, late=0))
    t = ref.columns["t"]
    q = np.column_stack([ref.columns["q1"], ref.columns["q2"]])
    tau = np.column_stack([ref.columns["tau1"], ref.columns["tau2"]])
    out["no late rows"] = scores(ref, t, t, q, tau)
    return out


def table(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """The scores as Markdown, one row per case and option."""
    lines = ["| log | conditioning | angle RMS / max [urad] | torque RMS per grid step [N m] "
             "| replay residual RMS [urad] | linear fit: largest error |",
             "|---|---|---:|---:|---:|---|"]
    for case, res in results.items():
        for option, s in res.items():
            mark = "**" if option == "cubic+mean" else ""
            lines.append(f"| {case} | {mark}{option}{mark} | {s['angle_rms_urad']:.3g} / "
                         f"{s['angle_max_urad']:.3g} | {s['torque_rms']:.3g} | "
                         f"{s['replay_rms_urad']:.3g} | {100 * s['fit_max_rel']:.2f} % "
                         f"({s['fit_worst']}) |")
    return "\n".join(lines)


def summary(results: dict[str, dict[str, dict[str, float]]]) -> str:
    """The comparison in one paragraph: the chosen conditioning against the others."""
    def span(key: str, other: str, smooth_only: bool = False) -> str:
        ratios = [res[other][key] / res["cubic+mean"][key] for case, res in results.items()
                  if not (smooth_only and "Hall" in case)]
        return f"{min(ratios):.3g} to {max(ratios):.3g}"

    smooth = {c: r for c, r in results.items() if "Hall" not in c}
    hall = {c: r for c, r in results.items() if "Hall" in c}

    def fit(option: str, which: dict[str, dict[str, dict[str, float]]]) -> str:
        v = [100 * r[option]["fit_max_rel"] for r in which.values()]
        lo, hi = f"{min(v):.2f}", f"{max(v):.2f}"
        return f"{lo} %" if lo == hi else f"{lo} to {hi} %"

    replay = "replay_rms_urad"
    text = (f"On the logs of unquantised angles, against `cubic+mean` the replay residual is "
            f"{span(replay, 'cubic+sample', True)} times larger with the torque sampled at the "
            f"grid instants and {span(replay, 'rows as regular', True)} times with the rows taken"
            f" as regular, and the linear interpolant's angle error is "
            f"{span('angle_rms_urad', 'linear+mean', True)} times the cubic's (RMS); the linear "
            f"fit's largest parameter error is {fit('cubic+mean', smooth)} with `cubic+mean` "
            f"({fit('no late rows', smooth)} on the same rig without late rows), "
            f"{fit('cubic+sample', smooth)} with `cubic+sample`, "
            f"{fit('rows as regular', smooth)} with the rows taken as regular.")
    if hall:
        text += (" With Hall-quantised angles every way but the rows taken as regular is at the "
                 "quantisation floor (replay residual and angle RMS within 1 % of each other, "
                 f"the linear fit's largest error {fit('cubic+mean', hall)} with `cubic+mean`, "
                 f"{fit('no late rows', hall)} without late rows, {fit('cubic+sample', hall)} "
                 f"with `cubic+sample`, {fit('rows as regular', hall)} with the rows taken as "
                 "regular), and the cubic's largest angle error, at a late row, is up to about "
                 "twice the resolution, the linear's one resolution.")
    return text


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the table (Markdown) to this file")
    ap.add_argument("--quick", action="store_true", help="the first case only")
    args = ap.parse_args(argv)
    if args.out is not None:
        try:
            output_file(args.out, "--out")
        except ValueError as exc:
            ap.error(str(exc))
    t0 = time.perf_counter()
    results = {}
    for case in CASES[:1] if args.quick else CASES:
        results[case.name] = run_case(case)
        print(f"{case.name}: done ({time.perf_counter() - t0:.0f} s)", flush=True)
    text = table(results) + "\n\n" + summary(results)
    print(text)
    if args.out:
        stamp = datetime.date.today().isoformat()
        method = "\n\n".join(__doc__.split("\n\n")[1:4]).replace("``", "`")
        atomic_write_text(
            args.out,
            "# Reading rig logs with late rows: resampled, or kept at their rows\n\n"
            f"Made by `python benchmarks/bench_logtime.py --out {args.out}` on {stamp} "
            f"({time.perf_counter() - t0:.0f} s).\n\n{method}\n\n{text}\n", name="--out")


if __name__ == "__main__":
    main()
