"""The paper comparison: SMC, NSMC and NCSMC with the paper's gains (Fig. 7-9 and a table).

:func:`reproduce` runs the three controllers of the paper (section 5.3) on the ``"paper"``
scenario, draws the analogues of Fig. 7 (joint tracking, with a zoom on a marked window), Fig. 8
(tracking error) and Fig. 9 (torques), and writes the metrics table for the ``"paper"`` and
the ``"ideal"`` scenarios, with the further baselines (boundary-layer SMC, super-twisting,
PD + gravity) beside them so the paper's claim can be judged against the field. Given other
NCSMC ``gains`` (e.g. the ``best_gains.json`` of ``twolink tune``), it adds a run
``"ncsmc_tuned"`` with them to every figure and table, beside the paper's.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from .controllers import CONTROLLER_LABELS
from .errors import InputError
from .files import atomic_output, atomic_write_text, ensure_dir
from .metrics import metrics_table, metrics_to_jsonable
from .params import Gains
from .rollout import Rollout, check_t_start, n_control_steps, simulate
from .scenarios import SCENARIO_NAMES, Scenario, get_scenario
from .validation import check_real

__all__ = ["reproduce", "ReproductionResult", "PAPER_CONTROLLERS", "EXTRA_CONTROLLERS",
           "TUNED"]

PAPER_CONTROLLERS: tuple[str, ...] = ("smc", "nsmc", "ncsmc")
"""The paper's three controllers (section 5.3), in every figure and table."""
EXTRA_CONTROLLERS: tuple[str, ...] = ("blsmc", "sta", "pd")
"""The further controllers beside them in the tables (``baselines=True``): boundary-layer
SMC, super-twisting, PD + gravity. Not the env baselines (``twolink_gym.envs.policies``)."""
TUNED = "ncsmc_tuned"
"""The key of the extra NCSMC run with the ``gains`` given to :func:`reproduce`."""
_LABELS = {**CONTROLLER_LABELS, TUNED: "NCSMC (tuned)"}
_COLORS = {"smc": "tab:blue", "nsmc": "tab:red", "ncsmc": "tab:green", TUNED: "tab:purple"}


@dataclass
class ReproductionResult:
    """What :func:`reproduce` made: rollouts per (scenario, controller) and the files."""

    rollouts: dict[tuple[str, str], Rollout]
    files: list[Path]
    tables: dict[str, str]


def _run_all(scenarios: dict[str, Scenario], controllers: Sequence[str], duration: float,
             t_start: float, log: Callable[[str], None], gains: Gains | None = None
             ) -> dict[tuple[str, str], Rollout]:
    runs: dict[tuple[str, str], Rollout] = {}
    jobs = [(s, c) for s in scenarios for c in controllers]
    for i, (s, c) in enumerate(jobs, 1):
        t0 = time.perf_counter()
        scen = scenarios[s]
        if c == TUNED:
            r = simulate("ncsmc", gains=gains, scenario=scen, duration=duration,
                         t_start=t_start)
        else:
            r = simulate(c, scenario=scen, duration=duration, t_start=t_start)
        flag = f"  DIVERGED at {r.diverged_at:.3f} s" if r.diverged else ""
        log(f"[{i:2d}/{len(jobs)}] {s:>6s} / {_LABELS.get(c, c):<15s} "
            f"{time.perf_counter() - t0:6.2f} s{flag}")
        runs[(s, c)] = r
    return runs


def _figures(runs: dict[str, Rollout], out: Path, zoom: tuple[float, float]) -> list[Path]:
    # lazy: matplotlib costs about a second to import and only the figures need it (twolink
    # --help and the tables do not); the backend must be chosen before pyplot is imported
    import matplotlib  # noqa: PLC0415  lazy: import cost, only the figures need it

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt  # noqa: PLC0415  after matplotlib.use (see above)

    files = []
    ctrls = [c for c in (*PAPER_CONTROLLERS, TUNED) if c in runs]
    ref = runs[ctrls[0]]
    with plt.style.context("default"):
        # Fig. 7: tracking of both joints, with a zoom panel on the marked window
        fig, axes = plt.subplots(2, 2, figsize=(11, 6.5), sharex="col",
                                 gridspec_kw={"width_ratios": [3, 1]})
        def everything(t):
            return slice(None)

        def in_zoom(t):  # per run: a diverged run is shorter than the others
            return (t >= zoom[0]) & (t <= zoom[1])

        for j in range(2):
            ax, zax = axes[j]
            for a, pick in ((ax, everything), (zax, in_zoom)):
                m = pick(ref.t)
                a.plot(ref.t[m], ref.q_des[m, j], "k--", lw=1.2, label="desired")
                for c in ctrls:
                    r = runs[c]
                    m = pick(r.t)
                    a.plot(r.t[m], r.q[m, j], color=_COLORS[c], lw=0.9, label=_LABELS[c])
            ax.set_ylabel(f"$q_{j + 1}$ [rad]")
            lo, hi = zax.get_ylim()
            ax.add_patch(plt.Rectangle((zoom[0], lo), zoom[1] - zoom[0], hi - lo, fill=False,
                                       edgecolor="0.4", lw=0.8))
            zax.set_title(f"zoom, joint {j + 1}", fontsize=9)
        axes[0, 0].legend(loc="upper left", fontsize=8, ncol=4)
        for a in axes[-1]:
            a.set_xlabel("t [s]")
        fig.suptitle("Fig. 7 analogue: joint tracking under SMC, NSMC and NCSMC (paper scenario)")
        fig.tight_layout()
        files.append(out / "fig7_tracking.png")
        _savefig(fig, files[-1])
        plt.close(fig)

        # Fig. 8: tracking error
        fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
        for j, ax in enumerate(axes):
            for c in ctrls:
                ax.plot(runs[c].t, runs[c].error[:, j], color=_COLORS[c], lw=0.8,
                        label=_LABELS[c])
            ax.axhline(0.0, color="k", lw=0.5)
            ax.set_ylabel(f"$e_{j + 1}$ [rad]")
        axes[0].legend(fontsize=8, ncol=3)
        axes[-1].set_xlabel("t [s]")
        fig.suptitle("Fig. 8 analogue: tracking error $e = q_d - q$")
        fig.tight_layout()
        files.append(out / "fig8_error.png")
        _savefig(fig, files[-1])
        plt.close(fig)

        # Fig. 9: control input (torque) per controller and joint
        fig, axes = plt.subplots(2, len(ctrls), figsize=(4 * len(ctrls), 5.5), sharex=True,
                                 sharey="row", squeeze=False)
        for i, c in enumerate(ctrls):
            r = runs[c]
            for j in range(2):
                ax = axes[j, i]
                ax.plot(r.t, r.tau[:, j], color=_COLORS[c], lw=0.5)
                ax.set_title(f"{_LABELS[c]}, joint {j + 1}", fontsize=10)
                if i == 0:
                    ax.set_ylabel(rf"$\tau_{j + 1}$ [N m]")
            axes[-1, i].set_xlabel("t [s]")
        fig.suptitle("Fig. 9 analogue: control torques (after the actuator limit)")
        fig.tight_layout()
        files.append(out / "fig9_torque.png")
        _savefig(fig, files[-1])
        plt.close(fig)
    return files


def _savefig(fig, path: Path) -> None:
    with atomic_output(path, name="--out") as tmp:
        fig.savefig(tmp, dpi=130)


def _check_scenarios(scenarios: object) -> dict[str, Scenario]:
    """``{file label: scenario}``: built-in names keep their name, .toml files their stem."""
    if isinstance(scenarios, (str, Path)):
        scenarios = (scenarios,)
    if not isinstance(scenarios, Sequence) or not scenarios:
        raise InputError(f"scenarios must be a non-empty list of names in "
                         f"{list(SCENARIO_NAMES)} or .toml files, got {scenarios!r}")
    out: dict[str, Scenario] = {}
    for spec in scenarios:
        if isinstance(spec, Path) or (isinstance(spec, str) and spec.endswith(".toml")):
            label = Path(spec).stem
        elif isinstance(spec, str) and spec in SCENARIO_NAMES:
            label = spec
        else:
            raise InputError(f"scenarios: each must be one of {list(SCENARIO_NAMES)} or a .toml "
                             f"file, got {spec!r}")
        if label in out:
            raise InputError(f"scenarios: {spec!r} given twice (or two files named "
                             f"{label}.toml): the tables would overwrite each other")
        out[label] = get_scenario(spec)
    return out


def reproduce(
    out: str | Path = "results",
    *,
    duration: float = 10.0,
    t_start: float = 0.0,
    scenarios: Sequence[str] = ("paper", "ideal"),
    baselines: bool = True,
    zoom: tuple[float, float] = (4.0, 5.0),
    log: Callable[[str], None] | None = print,
    gains: Gains | None = None,
) -> ReproductionResult:
    """Run the paper comparison and write figures and tables into ``out``.

    Every argument is checked first (``ValueError`` naming it), then ``out`` is created (a
    folder that cannot be created fails here, before any simulation); every file is written
    atomically (a temporary file renamed over the target). ``scenarios`` are built-in names or
    .toml files (their tables are named after the file's stem).

    Writes ``fig7_tracking.png``, ``fig8_error.png``, ``fig9_torque.png`` (the first scenario)
    and, per scenario, ``metrics_<scenario>.md`` / ``.csv`` / ``.json``. Metrics use the window
    ``t >= t_start`` (default: the whole run). ``log`` receives progress lines (None: quiet).
    ``gains``: other NCSMC gains, run as ``"ncsmc_tuned"`` beside the paper's in every figure
    and table (and recorded as ``tuned_gains`` in the JSON files).
    """
    if gains is not None and not isinstance(gains, Gains):
        raise InputError(f"gains must be NCSMC Gains (k1, k2, Kr, mu1, mu2), got "
                         f"{type(gains).__name__}")
    scen = _check_scenarios(scenarios)
    scenarios = list(scen)
    for sc in scen.values():  # every input is checked before the output folder is touched
        check_t_start(t_start, n_control_steps(duration, sc.control_period), sc.control_period)
    if not isinstance(baselines, bool):
        raise InputError(f"baselines must be True or False, got {baselines!r}")
    if isinstance(zoom, (str, bytes)) or not isinstance(zoom, Sequence) or len(zoom) != 2:
        raise InputError(f"zoom must be a window (t0, t1) in seconds, got {zoom!r}")
    zoom = (check_real("zoom[0]", zoom[0], low=0.0), check_real("zoom[1]", zoom[1], low=0.0))
    if zoom[1] <= zoom[0]:
        raise InputError(f"zoom must be a window (t0, t1) with t0 < t1, got {zoom!r}")
    if log is not None and not callable(log):
        raise InputError(f"log must be a function of one string or None, got {log!r}")
    say = log if log is not None else (lambda _msg: None)
    out = ensure_dir(out, "--out")
    controllers = list(PAPER_CONTROLLERS) + ([TUNED] if gains is not None else []) + (
        list(EXTRA_CONTROLLERS) if baselines else [])
    runs = _run_all(scen, controllers, duration, t_start, say, gains)
    files = _figures({c: runs[(scenarios[0], c)] for c in (*PAPER_CONTROLLERS, TUNED)
                      if c in controllers}, out, zoom)
    tables: dict[str, str] = {}
    for s in scenarios:
        rows = {_LABELS[c]: runs[(s, c)].metrics for c in controllers}
        md = metrics_table(rows, fmt="markdown")
        tables[s] = md
        for ext, text in (("md", f"### Scenario `{s}`\n\n{md}\n"),
                          ("csv", metrics_table(rows, fmt="csv"))):
            files.append(out / f"metrics_{s}.{ext}")
            atomic_write_text(files[-1], text, name="--out")
        files.append(out / f"metrics_{s}.json")
        data = {"scenario": s, "duration": duration, "t_start": t_start,
                "metrics": {c: metrics_to_jsonable(runs[(s, c)].metrics) for c in controllers}}
        if gains is not None:
            data["tuned_gains"] = gains.to_dict()
        atomic_write_text(files[-1], json.dumps(data, indent=1) + "\n", name="--out")
    for s in scenarios:
        say(f"\nScenario '{s}' (window t >= {t_start:g} s of {duration:g} s):\n{tables[s]}")
    say("\nwrote " + ", ".join(str(f) for f in files))
    return ReproductionResult(rollouts=runs, files=files, tables=tables)


