"""What ``twolink identify`` writes beside the fitted scenario: ``fit.json``, ``report.md`` and
the two figures.

Everything here works on plain numbers (arrays, dicts, strings) handed over by
:func:`twolink_gym.identify.api.identify`, so the layout of the files is in one place and
testable without a fit. Every file is written atomically (:mod:`twolink_gym.files`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_output, atomic_write_text, jsonable
from .regressor import PARAM_NAMES
from .regressor import PARAM_UNITS as REGRESSOR_UNITS

__all__ = ["PARAM_UNITS", "param_unit", "write_json", "render_report", "render_rigid_report",
           "torque_figure", "validation_figure", "Z95"]

Z95 = 1.959963984540054
"""The two-sided 95 % quantile of the normal distribution: interval = value +- Z95 stderr."""

PARAM_UNITS: dict[str, str] = dict(zip(PARAM_NAMES, REGRESSOR_UNITS, strict=True))
"""The unit of each fitted parameter, by name."""


def param_unit(name: str) -> str:
    """The unit of a fitted parameter (``coulomb_1``: ``N m``; '' when unknown)."""
    return PARAM_UNITS.get(name, "")


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    """``data`` as indented JSON (through :func:`twolink_gym.files.jsonable`: NaN and inf as
    null), written atomically."""
    return atomic_write_text(path, json.dumps(jsonable(data), indent=1) + "\n", name="--out")


def _num(v: float | None, digits: int = 4) -> str:
    if v is None or not math.isfinite(v):
        return "n/a"
    return f"{v:.{digits}g}"


def _param_rows(params: Sequence[Mapping[str, Any]]) -> list[str]:
    rows = ["| parameter | unit | base | linear fit | refined | 95 % interval | identified |",
            "|---|---|---:|---:|---:|---|---|"]
    for p in params:
        final = p.get("refined") or p["linear"]
        lo, hi = final["ci95"]
        refined = _num(p["refined"]["value"]) if p.get("refined") else "-"
        rows.append(f"| `{p['name']}` | {p['unit']} | {_num(p.get('base'))} "
                    f"| {_num(p['linear']['value'])} +- {_num(p['linear']['stderr'], 2)} "
                    f"| {refined} | [{_num(lo)}, {_num(hi)}] "
                    f"| {_identified(p)} |")
    return rows


def _identified(p: Mapping[str, Any]) -> str:
    if not p["identified"]:
        return "**no** (the base's value)" if not p.get("refined") else "**no**"
    if not p.get("identified_linear", True):
        return "by the refinement only"
    return "yes"


LIMITS_OF_THE_METHOD = """\
- The arm's lengths and link masses are taken from the base scenario, not identified: a rig
  whose links differ from them shows up as a wrong payload and wrong inertias.
- The model is the simulator's: friction b dq + F_c v / sqrt(v^2 + v_c^2) per joint and a point
  payload at the tip. Stiction above the Coulomb level (Stribeck friction), backlash, joint
  elasticity, cogging and position-dependent friction are not in it; their effect lands in the
  residuals and biases the friction estimates.
- The linear fit needs accelerations, taken by differentiating the filtered measured angle:
  samples near a velocity reversal, at the torque limit or at the ends of the log are left out
  (counted above), and the filter's cut-off sets how fast a motion can be fitted.
- The 95 % intervals are value +- 1.96 standard errors. The linear fit's standard errors are
  a block jackknife over 10 stretches of the log, which allows for the correlation the filter
  puts between neighbouring residuals; the refinement's come from the Jacobian at the solution
  and assume uncorrelated residuals, so read them as lower bounds. Neither covers a model that
  is wrong (the points above). A parameter the excitation did not move ("identified: no")
  keeps a value the data cannot check.
- The held-out check replays the logged torques through the simulator from the measured state;
  it shows how well the model predicts this rig on this kind of motion, not on every motion.
"""


def render_report(data: Mapping[str, Any]) -> str:
    """``report.md``: the fit in plain words, from the dict that becomes ``fit.json``."""
    val = data["validation"]
    lines = [f"# Identification of {data['log']['source']}", "",
             f"Base scenario `{data['base_scenario']}`; the fitted scenario is "
             f"`{data['files']['scenario']}` (`Scenario.load` reads it, and every `twolink` "
             f"command that takes `--scenario`/`--scenarios` accepts it).", "",
             f"The log: {data['log']['samples']} samples over {data['log']['duration_s']:.3g} s "
             f"(dt = {data['log']['dt_s'] * 1e3:.3g} ms). Fitted on "
             f"{data['fit_window']['description']}; checked on {val['description']}.", "",
             "## Parameters", ""]
    read = data["log"].get("conditioning_lines") or []
    if read:  # what reading did to the log (twolink_gym.logtime.LogConditioning)
        at = lines.index("## Parameters")
        lines[at:at] = ["How the log was read (docs/identify.md, \"Log conventions\"):", "",
                        *[f"- {x}" for x in read], ""]
    lines += _param_rows(data["parameters"])
    lin = data["linear"]
    lines += ["", f"Condition number of the regressor: {_num(lin['condition_number'], 3)}. "
              f"Torque residual RMS of the linear fit: "
              f"{' / '.join(_num(r, 3) for r in np.atleast_1d(lin['residual_rms_n_m']))} N m. "
              f"Derivative filter cut-off: {_num(lin['cutoff_hz'], 3)} Hz.", ""]
    excluded = lin.get("excluded") or {}
    if excluded:
        lines.append("Samples left out of the linear fit, and why:")
        lines.append("")
        lines += [f"- {reason}: {count}" for reason, count in excluded.items()]
        lines.append("")
    ref = data.get("refinement")
    if ref:
        before = " / ".join(f"{1e3 * x:.3g}" for x in ref["cost_before_rad"])
        after = " / ".join(f"{1e3 * x:.3g}" for x in ref["cost_after_rad"])
        lines += [f"The refinement replayed the logged torques through the simulator in "
                  f"{ref['windows']} windows and moved the RMS angle error on them (joint 1 / 2) "
                  f"from {before} mrad (linear fit) to {after} mrad, in {ref['nfev']} "
                  f"evaluations ({ref['seconds']:.1f} s).", ""]
        if ref["excluded_windows"]:
            lines += [f"{len(ref['excluded_windows'])} windows were left out of it (e.g. "
                      f"{ref['excluded_windows'][0]['reason']}).", ""]
    else:
        lines += ["No refinement was run (`--no-refine`): the values are the linear fit's.", ""]
    fit_rms, base_rms = val["rms_fitted_rad"], val["rms_base_rad"]
    lines += ["## What the fit bought on held-out data", "",
              f"Predicting the angles of {val['description']} from the logged torques, "
              f"replayed in {val['window_s']:g} s windows each started from the measured state "
              "(RMS angle error per joint):", "",
              "| scenario | joint 1 [mrad] | joint 2 [mrad] |", "|---|---:|---:|",
              f"| fitted | {fit_rms[0] * 1e3:.3g} | {fit_rms[1] * 1e3:.3g} |",
              f"| base (`{data['base_scenario']}`) | {base_rms[0] * 1e3:.3g} "
              f"| {base_rms[1] * 1e3:.3g} |"]
    if val.get("rms_linear_fit_rad") is not None:
        lin_rms = val["rms_linear_fit_rad"]
        lines.append(f"| linear fit alone (before the refinement) | {lin_rms[0] * 1e3:.3g} "
                     f"| {lin_rms[1] * 1e3:.3g} |")
    lines.append("")
    better = [f < b for f, b in zip(fit_rms, base_rms, strict=True)]
    if all(better):
        lines.append("The fitted scenario predicts both joints better than the base.")
    elif any(better):
        lines.append("The fitted scenario predicts one joint better than the base and the other "
                     "not: read the warnings and the limits below.")
    else:
        lines.append("**The fitted scenario does not predict the held-out data better than the "
                     "base**: the model or the excitation does not fit this rig; do not trust "
                     "the values.")
    lines += ["", "## Warnings", ""]
    warnings = list(data.get("warnings") or [])
    lines += [f"- {w}" for w in warnings] if warnings else ["None."]
    verdict = data.get("verdict")
    lines += ["", "## The verdict on your rig", ""]
    if verdict:
        lines += [f"- {line}" for line in verdict["lines"]]
        lines += ["", "In numbers (NSMC and NCSMC with the paper's gains, 10 s of the default "
                  "reference on the fitted scenario):", "", verdict["table"]]
        lines += ["", "**The paper's whole picture holds on your rig.**" if verdict["holds"]
                  else "**The paper's whole picture does not hold on your rig.**"]
    else:
        lines.append("Not computed (`verdict=False`).")
    lines += ["", "## Controller ranking on your rig", ""]
    lines.append(data["ranking_table"] if data.get("ranking_table") else "Not computed.")
    lines += ["", "## Limits of the method", "", LIMITS_OF_THE_METHOD]
    lines += ["## Files", ""]
    lines += [f"- `{name}`: {path}" for name, path in data["files"].items()]
    lines += ["", f"Made by twolink-gym {data['versions']['twolink-gym']} "
              f"({data['seconds']:.1f} s).", ""]
    return "\n".join(lines)


def _savefig(fig: Any, path: Path) -> None:
    with atomic_output(path, name="--out") as tmp:
        fig.savefig(tmp, dpi=110)


def torque_figure(path: Path, t: np.ndarray, tau: np.ndarray, tau_fit: np.ndarray,
                  used: np.ndarray | None = None) -> Path:
    """Measured vs predicted joint torque [N m] of the linear fit, over time [s]; the
    prediction is drawn only where the fit used the sample (``used``, (n,) or (n, 2))."""
    import matplotlib  # noqa: PLC0415  import cost (about 0.4 s): only the figures need it

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415  after matplotlib.use('Agg')

    with plt.style.context("default"):
        fig, axes = plt.subplots(2, 1, figsize=(10, 5.5), sharex=True)
        for j, ax in enumerate(axes):
            ax.plot(t, tau[:, j], color="0.3", lw=0.7, label="measured (filtered)")
            fit = tau_fit[:, j].astype(float)
            if used is not None:
                fit = np.where(used[:, j] if used.ndim == 2 else used, fit, np.nan)
            ax.plot(t, fit, color="tab:red", lw=0.7, label="linear fit")
            ax.set_ylabel(rf"$\tau_{j + 1}$ [N m]")
        axes[0].legend(fontsize=8, ncol=2, loc="upper right")
        axes[-1].set_xlabel("t [s]")
        fig.suptitle("Torque: measured and predicted by the linear fit (samples used)")
        fig.tight_layout()
        _savefig(fig, path)
        plt.close(fig)
    return path


def validation_figure(path: Path, t: np.ndarray, q: np.ndarray, q_fit: np.ndarray,
                      q_base: np.ndarray, base_name: str) -> Path:
    """Measured angles [rad] on the held-out part beside the predictions of the fitted and the
    base scenario."""
    import matplotlib  # noqa: PLC0415  import cost (about 0.4 s): only the figures need it

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415  after matplotlib.use('Agg')

    with plt.style.context("default"):
        fig, axes = plt.subplots(2, 2, figsize=(11, 5.5), sharex=True,
                                 gridspec_kw={"width_ratios": [2, 1]})
        for j in range(2):
            ax, eax = axes[j]
            ax.plot(t, q[:, j], color="0.2", lw=1.0, label="measured")
            ax.plot(t, q_fit[:, j], color="tab:green", lw=0.8, label="fitted")
            ax.plot(t, q_base[:, j], color="tab:orange", lw=0.8, ls="--",
                    label=f"base ({base_name})")
            ax.set_ylabel(f"$q_{j + 1}$ [rad]")
            eax.plot(t, (q_fit[:, j] - q[:, j]) * 1e3, color="tab:green", lw=0.7)
            eax.plot(t, (q_base[:, j] - q[:, j]) * 1e3, color="tab:orange", lw=0.7, ls="--")
            eax.axhline(0.0, color="k", lw=0.5)
            eax.set_ylabel("error [mrad]")
        axes[0, 0].legend(fontsize=8, ncol=3, loc="upper right")
        for a in axes[-1]:
            a.set_xlabel("t [s]")
        fig.suptitle("Held-out data: angles predicted from the logged torques")
        fig.tight_layout()
        _savefig(fig, path)
        plt.close(fig)
    return path


LIMITS_OF_THE_RIGID_MODEL = """\
- Identifiable are the base parameters: the three constants of the mass matrix, the two first
  moments (with g and L1 known) and per joint the viscous and Coulomb friction. The link
  parameters in `scenario.toml` are one physically consistent arm with exactly those base
  parameters (the closest to the base scenario's in the directions the logs cannot see); the
  table above says which of them the logs fix on their own. A tip payload is part of link 2.
- The model is rigid links with centres of mass on the links' lines, friction b dq + F_c
  v / sqrt(v^2 + v_c^2) per joint. A perpendicular centre-of-mass offset, Stribeck friction,
  backlash, joint elasticity and cogging are not in it; their effect lands in the residuals.
- The least squares needs accelerations from the filtered, differentiated angles: the filter's
  edges, slow samples and samples at the torque limit are left out (counted above).
- The standard errors are a block jackknife of the least squares, or the refinement's from its
  Jacobian (a lower bound: the residuals are correlated in time). Neither covers a wrong model.
- The checks replay the logged torques from the measured state in 0.5 s windows: they show how
  well the model predicts this rig on this kind of motion, not on every motion.
"""


def _mr(v: Any) -> str:
    return " / ".join(_num(1e3 * float(x), 3) for x in np.atleast_1d(v))


def _nm(v: Any) -> str:
    return " / ".join(_num(float(x), 3) for x in np.atleast_1d(v))


def render_rigid_report(data: Mapping[str, Any]) -> str:
    """``report.md`` of a rigid-arm fit, from the dict that becomes ``fit.json``."""
    val = data["validation"]
    logs = data["logs"]
    lines = [f"# Identification of {len(logs)} log(s), rigid-arm model", "",
             f"Base scenario `{data['base_scenario']}`; the fitted scenario is "
             f"`{data['files']['scenario']}` (`Scenario.load` reads it, and every `twolink` "
             f"command that takes `--scenario`/`--scenarios` accepts it). Fitted on "
             f"{data['fit_window']['description']}; checked on {val['description']}.", "",
             f"The fitted scenario runs at the logs' control period, "
             f"{data['control_period_us']} us.", "",
             "| log | samples | duration [s] | dt [ms] | segments | notes |",
             "|---|---:|---:|---:|---:|---|"]
    for lg in logs:
        lines.append(f"| {lg['source']} | {lg['samples']} | {lg['duration_s']:.3g} "
                     f"| {1e3 * lg['dt_s']:.4g} | {lg['segments']} "
                     f"| {'; '.join(lg['notes']) or '-'} |")
    for lg in logs:
        read = lg.get("conditioning_lines") or []
        if read:  # what reading did to the log (twolink_gym.logtime.LogConditioning)
            lines += ["", f"How {lg['source']} was read (docs/identify.md, \"Log "
                      "conventions\"):", "", *[f"- {x}" for x in read]]
    lines += ["", "## Base parameters", "",
              "| parameter | unit | base | least squares | fitted | 95 % interval | "
              "identified |", "|---|---|---:|---:|---:|---|---|"]
    for p in data["base_parameters"]:
        lo, hi = p["ci95"]
        lines.append(f"| `{p['name']}` | {p['unit']} | {_num(p['base'])} "
                     f"| {_num(p['linear']['value'])} +- {_num(p['linear']['stderr'], 2)} "
                     f"| {_num(p['value'])} | [{_num(lo)}, {_num(hi)}] "
                     f"| {'yes' if p['identified'] else '**no** (the base value)'} |")
    lin = data["linear"]
    lines += ["", f"Condition number of the scaled regressor: {_num(lin['condition_number'], 3)}."
              f" Filter cut-off per stretch: {_nm(lin['cutoff_hz_per_stretch'])} Hz.", ""]
    if lin.get("excluded"):
        lines += ["Samples left out of the least squares, and why:", ""]
        lines += [f"- {k}: {v}" for k, v in lin["excluded"].items()] + [""]
    ref = data.get("refinement")
    if ref:
        lines += [f"The refinement ({ref['criterion']}; torque weight {ref['torque_weight']:g}) "
                  f"replayed {ref['windows']} windows and moved their RMS angle error "
                  f"(joint 1 / 2) from {_mr(ref['cost_before_rad'])} to "
                  f"{_mr(ref['cost_after_rad'])} mrad in {ref['nfev']} evaluations "
                  f"({ref['seconds']:.1f} s).", ""]
    else:
        lines += ["No refinement was run (`--no-refine`): the values are the least squares'.",
                  ""]
    delay = data.get("loop_delay")
    if delay:
        lines += ["## Loop delay", "",
                  "The delay between the torque the log holds (as commanded) and the motion it "
                  "causes, written into the fitted scenario's `[timing] delay_us` "
                  "(docs/identify.md, \"The loop delay\"):", "",
                  *[f"- {x}" for x in delay["lines"]], ""]
    lines += ["## Link parameters", "",
              "One physically consistent arm with these base parameters (masses > 0, inertias "
              ">= 0, M(q) positive definite), the closest to the base's where the logs cannot "
              "tell the parameters apart:", "",
              "| parameter | unit | fitted | base | separately identifiable |",
              "|---|---|---:|---:|---|"]
    for p in data["links"]:
        lines.append(f"| `{p['name']}` | {p['unit']} | {_num(p['value'])} | {_num(p['base'])} "
                     f"| {'yes' if p['separately_identifiable'] else 'no'} |")
    if data.get("links_note"):
        lines += ["", f"Note: {data['links_note']}."]
    lines += ["", "## Each log (every segment, the part fitted and the part held out)", "",
              "Torque RMS of the inverse dynamics [N m] and angle RMS of 0.5 s replays [mrad], "
              "joint 1 / 2:", "",
              "| log | role | torque fitted | torque base | angle fitted | angle least squares "
              "| angle base |", "|---|---|---:|---:|---:|---:|---:|"]
    for c in data["per_log"]:
        lines.append(f"| {c['source']} | {c['role']} | {_nm(c['torque_rms_n_m'])} "
                     f"| {_nm(c['torque_rms_base_n_m'])} | {_mr(c['sim_rms_rad'])} "
                     f"| {_mr(c['sim_rms_linear_rad'])} | {_mr(c['sim_rms_base_rad'])} |")
    better = [f < b for f, b in zip(val["rms_fitted_rad"], val["rms_base_rad"], strict=True)]
    lines += ["", "The fitted scenario predicts both joints of the held-out data better than the "
              "base." if all(better) else "**The fitted scenario does not predict every joint of "
              "the held-out data better than the base**: read the warnings.",
              "", "## Warnings", ""]
    warnings = list(data.get("warnings") or [])
    lines += [f"- {w}" for w in warnings] if warnings else ["None."]
    verdict = data.get("verdict")
    lines += ["", "## The verdict on your rig", ""]
    if verdict:
        lines += [f"- {line}" for line in verdict["lines"]]
        lines += ["", verdict["table"]]
    else:
        lines.append("Not computed (`verdict=False`).")
    lines += ["", "## Controller ranking on your rig", "",
              data["ranking_table"] if data.get("ranking_table") else "Not computed.",
              "", "## Limits of the method", "", LIMITS_OF_THE_RIGID_MODEL, "## Files", ""]
    lines += [f"- `{name}`: {path}" for name, path in data["files"].items()]
    lines += ["", f"Made by twolink-gym {data['versions'].get('twolink-gym', '?')} "
              f"({data['seconds']:.1f} s).", ""]
    return "\n".join(lines)
