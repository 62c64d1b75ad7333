r"""The real-time runner beside the exported law: :func:`export_runner` (docs/deploy.md).

``twolink export`` calls it after writing the law (or the residual controller) into a
folder, which then also holds:

- ``twolink_run.c`` -- the loop: absolute deadlines on ``CLOCK_MONOTONIC``
  (``clock_nanosleep``), ``SCHED_FIFO`` and ``mlockall`` where permitted, the law fed every
  new sensor sample and called every control period, the torque limited again, the log in
  the rig-log format (:mod:`twolink_gym.riglog`) with a deadline-miss column, the statistics
  (latency p50 / p99 / max, overruns, samples lost), and the fail-safe stops (watchdog, end
  stops, non-finite angle, controller fault, SIGINT/SIGTERM), each with zero torque at once
  and its exit code (the file's first comment lists them);
- ``twolink_rig.h`` -- the rig behind one small I/O interface (open, read samples with their
  time, write torque, close) and its two implementations, ``rig_udp.c`` (protocol v1,
  :mod:`twolink_gym.rig.protocol`) and ``rig_stub.c`` (a documented skeleton for one's own
  drives);
- ``twolink_run_config.h`` -- generated: the periods, the watchdog's N
  (``TWOLINK_RUN_WATCHDOG_PERIODS``), the software end stops per joint
  (``TWOLINK_RUN_Q<j>_MIN/_MAX``: the reference's range over :data:`END_STOP_SPAN` seconds,
  widened by :data:`END_STOP_MARGIN` rad), the runner's torque limit (the law's), each an
  ``#ifndef`` so that ``make CPPFLAGS=-DTWOLINK_RUN_WATCHDOG_PERIODS=4`` overrides it;
- ``twolink_reference.h`` / ``.c`` -- generated: the reference ``q_d(t)``, ``dq_d(t)``,
  ``ddq_d(t)`` [rad, rad/s, rad/s^2] of the trajectory, operation for operation as the
  simulator's compiled :func:`twolink_gym.trajectories.traj_terms` (Cephes' sin/cos of
  :mod:`twolink_gym.trig`), so a lockstep run reproduces ``twolink simulate`` bit for bit;
- ``Makefile`` -- ``make`` builds ``twolink_run`` (C99 + POSIX, ``-lm``; always
  ``-std=c99 -ffp-contract=off``), ``make twolink_run_stub`` the runner over ``rig_stub.c``.

The control instant of step k is ``t_k = (k N_c) h`` [s] (the plant step h and the control
period in plant steps N_c, as the kernel computes ``tick * h``).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from importlib.resources import files
from pathlib import Path
from typing import Any

import numpy as np

from .. import layout as L
from ..errors import InputError
from ..files import atomic_write_text, ensure_dir
from ..scenarios import Scenario, get_scenario
from ..trajectories import (
    KIND_FOURIER,
    KIND_MIN_JERK,
    KIND_SINUSOID,
    KIND_STEP,
    Trajectory,
    make_trajectory,
)
from .c_controller import sincos_source
from .cbuild import BUILD_FLAGS
from .clit import c_literal

__all__ = ["RUNNER_FILES", "END_STOP_MARGIN", "END_STOP_SPAN", "WATCHDOG_PERIODS",
           "EXIT_CODES", "ExportedRunner", "export_runner", "reference_source", "end_stops"]

STATIC_FILES = ("twolink_run.c", "twolink_rig.h", "rig_udp.c", "rig_stub.c")
"""The runner's files that are the same in every export (``export/runtime``)."""
RUNNER_FILES = (*STATIC_FILES, "twolink_run_config.h", "twolink_reference.h",
                "twolink_reference.c", "Makefile")
"""Every file :func:`export_runner` writes."""

END_STOP_MARGIN = 1.0
"""The end stops' margin beyond the reference's range [rad]."""
END_STOP_SPAN = 60.0
"""The time over which the reference's range is taken [s]."""
WATCHDOG_PERIODS = 8
"""The watchdog's default N: control periods without a fresh sample before the stop."""
LOCKSTEP_TIMEOUT_MS = 5000
"""How long the runner waits for a lockstep rig's samples [ms]."""
PRIORITY = 80
"""The SCHED_FIFO priority the runner asks for."""

EXIT_CODES = {0: "ran the duration", 2: "bad arguments", 3: "no rig (cannot reach it, or it "
              "refused the runner's periods)", 4: "watchdog: no fresh sample for N periods",
              5: "angle non-finite or beyond an end stop", 6: "controller fault",
              7: "the rig stopped (BYE or ERROR) before the end", 8: "I/O error",
              130: "SIGINT", 143: "SIGTERM"}
"""The runner's exit codes (``twolink_run.c``'s first comment, docs/deploy.md)."""


def _lit(x: float) -> str:
    return c_literal(float(x), False)


def reference_source(trajectory: Trajectory) -> tuple[str, str]:
    """``twolink_reference.h`` and ``.c`` for ``trajectory``: ``void twolink_reference(double
    t, double qd[2], double dqd[2], double ddqd[2])``, the kernel's
    :func:`~twolink_gym.trajectories.traj_terms` in the same operations (a sinusoid, a
    Fourier series, a minimum-jerk move or a step; a Cartesian circle is refused)."""
    kind = int(trajectory.kind)
    p = [f"({_lit(v)})" if v < 0 else _lit(v) for v in trajectory.params()]
    two_pi = _lit(2.0 * math.pi)
    if kind == KIND_SINUSOID:
        body = f"""\
    /* q = o + A sin(w t + phi), dq = A w cos(.), ddq = -A w^2 sin(.), w = 2 pi f */
    const double w1 = {two_pi} * {p[4]};
    const double w2 = {two_pi} * {p[5]};
    double s1, c1, s2, c2;
    tl_sincos(w1 * t + {p[6]}, &s1, &c1);
    tl_sincos(w2 * t + {p[7]}, &s2, &c2);
    qd[0] = {p[0]} + {p[2]} * s1;
    qd[1] = {p[1]} + {p[3]} * s2;
    dqd[0] = {p[2]} * w1 * c1;
    dqd[1] = {p[3]} * w2 * c2;
    ddqd[0] = -{p[2]} * w1 * w1 * s1;
    ddqd[1] = -{p[3]} * w2 * w2 * s2;"""
    elif kind == KIND_FOURIER:
        lines = [f"    const double w = {p[0]};",
                 f"    double q1 = {p[1]}, q2 = {p[8]};",
                 "    double dq1 = 0.0, dq2 = 0.0, ddq1 = 0.0, ddq2 = 0.0;"]
        for k in (1, 2, 3):
            a1, b1, a2, b2 = p[2 * k], p[2 * k + 1], p[2 * k + 7], p[2 * k + 8]
            lines.append(f"""\
    {{ /* harmonic {k} */
        const double wk = {float(k)!r} * w;
        double sk, ck;
        tl_sincos(wk * t, &sk, &ck);
        q1 += {a1} * sk + {b1} * ck;
        q2 += {a2} * sk + {b2} * ck;
        dq1 += wk * ({a1} * ck - {b1} * sk);
        dq2 += wk * ({a2} * ck - {b2} * sk);
        ddq1 -= wk * wk * ({a1} * sk + {b1} * ck);
        ddq2 -= wk * wk * ({a2} * sk + {b2} * ck);
    }}""")
        lines.append("""\
    qd[0] = q1;
    qd[1] = q2;
    dqd[0] = dq1;
    dqd[1] = dq2;
    ddqd[0] = ddq1;
    ddqd[1] = ddq2;""")
        body = "    /* q_j = c_j + sum_k a_jk sin(k w t) + b_jk cos(k w t), k = 1..3 */\n" + \
            "\n".join(lines)
    elif kind == KIND_MIN_JERK:
        body = f"""\
    /* s = clip((t - t0) / D, 0, 1), sigma = 10 s^3 - 15 s^4 + 6 s^5 */
    const double dur = {p[5]};
    double s = (t - {p[4]}) / dur;
    double u, sig, dsig, ddsig;
    const double d1 = {p[2]} - {p[0]}, d2 = {p[3]} - {p[1]};
    s = s > 0.0 ? s : 0.0; /* max(0.0, s) */
    s = s < 1.0 ? s : 1.0; /* min(1.0, s) */
    u = 1.0 - s;
    sig = s * s * s * (10.0 + s * (-15.0 + 6.0 * s));
    dsig = 30.0 * s * s * u * u / dur;
    ddsig = 60.0 * s * u * (1.0 - 2.0 * s) / (dur * dur);
    qd[0] = {p[0]} * (1.0 - sig) + {p[2]} * sig;
    qd[1] = {p[1]} * (1.0 - sig) + {p[3]} * sig;
    dqd[0] = d1 * dsig;
    dqd[1] = d2 * dsig;
    ddqd[0] = d1 * ddsig;
    ddqd[1] = d2 * ddsig;"""
    elif kind == KIND_STEP:
        body = f"""\
    const int after = !(t < {p[4]});
    qd[0] = after ? {p[2]} : {p[0]};
    qd[1] = after ? {p[3]} : {p[1]};
    dqd[0] = dqd[1] = 0.0;
    ddqd[0] = ddqd[1] = 0.0;"""
    else:
        raise InputError(f"trajectory: the runner computes a sinusoid, a Fourier series, a "
                         f"minimum-jerk move or a step; got {trajectory.name!r}")
    desc = _describe(trajectory)
    header = f"""\
/* twolink_reference.h -- generated by twolink_gym.export.runner; do not edit.
 * The reference: {desc}. */
#ifndef TWOLINK_REFERENCE_H
#define TWOLINK_REFERENCE_H

/* q_d(t) [rad], dq_d(t) [rad/s], ddq_d(t) [rad/s^2] at t [s], as the simulator computes them
 * (twolink_gym.trajectories.traj_terms), bit for bit. */
void twolink_reference(double t, double qd[2], double dqd[2], double ddqd[2]);

#endif /* TWOLINK_REFERENCE_H */
"""
    needs_trig = kind in (KIND_SINUSOID, KIND_FOURIER)
    trig = ("\n" + sincos_source(False)) if needs_trig else ""
    source = f"""\
/* twolink_reference.c -- generated by twolink_gym.export.runner; do not edit.
 * The reference: {desc}; the operations of twolink_gym.trajectories.traj_terms in their
 * order (built with -ffp-contract=off it gives the simulator's values bit for bit). */
#include <math.h>

#include "twolink_reference.h"
{trig}
void twolink_reference(double t, double qd[2], double dqd[2], double ddqd[2])
{{
{body}
}}
"""
    return header, source


def _describe(trajectory: Trajectory) -> str:
    d = trajectory.to_dict()
    text = ", ".join(f"{k} {v}" for k, v in d.items() if k != "kind")
    return f"{d.get('kind', trajectory.name)} ({text})".replace("*/", "* /")


def end_stops(trajectory: Trajectory, q0: np.ndarray | None = None,
              margin: float = END_STOP_MARGIN, span: float = END_STOP_SPAN) -> np.ndarray:
    """The default software end stops (2, 2) [rad]: per joint (min, max) of the reference
    over ``[0, span]`` s (at 1 ms) and of the start ``q0``, widened by ``margin``."""
    qd = trajectory.evaluate(np.arange(0.0, span, 1e-3))[0]
    if q0 is not None:
        qd = np.vstack([qd, np.asarray(q0, dtype=np.float64).reshape(1, 2)])
    return np.stack([qd.min(axis=0) - margin, qd.max(axis=0) + margin], axis=1)


def _config(scen: Scenario, controller: str, residual: bool, trajectory: Trajectory,
            stops: np.ndarray, tick: float) -> str:
    step = scen.plant_step_us
    ctrl_ticks = scen.timing.control_period_us // step
    tmax = scen.torque_limit

    def limit(j: int) -> str:
        return _lit(tmax[j]) if math.isfinite(tmax[j]) else "HUGE_VAL"

    macros = [
        ("TWOLINK_RUN_WATCHDOG_PERIODS", str(WATCHDOG_PERIODS),
         "control periods without a fresh sample before the watchdog stops the run"),
        ("TWOLINK_RUN_Q1_MIN", _lit(stops[0, 0]), "software end stops [rad]: the reference's "
         f"range over {END_STOP_SPAN:g} s +- {END_STOP_MARGIN:g} rad"),
        ("TWOLINK_RUN_Q1_MAX", _lit(stops[0, 1]), ""),
        ("TWOLINK_RUN_Q2_MIN", _lit(stops[1, 0]), ""),
        ("TWOLINK_RUN_Q2_MAX", _lit(stops[1, 1]), ""),
        ("TWOLINK_RUN_TORQUE_LIMIT_1", limit(0), "the runner's own torque limit [N m] (the "
         "law's)"),
        ("TWOLINK_RUN_TORQUE_LIMIT_2", limit(1), ""),
        ("TWOLINK_RUN_LOCKSTEP_TIMEOUT_MS", str(LOCKSTEP_TIMEOUT_MS),
         "the watchdog against a lockstep rig [ms]"),
        ("TWOLINK_RUN_START_TIMEOUT_S", "10.0", "how long to wait for the rig's START [s]"),
        ("TWOLINK_RUN_PRIORITY", str(PRIORITY), "the SCHED_FIFO priority asked for"),
    ]
    lines = []
    for name, value, doc in macros:
        if doc:
            lines.append(f"/* {doc} */")
        lines.append(f"#ifndef {name}\n#define {name} {value}\n#endif")
    ref = _describe(trajectory).replace("\\", "/").replace('"', "'")
    return f"""\
/* twolink_run_config.h -- generated by twolink_gym.export.runner for the {controller}
 * controller on scenario '{scen.name}'. The #ifndef values may be overridden at build time:
 *   make CPPFLAGS='-DTWOLINK_RUN_WATCHDOG_PERIODS=4 -DTWOLINK_RUN_Q1_MIN=0.2'
 */
#ifndef TWOLINK_RUN_CONFIG_H
#define TWOLINK_RUN_CONFIG_H

#include <math.h>

#define TWOLINK_RUN_CONTROLLER "{controller}"
#define TWOLINK_RUN_REFERENCE "{ref}"
#define TWOLINK_RUN_HAS_RESIDUAL {int(residual)} /* 1: the exported residual agent is built in */
#define TWOLINK_RUN_CONTROL_NS {scen.timing.control_period_us * 1000}LL /* control period */
#define TWOLINK_RUN_SENSE_NS {scen.sensing.period_us * 1000}LL /* sensing period [ns] */
/* the control instant of step k: t_k = (k TWOLINK_RUN_CONTROL_TICKS) TWOLINK_RUN_TICK_S [s],
 * as the simulator computes tick * h */
#define TWOLINK_RUN_TICK_S {_lit(tick)}
#define TWOLINK_RUN_CONTROL_TICKS {ctrl_ticks}

{chr(10).join(lines)}

#endif /* TWOLINK_RUN_CONFIG_H */
"""


def _makefile(residual: bool) -> str:
    law = "twolink_controller.c twolink_reference.c" + (" twolink_residual.c" if residual
                                                         else "")
    heads = ("twolink_controller.h twolink_reference.h twolink_rig.h twolink_run_config.h"
             + (" twolink_residual.h" if residual else ""))
    essential = " ".join(f for f in BUILD_FLAGS if f != "-O2")
    return f"""\
# Makefile -- the real-time runner (docs/deploy.md, "Run it on the rig"). Generated by
# twolink_gym.export.runner.
#   make                   twolink_run over UDP (rig_udp.c: protocol v1)
#   make twolink_run_stub  the runner over rig_stub.c (fill it in for your own drives)
#   make clean
# C99 + POSIX, libm only. TWOLINK_FLAGS keep the simulator's rounding (no fused
# multiply-add); CFLAGS and CPPFLAGS are yours (e.g. CPPFLAGS=-DTWOLINK_RUN_WATCHDOG_PERIODS=4).
CC ?= cc
TWOLINK_FLAGS = {essential}
CFLAGS ?= -O2 -Wall -Wextra
LDLIBS = -lm
LAW = {law}
HEADERS = {heads}

twolink_run: twolink_run.c rig_udp.c $(LAW) $(HEADERS)
\t$(CC) $(TWOLINK_FLAGS) $(CFLAGS) $(CPPFLAGS) -o $@ twolink_run.c rig_udp.c $(LAW) \\
\t\t$(LDFLAGS) $(LDLIBS)

twolink_run_stub: twolink_run.c rig_stub.c $(LAW) $(HEADERS)
\t$(CC) $(TWOLINK_FLAGS) $(CFLAGS) $(CPPFLAGS) -o $@ twolink_run.c rig_stub.c $(LAW) \\
\t\t$(LDFLAGS) $(LDLIBS)

clean:
\trm -f twolink_run twolink_run_stub

.PHONY: clean
"""


@dataclass(frozen=True)
class ExportedRunner:
    """What :func:`export_runner` wrote: ``folder``, ``paths`` by file name, ``sources`` (the
    ``.c`` files of ``twolink_run`` over UDP, law included, in build order), ``residual``
    (the residual agent built in), ``end_stops`` (2, 2) [rad], ``build_command`` (``make``)."""

    folder: Path
    paths: dict[str, Path]
    sources: tuple[Path, ...]
    residual: bool
    end_stops: np.ndarray
    build_command: str = "make"


def export_runner(out: str | os.PathLike[str], controller: str,
                  scenario: str | Scenario | os.PathLike[str] = "paper",
                  trajectory: Any = None, *, residual: bool = False) -> ExportedRunner:
    """Write the runner (module docstring) into ``out``, beside the law already exported
    there (``twolink_controller.h/.c``; with ``residual=True`` also ``twolink_residual.h/.c``).

    ``controller`` names the law (for the runner's messages); ``scenario`` gives the periods,
    the plant step and the torque limit; ``trajectory`` the reference (a name, a
    :class:`~twolink_gym.trajectories.Trajectory` or None for the default sinusoid). Returns
    the :class:`ExportedRunner`.
    """
    folder = ensure_dir(out, "out")
    scen = get_scenario(scenario)
    traj = make_trajectory(trajectory)
    if scen.sensing.mode != "hall":
        raise InputError(f"scenario {scen.name!r} uses exact sensing: the runner reads Hall "
                         "samples")
    for need in ("twolink_controller.h", "twolink_controller.c") + (
            ("twolink_residual.h", "twolink_residual.c") if residual else ()):
        if not (folder / need).is_file():
            raise InputError(f"out: {str(folder / need)!r} is missing: export the law into the "
                             "folder first")
    ref_h, ref_c = reference_source(traj)
    q0 = traj.evaluate(0.0)[0]
    stops = end_stops(traj, q0)
    tick = float(scen.kernel_config()[0][L.F_DT])  # the kernel's plant step h [s]
    texts = {name: files(__package__).joinpath("runtime", name).read_text(encoding="utf-8")
             for name in STATIC_FILES}
    texts["twolink_run_config.h"] = _config(scen, controller, residual, traj, stops, tick)
    texts["twolink_reference.h"] = ref_h
    texts["twolink_reference.c"] = ref_c
    texts["Makefile"] = _makefile(residual)
    paths = {name: atomic_write_text(folder / name, text, name="out")
             for name, text in texts.items()}
    srcs = [paths["twolink_run.c"], paths["rig_udp.c"], folder / "twolink_controller.c",
            paths["twolink_reference.c"]]
    if residual:
        srcs.append(folder / "twolink_residual.c")
    return ExportedRunner(folder=folder, paths=paths, sources=tuple(srcs), residual=residual,
                          end_stops=stops)
