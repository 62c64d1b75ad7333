"""Run policies through a robustness protocol and score them.

A policy is any object with a ``name``, a ``kind`` and a ``source`` (for the tables) and a
method ``run(scenario, seeds, duration, trajectory) -> Outcome``: the metrics of one episode
per world (docs/design.md §5, shape (worlds, 2)) and which worlds were lost.
:class:`ControllerPolicy` runs a compiled controller through the batched kernel
(:func:`twolink_gym.evaluate`); an agent (package ``agents``) brings its own ``run`` on its
env, so this module needs no RL library.

Scoring (the protocol's :class:`~twolink_gym.robustness.protocol.Bounds`): at each level the
policy's metrics are averaged over the worlds per joint; the level is **passed** when no
world was lost and the worse joint's ``rms_error`` and ``tv_rate`` are within the bounds
(:func:`passes`). A criterion's score is the fraction of its levels passed, over all its
sweeps (:func:`criterion_scores`), in [0, 1]; the overall score is the mean of the criteria's
(each criterion weighs the same, however many levels it has).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from ..controllers import CONTROLLER_LABELS, CONTROLLERS
from ..errors import InputError
from ..metrics import METRIC_KEYS
from ..params import GainSet
from ..rollout import evaluate
from ..scenarios import Scenario
from .protocol import Bounds, Point, RobustnessProtocol

__all__ = ["ControllerPolicy", "LevelResult", "Outcome", "PolicyResult", "RobustnessPolicy",
           "RobustnessResult", "criterion_scores", "passes", "run_robustness", "summarize"]

SUMMARY_KEYS = ("rms_error", "max_error", "tv_rate", "hf_rms", "saturation_fraction")
"""The metrics kept per level (each the mean over the worlds, per joint)."""


@dataclass(frozen=True)
class Outcome:
    """One policy on one scenario: ``metrics[key]`` (worlds, 2) per world and joint (inf
    where the world was lost) and ``diverged`` (worlds,)."""

    metrics: Mapping[str, np.ndarray]
    diverged: np.ndarray


class RobustnessPolicy(Protocol):
    """What :func:`run_robustness` needs of a policy (module docstring)."""

    name: str
    kind: str
    source: str

    def run(self, scenario: Scenario, seeds: Sequence[int], duration: float,
            trajectory: str) -> Outcome:
        """The episode of every world ``seeds`` on ``scenario``, ``duration`` s long."""
        ...


@dataclass(frozen=True)
class ControllerPolicy:
    """A compiled controller (a name of :data:`twolink_gym.controllers.CONTROLLERS`) with
    ``gains`` (None: its defaults), run by :func:`twolink_gym.evaluate` on every world at
    once (a world's metrics do not depend on the others: the kernel's arms are independent
    lanes)."""

    controller: str
    gains: GainSet | None = None
    name: str = ""
    source: str = ""
    kind: str = "controller"

    def __post_init__(self) -> None:
        if self.controller not in CONTROLLERS:
            raise InputError(f"controller must be one of {sorted(CONTROLLERS)}, got "
                             f"{self.controller!r}")
        if not self.name:
            which = "default" if self.gains is None else "tuned"
            object.__setattr__(self, "name",
                               f"{CONTROLLER_LABELS[self.controller]} ({which} gains)")
        if not self.source:
            object.__setattr__(self, "source", "default gains" if self.gains is None else "")

    def run(self, scenario: Scenario, seeds: Sequence[int], duration: float,
            trajectory: str) -> Outcome:
        """:func:`twolink_gym.evaluate` of the controller on ``scenario``'s worlds ``seeds``."""
        res = evaluate(self.controller, gains=None if self.gains is None else [self.gains],
                       scenario=scenario, seeds=list(seeds), duration=duration,
                       trajectory=trajectory)
        return Outcome(metrics={k: np.asarray(res.metrics[k][0]) for k in METRIC_KEYS},
                       diverged=np.asarray(res.diverged[0], dtype=bool))


@dataclass(frozen=True)
class LevelResult:
    """One policy at one level (or the nominal world: ``point`` None).

    ``metrics[key]`` (2,): the mean over the worlds per joint (inf when a world was lost);
    ``worst[key]``: the worse joint's; ``diverged``: the worlds lost; ``passed``: within the
    bounds (:func:`passes`)."""

    point: Point | None
    metrics: Mapping[str, np.ndarray]
    worst: Mapping[str, float]
    diverged: int
    passed: bool


def summarize(outcome: Outcome, bounds: Bounds, point: Point | None = None) -> LevelResult:
    """The :class:`LevelResult` of ``outcome``: means over the worlds, the worse joint's,
    and whether it passes ``bounds``."""
    metrics = {}
    for key in SUMMARY_KEYS:
        m = np.asarray(outcome.metrics[key], dtype=np.float64)
        if m.ndim != 2 or m.shape[1] != 2:
            raise InputError(f"outcome.metrics[{key!r}] must have shape (worlds, 2), got "
                             f"{m.shape}")
        metrics[key] = m.mean(axis=0)
    worst = {k: float(np.max(v)) for k, v in metrics.items()}
    lost = int(np.count_nonzero(outcome.diverged))
    return LevelResult(point=point, metrics=metrics, worst=worst, diverged=lost,
                       passed=passes(worst["rms_error"], worst["tv_rate"], lost, bounds))


def passes(rms_error: float, tv_rate: float, diverged: int, bounds: Bounds) -> bool:
    """A level is passed when no world was lost and the worse joint's world-mean
    ``rms_error`` [rad] and ``tv_rate`` [N m/s] are at most the bounds (a lost world's metrics
    are inf, so they fail anyway)."""
    return bool(diverged == 0 and rms_error <= bounds.rms_error and tv_rate <= bounds.tv_rate)


def criterion_scores(levels: Sequence[LevelResult]) -> dict[str, float]:
    """Per criterion (in the order met) the fraction of its levels passed, in [0, 1]."""
    groups: dict[str, list[bool]] = {}
    for lv in levels:
        if lv.point is None:
            continue
        groups.setdefault(lv.point.criterion, []).append(lv.passed)
    return {name: float(np.mean(flags)) for name, flags in groups.items()}


@dataclass(frozen=True)
class PolicyResult:
    """One policy through the protocol: the nominal world, every level (in the protocol's
    order), the score per criterion and the overall score (their mean)."""

    name: str
    kind: str
    source: str
    nominal: LevelResult
    levels: tuple[LevelResult, ...]
    scores: Mapping[str, float]
    overall: float
    seconds: float = 0.0


@dataclass(frozen=True)
class RobustnessResult:
    """Every policy through ``protocol``, in the order given (:meth:`ranked` sorts them)."""

    protocol: RobustnessProtocol
    policies: tuple[PolicyResult, ...]
    extra: Mapping[str, Any] = field(default_factory=dict)

    def ranked(self) -> list[PolicyResult]:
        """Policies by overall score, best first; ties by the nominal worse joint's
        ``rms_error``, then by name."""
        return sorted(self.policies, key=lambda p: (-p.overall, p.nominal.worst["rms_error"],
                                                   p.name))


def run_robustness(protocol: RobustnessProtocol, policies: Sequence[RobustnessPolicy], *,
                   progress: Callable[[int, int, str], None] | None = None
                   ) -> RobustnessResult:
    """Run every policy on the protocol's nominal world and at every level of its criteria,
    on the protocol's worlds, and score it (module docstring). ``progress(done, total,
    label)`` is called after each (policy, level). Names must be unique."""
    names = [p.name for p in policies]
    if not policies:
        raise InputError("policies must hold at least one policy")
    if len(set(names)) != len(names):
        raise InputError(f"policy names must be unique, got {names}")
    points = [pt for c in protocol.criteria for pt in c.points]
    total = len(policies) * (1 + len(points))
    done = 0
    out = []
    for pol in policies:
        t0 = time.perf_counter()
        runs: list[LevelResult] = []
        for pt in (None, *points):
            scen = protocol.base if pt is None else pt.scenario
            outcome = pol.run(scen, protocol.seeds, protocol.duration, protocol.trajectory)
            runs.append(summarize(outcome, protocol.bounds, pt))
            done += 1
            if progress is not None:
                progress(done, total, f"{pol.name}: {'nominal' if pt is None else pt.criterion}")
        scores = criterion_scores(runs[1:])
        out.append(PolicyResult(name=pol.name, kind=pol.kind, source=pol.source,
                                nominal=runs[0], levels=tuple(runs[1:]), scores=scores,
                                overall=float(np.mean(list(scores.values()))),
                                seconds=time.perf_counter() - t0))
    return RobustnessResult(protocol=protocol, policies=tuple(out))
