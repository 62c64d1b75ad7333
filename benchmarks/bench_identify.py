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

    python benchmarks/bench_identify.py [--out benchmarks/IDENTIFY.md] [--quick]
"""

from __future__ import annotations

import argparse
import datetime
import os
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import twolink_gym as tg
from twolink_gym.files import atomic_write_text, output_file
from twolink_gym.identify import identify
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


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the table (Markdown) to this file")
    ap.add_argument("--quick", action="store_true", help="two worlds (smoke test)")
    args = ap.parse_args(argv)
    if args.out is not None:
        try:  # check the output file before any work (creating its folder if needed)
            output_file(args.out, "--out")
        except ValueError as exc:
            ap.error(str(exc))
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
            + "\n\n" + text + "\n\n" + summary + "\n",
        )


if __name__ == "__main__":
    main()
