"""``twolink export``: take a controller or a trained agent to a real-time loop.

- ``twolink export --controller ncsmc --gains best_gains.json [--scenario paper] --out DIR``
  writes the controller as dependency-free C99 (:func:`twolink_gym.export.export_controller`):
  ``DIR/twolink_controller.h``, ``.c``, ``example.c`` and the one-line build command.
- ``twolink export --model RUN/best_model.zip --out DIR`` writes the agent in files anyone can
  load (:func:`agents.portable.export_agent`): ``DIR/agent.safetensors`` (the weights),
  ``DIR/agent.json`` (its settings) and ``DIR/policy.onnx`` (checked with onnxruntime against
  the torch policy); for a residual agent also the whole residual controller as C
  (:func:`twolink_gym.export.c_policy.export_residual`: the base controller, the observation
  builder, the network, the action filter and scale).
- Beside the C law, the real-time runner (:func:`twolink_gym.export.runner.export_runner`):
  ``twolink_run.c``, the rig interface ``twolink_rig.h`` with ``rig_udp.c`` and
  ``rig_stub.c``, the reference ``twolink_reference.c`` (``--trajectory``) and a ``Makefile``
  whose default target builds ``twolink_run`` (docs/deploy.md, "Run it on the rig").

``--float32`` makes the C single precision. Bad input (an unknown controller, gains out of
range, a model of another kind or a truncated one, an output folder that takes no files): one
line on stderr, exit code 2.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from twolink_gym.commands import Command, UsageError, new_parser
from twolink_gym.controllers import CONTROLLERS
from twolink_gym.errors import InputError
from twolink_gym.export import export_controller
from twolink_gym.export.c_policy import export_residual
from twolink_gym.export.policy import load_policy
from twolink_gym.export.runner import export_runner, reference_source
from twolink_gym.files import ensure_dir
from twolink_gym.scenarios import SCENARIO_NAMES, Scenario, get_scenario
from twolink_gym.trajectories import make_trajectory

from .api import model_path
from .formats import load_settings
from .portable import export_agent

__all__ = ["COMMAND", "build_parser"]

_EPILOG = """\
examples:
  twolink export --controller ncsmc --gains tune_ncsmc/best_gains.json --out deploy_ncsmc
  twolink export --controller pd --scenario paper --float32 --out deploy_pd
  twolink export --model shipped --out deploy_residual
  cc -std=c99 -O2 -o loop deploy_ncsmc/example.c deploy_ncsmc/twolink_controller.c -lm
"""


def build_parser() -> argparse.ArgumentParser:
    p = new_parser("export", "Write a controller (C99) or a trained agent (safetensors, JSON, "
                   "ONNX and, for a residual agent, C99) for a real-time loop.", _EPILOG)
    what = p.add_mutually_exclusive_group(required=True)
    what.add_argument("--controller", choices=sorted(c for c, k in CONTROLLERS.items()
                                                     if k.gains_type is not None),
                      help="a controller with gains, exported as C")
    what.add_argument("--model", metavar="PATH",
                      help="a trained agent: NAME.zip with NAME.json beside it (its folder), "
                           "or 'shipped'; loading the zip runs pickled code: trusted files "
                           "only")
    p.add_argument("--gains", metavar="FILE",
                   help="with --controller: a gains file (.json/.toml, e.g. twolink tune's "
                        "best_gains.json; default: the controller's default gains)")
    p.add_argument("--scenario", default=None,
                   help="with --controller: the scenario whose sensing chain, model and limit "
                        "are exported, a built-in name or a .toml file (default paper)")
    p.add_argument("--trajectory", default=None, metavar="NAME|FILE.csv",
                   help="with --controller: the reference the real-time runner (twolink_run) "
                        "follows, a trajectory name or a Fourier table of twolink identify "
                        "--design (default: the default sinusoid, as twolink simulate)")
    p.add_argument("--float32", action="store_true", help="single-precision C (float)")
    p.add_argument("--out", required=True, help="output folder")
    return p


def _run(args: argparse.Namespace) -> int:
    if args.model is not None and (args.gains is not None or args.scenario is not None
                                   or args.trajectory is not None):
        raise UsageError("--gains and --scenario go with --controller (and --trajectory); a "
                         "model exports the gains, scenario and reference it was trained with")
    out = ensure_dir(args.out, "--out")
    if args.controller is not None:
        return _export_controller(args, out)
    return _export_model(args, out)


def _export_controller(args: argparse.Namespace, out: Path) -> int:
    gains = None
    if args.gains is not None:
        gt = CONTROLLERS[args.controller].gains_type
        assert gt is not None  # --controller offers only controllers with gains
        gains = gt.load(args.gains, name="--gains")
    spec = args.scenario or "paper"
    if spec.endswith(".toml"):
        scenario = Scenario.load(spec, name="--scenario")
    elif spec in SCENARIO_NAMES:
        scenario = get_scenario(spec)
    else:
        raise InputError(f"--scenario must be one of {list(SCENARIO_NAMES)} or a .toml file, "
                         f"got {spec!r}")
    trajectory = make_trajectory(args.trajectory)  # checked before anything is written
    reference_source(trajectory)
    res = export_controller(args.controller, gains, scenario, out, float32=args.float32,
                            source=args.gains or "default gains")
    run = export_runner(out, res.controller, scenario, trajectory)
    print("wrote " + ", ".join(str(p) for p in (res.header, res.source, res.example,
                                                 res.readme, *run.paths.values())))
    print(f"the real-time runner (in {res.folder}): make && ./twolink_run --rig "
          "udp://HOST:PORT --duration S --log run.csv --stats stats.json")
    print(f"build (in {res.folder}): {res.build_command}")
    return 0


def _export_model(args: argparse.Namespace, out: Path) -> int:
    path = model_path(args.model)
    settings = load_settings(path)  # the JSON beside the zip, checked before any pickle
    paths = dict(export_agent(path, out))
    if settings.env == "residual":
        res = export_residual(load_policy(paths["safetensors"]), settings.env_kwargs, out,
                              float32=args.float32)
        paths.update({p.name: p for p in res.paths})
        print(f"build (in {out}): cc -std=c99 -O2 -ffp-contract=off -c "
              f"{' '.join(p.name for p in res.sources)}  (link with -lm; the base controller "
              f"alone: {res.base.build_command})")
        cfg = res.settings.config
        try:
            run = export_runner(out, f"{cfg.controller} + residual agent", cfg.scenario,
                                cfg.trajectory, residual=True)
        except InputError as exc:  # a reference the runner cannot compute (drawn per episode)
            print(f"note: no real-time runner: {exc}")
        else:
            paths.update(run.paths)
            print(f"the real-time runner (in {out}): make && ./twolink_run --rig "
                  "udp://HOST:PORT --duration S --log run.csv")
    else:
        print(f"note: a {settings.env} agent is exported as safetensors/JSON/ONNX only; the C "
              "export covers residual agents (base controller + network)")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


COMMAND = Command(
    name="export", summary="a controller (C99) or a trained agent (safetensors, ONNX, C99)",
    build_parser=build_parser, run=_run, extra="export",
    requires=("torch", "stable_baselines3", "onnx", "onnxruntime", "safetensors"))
"""``twolink export``."""
