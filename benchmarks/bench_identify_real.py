"""``twolink identify`` on a real arm's logs, scored leave one log out against its builders' model.

Not run in CI and no data shipped: give it a folder of a real two-link arm's system
identification logs and its builders' model, e.g. the DFKI underactuated lab's double pendulum
(github.com/dfki-ric-underactuated-lab/double_pendulum: the logs of
``data/experiment_records/design_C.0/20220914/sys_id/*.csv`` and the model
``data/system_identification/identified_parameters/design_C.0/model_3.0/model_parameters.yml``)::

    python benchmarks/bench_identify_real.py LOGS_FOLDER MODEL.yml [--torque-weight 0.1 1]
        [--out benchmarks/IDENTIFY.md] [--quick]

The logs are CSV with a header (spaces after the commas allowed): ``time``, the measured angles
``pos_meas1, pos_meas2`` (or ``pos1, pos2``) from the hanging position, the measured torque
``tau_meas1, tau_meas2`` (or ``tau1, tau2``); other columns are ignored. A row whose time does
not advance (a duplicated first timestamp) is dropped; the rest is read as ``twolink identify``
reads a log (:func:`twolink_gym.riglog.condition_log`, ``zero="down"``: late rows resampled,
gaps cut segments); a log that cannot be read is left out, with the reason printed.

The builders' model is their YAML (their plant, ``double_pendulum.model.plant``): link lengths
``l1, l2``, masses ``m1, m2``, centres of mass ``r1, r2``, link inertias ``I1, I2`` *about the
joints*, a motor rotor ``Ir`` behind a gear ``gr`` (their mass matrix adds ``gr^2 Ir + Ir`` to
M11, ``-gr Ir`` to M12 and ``gr^2 Ir`` to M22), per joint viscous ``b`` and Coulomb ``cf``
friction as ``b dq + cf atan(100 dq)``. In the base parameters of
:mod:`twolink_gym.identify.baseparams`: ``Z1 = I1 + I2 + m2 l1^2 + (gr^2 + 1) Ir``,
``Z2 = I2 - gr Ir``, ``Z3 = I2 + gr^2 Ir``, ``P1 = m1 r1 + m2 l1``, ``P2 = m2 r2`` (their angles
from the hanging position give the same equations as ours from the upward vertical, q1 shifted
by pi).

Each fold fits every other log as ``twolink identify OTHERS... --validate HELD`` does (every
segment of every other log, whole: :func:`twolink_gym.identify.rigid_run.fit_rigid`, the least
squares and the refinement at each ``--torque-weight``) on a base scenario with the builders'
link lengths and nominal masses (1 kg, centres of mass mid-link, no rotor, no friction: what a
new user knows), and scores the held-out log, with the least squares (``ls``), the refined
fits (``tw=...``) and the builders' model, by one independent code for all (numpy, not the
simulator):

- **torque**: RMS over both joints and every row of the inverse dynamics minus the measured
  torque [N m], the speeds and accelerations differentiated from the measured angles as the
  builders' own identification does (``double_pendulum.system_identification.data_prep``: a
  3rd-order Butterworth at 0.02 of the Nyquist frequency, forward and backward, after each
  ``numpy.gradient``), the torque as measured;
- **simulation**: RMS over both joints of the angle error of 0.5 s windows, each started from
  the measured state (the angle and the speed of a cubic through the rows within 30 ms) and
  integrated by RK4 (4 steps per row) under the logged torque held over each row [rad].

The table gives each fold and the mean over the folds.
"""

from __future__ import annotations

import argparse
import datetime
import glob
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from scipy import signal

import twolink_gym as tg
from twolink_gym.files import atomic_write_text, output_file
from twolink_gym.identify.regressor import smooth_sign
from twolink_gym.identify.rigid_run import fit_rigid, read_logs
from twolink_gym.riglog import RigLog, condition_log

WINDOW_S = 0.5
"""Length of the simulation windows [s]."""
RK4_STEPS = 4
"""RK4 steps per logged row."""


@dataclass(frozen=True)
class Model:
    """A rigid two-link arm in base parameters: ``z`` (Z1, Z2, Z3, P1, P2) [kg m^2, kg m],
    per joint ``viscous`` [N m s/rad] and ``coulomb`` [N m], ``L1`` [m], and the Coulomb law:
    ``"atan"`` (``coulomb * atan(100 dq)``, the builders') or ``"smooth"`` (``coulomb *
    dq / sqrt(dq^2 + vc^2)``, the simulator's, with ``vc`` [rad/s])."""

    z: np.ndarray
    viscous: np.ndarray
    coulomb: np.ndarray
    L1: float
    law: str
    vc: float = 0.01
    g: float = 9.81

    def friction(self, dq: np.ndarray) -> np.ndarray:
        """Joint friction torque [N m] at speeds ``dq`` (..., 2)."""
        shape = (np.arctan(100.0 * dq) if self.law == "atan"
                 else smooth_sign(dq, self.vc))
        return self.viscous * dq + self.coulomb * shape

    def _terms(self, q: np.ndarray, dq: np.ndarray) -> tuple[np.ndarray, ...]:
        z1, z2, z3, p1, p2 = self.z
        h = self.L1 * p2
        c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
        s1, s12 = np.sin(q[..., 0]), np.sin(q[..., 0] + q[..., 1])
        m11, m12 = z1 + 2 * h * c2, z2 + h * c2
        # angles from the upward vertical (docs/design.md §1): V = g (P1 cos q1 + P2 cos q12)
        n1 = -h * s2 * (2 * dq[..., 0] * dq[..., 1] + dq[..., 1] ** 2) - self.g * (
            p1 * s1 + p2 * s12)
        n2 = h * s2 * dq[..., 0] ** 2 - self.g * p2 * s12
        f = self.friction(dq)
        return m11, m12, z3 + 0 * c2, n1 + f[..., 0], n2 + f[..., 1]

    def inverse(self, q: np.ndarray, dq: np.ndarray, ddq: np.ndarray) -> np.ndarray:
        """Joint torque [N m] (..., 2) producing the motion."""
        m11, m12, m22, n1, n2 = self._terms(q, dq)
        return np.stack([m11 * ddq[..., 0] + m12 * ddq[..., 1] + n1,
                         m12 * ddq[..., 0] + m22 * ddq[..., 1] + n2], -1)

    def forward(self, q: np.ndarray, dq: np.ndarray, tau: np.ndarray) -> np.ndarray:
        """Joint accelerations [rad/s^2] (..., 2) under the torque ``tau``."""
        m11, m12, m22, n1, n2 = self._terms(q, dq)
        r1, r2 = tau[..., 0] - n1, tau[..., 1] - n2
        det = m11 * m22 - m12 * m12
        return np.stack([(m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det], -1)


def read_model(path: str) -> dict[str, float]:
    """The builders' ``model_parameters.yml``: one ``name: number`` per line (their format;
    read here without a YAML library)."""
    out = {}
    for line in Path(path).read_text(encoding="utf-8").splitlines():
        key, sep, value = line.partition(":")
        if sep and key.strip() and value.strip():
            out[key.strip()] = float(value)
    need = {"I1", "I2", "Ir", "gr", "b1", "b2", "cf1", "cf2", "g", "l1", "l2", "m1", "m2",
            "r1", "r2", "tl1", "tl2"}
    if need - set(out):
        raise ValueError(f"{path}: missing {sorted(need - set(out))}")
    return out


def builders_model(p: dict[str, float]) -> Model:
    """The builders' YAML as a :class:`Model` (module docstring)."""
    gr, ir = p["gr"], p["Ir"]
    z = np.array([p["I1"] + p["I2"] + p["m2"] * p["l1"] ** 2 + (gr * gr + 1.0) * ir,
                  p["I2"] - gr * ir, p["I2"] + gr * gr * ir,
                  p["m1"] * p["r1"] + p["m2"] * p["l1"], p["m2"] * p["r2"]])
    return Model(z=z, viscous=np.array([p["b1"], p["b2"]]),
                 coulomb=np.array([p["cf1"], p["cf2"]]), L1=p["l1"], law="atan", g=p["g"])


def fitted_model(theta: np.ndarray, base: tg.Scenario) -> Model:
    """The nine fitted base parameters as a :class:`Model` (the simulator's Coulomb law)."""
    return Model(z=np.asarray(theta[:5], float), viscous=np.asarray(theta[5:7], float),
                 coulomb=np.asarray(theta[7:9], float), L1=base.arm.L1, law="smooth",
                 vc=base.actuator.coulomb_velocity, g=base.arm.g)


def _column(names: list[str], *choices: str) -> int:
    for c in choices:
        if c in names:
            return names.index(c)
    raise ValueError(f"none of the columns {choices} in {names}")


def read_rig_csv(path: str) -> RigLog:
    """A log of the module docstring's format, read as ``twolink identify`` reads one."""
    with open(path, encoding="utf-8") as f:
        names = [h.strip() for h in f.readline().split(",")]
    a = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    t = a[:, _column(names, "time", "t")]
    keep = np.concatenate([[True], np.diff(t) > 0])  # a duplicated timestamp: the later row
    a = a[keep]
    q = a[:, [_column(names, "pos_meas1", "pos1"), _column(names, "pos_meas2", "pos2")]]
    tau = a[:, [_column(names, "tau_meas1", "tau1"), _column(names, "tau_meas2", "tau2")]]
    return condition_log(RigLog(t=a[:, _column(names, "time", "t")], q=q, tau=tau,
                                source=Path(path).name), zero="down")


def base_scenario(p: dict[str, float], dt: float) -> tg.Scenario:
    """What a new user knows of the arm: the link lengths (the builders'), nominal masses of
    1 kg with the centres mid-link, no rotor or friction; exact sensing (an encoder), the
    builders' torque limits, the log's control period."""
    us = int(round(dt * 1e6))
    step = math.gcd(us, 250)
    return tg.get_scenario("paper").replace(
        name="real-arm-base",
        arm={"L1": p["l1"], "L2": p["l2"], "m1": 1.0, "m2": 1.0, "lc1": 0.5 * p["l1"],
             "lc2": 0.5 * p["l2"], "I1": 0.0, "I2": 0.0, "g": p["g"]},
        actuator={"enabled": True, "rotor_inertia": 0.0, "viscous": 0.0, "coulomb": 0.0,
                  "torque_limit": (p["tl1"], p["tl2"])},
        sensing={"mode": "exact"},
        timing={"control_period_us": us, "plant_step_us": step})


SMOOTHING = (3, 0.02)
"""The builders' smoothing of the derivatives: Butterworth order and cutoff [of Nyquist]."""


def torque_score(log: RigLog, model: Model) -> tuple[float, int]:
    """(sum of squared torque errors [N^2 m^2], their count) of ``model`` on ``log``'s
    segments (module docstring)."""
    b, a = signal.butter(*SMOOTHING)
    sse, n = 0.0, 0
    for seg in log.segments():
        dq = signal.filtfilt(b, a, np.gradient(seg.q, seg.t, axis=0), axis=0)
        ddq = signal.filtfilt(b, a, np.gradient(dq, seg.t, axis=0), axis=0)
        e = model.inverse(seg.q, dq, ddq) - seg.tau
        sse += float(np.sum(e * e))
        n += e.size
    return sse, n


def _start(t: np.ndarray, q: np.ndarray, k0: int, half: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = max(0, k0 - half), min(t.size, k0 + half + 1)
    x = t[lo:hi] - t[k0]
    c = np.linalg.lstsq(np.vander(x, 4, increasing=True), q[lo:hi], rcond=None)[0]
    return c[0], c[1]


def sim_score(log: RigLog, model: Model) -> tuple[float, int]:
    """(sum of squared angle errors [rad^2], their count) of ``model``'s 0.5 s windows on
    ``log``'s segments (module docstring); an arm that diverges counts pi per row."""
    sse, n = 0.0, 0
    for seg in log.segments():
        t, q, tau = seg.t, seg.q, seg.tau
        dt = seg.dt
        m = int(round(WINDOW_S / dt))
        starts = np.arange(0, t.size - m + 1, m)
        if starts.size == 0:
            continue
        half = max(3, int(round(0.03 / dt)))
        x0 = np.array([_start(t, q, int(k), half) for k in starts])
        x, v = x0[:, 0].copy(), x0[:, 1].copy()
        err = np.empty((starts.size, m, 2))
        err[:, 0] = x - q[starts]
        for k in range(m - 1):
            u = tau[starts + k]
            h = (t[starts + k + 1] - t[starts + k])[:, None] / RK4_STEPS
            for _ in range(RK4_STEPS):
                a1 = model.forward(x, v, u)
                a2 = model.forward(x + h / 2 * v, v + h / 2 * a1, u)
                a3 = model.forward(x + h / 2 * (v + h / 2 * a1), v + h / 2 * a2, u)
                a4 = model.forward(x + h * (v + h / 2 * a2), v + h * a3, u)
                x = x + h * v + h * h / 6 * (a1 + a2 + a3)
                v = v + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)
            err[:, k + 1] = x - q[starts + k + 1]
        with np.errstate(invalid="ignore"):
            err = np.where(np.isfinite(err) & (np.abs(err) < math.pi), err, math.pi)
        sse += float(np.sum(err * err))
        n += err.size
    return sse, n


def _scores(held: RigLog, model: Model) -> tuple[float, float]:
    st, nt = torque_score(held, model)
    ss, ns = sim_score(held, model)
    return math.sqrt(st / nt), math.sqrt(ss / ns)


def main() -> None:  # noqa: D103
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("logs", help="folder of the real arm's CSV logs (module docstring)")
    ap.add_argument("model", help="the builders' model_parameters.yml")
    ap.add_argument("--torque-weight", type=float, nargs="+", default=[1.0],
                    help="the torque weights to compare (default 1)")
    ap.add_argument("--out", default=None, help="a Markdown file to append the table to")
    ap.add_argument("--quick", action="store_true", help="score the builders' model only")
    args = ap.parse_args()
    p = read_model(args.model)
    logs = []
    for f in sorted(glob.glob(os.path.join(args.logs, "*.csv"))):
        try:
            logs.append(read_rig_csv(f))
        except ValueError as exc:
            print(f"left out {Path(f).name}: {exc}")
    builders = builders_model(p)
    period = logs[0].conditioning.period if logs[0].conditioning else logs[0].dt
    base = base_scenario(p, period)
    print(f"{len(logs)} logs; the builders' base parameters {np.round(builders.z, 4)}")
    rows: list[dict[str, Any]] = []
    for k, held in enumerate(logs):
        row: dict[str, Any] = {"log": held.source, "builders": _scores(held, builders)}
        if not args.quick:
            others = [st.log for st in read_logs([lg for i, lg in enumerate(logs) if i != k],
                                                 [held])[0]]
            for tw in args.torque_weight:
                t0 = time.perf_counter()
                fit = fit_rigid(others, base, torque_weight=tw)
                row[f"s{tw:g}"] = time.perf_counter() - t0
                row["ls"] = _scores(held, fitted_model(fit.linear.theta, base))
                row[f"tw={tw:g}"] = _scores(held, fitted_model(fit.theta, base))
        rows.append(row)
        print(" ".join(f"{key}={val[0]:.3f}/{val[1]:.3f}" if isinstance(val, tuple) else
                       f"{key}={val}" if isinstance(val, str) else f"{key}={val:.1f}s"
                       for key, val in row.items()), flush=True)
    keys = [key for key in rows[0] if isinstance(rows[0][key], tuple)]
    mean = {key: tuple(float(np.mean([r[key][i] for r in rows])) for i in range(2))
            for key in keys}
    print("mean over the folds, torque [N m] / simulation [rad]: "
          + "  ".join(f"{key} {v[0]:.3f} / {v[1]:.3f}" for key, v in mean.items()))
    if args.out:
        _write(args, rows, mean)


def _write(args: argparse.Namespace, rows: list[dict[str, Any]],
           mean: dict[str, tuple[float, ...]]) -> None:
    path = output_file(args.out, "--out", suffix=".md", create_folder=False)
    keys = list(mean)
    lines = [f"\n### Real arm, leave one log out ({datetime.date.today()})", "",
             f"`python benchmarks/bench_identify_real.py LOGS MODEL.yml --torque-weight "
             f"{' '.join(f'{w:g}' for w in args.torque_weight)}`; torque RMS [N m] / "
             "simulation RMS over 0.5 s windows [rad] on the held-out log:", "",
             "| held-out log | " + " | ".join(keys) + " |",
             "|---|" + "---:|" * len(keys)]
    for r in rows:
        lines.append(f"| {r['log']} | " + " | ".join(f"{r[key][0]:.3f} / {r[key][1]:.3f}"
                                                   for key in keys) + " |")
    lines.append("| **mean** | " + " | ".join(f"**{mean[key][0]:.3f} / {mean[key][1]:.3f}**"
                                                for key in keys) + " |")
    old = Path(path).read_text(encoding="utf-8") if Path(path).exists() else ""
    atomic_write_text(path, old + "\n".join(lines) + "\n", name="--out")


if __name__ == "__main__":
    main()
