"""The real-time runner against the rig emulator: 60 s at 800 Hz, idle and with a busy core.

    python benchmarks/bench_runner.py                       # 2 x 60 s, prints the table
    python benchmarks/bench_runner.py --duration 10 --json /tmp/runner.json
    python benchmarks/bench_runner.py --end-stop-margin 3   # wider end stops (make CPPFLAGS)

For each load (``idle``: nothing else of ours running; ``busy``: a ``python -c "while 1:
pass"`` process loading one core for the whole run), in one run on this machine:

1. ``twolink export --controller ncsmc`` with the identification excitation as the reference,
   the runner built by its ``Makefile`` (``make``);
2. ``twolink rig serve --scenario rig.toml --trajectory exc.csv --rt 70`` (real time; the
   paper scenario with its speed stop raised to ``--max-speed``, 30 rad/s) as a
   subprocess, ``twolink_run --duration S --log --stats`` against it (SCHED_FIFO 80 and
   mlockall where permitted; ``--watchdog 400``: the benchmark measures the loop, it does not
   stop at the host's pauses);
3. the runner's statistics (latency from each period's release to its torque sent: p50, p99,
   max; overruns; periods skipped; samples lost; the longest run of periods without a fresh
   sample), the scheduling state (SCHED_FIFO granted, ``uname -r``, PREEMPT_RT or not), and
   ``twolink identify`` of the runner's log: its base parameters against the paper scenario's
   true ones.

The machine is shared (other sessions' work runs beside it): the figures are this machine's,
at the time of the run.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from twolink_gym.bench.common import machine_info
from twolink_gym.cli import main as twolink
from twolink_gym.identify.baseparams import BASE_NAMES, base_of_scenario
from twolink_gym.identify.design import write_design
from twolink_gym.scenarios import get_scenario
from twolink_gym.trajectories import FourierSeries

ROOT = Path(__file__).resolve().parents[1]
EXCITATION = FourierSeries(period=5.0, offset=(math.pi / 2, 0.0), a1=(0.5, 0.2, 0.1),
                           b1=(0.0, 0.15, 0.07), a2=(0.5, 0.15, 0.1), b2=(0.07, 0.25, 0.0))


def preempt_rt() -> str:
    v = platform.version()
    rt = Path("/sys/kernel/realtime")
    if (rt.is_file() and rt.read_text().strip() == "1") or "PREEMPT_RT" in v:
        return "PREEMPT_RT"
    m = re.search(r"PREEMPT\w*", v)
    return f"not PREEMPT_RT ({m.group(0) if m else 'no PREEMPT in uname -v'})"


def one_run(work: Path, load: str, duration: float) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT),
                                                        os.environ.get("PYTHONPATH", "")])}
    busy = None
    if load == "busy":
        busy = subprocess.Popen([sys.executable, "-c", "while 1: pass"])
    try:
        rig = subprocess.Popen([sys.executable, "-m", "twolink_gym.rig.cli", "serve", "--port",
                                "0", "--scenario", str(work / "rig.toml"), "--trajectory",
                                str(work / "exc.csv"), "--rt", "70", "--log",
                                str(work / f"rig_{load}.csv")], stdout=subprocess.PIPE,
                               text=True, env=env)
        assert rig.stdout is not None
        m = re.search(r":(\d+) ", rig.stdout.readline())
        assert m is not None, "the rig did not start"
        res = subprocess.run([str(work / "deploy" / "twolink_run"), "--rig",
                              f"udp://127.0.0.1:{m.group(1)}", "--duration", str(duration),
                              "--log", str(work / f"run_{load}.csv"), "--stats",
                              str(work / f"stats_{load}.json"), "--watchdog", "400"],
                             capture_output=True, text=True, timeout=duration + 120,
                             check=False)
        rig_out, _ = rig.communicate(timeout=60)
    finally:
        if busy is not None:
            busy.kill()
            busy.wait()
    stats = json.loads((work / f"stats_{load}.json").read_text())
    stats["runner_exit"] = res.returncode
    stats["runner_stderr"] = res.stderr.strip()
    stats["rig_said"] = rig_out.strip().splitlines()[-1]
    fit_dir = work / f"fit_{load}"
    code = twolink(["identify", str(work / f"run_{load}.csv"), "--out", str(fit_dir),
                    "--no-figures"])
    stats["identify_exit"] = code
    if code == 0:
        fit = json.loads((fit_dir / "fit.json").read_text())
        truth = dict(zip(BASE_NAMES, base_of_scenario(get_scenario("paper")), strict=True))
        stats["identify"] = {p["name"]: {"fitted": p["value"], "true": float(truth[p["name"]]),
                                         "error": p["value"] / float(truth[p["name"]]) - 1.0}
                             for p in fit["base_parameters"]}
        stats["identify_log"] = fit["logs"][0]["notes"]
    return stats


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds per run (60)")
    ap.add_argument("--loads", default="idle,busy", help="idle,busy (default both)")
    ap.add_argument("--max-speed", type=float, default=30.0,
                    help="the emulated rig's speed stop [rad/s] (default 30; paper: 10.5)")
    ap.add_argument("--end-stop-margin", type=float, default=None,
                    help="build the runner with end stops at the reference's range +- this "
                         "[rad] (default: as exported, +- 1 rad)")
    ap.add_argument("--json", help="write every number here")
    args = ap.parse_args()
    out: dict[str, Any] = {"machine": machine_info(), "kernel": platform.release(),
                           "kernel_version": platform.version(), "preempt": preempt_rt(),
                           "duration_s": args.duration, "runs": {}}
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        write_design(work / "exc.csv", EXCITATION, 10.0)
        # the paper's arm; its speed stop raised so that the emulator does not end the run
        # when the host takes the runner's vCPU away (the runner's own stops stay as built)
        (work / "rig.toml").write_text(f'extends = "paper"\nname = "paper_rig"\n\n[limits]\n'
                                       f'max_speed = {args.max_speed}\n')
        assert twolink(["export", "--controller", "ncsmc", "--trajectory",
                        str(work / "exc.csv"), "--out", str(work / "deploy")]) == 0
        make = ["make", "-C", str(work / "deploy")]
        if args.end_stop_margin is not None:  # wider software end stops, at build time
            q, _, _ = EXCITATION.evaluate(np.linspace(0.0, EXCITATION.period, 20001))
            lo, hi = q.min(axis=0) - args.end_stop_margin, q.max(axis=0) + args.end_stop_margin
            make.append("CPPFLAGS=" + " ".join(
                f"-DTWOLINK_RUN_Q{j + 1}_{side}={v!r}" for j in range(2)
                for side, v in (("MIN", float(lo[j])), ("MAX", float(hi[j])))))
        out["end_stop_margin_rad"] = args.end_stop_margin
        subprocess.run(make, check=True, capture_output=True)
        for load in args.loads.split(","):
            out["runs"][load] = one_run(work, load, args.duration)
    print(f"\nkernel {out['kernel']} ({out['kernel_version']}), {out['preempt']}")
    print("| load | SCHED_FIFO | p50 [us] | p99 [us] | max [us] | overruns | skipped | "
          "samples lost | longest stale [periods] | periods |")
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for load, s in out["runs"].items():
        lat = s["latency_us"]
        print(f"| {load} | {s['sched_fifo']} | {lat['p50']:.1f} | {lat['p99']:.1f} | "
              f"{lat['max']:.0f} | {s['overruns']} | {s['periods_skipped']} | "
              f"{s['samples_lost']} | {s['stale_periods_max']} | {s['periods']} |")
    for load, s in out["runs"].items():
        print(f"\n{load}: runner exit {s['runner_exit']}; {s['rig_said']}")
        if "identify" in s:
            print("  identify of the runner's log: " + ", ".join(
                f"{n} {v['error'] * 100:+.1f} %" for n, v in s["identify"].items()))
            print(f"  log: {'; '.join(s['identify_log'])}")
        else:
            print(f"  identify refused the log (exit {s['identify_exit']})")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1, default=str) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
