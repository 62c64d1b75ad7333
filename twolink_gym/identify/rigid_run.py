"""``twolink identify --model rigid`` (the default): the steps of :func:`identify_rigid`.

1. :func:`read_logs` -- the logs to fit and the logs to check on (``--validate``, else the
   last 20 % of every log);
2. :func:`fit_rigid` -- the base parameters by least squares, refined by the output error
   (:mod:`twolink_gym.identify.rigid`), and the consistent link parameters;
3. :func:`check_logs` -- each log's torque and simulation error, fitted and base;
4. :func:`rigid_warnings` -- what the user should read;
5. the verdict on the fitted rig and the files (``scenario.toml``, ``fit.json``,
   ``report.md``, ``validation.png``).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..files import atomic_write_text, ensure_dir, package_versions
from ..riglog import RigLog, read_log
from ..scenarios import Scenario
from . import report as R
from .baseparams import (
    BASE_NAMES,
    BASE_UNITS,
    LINK_NAMES,
    LINK_UNITS,
    LinkParams,
    base_of_scenario,
    identifiability,
    mass_matrix_pd,
    scenario_with_links,
)
from .outputs import FITTED_NAME, verdict_lines, write_scenario
from .refine import _with_period, predict
from .rigid import (
    TORQUE_WEIGHT,
    BaseFit,
    base_space,
    fit_base,
    links_of_base,
    refine_base,
    torque_rms,
)

__all__ = ["identify_rigid", "read_logs", "fit_rigid", "check_logs", "rigid_warnings",
           "RigidFit", "LogCheck", "HOLDOUT_FRACTION", "VALIDATION_WINDOW_S",
           "WORSE_MARGIN", "MOVED_SIGMAS"]

HOLDOUT_FRACTION = 0.2
"""Without ``--validate``, the share of every log (its end) kept out of the fit."""

VALIDATION_WINDOW_S = 0.5
"""Logs are replayed in windows this long [s], each from the measured state."""

WORSE_MARGIN = 0.25
"""The least-squares fit must predict the held-out angles this much better (relative) than the
refined one before the warning that the rig has effects the model lacks fires: a refinement
that is a little worse on one joint is noise, not a missing effect."""

MOVED_SIGMAS = 5.0
"""A refined base parameter this many least-squares standard errors (and 10 %) away from the
least-squares value is named in a warning."""


@dataclass(frozen=True)
class LogCheck:
    """One log's errors: ``torque_rms`` [N m] (2,) of the inverse dynamics, ``sim_rms`` [rad]
    (2,) of the replay in 0.5 s windows, each for the fitted model, the least-squares model
    (``*_linear``) and the base scenario (``*_base``)."""

    source: str
    role: str
    torque_rms: np.ndarray
    torque_rms_linear: np.ndarray
    torque_rms_base: np.ndarray
    sim_rms: np.ndarray
    sim_rms_linear: np.ndarray
    sim_rms_base: np.ndarray


@dataclass(frozen=True)
class RigidFit:
    """What :func:`fit_rigid` found: the least-squares ``linear`` fit, the refinement ``shot``
    (None without), the final base parameters ``theta`` (9,) and ``stderr`` (9,), the
    consistent ``links``, the base parameters they give (``achieved``, 5), the note of
    :func:`~twolink_gym.identify.baseparams.consistent_links`, the ``identifiable`` link
    parameters and the fitted ``scenario``."""

    linear: BaseFit
    shot: Any | None
    theta: np.ndarray
    stderr: np.ndarray
    links: LinkParams
    achieved: np.ndarray
    links_note: str
    identifiable: dict[str, bool]
    scenario: Scenario


def read_logs(logs: Sequence[RigLog | str | os.PathLike[str]],
              validate: Sequence[RigLog | str | os.PathLike[str]] | None
              ) -> tuple[list[RigLog], list[RigLog], str, str]:
    """(logs to fit, logs to check on, their descriptions); paths are read with
    :func:`~twolink_gym.riglog.read_log` (errors name ``LOG`` / ``--validate``)."""
    rigs = [lg if isinstance(lg, RigLog) else read_log(lg, "LOG") for lg in logs]
    if validate:
        held = [lg if isinstance(lg, RigLog) else read_log(lg, "--validate") for lg in validate]
        return (rigs, held, f"{len(rigs)} whole log(s)",
                f"{len(held)} other log(s) (--validate)")
    fit, held = [], []
    for lg in rigs:
        n = len(lg)
        cut = int(round((1.0 - HOLDOUT_FRACTION) * n))
        fit.append(lg.window(0, cut))
        held.append(lg.window(cut, n))
    return (fit, held, f"the first {100 * (1 - HOLDOUT_FRACTION):g} % of {len(rigs)} log(s)",
            f"the last {100 * HOLDOUT_FRACTION:g} % of each log")


def fit_rigid(logs: Sequence[RigLog], base: Scenario, *, refine: bool = True,
              torque_weight: float = TORQUE_WEIGHT, max_nfev: int = 30) -> RigidFit:
    """Steps 1-3 of :mod:`twolink_gym.identify.rigid` on ``logs``: least squares, the
    refinement (``refine``), consistent link parameters; the fitted scenario keeps ``base``'s
    every other field, with the first log's control period."""
    lin = fit_base(logs, base)
    theta, stderr, shot = lin.theta.copy(), lin.stderr.copy(), None
    if refine:
        fixed = [n for n, ok in zip(BASE_NAMES, lin.identified, strict=True)
                 if not ok and not np.isfinite(lin.stderr[BASE_NAMES.index(n)])]
        shot = refine_base(logs, base, lin, torque_weight=torque_weight, max_nfev=max_nfev,
                           fixed=fixed)
        free = np.array([n not in fixed for n in BASE_NAMES])
        theta[free] = shot.values
        stderr[free] = shot.stderr
    links, achieved, note = links_of_base(theta, base)
    scen = scenario_with_links(base, links, theta[5:7], theta[7:9])
    scen = _with_period(scen, float(np.median(np.diff(logs[0].t))))
    return RigidFit(linear=lin, shot=shot, theta=theta, stderr=stderr, links=links,
                    achieved=achieved, links_note=note,
                    identifiable=identifiability(links, base), scenario=scen)


def _sim_rms(log: RigLog, base: Scenario, theta: np.ndarray | None) -> np.ndarray:
    space = None if theta is None else base_space(theta, base)
    pred = predict(log, base if theta is None else base.replace(payload=0.0),
                   window_s=VALIDATION_WINDOW_S, space=space, match_period=False)
    err = pred - log.q
    ok = np.all(np.isfinite(err), axis=1)
    if not ok.any():
        return np.full(2, np.inf)
    return np.sqrt(np.mean(err[ok] ** 2, axis=0))


def check_logs(logs: Sequence[RigLog], role: str, base: Scenario, fit: RigidFit
               ) -> list[LogCheck]:
    """Each log's errors (:class:`LogCheck`) under the fitted, the least-squares and the base
    model; ``role`` is ``"fit"`` or ``"validation"``."""
    th_base = base_of_scenario(base)
    out = []
    for lg in logs:
        out.append(LogCheck(
            source=str(lg.source), role=role,
            torque_rms=torque_rms(lg, base, fit.theta),
            torque_rms_linear=torque_rms(lg, base, fit.linear.theta),
            torque_rms_base=torque_rms(lg, base, th_base),
            sim_rms=_sim_rms(lg, base, fit.theta),
            sim_rms_linear=(_sim_rms(lg, base, fit.linear.theta) if fit.shot is not None
                            else _sim_rms(lg, base, fit.theta)),
            sim_rms_base=_sim_rms(lg, base, None)))
    return out


def _pooled(checks: Sequence[LogCheck], field: str) -> np.ndarray:
    return np.sqrt(np.mean([np.asarray(getattr(c, field)) ** 2 for c in checks], axis=0))


def rigid_warnings(fit: RigidFit, held: Sequence[LogCheck]) -> list[str]:
    """The warnings of a rigid fit: the least-squares fit's, the consistent-links note, a
    mass matrix that is not positive definite, a refinement that the held-out data do not
    support or that moved far (:data:`WORSE_MARGIN`, :data:`MOVED_SIGMAS`), and a fit that does
    not predict the held-out data better than the base."""
    w = [str(x) for x in fit.linear.warnings]
    if fit.links_note:
        w.append(fit.links_note)
    if not mass_matrix_pd(fit.theta, fit.scenario.arm.L1):
        w.append("the fitted mass matrix is not positive definite at every elbow angle: the "
                 "logs do not determine the inertia; do not trust the values")
    sim_fit, sim_lin = _pooled(held, "sim_rms"), _pooled(held, "sim_rms_linear")
    if fit.shot is not None:
        if np.mean(sim_lin) < (1.0 - WORSE_MARGIN) * np.mean(sim_fit):
            w.append("the least-squares fit alone predicts the held-out angles clearly better "
                     f"than the refinement (RMS {_mrad(sim_lin)} vs {_mrad(sim_fit)} mrad): the "
                     "rig may have effects the model lacks (e.g. Stribeck friction, backlash), "
                     "which the refinement absorbs into the parameters; compare with "
                     "--no-refine")
        moved = []
        for k, name in enumerate(BASE_NAMES):
            a, b, se = fit.linear.theta[k], fit.theta[k], fit.linear.stderr[k]
            if not np.isfinite(se):
                continue
            if abs(b - a) > max(MOVED_SIGMAS * se, 0.1 * abs(a)):
                moved.append(f"{name} {a:.4g} -> {b:.4g} (+- {se:.2g})")
        if moved:
            w.append("the refinement moved " + ", ".join(moved) + " far outside the "
                     "least-squares uncertainty: the rig's angles and torques disagree under "
                     "this model (e.g. friction that is not viscous plus Coulomb, a torque "
                     "offset, or a logged torque that is not the applied one)")
    sim_base = _pooled(held, "sim_rms_base")
    if not np.all(_pooled(held, "sim_rms") < sim_base):
        w.append("the fitted scenario does not predict the held-out angles better than the base "
                 f"on every joint (RMS {_mrad(sim_fit)} vs {_mrad(sim_base)} mrad)")
    return w


def _mrad(v: np.ndarray) -> str:
    return " / ".join(f"{x * 1e3:.3g}" for x in np.asarray(v, dtype=float))


def _check_data(c: LogCheck) -> dict[str, Any]:
    return {"source": c.source, "role": c.role, "torque_rms_n_m": c.torque_rms,
            "torque_rms_linear_n_m": c.torque_rms_linear,
            "torque_rms_base_n_m": c.torque_rms_base, "sim_rms_rad": c.sim_rms,
            "sim_rms_linear_rad": c.sim_rms_linear, "sim_rms_base_rad": c.sim_rms_base}


def _parameters(fit: RigidFit, base: Scenario) -> list[dict[str, Any]]:
    th_base = base_of_scenario(base)
    out = []
    for k, name in enumerate(BASE_NAMES):
        se = float(fit.stderr[k])
        half = R.Z95 * se if math.isfinite(se) else math.inf
        out.append({"name": name, "unit": BASE_UNITS[k], "base": th_base[k],
                    "value": fit.theta[k], "stderr": se,
                    "ci95": [fit.theta[k] - half, fit.theta[k] + half],
                    "linear": {"value": fit.linear.theta[k],
                               "stderr": fit.linear.stderr[k]},
                    "identified": bool(fit.linear.identified[k])})
    return out


def _links(fit: RigidFit, base: Scenario) -> list[dict[str, Any]]:
    from .baseparams import links_of_scenario

    ref = links_of_scenario(base).as_array()
    x = fit.links.as_array()
    return [{"name": n, "unit": u, "value": x[k], "base": ref[k],
             "separately_identifiable": fit.identifiable[n]}
            for k, (n, u) in enumerate(zip(LINK_NAMES, LINK_UNITS, strict=True))]


def identify_rigid(logs: Sequence[RigLog | str | os.PathLike[str]],
                   out: str | os.PathLike[str], base: Scenario, *,
                   validate: Sequence[RigLog | str | os.PathLike[str]] | None = None,
                   refine: bool = True, verdict: bool = True, figures: bool = True,
                   torque_weight: float = TORQUE_WEIGHT,
                   say: Callable[[str], None] | None = None) -> dict[str, Any]:
    """The rigid-arm calibration of ``logs`` on ``base`` into the folder ``out`` (module
    docstring); returns the ``fit.json`` data, with the :class:`RigidFit` under ``"_fit"``
    and the checks under ``"_checks"`` (not written)."""
    tell = say if say is not None else (lambda _msg: None)
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[step] = now - clock
        clock = now

    fit_logs, held_logs, fit_desc, held_desc = read_logs(logs, validate)
    folder = ensure_dir(out, "--out")
    lap("read")
    tell(f"least squares and refinement on {fit_desc} ...")
    fit = fit_rigid(fit_logs, base, refine=refine, torque_weight=torque_weight)
    lap("fit")
    tell(f"checking on {held_desc} ...")
    checks = check_logs(fit_logs, "fit", base, fit) + check_logs(held_logs, "validation",
                                                                    base, fit)
    held = [c for c in checks if c.role == "validation"]
    lap("validation")
    warnings = rigid_warnings(fit, held)
    fitted = fit.scenario.replace(name=FITTED_NAME)
    the_verdict = ranking_table = verdict_table = None
    if verdict:
        tell("the verdict and the ranking on the fitted rig ...")
        from ..verdict import paper_verdict, rank_controllers, ranking_markdown, verdict_markdown

        the_verdict = paper_verdict(fitted)
        ranking_table = ranking_markdown(rank_controllers(fitted))
        verdict_table = verdict_markdown(the_verdict)
        lap("verdict")
    files = {"scenario": folder / "scenario.toml", "fit_json": folder / "fit.json",
             "report": folder / "report.md"}
    if figures:
        files["validation"] = folder / "validation.png"
    loaded = write_scenario(files["scenario"], fitted, base)
    if figures:
        lg = held_logs[0]
        q_fit = predict(lg, base.replace(payload=0.0), window_s=VALIDATION_WINDOW_S,
                        space=base_space(fit.theta, base), match_period=False)
        q_base = predict(lg, base, window_s=VALIDATION_WINDOW_S, match_period=False)
        R.validation_figure(files["validation"], lg.t, lg.q, q_fit, q_base, base.name)
        lap("figures")
    seconds["total"] = sum(seconds.values())
    shot = fit.shot
    data: dict[str, Any] = {
        "model": "rigid",
        "logs": [{"source": str(lg.source), "samples": len(lg), "dt_s": lg.dt,
                  "duration_s": float(lg.t[-1] - lg.t[0]), "notes": list(lg.notes)}
                 for lg in fit_logs],
        "base_scenario": base.name,
        "fit_window": {"description": fit_desc},
        "base_parameters": _parameters(fit, base),
        "links": _links(fit, base),
        "links_note": fit.links_note,
        "linear": {"condition_number": fit.linear.condition_number,
                   "residual_rms_n_m_per_log": fit.linear.residual_rms,
                   "cutoff_hz_per_log": fit.linear.cutoff_hz,
                   "excluded": dict(fit.linear.excluded),
                   "stderr_note": "block jackknife over 10 stretches of the stacked logs"},
        "refinement": None if shot is None else {
            "criterion": "angle error of 0.5 s windows over its RMS at the least-squares fit "
                         "+ torque_weight x weighted torque residual over its RMS there",
            "torque_weight": torque_weight,
            "cost_before_rad": shot.cost_before, "cost_after_rad": shot.cost_after,
            "per_log_before_rad": shot.per_log_before, "per_log_after_rad": shot.per_log_after,
            "windows": len(shot.windows),
            "excluded_windows": [{"start_s": a, "stop_s": b, "reason": why}
                                 for a, b, why in shot.excluded],
            "nfev": shot.nfev, "njev": shot.njev, "seconds": shot.seconds,
            "message": shot.message},
        "per_log": [_check_data(c) for c in checks],
        "validation": {"description": held_desc, "window_s": VALIDATION_WINDOW_S,
                       "rms_fitted_rad": _pooled(held, "sim_rms"),
                       "rms_base_rad": _pooled(held, "sim_rms_base"),
                       "rms_linear_fit_rad": _pooled(held, "sim_rms_linear"),
                       "torque_rms_fitted_n_m": _pooled(held, "torque_rms"),
                       "torque_rms_base_n_m": _pooled(held, "torque_rms_base"),
                       "improved": bool(np.all(_pooled(held, "sim_rms")
                                               < _pooled(held, "sim_rms_base")))},
        "warnings": warnings,
        "verdict": None if the_verdict is None else {
            **the_verdict.to_dict(), "lines": verdict_lines(the_verdict),
            "table": verdict_table},
        "ranking_table": ranking_table,
        "files": {k: p.name for k, p in files.items()},
        "versions": package_versions("twolink-gym", "numpy", "scipy", "numba"),
        "seconds": seconds["total"],
        "seconds_by_step": seconds,
    }
    R.write_json(files["fit_json"], data)
    atomic_write_text(files["report"], R.render_rigid_report(data), name="--out")
    data["_fit"], data["_checks"], data["_scenario"] = fit, checks, loaded
    data["_files"], data["_verdict"] = files, the_verdict
    return data

