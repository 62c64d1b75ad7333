"""``twolink identify --model rigid`` (the default): the steps of :func:`identify_rigid`.

1. :func:`read_logs` -- the stretches to fit and to check on: every segment of every log
   (:meth:`~twolink_gym.riglog.RigLog.segments`, each its own stretch: no derivative or window
   spans two), held out by ``--validate``, else by the last 20 % of each segment;
2. :func:`fit_rigid` -- the base parameters by least squares, refined by the output error
   (:mod:`twolink_gym.identify.rigid`), and the consistent link parameters;
3. :func:`check_logs` -- each log's torque and simulation error, fitted and base;
4. :func:`rigid_warnings` -- what the user should read;
5. the verdict on the fitted rig and the files (``scenario.toml``, ``fit.json``,
   ``report.md``, ``validation.png``). The fitted scenario's ``[model]`` is the fitted arm,
   so the controllers of every command (and the exported C) assume the calibrated arm.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..errors import InputError
from ..files import atomic_write_text, ensure_dir, package_versions
from ..riglog import RigLog
from ..scenarios import Scenario
from ..verdict import (
    Run,
    Verdict,
    paper_verdict,
    rank_controllers,
    ranking_markdown,
    verdict_markdown,
)
from . import report as R
from .baseparams import (
    BASE_NAMES,
    BASE_UNITS,
    LINK_NAMES,
    LINK_UNITS,
    LinkParams,
    base_of_scenario,
    identifiability,
    links_of_scenario,
    mass_matrix_pd,
    scenario_with_links,
)
from .outputs import FITTED_NAME, estimate, mrad, verdict_lines, write_scenario
from .refine import predict
from .rigid import (
    TORQUE_WEIGHT,
    BaseFit,
    base_space,
    fit_base,
    links_of_base,
    min_rows,
    refine_base,
    torque_rms,
)
from .timebase import scenario_at_log_period

__all__ = ["identify_rigid", "read_logs", "fit_rigid", "check_logs", "rigid_warnings",
           "RigidFit", "RigidRun", "LogCheck", "Stretch", "HOLDOUT_FRACTION", "LACKS",
           "model_mismatch",
           "VALIDATION_WINDOW_S", "WORSE_MARGIN", "MOVED_SIGMAS"]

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
    """One stretch's errors: ``torque_rms`` [N m] (2,) of the inverse dynamics, ``sim_rms``
    [rad] (2,) of the replay in 0.5 s windows, each for the fitted model, the least-squares
    model (``*_linear``) and the base scenario (``*_base``); ``source`` the stretch's label,
    ``role`` ``"fit"`` or ``"validation"``, ``rows`` its length."""

    source: str
    role: str
    rows: int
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


@dataclass(frozen=True)
class Stretch:
    """One segment of one log, or a part of it: ``log`` (a uniform RigLog), its ``label``
    (the source, with the segment's number when the log has several) and ``role``
    (``"fit"`` or ``"validation"``)."""

    log: RigLog
    label: str
    role: str


def _segments(lg: RigLog) -> list[tuple[str, RigLog]]:
    parts = lg.segments()
    if len(parts) == 1:
        return [(str(lg.source), parts[0])]
    return [(f"{lg.source} [segment {k + 1}/{len(parts)}]", p) for k, p in enumerate(parts)]


def read_logs(logs: Sequence[RigLog], validate: Sequence[RigLog] | None
              ) -> tuple[list[Stretch], list[Stretch], str, str]:
    """(stretches to fit, stretches to check on, their descriptions): every segment of every
    log; with ``validate``, the logs whole and every segment of ``validate`` to check on, else
    the first 80 % of each segment to fit and its last :data:`HOLDOUT_FRACTION` to check on."""
    pieces = [p for lg in logs for p in _segments(lg)]
    n_logs = f"{len(logs)} log(s)" + (f", {len(pieces)} segments" if len(pieces) > len(logs)
                                      else "")
    if validate:
        held = [Stretch(p, label, "validation") for lg in validate for label, p in _segments(lg)]
        return ([Stretch(p, label, "fit") for label, p in pieces], held,
                f"{n_logs}, whole", f"{len(validate)} other log(s) (--validate)")
    fit, held = [], []
    for label, p in pieces:
        n = len(p)
        cut = int(round((1.0 - HOLDOUT_FRACTION) * n))
        fit.append(Stretch(p.window(0, cut), label, "fit"))
        held.append(Stretch(p.window(cut, n), label, "validation"))
    return (fit, held, f"the first {100 * (1 - HOLDOUT_FRACTION):g} % of every segment of "
            f"{n_logs}", f"the last {100 * HOLDOUT_FRACTION:g} % of each")


def fit_rigid(logs: Sequence[RigLog], base: Scenario, *, refine: bool = True,
              torque_weight: float = TORQUE_WEIGHT, max_nfev: int = 30) -> RigidFit:
    """Steps 1-3 of :mod:`twolink_gym.identify.rigid` on ``logs`` (each a uniform stretch):
    least squares, the refinement (``refine``), consistent link parameters; the fitted
    scenario keeps ``base``'s every other field, at the first log's control period."""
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
    scen = scenario_with_links(scenario_at_log_period(base, logs[0]), links, theta[5:7],
                               theta[7:9])
    return RigidFit(linear=lin, shot=shot, theta=theta, stderr=stderr, links=links,
                    achieved=achieved, links_note=note,
                    identifiable=identifiability(links, base), scenario=scen)


def _sim_rms(log: RigLog, base: Scenario, theta: np.ndarray | None) -> np.ndarray:
    """RMS angle error per joint [rad] of ``log`` replayed in 0.5 s windows, under the base
    parameters ``theta`` (None: ``base`` itself); NaN for a log shorter than one window."""
    if len(log) * log.dt < VALIDATION_WINDOW_S:
        return np.full(2, np.nan)
    space = None if theta is None else base_space(theta, base)
    pred = predict(log, base if theta is None else base.replace(payload=0.0),
                   window_s=VALIDATION_WINDOW_S, space=space, match_period=False)
    err = pred - log.q
    ok = np.all(np.isfinite(err), axis=1)
    if not ok.any():
        return np.full(2, np.inf)
    return np.sqrt(np.mean(err[ok] ** 2, axis=0))


def _torque_rms(log: RigLog, base: Scenario, theta: np.ndarray) -> np.ndarray:
    if len(log) < min_rows(log.dt):
        return np.full(2, np.nan)
    return torque_rms(log, base, theta)


def check_logs(stretches: Sequence[Stretch], base: Scenario, fit: RigidFit) -> list[LogCheck]:
    """Each stretch's errors (:class:`LogCheck`) under the fitted, the least-squares and the
    base model (NaN where a stretch is too short to check)."""
    th_base = base_of_scenario(base)
    out = []
    for st in stretches:
        lg = st.log
        out.append(LogCheck(
            source=st.label, role=st.role, rows=len(lg),
            torque_rms=_torque_rms(lg, base, fit.theta),
            torque_rms_linear=_torque_rms(lg, base, fit.linear.theta),
            torque_rms_base=_torque_rms(lg, base, th_base),
            sim_rms=_sim_rms(lg, base, fit.theta),
            sim_rms_linear=(_sim_rms(lg, base, fit.linear.theta) if fit.shot is not None
                            else _sim_rms(lg, base, fit.theta)),
            sim_rms_base=_sim_rms(lg, base, None)))
    return out


def _pooled(checks: Sequence[LogCheck], field: str) -> np.ndarray:
    """The RMS over the checks' rows of ``field`` (each check weighted by its rows; NaN
    entries left out)."""
    vals = np.array([np.asarray(getattr(c, field), dtype=float) for c in checks])
    w = np.array([c.rows for c in checks], dtype=float)[:, None] * np.isfinite(vals)
    if not np.any(w > 0):
        return np.full(2, np.nan)
    return np.sqrt(np.nansum(w * np.nan_to_num(vals) ** 2, axis=0) / np.sum(w, axis=0))


LACKS = "the rig may have effects the model lacks (e.g. Stribeck friction, backlash, a torque "\
    "offset, a logged torque that is not the applied one)"
"""The start of the warning that the logs disagree under the model (:func:`model_mismatch`)."""


def model_mismatch(fit: RigidFit, held: Sequence[LogCheck]) -> list[str]:
    """The signs, in the logs, that the rig is not the model: the refinement moved a base
    parameter more than :data:`MOVED_SIGMAS` least-squares standard errors and 10 % from the
    least squares (the angles and the torques then want different arms; on a rig the model
    describes, the least squares' bias from the noise of the differentiated angles stays inside
    that), or the least squares predicts the held-out angles better than the refinement by
    :data:`WORSE_MARGIN`. Empty without a refinement."""
    if fit.shot is None:
        return []
    out = []
    moved = []
    for k, name in enumerate(BASE_NAMES):
        a, b, se = fit.linear.theta[k], fit.theta[k], fit.linear.stderr[k]
        if np.isfinite(se) and abs(b - a) > max(MOVED_SIGMAS * se, 0.1 * abs(a)):
            moved.append(f"{name} {a:.4g} -> {b:.4g} (+- {se:.2g})")
    if moved:
        out.append("the refinement moved " + ", ".join(moved) + " far outside the "
                   "least-squares uncertainty")
    sim_fit, sim_lin = _pooled(held, "sim_rms"), _pooled(held, "sim_rms_linear")
    if np.mean(sim_lin) < (1.0 - WORSE_MARGIN) * np.mean(sim_fit):
        out.append("the least-squares fit alone predicts the held-out angles clearly better "
                   f"than the refinement (RMS {mrad(sim_lin)} vs {mrad(sim_fit)} mrad)")
    return out


def rigid_warnings(fit: RigidFit, held: Sequence[LogCheck]) -> list[str]:
    """The warnings of a rigid fit: the least-squares fit's, the consistent-links note, a
    mass matrix that is not positive definite, effects the model lacks
    (:func:`model_mismatch`), and a fit that does not predict the held-out data better than the
    base."""
    w = [str(x) for x in fit.linear.warnings]
    if fit.links_note:
        w.append(fit.links_note)
    if not mass_matrix_pd(fit.theta, fit.scenario.arm.L1):
        w.append("the fitted mass matrix is not positive definite at every elbow angle: the "
                 "logs do not determine the inertia; do not trust the values")
    sim_fit = _pooled(held, "sim_rms")
    lacks = model_mismatch(fit, held)
    if lacks:
        w.append(LACKS + ": " + "; ".join(lacks) + ". The refined values predict the rig's "
                 "angles best (use them to simulate it); the least squares' values are in "
                 "fit.json (--no-refine writes them)")
    sim_base = _pooled(held, "sim_rms_base")
    if not np.all(sim_fit < sim_base):
        w.append("the fitted scenario does not predict the held-out angles better than the base "
                 f"on every joint (RMS {mrad(sim_fit)} vs {mrad(sim_base)} mrad)")
    return w


def _check_data(c: LogCheck) -> dict[str, Any]:
    return {"source": c.source, "role": c.role, "rows": c.rows,
            "torque_rms_n_m": c.torque_rms, "torque_rms_linear_n_m": c.torque_rms_linear,
            "torque_rms_base_n_m": c.torque_rms_base, "sim_rms_rad": c.sim_rms,
            "sim_rms_linear_rad": c.sim_rms_linear, "sim_rms_base_rad": c.sim_rms_base}


def _parameters(fit: RigidFit, base: Scenario) -> list[dict[str, Any]]:
    th_base = base_of_scenario(base)
    return [{"name": name, "unit": BASE_UNITS[k], "base": th_base[k],
             **estimate(float(fit.theta[k]), float(fit.stderr[k])),
             "linear": {"value": fit.linear.theta[k], "stderr": fit.linear.stderr[k]},
             "identified": bool(fit.linear.identified[k])}
            for k, name in enumerate(BASE_NAMES)]


def _links(fit: RigidFit, base: Scenario) -> list[dict[str, Any]]:
    ref = links_of_scenario(base).as_array()
    x = fit.links.as_array()
    return [{"name": n, "unit": u, "value": x[k], "base": ref[k],
             "separately_identifiable": fit.identifiable[n]}
            for k, (n, u) in enumerate(zip(LINK_NAMES, LINK_UNITS, strict=True))]


def _usable(stretches: list[Stretch]) -> tuple[list[Stretch], list[str]]:
    """The stretches long enough to fit (:func:`~twolink_gym.identify.rigid.min_rows`), and a
    note per stretch left out."""
    keep, notes = [], []
    for st in stretches:
        need = min_rows(st.log.dt)
        if len(st.log) >= need:
            keep.append(st)
        else:
            notes.append(f"{st.label}: {len(st.log)} rows to fit, fewer than the {need} the "
                         "filter and a 0.5 s window need; left out of the fit")
    if not keep:
        raise InputError("LOG: no segment is long enough to fit (" + "; ".join(notes) + ")")
    return keep, notes


@dataclass(frozen=True)
class RigidRun:
    """What :func:`identify_rigid` did: the ``fit``, the per-stretch ``checks``, the scenario
    as written and read back (``loaded``), the ``verdict`` and ``ranking`` (None without),
    the ``files`` written and the ``data`` of ``fit.json``."""

    fit: RigidFit
    checks: list[LogCheck]
    loaded: Scenario
    verdict: Verdict | None
    ranking: list[Run] | None
    files: dict[str, Path]
    data: dict[str, Any]


def _log_data(lg: RigLog) -> dict[str, Any]:
    cond = lg.conditioning
    return {"source": str(lg.source), "samples": len(lg), "dt_s": lg.dt,
            "duration_s": float(lg.t[-1] - lg.t[0]), "segments": len(lg.segments()),
            "notes": list(lg.notes), "conditioning": cond,
            "conditioning_lines": [] if cond is None else cond.lines()}


def identify_rigid(logs: Sequence[RigLog], out: str | os.PathLike[str], base: Scenario, *,
                   validate: Sequence[RigLog] | None = None, refine: bool = True,
                   verdict: bool = True, figures: bool = True,
                   torque_weight: float = TORQUE_WEIGHT,
                   say: Callable[[str], None] | None = None) -> RigidRun:
    """The rigid-arm calibration of ``logs`` on ``base`` (at the logs' control period) into
    the folder ``out`` (module docstring)."""
    tell = say if say is not None else (lambda _msg: None)
    seconds: dict[str, float] = {}
    clock = time.perf_counter()

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[step] = now - clock
        clock = now

    fit_st, held_st, fit_desc, held_desc = read_logs(logs, validate)
    fit_st, left_out = _usable(fit_st)
    folder = ensure_dir(out, "--out")
    lap("read")
    tell(f"least squares and refinement on {fit_desc} ...")
    fit = fit_rigid([st.log for st in fit_st], base, refine=refine,
                    torque_weight=torque_weight)
    lap("fit")
    tell(f"checking on {held_desc} ...")
    checks = check_logs(fit_st, base, fit) + check_logs(held_st, base, fit)
    held = [c for c in checks if c.role == "validation"]
    lap("validation")
    warnings = left_out + rigid_warnings(fit, held)
    # the controllers of every command run on it assume the fitted arm ([model])
    fitted = fit.scenario.replace(name=FITTED_NAME, model=fit.scenario.arm)
    the_verdict = ranking = ranking_table = verdict_table = None
    if verdict:
        tell("the verdict and the ranking on the fitted rig ...")
        the_verdict = paper_verdict(fitted)
        ranking = rank_controllers(fitted)
        ranking_table = ranking_markdown(ranking)
        verdict_table = verdict_markdown(the_verdict)
        lap("verdict")
    files = {"scenario": folder / "scenario.toml", "fit_json": folder / "fit.json",
             "report": folder / "report.md"}
    if figures:
        files["validation"] = folder / "validation.png"
    loaded = write_scenario(files["scenario"], fitted, base)
    if figures:
        lg = max((st.log for st in held_st), key=len)
        q_fit = predict(lg, base.replace(payload=0.0), window_s=VALIDATION_WINDOW_S,
                        space=base_space(fit.theta, base), match_period=False)
        q_base = predict(lg, base, window_s=VALIDATION_WINDOW_S, match_period=False)
        R.validation_figure(files["validation"], lg.t, lg.q, q_fit, q_base, base.name)
        lap("figures")
    seconds["total"] = sum(seconds.values())
    shot = fit.shot
    data: dict[str, Any] = {
        "model": "rigid",
        "logs": [_log_data(lg) for lg in logs],
        "control_period_us": fitted.timing.control_period_us,
        "base_scenario": base.name,
        "fit_window": {"description": fit_desc, "stretches": len(fit_st)},
        "base_parameters": _parameters(fit, base),
        "links": _links(fit, base),
        "links_note": fit.links_note,
        "linear": {"condition_number": fit.linear.condition_number,
                   "residual_rms_n_m_per_stretch": fit.linear.residual_rms,
                   "cutoff_hz_per_stretch": fit.linear.cutoff_hz,
                   "excluded": dict(fit.linear.excluded),
                   "stderr_note": "block jackknife over 10 stretches of the stacked logs"},
        "refinement": None if shot is None else {
            "criterion": "angle error of 0.5 s windows over its RMS at the least-squares fit "
                         "+ torque_weight x weighted torque residual over its RMS there",
            "torque_weight": torque_weight,
            "cost_before_rad": shot.cost_before, "cost_after_rad": shot.cost_after,
            "per_stretch_before_rad": shot.per_log_before,
            "per_stretch_after_rad": shot.per_log_after,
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
    return RigidRun(fit=fit, checks=checks, loaded=loaded, verdict=the_verdict,
                    ranking=ranking, files=files, data=data)
