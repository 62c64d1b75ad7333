"""The files of a robustness run: ``robustness.json``, ``leaderboard.md`` and one figure per
criterion (``<criterion>.png``).

- ``robustness.json`` (:func:`result_data`): the protocol (name, version, sha256, every
  criterion's sweeps and levels, the bounds), the versions of the packages that made it
  (:func:`twolink_gym.files.package_versions`), the command, and per policy (best first) its
  overall score, its score per criterion, its nominal metrics and its metrics at every level
  (the mean over the worlds per joint, the worse joint's, the worlds lost, passed or not).
  JSON through :func:`twolink_gym.files.jsonable` (inf, a lost world's metric, is null).
- ``leaderboard.md`` (:func:`leaderboard`): the policies sorted by overall score with a column
  per criterion and the nominal metrics, then per criterion where each policy fails.
- ``<criterion>.png`` (:func:`criterion_figure`): per sweep the worse joint's ``rms_error``
  and ``tv_rate`` against the level, one line per policy, the bounds dashed, a lost level
  marked at the top.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..files import atomic_output, atomic_write_text, ensure_dir, jsonable, package_versions
from .protocol import Criterion, RobustnessProtocol, Sweep, field_value
from .run import LevelResult, RobustnessResult

__all__ = ["FORMAT", "criterion_figure", "leaderboard", "protocol_data", "result_data",
           "write_report"]

FORMAT = "twolink-robustness/1"
"""The ``format`` entry of ``robustness.json``."""

DEPENDENCIES = ("twolink-gym", "numpy", "numba")
"""The distributions every ``robustness.json`` records (callers add theirs, e.g. torch)."""


def protocol_data(protocol: RobustnessProtocol) -> dict[str, Any]:
    """The protocol as recorded in ``robustness.json``."""
    return {
        "name": protocol.name, "version": protocol.version, "sha256": protocol.sha256,
        "source": protocol.source, "summary": protocol.summary, "base": protocol.base.name,
        "trajectory": protocol.trajectory, "duration": protocol.duration,
        "seeds": list(protocol.seeds),
        "bounds": {"rms_error": protocol.bounds.rms_error, "tv_rate": protocol.bounds.tv_rate},
        "criteria": [{"name": c.name, "title": c.title, "summary": c.summary,
                      "sweeps": [{"field": s.field, "mode": s.mode, "levels": list(s.levels),
                                  "set": dict(s.fixed), "unit": s.unit, "label": s.label}
                                 for s in c.sweeps]} for c in protocol.criteria],
    }


def _level_data(lv: LevelResult) -> dict[str, Any]:
    d: dict[str, Any] = {}
    if lv.point is not None:
        p = lv.point
        d.update(criterion=p.criterion, sweep=p.sweep, field=p.field, mode=p.mode,
                 level=p.level, value=p.value)
    d.update(metrics={k: v for k, v in lv.metrics.items()}, worst=dict(lv.worst),
             diverged=lv.diverged, passed=lv.passed)
    return d


def result_data(result: RobustnessResult, *, command: str | None = None,
                versions: Sequence[str] = ()) -> dict[str, Any]:
    """The content of ``robustness.json`` (module docstring), policies best first."""
    pols = []
    for rank, p in enumerate(result.ranked(), start=1):
        pols.append({"rank": rank, "name": p.name, "kind": p.kind, "source": p.source,
                     "overall": p.overall, "scores": dict(p.scores), "seconds": p.seconds,
                     "nominal": _level_data(p.nominal),
                     "levels": [_level_data(lv) for lv in p.levels]})
    return jsonable({"format": FORMAT, "command": command,
                     "protocol": protocol_data(result.protocol),
                     "versions": package_versions(*DEPENDENCIES, *versions),
                     **dict(result.extra), "policies": pols})


def _fmt(x: float, digits: int = 4) -> str:
    return "lost" if not math.isfinite(x) else f"{x:.{digits}g}"


def _why(lv: LevelResult, protocol: RobustnessProtocol) -> str:
    if lv.passed:
        return "✓"
    if lv.diverged:
        return f"✗ lost ({lv.diverged}/{len(protocol.seeds)})"
    bad = [k for k, b in (("rms", lv.worst["rms_error"] > protocol.bounds.rms_error),
                          ("tv", lv.worst["tv_rate"] > protocol.bounds.tv_rate)) if b]
    return "✗ " + ", ".join(bad)


def _level_label(sweep: Sweep, level: float) -> str:
    text = sweep.label or sweep.field
    if sweep.mode == "scale" and not sweep.unit_scale:
        return f"{text} ×{level:g}"
    return f"{text} {level:g}{(' ' + sweep.unit) if sweep.unit else ''}"


def leaderboard(result: RobustnessResult, *, command: str | None = None) -> str:
    """The Markdown leaderboard (module docstring)."""
    pr = result.protocol
    crits = pr.criteria
    lines = [f"# Robustness leaderboard: protocol `{pr.name}` v{pr.version}", ""]
    if command:
        lines += [f"Made by `{command}`.", ""]
    lines += [f"Protocol sha256 `{pr.sha256[:16]}…` ({pr.source}). {pr.summary}", "",
              f"World: `{pr.base.name}`, trajectory `{pr.trajectory}`, {pr.duration:g} s "
              f"episodes on {len(pr.seeds)} world(s) (seeds {', '.join(map(str, pr.seeds))}). "
              f"A level is passed when no world is lost and, on the worse joint of the mean "
              f"over the worlds, rms_error ≤ {pr.bounds.rms_error:g} rad and tv_rate ≤ "
              f"{pr.bounds.tv_rate:g} N m/s. A criterion's score is the fraction of its levels "
              "passed; the overall score is the mean of the criteria's.", ""]
    head = (["rank", "policy", "overall"] + [f"{c.title} ({len(c.points)})" for c in crits]
            + ["nominal rms_error [rad]", "nominal tv_rate [N m/s]"])
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rank, p in enumerate(result.ranked(), start=1):
        row = [str(rank), p.name, f"{p.overall:.2f}"] + [f"{p.scores[c.name]:.2f}"
                                                          for c in crits]
        row += [_fmt(p.nominal.worst["rms_error"]), _fmt(p.nominal.worst["tv_rate"])]
        lines.append("| " + " | ".join(row) + " |")
    lines += ["", "Nominal metrics: the worse joint of the mean over the worlds on the base "
              "world. Policies in the order of the table; ✗ says which bound a level breaks "
              "(rms: tracking, tv: chattering; lost: worlds where the run lost the arm).", ""]
    for c in crits:
        lines += [f"## {c.title}", ""]
        if c.summary:
            lines += [c.summary[0].upper() + c.summary[1:] + ".", ""]
        labels = [_level_label(c.sweeps[pt.sweep], pt.level) for pt in c.points]
        lines += ["| policy | " + " | ".join(labels) + " |",
                  "|---|" + "---|" * len(labels)]
        for p in result.ranked():
            own = [lv for lv in p.levels if lv.point is not None
                   and lv.point.criterion == c.name]
            lines.append(f"| {p.name} | " + " | ".join(_why(lv, pr) for lv in own) + " |")
        lines.append("")
    return "\n".join(lines)


def _nominal_x(sweep: Sweep, protocol: RobustnessProtocol) -> float | None:
    """Where the nominal world sits on a sweep's axis (1 for a scale; the base's value when it
    is one number for both joints), or None."""
    if sweep.fixed:
        return None
    if sweep.mode == "scale":
        return 1.0
    v = field_value(protocol.base, sweep.field)
    if isinstance(v, tuple) and len(v) == 2 and v[0] == v[1]:
        v = v[0]
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else None


def criterion_figure(result: RobustnessResult, criterion: Criterion, path: str | Path) -> Path:
    """The figure of ``criterion`` (module docstring) as a PNG at ``path``."""
    import matplotlib  # noqa: PLC0415  heavy, only for the figures

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # noqa: PLC0415  heavy, only for the figures
    from matplotlib.transforms import blended_transform_factory  # noqa: PLC0415  as above

    pr = result.protocol
    sweeps = criterion.sweeps
    legend_w = 3.4  # inches, on the right
    width = max(3.3 * len(sweeps), 5.0) + legend_w
    fig, axes = plt.subplots(2, len(sweeps), figsize=(width, 5.6), squeeze=False,
                             sharey="row")
    n = len(result.policies)
    colours = [plt.get_cmap("tab10" if n <= 10 else "tab20")(i % 20) for i in range(n)]
    styles = ["-", "--", "-.", ":"]
    for k, sweep in enumerate(sweeps):
        nominal_x = _nominal_x(sweep, pr)
        for r, (key, bound, label) in enumerate((
                ("rms_error", pr.bounds.rms_error, "rms_error [rad]"),
                ("tv_rate", pr.bounds.tv_rate, "tv_rate [N m/s]"))):
            ax = axes[r, k]
            top = blended_transform_factory(ax.transData, ax.transAxes)
            for i, pol in enumerate(result.ranked()):
                pts = [(lv.point.level, lv.worst[key], lv.diverged > 0) for lv in pol.levels
                       if lv.point is not None and lv.point.criterion == criterion.name
                       and lv.point.sweep == k]
                if nominal_x is not None:
                    pts.append((nominal_x, pol.nominal.worst[key], pol.nominal.diverged > 0))
                pts.sort()
                x = np.array([p[0] for p in pts])
                y = np.array([p[1] if math.isfinite(p[1]) and not p[2] else np.nan
                              for p in pts])
                colour = colours[i]
                ax.plot(x, y, marker="o", ls=styles[(i // 20) % len(styles)], color=colour,
                        ms=4, lw=1.3, label=pol.name if (r, k) == (0, 0) else None)
                lost = [p[0] for p in pts if p[2] or not math.isfinite(p[1])]
                if lost:
                    ax.scatter(lost, [0.96] * len(lost), marker="x", color=colour,
                               transform=top, clip_on=False)
            ax.axhline(bound, color="k", ls="--", lw=0.9)
            if nominal_x is not None:
                ax.axvline(nominal_x, color="0.7", lw=0.8, zorder=0)
            ax.set_yscale("log")
            ax.grid(True, which="both", alpha=0.3)
            if k == 0:
                ax.set_ylabel(f"{label}, worse joint")
            if r == 1:
                ax.set_xlabel(sweep.axis)
    fig.suptitle(f"{criterion.title} (protocol {pr.name} v{pr.version})\ndashed: the bound; "
                 "x: a world lost; grey: the nominal world", fontsize=9)
    fig.legend(loc="center right", ncol=1, fontsize=7.5, frameon=False,
               title="best first", title_fontsize=8)
    fig.tight_layout(rect=(0, 0, 1 - legend_w / width, 0.92))
    out = Path(path)
    with atomic_output(out, name="figure") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return out


def write_report(result: RobustnessResult, out: str | Path, *, command: str | None = None,
                 versions: Sequence[str] = (), figures: bool = True) -> dict[str, Path]:
    """Write ``robustness.json``, ``leaderboard.md`` and (``figures``) ``<criterion>.png``
    into folder ``out``; returns their paths by name (``json``, ``leaderboard``, and the
    criteria's names)."""
    folder = ensure_dir(out)
    data = result_data(result, command=command, versions=versions)
    paths = {"json": atomic_write_text(folder / "robustness.json",
                                       json.dumps(data, indent=1) + "\n", "--out"),
             "leaderboard": atomic_write_text(folder / "leaderboard.md",
                                              leaderboard(result, command=command) + "\n",
                                              "--out")}
    if figures:
        for c in result.protocol.criteria:
            paths[c.name] = criterion_figure(result, c, folder / f"{c.name}.png")
    return paths
