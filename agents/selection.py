"""Which checkpoint to keep: beat the baseline without chattering more, on validation worlds.

An agent *beats* the baseline when its mean ``rms_error`` is lower and its mean ``tv_rate`` is
no higher (means over the validation episodes and both joints). Validation ``tv_rate`` swings
widely between checkpoints (seen in the first residual SAC runs), so selecting on the reward
or on tracking alone keeps models that chatter. The kept model is the one with the smallest
:func:`selection_key`:

1. *admissible* checkpoints first: no diverged episode and ``tv <= tv_margin * tv_ref``
   (``tv_margin`` = ``train.tv_margin``, default 1: no higher than the baseline); among them
   the lowest ``rms / rms_ref``;
2. if none is admissible yet, the lowest ``rms / rms_ref + tv / tv_ref`` (a stand-in until one
   is);
3. a checkpoint with a diverged validation episode is never kept over one without.

``rms_ref`` and ``tv_ref`` are the baseline's on the same validation worlds. With the
residual policy started at zero output, the step-0 checkpoint *is* the baseline (admissible,
ratio 1), so the kept model is never worse than the baseline on the validation worlds by this
criterion.

That is the rule ``"tracking"`` (``train.selection``, the default): it buys tracking with
any chattering up to the baseline's. The rule ``"cost"`` weighs the two alike, with the
tuners' cost J = T + C (:mod:`tuning.objective`, here relative to the baseline): admissible
checkpoints are those no worse than the baseline on *either* measure (``rms <= rms_ref`` and
``tv <= tv_margin * tv_ref``), and among them the lowest ``rms / rms_ref + tv / tv_ref`` is
kept; the shipped residual SAC config uses it (a checkpoint that halves the tracking error
at 90 % of the baseline's chattering loses there to one at 60 % / 40 %).
"""

from __future__ import annotations

import math

from twolink_gym.errors import InputError

__all__ = ["SELECTIONS", "selection_key", "is_admissible"]

SELECTIONS = ("tracking", "cost")
"""The rules of ``train.selection`` (module docstring)."""


def is_admissible(rms: float, tv: float, tv_ref: float, tv_margin: float = 1.0,
                  diverged: bool = False, *, rms_ref: float = math.inf) -> bool:
    """No divergence, finite metrics, ``tv <= tv_margin * tv_ref`` and ``rms <= rms_ref``
    (the rule ``"cost"`` passes ``rms_ref``; ``"tracking"`` leaves it at inf)."""
    return ((not diverged) and math.isfinite(rms) and math.isfinite(tv)
            and tv <= tv_margin * tv_ref and rms <= rms_ref)


def selection_key(rms: float, tv: float, rms_ref: float, tv_ref: float, tv_margin: float = 1.0,
                  diverged: bool = False, rule: str = "tracking") -> tuple[int, float]:
    """Sort key of a checkpoint (smaller is better) under ``rule``; see the module docstring."""
    if rule not in SELECTIONS:
        raise InputError(f"train.selection must be one of {list(SELECTIONS)}, got {rule!r}")
    if diverged or not (math.isfinite(rms) and math.isfinite(tv)):
        return (2, math.inf)
    cost = rms / rms_ref + tv / tv_ref
    if rule == "cost":
        return (0, cost) if is_admissible(rms, tv, tv_ref, tv_margin, rms_ref=rms_ref) \
            else (1, cost)
    if is_admissible(rms, tv, tv_ref, tv_margin):
        return (0, rms / rms_ref)
    return (1, cost)
