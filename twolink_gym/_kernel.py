"""The compiled rollout kernel: arms side by side on SIMD lanes, one tick grid.

Everything that runs per time step is here, compiled by numba. Time advances on an integer grid
of plant ticks (``F_DT`` seconds each; default 250 us); ``t = tick * dt`` is computed, never
accumulated. One *control step* is:

1. the controller reads the latest sensor output (sampled at or before this tick) and the
   reference at ``t``, computes its torque, adds the injected residual and saturates it;
   the record row for this step is written (true state at ``t``, reference, torque, sensed
   state, sliding variable). Before that, an arm whose true tracking error exceeds
   ``F_EMAX`` on a joint stops with ``STATUS_LOST_TRACKING``, and after the law one whose
   torque command is NaN, whose saturated torque is infinite or whose controller state or
   sliding variable is not finite (gains or models that overflow float64) stops with
   ``STATUS_DIVERGED`` (no row is written either way);
2. ``I_CTRL_TICKS`` plant ticks follow, the torque held (ZOH). Each tick runs one RK4 step of
   the plant, the divergence checks (non-finite or beyond the numerical guards:
   ``STATUS_DIVERGED``; a joint faster than ``F_VLIM``: ``STATUS_OVERSPEED``), and -- when
   the new tick is a multiple of ``I_SENS_TICKS`` -- a sensor sample.

So a state saved between control steps (plant, sensor, filter, controller integrators, tick)
is all there is: arms can be stepped in chunks of K control steps and resumed, which is what
the Gymnasium envs and the tuners do.

**How it runs.** Arms are grouped by controller (for NSMC/NCSMC also by whether alpha = 1,
which needs no ``pow``) and by kind of reference into blocks of at most :data:`LANES` arms. A
block copies its arms into a structure of arrays (field after field, ``LANES`` wide, so every
offset is a compile-time constant), then advances time in the outer loop with the arms in the
inner loops, which LLVM runs on SIMD lanes (4 doubles per instruction with AVX2): the RK4 tick,
the sensor sample, the model's trigonometry, the control law and the reference. A stopped arm
is masked, not branched around; arms at different ticks sample their sensors on their own
ticks. What would stop vectorisation stays out of those loops: sin/cos are the polynomials of
:mod:`twolink_gym.trig` (plain arithmetic, within 2 ulp of the C library), the three later RK4
stages turn the tick's sines by the stage's angle step, each controller, kind of reference and
disturbance case is compiled with its constants (numba's inlining), and a circle's inverse
kinematics (atan2) and the record rows run in short scalar loops. numba compiles with
``error_model="numpy"`` (a division by zero gives inf or NaN, which the checks flag, instead of
raising); the only ``fastmath`` flag is ``contract``, in the plant's tick alone
(:mod:`twolink_gym.jit`). So an arm's arithmetic is the same on a lane, in the scalar remainder
of a loop, in any block, on any thread, with any number of arms -- the per-arm results are bit
for bit independent of the batch, which ``simulate`` = ``evaluate`` member = vector-env arm
rests on (``tests/test_kernel_simd.py``, which also holds the kernel within 1e-9 rad of a
recording of the scalar kernel it replaced).

With the motor electrics and current loop on (``I_ELEC``), arms run on the scalar kernel
(:mod:`twolink_gym._scalar_kernel`).
"""

from __future__ import annotations

import numba
import numpy as np

from . import _scalar_kernel as S
from . import layout as L
from .controllers import (
    CTRL_BLSMC,
    CTRL_NCSMC,
    CTRL_NSMC,
    CTRL_PASSIVE,
    CTRL_PDG,
    CTRL_SMC,
    CTRL_STA,
    control_law_lane,
    model_trig,
)
from .dynamics import accel_terms_trig
from .effects import (
    CH_ANGLE,
    CH_SPEED,
    CH_TORQUE,
    add_pulse,
    box_muller,
    effects_on,
    lag_step,
    response_step,
    ripple,
    uniform_pair,
)
from .jit import (
    njit_inline,
    njit_inline_fma,
    njit_lanes,
    njit_lanes_fma,
    njit_lanes_parallel,
    prange,
)
from .sensing import biquad_step, quantize
from .trajectories import (
    KIND_FOURIER,
    KIND_MIN_JERK,
    KIND_SINUSOID,
    KIND_STEP,
    N_TRAJ_PARAMS,
    traj_terms,
)
from .trajectories import traj_terms_jit as traj_terms_scalar
from .trig import sin as tsin
from .trig import sincos, sincos_small

init_arms = S.init_arms

LANES = 32  # arms per block: 4 AVX2 vectors, unrolled 8 times; the block's fields fit in L1

# --- fields of a block's structure of arrays: field f of lane l at buf[f * LANES + l] ---------
_Q1, _Q2, _DQ1, _DQ2 = 0, 1, 2, 3  # true state
_TICK, _STATUS, _DONE, _OK = 4, 5, 6, 7  # tick, status, steps done, "law passed this step"
_QPREV, _VZ, _AZ, _QOUT, _DQOUT = 8, 10, 14, 18, 20  # sensor state (as S_* of layout)
_CS = 22  # 22..25 controller integrators
_PL = 26  # 26..48 plant: the P_* rows 0..14 and 24..31 (no motor electrics)
_N_PL = 23
_MD = 49  # 49..54 the controller's model
_CP = 55  # 55..66 packed gains
_RES = 67  # 67, 68 residual torque
_QD, _DQD, _DDQD = 69, 71, 73  # reference at the control step
_TRIG = 75  # 75..78 sin qm1, sin(qm1+qm2), sin qm2, cos qm2 of the sensed angles
_TAU, _F = 79, 81  # saturated torque, sliding variable
_TP = 83  # 83..98 the reference's packed parameters
# the loop's effects (twolink_gym.effects), used only in blocks that have them on
_TAUA = _TP + N_TRAJ_PARAMS  # 99, 100: the torque the plant gets over the tick
_FXA, _FXB, _FXN = _TAUA + 2, _TAUA + 4, _TAUA + 6  # delayed commands before / from tick
_FXR = _TAUA + 8  # _FXR of the step, and the step's torque noise
_NZ = _TAUA + 9  # 108..111 the sample's angle and speed noise
_NZS = _TAUA + 13  # 112..115 their standard deviations
_LAGY, _LAGA, _LAGC = _TAUA + 17, _TAUA + 19, _TAUA + 21  # lag state, its P_LAGA, P_LAGC
_TNS, _RIPA, _RIPH, _RIPP = _TAUA + 23, _TAUA + 25, _TAUA + 27, _TAUA + 29  # P_TNOISE ...
_RSV, _RSK = _TAUA + 31, _TAUA + 33  # the response factor's state (FX_RESP) and P_RESP
_DLY = _TAUA + 35  # P_DELAY [plant ticks]
_RS, _RSA, _RSB = _TAUA + 36, _TAUA + 37, _TAUA + 38  # ring slots: this step's, a's, b's
_RGA, _RGB = _TAUA + 39, _TAUA + 41  # the ring's commands a and b of the step
# per arm, from its delay d at the block's start: d // n_ctrl, the ring's length, d % n_ctrl,
# and the ticks before which a and b are zero (no command yet)
_RDC, _RNR, _RFR, _RTA, _RTB = _TAUA + 43, _TAUA + 44, _TAUA + 45, _TAUA + 46, _TAUA + 47
_MZ = _TAUA + 48  # -0.0 in every lane, loaded at run time (:func:`_pick`)
_RNX = _TAUA + 49  # the ring's slot of the next step
_NPUL = _TAUA + 50  # P_NPULSE
_RIPV = _TAUA + 51  # 150, 151: the ripple over the tick
N_FIELDS = _RIPV + 2
# then the delay's ring (the arm's FX_RING.. of fx): slot s of joint j at _RING_AT + 2 s + j,
# then the block's pulses (the P_PULSE.. rows, as many as its arm with the most)
_RING_AT = N_FIELDS

# plant row index of each _PL field
_PL_ROWS = np.array(list(range(15)) + list(range(L.P_D0, L.P_DP + 2)), dtype=np.int64)
# offsets of the plant fields inside _PL
_A1, _A2, _A3, _GB1, _GB2, _MODE, _J1, _J2 = range(_PL, _PL + 8)  # arm: dynamics_constants
_B1, _B2, _FC1, _FC2, _VEPS, _TMAX1, _TMAX2 = range(_PL + 8, _PL + 15)
_D0, _DA, _DW, _DP = _PL + 15, _PL + 17, _PL + 19, _PL + 21

_SLOT = LANES
_QUARTER_PI = 0.7853981633974483  # the range of the stage turns' polynomials [rad]

# the control law and the model's trigonometry inlined into the lane loops (numba's inlining):
# LLVM's own inliner leaves these calls in place, and a call stops SIMD
_law_lane = njit_inline(control_law_lane)
_lag_step = njit_inline(lag_step)
_ripple = njit_inline(ripple)
_add_pulse = njit_inline(add_pulse)
_response_step = njit_inline(response_step)
_uniform_pair = njit_inline(uniform_pair)
_box_muller = njit_inline(box_muller)
_model_trig_lane = njit_inline(model_trig)
_traj_lane = njit_inline(traj_terms)


@njit_inline_fma
def _deriv(t, s1, c1, s2, c2, dq1, dq2, tc1, tc2, A1, A2, A3, G1, G2, mode, J1, J2, b1, b2, fc1,
           fc2, ve, dist, disturbed):
    """Time derivative (dq, ddq) of the plant under the held torque; no motor electrics.

    The angles enter through s_j = sin q_j and c_j = cos q_j only; ``dist`` = (d0 1, d0 2,
    amplitude 1, 2, angular frequency 1, 2, phase 1, 2) of the external torque. (Fewer than 31
    arguments: beyond 30, CPython passes them as ``*args``, which numba cannot inline.)
    """
    d01, d02, da1, da2, dw1, dw2, dp1, dp2 = dist
    # friction b dq + Fc * dq / sqrt(dq^2 + v_eps^2): a smooth Coulomb term
    f1 = b1 * dq1 + fc1 * dq1 / np.sqrt(dq1 * dq1 + ve * ve)
    f2 = b2 * dq2 + fc2 * dq2 / np.sqrt(dq2 * dq2 + ve * ve)
    d1 = d01
    d2 = d02
    if disturbed:  # the block has a sinusoidal disturbance (per arm: amplitude 0 adds none)
        d1 = d01 + da1 * tsin(dw1 * t + dp1) if da1 != 0.0 else d01
        d2 = d02 + da2 * tsin(dw2 * t + dp2) if da2 != 0.0 else d02
    s12 = s1 * c2 + c1 * s2  # sin(q1 + q2)
    a1, a2 = accel_terms_trig(s1, s12, s2, c2, dq1, dq2, tc1 - f1 + d1, tc2 - f2 + d2,
                              A1, A2, A3, G1, G2, mode, J1, J2)
    return dq1, dq2, a1, a2


@njit_inline_fma
def _turn(s, c, x):
    """sin and cos of q + x from s = sin q, c = cos q, for a small step |x| <= pi/4."""
    sx, cx = sincos_small(x)
    return s * cx + c * sx, c * cx - s * sx


@njit_inline_fma
def _tick(buf, nb, h, qmax, dqmax, vlim, disturbed, tf):
    """One RK4 plant tick of every running arm of the block (lanes 0..nb-1) and its checks.

    The sines and cosines at the three later RK4 stages turn those of the tick's start by the
    stage's angle step (|step| <= h |dq|), without another range reduction. A step beyond
    pi/4 (a joint faster than pi/(4h), 3142 rad/s at 250 us: three times the numerical guard
    on |dq|) would leave the polynomials' range; the arm has blown up and is flagged so.
    """
    for l in range(nb):
        q1, q2 = buf[_Q1 * _SLOT + l], buf[_Q2 * _SLOT + l]
        dq1, dq2 = buf[_DQ1 * _SLOT + l], buf[_DQ2 * _SLOT + l]
        tick = buf[_TICK * _SLOT + l]
        tc1, tc2 = buf[tf * _SLOT + l], buf[tf * _SLOT + _SLOT + l]
        # the arm's constants (a1, a2, a3, g b1, g b2): computed once per arm, not per tick
        A1, A2, A3 = buf[_A1 * _SLOT + l], buf[_A2 * _SLOT + l], buf[_A3 * _SLOT + l]
        G1, G2 = buf[_GB1 * _SLOT + l], buf[_GB2 * _SLOT + l]
        mode = buf[_MODE * _SLOT + l]
        J1, J2 = buf[_J1 * _SLOT + l], buf[_J2 * _SLOT + l]
        b1, b2 = buf[_B1 * _SLOT + l], buf[_B2 * _SLOT + l]
        fc1, fc2 = buf[_FC1 * _SLOT + l], buf[_FC2 * _SLOT + l]
        ve = buf[_VEPS * _SLOT + l]
        d01, d02 = buf[_D0 * _SLOT + l], buf[_D0 * _SLOT + _SLOT + l]
        da1, da2 = buf[_DA * _SLOT + l], buf[_DA * _SLOT + _SLOT + l]
        dw1, dw2 = buf[_DW * _SLOT + l], buf[_DW * _SLOT + _SLOT + l]
        dp1, dp2 = buf[_DP * _SLOT + l], buf[_DP * _SLOT + _SLOT + l]
        dist = (d01, d02, da1, da2, dw1, dw2, dp1, dp2)
        t = tick * h
        hh = 0.5 * h
        s1, c1 = sincos(q1)
        s2, c2 = sincos(q2)
        a0, a1, a2, a3 = _deriv(t, s1, c1, s2, c2, dq1, dq2, tc1, tc2, A1, A2, A3, G1, G2, mode,
                                J1, J2, b1, b2, fc1, fc2, ve, dist, disturbed)
        x1, x2 = hh * a0, hh * a1
        u1, v1 = _turn(s1, c1, x1)
        u2, v2 = _turn(s2, c2, x2)
        b0_, b1_, b2_, b3_ = _deriv(t + hh, u1, v1, u2, v2, dq1 + hh * a2, dq2 + hh * a3, tc1,
                                    tc2, A1, A2, A3, G1, G2, mode, J1, J2, b1, b2, fc1, fc2, ve,
                                    dist, disturbed)
        y1, y2 = hh * b0_, hh * b1_
        u1, v1 = _turn(s1, c1, y1)
        u2, v2 = _turn(s2, c2, y2)
        c0, c1_, c2_, c3 = _deriv(t + hh, u1, v1, u2, v2, dq1 + hh * b2_, dq2 + hh * b3_, tc1,
                                  tc2, A1, A2, A3, G1, G2, mode, J1, J2, b1, b2, fc1, fc2, ve,
                                  dist, disturbed)
        z1, z2 = h * c0, h * c1_
        u1, v1 = _turn(s1, c1, z1)
        u2, v2 = _turn(s2, c2, z2)
        d0, d1, d2, d3 = _deriv(t + h, u1, v1, u2, v2, dq1 + h * c2_, dq2 + h * c3, tc1, tc2,
                                A1, A2, A3, G1, G2, mode, J1, J2, b1, b2, fc1, fc2, ve, dist,
                                disturbed)
        s = h / 6.0
        n0 = q1 + s * (a0 + 2.0 * (b0_ + c0) + d0)
        n1 = q2 + s * (a1 + 2.0 * (b1_ + c1_) + d1)
        n2 = dq1 + s * (a2 + 2.0 * (b2_ + c2_) + d2)
        n3 = dq2 + s * (a3 + 2.0 * (b3_ + c3) + d3)
        run = buf[_STATUS * _SLOT + l] == L.STATUS_OK
        step = max(max(np.abs(x1), np.abs(x2)), max(max(np.abs(y1), np.abs(y2)),
                                                     max(np.abs(z1), np.abs(z2))))
        ok = (np.abs(n0) < qmax) & (np.abs(n1) < qmax) & (np.abs(n2) < dqmax) & (
            np.abs(n3) < dqmax) & (step <= _QUARTER_PI)
        fast = (np.abs(n2) > vlim) | (np.abs(n3) > vlim)
        st = L.STATUS_OK if ok else L.STATUS_DIVERGED
        st = L.STATUS_OVERSPEED if (ok & fast) else st
        buf[_Q1 * _SLOT + l] = n0 if run else q1
        buf[_Q2 * _SLOT + l] = n1 if run else q2
        buf[_DQ1 * _SLOT + l] = n2 if run else dq1
        buf[_DQ2 * _SLOT + l] = n3 if run else dq2
        buf[_TICK * _SLOT + l] = tick + 1.0 if run else tick
        buf[_STATUS * _SLOT + l] = st if run else buf[_STATUS * _SLOT + l]


@njit_lanes_fma
def _tick_of(buf, nb, h, qmax, dqmax, vlim, disturbed):
    """:func:`_tick` under the held command, compiled once with the disturbance and once
    without: inside the loop, a branch on it would be turned into computing both sides for
    every arm."""
    if disturbed:
        _tick(buf, nb, h, qmax, dqmax, vlim, True, _TAU)
    else:
        _tick(buf, nb, h, qmax, dqmax, vlim, False, _TAU)


@njit_lanes_fma
def _tick_fx_of(buf, nb, h, qmax, dqmax, vlim, disturbed):
    """:func:`_tick_of` under the torque the loop's effects leave (``_TAUA``)."""
    if disturbed:
        _tick(buf, nb, h, qmax, dqmax, vlim, True, _TAUA)
    else:
        _tick(buf, nb, h, qmax, dqmax, vlim, False, _TAUA)


@njit_lanes
def _sample(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, aligned):
    """:func:`_sample_lanes` without sensor noise."""
    _sample_lanes(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, aligned, False)


@njit_lanes
def _sample_noisy(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, aligned):
    """:func:`_sample_lanes` with the sensor noise of ``_NZ``."""
    _sample_lanes(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, aligned, True)


@njit_inline
def _sample_lanes(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, aligned, noisy):
    """A sensor sample of every running arm whose tick is a multiple of ``n_sens``.

    ``aligned``: the caller knows every running arm is at a sampling tick (no per-arm test).
    ``noisy``: the noise in ``_NZ`` (:func:`_fx_sense`) is added to the angle before the
    quantisation and to the speed after the filter, on joints whose deviation is not zero.
    Each in a loop of its own (the noisy angle into ``_NZ``): inside the sample's loop, LLVM's
    cost model judged the additions not worth SIMD lanes and left the whole loop scalar.
    """
    res, ts = fcfg[L.F_RES], fcfg[L.F_TS]
    vb0, vb1, vb2, va1, va2 = (fcfg[L.F_VF], fcfg[L.F_VF + 1], fcfg[L.F_VF + 2],
                               fcfg[L.F_VF + 3], fcfg[L.F_VF + 4])
    ab0, ab1, ab2, aa1, aa2 = (fcfg[L.F_AF], fcfg[L.F_AF + 1], fcfg[L.F_AF + 2],
                               fcfg[L.F_AF + 3], fcfg[L.F_AF + 4])
    fns = float(n_sens)
    if noisy:
        for j in range(2):
            for l in range(nb):
                k = (_NZ + j) * _SLOT + l
                q, nq = buf[(_Q1 + j) * _SLOT + l], buf[k]
                buf[k] = q + nq if buf[(_NZS + j) * _SLOT + l] != 0.0 else q
    qf = _NZ if noisy else _Q1  # the angle sensed
    for j in range(2):  # joint outside, arms inside: the inner loop is the one on lanes
        for l in range(nb):
            tick = buf[_TICK * _SLOT + l]
            due = buf[_STATUS * _SLOT + l] == L.STATUS_OK
            if not aligned:
                due = due & (tick - fns * np.floor(tick / fns) == 0.0)
            q = buf[(qf + j) * _SLOT + l]
            qprev = buf[(_QPREV + j) * _SLOT + l]
            vz1, vz2 = buf[(_VZ + 2 * j) * _SLOT + l], buf[(_VZ + 2 * j + 1) * _SLOT + l]
            az1, az2 = buf[(_AZ + 2 * j) * _SLOT + l], buf[(_AZ + 2 * j + 1) * _SLOT + l]
            if exact:
                qo, dqo = q, buf[(_DQ1 + j) * _SLOT + l]
            else:
                qq = quantize(q, res)
                vraw = (qq - qprev) / ts
                qprev = qq
                if filt_vel:
                    dqo, vz1, vz2 = biquad_step(vraw, vz1, vz2, vb0, vb1, vb2, va1, va2)
                else:
                    dqo = vraw
                if filt_ang:
                    qo, az1, az2 = biquad_step(qq, az1, az2, ab0, ab1, ab2, aa1, aa2)
                else:
                    qo = qq
            k = (_QPREV + j) * _SLOT + l
            buf[k] = qprev if due else buf[k]
            k = (_VZ + 2 * j) * _SLOT + l
            buf[k] = vz1 if due else buf[k]
            buf[k + _SLOT] = vz2 if due else buf[k + _SLOT]
            k = (_AZ + 2 * j) * _SLOT + l
            buf[k] = az1 if due else buf[k]
            buf[k + _SLOT] = az2 if due else buf[k + _SLOT]
            k = (_QOUT + j) * _SLOT + l
            buf[k] = qo if due else buf[k]
            k = (_DQOUT + j) * _SLOT + l
            buf[k] = dqo if due else buf[k]
    if noisy:  # the speed noise, after the filter, on the arms just sampled
        for j in range(2):
            for l in range(nb):
                tick = buf[_TICK * _SLOT + l]
                due = buf[_STATUS * _SLOT + l] == L.STATUS_OK
                if not aligned:
                    due = due & (tick - fns * np.floor(tick / fns) == 0.0)
                due = due & (buf[(_NZS + 2 + j) * _SLOT + l] != 0.0)
                k = (_DQOUT + j) * _SLOT + l
                v, nv = buf[k], buf[(_NZ + 2 + j) * _SLOT + l]
                buf[k] = v + nv if due else v


@njit_inline
def _law(buf, nb, cid, linear, dt):
    """The control law of the block's controller ``cid`` on every arm cleared to step.

    Inlined where ``cid`` and ``linear`` are constants (:func:`_law_of`), so that the
    compiler drops the other controllers' branches and runs the loop on SIMD lanes.
    """
    for l in range(nb):
        cp = _CP * _SLOT + l
        md = _MD * _SLOT + l
        gains = (buf[cp], buf[cp + _SLOT], buf[cp + 2 * _SLOT], buf[cp + 3 * _SLOT],
                 buf[cp + 4 * _SLOT], buf[cp + 5 * _SLOT], buf[cp + 6 * _SLOT],
                 buf[cp + 7 * _SLOT], buf[cp + 8 * _SLOT], buf[cp + 9 * _SLOT],
                 buf[cp + 10 * _SLOT], buf[cp + 11 * _SLOT])
        arm = (buf[md], buf[md + _SLOT], buf[md + 2 * _SLOT], buf[md + 3 * _SLOT],
               buf[md + 4 * _SLOT], buf[md + 5 * _SLOT])
        meas = (buf[_QOUT * _SLOT + l], buf[(_QOUT + 1) * _SLOT + l], buf[_DQOUT * _SLOT + l],
                buf[(_DQOUT + 1) * _SLOT + l])
        trig = (buf[_TRIG * _SLOT + l], buf[(_TRIG + 1) * _SLOT + l],
                buf[(_TRIG + 2) * _SLOT + l], buf[(_TRIG + 3) * _SLOT + l])
        ref = (buf[_QD * _SLOT + l], buf[(_QD + 1) * _SLOT + l], buf[_DQD * _SLOT + l],
               buf[(_DQD + 1) * _SLOT + l], buf[_DDQD * _SLOT + l], buf[(_DDQD + 1) * _SLOT + l])
        state = (buf[_CS * _SLOT + l], buf[(_CS + 1) * _SLOT + l], buf[(_CS + 2) * _SLOT + l],
                 buf[(_CS + 3) * _SLOT + l])
        tau1, tau2, i1, i2, v1, v2, f1, f2 = _law_lane(cid, gains, arm, trig, meas, ref, state,
                                                       dt, linear)
        u1 = tau1 + buf[_RES * _SLOT + l]
        u2 = tau2 + buf[(_RES + 1) * _SLOT + l]
        tmax1, tmax2 = buf[_TMAX1 * _SLOT + l], buf[_TMAX2 * _SLOT + l]
        tau1 = min(tmax1, max(-tmax1, u1))  # min/max would turn a NaN into a limit
        tau2 = min(tmax2, max(-tmax2, u2))
        # x - x == 0 holds exactly for finite x (inf - inf and NaN - NaN are NaN): the test
        # |x| < inf compiles to an intrinsic that LLVM does not put on vector lanes
        fine = ((u1 == u1) & (u2 == u2) & (tau1 - tau1 == 0.0) & (tau2 - tau2 == 0.0)
                & (f1 - f1 == 0.0) & (f2 - f2 == 0.0) & (i1 - i1 == 0.0) & (i2 - i2 == 0.0)
                & (v1 - v1 == 0.0) & (v2 - v2 == 0.0))
        st = _STATUS * _SLOT + l
        run = buf[st] == L.STATUS_OK
        go = run & fine
        buf[st] = L.STATUS_DIVERGED if (run & (not fine)) else buf[st]
        buf[_OK * _SLOT + l] = 1.0 if go else 0.0
        p = _DONE * _SLOT + l
        buf[p] = buf[p] + (1.0 if go else 0.0)
        # torque and sliding variable are read only where _OK is set (record, ticks of
        # running arms): stored unmasked
        buf[_TAU * _SLOT + l] = tau1
        buf[(_TAU + 1) * _SLOT + l] = tau2
        buf[_F * _SLOT + l] = f1
        buf[(_F + 1) * _SLOT + l] = f2
        p = _CS * _SLOT + l  # the integrators move on even when the law just overflowed
        buf[p] = i1 if run else buf[p]
        buf[p + _SLOT] = i2 if run else buf[p + _SLOT]
        buf[p + 2 * _SLOT] = v1 if run else buf[p + 2 * _SLOT]
        buf[p + 3 * _SLOT] = v2 if run else buf[p + 3 * _SLOT]


@njit_lanes
def _model_trig(buf, nb):
    """The sines and cosine of the sensed angles that the controller's model needs, per arm.

    A loop of its own: inside the law's loop these polynomials kept LLVM from vectorising it.
    Only the arms' sensed angles are read, so stopped arms get values that nothing uses.
    """
    for l in range(nb):
        s1, s12, s2, c2 = _model_trig_lane(buf[_QOUT * _SLOT + l], buf[(_QOUT + 1) * _SLOT + l])
        buf[_TRIG * _SLOT + l] = s1
        buf[(_TRIG + 1) * _SLOT + l] = s12
        buf[(_TRIG + 2) * _SLOT + l] = s2
        buf[(_TRIG + 3) * _SLOT + l] = c2


@njit_lanes
def _law_of(buf, nb, cid, linear, dt):
    """:func:`_law` for the block's controller, each case compiled with its constants."""
    _model_trig(buf, nb)
    if cid == CTRL_NCSMC:
        if linear:
            _law(buf, nb, CTRL_NCSMC, True, dt)
        else:
            _law(buf, nb, CTRL_NCSMC, False, dt)
    elif cid == CTRL_NSMC:
        if linear:
            _law(buf, nb, CTRL_NSMC, True, dt)
        else:
            _law(buf, nb, CTRL_NSMC, False, dt)
    elif cid == CTRL_SMC:
        _law(buf, nb, CTRL_SMC, False, dt)
    elif cid == CTRL_BLSMC:
        _law(buf, nb, CTRL_BLSMC, False, dt)
    elif cid == CTRL_STA:
        _law(buf, nb, CTRL_STA, False, dt)
    elif cid == CTRL_PDG:
        _law(buf, nb, CTRL_PDG, False, dt)
    else:
        _law(buf, nb, CTRL_PASSIVE, False, dt)


@njit_inline
def _reference_lanes(buf, nb, kind, h, emax):
    """The reference of kind ``kind`` at each arm's tick, and the lost-tracking check.

    Inlined where ``kind`` is a constant (:func:`_reference_of`): a loop on SIMD lanes. The
    reference is written for every lane; only running arms' values are ever read.
    """
    for l in range(nb):
        tp = _TP * _SLOT + l
        p = (buf[tp], buf[tp + _SLOT], buf[tp + 2 * _SLOT], buf[tp + 3 * _SLOT],
             buf[tp + 4 * _SLOT], buf[tp + 5 * _SLOT], buf[tp + 6 * _SLOT],
             buf[tp + 7 * _SLOT], buf[tp + 8 * _SLOT], buf[tp + 9 * _SLOT],
             buf[tp + 10 * _SLOT], buf[tp + 11 * _SLOT], buf[tp + 12 * _SLOT],
             buf[tp + 13 * _SLOT], buf[tp + 14 * _SLOT], buf[tp + 15 * _SLOT])
        qd1, qd2, dqd1, dqd2, ddqd1, ddqd2 = _traj_lane(kind, p, buf[_TICK * _SLOT + l] * h)
        st = _STATUS * _SLOT + l
        lost = (np.abs(qd1 - buf[_Q1 * _SLOT + l]) > emax) | (
            np.abs(qd2 - buf[_Q2 * _SLOT + l]) > emax)
        buf[st] = L.STATUS_LOST_TRACKING if ((buf[st] == L.STATUS_OK) & lost) else buf[st]
        buf[_QD * _SLOT + l], buf[(_QD + 1) * _SLOT + l] = qd1, qd2
        buf[_DQD * _SLOT + l], buf[(_DQD + 1) * _SLOT + l] = dqd1, dqd2
        buf[_DDQD * _SLOT + l], buf[(_DDQD + 1) * _SLOT + l] = ddqd1, ddqd2


@njit_lanes
def _reference_scalar(buf, nb, arms, tkind, tparams, h, emax):
    """As :func:`_reference_lanes`, one arm at a time (the circle's inverse kinematics calls
    atan2, which does not vectorise)."""
    for l in range(nb):
        if buf[_STATUS * _SLOT + l] != L.STATUS_OK:
            continue
        n = arms[l]
        t = buf[_TICK * _SLOT + l] * h
        qd1, qd2, dqd1, dqd2, ddqd1, ddqd2 = traj_terms_scalar(tkind[n], tparams[n], t)
        if abs(qd1 - buf[_Q1 * _SLOT + l]) > emax or abs(qd2 - buf[_Q2 * _SLOT + l]) > emax:
            buf[_STATUS * _SLOT + l] = L.STATUS_LOST_TRACKING  # the arm is lost
            continue
        buf[_QD * _SLOT + l], buf[(_QD + 1) * _SLOT + l] = qd1, qd2
        buf[_DQD * _SLOT + l], buf[(_DQD + 1) * _SLOT + l] = dqd1, dqd2
        buf[_DDQD * _SLOT + l], buf[(_DDQD + 1) * _SLOT + l] = ddqd1, ddqd2


@njit_lanes
def _reference_of(buf, nb, kind, arms, tkind, tparams, h, emax):
    """The reference of the block's trajectory kind, each case compiled with its constant."""
    if kind == KIND_SINUSOID:
        _reference_lanes(buf, nb, KIND_SINUSOID, h, emax)
    elif kind == KIND_FOURIER:
        _reference_lanes(buf, nb, KIND_FOURIER, h, emax)
    elif kind == KIND_MIN_JERK:
        _reference_lanes(buf, nb, KIND_MIN_JERK, h, emax)
    elif kind == KIND_STEP:
        _reference_lanes(buf, nb, KIND_STEP, h, emax)
    else:  # KIND_CIRCLE
        _reference_scalar(buf, nb, arms, tkind, tparams, h, emax)


@njit_lanes
def _record(buf, nb, arms, rec, record, k, h):
    """Write the record row of control step ``k`` of every arm that took it (scalar)."""
    for l in range(nb):
        if buf[_OK * _SLOT + l] == 0.0:
            continue
        row = rec[arms[l], k]
        if record == L.REC_COMPACT:
            row[L.RC_Q], row[L.RC_Q + 1] = buf[_Q1 * _SLOT + l], buf[_Q2 * _SLOT + l]
            row[L.RC_QD], row[L.RC_QD + 1] = buf[_QD * _SLOT + l], buf[(_QD + 1) * _SLOT + l]
            row[L.RC_TAU], row[L.RC_TAU + 1] = (buf[_TAU * _SLOT + l],
                                                buf[(_TAU + 1) * _SLOT + l])
        else:
            row[L.R_T] = buf[_TICK * _SLOT + l] * h
            for j in range(2):
                row[L.R_Q + j] = buf[(_Q1 + j) * _SLOT + l]
                row[L.R_DQ + j] = buf[(_DQ1 + j) * _SLOT + l]
                row[L.R_QD + j] = buf[(_QD + j) * _SLOT + l]
                row[L.R_DQD + j] = buf[(_DQD + j) * _SLOT + l]
                row[L.R_TAU + j] = buf[(_TAU + j) * _SLOT + l]
                row[L.R_QM + j] = buf[(_QOUT + j) * _SLOT + l]
                row[L.R_DQM + j] = buf[(_DQOUT + j) * _SLOT + l]
                row[L.R_F + j] = buf[(_F + j) * _SLOT + l]
                row[L.R_TAUA + j] = buf[(_TAU + j) * _SLOT + l]  # effects off: as commanded


@njit_inline
def _pick(c, a, b, mz):
    """``a if c else b``, exactly, written so that LLVM keeps it on SIMD lanes when ``a`` and
    ``b`` are both loads from ``buf``: as such a select it becomes one load from a selected
    address, which does not vectorise. ``(a if c else mz) + (mz if c else b)`` with ``mz`` =
    -0.0 loaded at run time (``_MZ``, so that the sum is not folded back) is ``a + (-0.0)`` or
    ``(-0.0) + b``: ``a`` or ``b`` bit for bit, signed zeros, infinities and NaN included."""
    return (a if c else mz) + (mz if c else b)


@njit_inline
def _draw(buf, nb, keys, channel, dst):
    """A pair of standard normals per arm at its tick on ``channel`` into ``dst``, ``dst + 1``:
    :func:`twolink_gym.effects.normal_pair`'s operations in three loops, the hashing and the
    Box-Muller step on SIMD lanes, the logarithms (the C library's) in a loop of their own.
    Every lane draws; the callers read the draws of the arms they concern."""
    for l in range(nb):
        u1, u2 = _uniform_pair(keys[l], keys[_SLOT + l], buf[_TICK * _SLOT + l], channel)
        buf[dst * _SLOT + l], buf[(dst + 1) * _SLOT + l] = u1, u2
    for l in range(nb):
        buf[dst * _SLOT + l] = np.log(buf[dst * _SLOT + l])
    for l in range(nb):
        z0, z1 = _box_muller(buf[dst * _SLOT + l], buf[(dst + 1) * _SLOT + l])
        buf[dst * _SLOT + l], buf[(dst + 1) * _SLOT + l] = z0, z1


@njit_inline
def _ring(buf, nb, n_slots):
    """:func:`twolink_gym.effects.ring_push` on SIMD lanes, for the arms that took the step
    and have a delay d: the command (in ``_FXA``) into the arm's slot of this step (``_RS``,
    step mod the ring's length ``d // n_ctrl + 2``), and ``_FXA``, ``_FXB`` the commands of
    steps ``step - d // n_ctrl - 1`` and ``step - d // n_ctrl`` (zero before the first),
    ``_FXR`` = ``d % n_ctrl``. Each lane's slot differs, so every slot is visited and selected
    by a mask (:func:`_pick`); the slot then moves on by one. Whole numbers in float64,
    compared and added (exact), no division in the loop: :func:`_ring_start` did those once
    per block."""
    for l in range(nb):
        use = (buf[_OK * _SLOT + l] != 0.0) & (buf[_DLY * _SLOT + l] != 0.0)
        cur, nr = buf[_RS * _SLOT + l], buf[_RNR * _SLOT + l]
        sb = cur - buf[_RDC * _SLOT + l]
        sb = sb + nr if sb < 0.0 else sb
        sa = sb - 1.0
        sa = sa + nr if sa < 0.0 else sa
        tick = buf[_TICK * _SLOT + l]
        buf[_RSB * _SLOT + l] = sb if tick >= buf[_RTB * _SLOT + l] else -1.0
        buf[_RSA * _SLOT + l] = sa if tick >= buf[_RTA * _SLOT + l] else -1.0
        buf[_RS * _SLOT + l] = cur if use else -1.0  # the slot to store into (none: -1)
        nxt = cur + 1.0
        buf[_RNX * _SLOT + l] = 0.0 if nxt == nr else nxt
        buf[_FXR * _SLOT + l] = buf[_RFR * _SLOT + l] if use else 0.0
        for j in range(2):
            buf[(_RGA + j) * _SLOT + l] = 0.0
            buf[(_RGB + j) * _SLOT + l] = 0.0
    for s in range(n_slots):  # store, then read (b is this step's command when d < n_ctrl)
        fs = float(s)
        for j in range(2):
            for l in range(nb):
                k = (_RING_AT + 2 * s + j) * _SLOT + l
                buf[k] = _pick(buf[_RS * _SLOT + l] == fs, buf[(_FXA + j) * _SLOT + l], buf[k],
                               buf[_MZ * _SLOT + l])
    for s in range(n_slots):
        fs = float(s)
        for j in range(2):
            for l in range(nb):
                k = (_RING_AT + 2 * s + j) * _SLOT + l
                ga, gb = (_RGA + j) * _SLOT + l, (_RGB + j) * _SLOT + l
                mz = buf[_MZ * _SLOT + l]
                buf[ga] = _pick(buf[_RSA * _SLOT + l] == fs, buf[k], buf[ga], mz)
                buf[gb] = _pick(buf[_RSB * _SLOT + l] == fs, buf[k], buf[gb], mz)
    for j in range(2):
        for l in range(nb):
            use = buf[_RS * _SLOT + l] >= 0.0
            a, b = (_FXA + j) * _SLOT + l, (_FXB + j) * _SLOT + l
            mz = buf[_MZ * _SLOT + l]
            buf[a] = _pick(use, buf[(_RGA + j) * _SLOT + l], buf[a], mz)
            buf[b] = _pick(use, buf[(_RGB + j) * _SLOT + l], buf[b], mz)
    for l in range(nb):  # the next step's slot (an arm that did not store stops here)
        buf[_RS * _SLOT + l] = buf[_RNX * _SLOT + l] if buf[_RS * _SLOT + l] >= 0.0 else -1.0


@njit_inline
def _ring_of(buf, nb, n_slots):
    """:func:`_ring` with the number of slots a constant for rings of up to 8 slots (a delay
    of up to 6 control periods): with it known, the slot loops unroll and run on SIMD lanes;
    counted at run time they do not (7x slower)."""
    if n_slots == 2:
        _ring(buf, nb, 2)
    elif n_slots == 3:
        _ring(buf, nb, 3)
    elif n_slots == 4:
        _ring(buf, nb, 4)
    elif n_slots == 5:
        _ring(buf, nb, 5)
    elif n_slots == 6:
        _ring(buf, nb, 6)
    elif n_slots == 7:
        _ring(buf, nb, 7)
    elif n_slots == 8:
        _ring(buf, nb, 8)
    else:
        _ring(buf, nb, n_slots)


@njit_lanes
def _ring_start(buf, nb, n_ctrl, aligned):
    """Each arm's ring constants and its slot at the block's start (scalar, once per block):
    d // n_ctrl, the length d // n_ctrl + 2, d % n_ctrl, the ticks (d // n_ctrl + 1) n_ctrl
    and (d // n_ctrl) n_ctrl before which the ring's a and b are zero, and the slot
    (tick // n_ctrl) mod the length.

    Returns ``(one, slot, dc, nr)``: ``one`` if the running arms with a delay share their
    ring's phase (the block ``aligned`` and their delays equal; then every step's slots are
    the same for all, :func:`_ring_one`), with that slot, d // n_ctrl and length."""
    one = aligned
    d0, slot0, dc0, nr0 = -1, 0, 0, 2
    for l in range(nb):
        d = int(buf[_DLY * _SLOT + l])
        dc = d // n_ctrl
        nr = dc + 2
        slot = (int(buf[_TICK * _SLOT + l]) // n_ctrl) % nr
        buf[_RDC * _SLOT + l] = dc
        buf[_RNR * _SLOT + l] = nr
        buf[_RFR * _SLOT + l] = d % n_ctrl
        buf[_RTA * _SLOT + l] = (dc + 1) * n_ctrl
        buf[_RTB * _SLOT + l] = dc * n_ctrl
        buf[_RS * _SLOT + l] = slot
        if d != 0 and buf[_STATUS * _SLOT + l] == L.STATUS_OK:
            if d0 < 0:
                d0, slot0, dc0, nr0 = d, slot, dc, nr
            elif d != d0:
                one = False
    return one, slot0, dc0, nr0


@njit_inline
def _ring_one(buf, nb, slot, sa, sb):
    """:func:`_ring` for a block whose arms with a delay share the ring's phase: this step's
    command into ``slot``, ``_FXA``, ``_FXB`` from slots ``sa`` and ``sb`` (-1: none yet,
    zero), ``_FXR`` the remainder, on the arms that took the step and have a delay. The same
    copies as :func:`_ring`'s masks make, without a pass over every slot. The slots are read
    and written through views of ``buf``: indexed at an offset known only at run time, the
    loops would not run on SIMD lanes."""
    ring_s = buf[(_RING_AT + 2 * slot) * _SLOT:(_RING_AT + 2 * slot + 2) * _SLOT]
    ka, kb = _RING_AT + 2 * max(sa, 0), _RING_AT + 2 * max(sb, 0)
    ring_a = buf[ka * _SLOT:(ka + 2) * _SLOT]
    ring_b = buf[kb * _SLOT:(kb + 2) * _SLOT]
    va, vb = sa >= 0, sb >= 0
    for l in range(nb):
        use = (buf[_OK * _SLOT + l] != 0.0) & (buf[_DLY * _SLOT + l] != 0.0)
        r = buf[_RFR * _SLOT + l]
        buf[_FXR * _SLOT + l] = r if use else 0.0
    for j in range(2):  # store, then read (b is this step's command when d < n_ctrl)
        for l in range(nb):
            use = (buf[_OK * _SLOT + l] != 0.0) & (buf[_DLY * _SLOT + l] != 0.0)
            k = j * _SLOT + l
            ring_s[k] = _pick(use, buf[(_FXA + j) * _SLOT + l], ring_s[k], buf[_MZ * _SLOT + l])
    for j in range(2):
        for l in range(nb):
            use = (buf[_OK * _SLOT + l] != 0.0) & (buf[_DLY * _SLOT + l] != 0.0)
            ga, gb = ring_a[j * _SLOT + l], ring_b[j * _SLOT + l]
            a, b = (_FXA + j) * _SLOT + l, (_FXB + j) * _SLOT + l
            mz = buf[_MZ * _SLOT + l]
            buf[a] = _pick(use, ga if va else 0.0, buf[a], mz)
            buf[b] = _pick(use, gb if vb else 0.0, buf[b], mz)


@njit_lanes
def _fx_command(buf, nb, keys, n_ctrl, n_slots, delays, tnoisy, one, slot, sa, sb):
    """The loop's effects at a control step, on SIMD lanes, for each arm that took it: the
    command through the response factor, into the delay's ring (``delays``: some arm has a
    delay; ``one``: its slots are ``slot``, ``sa``, ``sb`` for every arm, else each arm's
    own), the step's torque noise drawn (``tnoisy``) --
    :func:`twolink_gym.effects.command_effects`' operations."""
    for j in range(2):
        for l in range(nb):
            k = (_RSV + j) * _SLOT + l
            c = _response_step(buf[(_TAU + j) * _SLOT + l], buf[k], buf[(_RSK + j) * _SLOT + l])
            buf[k] = c if buf[_OK * _SLOT + l] != 0.0 else buf[k]
            buf[(_FXA + j) * _SLOT + l] = c
            buf[(_FXB + j) * _SLOT + l] = c
    for l in range(nb):
        buf[_FXR * _SLOT + l] = 0.0
    if delays:
        if one:
            _ring_one(buf, nb, slot, sa, sb)
        else:
            _ring_of(buf, nb, n_slots)
    if tnoisy:
        _draw(buf, nb, keys, CH_TORQUE, _FXN)
        for j in range(2):
            for l in range(nb):
                k = (_FXN + j) * _SLOT + l
                buf[k] = buf[(_TNS + j) * _SLOT + l] * buf[k]


@njit_inline
def _fx_tick_lanes(buf, nb, r, rippled):
    """The torque each arm's plant gets over tick ``r`` of the control step, on SIMD lanes:
    the delayed command through the lag (advanced on running arms), plus the step's torque
    noise and (``rippled``: some arm has it) the ripple -- the operations of
    :func:`twolink_gym.effects.tick_torque`, in its order (the pulses follow in
    :func:`_fx_pulses`)."""
    fr = float(r)
    for j in range(2):
        for l in range(nb):
            run = buf[_STATUS * _SLOT + l] == L.STATUS_OK
            # effects.delayed, as a _pick: both commands are loads
            u = _pick(fr < buf[_FXR * _SLOT + l], buf[(_FXA + j) * _SLOT + l],
                      buf[(_FXB + j) * _SLOT + l], buf[_MZ * _SLOT + l])
            k = (_LAGY + j) * _SLOT + l
            m, y = _lag_step(u, buf[k], buf[(_LAGA + j) * _SLOT + l],
                             buf[(_LAGC + j) * _SLOT + l])
            buf[k] = y if run else buf[k]
            ns = buf[(_TNS + j) * _SLOT + l]
            m = m + buf[(_FXN + j) * _SLOT + l] if ns != 0.0 else m
            if rippled:
                m = m + buf[(_RIPV + j) * _SLOT + l] if buf[(_RIPA + j) * _SLOT + l] != 0.0 \
                    else m
            buf[(_TAUA + j) * _SLOT + l] = m


@njit_lanes
def _fx_tick(buf, nb, r, rippled):
    """:func:`_fx_tick_lanes`, compiled with the ripple (:func:`_fx_ripple` first) and
    without: in the loop, the ripple's sine would be computed for every arm whatever its
    amplitude."""
    if rippled:
        _fx_ripple(buf, nb)
        _fx_tick_lanes(buf, nb, r, True)
    else:
        _fx_tick_lanes(buf, nb, r, False)


@njit_inline
def _fx_ripple(buf, nb):
    """Each arm's ripple at its angles into ``_RIPV`` (:func:`twolink_gym.effects.ripple`), in
    a loop of its own: beside the lag's and the noise's arithmetic, the sine vectorised less
    well."""
    for j in range(2):
        for l in range(nb):
            buf[(_RIPV + j) * _SLOT + l] = _ripple(
                buf[(_Q1 + j) * _SLOT + l], buf[(_RIPA + j) * _SLOT + l],
                buf[(_RIPH + j) * _SLOT + l], buf[(_RIPP + j) * _SLOT + l])


@njit_lanes
def _fx_pulses(buf, nb, h, n_pulses, pul):
    """:func:`_fx_pulses_n` with the number of pulses a constant (at most ``MAX_PULSES``, 8):
    counted at run time, the pulse loop does not run on SIMD lanes."""
    if n_pulses == 1:
        _fx_pulses_n(buf, nb, h, 1, pul)
    elif n_pulses == 2:
        _fx_pulses_n(buf, nb, h, 2, pul)
    elif n_pulses == 3:
        _fx_pulses_n(buf, nb, h, 3, pul)
    elif n_pulses == 4:
        _fx_pulses_n(buf, nb, h, 4, pul)
    elif n_pulses == 5:
        _fx_pulses_n(buf, nb, h, 5, pul)
    elif n_pulses == 6:
        _fx_pulses_n(buf, nb, h, 6, pul)
    elif n_pulses == 7:
        _fx_pulses_n(buf, nb, h, 7, pul)
    else:
        _fx_pulses_n(buf, nb, h, n_pulses, pul)


@njit_inline
def _fx_pulses_n(buf, nb, h, n_pulses, pul):
    """The torque pulses over this tick added to ``_TAUA``, on SIMD lanes: pulse p of an arm
    (start, duration, size on joint 1 and 2) at fields ``pul + 4 p ..``, the arm's number
    of pulses at ``_NPUL`` (:func:`twolink_gym.effects.add_pulse`, per joint in the pulses'
    order, as :func:`twolink_gym.effects.tick_torque`). The pulses are read through a view
    of ``buf``: indexed at the offset ``pul``, known only at run time, the loop would not run
    on SIMD lanes."""
    pv = buf[pul * _SLOT:]
    for p in range(n_pulses):
        fp = float(p)
        o = 4 * p
        for j in range(2):
            for l in range(nb):
                k = (_TAUA + j) * _SLOT + l
                u = buf[k]
                v = _add_pulse(u, buf[_TICK * _SLOT + l] * h, h, pv[o * _SLOT + l],
                               pv[(o + 1) * _SLOT + l], pv[(o + 2 + j) * _SLOT + l])
                buf[k] = v if fp < buf[_NPUL * _SLOT + l] else u


@njit_lanes
def _record_applied(buf, nb, arms, rec, k):
    """The applied torque of the step's first tick into the record's ``R_TAUA`` (scalar)."""
    for l in range(nb):
        if buf[_OK * _SLOT + l] != 0.0:
            rec[arms[l], k, L.R_TAUA] = buf[_TAUA * _SLOT + l]
            rec[arms[l], k, L.R_TAUA + 1] = buf[(_TAUA + 1) * _SLOT + l]


@njit_lanes
def _fx_sense(buf, nb, keys):
    """The sensor noise of every arm at its tick into ``_NZ`` (angles, then speeds): drawn
    for every lane, used by the sample of the arms due for one
    (:func:`twolink_gym.effects.sense_noise`' operations)."""
    _draw(buf, nb, keys, CH_ANGLE, _NZ)
    _draw(buf, nb, keys, CH_SPEED, _NZ + 2)
    for j in range(4):
        for l in range(nb):
            k = (_NZ + j) * _SLOT + l
            buf[k] = buf[(_NZS + j) * _SLOT + l] * buf[k]


@njit_lanes
def _steps(buf, nb, arms, kind, tkind, tparams, cid, linear, n_steps, fcfg, icfg, rec, record,
           disturbed, aligned, ticks):
    """The block's control steps (its arms in ``buf``), none of the loop's effects on."""
    h = fcfg[L.F_DT]
    tc_dt = fcfg[L.F_TC]
    n_ctrl, n_sens = icfg[L.I_CTRL_TICKS], icfg[L.I_SENS_TICKS]
    exact, filt_vel, filt_ang = icfg[L.I_EXACT] != 0, icfg[L.I_FILT_VEL] != 0, icfg[
        L.I_FILT_ANG] != 0
    dqmax, qmax = fcfg[L.F_DQMAX], fcfg[L.F_QMAX]
    emax, vlim = fcfg[L.F_EMAX], fcfg[L.F_VLIM]
    for k in range(n_steps):
        _reference_of(buf, nb, kind, arms, tkind, tparams, h, emax)
        _law_of(buf, nb, cid, linear, tc_dt)
        live = False
        for l in range(nb):
            live = live or buf[_OK * _SLOT + l] != 0.0
        if not live:
            break
        if record != L.REC_NONE:
            _record(buf, nb, arms, rec, record, k, h)
        for _ in range(n_ctrl):
            _tick_of(buf, nb, h, qmax, dqmax, vlim, disturbed)
            ticks += 1
            if not aligned:
                _sample(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, False)
            elif ticks % n_sens == 0:
                _sample(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, True)


@njit_lanes
def _steps_fx(buf, nb, arms, kind, tkind, tparams, cid, linear, n_steps, n_slots, keys, fcfg,
              icfg, rec, record, disturbed, noisy, pulsed, delays, tnoisy, rippled, aligned,
              ticks, n_pulses, p_first, p_last):
    """As :func:`_steps`, with the loop's effects (twolink_gym.effects): the command through
    the response factor and the delay at each control step, the applied torque before each
    plant tick, the sensor noise before each sample (``noisy``). ``keys``: the arms' noise
    stream keys (``FX_KEY``) as integers, word 0 of lane l at l, word 1 at ``LANES + l``;
    ``n_slots``: the delay ring's slots in ``buf`` (as many as in ``fx``); ``n_pulses``: the
    most pulses of an arm, ``p_first``, ``p_last``: the span of the block's pulses [s]."""
    h = fcfg[L.F_DT]
    tc_dt = fcfg[L.F_TC]
    n_ctrl, n_sens = icfg[L.I_CTRL_TICKS], icfg[L.I_SENS_TICKS]
    one, slot, dc, nr = False, 0, 0, 2
    if delays:
        one, slot, dc, nr = _ring_start(buf, nb, n_ctrl, aligned)
    exact, filt_vel, filt_ang = icfg[L.I_EXACT] != 0, icfg[L.I_FILT_VEL] != 0, icfg[
        L.I_FILT_ANG] != 0
    dqmax, qmax = fcfg[L.F_DQMAX], fcfg[L.F_QMAX]
    emax, vlim = fcfg[L.F_EMAX], fcfg[L.F_VLIM]
    for k in range(n_steps):
        _reference_of(buf, nb, kind, arms, tkind, tparams, h, emax)
        _law_of(buf, nb, cid, linear, tc_dt)
        live = False
        for l in range(nb):
            live = live or buf[_OK * _SLOT + l] != 0.0
        if not live:
            break
        if record != L.REC_NONE:
            _record(buf, nb, arms, rec, record, k, h)
        sa, sb = -1, -1  # one phase: the slots of the commands a and b (-1: none yet)
        if one:
            sb = slot - dc + (nr if slot < dc else 0) if ticks >= dc * n_ctrl else -1
            sa = (sb - 1 + (nr if sb == 0 else 0)) if ticks >= (dc + 1) * n_ctrl else -1
        _fx_command(buf, nb, keys, n_ctrl, n_slots, delays, tnoisy, one, slot, sa, sb)
        slot = slot + 1 if slot + 1 < nr else 0
        for r in range(n_ctrl):
            _fx_tick(buf, nb, r, rippled)
            # no pulse reaches [t, t + h) of the block's (aligned) arms: add_pulse would add
            # nothing (tested there as here)
            if pulsed and not (aligned and (ticks * h + h <= p_first or ticks * h >= p_last)):
                _fx_pulses(buf, nb, h, n_pulses, _RING_AT + 2 * n_slots)
            if record == L.REC_FULL and r == 0:
                _record_applied(buf, nb, arms, rec, k)
            _tick_fx_of(buf, nb, h, qmax, dqmax, vlim, disturbed)
            ticks += 1
            if noisy:
                if not aligned:
                    _fx_sense(buf, nb, keys)
                    _sample_noisy(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, False)
                elif ticks % n_sens == 0:
                    _fx_sense(buf, nb, keys)
                    _sample_noisy(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, True)
            elif not aligned:
                _sample(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, False)
            elif ticks % n_sens == 0:
                _sample(buf, nb, fcfg, exact, filt_vel, filt_ang, n_sens, True)


@njit_lanes
def _fx_copy_in(buf, nb, arms, plant, fx, keys, n_slots, pul):
    """The loop's effects of a block that has them, into ``buf`` (every arm's: one without
    effects gets its plant row's zeros and a response factor of 1) and ``keys``."""
    for l in range(nb):
        n = arms[l]
        keys[l], keys[_SLOT + l] = int(fx[n, L.FX_KEY]), int(fx[n, L.FX_KEY + 1])
        buf[_MZ * _SLOT + l] = -0.0
        buf[_DLY * _SLOT + l] = plant[n, L.P_DELAY]
        buf[_NPUL * _SLOT + l] = plant[n, L.P_NPULSE]
        for j in range(4 * int(plant[n, L.P_NPULSE])):
            buf[(pul + j) * _SLOT + l] = plant[n, L.P_PULSE + j]
        if plant[n, L.P_DELAY] != 0.0:
            for j in range(2 * n_slots):
                buf[(_RING_AT + j) * _SLOT + l] = fx[n, L.FX_RING + j]
        for j in range(2):
            buf[(_RSV + j) * _SLOT + l] = fx[n, L.FX_RESP + j]
            buf[(_RSK + j) * _SLOT + l] = plant[n, L.P_RESP + j]
            buf[(_NZS + j) * _SLOT + l] = plant[n, L.P_QNOISE + j]
            buf[(_NZS + 2 + j) * _SLOT + l] = plant[n, L.P_DQNOISE + j]
            buf[(_LAGY + j) * _SLOT + l] = fx[n, L.FX_LAG + j]
            buf[(_LAGA + j) * _SLOT + l] = plant[n, L.P_LAGA + j]
            buf[(_LAGC + j) * _SLOT + l] = plant[n, L.P_LAGC + j]
            buf[(_TNS + j) * _SLOT + l] = plant[n, L.P_TNOISE + j]
            buf[(_RIPA + j) * _SLOT + l] = plant[n, L.P_RIPA + j]
            buf[(_RIPH + j) * _SLOT + l] = plant[n, L.P_RIPH + j]
            buf[(_RIPP + j) * _SLOT + l] = plant[n, L.P_RIPP + j]


@njit_lanes
def _run_block(arms, nb, cid, linear, kind, n_steps, plant, model, cparams, tkind, tparams,
               fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec, record,
               steps_done):
    """Advance the arms ``arms[:nb]`` (one controller, one kind of reference) by up to
    ``n_steps`` control steps."""
    n_slots = (fx.shape[1] - L.FX_RING) // 2
    # the loop's effects: which ones some arm has; the most pulses of an arm, their span
    effects, noisy, pulsed = False, False, False
    delays, tnoisy, rippled = False, False, False
    n_pulses, p_first, p_last = 0, np.inf, -np.inf
    for l in range(nb):
        n = arms[l]
        on, sn, pu = effects_on(plant[n])
        effects = effects or on
        noisy = noisy or sn
        pulsed = pulsed or pu
        delays = delays or plant[n, L.P_DELAY] != 0.0
        tnoisy = tnoisy or plant[n, L.P_TNOISE] != 0.0 or plant[n, L.P_TNOISE + 1] != 0.0
        rippled = rippled or plant[n, L.P_RIPA] != 0.0 or plant[n, L.P_RIPA + 1] != 0.0
        n_pulses = max(n_pulses, int(plant[n, L.P_NPULSE]))
        for p in range(int(plant[n, L.P_NPULSE])):
            o = L.P_PULSE + 4 * p
            p_first = min(p_first, plant[n, o])
            p_last = max(p_last, plant[n, o] + plant[n, o + 1])
    pul = _RING_AT + 2 * n_slots  # the pulses' fields (_fx_pulses)
    # a block without effects uses the fields before _TAUA only
    buf = np.zeros((pul + 4 * n_pulses if effects else _TAUA) * _SLOT)
    keys = np.zeros(2 * _SLOT, dtype=np.int64)
    disturbed = False
    for l in range(nb):  # copy in
        n = arms[l]
        for j in range(4):
            buf[(_Q1 + j) * _SLOT + l] = x[n, j]
        buf[_TICK * _SLOT + l] = tick[n]
        buf[_STATUS * _SLOT + l] = status[n]
        for j in range(2):
            buf[(_QPREV + j) * _SLOT + l] = sens[n, L.S_QPREV + j]
            buf[(_QOUT + j) * _SLOT + l] = sens[n, L.S_QOUT + j]
            buf[(_DQOUT + j) * _SLOT + l] = sens[n, L.S_DQOUT + j]
            buf[(_RES + j) * _SLOT + l] = residual[n, j]
        for j in range(4):
            buf[(_VZ + j) * _SLOT + l] = sens[n, L.S_VZ + j]
            buf[(_AZ + j) * _SLOT + l] = sens[n, L.S_AZ + j]
            buf[(_CS + j) * _SLOT + l] = cstate[n, j]
        for j in range(_N_PL):
            buf[(_PL + j) * _SLOT + l] = plant[n, _PL_ROWS[j]]
        for j in range(6):
            buf[(_MD + j) * _SLOT + l] = model[n, j]
        for j in range(12):
            buf[(_CP + j) * _SLOT + l] = cparams[n, j]
        for j in range(N_TRAJ_PARAMS):
            buf[(_TP + j) * _SLOT + l] = tparams[n, j]
        disturbed = disturbed or plant[n, L.P_DA] != 0.0 or plant[n, L.P_DA + 1] != 0.0
    if effects:
        _fx_copy_in(buf, nb, arms, plant, fx, keys, n_slots, pul)
    # running arms that share one tick stay in step: then a sample is due for all or none
    t0 = -1.0
    aligned = True
    for l in range(nb):
        if buf[_STATUS * _SLOT + l] == L.STATUS_OK:
            if t0 < 0.0:
                t0 = buf[_TICK * _SLOT + l]
            elif buf[_TICK * _SLOT + l] != t0:
                aligned = False
    ticks = int(t0)
    if effects:
        _steps_fx(buf, nb, arms, kind, tkind, tparams, cid, linear, n_steps, n_slots, keys,
                  fcfg, icfg, rec, record, disturbed, noisy, pulsed, delays, tnoisy, rippled,
                  aligned, ticks, n_pulses, p_first, p_last)
    else:
        _steps(buf, nb, arms, kind, tkind, tparams, cid, linear, n_steps, fcfg, icfg, rec,
               record, disturbed, aligned, ticks)
    for l in range(nb):  # copy out
        n = arms[l]
        for j in range(4):
            x[n, j] = buf[(_Q1 + j) * _SLOT + l]
        tick[n] = int(buf[_TICK * _SLOT + l])
        status[n] = int(buf[_STATUS * _SLOT + l])
        for j in range(2):
            sens[n, L.S_QPREV + j] = buf[(_QPREV + j) * _SLOT + l]
            sens[n, L.S_QOUT + j] = buf[(_QOUT + j) * _SLOT + l]
            sens[n, L.S_DQOUT + j] = buf[(_DQOUT + j) * _SLOT + l]
        for j in range(4):
            sens[n, L.S_VZ + j] = buf[(_VZ + j) * _SLOT + l]
            sens[n, L.S_AZ + j] = buf[(_AZ + j) * _SLOT + l]
            cstate[n, j] = buf[(_CS + j) * _SLOT + l]
        steps_done[n] = int(buf[_DONE * _SLOT + l])
        if effects:
            for j in range(2):
                fx[n, L.FX_LAG + j] = buf[(_LAGY + j) * _SLOT + l]
                fx[n, L.FX_RESP + j] = buf[(_RSV + j) * _SLOT + l]
            if plant[n, L.P_DELAY] != 0.0:
                for j in range(2 * n_slots):
                    fx[n, L.FX_RING + j] = buf[(_RING_AT + j) * _SLOT + l]


@njit_lanes
def _blocks(cid, cparams, tkind, n_threads):
    """Arms grouped by (controller, alpha = 1, kind of reference) into blocks.

    Returns ``(order, starts)``.

    Block ``b`` holds the arms ``order[starts[b]:starts[b + 1]]``. A group of ``m`` arms gets
    ``ceil(m / LANES)`` blocks, rounded up to a multiple of ``n_threads`` while blocks keep at
    least 4 arms, of equal sizes in multiples of 4 (a vector of doubles) except the last: 90
    arms on 2 threads run as 24 + 24 + 24 + 18, two blocks per thread. Which block an arm lands
    in changes nothing in its results.
    """
    n = cid.shape[0]
    key = np.empty(n, dtype=np.int64)
    for i in range(n):
        lin = (cid[i] == CTRL_NSMC or cid[i] == CTRL_NCSMC) and cparams[i, 10] == 1.0
        key[i] = (2 * cid[i] + (1 if lin else 0)) * 16 + tkind[i]
    order = np.argsort(key, kind="mergesort")
    starts = np.empty(n + 1, dtype=np.int64)
    nblk = 0
    r = 0
    while r < n:
        m = 1
        while r + m < n and key[order[r + m]] == key[order[r]]:
            m += 1
        k = (m + LANES - 1) // LANES
        if n_threads > 1 and k % n_threads != 0:
            k2 = (k + n_threads - 1) // n_threads * n_threads
            if m >= 4 * k2:
                k = k2
        size = (m + k - 1) // k
        size = min(LANES, (size + 3) // 4 * 4)
        end = r + m
        while r < end:
            starts[nblk] = r
            nblk += 1
            r = min(end, r + size)
    starts[nblk] = n
    return order, starts[:nblk + 1]


@njit_lanes
def _one_block(b, order, starts, n_steps, plant, model, cid, cparams, tkind, tparams,
               fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec, record, steps_done):
    arms = order[starts[b]:starts[b + 1]]
    first = arms[0]
    c = cid[first]
    linear = (c == CTRL_NSMC or c == CTRL_NCSMC) and cparams[first, 10] == 1.0
    _run_block(arms, arms.shape[0], c, linear, tkind[first], n_steps, plant, model, cparams,
               tkind, tparams, fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec,
               record, steps_done)


@njit_lanes
def run_serial(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
               x, sens, cstate, tick, status, residual, fx, rec, record, steps_done):
    """Advance every arm by ``n_steps`` control steps, block after block."""
    if icfg[L.I_ELEC] != 0:
        S.run_serial(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg, x, sens,
                     cstate, tick, status, residual, fx, rec, record, steps_done)
        return
    order, starts = _blocks(cid, cparams, tkind, 1)
    for b in range(starts.shape[0] - 1):
        _one_block(b, order, starts, n_steps, plant, model, cid, cparams, tkind, tparams,
                   fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec, record, steps_done)


@njit_lanes_parallel
def _run_parallel(n_threads, n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
                  x, sens, cstate, tick, status, residual, fx, rec, record, steps_done):
    if icfg[L.I_ELEC] != 0:
        S.run_parallel(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg, x,
                       sens, cstate, tick, status, residual, fx, rec, record, steps_done)
        return
    order, starts = _blocks(cid, cparams, tkind, n_threads)
    for b in prange(starts.shape[0] - 1):
        _one_block(b, order, starts, n_steps, plant, model, cid, cparams, tkind, tparams,
                   fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec, record, steps_done)


def run_parallel(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
                 x, sens, cstate, tick, status, residual, fx, rec, record, steps_done):
    """As :func:`run_serial`, blocks spread over numba's threads (same results, bit for bit)."""
    _run_parallel(numba.get_num_threads(), n_steps, plant, model, cid, cparams, tkind, tparams,
                  fcfg, icfg, x, sens, cstate, tick, status, residual, fx, rec, record, steps_done)
