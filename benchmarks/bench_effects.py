"""The rollout kernel with the loop's effects on, against the same run with them off.

Usage::

    python benchmarks/bench_effects.py [--arms 1024] [--steps 1600] [--rounds 9]
                                       [--threads 1,2] [--each] [--json PATH]

A ``BatchSimulator("ncsmc", "uncertain")`` of ``--arms`` arms (worlds 0..N-1) runs
``--steps`` control steps (2 s) without a record, once with none of the loop's effects and
once with every one of them (1250 us delay, angle noise 5e-4 rad, speed noise 0.05 rad/s,
2 ms lag, torque noise 0.5 N m, ripple 0.3 N m at harmonic 6, response factor 0.8, one 50 ms
pulse), alternated for ``--rounds`` rounds in one process so that both see the same machine;
``--each`` adds each effect alone. It reports the best time of each (the least disturbed run
of a noisy machine), its rate in M arm control steps per second, and the ratio on/off of the
rates. Every arm must still be running at the end (the effects' levels keep the arms on track,
so both runs do the same work).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np

import twolink_gym as tg

ALL_ON = {
    "timing": {"delay_us": 1250},
    "sensing": {"angle_noise": 5e-4, "speed_noise": 0.05},
    "actuator": {"time_constant": 0.002, "torque_noise": 0.5, "ripple_amplitude": 0.3,
                 "ripple_harmonic": 6.0, "response_factor": 0.8},
    "perturbation": {"times": [0.5], "durations": [0.05], "sizes": [[5.0, 0.0]]},
}
EACH = {
    "delay": {"timing": ALL_ON["timing"]},
    "sensor noise": {"sensing": ALL_ON["sensing"]},
    "lag": {"actuator": {"time_constant": 0.002}},
    "response factor": {"actuator": {"response_factor": 0.8}},
    "torque noise": {"actuator": {"torque_noise": 0.5}},
    "ripple": {"actuator": {"ripple_amplitude": 0.3, "ripple_harmonic": 6.0}},
    "pulse": {"perturbation": ALL_ON["perturbation"]},
}


def _time(sim: tg.BatchSimulator, steps: int) -> float:
    sim.reset()
    t0 = time.perf_counter()
    sim.step(steps, record=False)
    seconds = time.perf_counter() - t0
    if not (sim.status == 0).all():
        raise SystemExit("an arm stopped: the runs would not do the same work")
    return seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--arms", type=int, default=1024)
    ap.add_argument("--steps", type=int, default=1600)
    ap.add_argument("--rounds", type=int, default=9)
    ap.add_argument("--threads", default="1,2", help="1 (serial) and/or 2 (parallel)")
    ap.add_argument("--each", action="store_true", help="also each effect alone")
    ap.add_argument("--json", help="write the results here")
    args = ap.parse_args(argv)
    base = tg.get_scenario("uncertain")
    cases = {"off": base, "all on": base.replace(**ALL_ON)}
    if args.each:
        cases |= {name: base.replace(**ch) for name, ch in EACH.items()}
    out: dict = {"arms": args.arms, "steps": args.steps, "rounds": args.rounds,
                 "load_average": os.getloadavg(), "results": {}}
    for threads in (int(t) for t in args.threads.split(",")):
        sims = {k: tg.BatchSimulator("ncsmc", s, n_arms=args.arms, seeds=list(range(args.arms)),
                                     parallel=threads > 1) for k, s in cases.items()}
        for sim in sims.values():  # compile and warm
            _time(sim, 10)
        times: dict[str, list[float]] = {k: [] for k in sims}
        for _ in range(args.rounds):
            for k, sim in sims.items():
                times[k].append(_time(sim, args.steps))
        best_off = min(times["off"])
        rows = {}
        for k, ts in times.items():
            rows[k] = {"best_s": min(ts), "median_s": statistics.median(ts),
                       "rate_M": args.arms * args.steps / min(ts) / 1e6,
                       "ratio_to_off": best_off / min(ts)}
            print(f"threads {threads}  {k:16s} best {min(ts):.3f} s  median "
                  f"{statistics.median(ts):.3f} s  {rows[k]['rate_M']:.2f} M steps/s  "
                  f"{rows[k]['ratio_to_off']:.2f}x of off", flush=True)
        out["results"][str(threads)] = rows
    out["load_average_after"] = os.getloadavg()
    out["versions"] = {"twolink-gym": tg.__version__, "numpy": np.__version__}
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
