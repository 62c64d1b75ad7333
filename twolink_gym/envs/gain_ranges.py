r"""The ranges of Gains-v0's action: log-uniform about each controller's default gains.

An action entry :math:`a \in [-1, 1]` picks the gain :math:`g = c\,r^{a}`: log-uniform on
:math:`[c/r,\ c\,r]`, with :math:`c` the gain set's default (the paper's gains for NSMC and
NCSMC, the project's documented defaults for the baselines), so the action 0 is exactly the
default and ``action_from_gains(default)`` is exactly 0.

Why these factors :math:`r`
---------------------------
One decade each way (:math:`r = 10`) unless a stability bound lies closer, in which case the
range ends a little past the bound, so an optimiser meets the cliff but most of the range is
stable. The bounds come from a one-at-a-time scan, both joints together, every other gain at
its default, on the ``paper`` scenario (10 s, default sinusoid), 41 factors from 1/100 to 100
(steps of x1.26); "diverged" is the simulator's flag (``Scenario.limits``). Command::

    python -m twolink_gym.envs.gain_ranges          # prints the table below (about 10 s)

===========  ======  ==========================================================  ====
controller   gain    diverged in the scan (factor of the default)                r
===========  ======  ==========================================================  ====
ncsmc        k1      never                                                       10
ncsmc        k2      7 of the 20 factors from 1/7.9 down (not all: chaotic)      10
ncsmc        Kr      from x5.0 up (stable up to x4.0)                            6
ncsmc        mu1     from x20 up (stable up to x15.8)                            10
ncsmc        mu2     from x2.5 up (stable up to x2.0)                            3
nsmc         k1, k2  never                                                       10
nsmc         Kr      from x15.8 up, all but one (stable up to x12.6)             10
smc, blsmc   all     never                                                       10
sta          beta    from x39.8 up; lam and alpha never                          10
pd           Kp      never                                                       10
pd           Kd      from x4.0 up (stable up to x3.2)                            4
===========  ======  ==========================================================  ====

Tracking degrades well inside the stable part: NCSMC's mean rms error (0.040 rad at the paper's
gains) reaches 0.1 rad at k1/3.2, k1 x4.0, k2 x2.0, Kr x3.2 and mu1 x12.6 (same scan). For the
per-joint action (10 entries for NCSMC) both joints share the range. NSMC's action has only k1,
k2 and Kr (it ignores mu1, mu2).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Mapping

import numpy as np

from ..controllers import CONTROLLERS
from ..errors import InputError
from ..params import GainSet
from ..rollout import evaluate

__all__ = ["GAIN_RANGE_FACTORS", "TUNED_GAINS", "GainRange", "gain_ranges", "scan"]

GAIN_RANGE_FACTORS: dict[str, dict[str, float]] = {
    "ncsmc": {"k1": 10.0, "k2": 10.0, "Kr": 6.0, "mu1": 10.0, "mu2": 3.0},
    "nsmc": {"k1": 10.0, "k2": 10.0, "Kr": 10.0},
    "smc": {"lam": 10.0, "K": 10.0},
    "blsmc": {"lam": 10.0, "K": 10.0, "phi": 10.0},
    "sta": {"lam": 10.0, "alpha": 10.0, "beta": 10.0},
    "pd": {"Kp": 10.0, "Kd": 4.0},
}
"""The factor r of each tuned gain, per controller (module docstring)."""

TUNED_GAINS: dict[str, tuple[str, ...]] = {c: tuple(f) for c, f in GAIN_RANGE_FACTORS.items()}
"""The gains an action sets, per controller, in action order."""


class GainRange:
    """Centre ``c`` and factor ``r`` (>= 1) of one gain: ``g = c * r**a``, a in [-1, 1]."""

    __slots__ = ("name", "center", "factor")

    def __init__(self, name: str, center: float, factor: float) -> None:
        self.name, self.center, self.factor = name, float(center), float(factor)

    @property
    def low(self) -> float:
        """The lower end c / r of the range, the gain at action -1."""
        return self.center / self.factor

    @property
    def high(self) -> float:
        """The upper end c * r of the range, the gain at action +1."""
        return self.center * self.factor

    def __repr__(self) -> str:
        return f"GainRange({self.name!r}, [{self.low:g}, {self.high:g}], center={self.center:g})"


def gain_ranges(controller: str, overrides: Mapping[str, tuple[float, float]] | None = None
                ) -> tuple[GainRange, ...]:
    r"""The ranges of ``controller``'s tuned gains, in action order.

    ``overrides`` maps a gain name to its own ``(low, high)``, 0 < low <= high: centre
    :math:`\sqrt{\mathrm{low} \cdot \mathrm{high}}`, factor :math:`\sqrt{\mathrm{high} /
    \mathrm{low}}` (low == high fixes the gain).
    """
    if controller not in GAIN_RANGE_FACTORS:
        raise InputError(f"controller must be one of {sorted(GAIN_RANGE_FACTORS)} for the gains "
                         f"env, got {controller!r}")
    gt: type[GainSet] = CONTROLLERS[controller].gains_type  # type: ignore[assignment]  # has gains
    default = gt()
    names = TUNED_GAINS[controller]
    overrides = dict(overrides or {})
    bad = sorted(set(overrides) - set(names))
    if bad:
        raise InputError(f"gain_ranges: unknown gain(s) {bad} for {controller!r}; tuned gains: "
                         f"{list(names)}")
    out = []
    for n in names:
        if n in overrides:
            rng = overrides[n]
            try:
                lo, hi = (float(v) for v in rng)
            except (TypeError, ValueError):
                raise InputError(f"gain_ranges[{n!r}] must be a pair (low, high), got "
                                 f"{rng!r}") from None
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
                raise InputError(f"gain_ranges[{n!r}] must satisfy 0 < low <= high (finite), "
                                 f"got {rng!r}")
            out.append(GainRange(n, math.sqrt(lo * hi), math.sqrt(hi / lo)))
        else:
            c = default.per_joint(n)
            out.append(GainRange(n, float(c[0]), GAIN_RANGE_FACTORS[controller][n]))
    return tuple(out)


def scan(controller: str, scenario: str = "paper", factors: np.ndarray | None = None,
         duration: float = 10.0) -> dict[str, np.ndarray]:
    """One-at-a-time scan: for each tuned gain, ``diverged`` and mean ``rms_error`` per factor.

    Returns ``{"factors": (F,), gain: (F, 2) array of (diverged, rms_error)}``.
    """
    if factors is None:
        factors = np.geomspace(0.01, 100.0, 41)
    gt: type[GainSet] = CONTROLLERS[controller].gains_type  # type: ignore[assignment]  # has gains
    g0 = gt()
    out: dict[str, np.ndarray] = {"factors": np.asarray(factors)}
    for n in TUNED_GAINS[controller]:
        c = float(g0.per_joint(n)[0])
        res = evaluate(controller, gains=[g0.replace(**{n: c * f}) for f in factors],
                       scenario=scenario, seeds=[0], duration=duration)
        out[n] = np.stack([res.diverged[:, 0].astype(float),
                           res.metrics["rms_error"][:, 0].mean(-1)], -1)
    return out


def _describe(f: np.ndarray, div: np.ndarray) -> str:
    up = [x for x, d in zip(f, div, strict=True) if x > 1 and d]
    down = [x for x, d in zip(f, div, strict=True) if x < 1 and d]
    parts = []
    if down:
        parts.append(f"diverged at 1/{1 / max(down):.3g} and below ({len(down)} of the factors "
                     "below 1)")
    if up:
        parts.append(f"diverged from x{min(up):.3g} ({len(up)} of the factors above 1)")
    return "; ".join(parts) or "all stable"


def main() -> None:  # pragma: no cover - a measurement, run by hand
    names = sys.argv[1:] or list(GAIN_RANGE_FACTORS)
    for c in names:
        res = scan(c)
        for n in TUNED_GAINS[c]:
            print(f"{c:6s} {n:5s} r={GAIN_RANGE_FACTORS[c][n]:4g}: "
                  f"{_describe(res['factors'], res[n][:, 0] > 0)}")


if __name__ == "__main__":  # pragma: no cover
    main()
