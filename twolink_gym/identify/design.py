r"""An excitation to run on the rig before ``twolink identify`` fits its log.

:func:`design_excitation` picks the coefficients of a :class:`~twolink_gym.trajectories.
FourierSeries` (three harmonics per joint, period = the run's duration) that make the
identification well posed: it minimises the condition number of the fit's regressor
:math:`Y(q, \dot q, \ddot q)` evaluated along the reference over one period, each column
scaled to unit norm first (so the number measures how independent the columns are, not their
units). The regressor is the fitted model's (:data:`MODELS`): ``"point-mass"`` -- that of
:mod:`twolink_gym.identify.regressor` (columns: per joint :math:`\ddot q_j` for the rotor
inertia, :math:`\dot q_j` viscous, :math:`s(\dot q_j)` Coulomb, and the tip payload's inverse
dynamics); ``"rigid"`` -- the nine base parameters' of
:func:`twolink_gym.identify.baseparams.calibration_regressor`. The search is random (seeded, so
a seed gives the same design, bit for bit) and then refined by random perturbations of the best
candidate.

Constraints, all met along the whole reference (checked on a fine grid):

- the angles stay inside a box about a posture, by default the default reference's
  (docs/design.md §4): :math:`q_1 \in \pi/2 \pm` :data:`Q1_HALF_RANGE`, :math:`q_2 \in 0 \pm`
  :data:`Q2_HALF_RANGE` [rad] (the offsets are the box's centre; ``center`` moves it, e.g.
  to the hanging arm, :math:`q_1 = \pi`);
- the joint speeds stay below ``max_speed`` [rad/s], by default :data:`SPEED_MARGIN` (50 %)
  of the scenario's ``limits.max_speed`` (docs/design.md §6).

:func:`write_design` writes the series as a CSV table (``# twolink-fourier: {...}`` first
line, then ``t, q_d, dq_d, ddq_d`` at the control period) that ``twolink simulate
--trajectory FILE.csv`` and :func:`~twolink_gym.trajectories.make_trajectory` read back
exactly (:func:`~twolink_gym.trajectories.load_fourier_table`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..files import atomic_output
from ..scenarios import Scenario, get_scenario
from ..trajectories import (
    FOURIER_TABLE_COLUMNS,
    FOURIER_TABLE_TAG,
    N_HARMONICS,
    FourierSeries,
)
from ..validation import check_choice, check_int, check_real, check_seed
from .baseparams import calibration_regressor
from .regressor import regressor

__all__ = ["design_excitation", "write_design", "regressor_condition", "MODELS", "Q1_CENTER",
           "Q1_HALF_RANGE", "Q2_CENTER", "Q2_HALF_RANGE", "SPEED_MARGIN", "MAX_DESIGN_ROWS",
           "DEFAULT_PERIOD", "DEFAULT_PERIODS"]

Q1_CENTER = math.pi / 2
"""Centre of joint 1's range [rad]: horizontal, as the default reference (docs/design.md §4)."""
Q1_HALF_RANGE = 0.8
"""Joint 1 stays within ``Q1_CENTER +- Q1_HALF_RANGE`` [rad]."""
Q2_CENTER = 0.0
"""Centre of joint 2's range [rad]: the elbow straight."""
Q2_HALF_RANGE = 1.0
"""Joint 2 stays within ``Q2_CENTER +- Q2_HALF_RANGE`` [rad]."""
SPEED_MARGIN = 0.5
"""By default the joint speeds stay below this fraction of the scenario's limits.max_speed."""
MODELS = ("point-mass", "rigid")
"""The regressors a design can condition: the point-mass fit's or the rigid arm's."""
MAX_DESIGN_ROWS = 20_000_000
"""Most rows :func:`write_design` writes (the rig-log reader's limit)."""

_N_GRID = 512          # samples per period for the condition number during the search
_N_CHECK = 20_000      # samples per period for the final check of the bounds
_N_RANDOM = 192        # random candidates
_N_REFINE = 192        # perturbations of the best one


def regressor_condition(traj: FourierSeries, scenario: str | Scenario = "paper",
                        n_samples: int = _N_GRID, model: str = "point-mass") -> float:
    """Condition number of the identification regressor along ``traj`` over one period.

    ``Y`` of ``model``'s fit (module docstring; the scenario's arm and its actuator's
    ``coulomb_velocity``) at ``n_samples`` evenly spaced times of one period, the two joints'
    equations stacked (shape (2 n, 7) or (2 n, 9)), each column scaled to unit 2-norm; the
    ratio of its largest to smallest singular value (dimensionless, >= 1; inf when a column
    vanishes).
    """
    if not isinstance(traj, FourierSeries):
        raise InputError(f"traj must be a FourierSeries, got {type(traj).__name__}")
    scen = get_scenario(scenario)
    n = check_int("n_samples", n_samples, low=8)
    check_choice("model", model, MODELS)
    t = np.arange(n) * (traj.period / n)
    q, dq, ddq = traj.evaluate(t)
    return _condition(q, dq, ddq, scen, model)


def _condition(q: np.ndarray, dq: np.ndarray, ddq: np.ndarray, scen: Scenario,
               model: str) -> float:
    vc = scen.actuator.coulomb_velocity
    if model == "rigid":
        Y = calibration_regressor(q, dq, ddq, scen.arm, vc)
    else:
        Y, _ = regressor(q, dq, ddq, scen.arm, vc)
    A = Y.reshape(-1, Y.shape[-1])
    norms = np.linalg.norm(A, axis=0)
    if np.any(norms == 0.0) or not np.all(np.isfinite(A)):
        return math.inf
    s = np.linalg.svd(A / norms, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else math.inf


def _basis(omega: float, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-harmonic (sin, cos) of q, dq, ddq: arrays (len(t), 3, 2) for unit coefficients."""
    k = np.arange(1, N_HARMONICS + 1)
    wk = k * omega
    ph = np.outer(t, wk)
    s, c = np.sin(ph), np.cos(ph)
    q = np.stack([s, c], -1)
    dq = np.stack([wk * c, -wk * s], -1)
    ddq = -(wk**2)[None, :, None] * q
    return q, dq, ddq


def _scaled(x: np.ndarray, bq: np.ndarray, bdq: np.ndarray, half: np.ndarray,
            vmax: float) -> np.ndarray:
    """Coefficients ``x`` (2, 3, 2) scaled per joint so the excursion and speed just fit."""
    out = x.copy()
    for j in range(2):
        exc = np.max(np.abs(np.einsum("nkc,kc->n", bq, x[j])))
        spd = np.max(np.abs(np.einsum("nkc,kc->n", bdq, x[j])))
        if exc == 0.0:
            continue
        out[j] = x[j] * min(half[j] / exc, vmax / spd if spd > 0 else math.inf)
    return out


def _three(v: np.ndarray) -> tuple[float, float, float]:
    return float(v[0]), float(v[1]), float(v[2])


def _series(x: np.ndarray, period: float, center: np.ndarray) -> FourierSeries:
    return FourierSeries(period=period, offset=(float(center[0]), float(center[1])),
                         a1=_three(x[0, :, 0]), b1=_three(x[0, :, 1]),
                         a2=_three(x[1, :, 0]), b2=_three(x[1, :, 1]))


DEFAULT_PERIOD = 10.0
"""The excitation's default base period [s] for the point-mass model
(:func:`design_excitation`)."""
DEFAULT_PERIODS: dict[str, float] = {"point-mass": DEFAULT_PERIOD, "rigid": 5.0}
"""The default base period [s] per model. The rigid model separates the inertial base
parameters from the first moments (gravity) and the friction only if the arm accelerates:
harmonics of 0.2-0.6 Hz (5 s) give every MuJoCo arm of tests/test_identify_mujoco.py its
inertial base parameters within 5 % from one 10 s log (and the project's ten arms of
tests/test_identify_rigid.py every base parameter within 2 %), where the point-mass period of
10 s (0.1-0.3 Hz) left inertia_12 off by 5.5 % and 18 % on the upright MuJoCo arms. A faster
2.5 s period fitted the MuJoCo arms too but cost viscous_1 up to 4 % on two of the ten."""


def design_excitation(duration: float = 30.0, *, scenario: str | Scenario = "paper",
                      seed: int = 0, max_speed: float | None = None,
                      period: float | None = None, model: str = "point-mass",
                      center: tuple[float, float] | None = None) -> FourierSeries:
    """A Fourier-series excitation for identifying a rig, ``duration`` [s] long.

    Its base ``period`` [s] defaults to ``min(duration, DEFAULT_PERIODS[model])``: for the
    point-mass model a 30 s run repeats a 10 s period three times, so the harmonics (up to
    0.3 Hz) accelerate the arm enough for the rotor inertia to show in the torque beside the
    friction, and the repeats average the sensor noise; the rigid model's 5 s period
    (:data:`DEFAULT_PERIODS`) accelerates it enough to separate the inertial base parameters.
    ``period`` must not exceed ``duration``.

    Minimises :func:`regressor_condition` (module docstring) over the six sine and cosine
    coefficients per joint, within the angle box (:data:`Q1_HALF_RANGE`,
    :data:`Q2_HALF_RANGE` about :data:`Q1_CENTER`, :data:`Q2_CENTER`) and below ``max_speed``
    [rad/s] (default: :data:`SPEED_MARGIN` of ``scenario``'s ``limits.max_speed``).
    ``scenario`` (a name, a .toml path or a :class:`~twolink_gym.scenarios.Scenario`) gives
    the nominal arm and speed limit; ``seed`` (an integer in [0, 2**63)) the random search,
    so the same arguments give the same series. ``model``: the regressor conditioned
    (:data:`MODELS`); ``center``: the angle box's centre (q1, q2) [rad] (default
    (:data:`Q1_CENTER`, :data:`Q2_CENTER`), the arm horizontal; (pi, 0) swings it about the
    hanging position). Each joint is scaled so its excursion or its
    speed reaches its bound (a larger motion excites the friction and inertia terms more).
    ``ValueError`` naming the argument for a bad one.
    """
    duration = check_real("duration", duration, low=0.0, low_open=True)
    seed_v = check_seed("seed", seed, allow_none=False)
    assert seed_v is not None  # allow_none=False
    scen = get_scenario(scenario)
    limit = scen.limits.max_speed
    if max_speed is None:
        vmax = SPEED_MARGIN * limit if math.isfinite(limit) else 5.0
    else:
        vmax = check_real("max_speed", max_speed, low=0.0, high=limit, low_open=True)
    check_choice("model", model, MODELS)
    if period is None:
        period = min(duration, DEFAULT_PERIODS[model])
    period = check_real("period", period, low=0.0, high=duration, low_open=True)
    if center is None:
        center = (Q1_CENTER, Q2_CENTER)
    if len(center) != 2:
        raise InputError(f"center must be (q1, q2) [rad], got {center!r}")
    centre = np.array([check_real("center[0]", center[0]), check_real("center[1]", center[1])])
    half = np.array([Q1_HALF_RANGE, Q2_HALF_RANGE])
    omega = 2.0 * math.pi / period
    t = np.arange(_N_GRID) * (period / _N_GRID)
    bq, bdq, bddq = _basis(omega, t)
    weight = 1.0 / np.arange(1, N_HARMONICS + 1)[None, :, None]  # favour the low harmonics

    def cost(x: np.ndarray) -> float:
        q = centre + np.einsum("nkc,jkc->nj", bq, x)
        dq = np.einsum("nkc,jkc->nj", bdq, x)
        ddq = np.einsum("nkc,jkc->nj", bddq, x)
        return _condition(q, dq, ddq, scen, model)

    rng = np.random.default_rng([seed_v, 0x65786369])  # "exci": this search's own stream
    best_x = _scaled(rng.normal(size=(2, N_HARMONICS, 2)) * weight, bq, bdq, half, vmax)
    best = cost(best_x)
    for _ in range(_N_RANDOM - 1):
        x = _scaled(rng.normal(size=(2, N_HARMONICS, 2)) * weight, bq, bdq, half, vmax)
        c = cost(x)
        if c < best:
            best, best_x = c, x
    step = 0.3
    for _ in range(_N_REFINE):
        x = _scaled(best_x + step * np.abs(best_x).max() * rng.normal(size=best_x.shape)
                    * weight, bq, bdq, half, vmax)
        c = cost(x)
        if c < best:
            best, best_x = c, x
        else:
            step = max(0.02, step * 0.97)
    # the bounds on a fine grid (the search grid may miss a peak). Between samples h apart a
    # peak can rise by at most h^2/8 |f''|: relative to the sampled peak (2 pi 3 / N)^2 / 8 =
    # 1.1e-7 for the highest harmonic at N = 20 000, so shrinking by 1e-6 meets the bounds.
    tf = np.arange(_N_CHECK) * (period / _N_CHECK)
    fq, fdq, _ = _basis(omega, tf)
    final = _scaled(best_x, fq, fdq, half, vmax) * (1.0 - 1e-6)
    return _series(final, period, centre)


def write_design(path: str | os.PathLike[str], traj: FourierSeries, duration: float,
                 control_period: float = 1.25e-3) -> Path:
    """Write ``traj`` as a reference table for the rig, atomically; returns the path.

    CSV: a first line ``# twolink-fourier: {json}`` (the exact series,
    :meth:`~twolink_gym.trajectories.FourierSeries.to_dict`), a header
    ``t,q1_des,q2_des,dq1_des,dq2_des,ddq1_des,ddq2_des`` and one row per control step
    ``t = k * control_period`` [s], k = 0 .. round(duration / control_period) - 1 (the instants
    ``twolink simulate`` steps at), with ``q_d`` [rad], ``dq_d`` [rad/s], ``ddq_d`` [rad/s^2]
    to 17 significant digits. ``ValueError`` naming the argument for a bad one, or an output
    folder that does not exist.
    """
    if not isinstance(traj, FourierSeries):
        raise InputError(f"traj must be a FourierSeries, got {type(traj).__name__}")
    duration = check_real("duration", duration, low=0.0, low_open=True)
    dt = check_real("control_period", control_period, low=0.0, low_open=True)
    n = int(round(duration / dt))
    if not 2 <= n <= MAX_DESIGN_ROWS:
        raise InputError(f"duration / control_period must give 2 to {MAX_DESIGN_ROWS:g} rows, "
                         f"got {n} (duration={duration:g} s, control_period={dt:g} s)")
    t = np.arange(n) * dt
    q, dq, ddq = traj.evaluate(t)
    table = np.column_stack([t, q, dq, ddq])
    row = ",".join(["%.17g"] * table.shape[1]) + "\n"
    target = Path(path)
    spec: dict[str, Any] = traj.to_dict()
    with atomic_output(target, name="--design") as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(f"{FOURIER_TABLE_TAG} {json.dumps(spec)}\n")
        f.write(",".join(FOURIER_TABLE_COLUMNS) + "\n")
        for i in range(0, n, 65536):
            f.write("".join(row % tuple(r) for r in table[i:i + 65536].tolist()))
    return target
