r"""The envs' reward: its weights, its normalising references and their bounds.

Per decision step of m control steps k, joints j = 1, 2, control period dt:

.. math::

    r = -\bigl(w_e\,\tfrac{1}{2m}\textstyle\sum_{k,j} e_j[k]^2/e_{ref}^2
        + w_c\,\tfrac{1}{2m\,dt}\sum_{k,j} |\tau_j[k]-\tau_j[k-1]|/TV_{ref}
        + w_u\,\tfrac{1}{2m}\sum_{k,j} \tau_j[k]^2/\tau_{ref}^2\bigr)

with e = q_d - q [rad] on the **true** angles (the metrics' convention, docs/design.md §5) and
tau [N m] the applied torque after the actuator limit. The chattering term's sum over an
episode, divided by its duration, is exactly the metric ``tv_rate`` (the torque's total
variation per second [N m/s]); ``chatter_norm="l2"`` replaces ``|dtau|/dt/TV_ref`` by
``dtau^2/dtau2_ref``. The references (:data:`REWARD_REFS`) are NCSMC with the paper's gains on
the scenario, so over a baseline episode every term averages to 1 and the default weights (1,
1, 0.25) give shares of about 44 / 44 / 11 % (tested). The first control step of an episode
has no torque change. Each normalised term is capped at :data:`TERM_CAP`.

On divergence (the kernel's status, :attr:`BatchSimulator.status`) the episode terminates and
the reward also carries ``- P * n_left / K``, n_left the control steps the episode had left:
``P`` defaults to ``w_e * (min(max_error, pi) / e_ref)^2`` (:func:`divergence_penalty`), the
tracking cost of an arm held at the scenario's error bound, so that ending an episode early
by diverging never pays.

The sums themselves run, compiled, in :mod:`twolink_gym.envs.engine` after every chunk of
control steps, with the coefficients of :func:`reward_coefficients`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..errors import InputError
from ..rollout import simulate
from ..scenarios import Scenario, get_scenario
from ..validation import check_choice, check_real

__all__ = [
    "RewardWeights",
    "RewardRefs",
    "REWARD_REFS",
    "measure_reward_refs",
    "reward_coefficients",
    "divergence_penalty",
    "MAX_WEIGHT",
    "MAX_PENALTY",
    "MIN_REF",
    "TERM_CAP",
]

MAX_WEIGHT = 1e6
"""Largest reward weight w_e, w_c, w_u accepted."""
MAX_PENALTY = 1e12
"""Largest divergence penalty P per decision step left accepted."""
MIN_REF = 1e-9
"""Smallest normalising reference accepted (and 1 / MIN_REF the largest)."""
TERM_CAP = 1e12
"""Each normalised reward term is capped here (far beyond any run inside the limits)."""


@dataclass(frozen=True)
class RewardWeights:
    """Weights of the reward's terms (module docstring) and the divergence penalty.

    ``track`` (w_e), ``chatter`` (w_c), ``effort`` (w_u) in [0, 1e6]; ``chatter_norm``
    ``"l1"`` (``|dtau|``, whose episode sum per second is ``tv_rate``) or ``"l2"`` (dtau squared);
    ``divergence_penalty`` P in [0, 1e12] per decision step left, or None for the default rule.
    The upper bounds keep every reward finite in float64 (with :class:`RewardRefs`' lower
    bound and the kernel's state guards; tests/test_properties.py).
    """

    track: float = 1.0
    chatter: float = 1.0
    effort: float = 0.25
    chatter_norm: str = "l1"
    divergence_penalty: float | None = None

    def __post_init__(self) -> None:
        for n in ("track", "chatter", "effort"):
            object.__setattr__(self, n, check_real(f"reward_weights.{n}", getattr(self, n),
                                                   low=0.0, high=MAX_WEIGHT))
        check_choice("reward_weights.chatter_norm", self.chatter_norm, ("l1", "l2"))
        if self.divergence_penalty is not None:
            object.__setattr__(self, "divergence_penalty", check_real(
                "reward_weights.divergence_penalty", self.divergence_penalty, low=0.0,
                high=MAX_PENALTY))


@dataclass(frozen=True)
class RewardRefs:
    r"""Normalising references of the reward, measured at the baseline
    (:func:`measure_reward_refs`).

    ``error`` :math:`e_\mathrm{ref} = \sqrt{\operatorname{mean}_j \mathrm{rms\_error}_j^2}` [rad];
    ``tv_rate`` :math:`\mathrm{TV}_\mathrm{ref} = \operatorname{mean}_j \mathrm{tv\_rate}_j`
    [N m/s]; ``dtau_sq`` [N^2 m^2] = mean over joints and control steps of the squared torque
    change; ``torque``
    :math:`\tau_\mathrm{ref} = \sqrt{\operatorname{mean}_j \mathrm{rms\_torque}_j^2}` [N m].
    Means are also over the seeds the references were measured on. Each in [1e-9, 1e9] (the
    lower bound keeps a normalised term finite: 1e-200 would overflow).
    """

    error: float
    tv_rate: float
    dtau_sq: float
    torque: float

    def __post_init__(self) -> None:
        for n in ("error", "tv_rate", "dtau_sq", "torque"):
            object.__setattr__(self, n, check_real(f"reward_refs.{n}", getattr(self, n),
                                                   low=MIN_REF, high=1.0 / MIN_REF))


REWARD_REFS: dict[str, RewardRefs] = {
    # NCSMC, paper gains, default sinusoid, 10 s, whole window; `uncertain`: seeds 0-7.
    # Re-measured by tests/test_envs.py::test_reward_refs_are_the_measured_baseline, and by
    # python -c "from twolink_gym.envs import measure_reward_refs as m; print(m('paper'))"
    "paper": RewardRefs(error=0.04414354, tv_rate=414.0201, dtau_sq=7.140953,
                        torque=10.37925),
    "ideal": RewardRefs(error=0.001710886, tv_rate=1042.285, dtau_sq=19.53499,
                        torque=10.47233),
    "uncertain": RewardRefs(error=0.09318410, tv_rate=359.3126, dtau_sq=6.286353,
                            torque=8.802378),
}
"""The references per built-in scenario; other scenarios use ``"paper"``'s unless given."""


def measure_reward_refs(scenario: str | Scenario = "paper", seeds: Sequence[int] | None = None,
                        trajectory: Any = None, duration: float = 10.0) -> RewardRefs:
    """Measure :class:`RewardRefs` on NCSMC with the paper's gains (``simulate``).

    ``seeds`` default: ``range(8)`` if the scenario draws a world from its seed, else ``[0]``.
    ``duration`` [s] of each run.
    """
    scen = get_scenario(scenario)
    if seeds is None:
        seeds = [0] if scen.uncertainty.is_zero else list(range(8))
    e2, tv, dt2, t2 = [], [], [], []
    for s in seeds:
        run = simulate("ncsmc", scenario=scen, seed=s, trajectory=trajectory, duration=duration)
        if run.diverged:
            raise InputError(f"scenario: the NCSMC baseline diverges with seed {s}; give "
                             "reward_refs explicitly")
        m = run.metrics
        e2.append(m["rms_error"] ** 2)
        tv.append(m["tv_rate"])
        t2.append(m["rms_torque"] ** 2)
        dt2.append(np.mean(np.diff(run.tau, axis=0) ** 2, axis=0))
    return RewardRefs(error=float(np.sqrt(np.mean(e2))), tv_rate=float(np.mean(tv)),
                      dtau_sq=float(np.mean(dt2)), torque=float(np.sqrt(np.mean(t2))))


def reward_coefficients(weights: RewardWeights, refs: RewardRefs, control_period: float
                        ) -> tuple[np.ndarray, bool, np.ndarray]:
    """``(coef, chatter_l2, w)`` of the compiled reward sums (module docstring).

    ``coef`` = (1/e_ref^2 [rad^-2], 1/(TV_ref dt) [(N m)^-1] for ``"l1"`` or 1/dtau2_ref
    [(N m)^-2] for ``"l2"``, 1/tau_ref^2 [(N m)^-2]), dt = ``control_period`` [s];
    ``chatter_l2`` whether the chattering term squares the torque change; ``w`` = (w_e, w_c,
    w_u).
    """
    l2 = weights.chatter_norm == "l2"
    coef = np.array([1.0 / refs.error ** 2,
                     1.0 / refs.dtau_sq if l2 else 1.0 / (refs.tv_rate * control_period),
                     1.0 / refs.torque ** 2])
    return coef, l2, np.array([weights.track, weights.chatter, weights.effort])


def divergence_penalty(weights: RewardWeights, refs: RewardRefs, scenario: Scenario) -> float:
    """P, the penalty per decision step left when an episode diverges (module docstring).

    ``weights.divergence_penalty`` if given, else ``w_e * (min(max_error, pi) / e_ref)^2``
    with the scenario's tracking-error bound ``limits.max_error`` [rad] (pi without one).
    """
    if weights.divergence_penalty is not None:
        return float(weights.divergence_penalty)
    bound = min(float(getattr(getattr(scenario, "limits", None), "max_error", math.pi)),
                math.pi)
    return weights.track * (bound / refs.error) ** 2
