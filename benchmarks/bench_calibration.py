"""How robust is the reproduction of the paper's picture to the actuator numbers it omits?

The paper gives neither friction nor inertia of its actuators; the datasheets bound them
(docs/hardware.md). This quality benchmark reruns SMC, NSMC and NCSMC with the paper's gains
over that range and over the seeded ``"uncertain"`` ensemble, and prints, per setting, the
chattering (``tv_rate``) and tracking (``rms_error``) of each controller and the NCSMC/NSMC
chattering ratio. The paper's claim holds where NSMC chatters against the torque limit and
NCSMC's ``tv_rate`` is substantially lower.

    python benchmarks/bench_calibration.py [--out benchmarks/CALIBRATION.md] [--seeds 20]
"""

from __future__ import annotations

import argparse
import datetime
import time

import numpy as np

import twolink_gym as tg
from twolink_gym.files import atomic_write_text, output_file

CONTROLLERS = ("smc", "nsmc", "ncsmc")


def _row(label: str, m: dict[str, dict[str, np.ndarray]]) -> str:
    tv = {c: m[c]["tv_rate"] for c in CONTROLLERS}
    rms = {c: m[c]["rms_error"] for c in CONTROLLERS}
    sat = m["nsmc"]["saturation_fraction"][0]
    ratio = tv["ncsmc"][0] / tv["nsmc"][0]
    cells = [label]
    cells += [f"{tv[c][0]:.0f} / {tv[c][1]:.0f}" for c in CONTROLLERS]
    cells += [f"{rms[c][0]:.3f} / {rms[c][1]:.3f}" for c in CONTROLLERS]
    cells += [f"{sat:.2f}", f"{ratio:.2f}"]
    return "| " + " | ".join(cells) + " |"


HEADER = (
    "| setting | tv SMC | tv NSMC | tv NCSMC | rms SMC | rms NSMC | rms NCSMC "
    "| NSMC sat. (j1) | tv NCSMC / NSMC (j1) |\n"
    "|---|---:|---:|---:|---:|---:|---:|---:|---:|"
)


def sweep(seeds: int, quick: bool = False) -> list[str]:
    lines = [HEADER]
    base = tg.get_scenario("paper")
    for inertia in (0.214,) if quick else (0.135, 0.214):
        for coulomb in (1.0,) if quick else (0.5, 1.0, 2.0, 3.4):
            for viscous in (0.3,) if quick else (0.13, 0.3, 1.0):
                sc = base.replace(actuator=dict(rotor_inertia=inertia, coulomb=coulomb,
                                                viscous=viscous))
                m = {c: tg.simulate(c, scenario=sc).metrics for c in CONTROLLERS}
                mark = " **(default)**" if (inertia, coulomb, viscous) == (0.214, 1.0, 0.3) else ""
                lines.append(_row(f"J={inertia}, Fc={coulomb}, b={viscous}{mark}", m))
    # the high-fidelity actuator: motor electrics and the 20 kHz PI current loop
    sc = base.replace(actuator=dict(current_loop=True))
    m = {c: tg.simulate(c, scenario=sc).metrics for c in CONTROLLERS}
    lines.append(_row("default + current loop (50 us step)", m))
    # the seeded ensemble: mean over seeds of each metric
    ens = {c: tg.evaluate(c, scenario="uncertain", seeds=range(seeds)) for c in CONTROLLERS}
    for c, r in ens.items():
        if r.diverged.any():
            print(f"note: {c} diverged on {int(r.diverged.sum())} of {seeds} uncertain seeds")
    m = {c: {k: np.mean(np.where(np.isfinite(v[0]), v[0], np.nan), axis=0)
             for k, v in r.metrics.items()} for c, r in ens.items()}
    lines.append(_row(f"`uncertain`, mean of {seeds} seeds", m))
    return lines


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", help="also write the table (Markdown) to this file")
    ap.add_argument("--seeds", type=int, default=20, help="uncertain-ensemble size (20)")
    ap.add_argument("--quick", action="store_true", help="the default setting only (smoke test)")
    args = ap.parse_args(argv)
    if args.seeds < 1:
        ap.error(f"--seeds must be an integer >= 1, got {args.seeds}")
    if args.out is not None:
        try:  # check the output file before any work (creating its folder if needed)
            output_file(args.out, "--out")
        except ValueError as exc:
            ap.error(str(exc))
    t0 = time.perf_counter()
    lines = sweep(args.seeds, args.quick)
    text = "\n".join(lines)
    print(text)
    print(f"\n({time.perf_counter() - t0:.1f} s)")
    if args.out:
        stamp = datetime.date.today().isoformat()
        atomic_write_text(
            args.out,
            "# Calibration sensitivity of the paper comparison\n\n"
            f"Made by `python benchmarks/bench_calibration.py --out {args.out}` on {stamp}."
            "\nPaper gains, default sinusoid, 10 s, window t >= 0. Each cell is joint 1 / "
            "joint 2; tv = `tv_rate` [N m/s], rms = `rms_error` [rad]. J = reflected "
            "rotor inertia [kg m^2], Fc = Coulomb friction [N m], b = viscous friction "
            "[N m s/rad], all per joint; the torque limit is 40 N m throughout. The verdict "
            "per unknown, one at a time: benchmarks/REVERSAL.md.\n\n"
            + text + "\n",
        )


if __name__ == "__main__":
    main()
