"""The whole residual controller of a trained ``Residual-v0`` agent as dependency-free C99.

:func:`export_residual` writes ``twolink_residual.h`` / ``twolink_residual.c`` beside the base
controller's ``twolink_controller.h`` / ``.c`` (written by
:func:`twolink_gym.export.export_controller` with the env's controller, gains and scenario).
Together they run, on the target, what the env runs in the simulator:

- every **sensing period** (1 ms on the built-in scenarios) the caller hands over the sensed
  joint angles [rad]: ``twolink_residual_sense`` (the base controller's Hall quantisation,
  backward-difference velocity and filters);
- every **control period** (1.25 ms) ``twolink_residual_control`` returns the torque [N m]:
  the base controller's torque command (before the actuator limit) plus the held residual
  torque, then the actuator limit -- the simulator's ``BatchSimulator.set_residual`` order;
- every ``TWOLINK_RESIDUAL_DECISION_PERIOD`` control steps (the env's ``decision_period``,
  counted from ``twolink_residual_init``, the first one at the first call) the residual is
  recomputed before the torque: the observation of the env (the measured angles and
  velocities the base controller reads at this step, the errors on them, the reference and its
  derivatives, the preview ``q_d(t + p) - q_d(t)``, the torque applied at the previous control
  step, 0 after init; each divided by the env's scale and clipped to
  ``[-TWOLINK_RESIDUAL_OBS_CLIP, TWOLINK_RESIDUAL_OBS_CLIP]``, a NaN as 0, stored as
  ``float`` as the env's float32 observation), the network (its weights as ``const`` arrays),
  the action in [-1, 1] through the env's first-order low-pass ``y += alpha (a - y)``
  (``alpha = 1 - exp(-2 pi f_c K T_c)``, once per decision; ``y = 0`` at init), times the
  residual scale [N m per unit action].

The C API (no heap, no mutable globals, only ``<math.h>``; the state is caller-owned;
``twolink_real`` is the base controller's real, ``double`` or ``float``)::

    size_t twolink_residual_state_size(void);
    void twolink_residual_init(twolink_residual_state *s, const twolink_real q0[2],
                               const twolink_real dq0[2]);
    void twolink_residual_sense(twolink_residual_state *s, const twolink_real q_sensed[2]);
    void twolink_residual_control(twolink_residual_state *s, const twolink_real qd[2],
                                  const twolink_real dqd[2], const twolink_real ddqd[2],
                                  const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                                  twolink_real tau[2]);
    void twolink_residual_preview_times(double p[TWOLINK_RESIDUAL_N_PREVIEW]);  /* [s] */
    void twolink_residual_observe(const twolink_residual_state *s, const twolink_real qd[2],
                                  const twolink_real dqd[2], const twolink_real ddqd[2],
                                  const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                                  float obs[TWOLINK_RESIDUAL_N_OBS]);
    void twolink_residual_policy(const float obs[TWOLINK_RESIDUAL_N_OBS],
                                 twolink_real action[2]);

``qd``, ``dqd``, ``ddqd`` are the reference [rad, rad/s, rad/s^2] at the control instant t;
``qd_preview[2 i + j]`` is joint j's reference angle [rad] at ``t + p_i``, ``p_i`` the preview
times of ``twolink_residual_preview_times`` (the caller knows its trajectory; it is not
embedded). The torque comes from the base controller's ``twolink_control_residual`` (law +
residual, then the limit; zero after a fault, see ``twolink_controller.h``).
``twolink_residual_observe`` and ``twolink_residual_policy`` are the two halves of a decision,
for tests and logging. The call order is the base controller's: init before t = 0, then sense
at t = 0 and every sensing instant, control at t = 0 and every control instant, sense first.

Precision: with ``float32=False`` everything is double except the observation, rounded to
``float`` as the env's float32 observation is, and the network's ``float`` weights (exact);
the network runs in double and its action is rounded to ``float``, as the env receives it
from a float32 policy. Driven by this network, the env and the C give the same torques bit
for bit (built with :data:`~twolink_gym.export.cbuild.BUILD_FLAGS`: no fused
multiply-add); against the torch actor the action differs by float32 round-off (about 1e-6),
which the closed loop (Hall quantisation, the switching law) turns into metric differences of
a few per cent over 10 s, as large as torch's own change with the evaluation batch size.
With ``float32=True`` the observation, network, filter and base controller run in ``float``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..controllers import KernelController
from ..envs.config import EnvConfig
from ..envs.engine import Engine
from ..envs.observation import (
    OBS_CLIP,
    OBS_DDQ_D,
    OBS_DE_MEAS,
    OBS_DQ_D,
    OBS_DQ_MEAS,
    OBS_E_MEAS,
    OBS_PREVIEW,
    OBS_Q_D,
    OBS_Q_MEAS,
    obs_torque_offset,
)
from ..errors import InputError
from ..files import atomic_write_text, ensure_dir
from .c_controller import ExportedController, export_controller
from .clit import c_literal
from .policy import MLPPolicy

__all__ = ["ResidualExport", "export_residual", "residual_settings", "RESIDUAL_HEADER",
           "RESIDUAL_SOURCE"]

RESIDUAL_HEADER = "twolink_residual.h"
"""File name of the residual controller's header."""

RESIDUAL_SOURCE = "twolink_residual.c"
"""File name of the residual controller's source."""


@dataclass(frozen=True)
class ResidualSettings:
    """What the C needs of a residual env, read from its :class:`EnvConfig` and engine.

    ``scales``: the observation's scales (its layout's units: rad, rad/s, rad/s^2, N m);
    ``preview``: preview times [s]; ``decision_period``: control steps per decision;
    ``control_period`` [s]; ``alpha``: the action filter's gain per decision (None: no
    filter); ``residual_scale`` [N m per unit action]; ``controller``: the base controller
    (with its gains and model); ``config``: the env's settings.
    """

    scales: tuple[float, ...]
    preview: tuple[float, ...]
    decision_period: int
    control_period: float
    alpha: float | None
    residual_scale: float
    controller: KernelController
    config: EnvConfig


@dataclass(frozen=True)
class ResidualExport:
    """What :func:`export_residual` wrote: ``paths`` (controller .h, .c, residual .h, .c),
    ``settings`` and the base controller's :class:`~twolink_gym.export.ExportedController`
    ``base`` (its folder also holds its ``example.c`` and ``README.txt``)."""

    paths: tuple[Path, ...]
    settings: ResidualSettings
    base: ExportedController

    @property
    def sources(self) -> tuple[Path, ...]:
        """The two ``.c`` files to compile."""
        return tuple(p for p in self.paths if p.suffix == ".c")


def residual_settings(env_settings: Mapping[str, Any]) -> ResidualSettings:
    """The C-relevant settings of the ``Residual-v0`` env built from ``env_settings`` (its
    keyword arguments, e.g. an agent's ``env_kwargs``); ``ValueError`` for bad ones."""
    if not isinstance(env_settings, Mapping):
        raise InputError(f"env_settings must be a dict of Residual-v0 keyword arguments, got "
                         f"{type(env_settings).__name__}")
    cfg = EnvConfig.build("residual", dict(env_settings))
    eng = Engine(cfg, 1, parallel=False)
    n_prev = len(cfg.preview)
    if eng.layout.size != obs_torque_offset(n_prev) + 2:
        raise AssertionError("the observation layout is not the one this exporter writes")
    period = eng.K * eng.control_period
    alpha = (None if cfg.action_filter_hz is None
             else 1.0 - math.exp(-2.0 * math.pi * cfg.action_filter_hz * period))
    return ResidualSettings(scales=tuple(float(s) for s in eng.layout.scales),
                            preview=tuple(float(p) for p in cfg.preview),
                            decision_period=int(eng.K), control_period=float(eng.control_period),
                            alpha=alpha, residual_scale=float(cfg.residual_scale),
                            controller=eng.base_controller, config=cfg)


def export_residual(policy: MLPPolicy, env_settings: Mapping[str, Any],
                    out: str | os.PathLike[str], *, float32: bool = False) -> ResidualExport:
    """Write the residual controller (base controller + ``policy``) as C99 into ``out``.

    ``policy`` maps the env's observation to the action in [-1, 1]^2; ``env_settings`` are the
    keyword arguments of the ``Residual-v0`` env it was trained on (an agent's ``env_kwargs``,
    ``EnvConfig.to_dict()``); ``float32``: single-precision C. Writes
    ``twolink_controller.h/.c`` (the base controller) and ``twolink_residual.h/.c``; see the
    module docstring for the C API. ``ValueError`` for a policy that does not fit the env.
    """
    if not isinstance(policy, MLPPolicy):
        raise InputError(f"policy must be an MLPPolicy, got {type(policy).__name__}")
    st = residual_settings(env_settings)
    n_obs = len(st.scales)
    if policy.n_in != n_obs or policy.n_out != 2:
        raise InputError(f"policy takes {policy.n_in} inputs and gives {policy.n_out} "
                         f"actions; the env observes {n_obs} entries and acts on 2 joints")
    if not isinstance(float32, (bool, np.bool_)):
        raise InputError(f"float32 must be True or False, got {float32!r}")
    folder = ensure_dir(out, "out")
    cfg = st.config
    base = export_controller(st.controller, None, cfg.scenario, folder, float32=bool(float32),
                             source="the residual agent's env settings")
    h = atomic_write_text(folder / RESIDUAL_HEADER, _header(st, policy, bool(float32)), "out")
    c = atomic_write_text(folder / RESIDUAL_SOURCE, _source(st, policy, bool(float32)), "out")
    return ResidualExport(paths=(base.header, base.source, h, c), settings=st, base=base)


# --- the C text --------------------------------------------------------------------------------


def _f(x: np.floating[Any]) -> str:
    """A float literal that reads back to the float32 ``x`` exactly."""
    s = np.format_float_scientific(np.float32(x), unique=True, trim="-")
    return s + "f"


def _array(name: str, a: np.ndarray) -> str:
    flat = np.asarray(a, dtype=np.float32).ravel()
    items = [_f(v) for v in flat]
    lines = []
    for i in range(0, len(items), 8):
        lines.append("    " + ", ".join(items[i:i + 8]) + ",")
    return f"static const float {name}[{flat.size}] = {{\n" + "\n".join(lines) + "\n};\n"


def _header(st: ResidualSettings, policy: MLPPolicy, float32: bool) -> str:
    n_prev = len(st.preview)
    prec = "float32" if float32 else "double"
    return f"""\
/* twolink_residual.h -- the residual controller of a trained Residual-v0 agent: the base
 * controller (twolink_controller.h) plus the network, its observation builder, the action
 * filter and scale. Generated by twolink_gym.export.export_residual ({prec}); do not edit.
 *
 * Call twolink_residual_sense every sensing period with the sensed joint angles [rad] and
 * twolink_residual_control every control period ({st.control_period * 1e3:g} ms) with the
 * reference at the control instant t [rad, rad/s, rad/s^2] and its angles at t + p_i
 * (qd_preview[2 i + j], joint j, p_i from twolink_residual_preview_times) [rad]; it returns the
 * limited torque [N m]. The residual is recomputed every TWOLINK_RESIDUAL_DECISION_PERIOD
 * control steps, the first one at the first call after twolink_residual_init. */
#ifndef TWOLINK_RESIDUAL_H
#define TWOLINK_RESIDUAL_H

#include <stddef.h>
#include "twolink_controller.h"

#ifdef __cplusplus
extern "C" {{
#endif

#define TWOLINK_RESIDUAL_N_OBS {len(st.scales)}
#define TWOLINK_RESIDUAL_N_PREVIEW {n_prev}
#define TWOLINK_RESIDUAL_DECISION_PERIOD {st.decision_period}
#define TWOLINK_RESIDUAL_OBS_CLIP {c_literal(OBS_CLIP, False)}
#define TWOLINK_RESIDUAL_SCALE {c_literal(st.residual_scale, False)} /* N m per unit action */

/* The caller-owned state: the base controller's, the filtered action y, the held residual
 * torque [N m], the torque applied at the last control step [N m] and the step in the
 * decision period. Read it, never write it. */
typedef struct twolink_residual_state {{
    twolink_state base;         /* the base controller's state (twolink_controller.h) */
    twolink_real y[2];          /* the filtered action, in [-1, 1] */
    twolink_real residual[2];   /* the held residual torque [N m] */
    twolink_real last_tau[2];   /* the torque applied at the last control step [N m] */
    int phase;                  /* control steps since the last decision (0: decide now) */
}} twolink_residual_state;

/* sizeof(twolink_residual_state), for callers that allocate it from another language. */
size_t twolink_residual_state_size(void);
/* Start (or restart) at the plant's angle q0 [rad] and velocity dq0 [rad/s]: the base
 * controller's twolink_init, no residual, the first decision at the next control call. */
void twolink_residual_init(twolink_residual_state *s, const twolink_real q0[2],
                           const twolink_real dq0[2]);
/* One Hall sample [rad] (the base controller's twolink_sense). */
void twolink_residual_sense(twolink_residual_state *s, const twolink_real q_sensed[2]);
/* The limited torque [N m] at one control instant: base law + residual, then the limit. */
void twolink_residual_control(twolink_residual_state *s, const twolink_real qd[2],
                              const twolink_real dqd[2], const twolink_real ddqd[2],
                              const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                              twolink_real tau[2]);
/* The preview times p_i [s] of qd_preview. */
void twolink_residual_preview_times(double p[TWOLINK_RESIDUAL_N_PREVIEW]);
/* The observation the network would see now (the env's, float as the env's float32). */
void twolink_residual_observe(const twolink_residual_state *s, const twolink_real qd[2],
                              const twolink_real dqd[2], const twolink_real ddqd[2],
                              const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                              float obs[TWOLINK_RESIDUAL_N_OBS]);
/* The network's action in [-1, 1] for an observation (rounded to float). */
void twolink_residual_policy(const float obs[TWOLINK_RESIDUAL_N_OBS], twolink_real action[2]);

#ifdef __cplusplus
}}
#endif

#endif /* TWOLINK_RESIDUAL_H */
"""


def _source(st: ResidualSettings, policy: MLPPolicy, float32: bool) -> str:
    n_prev = len(st.preview)
    tanh = "tanhf" if float32 else "tanh"
    sc = st.scales
    clip = c_literal(OBS_CLIP, float32)

    def entry(off: int, expr: str) -> str:
        return f"    obs[{off}] = (float)tlr_clean(({expr}) / {c_literal(sc[off], float32)});\n"

    obs = ["    twolink_real qm[2], dqm[2];\n",
           "    twolink_measured(&s->base, qm, dqm);\n"]
    for j in (0, 1):
        obs.append(entry(OBS_Q_MEAS + j, f"qm[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_DQ_MEAS + j, f"dqm[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_E_MEAS + j, f"qd[{j}] - qm[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_DE_MEAS + j, f"dqd[{j}] - dqm[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_Q_D + j, f"qd[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_DQ_D + j, f"dqd[{j}]"))
    for j in (0, 1):
        obs.append(entry(OBS_DDQ_D + j, f"ddqd[{j}]"))
    for p in range(n_prev):
        for j in (0, 1):
            obs.append(entry(OBS_PREVIEW + 2 * p + j, f"qd_preview[{2 * p + j}] - qd[{j}]"))
    to = obs_torque_offset(n_prev)
    for j in (0, 1):
        obs.append(entry(to + j, f"s->last_tau[{j}]"))

    arrays = []
    layers = []
    sizes = policy.sizes
    n_layers = len(policy.weights)
    width = max(sizes[1:-1], default=1)
    for i, (w, b) in enumerate(zip(policy.weights, policy.biases, strict=True)):
        arrays.append(_array(f"tlr_w{i}", w))
        arrays.append(_array(f"tlr_b{i}", b))
        act = "0" if i == n_layers - 1 else "1" if policy.activation == "relu" else "2"
        src = "x" if i == 0 else f"h{(i - 1) % 2}"
        dst = "y" if i == n_layers - 1 else f"h{i % 2}"
        layers.append(f"    tlr_layer(tlr_w{i}, tlr_b{i}, {w.shape[0]}, {w.shape[1]}, {src}, "
                      f"{dst}, {act});\n")
    scale = c_literal(st.residual_scale, float32)
    if st.alpha is None:
        filt = (f"        s->residual[0] = a[0] * {scale};\n"
                f"        s->residual[1] = a[1] * {scale};\n")
        alpha_doc = "off (the residual is the action times the scale)"
    else:
        a_lit = c_literal(st.alpha, float32)
        filt = (f"        s->y[0] = s->y[0] + {a_lit} * (a[0] - s->y[0]); /* alpha */\n"
                f"        s->y[1] = s->y[1] + {a_lit} * (a[1] - s->y[1]);\n"
                f"        s->residual[0] = s->y[0] * {scale}; /* N m */\n"
                f"        s->residual[1] = s->y[1] * {scale};\n")
        alpha_doc = (f"{cfg_hz(st)} Hz, alpha = 1 - exp(-2 pi f_c K T_c) = {st.alpha:.17g} per "
                     "decision")
    preview = "".join(f"    p[{i}] = {c_literal(v, False)};\n" for i, v in enumerate(st.preview))
    out_fn = (f"        a = {tanh}(a); /* the squashed (tanh) output */\n" if policy.squash else
              "        a = a < -1 ? -1 : (a > 1 ? 1 : a); /* clipped to [-1, 1] */\n")
    act_name = {"relu": "ReLU", "tanh": "tanh"}[policy.activation]
    decision_ms = st.decision_period * st.control_period * 1e3
    hidden = (f"    twolink_real h0[{width}], h1[{width}];\n" if n_layers > 1 else "")
    unused = "    (void)h1;\n" if n_layers == 2 else ""
    return f"""\
/* {RESIDUAL_SOURCE} -- generated by twolink_gym.export.export_residual; do not edit.
 *
 * Network: {' -> '.join(str(s) for s in sizes)}, {act_name} hidden layers, {
 'tanh output' if policy.squash else 'output clipped to [-1, 1]'}; float weights.
 * Decision period: {st.decision_period} control steps ({decision_ms:g} ms).
 * Action filter: {alpha_doc}.
 * Residual scale: {st.residual_scale:g} N m per unit action, added before the torque limit.
 * Observation: the env's ({len(sc)} entries, each value / its scale, clipped to
 * [-{OBS_CLIP:g}, {OBS_CLIP:g}], NaN as 0, stored as float).
 * Built with -ffp-contract=off (no fused multiply-add) it rounds as the simulator does.
 */
#include <math.h>

#include "{RESIDUAL_HEADER}"

{"".join(arrays)}
/* clip(v, -clip, clip), NaN as 0 (twolink_gym.envs.observation) */
static twolink_real tlr_clean(twolink_real v)
{{
    const twolink_real c = {clip};
    if (!(v == v)) return 0;
    return v > c ? c : (v < -c ? -c : v);
}}

/* y = act(W x + b), W (n_out, n_in) row-major; act 0: none, 1: ReLU, 2: tanh */
static void tlr_layer(const float *w, const float *b, int n_out, int n_in,
                      const twolink_real *x, twolink_real *y, int act)
{{
    int i, j;
    for (i = 0; i < n_out; ++i) {{
        const float *row = w + (size_t)i * (size_t)n_in;
        twolink_real acc = (twolink_real)b[i];
        for (j = 0; j < n_in; ++j) acc += (twolink_real)row[j] * x[j];
        if (act == 1) acc = acc > 0 ? acc : 0;
        else if (act == 2) acc = {tanh}(acc);
        y[i] = acc;
    }}
}}

size_t twolink_residual_state_size(void)
{{
    return sizeof(twolink_residual_state);
}}

void twolink_residual_preview_times(double p[TWOLINK_RESIDUAL_N_PREVIEW])
{{
{preview}}}

void twolink_residual_init(twolink_residual_state *s, const twolink_real q0[2],
                           const twolink_real dq0[2])
{{
    int j;
    twolink_init(&s->base, q0, dq0);
    for (j = 0; j < 2; ++j) {{
        s->y[j] = 0;
        s->residual[j] = 0;
        s->last_tau[j] = 0;
    }}
    s->phase = 0;
}}

void twolink_residual_sense(twolink_residual_state *s, const twolink_real q_sensed[2])
{{
    twolink_sense(&s->base, q_sensed);
}}

void twolink_residual_observe(const twolink_residual_state *s, const twolink_real qd[2],
                              const twolink_real dqd[2], const twolink_real ddqd[2],
                              const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                              float obs[TWOLINK_RESIDUAL_N_OBS])
{{
{"".join(obs)}}}

void twolink_residual_policy(const float obs[TWOLINK_RESIDUAL_N_OBS], twolink_real action[2])
{{
    twolink_real x[TWOLINK_RESIDUAL_N_OBS], y[2];
{hidden}    int i;
{unused}    for (i = 0; i < TWOLINK_RESIDUAL_N_OBS; ++i) x[i] = (twolink_real)obs[i];
{"".join(layers)}    for (i = 0; i < 2; ++i) {{
        twolink_real a = y[i];
        volatile float a32; /* volatile: GCC 12's vectoriser drops a plain (float) cast */
{out_fn}        a32 = (float)a; /* the action as the env receives it: float32 */
        action[i] = (twolink_real)a32;
    }}
}}

void twolink_residual_control(twolink_residual_state *s, const twolink_real qd[2],
                              const twolink_real dqd[2], const twolink_real ddqd[2],
                              const twolink_real qd_preview[2 * TWOLINK_RESIDUAL_N_PREVIEW],
                              twolink_real tau[2])
{{
    if (s->phase == 0) {{ /* a decision: observe, act, filter, scale */
        float obs[TWOLINK_RESIDUAL_N_OBS];
        twolink_real a[2];
        twolink_residual_observe(s, qd, dqd, ddqd, qd_preview, obs);
        twolink_residual_policy(obs, a);
{filt}    }}
    twolink_control_residual(&s->base, qd, dqd, ddqd, s->residual, tau);
    s->last_tau[0] = tau[0];
    s->last_tau[1] = tau[1];
    s->phase = s->phase + 1 == TWOLINK_RESIDUAL_DECISION_PERIOD ? 0 : s->phase + 1;
}}
"""


def cfg_hz(st: ResidualSettings) -> str:
    """The action filter's cutoff [Hz] as text."""
    hz = st.config.action_filter_hz
    return "off" if hz is None else f"{hz:g}"
