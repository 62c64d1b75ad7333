"""``twolink robustness``: controllers, tuned gains and trained agents through a robustness
protocol (:mod:`twolink_gym.robustness`), the :class:`~twolink_gym.commands.Command` of the
entry point ``agents.robustness:COMMAND``.

The protocol, the runs of the controllers, the scoring and the files live in the simulator
(:mod:`twolink_gym.robustness`, which imports nothing of this package); this module adds
:class:`AgentPolicy` (an SB3 zip or a portable agent on its own env, through
:func:`agents.episodes.run_episodes`, so a world's numbers do not depend on the others) and
the command line::

    twolink robustness --quick --out rob_quick                  # the six controllers, CI size
    twolink robustness --controllers ncsmc,pd \\
        --gains ncsmc=docs/tuning/ncsmc/best_gains.json --model shipped --out rob

torch and stable-baselines3 are imported only when a zip is loaded, tqdm only for the
progress bar: the controllers alone need neither.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from twolink_gym.commands import Command, UsageError, new_parser, run_command
from twolink_gym.controllers import CONTROLLER_LABELS, CONTROLLERS
from twolink_gym.errors import InputError
from twolink_gym.files import ensure_dir
from twolink_gym.robustness import (
    PROTOCOL_NAMES,
    ControllerPolicy,
    Outcome,
    RobustnessProtocol,
    RobustnessResult,
    get_protocol,
    run_robustness,
    write_report,
)
from twolink_gym.scenarios import Scenario

from .api import check_layout, model_path
from .episodes import one_torch_thread, run_episodes
from .formats import load_agent, load_settings
from .model_io import AgentSettings
from .portable import is_portable, portable_label

__all__ = ["COMMAND", "DEFAULT_CONTROLLERS", "AgentPolicy", "build_parser", "main",
           "robustness"]

DEFAULT_CONTROLLERS = ("smc", "nsmc", "ncsmc", "blsmc", "sta", "pd")
"""The controllers of ``twolink robustness`` when no policy is named: the paper's three and
the field's baselines (docs/design.md §3), at their default gains."""


@dataclass
class AgentPolicy:
    """A trained agent (SB3 zip or portable) as a robustness policy: each level's scenario,
    duration and trajectory replace its env's, everything else (decision period, residual
    scale, base controller, observation) stays the agent's own."""

    model: Any
    settings: AgentSettings
    name: str
    source: str
    path: Path
    kind: str = "agent"
    checked: bool = False

    def run(self, scenario: Scenario, seeds: Sequence[int], duration: float,
            trajectory: str) -> Outcome:
        """The agent's episodes on ``scenario``'s worlds ``seeds`` (one at a time per world:
        :func:`agents.episodes.run_episodes`)."""
        kwargs = dict(self.settings.env_kwargs, scenario=scenario, duration=duration,
                      trajectory=trajectory)
        if not self.checked:  # the env must observe and act as the agent was trained to
            check_layout(self.settings, kwargs, self.path)
            self.checked = True
        r = run_episodes(self.model, self.settings.env_id, kwargs, seeds)
        return Outcome(metrics=r.metrics, diverged=r.diverged)


def agent_policy(text: str) -> AgentPolicy:
    """The agent a ``--model`` value names (a zip, a portable agent, ``shipped``,
    ``shipped-portable``): loaded, with its table name."""
    path = model_path(text)
    settings = load_settings(path)  # JSON only: a bad file is refused before any unpickling
    model, _ = load_agent(path)
    label = portable_label(path) if is_portable(path) else Path(path).name
    # the source as asked (``shipped``, or the path given), not the install's absolute path
    return AgentPolicy(model=model, settings=settings, source=text, path=Path(path),
                       name=f"{settings.algo.upper()} {settings.env} ({label})")


def gains_policy(spec: str) -> ControllerPolicy:
    """``CONTROLLER=FILE`` (``--gains``): the controller with the gains of FILE."""
    name, sep, file = spec.partition("=")
    name = name.strip().lower()
    with_gains = sorted(c for c, k in CONTROLLERS.items() if k.gains_type is not None)
    if not sep or not file or name not in with_gains:
        raise InputError(f"--gains must be CONTROLLER=FILE with CONTROLLER one of {with_gains}"
                         f", got {spec!r}")
    gtype = CONTROLLERS[name].gains_type
    assert gtype is not None
    gains = gtype.load(file, name="--gains")
    return ControllerPolicy(name, gains, name=f"{CONTROLLER_LABELS[name]} ({file})",
                            source=file)


def _controllers(text: str | None) -> list[str]:
    if text is None:
        return []
    names = [n.strip().lower() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in CONTROLLERS]
    if not names or bad:
        raise InputError(f"--controllers must be a comma list of {sorted(CONTROLLERS)}, got "
                         f"{text!r}")
    if len(set(names)) != len(names):
        raise InputError(f"--controllers names a controller twice: {text!r}")
    return names


class _Bar:
    """A tqdm bar of (policy, level) runs on stderr."""

    def __init__(self, total: int) -> None:
        from tqdm import tqdm  # noqa: PLC0415  optional: the rl extra's tqdm, for the bar only

        self.bar = tqdm(total=total, unit="level", desc="robustness", file=sys.stderr)

    def __call__(self, done: int, total: int, label: str) -> None:
        self.bar.set_postfix_str(label[:40], refresh=False)
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        self.bar.close()


def robustness(protocol: str | Path | RobustnessProtocol = "standard", *,
               controllers: Sequence[str] = (), gains: Sequence[str] = (),
               models: Sequence[str] = (), out: str | Path = "robustness",
               figures: bool = True, progress: bool = False,
               command: str | None = None) -> tuple[RobustnessResult, dict[str, Path]]:
    """Run ``controllers`` (default gains), ``gains`` (``CONTROLLER=FILE``) and ``models``
    (agents) through ``protocol`` (a built-in name, a file or a parsed protocol) and write
    the report into ``out`` (:func:`twolink_gym.robustness.write_report`). Every input is
    checked (and every agent loaded) before the first run."""
    proto = get_protocol(protocol)
    folder = ensure_dir(out)
    policies: list[Any] = [ControllerPolicy(c) for c in controllers]
    policies += [gains_policy(g) for g in gains]
    agents = [agent_policy(m) for m in models]
    policies += agents
    if not policies:
        raise UsageError("give --controllers, --gains or --model (or none of them for the "
                         "six built-in controllers)")
    names = [p.name for p in policies]
    if len(set(names)) != len(names):
        raise InputError(f"two policies have the same name: {names}")
    bar = _Bar(len(policies) * (1 + proto.n_points)) if progress else None
    t0 = time.perf_counter()
    try:
        with one_torch_thread():
            result = run_robustness(proto, policies, progress=bar)
    finally:
        if bar is not None:
            bar.close()
    result = RobustnessResult(protocol=result.protocol, policies=result.policies,
                              extra={"wall_s": time.perf_counter() - t0})
    versions = ("torch", "stable-baselines3", "gymnasium") if agents else ("gymnasium",)
    paths = write_report(result, folder, command=command, versions=versions, figures=figures)
    return result, paths


def build_parser() -> argparse.ArgumentParser:
    """The flags of ``twolink robustness``."""
    p = new_parser("robustness", (
        "Score controllers, tuned gains and trained agents for robustness: each criterion of a "
        "versioned protocol (model inaccuracy, Coulomb friction, payload, sensor period ...) "
        "is a sweep of levels; a policy passes a level when it stays within the protocol's "
        "tracking and chattering bounds. Writes robustness.json, leaderboard.md and a figure "
        "per criterion."), epilog=(
        "examples:\n"
        "  twolink robustness --quick --out rob_quick\n"
        "  twolink robustness --controllers ncsmc,pd --gains "
        "ncsmc=docs/tuning/ncsmc/best_gains.json \\\n"
        "      --model shipped --out rob"))
    p.add_argument("--protocol", metavar="FILE",
                   help="a protocol TOML (default: the built-in standard protocol; "
                        f"built-ins: {', '.join(PROTOCOL_NAMES)})")
    p.add_argument("--quick", action="store_true",
                   help="the small built-in protocol for CI (two levels per criterion, one "
                        "world, 3 s); not with --protocol")
    p.add_argument("--controllers", metavar="NAMES",
                   help=f"controllers at their default gains, a comma list of "
                        f"{', '.join(sorted(CONTROLLERS))} (default, when no --gains or "
                        f"--model is given: {','.join(DEFAULT_CONTROLLERS)})")
    p.add_argument("--gains", nargs="+", default=[], metavar="CONTROLLER=FILE",
                   help="controllers with a gains file each (JSON/TOML, e.g. best_gains.json "
                        "of twolink tune)")
    p.add_argument("--model", nargs="+", default=[], metavar="PATH",
                   help="trained agents: NAME.zip with NAME.json (loading runs pickled code: "
                        "trusted files only), a portable agent (DIR or DIR/agent.safetensors), "
                        "'shipped' or 'shipped-portable'")
    p.add_argument("--out", default="robustness", help="output folder (default: robustness)")
    p.add_argument("--no-figures", action="store_true", help="no figures")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _run(args: argparse.Namespace) -> int:
    if args.quick and args.protocol:
        raise UsageError("--quick is a built-in protocol: it does not go with --protocol")
    protocol = "quick" if args.quick else (args.protocol or "standard")
    controllers = _controllers(args.controllers)
    if not (controllers or args.gains or args.model):
        controllers = list(DEFAULT_CONTROLLERS)
    result, paths = robustness(protocol, controllers=controllers, gains=args.gains,
                               models=args.model, out=args.out, figures=not args.no_figures,
                               progress=not args.no_progress, command=args.command_line)
    pr = result.protocol
    print(f"protocol {pr.name} v{pr.version} (sha256 {pr.sha256[:12]}): "
          f"{len(result.policies)} policies x {1 + pr.n_points} levels (the nominal world "
          f"included) x {len(pr.seeds)} worlds in {result.extra['wall_s']:.0f} s")
    for rank, pol in enumerate(result.ranked(), start=1):
        scores = "  ".join(f"{k} {v:.2f}" for k, v in pol.scores.items())
        print(f"{rank:>2}. {pol.name}: overall {pol.overall:.2f}  ({scores})")
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


COMMAND = Command(
    name="robustness", summary="score controllers and agents over a robustness protocol",
    build_parser=build_parser, run=_run, extra="rl",
    requires=("torch", "stable_baselines3", "tqdm"))
"""``twolink robustness``."""


def main(argv: list[str] | None = None) -> int:
    """``twolink robustness ...``; returns the exit code."""
    return run_command(COMMAND, argv)
