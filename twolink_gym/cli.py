"""The ``twolink`` command: reproduce, simulate, bench, tune, train, evaluate.

Each subcommand dispatches to its package; packages beyond the simulator (``tuning``,
``agents``) are imported only by the subcommand that needs them (DESIGN.md section 7).
"""

from __future__ import annotations

import argparse
import json
import runpy
import sys
from collections.abc import Callable
from pathlib import Path

__all__ = ["main"]


def _finite(low: float, low_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: a finite number >= ``low`` (> ``low`` if ``low_open``)."""

    def parse(text: str) -> float:
        from ._validation import check_real

        try:
            return check_real("value", float(text), low=low, low_open=low_open)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None

    return parse


def _seed(text: str) -> int:
    from ._validation import check_seed

    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**63), got {text!r}") \
            from None
    try:
        return int(check_seed("seed", value, allow_none=False))  # type: ignore[arg-type]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("seed ")) from None


def _output_file(path: str | None, name: str, suffix: str | None = None) -> Path | None:
    """Check a file we will write (``--json``, ``--npz``) before any work: ValueError."""
    if path is None:
        return None
    from .files import output_file

    return output_file(path, name, suffix=suffix, create_folder=False)


def _scenario_arg(spec: str, name: str) -> object:
    """A built-in name or a .toml file, with ``name`` (the flag) in file errors."""
    from .scenarios import SCENARIO_NAMES, Scenario, get_scenario

    if spec.endswith(".toml"):
        return Scenario.load(spec, name=name)
    try:
        return get_scenario(spec)
    except ValueError:
        raise ValueError(f"{name} must be one of {list(SCENARIO_NAMES)} or a .toml file, got "
                         f"{spec!r}") from None


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from .reproduce import reproduce

    gains = None
    if args.gains:
        from .params import Gains

        gains = Gains.load(args.gains, name="--gains")
    reproduce(args.out, duration=args.duration, t_start=args.t_start,
              scenarios=tuple(args.scenarios), baselines=not args.no_baselines, gains=gains)
    return 0


def _cmd_simulate(args: argparse.Namespace) -> int:
    from .files import atomic_output, atomic_write_text
    from .metrics import metrics_table, metrics_to_jsonable
    from .rollout import simulate

    json_path = _output_file(args.json, "--json")
    npz_path = _output_file(args.npz, "--npz", ".npz")
    scenario = _scenario_arg(args.scenario, "--scenario")
    gains = None
    if args.gains:
        from .controllers import CONTROLLERS

        gtype = CONTROLLERS[args.controller].gains_type
        if gtype is None:
            raise ValueError(f"--gains: controller {args.controller!r} takes no gains")
        gains = gtype.load(args.gains, name="--gains")
    r = simulate(args.controller, gains=gains, scenario=scenario, duration=args.duration,
                 seed=args.seed, trajectory=args.trajectory, t_start=args.t_start)
    if r.diverged:
        print(f"DIVERGED at t = {r.diverged_at:.4f} s", file=sys.stderr)
    print(metrics_table({args.controller: r.metrics}))
    if json_path is not None:
        atomic_write_text(json_path, json.dumps(metrics_to_jsonable(r.metrics), indent=1) + "\n",
                          name="--json")
    if npz_path is not None:
        import numpy as np

        with atomic_output(npz_path, name="--npz") as tmp:
            np.savez(tmp, t=r.t, q=r.q, dq=r.dq, q_des=r.q_des, dq_des=r.dq_des, tau=r.tau,
                     q_meas=r.q_meas, dq_meas=r.dq_meas, sliding=r.sliding)
    return 1 if r.diverged else 0


def _cmd_bench(args: argparse.Namespace) -> int:
    script = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_speed.py"
    if not script.exists():
        raise ValueError("twolink bench runs benchmarks/bench_speed.py from a source checkout; "
                         f"it was not found at {script}")
    _output_file(args.json, "--json")
    argv = [str(script)]
    if args.quick:
        argv.append("--quick")
    if args.json is not None:
        argv += ["--json", args.json]
    if args.cold_compile:
        argv.append("--cold-compile")
    if args.wait_quiet:
        argv += ["--wait-quiet", repr(args.wait_quiet)]
    sys.argv = argv
    runpy.run_path(str(script), run_name="__main__")
    return 0


_AGENT_COMMANDS = {"train": "train_main", "evaluate": "evaluate_main"}
"""Subcommands forwarded to ``agents.cli`` (imported only when they run: torch and SB3)."""


def _cmd_agents(command: str, argv: list[str]) -> int:
    try:
        from agents import cli as agents_cli
    except ImportError as exc:
        print(f"twolink {command}: cannot import the agents package ({exc}); it needs the RL "
              "extra: pip install \"twolink-gym[rl]\"", file=sys.stderr)
        return 2
    return int(getattr(agents_cli, _AGENT_COMMANDS[command])(argv))


def _cmd_tune(argv: list[str]) -> int:
    try:
        from tuning import cli as tuning_cli
    except ImportError as exc:
        print(f"twolink tune: cannot import the tuning package ({exc}); it needs the tuning "
              "extra: pip install \"twolink-gym[tuning]\"", file=sys.stderr)
        return 2
    return int(tuning_cli.main(argv))


def build_parser() -> argparse.ArgumentParser:
    from .controllers import CONTROLLERS
    from .scenarios import SCENARIO_NAMES
    from .trajectories import TRAJECTORIES

    p = argparse.ArgumentParser(prog="twolink", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("reproduce", help="the paper comparison: Fig. 7-9 analogues and tables")
    r.add_argument("--out", default="results", help="output folder (default: results)")
    r.add_argument("--duration", type=_finite(0.0, low_open=True), default=10.0,
                   help="seconds (default 10)")
    r.add_argument("--t-start", type=_finite(0.0), default=0.0,
                   help="leave t < T out of the metrics (default 0)")
    r.add_argument("--scenarios", nargs="+", default=["paper", "ideal"],
                   help=f"scenarios for the tables, names in {list(SCENARIO_NAMES)} or .toml "
                        "files; the first also gets the figures")
    r.add_argument("--no-baselines", action="store_true",
                   help="only SMC, NSMC, NCSMC (no BL-SMC, super-twisting, PD)")
    r.add_argument("--gains", metavar="FILE",
                   help="NCSMC gains (.json/.toml, e.g. best_gains.json of twolink tune) run as "
                        "'NCSMC (tuned)' beside the paper's gains")
    r.set_defaults(func=_cmd_reproduce)

    s = sub.add_parser("simulate", help="one closed-loop run; prints its metrics")
    s.add_argument("controller", choices=sorted(CONTROLLERS))
    s.add_argument("--scenario", default="paper",
                   help=f"one of {list(SCENARIO_NAMES)} or a .toml file")
    s.add_argument("--gains", help="a gains file (.json or .toml) for the controller")
    s.add_argument("--trajectory", choices=sorted(TRAJECTORIES), default=None)
    s.add_argument("--duration", type=_finite(0.0, low_open=True), default=10.0,
                   help="seconds, > 0 (default 10)")
    s.add_argument("--seed", type=_seed, default=0,
                   help="the scenario's seed, an integer in [0, 2**63) (default 0)")
    s.add_argument("--t-start", type=_finite(0.0), default=0.0,
                   help="leave t < T out of the metrics (default 0)")
    s.add_argument("--json", help="write the metrics as JSON here (the folder must exist)")
    s.add_argument("--npz", help="write the rollout arrays here (a .npz file)")
    s.set_defaults(func=_cmd_simulate)

    b = sub.add_parser("bench", help="speed benchmark (benchmarks/bench_speed.py)")
    b.add_argument("--quick", action="store_true", help="small sizes for a smoke test")
    b.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    b.add_argument("--cold-compile", action="store_true",
                   help="also time compiling from an empty numba cache")
    b.add_argument("--wait-quiet", type=_finite(0.0), default=0.0, metavar="SECONDS",
                   help="before each measurement, wait up to SECONDS for a quiet machine")
    b.set_defaults(func=_cmd_bench)

    t = sub.add_parser("tune", help="tune a controller's gains with Optuna: twolink tune --help",
                       add_help=False)
    t.add_argument("rest", nargs=argparse.REMAINDER, help="arguments (see --help)")

    for name, text in (("train", "train an SB3 agent (residual RL, gain picking): twolink train "
                                 "--help"),
                       ("evaluate", "evaluate agents and baselines on held-out worlds: twolink "
                                    "evaluate --help")):
        a = sub.add_parser(name, help=text, add_help=False)
        a.add_argument("rest", nargs=argparse.REMAINDER, help="arguments (see --help)")
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``twolink`` command."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] == "tune":  # every flag, --help too, goes to tuning.cli
        return _cmd_tune(argv[1:])
    if argv and argv[0] in _AGENT_COMMANDS:  # every flag, --help too, goes to agents.cli
        return _cmd_agents(argv[0], argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except ValueError as exc:  # bad input: one line, no traceback (issue 9)
        print(f"twolink {args.command}: error: {exc}".replace("\n", " "), file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
