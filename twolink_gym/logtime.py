r"""The controller's clock in a rig log: its period, late rows, gaps, segments, and the
resampling of a segment with late rows onto a uniform grid.

A real control loop writes ``t`` as its own clock reads it. Three things make that column
irregular, and each is handled here (:func:`plan_time`, :func:`resample`):

- **Clock drift.** The log's period is the controller's period as the timestamping clock
  counts it: 2.00009 ms for a 500 Hz loop whose clock runs 45 ppm fast. :func:`estimate_period`
  estimates it from the regular steps: a line ``t_i = a_r + P i`` through the rows of each run
  of regular steps (one intercept per run, one slope ``P``) when the rows jitter independently
  about a schedule (a timer-driven loop), else the mean regular step (a loop that sleeps a
  period after each row, whose jitter accumulates); the lag-1 correlation of the steps tells
  the two apart (-1/2 for independent instants, 0 for independent steps).
- **Late rows.** A *regular* step is within :data:`MAX_JITTER` (5 %) of the period ``P``. A
  *late* row follows a longer step, of at most :data:`GAP_PERIODS` (3) periods: the controller
  ran late, and the torque it commanded at the previous row stayed on until it ran. An *early*
  row follows a shorter step (a timer-driven loop catching up after a late row). Both are kept:
  the segment is resampled onto the uniform grid ``g_k = phi + k P`` (:func:`resample`), the
  phase ``phi`` the circular mean of the regular rows' phases, so that on a timer-driven
  loop the grid runs through the regular rows. Angles, reference and speeds are interpolated
  (:func:`interpolate`, a cubic through the 4 nearest rows); the torque becomes the mean, over
  each grid step ``[g_k, g_k + P)``, of the torque the rig held from each row to the next
  (:func:`hold_mean`), so that the torque impulse over every grid step is the rig's.
- **Gaps.** A step over :data:`GAP_PERIODS` periods is a gap (the logger stopped, or lost
  rows): the log is cut there into segments, each conditioned alone; a segment shorter than the
  fit needs is dropped, with a note.

A segment whose every step is regular is kept as read, not resampled (a regular log is read
back bit for bit). :class:`LogConditioning` records all of it, and what reading converted.
Why interpolate the angles and average the torque, and how much better that is than keeping
the rows at their own instants as if they were regular: docs/identify.md, "Log conventions"
(``benchmarks/bench_logtime.py`` measures it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import InputError

__all__ = ["MAX_JITTER", "GAP_PERIODS", "MIN_REGULAR_FRACTION", "PeriodEstimate",
           "TimePlan", "LogConditioning", "estimate_period", "robust_std", "plan_time",
           "interpolate", "hold_mean", "resample", "ANGLE_METHODS", "TORQUE_METHODS"]

MAX_JITTER = 0.05
"""A step within this fraction of the period is regular."""
GAP_PERIODS = 3.0
"""A step longer than this many periods is a gap; up to it, the row is late."""
MIN_REGULAR_FRACTION = 0.5
"""The share of the steps (gaps aside) that must be regular for the period to be told."""
ANGLE_METHODS = ("cubic", "linear")
"""How :func:`interpolate` reads a signal between rows: ``cubic`` (the Lagrange cubic through
the 4 nearest rows, the default) or ``linear``."""
TORQUE_METHODS = ("mean", "sample")
"""How :func:`hold_mean` / :func:`resample` put the held torque on the grid: ``mean`` (its
mean over each grid step, the default) or ``sample`` (the value in force at each grid
instant)."""

_ON_GRID = 1e-6  # a row within this fraction of a period of a grid instant is on it
_CHUNK = 1 << 18  # grid instants interpolated at a time


@dataclass(frozen=True)
class PeriodEstimate:
    """The log's period ``value`` [s] and its standard error ``stderr`` [s], estimated from
    ``steps`` regular steps under ``model``: ``"instants"`` (rows jitter independently about a
    schedule: a line per run of regular rows) or ``"steps"`` (each step jitters independently:
    the mean regular step); ``correlation`` is the lag-1 correlation of the regular steps that
    chose the model."""

    value: float
    stderr: float
    model: str
    steps: int
    correlation: float


@dataclass(frozen=True)
class TimePlan:
    """What :func:`plan_time` found in a log's ``t`` (rows are 0-based here).

    ``period``: the :class:`PeriodEstimate`; ``kind`` (n - 1,): each step's class, 0 regular,
    1 late, 2 early, 3 gap; ``pieces``: the row ranges ``(start, stop)`` between gaps;
    ``kept``: those long enough to fit, ``dropped`` the others; ``grids``: per kept piece, its
    uniform grid [s] when it has a step that is not regular, else None (kept as read).
    """

    period: PeriodEstimate
    kind: np.ndarray
    pieces: tuple[tuple[int, int], ...]
    kept: tuple[tuple[int, int], ...]
    dropped: tuple[tuple[int, int], ...]
    grids: tuple[np.ndarray | None, ...]

    @property
    def late(self) -> np.ndarray:
        """0-based rows that came late (after a step of 1.05 to 3 periods)."""
        return np.flatnonzero(self.kind == 1) + 1

    @property
    def early(self) -> np.ndarray:
        """0-based rows that came early (after a step under 0.95 periods)."""
        return np.flatnonzero(self.kind == 2) + 1

    @property
    def gaps(self) -> np.ndarray:
        """0-based rows that follow a gap."""
        return np.flatnonzero(self.kind == 3) + 1


@dataclass(frozen=True)
class LogConditioning:
    """What reading did to a log, for the report (``twolink identify``'s report.md, fit.json).

    Rows are the file's data rows, 1-based, comment lines not counted.

    - ``rows``: data rows read; ``period`` [s], ``period_stderr`` [s], ``period_model``: the
      log's period (:class:`PeriodEstimate`); ``nominal_period`` [s]: the period rounded to
      whole microseconds (the simulator's tick: the fitted scenario's control period);
      ``drift_ppm`` and ``drift_ppm_stderr``: how far the log's period is from it [ppm];
      ``jitter``: the robust standard deviation (1.4826 MAD) of the regular steps and
      ``jitter_max`` the largest ``|step / period - 1|`` among them, both in periods.
    - ``late_rows``: rows that came late and ``late_steps`` the steps before them [periods];
      ``early_rows``: rows that came early (a loop catching up).
    - ``gaps``: ``(row after the gap, its length [s])``; ``segments``: the kept segments
      ``(first row, last row)``, ``segment_rows`` their rows after conditioning, ``resampled``
      whether each was resampled; ``dropped``: segments too short to fit.
    - ``method``: how resampled segments were resampled; ``zero``: ``"up"`` or ``"down"``;
      ``conversions``: what reading converted (a hanging zero); ``ignored_columns``.
    """

    rows: int
    period: float
    period_stderr: float
    period_model: str
    nominal_period: float
    drift_ppm: float
    drift_ppm_stderr: float
    jitter: float
    jitter_max: float
    late_rows: tuple[int, ...] = ()
    late_steps: tuple[float, ...] = ()
    early_rows: tuple[int, ...] = ()
    gaps: tuple[tuple[int, float], ...] = ()
    segments: tuple[tuple[int, int], ...] = ()
    segment_rows: tuple[int, ...] = ()
    resampled: tuple[bool, ...] = ()
    dropped: tuple[tuple[int, int], ...] = ()
    method: str = ""
    zero: str = "up"
    conversions: tuple[str, ...] = field(default=())
    ignored_columns: tuple[str, ...] = field(default=())

    @property
    def regular(self) -> bool:
        """True when reading changed nothing about the time: no late or early row, no gap."""
        return not (self.late_rows or self.early_rows or self.gaps)

    def lines(self) -> list[str]:
        """The conditioning in plain sentences, one per line (for report.md)."""
        p = self.period
        out = [f"{self.rows} data rows; period {p * 1e3:.7g} ms +- {self.period_stderr * 1e9:.2g}"
               f" ns ({self.period_model} model), {self.drift_ppm:+.2f} +- "
               f"{self.drift_ppm_stderr:.2g} ppm from {self.nominal_period * 1e6:.0f} us (the "
               f"fitted scenario's control period); regular steps jitter by "
               f"{100 * self.jitter:.2g} % (robust std), up to {100 * self.jitter_max:.2g} %."]
        if self.late_rows:
            out.append(f"{len(self.late_rows)} late rows (steps of {min(self.late_steps):.3g} "
                       f"to {max(self.late_steps):.3g} periods; rows "
                       f"{_some(self.late_rows)}); {len(self.early_rows)} early rows.")
        elif self.early_rows:
            out.append(f"{len(self.early_rows)} early rows (rows {_some(self.early_rows)}).")
        if self.gaps:
            out.append(f"{len(self.gaps)} gap{'s' if len(self.gaps) > 1 else ''} (steps over "
                       f"{GAP_PERIODS:g} periods; before rows "
                       + ", ".join(f"{r} ({s:.3g} s)" for r, s in self.gaps[:8])
                       + (", ..." if len(self.gaps) > 8 else "") + ").")
        segs = [f"rows {a}-{b} ({n} rows{', resampled' if r else ''})" for (a, b), n, r in
                zip(self.segments, self.segment_rows, self.resampled, strict=True)]
        if len(segs) > 1 or self.dropped:
            out.append(f"{len(segs)} segments kept: " + "; ".join(segs) + ".")
        if self.dropped:
            out.append("dropped as too short to fit: "
                       + "; ".join(f"rows {a}-{b}" for a, b in self.dropped) + ".")
        if any(self.resampled):
            out.append(f"resampled onto a uniform grid at the log's period: {self.method}.")
        out += [f"{c}." for c in self.conversions]
        if self.ignored_columns:
            out.append(f"ignored columns: {', '.join(self.ignored_columns)}.")
        return out


def _some(rows: tuple[int, ...], k: int = 8) -> str:
    return ", ".join(str(r) for r in rows[:k]) + (", ..." if len(rows) > k else "")


def _runs(regular: np.ndarray) -> np.ndarray:
    """Per row, the id of its run of regular steps (-1: in none). ``regular`` (n - 1,)."""
    n = regular.size + 1
    starts = regular & ~np.r_[False, regular[:-1]]
    step_run = np.cumsum(starts) - 1
    row_run = np.full(n, -1)
    row_run[:-1][regular] = step_run[regular]
    row_run[1:][regular] = step_run[regular]
    return row_run


def _line_fit(t: np.ndarray, regular: np.ndarray) -> tuple[float, float, np.ndarray,
                                                              np.ndarray]:
    """(slope, its standard error, the rows used, their residuals) of one line per run of
    ``regular`` steps with a common slope."""
    run = _runs(regular)
    rows = run >= 0
    x = np.arange(t.size, dtype=np.float64)[rows]
    y = (t - t[0])[rows]
    r = run[rows]
    count = np.bincount(r).astype(np.float64)
    xm = (np.bincount(r, x) / count)[r]
    ym = (np.bincount(r, y) / count)[r]
    sxx = float(np.sum((x - xm) ** 2))
    slope = float(np.sum((x - xm) * (y - ym)) / sxx)
    resid = (y - ym) - slope * (x - xm)
    dof = x.size - count.size - 1
    s2 = float(np.sum(resid * resid)) / dof if dof > 0 else math.inf
    return slope, math.sqrt(s2 / sxx), np.flatnonzero(rows), resid


def robust_std(x: np.ndarray) -> float:
    """1.4826 times the median absolute deviation of ``x`` (the standard deviation for normal
    data, blind to outliers); 0 for an empty ``x``."""
    return 1.4826 * float(np.median(np.abs(x - np.median(x)))) if x.size else 0.0


def estimate_period(t: np.ndarray, regular: np.ndarray) -> PeriodEstimate:
    r"""The period [s] of the rows ``t`` (n,) [s] from its ``regular`` (n - 1,) steps (module
    docstring). Outliers are left out first: steps (and, for the line, rows) more than 5
    robust standard deviations (1.4826 MAD) plus two timestamp quanta from the rest. With
    independent jitter of the instants (lag-1 correlation of the steps under -1/4), the common
    slope of a line through each run :math:`r` of regular rows,
    :math:`P = \sum_r \sum_i (i - i_r)(t_i - t_r) / \sum_r \sum_i (i - i_r)^2`, with standard
    error :math:`s / \sqrt{\sum (i - i_r)^2}` (:math:`s` the residuals' standard deviation);
    with independent steps, their mean, with standard error :math:`\sigma / \sqrt{n}`.
    ``regular`` needs at least 2 steps."""
    t = np.asarray(t, dtype=np.float64)
    dt = np.diff(t)
    s = dt[regular]
    med = float(np.median(s))
    levels = np.unique(s)
    quantum = float(np.min(np.diff(levels))) if levels.size > 1 else 0.0
    core = regular & (np.abs(dt - med) <= 5.0 * robust_std(s) + 2.0 * quantum)
    d = np.where(core, dt - float(np.mean(dt[core])), 0.0)
    both = core[1:] & core[:-1]
    denom = float(np.sum(d * d))
    rho = float(np.sum((d[:-1] * d[1:])[both]) / denom) if denom > 0 else -0.5
    if rho > -0.25:  # steps independent: the mean step
        m = int(np.count_nonzero(core))
        se = float(np.std(dt[core], ddof=1) / math.sqrt(m)) if m > 1 else math.inf
        return PeriodEstimate(float(np.mean(dt[core])), se, "steps", m, rho)
    slope, se, rows, resid = _line_fit(t, regular)
    bad = np.zeros(t.size, dtype=bool)
    bad[rows] = np.abs(resid - np.median(resid)) > 5.0 * robust_std(resid) + 2.0 * quantum
    if bad.any():
        kept = regular & ~bad[:-1] & ~bad[1:]
        if np.count_nonzero(kept) >= 2:
            regular = kept
            slope, se, rows, resid = _line_fit(t, regular)
    return PeriodEstimate(slope, se, "instants", int(np.count_nonzero(regular)), rho)


def _classify(steps: np.ndarray, period: float) -> np.ndarray:
    ratio = steps / period
    kind = np.zeros(steps.size, dtype=np.int8)
    kind[ratio > 1.0 + MAX_JITTER] = 1
    kind[ratio < 1.0 - MAX_JITTER] = 2
    kind[ratio > GAP_PERIODS] = 3
    return kind


def _grid(t: np.ndarray, regular_rows: np.ndarray, period: float) -> np.ndarray:
    """The uniform grid over ``t``'s span whose phase is the circular mean of the phases of the
    ``regular_rows`` (bool, like ``t``) on a grid of ``period`` from ``t[0]``."""
    frac = np.mod((t[regular_rows] - t[0]) / period, 1.0)
    if frac.size:
        z = np.mean(np.exp(2j * np.pi * frac))
        phase = float(np.angle(z) / (2.0 * np.pi)) if abs(z) > 0 else 0.0
    else:
        phase = 0.0
    origin = t[0] + phase * period
    k0 = math.ceil((t[0] - origin) / period - _ON_GRID)
    k1 = math.floor((t[-1] - origin) / period + _ON_GRID)
    return origin + period * np.arange(k0, k1 + 1, dtype=np.float64)


def plan_time(t: np.ndarray, where: str, *, min_rows: int, min_duration: float) -> TimePlan:
    """Classify the steps of ``t`` (n,) [s], strictly increasing, estimate the period, cut at
    the gaps and keep the pieces of at least ``min_rows`` rows and ``min_duration`` [s] (on
    their grid), each with its grid when it must be resampled (module docstring).

    Raises :class:`~twolink_gym.errors.InputError` starting with ``where`` when fewer than
    :data:`MIN_REGULAR_FRACTION` of the steps (gaps aside) are regular, or when no piece is long
    enough.
    """
    t = np.asarray(t, dtype=np.float64)
    steps = np.diff(t)
    p0 = float(np.median(steps))
    first = _classify(steps, p0)
    regular = first == 0
    usable = int(np.count_nonzero(first != 3))
    if regular.sum() < max(2, MIN_REGULAR_FRACTION * usable):
        raise InputError(f"{where}: column 't' must advance by one control period per row: "
                         f"only {int(regular.sum())} of its {usable} steps (gaps over "
                         f"{GAP_PERIODS:g} periods aside) are within {MAX_JITTER:.0%} of the "
                         f"median step {p0:.6g} s, at least {MIN_REGULAR_FRACTION:.0%} must be "
                         "(late rows are accepted, not a loop without a period)")
    est = estimate_period(t, regular)
    kind = _classify(steps, est.value)
    cuts = np.flatnonzero(kind == 3) + 1
    bounds = [0, *cuts.tolist(), t.size]
    pieces = tuple((a, b) for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    kept, dropped, grids = [], [], []
    reg_rows = np.zeros(t.size, dtype=bool)
    reg_rows[:-1] |= kind == 0
    reg_rows[1:] |= kind == 0
    for a, b in pieces:
        inner = kind[a:b - 1]
        grid = None if np.all(inner == 0) else _grid(t[a:b], reg_rows[a:b], est.value)
        rows = b - a if grid is None else grid.size
        if rows >= min_rows and rows * est.value >= min_duration and b - a >= 2:
            kept.append((a, b))
            grids.append(grid)
        else:
            dropped.append((a, b))
    if not kept:
        a, b = max(pieces, key=lambda ab: ab[1] - ab[0])
        span = (b - a) * est.value
        if len(pieces) == 1:
            if b - a < min_rows:
                raise InputError(f"{where}: {b - a} rows; the fit needs at least {min_rows} "
                                 f"rows and {min_duration:g} s")
            raise InputError(f"{where}: the log covers {span:.4g} s; the fit needs at least "
                             f"{min_duration:g} s and {min_rows} rows")
        raise InputError(f"{where}: column 't' has {len(pieces) - 1} gaps (steps over "
                         f"{GAP_PERIODS:g} periods of {est.value:.6g} s, the first before data "
                         f"row {int(cuts[0]) + 1}); the longest segment between them, data rows "
                         f"{a + 1}-{b}, covers {span:.4g} s; the fit needs one of at least "
                         f"{min_duration:g} s and {min_rows} rows")
    return TimePlan(est, kind, pieces, tuple(kept), tuple(dropped), tuple(grids))


def _check_method(name: str, method: str, allowed: tuple[str, ...]) -> None:
    if method not in allowed:
        raise InputError(f"{name} must be one of {list(allowed)}, got {method!r}")


def interpolate(t: np.ndarray, y: np.ndarray, grid: np.ndarray,
                method: str = "cubic") -> np.ndarray:
    """``y`` (n, ...) sampled at the rows ``t`` (n,) [s], strictly increasing, read at the
    instants ``grid`` (m,) [s]: (m, ...). ``cubic``: the Lagrange polynomial through the 4 rows
    nearest each instant (two on each side where there are), ``p(g) = sum_j y_j prod_{i != j}
    (g - t_i) / (t_j - t_i)``; ``linear``: the line through the two rows around it. An instant
    on a row gives the row's value exactly; instants outside ``[t[0], t[-1]]`` extrapolate the
    end polynomial."""
    _check_method("method", method, ANGLE_METHODS)
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    npts = 4 if method == "cubic" and t.size >= 4 else 2
    out = np.empty(g.shape + y.shape[1:])
    for a in range(0, g.size, _CHUNK):  # in blocks: the stencils of 2e7 rows would not fit
        gc = g[a:a + _CHUNK]
        i = np.searchsorted(t, gc, side="right") - 1  # t[i] <= g < t[i + 1]
        lo = np.clip(i - (npts // 2 - 1), 0, t.size - npts)
        idx = lo[:, None] + np.arange(npts)[None, :]  # (m, npts)
        tn = t[idx]
        w = np.ones((gc.size, npts))
        for j in range(npts):
            for k in range(npts):
                if k != j:
                    w[:, j] *= (gc - tn[:, k]) / (tn[:, j] - tn[:, k])
        out[a:a + _CHUNK] = np.einsum("mj,mj...->m...", w, y[idx])
    return out


def hold_mean(t: np.ndarray, y: np.ndarray, grid: np.ndarray, period: float,
              method: str = "mean") -> np.ndarray:
    """The signal held at ``y[i]`` (n, ...) from ``t[i]`` to ``t[i + 1]`` (the last value on
    forever, the first also before ``t[0]``), on the grid ``grid`` (m,) [s] of step ``period``
    [s]: ``mean``: its mean over ``[g_k, g_k + period)``, ``(F(g_k + period) - F(g_k)) /
    period`` with ``F`` its integral (so each grid step carries the held signal's impulse);
    ``sample``: the value in force at ``g_k`` (a row within 1e-6 periods after ``g_k`` counts
    as at it). Returns (m, ...)."""
    _check_method("method", method, TORQUE_METHODS)
    t = np.asarray(t, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    g = np.asarray(grid, dtype=np.float64)
    if method == "sample":
        i = np.searchsorted(t, g + _ON_GRID * period, side="right") - 1
        return y[np.clip(i, 0, t.size - 1)]
    tr = t - t[0]
    widths = np.diff(tr)
    shape = (-1,) + (1,) * (y.ndim - 1)
    cum = np.concatenate([np.zeros((1,) + y.shape[1:]),
                          np.cumsum(y[:-1] * widths.reshape(shape), axis=0)])

    def integral(x: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(tr, x, side="right") - 1, 0, t.size - 1)
        return cum[k] + y[k] * (x - tr[k]).reshape(shape)

    gr = g - t[0]
    return (integral(gr + period) - integral(gr)) / period


def resample(t: np.ndarray, grid: np.ndarray, period: float, *, angles: dict[str, Any],
             torques: dict[str, Any], angle_method: str = "cubic",
             torque_method: str = "mean") -> dict[str, Any]:
    """Every array of ``angles`` (angles, references, speeds: :func:`interpolate`) and of
    ``torques`` (held from row to row: :func:`hold_mean`), sampled at the rows ``t`` (n,) [s],
    on the uniform ``grid`` (m,) [s] of step ``period`` [s]; None values stay None. Returns one
    dict of both, by key."""
    out: dict[str, Any] = {}
    for k, v in angles.items():
        out[k] = None if v is None else interpolate(t, v, grid, angle_method)
    for k, v in torques.items():
        out[k] = None if v is None else hold_mean(t, v, grid, period, torque_method)
    return out
