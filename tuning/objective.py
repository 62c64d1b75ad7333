r"""The objective: gain sets scored over a world ensemble with the simulator's own metrics.

**Worlds.** An :class:`Ensemble` is a list of scenarios; a scenario that draws nothing from its
seed (``paper``, ``ideal``) is one world, a randomised one (``uncertain``) is ``n_seeds``
worlds, its seeds ``seed_start, seed_start + 1, ...``. The held-out worlds of the same ensemble
use the seeds ``holdout_start, ...`` instead, which never overlap the study's (a deterministic
scenario has no other world: its held-out score is its in-study score).

**Normalisation.** Every world w is scored against the reference gains on that same world,
the paper's NCSMC gains (k1 = 580, k2 = 50, Kr = 30, mu1 = mu2 = 40) whatever controller is
tuned, so that costs compare across controllers. With the metrics of docs/design.md §5 on the
window ``t >= t_start``, per joint j:

.. math::

    T_w = \tfrac12 \sum_j \frac{\mathrm{rms\_error}_{wj}}{\mathrm{rms\_error}^{ref}_{wj}},
    \qquad
    C_w = \tfrac12 \sum_j \frac{\mathrm{tv\_rate}_{wj}}{\mathrm{tv\_rate}^{ref}_{wj}}

(tracking and chattering relative to the paper, dimensionless; the paper's NCSMC has
T_w = C_w = 1 on every world).

- **single-objective**: the cost J_w = T_w + w C_w (``weight`` w, default 1) aggregated over the
  worlds by the mean, or by CVaR_alpha: the mean of the ceil(alpha W) worst worlds. The paper's
  NCSMC gains score exactly 1 + w.
- **multi-objective**: the pair (agg T_w, agg C_w), both minimised (a Pareto front).

**Divergence.** A world whose run was stopped (``EvaluationResult.status`` != 0: blew up, lost
the reference by more than the scenario's ``limits.max_error`` or spun faster than
``limits.max_speed``) makes the trial *penalised*: every objective value is ``penalty``
(default 1000, far above any stable cost) and the reasons are recorded. A world that was
*not* stopped but has a non-finite metric is not a divergence but a fault: the score carries
an ``error`` and NaN values, and the study fails the trial instead of telling it (a NaN never
reaches the sampler).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

import twolink_gym as tg
from twolink_gym import Gains, GainSet, get_scenario
from twolink_gym.errors import InputError
from twolink_gym.rollout import STATUS_REASONS
from twolink_gym.validation import check_int

__all__ = ["Ensemble", "ObjectiveConfig", "Objective", "Score", "World", "REFERENCE"]

REFERENCE: tuple[str, Gains] = ("ncsmc", Gains())
"""The reference of the normalisation: NCSMC with the paper's gains (section 5.3)."""


def _real(name: str, value: Any, low: float, high: float = math.inf, low_open: bool = False,
          high_open: bool = False) -> float:
    """A finite real in the interval, else ``NAME must be a finite number in [low, high], got
    VALUE``: the wording the tuning messages have always had (the tests and users' scripts
    match it), which :func:`twolink_gym.validation.check_real` words differently."""
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool)
    x = float(value) if ok else math.nan
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    if not (math.isfinite(x) and (x > low if low_open else x >= low)
            and (x < high if high_open else x <= high)):
        raise InputError(f"{name} must be a finite number in {lo}{low:g}, {high:g}{hi}, got "
                         f"{value!r}")
    return x


@dataclass(frozen=True)
class World:
    """One simulated world: a scenario realised with a seed."""

    scenario: str
    seed: int

    @property
    def label(self) -> str:
        """``scenario#seed``, the world's name in tables and trial attributes."""
        return f"{self.scenario}#{self.seed}"


@dataclass(frozen=True)
class Ensemble:
    """The worlds a gain set is scored on, and the held-out worlds it is re-scored on.

    ``scenarios``: built-in names or TOML paths (default ``paper`` and ``uncertain``);
    ``n_seeds`` draws of each randomised scenario, seeds from ``seed_start`` (default 8 from 0);
    ``holdout_seeds`` held-out draws from ``holdout_start`` (default 20 from 1000);
    ``duration`` [s] of every run (10), ``trajectory`` (None: the default sinusoid) and the
    metrics window ``t >= t_start`` [s] (0).
    """

    scenarios: tuple[str, ...] = ("paper", "uncertain")
    n_seeds: int = 8
    seed_start: int = 0
    holdout_seeds: int = 20
    holdout_start: int = 1000
    duration: float = 10.0
    trajectory: str | None = None
    t_start: float = 0.0

    def __post_init__(self) -> None:
        scen = self.scenarios
        if isinstance(scen, str) or not isinstance(scen, (tuple, list)) or not scen:
            raise InputError(f"scenarios must be a non-empty list of scenario names or .toml "
                             f"paths, got {scen!r}")
        object.__setattr__(self, "scenarios", tuple(str(s) for s in scen))
        if len(set(self.scenarios)) != len(self.scenarios):
            raise InputError(f"scenarios must not repeat, got {list(self.scenarios)}")
        for s in self.scenarios:
            get_scenario(s)  # raises ValueError naming a bad scenario
        check_int("n_seeds", self.n_seeds, low=1)
        check_int("seed_start", self.seed_start, low=0)
        check_int("holdout_seeds", self.holdout_seeds, low=1)
        check_int("holdout_start", self.holdout_start, low=0)
        a, b = self.seed_start, self.seed_start + self.n_seeds
        c, d = self.holdout_start, self.holdout_start + self.holdout_seeds
        if a < d and c < b:
            raise InputError(f"holdout seeds [{c}, {d}) must not overlap the study's seeds "
                             f"[{a}, {b}): move holdout_start to >= {b}")
        object.__setattr__(self, "duration", _real("duration", self.duration, 0.0,
                                                   low_open=True))
        object.__setattr__(self, "t_start", _real("t_start", self.t_start, 0.0,
                                                  high=self.duration, high_open=True))
        if self.trajectory is not None:
            tg.make_trajectory(self.trajectory)  # raises ValueError naming a bad trajectory

    def randomised(self, scenario: str) -> bool:
        """Whether ``scenario`` draws a different world from each seed."""
        return not get_scenario(scenario).uncertainty.is_zero

    def groups(self, holdout: bool = False) -> list[tuple[str, tuple[int, ...]]]:
        """(scenario, seeds) per scenario, in order: one ``evaluate`` call each."""
        out: list[tuple[str, tuple[int, ...]]] = []
        for s in self.scenarios:
            if not self.randomised(s):
                out.append((s, (0,)))
            elif holdout:
                out.append((s, tuple(range(self.holdout_start,
                                           self.holdout_start + self.holdout_seeds))))
            else:
                out.append((s, tuple(range(self.seed_start, self.seed_start + self.n_seeds))))
        return out

    def worlds(self, holdout: bool = False) -> tuple[World, ...]:
        """Every world of the ensemble (``holdout``: the held-out draws), scenario by
        scenario."""
        return tuple(World(s, sd) for s, seeds in self.groups(holdout) for sd in seeds)

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data (JSON/TOML), as the study stores them."""
        d = asdict(self)
        d["scenarios"] = list(self.scenarios)
        return d


@dataclass(frozen=True)
class ObjectiveConfig:
    """How worlds become objective values (see the module docstring).

    ``kind``: ``"single"`` or ``"multi"``; ``weight`` w >= 0 of the chattering term (single);
    ``aggregate``: ``"mean"`` or ``"cvar"`` over worlds, ``cvar_alpha`` in (0, 1] the worst
    fraction; ``penalty`` the value of every objective of a trial with a diverged world.
    """

    kind: str = "single"
    weight: float = 1.0
    aggregate: str = "mean"
    cvar_alpha: float = 0.25
    penalty: float = 1000.0

    def __post_init__(self) -> None:
        if self.kind not in ("single", "multi"):
            raise InputError(f"objective must be 'single' or 'multi', got {self.kind!r}")
        if self.aggregate not in ("mean", "cvar"):
            raise InputError(f"aggregate must be 'mean' or 'cvar', got {self.aggregate!r}")
        object.__setattr__(self, "weight", _real("weight", self.weight, 0.0))
        object.__setattr__(self, "cvar_alpha", _real("cvar_alpha", self.cvar_alpha, 0.0, 1.0,
                                                     low_open=True))
        object.__setattr__(self, "penalty", _real("penalty", self.penalty, 0.0, low_open=True))

    @property
    def n_objectives(self) -> int:
        """1 for ``single``, 2 (tracking T, chattering C) for ``multi``."""
        return 1 if self.kind == "single" else 2

    @property
    def directions(self) -> list[Literal["minimize", "maximize"]]:
        """Optuna's directions: every objective is minimised."""
        return ["minimize"] * self.n_objectives

    def names(self) -> list[str]:
        """The objective values' names, as the study and its tables label them."""
        if self.kind == "single":
            return [f"cost = tracking + {self.weight:g} x chattering"]
        return ["tracking (rms_error / paper)", "chattering (tv_rate / paper)"]

    def aggregate_worlds(self, x: np.ndarray) -> float:
        """Mean, or CVaR: the mean of the ceil(alpha W) largest values."""
        if self.aggregate == "mean":
            return float(np.mean(x))
        k = max(1, math.ceil(self.cvar_alpha * x.size - 1e-9))
        return float(np.mean(np.sort(x)[-k:]))

    def to_dict(self) -> dict[str, Any]:
        """The settings as plain data (JSON/TOML), as the study stores them."""
        return asdict(self)


@dataclass
class Score:
    """One gain set on one ensemble.

    ``values``: what the sampler is told (one or two floats, ``penalty`` if diverged);
    ``cost``: the single-objective cost J (also for multi-objective studies; inf if diverged);
    ``tracking`` / ``chattering``: aggregated T and C (inf if diverged); ``rms_error`` /
    ``tv_rate`` (W, 2) per world and joint [rad], [N m/s]; ``scenario_means``: per scenario,
    the mean over worlds and joints of rms_error [rad] and tv_rate [N m/s]; ``diverged`` with
    ``reasons`` [(world label, reason)]; ``error``: why the score is not usable at all (a
    world not stopped by the simulator has a non-finite metric; ``values`` are then NaN).
    """

    values: tuple[float, ...]
    cost: float
    tracking: float
    chattering: float
    rms_error: np.ndarray
    tv_rate: np.ndarray
    scenario_means: dict[str, dict[str, float]]
    diverged: bool
    reasons: list[tuple[str, str]] = field(default_factory=list)
    error: str | None = None

    def summary(self) -> dict[str, Any]:
        """Plain data for a trial's user attributes and reports (no arrays, no inf)."""
        def fin(x: float) -> float | None:
            return float(x) if math.isfinite(x) else None

        return {"cost": fin(self.cost), "tracking": fin(self.tracking),
                "chattering": fin(self.chattering), "diverged": self.diverged,
                "scenarios": {s: {k: fin(v) for k, v in m.items()}
                              for s, m in self.scenario_means.items()},
                "diverged_worlds": [{"world": w, "reason": r} for w, r in self.reasons[:10]],
                "n_diverged_worlds": len(self.reasons),
                **({"error": self.error} if self.error is not None else {})}


class Objective:
    """Scores batches of gain sets of one controller on the study's (or the held-out) worlds.

    Each :meth:`score` call simulates the whole batch with one :func:`twolink_gym.evaluate`
    call per scenario of the ensemble (all (gain set, seed) pairs of a scenario at once, on all
    cores). ``references`` ((W, 2) rms_error and tv_rate of the paper's NCSMC on these worlds)
    are computed when not given. ``sim_seconds`` accumulates the time spent simulating.
    """

    def __init__(self, controller: str, ensemble: Ensemble, config: ObjectiveConfig, *,
                 holdout: bool = False,
                 references: dict[str, Sequence[Sequence[float]]] | None = None) -> None:
        if controller not in tg.CONTROLLERS or tg.CONTROLLERS[controller].gains_type is None:
            tunable = sorted(n for n, c in tg.CONTROLLERS.items() if c.gains_type is not None)
            raise InputError(f"controller must be one of {tunable}, got {controller!r}")
        self.controller = controller
        self.ensemble = ensemble
        self.config = config
        self.holdout = holdout
        self.groups = ensemble.groups(holdout)
        self.worlds = ensemble.worlds(holdout)
        self.sim_seconds = 0.0
        if references is None:
            m, status = self._simulate(REFERENCE[0], [REFERENCE[1]])
            bad = [w.label for w, s in zip(self.worlds, status[0], strict=True) if s != 0]
            if bad:
                raise InputError(f"the reference (NCSMC with the paper's gains) diverges on "
                                 f"{bad}; the normalisation needs an ensemble it survives")
            references = {"rms_error": m["rms_error"][0].tolist(),
                          "tv_rate": m["tv_rate"][0].tolist()}
        self.references = {k: np.asarray(references[k], dtype=np.float64)
                           for k in ("rms_error", "tv_rate")}
        for k, v in self.references.items():
            if v.shape != (len(self.worlds), 2) or not np.all(np.isfinite(v)) or np.any(v <= 0):
                raise InputError(f"references[{k!r}] must be positive and finite, shape "
                                 f"({len(self.worlds)}, 2), got {v!r}")

    def _simulate(self, controller: str, gains: list[GainSet]
                  ) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Metrics (B, W, 2) and status codes (B, W), scenario by scenario."""
        t0 = time.perf_counter()
        e = self.ensemble
        parts, status = [], []
        for scen, seeds in self.groups:
            r = tg.evaluate(controller, gains, scen, seeds=list(seeds), duration=e.duration,
                            trajectory=e.trajectory, t_start=e.t_start)
            parts.append(r.metrics)
            status.append(r.status)
        self.sim_seconds += time.perf_counter() - t0
        metrics = {k: np.concatenate([p[k] for p in parts], axis=1)
                   for k in ("rms_error", "tv_rate")}
        return metrics, np.concatenate(status, axis=1)

    def score(self, gains: Sequence[GainSet]) -> list[Score]:
        """Score every gain set of ``gains`` (all of this controller's type)."""
        gains = list(gains)
        if not gains:
            return []
        m, status = self._simulate(self.controller, gains)
        return [self._score_one(m["rms_error"][b], m["tv_rate"][b], status[b])
                for b in range(len(gains))]

    def _score_one(self, rms: np.ndarray, tv: np.ndarray, status: np.ndarray) -> Score:
        cfg = self.config
        reasons, unflagged = [], []
        for w, s in enumerate(status):
            finite = np.all(np.isfinite(rms[w])) and np.all(np.isfinite(tv[w]))
            if s != 0:
                reasons.append((self.worlds[w].label,
                                STATUS_REASONS.get(int(s), f"status {int(s)}")))
            elif not finite:
                unflagged.append(self.worlds[w].label)
        means: dict[str, dict[str, float]] = {}
        for scen, _ in self.groups:
            idx = [i for i, w in enumerate(self.worlds) if w.scenario == scen]
            means[scen] = {"rms_error": float(rms[idx].mean()), "tv_rate": float(tv[idx].mean())}
        if unflagged:
            nan = math.nan
            return Score(values=(nan,) * cfg.n_objectives, cost=nan, tracking=nan,
                         chattering=nan, rms_error=rms, tv_rate=tv, scenario_means=means,
                         diverged=bool(reasons), reasons=reasons,
                         error=f"non-finite metrics on worlds {unflagged[:10]} that the "
                               "simulator did not flag as lost")
        if reasons:
            return Score(values=(cfg.penalty,) * cfg.n_objectives, cost=math.inf,
                         tracking=math.inf, chattering=math.inf, rms_error=rms, tv_rate=tv,
                         scenario_means=means, diverged=True, reasons=reasons)
        t_w = (rms / self.references["rms_error"]).mean(axis=1)
        c_w = (tv / self.references["tv_rate"]).mean(axis=1)
        tracking = cfg.aggregate_worlds(t_w)
        chattering = cfg.aggregate_worlds(c_w)
        cost = cfg.aggregate_worlds(t_w + cfg.weight * c_w)
        values = (cost,) if cfg.kind == "single" else (tracking, chattering)
        return Score(values=values, cost=cost, tracking=tracking, chattering=chattering,
                     rms_error=rms, tv_rate=tv, scenario_means=means, diverged=False)
