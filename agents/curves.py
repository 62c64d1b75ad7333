"""The training curve: validation metrics against env steps, as CSV and as a figure."""

from __future__ import annotations

import csv
import io
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from twolink_gym.files import atomic_output, atomic_write_text

__all__ = ["plot_training_curve", "read_curve", "write_curve"]


def write_curve(rows: Sequence[dict[str, Any]], path: Path, columns: Sequence[str]) -> Path:
    """Rows of :class:`agents.callbacks.ValidationCallback` as CSV (full precision), written
    atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(columns)
    for r in rows:
        w.writerow([repr(r[c]) if isinstance(r[c], float) else ("" if r[c] is None else r[c])
                    for c in columns])
    return atomic_write_text(path, buf.getvalue(), "curve")


def read_curve(path: Path) -> list[dict[str, float]]:
    """The rows of a curve CSV, every value as a float (an empty cell: NaN)."""
    with Path(path).open() as f:
        return [{k: (float(v) if v != "" else float("nan")) for k, v in row.items()}
                for row in csv.DictReader(f)]


def plot_training_curve(rows: Sequence[dict[str, float]], rms_ref: float, tv_ref: float,
                        path: Path, title: str = "") -> Path:
    """Validation mean rms_error and tv_rate against env steps, the baseline dashed, the kept
    checkpoints marked (the last marked one is the saved best model)."""
    # matplotlib (~0.35 s) only when a figure is drawn; no pyplot: no global backend or state
    import matplotlib.style  # noqa: PLC0415  lazy: import cost, only for a figure
    from matplotlib.figure import Figure  # noqa: PLC0415  lazy: import cost, only for a figure

    steps = [r["timesteps"] for r in rows]
    with matplotlib.style.context("default"):
        fig = Figure(figsize=(8, 6))
        axes = fig.subplots(2, 1, sharex=True)
        for ax, key, ref, label in ((axes[0], "val_rms_error", rms_ref,
                                     "mean rms_error [rad]"),
                                    (axes[1], "val_tv_rate", tv_ref, "mean tv_rate [N·m/s]")):
            ax.plot(steps, [r[key] for r in rows], "o-", ms=3, lw=1, label="agent (validation)")
            ax.axhline(ref, color="0.4", ls="--", lw=1, label="baseline (same worlds)")
            kept = [r for r in rows if r.get("kept")]
            if kept:
                ax.plot([r["timesteps"] for r in kept], [r[key] for r in kept], "s",
                        mfc="none", mec="tab:red", ms=7, label="kept so far")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        axes[0].legend(fontsize=8)
        axes[1].set_xlabel("env steps (decisions, all arms)")
        wall = rows[-1].get("wall_s") if rows else None
        sub = f" ({wall / 60:.1f} min)" if wall else ""
        fig.suptitle((title or "training curve") + sub)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(path, "figure") as tmp:
            fig.savefig(tmp, dpi=110)
    return path
