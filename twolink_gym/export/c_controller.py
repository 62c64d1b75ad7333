r"""The controller as dependency-free C99: :func:`export_controller` (docs/design.md §2-§3).

One call writes, into a folder:

- ``twolink_controller.h`` -- the API, the ``twolink_state`` struct (all state the controller
  has, owned by the caller) and the timing of the scenario as macros;
- ``twolink_controller.c`` -- the sensing chain exactly as the simulator models it for the
  scenario (backward-difference velocity of the Hall-sampled angle at the sensing period, the
  scenario's 2nd-order filter with its ZOH or Tustin coefficients computed here by
  :func:`twolink_gym.sensing.design_lowpass`, the angle filter when the scenario uses it), the
  control law, the model-based torque map :math:`\tau = \hat M U + \hat c + \hat G` with the
  controller's model of the arm, the torque limit and the kernel's non-finite checks;
- ``example.c`` -- a small loop that builds with the one command in its first comment (also
  in ``README.txt``) and runs;
- ``README.txt`` -- the call order, the build command and where the numbers came from.

The C is generated from the formulas of :mod:`twolink_gym.controllers`,
:mod:`twolink_gym.dynamics` and :mod:`twolink_gym.sensing` in the kernel's operation order,
so driven as documented (``twolink_init`` before t = 0 with the plant's start, then
``twolink_sense`` at t = 0 and every sensing instant and ``twolink_control`` at t = 0 and
every control instant, sensing first where both fall on one instant) it gives the kernel's
torques bit for bit in double precision when built without floating-point contraction
(``-ffp-contract=off``, which ``-std=c99`` implies for GCC). ``float32=True`` makes every real
``float`` (same names).

The API (more functions may follow; these are fixed)::

    size_t twolink_state_size(void);
    void twolink_init(twolink_state *s, const double q0[2], const double dq0[2]);
    void twolink_sense(twolink_state *s, const double q_sensed[2]);
    void twolink_control(twolink_state *s, const double qd[2], const double dqd[2],
                         const double ddqd[2], double tau[2]);

plus ``twolink_control_residual`` (a torque added before the limit, as the simulator adds
its injected residual, docs/design.md §9), ``twolink_fault``, ``twolink_measured``,
``twolink_sliding`` and ``twolink_real_size``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from .. import layout as L
from ..controllers import NSMC, KernelController, make_controller
from ..errors import InputError
from ..files import atomic_write_text, ensure_dir
from ..params import ArmParams, GainSet
from ..scenarios import Scenario, get_scenario
from ..trig import CEPHES_CONSTANTS
from .cbuild import BUILD_FLAGS, build_shared
from .clit import c_literal

__all__ = ["EXPORTABLE_CONTROLLERS", "ExportedController", "build_command", "controller_sources",
           "export_controller"]

EXPORTABLE_CONTROLLERS: tuple[str, ...] = ("ncsmc", "nsmc", "smc", "blsmc", "sta", "pd")
"""The controllers :func:`export_controller` writes as C: every one with gains."""

HEADER_NAME = "twolink_controller.h"
SOURCE_NAME = "twolink_controller.c"
EXAMPLE_NAME = "example.c"
README_NAME = "README.txt"

def build_command(compiler: str = "cc") -> str:
    """The one-line shell command that builds and runs ``example.c`` in the export folder."""
    return (f"{compiler} {' '.join(BUILD_FLAGS)} -o example {EXAMPLE_NAME} {SOURCE_NAME} -lm "
            "&& ./example")


# --- literals -----------------------------------------------------------------------------------


class _Real:
    """How the generated C spells reals: ``double`` or ``float`` (literals, math functions)."""

    def __init__(self, float32: bool) -> None:
        self.f32 = float32
        self.t = "float" if float32 else "double"

    def lit(self, x: float) -> str:
        """A C literal for ``x`` (:func:`~twolink_gym.export.clit.c_literal`): exact for
        double (shortest round trip), rounded for float."""
        return c_literal(x, self.f32)

    def fn(self, name: str) -> str:
        """The math function ``name`` of this precision (``sin`` or ``sinf``)."""
        return name + ("f" if self.f32 else "")

    def table(self, values: Any) -> str:
        return "{" + ", ".join(self.lit(v) for v in np.ravel(values)) + "}"


# --- the pieces of the C source -------------------------------------------------------------


def _gain_slots(ctrl: KernelController) -> dict[str, np.ndarray]:
    """Per-joint gains by name, as the kernel sees them (``kernel_params``: slot s of joint j at
    ``2 s + j``)."""
    cp = ctrl.kernel_params()
    gt = ctrl.gains_type
    assert gt is not None  # checked by the caller: the controller has gains
    return {name: cp[2 * s:2 * s + 2].copy() for s, name in enumerate(gt.names())}


@dataclass(frozen=True)
class _Spec:
    """Everything the generated C needs, from the controller and the scenario's kernel config."""

    name: str
    gains: dict[str, np.ndarray]
    alpha: float
    switch_on_surface: bool
    model: np.ndarray  # a1, a2, a3, g b1, g b2, coriolis mode (KernelController.model_params)
    arm: ArmParams  # the controller's model of the arm, for the comments
    ts: float  # sensing period [s]
    dt: float  # control period [s]
    res: float  # Hall resolution [rad]
    filt_vel: bool
    filt_ang: bool
    vf: np.ndarray
    vz: np.ndarray
    af: np.ndarray
    az: np.ndarray
    tmax: np.ndarray
    sense_us: int
    control_us: int


def _spec(ctrl: KernelController, scen: Scenario) -> _Spec:
    fcfg, icfg = scen.kernel_config()
    cp = ctrl.kernel_params()
    return _Spec(
        name=ctrl.name, gains=_gain_slots(ctrl),
        alpha=float(cp[10]) if isinstance(ctrl, NSMC) else 1.0,
        switch_on_surface=isinstance(ctrl, NSMC) and cp[11] > 0.5,
        model=ctrl.model_params(scen.controller_model),
        arm=ctrl.arm_model(scen.controller_model), ts=float(fcfg[L.F_TS]),
        dt=float(fcfg[L.F_TC]),
        res=float(fcfg[L.F_RES]), filt_vel=bool(icfg[L.I_FILT_VEL]),
        filt_ang=bool(icfg[L.I_FILT_ANG]), vf=fcfg[L.F_VF:L.F_VF + 5].copy(),
        vz=fcfg[L.F_VZ:L.F_VZ + 2].copy(), af=fcfg[L.F_AF:L.F_AF + 5].copy(),
        az=fcfg[L.F_AZ:L.F_AZ + 2].copy(), tmax=scen.torque_limit.copy(),
        sense_us=scen.sensing.period_us, control_us=scen.timing.control_period_us,
    )


_GAIN_DOC = {
    "k1": "k1 [1/s^2], Eq. (6)", "k2": "k2 [1/s], Eq. (6)",
    "Kr": "Kr [rad/s^2], switching gain, Eq. (11)", "mu1": "mu1 [1/s^2], Eq. (22)",
    "mu2": "mu2 [1/s], Eq. (22)", "lam": "lambda [1/s], surface s = de + lambda e",
    "K": "K [rad/s^2], switching gain", "phi": "phi [rad/s], boundary-layer width",
    "alpha": "alpha [(rad/s)^(1/2)/s]", "beta": "beta [rad/s^3]",
    "Kp": "Kp [N m/rad]", "Kd": "Kd [N m s/rad]",
}


def _provenance(spec: _Spec, scenario_name: str, source: str, version: str) -> str:
    return (f" * controller: {spec.name}; gains: {source}; scenario: {scenario_name}\n"
            f" * generated by twolink_gym {version} (twolink_gym.export.export_controller)")


def _header(spec: _Spec, r: _Real, prov: str) -> str:
    t = r.t
    tick = math.gcd(spec.sense_us, spec.control_us)
    return f"""\
/* {HEADER_NAME} -- the {spec.name} controller of twolink-gym as dependency-free C99.
{prov}
 *
 * Call order (the simulator's, docs/design.md section 2):
 *   twolink_init(&s, q0, dq0)   once, before t = 0, with the plant's start [rad, rad/s];
 *   twolink_sense(&s, q)        at t = 0 and every TWOLINK_SENSE_PERIOD_US, with the angle
 *                               as the Hall sensor delivers it (already quantised) [rad];
 *   twolink_control(&s, ...)    at t = 0 and every TWOLINK_CONTROL_PERIOD_US; the torque
 *                               [N m] is to be held until the next call.
 * Where both fall on one instant, sense first. All state is in the caller's twolink_state:
 * no heap, no globals; one struct per arm, any number of arms.
 * Reals are {t}{' (float32 export)' if r.f32 else ''}.
 */
#ifndef TWOLINK_CONTROLLER_H
#define TWOLINK_CONTROLLER_H

#include <stddef.h>

#ifdef __cplusplus
extern "C" {{
#endif

#define TWOLINK_SENSE_PERIOD_US {spec.sense_us}L   /* sensing period [us] */
#define TWOLINK_CONTROL_PERIOD_US {spec.control_us}L /* control period [us] */
#define TWOLINK_TICK_US {tick}L /* greatest common divisor of the two [us] */
#define TWOLINK_HALL_RESOLUTION {r.lit(spec.res)} /* Hall angle quantum [rad] (0: none) */
#define TWOLINK_TORQUE_LIMIT_1 {r.lit(spec.tmax[0])} /* [N m] */
#define TWOLINK_TORQUE_LIMIT_2 {r.lit(spec.tmax[1])} /* [N m] */

typedef {t} twolink_real;

typedef struct twolink_state {{
    {t} q_prev[2];  /* the latest Hall sample [rad] */
    {t} vz[4];      /* velocity-filter state (z1, z2) per joint */
    {t} az[4];      /* angle-filter state (z1, z2) per joint */
    {t} q[2];       /* sensed angle the law uses [rad] */
    {t} dq[2];      /* sensed (filtered) velocity the law uses [rad/s] */
    {t} integ[2];   /* integral of the NSMC surface, Eq. (6) */
    {t} v[2];       /* super-twisting integrator */
    {t} f[2];       /* sliding variable of the last control call */
    {t} q0[2];      /* the plant's start, for the first sample [rad] */
    {t} dq0[2];     /* [rad/s] */
    int started;       /* 0 until the first twolink_sense */
    int fault;         /* 1 once a non-finite command or state was caught */
}} twolink_state;

/* sizeof(twolink_state), for callers that allocate it from another language. */
size_t twolink_state_size(void);
/* sizeof(twolink_real): 8 (double) or 4 (float32 export). */
size_t twolink_real_size(void);

/* Start (or restart) at the plant's angle q0 [rad] and velocity dq0 [rad/s]. The sensor
 * chain starts as the simulator's does: as if the arm had been moving at dq0, the filters
 * at rest. Clears a fault. */
void twolink_init(twolink_state *s, const {t} q0[2], const {t} dq0[2]);

/* One Hall sample [rad] (every sensing period, from t = 0). */
void twolink_sense(twolink_state *s, const {t} q_sensed[2]);

/* The torque [N m] at one control instant for the reference qd [rad], dqd [rad/s],
 * ddqd [rad/s^2], saturated at the torque limit. */
void twolink_control(twolink_state *s, const {t} qd[2], const {t} dqd[2],
                     const {t} ddqd[2], {t} tau[2]);

/* As twolink_control, with residual [N m] added to the law's torque before the limit. */
void twolink_control_residual(twolink_state *s, const {t} qd[2], const {t} dqd[2],
                              const {t} ddqd[2], const {t} residual[2], {t} tau[2]);

/* 1 once a control call met a NaN command, an infinite saturated torque or a non-finite
 * sliding variable or integrator (the simulator stops such an arm as diverged); from then on
 * every control call gives zero torque until twolink_init. */
int twolink_fault(const twolink_state *s);

/* The sensed angle [rad] and velocity [rad/s] the next control call will use. */
void twolink_measured(const twolink_state *s, {t} q[2], {t} dq[2]);

/* The sliding variable of the last control call (f of Eq. 6, or s; 0 for pd). */
void twolink_sliding(const twolink_state *s, {t} f[2]);

#ifdef __cplusplus
}}
#endif

#endif /* TWOLINK_CONTROLLER_H */
"""


def _law(spec: _Spec, r: _Real) -> tuple[str, str, set[str]]:
    """(constants, the per-joint acceleration function, helpers needed) of the law."""
    t, L = r.t, r.lit
    g = spec.gains
    doc = []
    for name, vals in g.items():
        if spec.name == "nsmc" and name in ("mu1", "mu2"):
            doc.append(f"/* {name} = {r.table(vals)}: not used by NSMC */")
            continue
        doc.append(f"static const {t} TL_{name.upper()}[2] = {r.table(vals)}; "
                   f"/* {_GAIN_DOC.get(name, name)} */")
    consts = "\n".join(doc)
    helpers: set[str] = set()
    name = spec.name
    if name in ("nsmc", "ncsmc"):
        linear = spec.alpha == 1.0  # sig_1(x) = x: no pow, as the kernel
        helpers |= {"sign"} if linear else {"sign", "sig"}
        sw = "*f" if spec.switch_on_surface else "e"
        sw_doc = "sign(f), the surface" if spec.switch_on_surface else "sign(e), Eq. (11)"
        compound = ("    u += -TL_MU1[j] * e - TL_MU2[j] * de; /* u_N, Eq. (21)-(22) */\n"
                    if name == "ncsmc" else "")
        if not linear:
            consts += (f"\nstatic const {t} TL_ALPHA = {L(spec.alpha)}; "
                       "/* power of sig, Eq. (6) */")
        lin_expr = ("TL_K1[j] * e + TL_K2[j] * de" if linear
                    else "TL_K1[j] * tl_sig(e) + TL_K2[j] * tl_sig(de)")
        body = f"""\
    /* Eq. (6)-(12), d_hat = 0; switching on {sw_doc} */
    const {t} lin = {lin_expr};
    {t} u;
    *f = de + *integ; /* Eq. (6): the integral up to the previous control call */
    u = ddqd + lin + TL_KR[j] * tl_sign({sw});
{compound}    *integ = *integ + TL_DT * lin; /* rectangle rule at the control period */
    (void)v;
    return u;
"""
    elif name in ("smc", "blsmc", "sta"):
        if name != "blsmc":
            helpers.add("sign")
        if name == "smc":
            sw = "    u += TL_K[j] * tl_sign(s);\n"
        elif name == "blsmc":
            sw = (f"    {{\n        {t} sat = s / TL_PHI[j];\n"
                  f"        sat = sat > {L(-1.0)} ? sat : {L(-1.0)};\n"
                  f"        sat = sat < {L(1.0)} ? sat : {L(1.0)};\n"
                  "        u += TL_K[j] * sat; /* sat(s / phi) */\n    }\n")
        else:
            sw = (f"    u += TL_ALPHA[j] * {r.fn('sqrt')}({r.fn('fabs')}(s)) * tl_sign(s) + *v;\n"
                  "    *v = *v + TL_DT * TL_BETA[j] * tl_sign(s); /* dv/dt = beta sign(s) */\n")
        body = f"""\
    const {t} lam = TL_LAM[j];
    const {t} s = de + lam * e; /* the sliding surface */
    {t} u = ddqd + lam * de;
{sw}    *f = s;
    (void)integ;{"" if name == "sta" else chr(10) + "    (void)v;"}
    return u;
"""
    else:
        return consts, "", helpers
    fn = (f"/* Acceleration command U_j of joint j [rad/s^2]; updates the integrators and the\n"
          f" * sliding variable (twolink_gym.controllers, _joint_accel). */\n"
          f"static {t} tl_accel(int j, {t} e, {t} de, {t} ddqd, {t} *integ, {t} *v, {t} *f)\n"
          f"{{\n{body}}}\n")
    return consts, fn, helpers


def _source(spec: _Spec, r: _Real, prov: str) -> str:
    t, L, fn = r.t, r.lit, r.fn
    law_consts, accel, helpers = _law(spec, r)
    m = spec.model
    sense_consts = [
        f"static const {t} TL_TS = {L(spec.ts)}; /* sensing period [s] */",
        f"static const {t} TL_TMAX[2] = {r.table(spec.tmax)}; /* torque limit [N m] */",
    ]
    if spec.name in ("nsmc", "ncsmc", "sta"):  # the laws with an integrator
        sense_consts.append(f"static const {t} TL_DT = {L(spec.dt)}; /* control period [s] */")
    if spec.res > 0:
        sense_consts.append(f"static const {t} TL_RES = {L(spec.res)}; /* Hall quantum [rad] */")
    if spec.filt_vel:
        sense_consts += [
            f"static const {t} TL_VF[5] = {r.table(spec.vf)}; /* velocity filter b0 b1 b2 a1 a2 */",
            f"static const {t} TL_VZ[2] = {r.table(spec.vz)}; /* its rest state per unit input */",
        ]
    if spec.filt_ang:
        sense_consts += [
            f"static const {t} TL_AF[5] = {r.table(spec.af)}; /* angle filter b0 b1 b2 a1 a2 */",
            f"static const {t} TL_AZ[2] = {r.table(spec.az)}; /* its rest state per unit input */",
        ]
    a = spec.arm
    lc1, lc2 = a.centres_of_mass
    model_consts = (
        f"/* ArmParams(L1={a.L1!r}, L2={a.L2!r}, m1={a.m1!r}, m2={a.m2!r}, g={a.g!r},\n"
        f" *           lc1={lc1!r}, lc2={lc2!r}, I1={a.I1!r}, I2={a.I2!r}) [m, kg, m/s^2, kg m^2]\n"
        f" * as ArmParams.dynamics_constants: the base parameters a1 a2 a3, g b1, g b2 */\n")
    if spec.name != "pd":  # PD compensates gravity only
        model_consts += (
            f"static const {t} TL_A1 = {L(m[0])}; "
            "/* m1 lc1^2 + I1 + m2 (L1^2 + lc2^2) + I2 [kg m^2] */\n"
            f"static const {t} TL_A2 = {L(m[1])}; /* m2 L1 lc2 [kg m^2] */\n"
            f"static const {t} TL_A3 = {L(m[2])}; /* m2 lc2^2 + I2 [kg m^2] */\n")
    model_consts += (
        f"static const {t} TL_GB1 = {L(m[3])}; /* g (m1 lc1 + m2 L1) [N m] */\n"
        f"static const {t} TL_GB2 = {L(m[4])}; /* g m2 lc2 [N m] */")
    if spec.name != "pd":
        model_consts += (f"\nstatic const {t} TL_MODE = {L(m[5])}; "
                         "/* Coriolis: 0 Lagrange, 1 Appendix A row 2 */")
    quant = (f"    return TL_RES * {fn('floor')}(x / TL_RES + {L(0.5)});" if spec.res > 0
             else f"    return x + {L(0.0)};")
    chain = (", the 2nd-order filter on the velocity" if spec.filt_vel else "") + \
        (" and on the angle" if spec.filt_ang else "")
    parts = [f"""\
/* {SOURCE_NAME} -- generated; do not edit (regenerate with twolink_gym.export).
{prov}
 *
 * Sensing chain (twolink_gym.sensing, docs/design.md section 2): the Hall-sampled angle,
 * its backward difference over the sensing period{chain}
 * (biquad, transposed direct form II). Law: twolink_gym.controllers (docs/design.md section 3).
 * Torque map tau = M(q) U + c(q, dq) + G(q) of the controller's model (twolink_gym.dynamics),
 * on the sensed state. Built with -ffp-contract=off it rounds as the simulator does.
 */
#include <math.h>

#include "{HEADER_NAME}"

/* --- timing, sensing and limit of the scenario --- */
""" + "\n".join(sense_consts) + f"""

/* --- the controller's model of the arm (it knows no rotor inertia, friction or payload) --- */
{model_consts}

/* --- gains --- */
{law_consts}

/* Round to the nearest Hall state (twolink_gym.sensing.quantize). */
static {t} tl_quantize({t} x)
{{
{quant}
}}
"""]
    if spec.filt_vel or spec.filt_ang:
        parts.append(f"""
/* One biquad sample, transposed direct form II (twolink_gym.sensing.biquad_step). */
static {t} tl_biquad(const {t} c[5], {t} x, {t} z[2])
{{
    const {t} y = c[0] * x + z[0];
    z[0] = c[1] * x - c[3] * y + z[1];
    z[1] = c[2] * x - c[4] * y;
    return y;
}}
""")
    if "sign" in helpers:
        parts.append(f"""
/* sign(x) as numpy's: +-1, and x itself for zero and NaN. */
static {t} tl_sign({t} x)
{{
    return x > {L(0.0)} ? {L(1.0)} : (x < {L(0.0)} ? {L(-1.0)} : x);
}}
""")
    if "sig" in helpers:
        parts.append(f"""
/* sig_alpha(x) = |x|^alpha sign(x), Eq. (6). */
static {t} tl_sig({t} x)
{{
    return tl_sign(x) * {fn('pow')}({fn('fabs')}(x), TL_ALPHA);
}}
""")
    tc = {k: L(v) for k, v in CEPHES_CONSTANTS.items()}
    parts.append(f"""
/* sin x and cos x: Cephes' polynomials as twolink_gym.trig computes them, operation for
 * operation (the kernel's controller uses the same), so no libm sin/cos is needed. */
static void tl_sincos({t} x, {t} *s, {t} *c)
{{
    const {t} ax = {fn('fabs')}(x);
    {t} y = {fn('floor')}(ax * {tc['FOPI']});
    y = y + (y - {L(2.0)} * {fn('floor')}({L(0.5)} * y)); /* odd octants round up */
    const {t} z = ((ax - y * {tc['DP1']}) - y * {tc['DP2']}) - y * {tc['DP3']};
    const {t} j = y - {L(8.0)} * {fn('floor')}({L(0.125)} * y);
    const {t} zz = z * z;
    const {t} ps = z + z * zz * ((((({tc['S0']} * zz + {tc['S1']}) * zz + {tc['S2']}) * zz
                                  + {tc['S3']}) * zz + {tc['S4']}) * zz + {tc['S5']});
    const {t} pc = {L(1.0)} - {L(0.5)} * zz + zz * zz * ((((({tc['C0']} * zz + {tc['C1']}) * zz
                   + {tc['C2']}) * zz + {tc['C3']}) * zz + {tc['C4']}) * zz + {tc['C5']});
    const int swap = (j == {L(2.0)}) || (j == {L(6.0)});
    {t} sv = swap ? pc : ps;
    {t} cv = swap ? ps : pc;
    if (j >= {L(4.0)}) sv = -sv;
    if ((j == {L(2.0)}) || (j == {L(4.0)})) cv = -cv;
    *s = x < {L(0.0)} ? -sv : sv;
    *c = cv;
}}

/* sin q1, sin(q1 + q2), sin q2, cos q2 (twolink_gym.controllers.model_trig). */
static void tl_trig({t} q1, {t} q2, {t} *s1, {t} *s12, {t} *s2, {t} *c2)
{{
    {t} c1;
    tl_sincos(q1, s1, &c1);
    tl_sincos(q2, s2, c2);
    *s12 = *s1 * *c2 + c1 * *s2;
}}

/* Gravity vector G(q) = dV/dq of the model [N m], V = g (b1 cos q1 + b2 cos(q1+q2)), from
 * s1 = sin q1, s12 = sin(q1+q2) (twolink_gym.dynamics.gravity_terms). */
static void tl_gravity({t} s1, {t} s12, {t} *g1, {t} *g2)
{{
    *g2 = -TL_GB2 * s12;
    *g1 = -TL_GB1 * s1 + *g2;
}}
""")
    if spec.name != "pd":
        parts.append(f"""
/* tau = M(q) u + c(q, dq) + G(q) of the model [N m] (twolink_gym.dynamics.inverse_terms):
 * M11 = a1 + 2 a2 cos q2, M12 = a3 + a2 cos q2, M22 = a3, c from a2 sin q2. */
static void tl_torque_map({t} s1, {t} s12, {t} s2, {t} c2, {t} dq1, {t} dq2, {t} u1, {t} u2,
                          {t} *t1, {t} *t2)
{{
    const {t} m22 = TL_A3 + {L(0.0)} * c2;
    const {t} m12 = TL_A3 + TL_A2 * c2;
    const {t} m11 = TL_A1 + {L(2.0)} * TL_A2 * c2;
    const {t} hs = TL_A2 * s2;
    const {t} cc1 = -hs * ({L(2.0)} * dq1 * dq2 + dq2 * dq2);
    const {t} cc2 = hs * (({L(1.0)} - TL_MODE) * dq1 * dq1 - TL_MODE * dq1 * dq2);
    {t} g1, g2;
    tl_gravity(s1, s12, &g1, &g2);
    *t1 = m11 * u1 + m12 * u2 + cc1 + g1;
    *t2 = m12 * u1 + m22 * u2 + cc2 + g2;
}}

{accel}""")
    # sensing
    rest_lines = [f"        const {t} vel = (qq[j] - tl_quantize(s->q0[j] - s->dq0[j] * TL_TS))"
                  " / TL_TS;",
                  "        s->q_prev[j] = qq[j];", "        s->q[j] = qq[j];",
                  "        s->dq[j] = vel;"]
    if spec.filt_vel:
        rest_lines += ["        s->vz[2 * j] = TL_VZ[0] * vel;",
                       "        s->vz[2 * j + 1] = TL_VZ[1] * vel;"]
    if spec.filt_ang:
        rest_lines += ["        s->az[2 * j] = TL_AZ[0] * qq[j];",
                       "        s->az[2 * j + 1] = TL_AZ[1] * qq[j];"]
    vel_line = ("        s->dq[j] = tl_biquad(TL_VF, vraw, &s->vz[2 * j]);" if spec.filt_vel
                else "        s->dq[j] = vraw;")
    ang_line = ("        s->q[j] = tl_biquad(TL_AF, qq, &s->az[2 * j]);" if spec.filt_ang
                else "        s->q[j] = qq;")
    zero = L(0.0)
    if spec.name == "pd":
        law = f"""\
    /* PD with gravity compensation, in torque space */
    tl_trig(qm1, qm2, &s1, &s12, &s2, &c2);
    tl_gravity(s1, s12, &g1, &g2);
    t1 = TL_KP[0] * e1 + TL_KD[0] * de1 + g1;
    t2 = TL_KP[1] * e2 + TL_KD[1] * de2 + g2;
    f1 = {zero};
    f2 = {zero};
    (void)ddqd;"""
        law_decl = f"    {t} g1, g2, s1, s12, s2, c2;\n"
    else:
        law = """\
    u1 = tl_accel(0, e1, de1, ddqd[0], &i1, &v1, &f1);
    u2 = tl_accel(1, e2, de2, ddqd[1], &i2, &v2, &f2);
    tl_trig(qm1, qm2, &s1, &s12, &s2, &c2);
    tl_torque_map(s1, s12, s2, c2, dqm1, dqm2, u1, u2, &t1, &t2);"""
        law_decl = f"    {t} u1, u2, s1, s12, s2, c2;\n"
    huge = "HUGE_VALF" if r.f32 else "HUGE_VAL"
    fabs = fn("fabs")
    parts.append(f"""
/* The sensor chain at rest at the Hall sample qq: as if the arm had been moving at dq0 for
 * one sensing period (twolink_gym.rollout's reset). */
static void tl_rest(twolink_state *s, const {t} qq[2])
{{
    int j;
    for (j = 0; j < 2; ++j) {{
{chr(10).join(rest_lines)}
    }}
}}

size_t twolink_state_size(void)
{{
    return sizeof(twolink_state);
}}

size_t twolink_real_size(void)
{{
    return sizeof({t});
}}

void twolink_init(twolink_state *s, const {t} q0[2], const {t} dq0[2])
{{
    {t} qq[2];
    int j;
    for (j = 0; j < 4; ++j) {{
        s->vz[j] = {zero};
        s->az[j] = {zero};
    }}
    for (j = 0; j < 2; ++j) {{
        s->integ[j] = {zero};
        s->v[j] = {zero};
        s->f[j] = {zero};
        s->q0[j] = q0[j];
        s->dq0[j] = dq0[j];
        qq[j] = tl_quantize(q0[j]);
    }}
    tl_rest(s, qq); /* usable before the first sample; that sample restarts the chain */
    s->started = 0;
    s->fault = 0;
}}

void twolink_sense(twolink_state *s, const {t} q_sensed[2])
{{
    int j;
    if (!s->started) {{ /* the sample at t = 0: the chain starts at rest on it */
        s->started = 1;
        tl_rest(s, q_sensed);
        return;
    }}
    for (j = 0; j < 2; ++j) {{
        const {t} qq = q_sensed[j];
        const {t} vraw = (qq - s->q_prev[j]) / TL_TS; /* backward difference [rad/s] */
        s->q_prev[j] = qq;
{vel_line}
{ang_line}
    }}
}}

void twolink_control_residual(twolink_state *s, const {t} qd[2], const {t} dqd[2],
                              const {t} ddqd[2], const {t} residual[2], {t} tau[2])
{{
    const {t} qm1 = s->q[0], qm2 = s->q[1], dqm1 = s->dq[0], dqm2 = s->dq[1];
    const {t} e1 = qd[0] - qm1, e2 = qd[1] - qm2; /* e = q_d - q, Eq. (6) */
    const {t} de1 = dqd[0] - dqm1, de2 = dqd[1] - dqm2;
    {t} i1 = s->integ[0], i2 = s->integ[1], v1 = s->v[0], v2 = s->v[1];
    {t} t1, t2, f1, f2, x1, x2, tau1, tau2;
{law_decl}    if (s->fault) {{ /* latched: zero torque until twolink_init */
        tau[0] = {zero};
        tau[1] = {zero};
        return;
    }}
{law}
    x1 = t1 + residual[0];
    x2 = t2 + residual[1];
    tau1 = x1 > -TL_TMAX[0] ? x1 : -TL_TMAX[0]; /* the kernel's min(max(...)) */
    tau1 = tau1 < TL_TMAX[0] ? tau1 : TL_TMAX[0];
    tau2 = x2 > -TL_TMAX[1] ? x2 : -TL_TMAX[1];
    tau2 = tau2 < TL_TMAX[1] ? tau2 : TL_TMAX[1];
    /* The kernel's checks: a NaN command, an infinite saturated torque, a non-finite sliding
     * variable or integrator stop the simulated arm (STATUS_DIVERGED). Here they latch a
     * fault: zero torque now and at every later call, twolink_fault() = 1, the state as it
     * was before this call. */
    if (!(x1 == x1 && x2 == x2 && {fabs}(tau1) < {huge} && {fabs}(tau2) < {huge}
          && {fabs}(f1) < {huge} && {fabs}(f2) < {huge} && {fabs}(i1) < {huge}
          && {fabs}(i2) < {huge} && {fabs}(v1) < {huge} && {fabs}(v2) < {huge})) {{
        s->fault = 1;
        tau[0] = {zero};
        tau[1] = {zero};
        return;
    }}
    s->integ[0] = i1;
    s->integ[1] = i2;
    s->v[0] = v1;
    s->v[1] = v2;
    s->f[0] = f1;
    s->f[1] = f2;
    tau[0] = tau1;
    tau[1] = tau2;
}}

void twolink_control(twolink_state *s, const {t} qd[2], const {t} dqd[2],
                     const {t} ddqd[2], {t} tau[2])
{{
    const {t} none[2] = {{{zero}, {zero}}};
    twolink_control_residual(s, qd, dqd, ddqd, none, tau);
}}

int twolink_fault(const twolink_state *s)
{{
    return s->fault;
}}

void twolink_measured(const twolink_state *s, {t} q[2], {t} dq[2])
{{
    q[0] = s->q[0];
    q[1] = s->q[1];
    dq[0] = s->dq[0];
    dq[1] = s->dq[1];
}}

void twolink_sliding(const twolink_state *s, {t} f[2])
{{
    f[0] = s->f[0];
    f[1] = s->f[1];
}}
""")
    return "".join(parts)


def _example(spec: _Spec, r: _Real) -> str:
    t = r.t
    return f"""\
/* {EXAMPLE_NAME} -- drive the exported {spec.name} controller on the simulator's time grid.
 *
 * Build and run (in this folder):
 *   {build_command()}
 *
 * No plant here: the "sensor" reads the reference itself, Hall-quantised, so the torque is
 * what the model needs to follow it. It checks twolink_state_size() and prints the torque
 * every 0.25 s; the exit code is 0 when every torque is finite.
 */
#include <math.h>
#include <stdio.h>

#include "{HEADER_NAME}"

static double hall(double x)
{{
    const double res = TWOLINK_HALL_RESOLUTION;
    return res > 0.0 ? res * floor(x / res + 0.5) : x;
}}

/* The simulator's default reference: q_d = (pi/2 + 0.5 sin(w t), 0.5 sin(w t)), 0.25 Hz. */
static void reference(double t, {t} qd[2], {t} dqd[2], {t} ddqd[2])
{{
    const double w = 2.0 * 3.14159265358979323846 * 0.25;
    qd[0] = ({t})(1.5707963267948966 + 0.5 * sin(w * t));
    qd[1] = ({t})(0.5 * sin(w * t));
    dqd[0] = dqd[1] = ({t})(0.5 * w * cos(w * t));
    ddqd[0] = ddqd[1] = ({t})(-0.5 * w * w * sin(w * t));
}}

int main(void)
{{
    twolink_state s;
    {t} qd[2], dqd[2], ddqd[2], tau[2] = {{0, 0}}, q[2];
    long us;
    int ok = 1;
    if (twolink_state_size() != sizeof s) {{
        printf("twolink_state_size() = %lu, sizeof = %lu\\n",
               (unsigned long)twolink_state_size(), (unsigned long)sizeof s);
        return 1;
    }}
    reference(0.0, qd, dqd, ddqd);
    twolink_init(&s, qd, dqd);
    for (us = 0; us <= 2000000L; us += TWOLINK_TICK_US) {{
        const double t = (double)us * 1e-6;
        reference(t, qd, dqd, ddqd);
        if (us % TWOLINK_SENSE_PERIOD_US == 0) {{ /* sense first */
            q[0] = ({t})hall(qd[0]);
            q[1] = ({t})hall(qd[1]);
            twolink_sense(&s, q);
        }}
        if (us % TWOLINK_CONTROL_PERIOD_US == 0) {{
            twolink_control(&s, qd, dqd, ddqd, tau);
            ok = ok && isfinite(tau[0]) && isfinite(tau[1]) && !twolink_fault(&s);
            if (us % 250000L == 0)
                printf("t = %.3f s  tau = (%+.4f, %+.4f) N m\\n", t, (double)tau[0],
                       (double)tau[1]);
        }}
    }}
    printf("%s\\n", ok ? "ok" : "non-finite torque");
    return ok ? 0 : 1;
}}
"""


def _readme(spec: _Spec, r: _Real, prov: str) -> str:
    prov_txt = prov.replace(" * ", "")
    return f"""\
The {spec.name} controller of twolink-gym as dependency-free C99 ({r.t}).
{prov_txt}

Files
  {HEADER_NAME}   the API and the twolink_state struct (all state; the caller owns it)
  {SOURCE_NAME}   sensing chain, control law, torque map, limit, non-finite checks
  {EXAMPLE_NAME}            a small loop on the simulator's time grid

Build and run the example (needs only a C99 compiler and libm):
  {build_command()}

To use it, compile {SOURCE_NAME} with your code (it includes only <math.h> and <stddef.h>).
Keep -ffp-contract=off (no fused multiply-add) for the simulator's rounding.

Call order
  twolink_init(&s, q0, dq0)       once before t = 0, with the plant's start [rad, rad/s]
  twolink_sense(&s, q)            at t = 0 and every {spec.sense_us} us: the Hall angle [rad]
  twolink_control(&s, qd, dqd, ddqd, tau)
                                  at t = 0 and every {spec.control_us} us: torque [N m], held
  Where both fall on one instant, sense first.

Non-finite values: a NaN command, an infinite saturated torque or a non-finite sliding
variable or integrator latch a fault (twolink_fault() = 1): zero torque from then on until
twolink_init. The simulator stops such an arm as diverged.
"""


@dataclass(frozen=True)
class ExportedController:
    """What :func:`export_controller` wrote.

    ``folder`` holds ``header``, ``source`` (the ``.c`` file), ``example`` and ``readme``;
    ``build_command`` is the documented one-line build (run in ``folder``); ``controller`` and
    ``scenario`` name what was exported, ``gains`` the gain set, ``gains_source`` where the
    gains came from; ``float32`` says whether reals are ``float``.
    """

    folder: Path
    header: Path
    source: Path
    example: Path
    readme: Path
    build_command: str
    controller: str
    scenario: str
    gains: GainSet
    gains_source: str
    float32: bool

    def build(self, output: str | os.PathLike[str] | None = None, *,
              compiler: str = "cc", strict: bool = False) -> Path:
        """Compile the controller to a shared library (``cbuild.build_shared``).

        Default name ``folder/libtwolink_controller-<hash>.so``: a new name for new code, as
        a process cannot load two libraries of one path."""
        return build_shared([self.source], output, include_dirs=[self.folder],
                            compiler=compiler, strict=strict)


def _check_controller(controller: Any, gains: Any) -> tuple[KernelController, str]:
    """The controller object and a default provenance of its gains; ``ValueError`` naming the
    argument for bad input."""
    if isinstance(controller, str):
        if controller.lower() not in EXPORTABLE_CONTROLLERS:
            raise InputError(f"controller must be one of {list(EXPORTABLE_CONTROLLERS)} (the "
                             f"controllers with gains), got {controller!r}")
    elif not isinstance(controller, KernelController):
        raise InputError(f"controller must be one of {list(EXPORTABLE_CONTROLLERS)} or a "
                         f"KernelController, got {type(controller).__name__}")
    elif controller.name not in EXPORTABLE_CONTROLLERS:
        raise InputError(f"controller {controller.name!r} has no gains: there is nothing to "
                         f"export (one of {list(EXPORTABLE_CONTROLLERS)})")
    base = make_controller(controller)
    assert isinstance(base, KernelController)  # from a name or a KernelController
    gt = base.gains_type
    assert gt is not None  # the exportable controllers have gains
    if gains is None:
        gains_source = "the controller's defaults"
    elif isinstance(gains, (str, os.PathLike)):
        gains_source = str(gains)
        gains = gt.load(Path(gains), name="gains")
    else:
        gains_source = "given in Python"
    try:
        ctrl = base if gains is None else base.with_gains(gains)
    except (ValueError, TypeError) as exc:
        raise InputError(f"gains: {exc}") from None
    return ctrl, gains_source


def controller_sources(controller: Any = "ncsmc", gains: Any = None,
                       scenario: str | Scenario | os.PathLike[str] = "paper", *,
                       float32: bool = False, source: str | None = None
                       ) -> dict[str, str]:
    """The text of the four files :func:`export_controller` writes, by file name, without
    writing them (for generators that build on this controller, e.g. a residual policy).
    Arguments as :func:`export_controller`."""
    return _prepare(controller, gains, scenario, float32, source)[3]


def _prepare(controller: str | KernelController,
             gains: GainSet | Mapping[str, Any] | str | os.PathLike[str] | None,
             scenario: str | Scenario | os.PathLike[str], float32: bool, source: str | None
             ) -> tuple[KernelController, str, Scenario, dict[str, str]]:
    ctrl, gains_source = _check_controller(controller, gains)
    if not isinstance(float32, bool):
        raise InputError(f"float32 must be true or false, got {float32!r}")
    if source is not None and not isinstance(source, str):
        raise InputError(f"source must be a text naming where the gains came from, got "
                         f"{type(source).__name__}")
    if source is not None:
        gains_source = source.replace("*/", "* /").replace("\n", " ")
    scen = get_scenario(scenario)
    if scen.sensing.mode != "hall":
        raise InputError(f"scenario {scen.name!r} uses exact sensing: the exported controller "
                         "reads Hall samples (use a scenario with [sensing] mode = \"hall\")")
    # an `uncertain` scenario draws its world per seed; sensing, timing and the torque limit,
    # all the controller depends on, are the same in every world
    spec = _spec(ctrl, scen)
    for name, vals in (*spec.gains.items(), ("model", spec.model)):
        if not np.all(np.isfinite(vals)):
            raise InputError(f"gains: {name} must be finite, got {vals!r}")
    r = _Real(float32)
    prov = _provenance(spec, scen.name, gains_source, __version__)
    texts = {HEADER_NAME: _header(spec, r, prov), SOURCE_NAME: _source(spec, r, prov),
             EXAMPLE_NAME: _example(spec, r), README_NAME: _readme(spec, r, prov)}
    return ctrl, gains_source, scen, texts


def export_controller(controller: Any = "ncsmc", gains: Any = None,
                      scenario: str | Scenario | os.PathLike[str] = "paper",
                      out: str | os.PathLike[str] = "twolink_c", *, float32: bool = False,
                      source: str | None = None) -> ExportedController:
    """Write the controller as C99 into folder ``out`` (created if needed).

    ``controller``: one of :data:`EXPORTABLE_CONTROLLERS` (``ncsmc``, ``nsmc``, ``smc``,
    ``blsmc``, ``sta``, ``pd``) or such a :class:`~twolink_gym.controllers.KernelController`
    (carrying ``alpha``, ``switch_on`` and its ``model``). ``gains``: a gain set of its type, a
    dict, a gains file (JSON/TOML, as ``GainSet.save`` writes) or None (the defaults).
    ``scenario`` (name, TOML path or :class:`~twolink_gym.scenarios.Scenario`, Hall sensing)
    gives the sensing chain, the timing and the torque limit; the controller's model of the arm
    is its own (docs/design.md §3). ``float32``: every real a ``float``. ``source``: where the
    gains came from, for the header comment (default: the gains file's path, "given in Python"
    or "the controller's defaults").

    Returns the :class:`ExportedController`. Bad input -- an unknown controller, ``passive``
    (no gains), NaN or negative gains, a scenario with exact sensing, an output folder that
    takes no files -- raises ``ValueError`` naming the argument, before anything is written.
    """
    ctrl, gains_source, scen, texts = _prepare(controller, gains, scenario, float32, source)
    folder = ensure_dir(out, "out")
    paths = {}
    for name, text in texts.items():
        try:
            paths[name] = atomic_write_text(folder / name, text, name="out")
        except OSError as exc:
            raise InputError(f"out: cannot write {str(folder / name)!r}: "
                             f"{exc.strerror or exc}") from None
    g = getattr(ctrl, "gains", None)
    assert isinstance(g, GainSet)
    return ExportedController(
        folder=folder, header=paths[HEADER_NAME], source=paths[SOURCE_NAME],
        example=paths[EXAMPLE_NAME], readme=paths[README_NAME], build_command=build_command(),
        controller=ctrl.name, scenario=scen.name, gains=g, gains_source=gains_source,
        float32=float32,
    )
