"""``twolink rig serve``: the simulator playing the rig over UDP (:mod:`twolink_gym.rig.serve`).

    twolink rig serve --scenario S --port P [--lockstep] [--duration S] [--log RIG.csv]
                      [--seed N] [--trajectory NAME|FILE.csv] [--fault KIND=VALUE ...]
                      [--host H] [--idle-timeout S]

It prints ``rig: listening on udp://HOST:PORT`` (the port chosen when ``--port 0``), serves
one runner from its HELLO to its final torque, prints how it ended and exits: 0 when the
runner stopped it or the duration ran out, 1 when the arm was lost, the lockstep broke or
the runner went silent, 2 for bad arguments (one line), 130 when interrupted.
``python -m twolink_gym.rig.cli serve ...`` is the same command.
"""

from __future__ import annotations

import argparse
import sys

from ..commands import Command, new_parser, run_command
from ..files import output_file
from ..scenarios import SCENARIO_NAMES, get_scenario
from ..trajectories import make_trajectory
from ..validation import int_arg, real_arg, seed_arg
from .serve import FAULT_KINDS, RigServer, parse_faults

__all__ = ["COMMAND"]

_EPILOG = f"""\
faults (--fault KIND=VALUE, repeatable): {", ".join(FAULT_KINDS)}
  drop=P          drop each SAMPLES message with probability P
  duplicate=P     send each SAMPLES message twice with probability P
  delay=MS        send every SAMPLES message MS milliseconds late
  stop-after=S    the sensor goes silent from plant time S [s] on
  nan-after=S     the sensor sends NaN angles from S on
  glitch-after=S  q1 reads 10 rad more from S on (outside any end stop)

examples:
  twolink rig serve --scenario paper --port 9000 --lockstep --log rig.csv
  twolink rig serve --scenario uncertain --seed 3 --port 9000 --fault stop-after=2
  deploy_ncsmc/twolink_run --rig udp://127.0.0.1:9000 --duration 10 --log run.csv
"""


def _parser() -> argparse.ArgumentParser:
    p = new_parser("rig", "The simulator playing the rig over UDP (protocol v1, "
                   "docs/deploy.md): it receives torque packets, advances the plant and sends "
                   "the Hall samples, for the runner twolink export writes.", _EPILOG)
    sub = p.add_subparsers(dest="action", required=True, metavar="serve")
    s = sub.add_parser("serve", help="serve one runner", description="Serve one runner.",
                       epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    s.add_argument("--scenario", default="paper",
                   help=f"the plant: one of {list(SCENARIO_NAMES)} or a .toml file "
                        "(default paper)")
    s.add_argument("--seed", type=seed_arg, default=0,
                   help="the scenario's seed (its world), as twolink simulate --seed")
    s.add_argument("--trajectory", default=None, metavar="NAME|FILE.csv",
                   help="the reference whose value at t = 0 is the plant's start (default: "
                        "the default sinusoid), as twolink simulate --trajectory")
    s.add_argument("--port", type=int_arg(0, 65535), required=True,
                   help="UDP port (0: a free one, printed)")
    s.add_argument("--host", default="127.0.0.1", help="address to bind (default 127.0.0.1)")
    s.add_argument("--lockstep", action="store_true",
                   help="advance the plant one control period per torque packet (default: "
                        "follow the wall clock)")
    s.add_argument("--duration", type=real_arg(0.0, low_open=True), default=None,
                   help="stop after this much plant time [s] (default: when the runner stops)")
    s.add_argument("--log", metavar="RIG.csv", default=None,
                   help="the rig's own view: true state, torque received and when")
    s.add_argument("--fault", action="append", default=[], metavar="KIND=VALUE",
                   help="inject a fault (below); repeatable")
    s.add_argument("--fault-seed", type=seed_arg, default=0,
                   help="seed of the drop/duplicate draws (default 0)")
    s.add_argument("--idle-timeout", type=real_arg(0.0, low_open=True), default=30.0,
                   help="give up after this long without a message [s] (default 30)")
    s.add_argument("--rt", type=int_arg(1, 99), default=None, metavar="PRIORITY",
                   help="serve at SCHED_FIFO PRIORITY (1-99) where permitted, so that the "
                        "emulator itself pauses less (e.g. 70, below the runner's 80)")
    s.add_argument("--max-lag", type=real_arg(0.0, low_open=True), default=20.0, metavar="MS",
                   help="real time: a pause of this process longer than MS ms (the host's, "
                        "not the rig's physics) shifts the rig's clock instead of running the "
                        "plant through it unattended (default 20)")
    return p


def _run(args: argparse.Namespace) -> int:
    faults = parse_faults(args.fault, seed=args.fault_seed)
    log = None if args.log is None else output_file(args.log, "--log", suffix=".csv",
                                                    create_folder=False)
    server = RigServer(get_scenario(args.scenario, name="--scenario"), port=args.port,
                       host=args.host, lockstep=args.lockstep, duration=args.duration,
                       seed=args.seed, trajectory=make_trajectory(args.trajectory),
                       faults=faults, log=log, idle_timeout=args.idle_timeout,
                       max_lag=args.max_lag / 1000.0, priority=args.rt)
    mode = "lockstep" if args.lockstep else "real time"
    print(f"rig: listening on udp://{server.host}:{server.port} ({mode}, scenario "
          f"{server.plant.scenario.name!r}, seed {args.seed}"
          + (f", faults {', '.join(args.fault)}" if faults.any else "") + ")", flush=True)
    res = server.serve()
    paused = (f", {res.pauses} pauses of this process shifted its clock (longest "
              f"{res.longest_pause * 1e3:.1f} ms)" if res.pauses else "")
    print(f"rig: {res.reason} (plant time {res.plant_time:.4f} s, {res.torques} torques, "
          f"{res.samples_sent} samples sent{paused})", flush=True)
    return res.exit_code


COMMAND = Command("rig", "the simulator playing the rig over UDP (twolink rig serve)",
                  _parser, _run)
"""``twolink rig``."""

if __name__ == "__main__":  # pragma: no cover - python -m twolink_gym.rig.cli
    sys.exit(run_command(COMMAND))
