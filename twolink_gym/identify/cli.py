"""``twolink identify``: calibrate the simulator to a rig from a logged run, or design the run.

    twolink identify LOG.csv [LOG.csv ...] --out DIR [--scenario BASE] [--model rigid]
                     [--validate LOG.csv [LOG.csv ...]] [--torque-weight W] [--no-refine]
                     [--no-figures] [--zero {up,down}] [--columns t=time,q1=pos1,...]
    twolink identify --design OUT.csv [--duration 30] [--scenario S] [--seed N]

The first fits (:func:`twolink_gym.identify.identify`) and writes ``DIR/scenario.toml``,
``fit.json``, ``report.md`` and the figures; the second writes an excitation reference to run
on the rig (:mod:`twolink_gym.identify.design`). Bad input is one line and exit code 2
(:func:`twolink_gym.commands.run_command`).
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from ..commands import Command, UsageError, new_parser
from ..files import output_file
from ..riglog import ZEROS, parse_columns
from ..scenarios import get_scenario
from ..validation import real_arg, seed_arg
from .api import identify, verdict_lines
from .baseparams import BASE_NAMES, BASE_UNITS, LINK_NAMES, LINK_UNITS
from .design import design_excitation, write_design
from .report import param_unit

__all__ = ["COMMAND"]

_EPILOG = """\
The log is a CSV with a header row, SI units, one row per control step: t [s], q1, q2 (the
measured angles [rad]), tau1, tau2 (the applied joint torques [N m]); q1_des, q2_des,
dq1_meas, dq2_meas are optional. t is the controller's clock: late rows, clock drift
and gaps are accepted (resampled, split; report.md says what was done), and the fitted
scenario runs at the log's period. twolink simulate ... --log FILE.csv writes one.
docs/identify.md describes the method, the log conventions and the limits.

examples:
  twolink identify --design excitation.csv --duration 30
  twolink identify rig_log.csv --out my_rig
  twolink reproduce --scenarios my_rig/scenario.toml --out results_my_rig
"""


def _parser() -> argparse.ArgumentParser:
    p = new_parser("identify", "Calibrate the simulator to your rig: fit the actuators' rotor "
                   "inertia, viscous and Coulomb friction per joint and the tip payload to a "
                   "logged run, check the fit on held-out data, and judge the paper's verdict "
                   "on the fitted rig. Or (--design) write an excitation to run on the rig.",
                   _EPILOG)
    p.add_argument("log", nargs="*", metavar="LOG.csv",
                   help="the logged run(s) to fit, together")
    p.add_argument("--out", metavar="DIR", help="output folder (with LOG)")
    p.add_argument("--scenario", default=None, metavar="BASE",
                   help="the base scenario, a built-in name or a .toml file (default: paper): "
                        "the arm's lengths and nominal masses, the sensing and the timing")
    p.add_argument("--validate", metavar="LOG.csv", nargs="+",
                   help="other log(s) to predict instead of the last 20 %% of each LOG")
    p.add_argument("--model", choices=("rigid", "point-mass"), default=None,
                   help="rigid (default): the base parameters of a rigid arm with distributed "
                        "links and per-joint friction, and a consistent set of link "
                        "parameters; point-mass: the base scenario's arm kept, rotor inertia, "
                        "friction and the tip payload fitted to one log")
    p.add_argument("--torque-weight", type=real_arg(0.0), default=None,
                   help="the torque term's weight in the rigid refinement's criterion "
                        "(default 0.03; 0: the simulated angles alone)")
    p.add_argument("--no-refine", action="store_true",
                   help="keep the linear fit (no refinement by simulation)")
    p.add_argument("--no-figures", action="store_true", help="no PNGs")
    p.add_argument("--zero", choices=ZEROS, default=None,
                   help="where the logs' angle zero is: up (default; from the upward vertical, "
                        "the simulator's) or down (q1 from the hanging position, same sense; "
                        "q2 relative to link 1 either way)")
    p.add_argument("--columns", metavar="OURS=THEIRS,...", default=None,
                   help="the logs' own column names, e.g. t=time,q1=pos_meas1,q2=pos_meas2,"
                        "tau1=tau_meas1,tau2=tau_meas2 (the others ignored)")
    d = p.add_argument_group("design (instead of LOG)")
    d.add_argument("--design", metavar="OUT.csv",
                   help="write an excitation reference here (the folder must exist)")
    d.add_argument("--duration", type=real_arg(0.0, low_open=True), default=None,
                   help="its duration and period [s] (default 30)")
    d.add_argument("--seed", type=seed_arg, default=None,
                   help="seed of the design's search (default 0)")
    d.add_argument("--center", metavar="Q1,Q2", default=None,
                   help="the posture it swings about [rad], from the upward vertical (the "
                        "simulator's convention, as the CSV is): 1.5708,0 (default) the arm "
                        "horizontal, 3.14159,0 hanging. --model picks the regressor it "
                        "conditions (default rigid, the fit's default)")
    return p


def _check(args: argparse.Namespace) -> None:
    if (not args.log) == (args.design is None):
        raise UsageError("give exactly one of LOG.csv (fit a log) or --design OUT.csv (write an "
                         "excitation)")
    if args.design is not None:
        given = [flag for flag, v in (("--out", args.out), ("--validate", args.validate),
                                      ("--no-refine", args.no_refine),
                                      ("--no-figures", args.no_figures),
                                      ("--torque-weight", args.torque_weight),
                                      ("--zero", args.zero),
                                      ("--columns", args.columns))
                 if v is not None and v is not False]
        if given:
            raise UsageError(f"{', '.join(given)} go with LOG.csv, not with --design")
    else:
        if args.out is None:
            raise UsageError("LOG.csv needs --out DIR (the folder for the fitted scenario and "
                             "the report)")
        given = [flag for flag, v in (("--duration", args.duration), ("--seed", args.seed),
                                      ("--center", args.center))
                 if v is not None]
        if given:
            raise UsageError(f"{', '.join(given)} go with --design, not with LOG.csv")


def _design(args: argparse.Namespace) -> int:
    path = output_file(args.design, "--design", suffix=".csv", create_folder=False)
    scenario = get_scenario(args.scenario or "paper", name="--scenario")
    duration = 30.0 if args.duration is None else args.duration
    center = None if args.center is None else _center(args.center)
    model = args.model or "rigid"
    traj = design_excitation(duration, scenario=scenario, seed=0 if args.seed is None
                             else args.seed, model=model, center=center)
    write_design(path, traj, duration, scenario.control_period)
    c1, c2 = (float(x) for x in np.broadcast_to(np.asarray(traj.offset, dtype=float), (2,)))
    print(f"wrote {path}: a {duration:g} s excitation for the '{scenario.name}' arm (the "
          f"{model} model's regressor, about q = ({c1:.4g}, {c2:.4g}) rad "
          f"from the upward vertical). Run it on the rig (or: twolink simulate ncsmc "
          f"--trajectory {path} --duration {duration:g} --log LOG.csv), then: twolink identify "
          f"LOG.csv --out DIR" + ("" if model == "rigid" else f" --model {model}"))
    return 0


def _center(text: str) -> tuple[float, float]:
    """``--center Q1,Q2`` as two finite angles [rad]."""
    parts = [x.strip() for x in text.split(",")]
    try:
        q = tuple(float(x) for x in parts)
    except ValueError:
        q = ()
    if len(q) != 2 or not all(math.isfinite(x) for x in q):
        raise UsageError(f"--center must be two angles Q1,Q2 [rad], e.g. 3.14159,0; got "
                         f"{text!r}")
    return q[0], q[1]


def _fmt(v: float) -> str:
    return f"{v:.4g}" if math.isfinite(v) else "n/a"


def _run(args: argparse.Namespace) -> int:
    _check(args)
    if args.design is not None:
        return _design(args)

    res = identify(args.log, args.out, scenario=args.scenario or "paper",
                   validate=args.validate, model=args.model or "rigid",
                   refine=not args.no_refine, figures=not args.no_figures,
                   torque_weight=args.torque_weight, say=None, zero=args.zero or "up",
                   columns=parse_columns(args.columns) if args.columns else None)
    units = {n: u for n, u in zip(res.names, _units(res.names), strict=True)}
    print(f"fitted {res.source} on the base '{res.base.name}' in "
          f"{res.seconds['total']:.1f} s:")
    print(f"  {'parameter':<16} {'value':>10}  {'+- stderr':>10}  {'base':>8}  unit")
    for i, n in enumerate(res.names):
        mark = "" if res.identified[i] else "  (not identified)"
        print(f"  {n:<16} {_fmt(res.values[i]):>10}  {_fmt(res.stderr[i]):>10}  "
              f"{_fmt(res.base_values[i]):>8}  {units[n]}{mark}")
    if res.links is not None:
        print("  a consistent arm with these base parameters (scenario.toml):")
        for n, u in zip(LINK_NAMES, LINK_UNITS, strict=True):
            print(f"  {n:<16} {_fmt(getattr(res.links, n)):>10}  {u}")
    print(f"held-out data, {res.held_out_source}: RMS angle error joint 1 / 2 "
          f"fitted {_mrad(res.rms_fitted)} mrad, base {_mrad(res.rms_base)} mrad")
    if res.verdict is not None:
        print("the paper's verdict on your rig:")
        for line in verdict_lines(res.verdict):
            print(f"  {line}")
        if res.ranking:
            print("best controller at its default gains: " + res.ranking[0].label)
    for w in res.warnings:
        print(f"warning: {w}")
    print("wrote " + ", ".join(str(p) for p in res.files.values()))
    return 0


def _units(names: tuple[str, ...]) -> list[str]:
    base_units = dict(zip(BASE_NAMES, BASE_UNITS, strict=True))
    return [base_units.get(n) or param_unit(n) for n in names]


def _mrad(v: object) -> str:
    return " / ".join(f"{x * 1e3:.3g}" for x in np.asarray(v, dtype=float))


COMMAND = Command("identify", "calibrate the simulator to your rig from a logged run",
                  _parser, _run)
