"""``twolink identify --model point-mass``: the steps of :func:`identify_point_mass`.

The base scenario's arm is kept as it is (point masses at the link ends, known masses); rotor
inertia, viscous and Coulomb friction per joint and the tip payload are fitted to one log:

1. :func:`split_log` -- the part to fit and the part to check on (``--validate``, else the
   last 20 % of the log);
2. :func:`fit_point_mass` -- the linear least squares (:func:`~twolink_gym.identify.fit.
   fit_linear`), refined by simulation (:func:`~twolink_gym.identify.refine.refine`);
3. :func:`check_point_mass` -- the held-out angles predicted by the fitted, the base and the
   least-squares scenario;
4. :func:`point_mass_warnings` -- what the user should read;
5. :func:`parameter_table` and :func:`point_mass_data` -- ``fit.json``'s content; the files are
   written by :func:`identify_point_mass`.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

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
from .fit import TYPICAL, LinearFit, fit_linear, linear_torque
from .outputs import FITTED_NAME, estimate, mrad, verdict_lines, write_scenario
from .refine import Refinement, predict, refine, scenario_params
from .timebase import segment_notes

__all__ = ["identify_point_mass", "split_log", "fit_point_mass", "check_point_mass",
           "point_mass_warnings", "parameter_table", "refinement_moved", "PointMassFit",
           "PointMassCheck", "PointMassRun", "HOLDOUT_FRACTION", "VALIDATION_WINDOW_S",
           "MOVED_FRACTION"]

HOLDOUT_FRACTION = 0.2
"""The share of the log (its end) kept out of the fit and predicted for validation."""

VALIDATION_WINDOW_S = 0.5
"""The held-out log is replayed in windows this long [s], each from the measured state: the
arm is open-loop unstable about the upright, so one replay of the whole part would measure how
fast it falls, not the model."""

MOVED_FRACTION = 0.25
"""A refined parameter this far from the linear fit (relative, with a floor of a tenth of the
parameter's typical size, ``fit.TYPICAL``) is named in a warning (:func:`refinement_moved`)."""


@dataclass(frozen=True)
class PointMassFit:
    """:func:`fit_point_mass`'s result: the ``linear`` fit, the ``refinement`` (None without)
    and the ``fitted`` scenario (named :data:`~twolink_gym.identify.outputs.FITTED_NAME`)."""

    linear: LinearFit
    refinement: Refinement | None
    fitted: Scenario


@dataclass(frozen=True)
class PointMassCheck:
    """:func:`check_point_mass`'s result: the held-out angles predicted by the fitted and the
    base scenario (n, 2) [rad], and the RMS error per joint [rad] of those and of the
    least-squares scenario (``rms_linear``, None without a refinement)."""

    q_fitted: np.ndarray
    q_base: np.ndarray
    rms_fitted: np.ndarray
    rms_base: np.ndarray
    rms_linear: np.ndarray | None


@dataclass(frozen=True)
class PointMassRun:
    """What :func:`identify_point_mass` did: the fit, the check, the scenario as written and
    read back (``loaded``), the parameter ``names``, ``values``, ``stderr``, ``identified``,
    ``base_values``, the ``warnings``, the ``verdict`` and ``ranking``, the ``files``, the
    ``data`` of ``fit.json``, the held-out span and description, and the wall time per step."""

    fit: PointMassFit
    check: PointMassCheck
    loaded: Scenario
    base: Scenario
    source: str
    names: tuple[str, ...]
    values: np.ndarray
    stderr: np.ndarray
    identified: np.ndarray
    base_values: np.ndarray
    warnings: tuple[str, ...]
    verdict: Verdict | None
    ranking: list[Run] | None
    ranking_table: str | None
    files: dict[str, Path]
    data: dict[str, Any]
    held_out: tuple[float, float]
    held_out_source: str
    seconds: dict[str, float]


def split_log(log: RigLog, validate: RigLog | None) -> tuple[RigLog, RigLog, str, str]:
    """(fit part, held-out part, their descriptions): ``validate`` whole beside ``log`` whole,
    else the first 80 % of ``log`` and its last :data:`HOLDOUT_FRACTION`."""
    t0, t1 = float(log.t[0]), float(log.t[-1])
    if validate is not None:
        return (log, validate, f"the whole log ({t1 - t0:.3g} s)",
                f"the second log {validate.source} ({validate.t[-1] - validate.t[0]:.3g} s)")
    n = len(log)
    cut = int(round((1.0 - HOLDOUT_FRACTION) * n))
    tc = float(log.t[cut])
    return (log.window(0, cut), log.window(cut, n), f"t = {t0:.3g} to {tc:.3g} s of the log",
            f"the last {100 * HOLDOUT_FRACTION:g} % of the log (t = {tc:.3g} to {t1:.3g} s)")


def fit_point_mass(log: RigLog, base: Scenario, *, refine_fit: bool = True) -> PointMassFit:
    """The least squares on ``log`` and (``refine_fit``) its refinement by simulation."""
    lin = fit_linear(log, base)
    ref = refine(log, base, lin) if refine_fit else None
    fitted = (lin.scenario(base) if ref is None else ref.scenario(base)).replace(
        name=FITTED_NAME)
    return PointMassFit(linear=lin, refinement=ref, fitted=fitted)


def _rms(pred: np.ndarray, q: np.ndarray) -> np.ndarray:
    err = np.asarray(pred, dtype=float) - q
    ok = np.all(np.isfinite(err), axis=1)
    if not np.any(ok):
        return np.full(2, np.inf)
    return np.sqrt(np.mean(err[ok] ** 2, axis=0))


def check_point_mass(held: RigLog, base: Scenario, fit: PointMassFit) -> PointMassCheck:
    """Replay ``held`` in :data:`VALIDATION_WINDOW_S` windows under the fitted, the base and
    (with a refinement) the least-squares scenario."""
    q_fit = np.asarray(predict(held, fit.fitted, window_s=VALIDATION_WINDOW_S), dtype=float)
    q_base = np.asarray(predict(held, base, window_s=VALIDATION_WINDOW_S), dtype=float)
    rms_lin = None
    if fit.refinement is not None:
        rms_lin = _rms(predict(held, fit.linear.scenario(base), window_s=VALIDATION_WINDOW_S),
                       held.q)
    return PointMassCheck(q_fitted=q_fit, q_base=q_base, rms_fitted=_rms(q_fit, held.q),
                          rms_base=_rms(q_base, held.q), rms_linear=rms_lin)


def refinement_moved(lin: LinearFit, ref: Refinement | None) -> list[str]:
    """The identified parameters whose refined value differs from the linear fit's by more than
    :data:`MOVED_FRACTION` (``name linear -> refined``): a sign that the rig is not the
    simulator's model, so that fitting its predictions and fitting its torques disagree."""
    if ref is None:
        return []
    out = []
    for k, name in enumerate(lin.names):
        if not lin.identified[k] or name not in ref.names:
            continue
        a, b = float(lin.theta[k]), float(ref.theta[list(ref.names).index(name)])
        if abs(b - a) > MOVED_FRACTION * max(abs(a), 0.1 * TYPICAL[k]):
            out.append(f"{name} {a:.4g} -> {b:.4g}")
    return out


def point_mass_warnings(log: RigLog, fit: PointMassFit, check: PointMassCheck) -> list[str]:
    """The warnings of a point-mass fit: the log's segments, the linear fit's, a refinement
    that predicts worse than the least squares or moved far from it, a fit that does not
    predict the held-out data better than the base."""
    lin, ref = fit.linear, fit.refinement
    warnings = segment_notes(log) + [str(w) for w in lin.warnings]
    rms_lin, rms_fit, rms_base = check.rms_linear, check.rms_fitted, check.rms_base
    if rms_lin is not None and np.mean(rms_lin) < np.mean(rms_fit):
        warnings.append("the linear fit alone predicts the held-out data better than the "
                        f"refinement (RMS {mrad(rms_lin)} vs {mrad(rms_fit)} mrad): the "
                        "rig may have effects the model lacks (e.g. Stribeck friction), which "
                        "the refinement absorbs into the parameters; compare with --no-refine")
    moved = refinement_moved(lin, ref)
    if moved:
        warnings.append("the refinement moved " + ", ".join(moved) + " more than "
                        f"{MOVED_FRACTION:.0%} away from the linear fit: the rig's friction or "
                        "inertia likely does not follow the simulator's law (e.g. a Stribeck "
                        "breakaway peak). The refined values predict the rig's angles best (use "
                        "them to simulate it); the linear ones, which leave slow motion out, are "
                        "closer to the physical values on such a rig (fit.json holds both; "
                        "--no-refine writes them)")
    if not np.all(rms_fit < rms_base):
        warnings.append("the fitted scenario does not predict the held-out data better than the "
                        f"base on every joint (RMS {mrad(rms_fit)} vs {mrad(rms_base)} mrad)")
    return warnings


def _quoted_stderr(lin: LinearFit) -> np.ndarray:
    """The linear fit's standard errors to quote: the block jackknife's where it has one (it
    accounts for the filter's correlation of the residuals), else the white-residual one."""
    blocks = np.asarray(lin.stderr_blocks, dtype=float).reshape(-1)
    white = np.asarray(lin.stderr, dtype=float).reshape(-1)
    return np.where(np.isfinite(blocks), blocks, white)


def parameter_table(fit: PointMassFit, loaded: Scenario, base: Scenario
                    ) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray, np.ndarray,
                               np.ndarray]:
    """``fit.json``'s parameter entries and (values, stderr, identified, base values) in
    :data:`~twolink_gym.identify.regressor.PARAM_NAMES` order: a refined parameter is
    identified when its standard error is below half its typical size."""
    lin, ref = fit.linear, fit.refinement
    names = tuple(str(n) for n in lin.names)
    got, ref_base = scenario_params(loaded), scenario_params(base)
    values = np.array([got[n] for n in names])
    base_values = np.array([ref_base[n] for n in names])
    lin_identified = np.asarray(lin.identified, dtype=bool).reshape(-1)
    identified = lin_identified.copy()
    lin_se = _quoted_stderr(lin)
    stderr = lin_se.copy()
    params = []
    for i, n in enumerate(names):
        entry: dict[str, Any] = {
            "name": n, "unit": R.param_unit(n), "base": base_values[i], "value": values[i],
            "identified_linear": bool(lin_identified[i]),
            "linear": {**estimate(float(lin.theta[i]), lin_se[i]),
                       "stderr_white": float(lin.stderr[i])},
            "refined": None}
        if ref is not None and n in ref.names:
            k = list(ref.names).index(n)
            entry["refined"] = estimate(float(ref.theta[k]), float(ref.stderr[k]))
            stderr[i] = float(ref.stderr[k])
            identified[i] = bool(np.isfinite(stderr[i]) and stderr[i] < 0.5 * TYPICAL[i])
        entry["identified"] = bool(identified[i])
        params.append(entry)
    return params, values, stderr, identified, base_values


def _run_data(r: Run) -> dict[str, Any]:
    return {"controller": r.controller, "label": r.label, "rms_error_rad": r.rms_error,
            "tv_rate_n_m_per_s": r.tv_rate, "saturation_fraction": r.saturation,
            "kept": r.kept, "lost": r.lost}


def identify_point_mass(rig: RigLog, out: str | os.PathLike[str], base: Scenario, *,
                        validate: RigLog | None = None, refine_fit: bool = True,
                        verdict: bool = True, figures: bool = True,
                        say: Callable[[str], None] | None = None) -> PointMassRun:
    """The point-mass calibration of ``rig`` on ``base`` (already at the log's control period)
    into the folder ``out`` (module docstring)."""
    tell = say if say is not None else (lambda _msg: None)
    clock = time.perf_counter()
    seconds: dict[str, float] = {}

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[step] = now - clock
        clock = now

    folder = ensure_dir(out, "--out")
    fit_part, held, fit_desc, held_desc = split_log(rig, validate)
    lap("read")
    tell(f"linear fit and refinement on {fit_desc} ...")
    fit = fit_point_mass(fit_part, base, refine_fit=refine_fit)
    lap("fit")
    tell(f"predicting {held_desc} ...")
    check = check_point_mass(held, base, fit)
    lap("validation")
    warnings = point_mass_warnings(rig, fit, check)

    the_verdict: Verdict | None = None
    ranking: list[Run] | None = None
    ranking_table = verdict_table = None
    if verdict:
        tell("the verdict and the ranking on the fitted rig ...")
        the_verdict = paper_verdict(fit.fitted)
        ranking = rank_controllers(fit.fitted)
        ranking_table = ranking_markdown(ranking)
        verdict_table = verdict_markdown(the_verdict)
        lap("verdict")

    files = {"scenario": folder / "scenario.toml", "fit_json": folder / "fit.json",
             "report": folder / "report.md"}
    if figures:
        files["torque_fit"] = folder / "torque_fit.png"
        files["validation"] = folder / "validation.png"
    loaded = write_scenario(files["scenario"], fit.fitted, base)
    params, values, stderr, identified, base_values = parameter_table(fit, loaded, base)
    if figures:
        tell("figures ...")
        tau_f, tau_fit = linear_torque(fit.linear, fit_part, base)
        R.torque_figure(files["torque_fit"], fit_part.t, tau_f, tau_fit,
                        np.asarray(fit.linear.mask, dtype=bool))
        R.validation_figure(files["validation"], held.t, held.q, check.q_fitted, check.q_base,
                            base.name)
        lap("figures")
    seconds["total"] = sum(seconds.values())
    lin, ref = fit.linear, fit.refinement
    data = {
        "model": "point-mass",
        "log": {"source": rig.source, "samples": len(rig.t), "duration_s": rig.t[-1] - rig.t[0],
                "dt_s": rig.dt, "notes": list(rig.notes),
                "control_period_us": base.timing.control_period_us,
                "conditioning": rig.conditioning,
                "conditioning_lines": [] if rig.conditioning is None else
                rig.conditioning.lines()},
        "base_scenario": base.name,
        "fit_window": {"description": fit_desc, "start_s": fit_part.t[0],
                       "stop_s": fit_part.t[-1]},
        "parameters": params,
        "linear": {"condition_number": lin.condition_number,
                   "residual_rms_n_m": lin.residual_rms, "cutoff_hz": lin.cutoff_hz,
                   "speed_threshold_rad_per_s": lin.speed_threshold, "latency_s": lin.latency,
                   "samples_used": int(np.count_nonzero(lin.mask)),
                   "samples_total": int(np.size(lin.mask)),
                   "excluded": dict(lin.excluded),
                   "stderr_note": "stderr: block jackknife over 10 time blocks where it "
                                  "exists (stderr_white: the white-residual one, optimistic)"},
        "refinement": None if ref is None else {
            "params": list(ref.names), "fixed": ref.fixed,
            "cost_before_rad": ref.cost_before, "cost_after_rad": ref.cost_after,
            "windows": len(ref.windows), "window_times_s": ref.windows,
            "excluded_windows": [{"start_s": a, "stop_s": b, "reason": why}
                                 for a, b, why in ref.excluded],
            "nfev": ref.nfev, "njev": ref.njev, "seconds": ref.seconds,
            "message": ref.message},
        "validation": {"description": held_desc, "window_s": VALIDATION_WINDOW_S,
                       "start_s": held.t[0], "stop_s": held.t[-1],
                       "rms_fitted_rad": check.rms_fitted, "rms_base_rad": check.rms_base,
                       "rms_linear_fit_rad": check.rms_linear,
                       "improved": bool(np.all(check.rms_fitted < check.rms_base))},
        "warnings": warnings,
        "verdict": None if the_verdict is None else {
            **the_verdict.to_dict(), "lines": verdict_lines(the_verdict),
            "table": verdict_table},
        "ranking": None if ranking is None else [_run_data(r) for r in ranking],
        "ranking_table": ranking_table,
        "files": {k: p.name for k, p in files.items()},
        "versions": package_versions("twolink-gym", "numpy", "scipy", "numba"),
        "seconds": seconds["total"],
        "seconds_by_step": seconds,
    }
    R.write_json(files["fit_json"], data)
    atomic_write_text(files["report"], R.render_report(data), name="--out")
    return PointMassRun(
        fit=fit, check=check, loaded=loaded, base=base, source=str(rig.source),
        names=tuple(str(n) for n in lin.names), values=values, stderr=stderr,
        identified=identified, base_values=base_values, warnings=tuple(warnings),
        verdict=the_verdict, ranking=ranking, ranking_table=ranking_table, files=files,
        data=data, held_out=(float(held.t[0]), float(held.t[-1])), held_out_source=held_desc,
        seconds=seconds)
