"""The twolink command, and its three subcommands that need only the simulator.

``twolink NAME ...`` runs the subcommand registered as NAME (:mod:`twolink_gym.commands`:
entry points of the group ``twolink.commands``). This module defines ``reproduce``,
``simulate`` and ``bench``; ``tune`` comes from the ``tuning`` package, ``train`` and
``evaluate`` from ``agents``, each loaded only when it runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from . import __version__
from .bench.speed import run_speed_benchmark
from .commands import (
    EXIT_BAD_INPUT,
    Command,
    available_commands,
    load_command,
    new_parser,
    run_command,
)
from .controllers import CONTROLLERS
from .errors import InputError
from .files import atomic_output, atomic_write_text, output_file
from .metrics import metrics_table, metrics_to_jsonable
from .params import Gains
from .reproduce import reproduce
from .riglog import log_from_rollout, write_log
from .rollout import simulate
from .scenarios import SCENARIO_NAMES, Scenario, get_scenario
from .trajectories import TRAJECTORIES, Trajectory, load_fourier_table, make_trajectory
from .validation import real_arg, seed_arg

__all__ = ["BENCH", "REPRODUCE", "SIMULATE", "main"]


def _output_file(path: str | None, name: str, suffix: str | None = None) -> Path | None:
    """Check a file we will write (``--json``, ``--npz``) before any work: ValueError."""
    if path is None:
        return None
    return output_file(path, name, suffix=suffix, create_folder=False)


def _scenario_arg(spec: str, name: str) -> Scenario:
    """A built-in name or a .toml file, with ``name`` (the flag) in file errors."""
    if spec.endswith(".toml"):
        return Scenario.load(spec, name=name)
    try:
        return get_scenario(spec)
    except ValueError:
        raise InputError(f"{name} must be one of {list(SCENARIO_NAMES)} or a .toml file, got "
                         f"{spec!r}") from None


def _trajectory_arg(spec: str | None, name: str) -> Trajectory | None:
    """A trajectory name, or a Fourier-series table (.csv) of twolink identify --design."""
    if spec is None:
        return None
    if spec.lower().endswith(".csv"):
        return load_fourier_table(spec, name=name)
    if spec not in TRAJECTORIES:
        raise InputError(f"{name} must be one of {sorted(TRAJECTORIES)} or a .csv table of "
                         f"twolink identify --design, got {spec!r}")
    return make_trajectory(spec)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    gains = None
    if args.gains:
        gains = Gains.load(args.gains, name="--gains")
    reproduce(args.out, duration=args.duration, t_start=args.t_start,
              scenarios=tuple(args.scenarios), baselines=not args.no_baselines, gains=gains)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    json_path = _output_file(args.json, "--json")
    npz_path = _output_file(args.npz, "--npz", ".npz")
    log_path = _output_file(args.log, "--log", ".csv")
    scenario = _scenario_arg(args.scenario, "--scenario")
    trajectory = _trajectory_arg(args.trajectory, "--trajectory")
    gains = None
    if args.gains:
        gtype = CONTROLLERS[args.controller].gains_type
        if gtype is None:
            raise InputError(f"--gains: controller {args.controller!r} takes no gains")
        gains = gtype.load(args.gains, name="--gains")
    r = simulate(args.controller, gains=gains, scenario=scenario, duration=args.duration,
                 seed=args.seed, trajectory=trajectory, t_start=args.t_start)
    if r.diverged:
        print(f"DIVERGED at t = {r.diverged_at:.4f} s", file=sys.stderr)
    print(metrics_table({args.controller: r.metrics}))
    if json_path is not None:
        atomic_write_text(json_path, json.dumps(metrics_to_jsonable(r.metrics), indent=1) + "\n",
                          name="--json")
    if npz_path is not None:
        with atomic_output(npz_path, name="--npz") as tmp:
            np.savez(tmp, t=r.t, q=r.q, dq=r.dq, q_des=r.q_des, dq_des=r.dq_des, tau=r.tau,
                     q_meas=r.q_meas, dq_meas=r.dq_meas, sliding=r.sliding)
    if log_path is not None:
        write_log(log_path, log_from_rollout(r), name="--log")
    return 1 if r.diverged else 0


def _cmd_bench(args: argparse.Namespace) -> int:
    json_path = _output_file(args.json, "--json")
    run_speed_benchmark(quick=args.quick, json_path=json_path, cold_compile=args.cold_compile,
                        wait_quiet=args.wait_quiet)
    return 0


def _reproduce_parser() -> argparse.ArgumentParser:
    r = new_parser("reproduce", "The paper comparison: SMC, NSMC and NCSMC (and the field's "
                   "baselines) on the paper's scenarios; writes the Fig. 7-9 analogues and the "
                   "metrics tables (Markdown, CSV, JSON) and prints the tables.")
    r.add_argument("--out", default="results", help="output folder (default: results)")
    r.add_argument("--duration", type=real_arg(0.0, low_open=True), default=10.0,
                   help="seconds (default 10)")
    r.add_argument("--t-start", type=real_arg(0.0), default=0.0,
                   help="leave t < T out of the metrics (default 0)")
    r.add_argument("--scenarios", nargs="+", default=["paper", "ideal"],
                   help=f"scenarios for the tables, names in {list(SCENARIO_NAMES)} or .toml "
                        "files; the first also gets the figures")
    r.add_argument("--no-baselines", action="store_true",
                   help="only SMC, NSMC, NCSMC (no BL-SMC, super-twisting, PD)")
    r.add_argument("--gains", metavar="FILE",
                   help="NCSMC gains (.json/.toml, e.g. best_gains.json of twolink tune) run as "
                        "'NCSMC (tuned)' beside the paper's gains")
    return r


def _simulate_parser() -> argparse.ArgumentParser:
    s = new_parser("simulate", "One closed-loop run of a controller; prints its metrics.")
    s.add_argument("controller", choices=sorted(CONTROLLERS))
    s.add_argument("--scenario", default="paper",
                   help=f"one of {list(SCENARIO_NAMES)} or a .toml file")
    s.add_argument("--gains", help="a gains file (.json or .toml) for the controller")
    s.add_argument("--trajectory", default=None, metavar="NAME|FILE.csv",
                   help=f"the reference: one of {sorted(TRAJECTORIES)} (default sinusoid), or "
                        "a Fourier-series table written by twolink identify --design")
    s.add_argument("--duration", type=real_arg(0.0, low_open=True), default=10.0,
                   help="seconds, > 0 (default 10)")
    s.add_argument("--seed", type=seed_arg, default=0,
                   help="the scenario's seed, an integer in [0, 2**63) (default 0)")
    s.add_argument("--t-start", type=real_arg(0.0), default=0.0,
                   help="leave t < T out of the metrics (default 0)")
    s.add_argument("--json", help="write the metrics as JSON here (the folder must exist)")
    s.add_argument("--npz", help="write the rollout arrays here (a .npz file)")
    s.add_argument("--log", metavar="FILE.csv",
                   help="write the run as a rig log here (the CSV format twolink identify "
                        "reads: t, q1, q2 measured, tau1, tau2 applied, q1_des, q2_des, "
                        "dq1_meas, dq2_meas)")
    return s


def _bench_parser() -> argparse.ArgumentParser:
    b = new_parser("bench", "Speed benchmark of the rollout kernel, beside Gymnasium's "
                   "Acrobot-v1 and a scipy solve_ivp simulation of the same closed loop.")
    b.add_argument("--quick", action="store_true", help="small sizes for a smoke test")
    b.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    b.add_argument("--cold-compile", action="store_true",
                   help="also time compiling from an empty numba cache")
    b.add_argument("--wait-quiet", type=real_arg(0.0), default=0.0, metavar="SECONDS",
                   help="before each measurement, wait up to SECONDS for a quiet machine")
    return b


REPRODUCE = Command("reproduce", "the paper comparison: Fig. 7-9 analogues and metrics tables",
                    _reproduce_parser, _cmd_reproduce)
SIMULATE = Command("simulate", "one closed-loop run; prints its metrics", _simulate_parser,
                   _cmd_simulate)
BENCH = Command("bench", "speed benchmark of the kernel beside Acrobot-v1 and solve_ivp",
                _bench_parser, _cmd_bench)


def _top_help() -> str:
    lines = ["usage: twolink [--version] [--help] [--debug] COMMAND [ARGS]",
             "",
             f"twolink-gym {__version__}: sliding-mode control of a 2-DoF arm with filtered "
             "Hall sensing, simulated.",
             "",
             "--debug: on an internal error (a bug, exit code 70), print its traceback",
             "",
             "commands (twolink COMMAND --help for each):"]
    names = available_commands()
    width = max((len(n) for n in names), default=8) + 2
    for name in names:
        try:
            cmd = load_command(name)
            text = cmd.summary + (f" (needs the {cmd.extra} extra)" if cmd.extra else "")
        except Exception as exc:  # a broken plugin must not break the listing
            text = f"(cannot be loaded: {exc})"
        lines.append(f"  {name:<{width}}{text}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``twolink`` command: returns the exit code.

    ``twolink --version``, ``twolink --help``, or ``twolink NAME ARGS`` for a registered
    command (:func:`twolink_gym.commands.run_command` gives every command the same error path).
    """
    argv = sys.argv[1:] if argv is None else list(argv)
    debug = bool(argv) and argv[0] == "--debug"
    if debug:
        argv = argv[1:]
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0 if argv else 2
    if argv[0] == "--version":
        print(f"twolink-gym {__version__}")
        return 0
    try:
        cmd = load_command(argv[0])
    except InputError as exc:
        print(f"usage: twolink [--version] [--help] [--debug] COMMAND [ARGS]\n"
              f"twolink: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return run_command(cmd, argv[1:], debug=debug)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
