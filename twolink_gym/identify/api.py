"""Calibrate the simulator to a rig from a logged run: :func:`identify`.

The steps (docs/identify.md): read the log (:func:`twolink_gym.riglog.read_log`), hold out its
last 20 % (or take a second log) for validation, fit the rig's actuator parameters and payload
by least squares on the arm's inverse dynamics (:func:`twolink_gym.identify.fit.fit_linear`),
refine them by simulating the logged torques (:func:`twolink_gym.identify.refine.refine`),
predict the held-out angles with the fitted and with the base scenario
(:func:`twolink_gym.identify.refine.predict`), judge the paper's verdict and rank the
controllers on the fitted rig (:mod:`twolink_gym.verdict`), and write ``scenario.toml``,
``fit.json``, ``report.md`` and two figures into the output folder, each atomically.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_write_text, ensure_dir, package_versions
from ..riglog import RigLog, read_log
from ..scenarios import SCENARIO_NAMES, Scenario, get_scenario
from ..verdict import Run, Verdict
from . import report as R
from .fit import TYPICAL, LinearFit, linear_torque
from .refine import Refinement
from .timebase import scenario_at_log_period, segment_notes

__all__ = ["IdentifyResult", "identify", "HOLDOUT_FRACTION", "VALIDATION_WINDOW_S",
           "FITTED_NAME", "verdict_lines", "scenario_value", "write_scenario"]

HOLDOUT_FRACTION = 0.2
"""The share of the log (its end) kept out of the fit and predicted for validation."""

VALIDATION_WINDOW_S = 0.5
"""The held-out log is replayed in windows this long [s], each from the measured state: the
arm is open-loop unstable about the upright, so one replay of the whole part would measure how
fast it falls, not the model."""

FITTED_NAME = "fitted"
"""The ``name`` of the fitted scenario in ``scenario.toml``."""

_ACTUATOR_FIELDS = ("rotor_inertia", "viscous", "coulomb")


@dataclass(frozen=True, eq=False)
class IdentifyResult:
    """What :func:`identify` found and wrote.

    - ``source``: the log's name (its path, or the RigLog's ``source``).
    - ``scenario``: the fitted scenario, exactly as ``Scenario.load(files["scenario"])`` reads
      it; ``base``: the base scenario it extends.
    - ``names``: the parameters (``payload`` [kg], per joint ``rotor_inertia`` [kg m^2],
      ``viscous`` [N m s/rad], ``coulomb`` [N m]); ``values``: their fitted values (refined,
      unless ``refine=False``), ``stderr`` their standard errors (the refinement's, else the
      linear fit's block jackknife), ``identified`` whether the log determined each (by the
      linear fit, or by the refinement with a standard error below half the parameter's
      typical size, ``fit.TYPICAL``); ``base_values`` the base scenario's.
    - ``linear``: the :class:`~twolink_gym.identify.fit.LinearFit`; ``refinement``: the
      :class:`~twolink_gym.identify.refine.Refinement` (None with ``refine=False``).
    - ``rms_fitted`` / ``rms_base``: RMS angle error per joint [rad] predicting the held-out
      data with the fitted / the base scenario; ``held_out``: its (start, stop) times [s] and
      ``held_out_source`` where it came from.
    - ``verdict``: :func:`twolink_gym.verdict.paper_verdict` on the fitted scenario,
      ``ranking`` / ``ranking_table``: the controllers ranked there (None with
      ``verdict=False``).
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
    linear: LinearFit
    refinement: Refinement | None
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

    @property
    def parameters(self) -> dict[str, float]:
        """Parameter name -> fitted value (units in the class docstring)."""
        return {n: float(v) for n, v in zip(self.names, self.values, strict=True)}

    @property
    def improved(self) -> bool:
        """Whether the fitted scenario predicts both joints of the held-out data better than
        the base."""
        return bool(np.all(self.rms_fitted < self.rms_base))


# --- scenarios -------------------------------------------------------------------------------

def scenario_value(scenario: Scenario, name: str) -> float:
    """The value in ``scenario`` of the fitted parameter ``name`` (of ``PARAM_NAMES``; units in
    :class:`IdentifyResult`)."""
    from .refine import scenario_params

    values = scenario_params(scenario)
    if name not in values:
        raise ValueError(f"unknown parameter {name!r}; known: {list(values)}")
    return float(values[name])


def _pair(v: Any) -> list[float]:
    return [float(x) for x in np.broadcast_to(np.asarray(v, dtype=float), (2,))]


def write_scenario(path: Path, fitted: Scenario, base: Scenario) -> Scenario:
    """Write ``fitted`` as TOML and return it as ``Scenario.load`` reads it back (equal to
    ``fitted``, exactly).

    When ``fitted`` is a built-in scenario (the base's name, else any) with only ``payload``,
    the actuator's ``rotor_inertia``, ``viscous``, ``coulomb`` and the timing changed, the file
    says ``extends = "<built-in>"`` and those fields; otherwise it holds the whole scenario.
    """
    import tomli_w

    header = ("# The rig fitted by twolink identify (report.md beside this file). Load it\n"
              "# with --scenario / --scenarios, or twolink_gym.Scenario.load.\n")
    candidates = [base.name] if base.name in SCENARIO_NAMES else []
    candidates += [n for n in SCENARIO_NAMES if n not in candidates]
    for builtin in candidates:
        data: dict[str, Any] = {
            "extends": builtin, "name": fitted.name, "payload": float(fitted.payload),
            "actuator": {f: _pair(getattr(fitted.actuator, f)) for f in _ACTUATOR_FIELDS}}
        if fitted.timing != get_scenario(builtin).timing:  # the log's control period
            data["timing"] = {k: v for k, v in vars(fitted.timing).items() if v is not None}
        text = header + tomli_w.dumps(data)
        try:
            if Scenario.loads(text) == fitted:
                break
        except ValueError:  # the fitted values do not fit this built-in: try the next
            pass
    else:
        text = header + "# (the whole scenario: it is no built-in one with a few changes)\n" + \
            tomli_w.dumps(fitted.to_dict())
    atomic_write_text(path, text, name="--out")
    loaded = Scenario.load(path, name="scenario.toml")
    if loaded != fitted:  # to_dict/from_dict round-trip every field; this would be a bug
        raise RuntimeError(f"{path} does not read back as the fitted scenario")
    return loaded


# --- the log ---------------------------------------------------------------------------------

def _split(log: RigLog, validate: RigLog | None) -> tuple[RigLog, RigLog, str, str]:
    """(fit part, held-out part, their descriptions)."""
    t0, t1 = float(log.t[0]), float(log.t[-1])
    if validate is not None:
        return (log, validate, f"the whole log ({t1 - t0:.3g} s)",
                f"the second log {validate.source} ({validate.t[-1] - validate.t[0]:.3g} s)")
    n = len(log)
    cut = int(round((1.0 - HOLDOUT_FRACTION) * n))
    fit_part = log.window(0, cut)
    held = log.window(cut, n)
    tc = float(log.t[cut])
    return (fit_part, held, f"t = {t0:.3g} to {tc:.3g} s of the log",
            f"the last {100 * HOLDOUT_FRACTION:g} % of the log (t = {tc:.3g} to {t1:.3g} s)")


def _rms(pred: np.ndarray, q: np.ndarray) -> np.ndarray:
    err = np.asarray(pred, dtype=float) - q
    ok = np.all(np.isfinite(err), axis=1)
    if not np.any(ok):
        return np.full(2, np.inf)
    return np.sqrt(np.mean(err[ok] ** 2, axis=0))


def _estimate(value: float, stderr: float) -> dict[str, Any]:
    se = float(stderr)
    half = R.Z95 * se if math.isfinite(se) else math.inf
    return {"value": float(value), "stderr": se, "ci95": [value - half, value + half]}


# --- identify --------------------------------------------------------------------------------

def identify(
    log: RigLog | str | os.PathLike[str],
    out: str | os.PathLike[str],
    *,
    scenario: str | os.PathLike[str] | Scenario = "paper",
    validate: RigLog | str | os.PathLike[str] | None = None,
    refine: bool = True,
    verdict: bool = True,
    figures: bool = True,
    say: Any = None,
    zero: str = "up",
) -> IdentifyResult:
    """Fit the rig behind ``log`` and write the fitted scenario and the report into ``out``.

    ``log``: a :class:`~twolink_gym.riglog.RigLog` or a CSV path (docs/identify.md gives the
    format; a bad file raises ``ValueError`` naming ``LOG``). ``scenario``: the base -- a
    built-in name, a .toml file or a :class:`Scenario` -- which gives the arm's lengths and
    nominal masses, the sensing and the timing. ``validate``: a second log to predict instead
    of the last 20 % of ``log``. ``refine=False`` keeps the linear fit; ``verdict=False`` skips
    the paper's verdict and the controller ranking on the fitted rig; ``figures=False`` writes
    no PNGs. ``say``: a function of one string for progress lines (None: quiet). ``zero``:
    where the CSV logs' angle zero is, ``"up"`` or ``"down"`` (:func:`~twolink_gym.riglog.
    read_log`). The base runs at the log's control period (:mod:`.timebase`); a log cut by gaps
    is fitted on its longest segment (a warning says so).

    Every input is checked, and ``out`` created, before the fit. Writes ``scenario.toml``,
    ``fit.json``, ``report.md`` and (with ``figures``) ``torque_fit.png`` and
    ``validation.png``. Returns an :class:`IdentifyResult`.
    """
    from .fit import fit_linear
    from .refine import predict
    from .refine import refine as run_refine

    for flag, v in (("refine", refine), ("verdict", verdict), ("figures", figures)):
        if not isinstance(v, bool):
            raise ValueError(f"{flag} must be True or False, got {v!r}")
    if say is not None and not callable(say):
        raise ValueError(f"say must be a function of one string or None, got {say!r}")
    tell = say if say is not None else (lambda _msg: None)
    clock = time.perf_counter()
    seconds: dict[str, float] = {}

    def lap(step: str) -> None:
        nonlocal clock
        now = time.perf_counter()
        seconds[step] = now - clock
        clock = now

    base = get_scenario(scenario, name="--scenario")
    rig = log if isinstance(log, RigLog) else read_log(log, "LOG", zero=zero)
    second = None
    if validate is not None:
        second = (validate if isinstance(validate, RigLog)
                  else read_log(validate, "--validate", zero=zero))
    base = scenario_at_log_period(base, rig)  # the fitted scenario runs at the log's period
    folder = ensure_dir(out, "--out")
    fit_part, held, fit_desc, held_desc = _split(rig, second)
    lap("read")

    tell(f"linear fit on {fit_desc} ...")
    lin = fit_linear(fit_part, base)
    lap("linear_fit")
    ref = None
    fitted = lin.scenario(base)
    if refine:
        tell("refining by simulation ...")
        ref = run_refine(fit_part, base, lin)
        fitted = ref.scenario(base)
        lap("refine")
    fitted = fitted.replace(name=FITTED_NAME)

    tell(f"predicting {held_desc} ...")
    q_fit = np.asarray(predict(held, fitted, window_s=VALIDATION_WINDOW_S), dtype=float)
    q_base = np.asarray(predict(held, base, window_s=VALIDATION_WINDOW_S), dtype=float)
    rms_fit, rms_base = _rms(q_fit, held.q), _rms(q_base, held.q)
    rms_lin = None
    if ref is not None:
        lin_scen = lin.scenario(base)
        rms_lin = _rms(predict(held, lin_scen, window_s=VALIDATION_WINDOW_S), held.q)
    lap("validation")

    warnings = segment_notes(rig) + [str(w) for w in lin.warnings]
    warnings += [str(w) for w in getattr(ref, "warnings", ())]
    if rms_lin is not None and np.mean(rms_lin) < np.mean(rms_fit):
        warnings.append("the linear fit alone predicts the held-out data better than the "
                        f"refinement (RMS {_mrad(rms_lin)} vs {_mrad(rms_fit)} mrad): the "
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
                        f"base on every joint (RMS {_mrad(rms_fit)} vs {_mrad(rms_base)} mrad)")

    the_verdict: Verdict | None = None
    ranking: list[Run] | None = None
    ranking_table = verdict_table = None
    if verdict:
        tell("the verdict and the ranking on the fitted rig ...")
        from ..verdict import paper_verdict, rank_controllers, ranking_markdown, verdict_markdown

        the_verdict = paper_verdict(fitted)
        ranking = rank_controllers(fitted)
        ranking_table = ranking_markdown(ranking)
        verdict_table = verdict_markdown(the_verdict)
        lap("verdict")

    files = {"scenario": folder / "scenario.toml", "fit_json": folder / "fit.json",
             "report": folder / "report.md"}
    if figures:
        files["torque_fit"] = folder / "torque_fit.png"
        files["validation"] = folder / "validation.png"
    loaded = write_scenario(files["scenario"], fitted, base)

    names = tuple(str(n) for n in lin.names)
    values = np.array([scenario_value(loaded, n) for n in names])
    base_values = np.array([scenario_value(base, n) for n in names])
    lin_identified = np.asarray(lin.identified, dtype=bool).reshape(-1)
    identified = lin_identified.copy()
    lin_se = _quoted_stderr(lin)
    stderr = lin_se.copy()
    params = []
    for i, n in enumerate(names):
        entry: dict[str, Any] = {
            "name": n, "unit": R.param_unit(n), "base": base_values[i], "value": values[i],
            "identified_linear": bool(lin_identified[i]),
            "linear": {**_estimate(float(lin.theta[i]), lin_se[i]),
                       "stderr_white": float(lin.stderr[i])},
            "refined": None}
        if ref is not None and n in ref.names:
            k = list(ref.names).index(n)
            entry["refined"] = _estimate(float(ref.theta[k]), float(ref.stderr[k]))
            stderr[i] = float(ref.stderr[k])
            identified[i] = bool(np.isfinite(stderr[i]) and stderr[i] < 0.5 * TYPICAL[i])
        entry["identified"] = bool(identified[i])
        params.append(entry)

    if figures:
        tell("figures ...")
        tau_f, tau_fit = linear_torque(lin, fit_part, base)
        R.torque_figure(files["torque_fit"], fit_part.t, tau_f, tau_fit,
                        np.asarray(lin.mask, dtype=bool))
        R.validation_figure(files["validation"], held.t, held.q, q_fit, q_base, base.name)
        lap("figures")

    seconds["total"] = sum(seconds.values())
    data = {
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
                       "rms_fitted_rad": rms_fit, "rms_base_rad": rms_base,
                       "rms_linear_fit_rad": rms_lin,
                       "improved": bool(np.all(rms_fit < rms_base))},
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
    return IdentifyResult(
        scenario=loaded, base=base, source=str(rig.source), names=names, values=values,
        stderr=stderr, identified=identified, base_values=base_values, linear=lin, refinement=ref,
        rms_fitted=rms_fit, rms_base=rms_base, held_out=(float(held.t[0]), float(held.t[-1])),
        held_out_source=held_desc, verdict=the_verdict, ranking=ranking,
        ranking_table=ranking_table, warnings=tuple(warnings), files=files, seconds=seconds)


MOVED_FRACTION = 0.25
"""A refined parameter this far from the linear fit (relative, with a floor of a tenth of the
parameter's typical size, ``fit.TYPICAL``) is named in a warning (:func:`refinement_moved`)."""


def refinement_moved(lin: LinearFit, ref: Refinement | None) -> list[str]:
    """The identified parameters whose refined value differs from the linear fit's by more than
    :data:`MOVED_FRACTION` (``name linear -> refined``): a sign that the rig is not the
    simulator's model, so that fitting its predictions and fitting its torques disagree."""
    from .fit import TYPICAL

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


def _mrad(v: np.ndarray) -> str:
    return " / ".join(f"{x * 1e3:.3g}" for x in v)


def verdict_lines(v: Verdict) -> list[str]:
    """The three parts of the paper's verdict on a scenario, one plain line each."""
    def pair(x: Any, spec: str) -> str:
        return " / ".join(format(float(a), spec) if math.isfinite(a) else "lost"
                          for a in np.asarray(x, float))

    def word(ok: bool) -> str:
        return "holds" if ok else "does not hold"

    return [f"NSMC saturates: {word(v.nsmc_saturates)} (NSMC on the torque limit "
            f"{pair(v.nsmc.saturation, '.0%')} of the time, joint 1 / 2)",
            f"NCSMC cuts tv_rate: {word(v.ncsmc_cuts_tv)} (NCSMC / NSMC tv_rate "
            f"{pair(v.tv_ratio, '.2f')})",
            f"NCSMC tracks better: {word(v.ncsmc_tracks_better)} (NCSMC / NSMC rms_error "
            f"{pair(v.rms_ratio, '.2f')})"]


def _run_data(r: Run) -> dict[str, Any]:
    return {"controller": r.controller, "label": r.label, "rms_error_rad": r.rms_error,
            "tv_rate_n_m_per_s": r.tv_rate, "saturation_fraction": r.saturation,
            "kept": r.kept, "lost": r.lost}


def _quoted_stderr(lin: LinearFit) -> np.ndarray:
    """The linear fit's standard errors to quote: the block jackknife's where it has one (it
    accounts for the filter's correlation of the residuals), else the white-residual one."""
    blocks = np.asarray(lin.stderr_blocks, dtype=float).reshape(-1)
    white = np.asarray(lin.stderr, dtype=float).reshape(-1)
    return np.where(np.isfinite(blocks), blocks, white)
