"""Calibrate the simulator to a rig from logged runs: :func:`identify`.

The steps (docs/identify.md): read the logs (:func:`twolink_gym.riglog.read_log`; the base
scenario runs at the logs' control period, :mod:`twolink_gym.identify.timebase`), hold out the
last 20 % of each (or take other logs) for validation, fit, check the fit on the held-out data,
judge the paper's verdict and rank the controllers on the fitted rig (:mod:`twolink_gym.verdict`),
and write ``scenario.toml``, ``fit.json``, ``report.md`` and figures into the output folder,
each atomically. Two models (:data:`MODELS`): the rigid arm's base parameters from every
segment of every log (:mod:`twolink_gym.identify.rigid_run`), or the base's point-mass arm with
its actuators and payload fitted to one log (:mod:`twolink_gym.identify.pointmass_run`).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..riglog import ZEROS, RigLog, read_log
from ..scenarios import Scenario, get_scenario
from ..verdict import Run, Verdict
from .baseparams import BASE_NAMES, LinkParams, base_of_scenario
from .delay import DelayEstimate, check_delay_us
from .fit import LinearFit
from .outputs import FITTED_NAME, verdict_lines, write_scenario
from .pointmass_run import HOLDOUT_FRACTION, VALIDATION_WINDOW_S, identify_point_mass
from .refine import Refinement, Shot, scenario_params
from .rigid import TORQUE_WEIGHT, BaseFit
from .rigid_run import LogCheck, RigidRun, identify_rigid
from .timebase import scenario_at_log_period

__all__ = ["IdentifyResult", "identify", "HOLDOUT_FRACTION", "VALIDATION_WINDOW_S", "MODELS",
           "FITTED_NAME", "verdict_lines", "scenario_value", "write_scenario"]

MODELS = ("rigid", "point-mass")
"""What ``identify`` fits: ``"rigid"`` -- the base parameters of a rigid arm with distributed
links (:mod:`twolink_gym.identify.rigid`); ``"point-mass"`` -- the base scenario's arm as it is
(point masses, known masses) with rotor inertia, friction and the tip payload fitted
(:mod:`twolink_gym.identify.fit`)."""

LogLike = RigLog | str | os.PathLike[str]


@dataclass(frozen=True, eq=False)
class IdentifyResult:
    """What :func:`identify` found and wrote.

    - ``source``: the logs' names (paths, or the RigLogs' ``source``).
    - ``scenario``: the fitted scenario, exactly as ``Scenario.load(files["scenario"])`` reads
      it; ``base``: the base scenario it extends (at the logs' control period).
    - ``model``: ``"rigid"`` or ``"point-mass"`` (:data:`MODELS`).
    - ``names``: the parameters -- with ``"rigid"`` the base parameters
      (``baseparams.BASE_NAMES``: ``inertia_11``, ``inertia_12``, ``inertia_22`` [kg m^2],
      ``moment_1``, ``moment_2`` [kg m], ``viscous_j`` [N m s/rad], ``coulomb_j`` [N m]); with
      ``"point-mass"`` ``payload`` [kg] and per joint ``rotor_inertia`` [kg m^2], ``viscous``,
      ``coulomb``. ``values``: their fitted values (refined, unless ``refine=False``),
      ``stderr`` their standard errors, ``identified`` whether the logs determined each;
      ``base_values`` the base scenario's.
    - ``linear``: the least-squares fit (``rigid.BaseFit`` or ``fit.LinearFit``);
      ``refinement``: the refinement (``refine.Shot`` or ``refine.Refinement``; None with
      ``refine=False``).
    - ``rms_fitted`` / ``rms_base``: RMS angle error per joint [rad] predicting the held-out
      data in 0.5 s windows with the fitted / the base scenario; ``held_out``: its (start,
      stop) times [s] (one log; NaN for several) and ``held_out_source`` where it came from.
    - ``verdict``: :func:`twolink_gym.verdict.paper_verdict` on the fitted scenario,
      ``ranking`` / ``ranking_table``: the controllers ranked there (None with
      ``verdict=False``).
    - ``links``: with ``"rigid"``, the consistent ``baseparams.LinkParams``; ``per_log`` each
      log's (segment's) ``rigid_run.LogCheck``; ``delay``: with ``"rigid"``, the loop delay
      written into the fitted scenario (``delay.DelayEstimate``: estimated, or as given).
    - ``warnings``: everything the user should read; ``files``: what was written, by key
      (``scenario``, ``fit_json``, ``report``, ``torque_fit``, ``validation``);
      ``seconds``: wall time per step [s].
    """

    scenario: Scenario
    base: Scenario
    source: str
    names: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    identified: np.ndarray
    base_values: np.ndarray
    linear: LinearFit | BaseFit
    refinement: Refinement | Shot | None
    rms_fitted: np.ndarray
    rms_base: np.ndarray
    held_out: tuple[float, float]
    held_out_source: str
    verdict: Verdict | None
    ranking: list[Run] | None
    ranking_table: str | None
    warnings: tuple[str, ...]
    files: dict[str, Path]
    seconds: dict[str, float]
    model: str = "point-mass"
    links: LinkParams | None = None
    per_log: tuple[LogCheck, ...] = ()
    delay: DelayEstimate | None = None

    @property
    def parameters(self) -> dict[str, float]:
        """Parameter name -> fitted value (units in the class docstring)."""
        return {n: float(v) for n, v in zip(self.names, self.values, strict=True)}

    @property
    def improved(self) -> bool:
        """Whether the fitted scenario predicts both joints of the held-out data better than
        the base."""
        return bool(np.all(self.rms_fitted < self.rms_base))


def scenario_value(scenario: Scenario, name: str) -> float:
    """The value in ``scenario`` of the point-mass parameter ``name`` (of
    ``regressor.PARAM_NAMES``; units in :class:`IdentifyResult`)."""
    values = scenario_params(scenario)
    if name not in values:
        raise InputError(f"unknown parameter {name!r}; known: {list(values)}")
    return float(values[name])


def _as_list(x: LogLike | Sequence[LogLike] | None) -> list[LogLike] | None:
    if x is None:
        return None
    if isinstance(x, (RigLog, str, os.PathLike)):
        return [x]
    return list(x)


def _read(logs: Sequence[LogLike], name: str, zero: str,
          columns: Mapping[str, str] | None = None) -> list[RigLog]:
    cols = dict(columns) if columns else None
    return [lg if isinstance(lg, RigLog) else read_log(lg, name, zero=zero, columns=cols)
            for lg in logs]


def _check_flags(refine: bool, verdict: bool, figures: bool, model: str, say: object,
                 zero: str) -> None:
    for flag, v in (("refine", refine), ("verdict", verdict), ("figures", figures)):
        if not isinstance(v, bool):
            raise InputError(f"{flag} must be True or False, got {v!r}")
    if model not in MODELS:
        raise InputError(f"--model must be one of {list(MODELS)}, got {model!r}")
    if zero not in ZEROS:
        raise InputError(f"--zero must be one of {list(ZEROS)}, got {zero!r}")
    if say is not None and not callable(say):
        raise InputError(f"say must be a function of one string or None, got {say!r}")


def identify(
    log: LogLike | Sequence[LogLike],
    out: str | os.PathLike[str],
    *,
    scenario: str | os.PathLike[str] | Scenario = "paper",
    validate: LogLike | Sequence[LogLike] | None = None,
    model: str = "rigid",
    refine: bool = True,
    verdict: bool = True,
    figures: bool = True,
    torque_weight: float | None = None,
    say: Callable[[str], None] | None = None,
    zero: str = "up",
    columns: Mapping[str, str] | None = None,
    delay_us: int | None = None,
) -> IdentifyResult:
    """Fit the rig behind ``log`` and write the fitted scenario and the report into ``out``.

    ``log``: a :class:`~twolink_gym.riglog.RigLog` or a CSV path (docs/identify.md gives the
    format; a bad file raises :class:`~twolink_gym.errors.InputError` naming ``LOG``), or a
    list of them, fitted together with ``model="rigid"`` (every segment of every log its own
    stretch: no derivative or window spans two). ``scenario``: the base -- a built-in name, a
    .toml file or a :class:`Scenario` -- which gives the arm's lengths (and the values kept
    where the logs say nothing), the sensing and the timing; it runs at the first log's
    control period. ``validate``: other log(s) to predict instead of the last 20 % of each.
    ``model``: one of :data:`MODELS`. ``refine=False`` keeps the least-squares fit;
    ``verdict=False`` skips the paper's verdict and the controller ranking on the fitted rig;
    ``figures=False`` writes no PNGs; ``torque_weight``: the torque term's weight in the rigid
    refinement's criterion (default :data:`~twolink_gym.identify.rigid.TORQUE_WEIGHT`).
    ``say``: a function of one string for progress lines (None: quiet). ``zero``: where the
    CSV logs' angle zero is, ``"up"`` or ``"down"`` (:func:`~twolink_gym.riglog.read_log`).
    ``columns``: the CSV logs' own column names for the format's, file's -> format's
    (``{"time": "t", "pos_meas1": "q1", ...}``; :func:`~twolink_gym.riglog.parse_columns` reads
    it from ``t=time,q1=pos_meas1``). ``delay_us``: the rig's loop delay [us], a whole number
    of the base's plant steps; None (default) estimates it with ``model="rigid"``
    (:mod:`twolink_gym.identify.delay`) and keeps the base's ``timing.delay_us`` with
    ``"point-mass"``; the fitted scenario's ``[timing] delay_us`` is that value.

    Every input is checked, and ``out`` created, before the fit. Returns an
    :class:`IdentifyResult`.
    """
    _check_flags(refine, verdict, figures, model, say, zero)
    logs, held = _as_list(log), _as_list(validate)
    if not logs:
        raise InputError("LOG: give at least one log")
    base = get_scenario(scenario, name="--scenario")
    if model == "point-mass":
        if len(logs) != 1 or (held is not None and len(held) != 1):
            raise InputError("--model point-mass fits one LOG (and one --validate log); give "
                             "several logs with --model rigid")
        if torque_weight is not None:
            raise InputError("--torque-weight goes with --model rigid")
    tw = TORQUE_WEIGHT if torque_weight is None else torque_weight
    if isinstance(tw, bool) or not isinstance(tw, (int, float)) or not (
            math.isfinite(tw) and tw >= 0):
        raise InputError(f"--torque-weight must be a finite number >= 0, got {torque_weight!r}")
    rigs = _read(logs, "LOG", zero, columns)
    others = None if held is None else _read(held, "--validate", zero, columns)
    base = scenario_at_log_period(base, rigs[0])  # the fitted scenario runs at the log's period
    if delay_us is not None:
        delay_us = check_delay_us(delay_us, base)
    if model == "rigid":
        run = identify_rigid(rigs, out, base, validate=others, refine=refine,
                             verdict=verdict, figures=figures, torque_weight=float(tw), say=say,
                             delay_us=delay_us)
        return _rigid_result(run, rigs, base)
    if delay_us is not None:  # the point-mass model replays with it and writes it
        base = base.replace(timing={"delay_us": delay_us})
    pm = identify_point_mass(rigs[0], out, base, validate=None if others is None else others[0],
                             refine_fit=refine, verdict=verdict, figures=figures, say=say)
    return IdentifyResult(
        scenario=pm.loaded, base=base, source=pm.source, names=pm.names, values=pm.values,
        stderr=pm.stderr, identified=pm.identified, base_values=pm.base_values,
        linear=pm.fit.linear, refinement=pm.fit.refinement, rms_fitted=pm.check.rms_fitted,
        rms_base=pm.check.rms_base, held_out=pm.held_out, held_out_source=pm.held_out_source,
        verdict=pm.verdict, ranking=pm.ranking, ranking_table=pm.ranking_table,
        warnings=pm.warnings, files=pm.files, seconds=pm.seconds, model="point-mass")


def _rigid_result(run: RigidRun, rigs: list[RigLog], base: Scenario) -> IdentifyResult:
    """The :class:`IdentifyResult` of a rigid run."""
    fit = run.fit
    val = run.data["validation"]
    return IdentifyResult(
        scenario=run.loaded, base=base, source=", ".join(str(lg.source) for lg in rigs),
        names=BASE_NAMES, values=np.asarray(fit.theta, dtype=float),
        stderr=np.asarray(fit.stderr, dtype=float),
        identified=np.asarray(fit.linear.identified, dtype=bool),
        base_values=base_of_scenario(base), linear=fit.linear, refinement=fit.shot,
        rms_fitted=np.asarray(val["rms_fitted_rad"], dtype=float),
        rms_base=np.asarray(val["rms_base_rad"], dtype=float), held_out=(math.nan, math.nan),
        held_out_source=val["description"], verdict=run.verdict, ranking=run.ranking,
        ranking_table=run.data.get("ranking_table"), warnings=tuple(run.data["warnings"]),
        files=run.files, seconds=dict(run.data["seconds_by_step"]), model="rigid",
        links=fit.links, per_log=tuple(run.checks), delay=fit.delay)
