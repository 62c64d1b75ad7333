"""The scalar rollout kernel: one arm after another, the motor electrics' path.

:mod:`twolink_gym._kernel` runs arms side by side on SIMD lanes and hands arms with the motor
electrics and current loop (``I_ELEC``) to this module, which is the kernel as it was before:
one arm at a time, the C library's sin/cos in the plant. Everything that runs per time step
is here, compiled by numba, with no allocation inside the loops. Time advances on an integer
grid of plant ticks (``F_DT`` seconds each; default 250 us);
``t = tick * dt`` is computed, never accumulated. One *control step* is:

1. the controller reads the latest sensor output (sampled at or before this tick) and the
   reference at ``t``, computes its torque, adds the injected residual and saturates it;
   the record row for this step is written (true state at ``t``, reference, torque, sensed
   state, sliding variable). Before that, an arm whose true tracking error exceeds
   ``F_EMAX`` on a joint stops with ``STATUS_LOST_TRACKING``, and after the law one whose
   torque command is NaN, whose saturated torque is infinite or whose controller state or
   sliding variable is not finite (gains or models that overflow float64) stops with
   ``STATUS_DIVERGED`` (no row is written either way);
2. ``I_CTRL_TICKS`` plant ticks follow, the torque held (ZOH). Each tick runs the current loop
   when enabled (PI on the filtered current, voltage held over the tick), one RK4 step of the
   plant, the divergence checks (non-finite or beyond the numerical guards:
   ``STATUS_DIVERGED``; a joint faster than ``F_VLIM``: ``STATUS_OVERSPEED``), and -- when
   the new tick is a multiple of ``I_SENS_TICKS`` -- a sensor sample.

So a state saved between control steps (plant, sensor, filter, controller integrators, tick)
is all there is: arms can be stepped in chunks of K control steps and resumed, which is what
the Gymnasium envs and the tuners do. Arms are independent; :func:`run_parallel` spreads them
over threads with identical results to :func:`run_serial`. (The controller law is the shared
:func:`twolink_gym.controllers.control_law`, so the model's sines are the polynomials of
:mod:`twolink_gym.trig` here too.)
"""

from __future__ import annotations

import numpy as np

from . import layout as L
from .controllers import control_law
from .dynamics import accel_terms
from .effects import (
    command_effects,
    effects_on,
    sense_noise,
    tick_torque,
)
from .jit import njit, njit_parallel, prange
from .sensing import biquad_step, quantize
from .trajectories import traj_terms_jit as traj_terms


@njit
def _deriv(t, q1, q2, dq1, dq2, i1, i2, tc1, tc2, v1, v2, pp, elec, ex1, ex2, fx):
    """Time derivative of the plant state (q, dq, i) under torque command / voltage (held).

    With the motor electrics, ``fx`` adds the effects' torque ``ex`` (ripple, torque noise,
    pulses) to the motors'; without, ``tc`` already holds it."""
    if elec:
        tm1 = pp[L.P_N1] * pp[L.P_KT] * i1
        tm2 = pp[L.P_N2] * pp[L.P_KT] * i2
        if fx:
            tm1 = tm1 + ex1
            tm2 = tm2 + ex2
        di1 = (v1 - pp[L.P_R] * i1 - pp[L.P_KT] * pp[L.P_N1] * dq1) / pp[L.P_LIND]
        di2 = (v2 - pp[L.P_R] * i2 - pp[L.P_KT] * pp[L.P_N2] * dq2) / pp[L.P_LIND]
    else:
        tm1, tm2, di1, di2 = tc1, tc2, 0.0, 0.0
    ve = pp[L.P_VEPS]
    # friction b dq + Fc * dq / sqrt(dq^2 + v_eps^2): a smooth Coulomb term
    f1 = pp[L.P_B1] * dq1 + pp[L.P_FC1] * dq1 / np.sqrt(dq1 * dq1 + ve * ve)
    f2 = pp[L.P_B2] * dq2 + pp[L.P_FC2] * dq2 / np.sqrt(dq2 * dq2 + ve * ve)
    d1 = pp[L.P_D0]
    d2 = pp[L.P_D0 + 1]
    if pp[L.P_DA] != 0.0:
        d1 += pp[L.P_DA] * np.sin(pp[L.P_DW] * t + pp[L.P_DP])
    if pp[L.P_DA + 1] != 0.0:
        d2 += pp[L.P_DA + 1] * np.sin(pp[L.P_DW + 1] * t + pp[L.P_DP + 1])
    a1, a2 = accel_terms(q1, q2, dq1, dq2, tm1 - f1 + d1, tm2 - f2 + d2,
                         pp[L.P_A1], pp[L.P_A2], pp[L.P_A3], pp[L.P_GB1], pp[L.P_GB2],
                         pp[L.P_MODE], pp[L.P_J1], pp[L.P_J2])
    return dq1, dq2, a1, a2, di1, di2


@njit
def _rk4(t, h, x, tc1, tc2, v1, v2, pp, elec, ex1, ex2, fx):
    """One classical RK4 step of length h on the state row x (updated in place)."""
    q1, q2, dq1, dq2, i1, i2 = x[0], x[1], x[2], x[3], x[4], x[5]
    hh = 0.5 * h
    a0, a1, a2, a3, a4, a5 = _deriv(t, q1, q2, dq1, dq2, i1, i2, tc1, tc2, v1, v2, pp, elec,
                                    ex1, ex2, fx)
    b0, b1, b2, b3, b4, b5 = _deriv(t + hh, q1 + hh * a0, q2 + hh * a1, dq1 + hh * a2,
                                    dq2 + hh * a3, i1 + hh * a4, i2 + hh * a5,
                                    tc1, tc2, v1, v2, pp, elec, ex1, ex2, fx)
    c0, c1, c2, c3, c4, c5 = _deriv(t + hh, q1 + hh * b0, q2 + hh * b1, dq1 + hh * b2,
                                    dq2 + hh * b3, i1 + hh * b4, i2 + hh * b5,
                                    tc1, tc2, v1, v2, pp, elec, ex1, ex2, fx)
    d0, d1, d2, d3, d4, d5 = _deriv(t + h, q1 + h * c0, q2 + h * c1, dq1 + h * c2,
                                    dq2 + h * c3, i1 + h * c4, i2 + h * c5,
                                    tc1, tc2, v1, v2, pp, elec, ex1, ex2, fx)
    s = h / 6.0
    x[0] = q1 + s * (a0 + 2.0 * (b0 + c0) + d0)
    x[1] = q2 + s * (a1 + 2.0 * (b1 + c1) + d1)
    x[2] = dq1 + s * (a2 + 2.0 * (b2 + c2) + d2)
    x[3] = dq2 + s * (a3 + 2.0 * (b3 + c3) + d3)
    x[4] = i1 + s * (a4 + 2.0 * (b4 + c4) + d4)
    x[5] = i2 + s * (a5 + 2.0 * (b5 + c5) + d5)


@njit
def _sample(x, ss, fcfg, icfg, pp, fxs, tick, noisy):
    """Sensor sample: Hall quantisation, backward-difference velocity, filters (or exact).

    ``noisy``: the angle noise enters before the quantisation, the speed noise after the
    filter (docs/model.md, "The loop's effects")."""
    nq1, nq2, ndq1, ndq2 = 0.0, 0.0, 0.0, 0.0
    if noisy:
        nq1, nq2, ndq1, ndq2 = sense_noise(pp, fxs, tick)
    if icfg[L.I_EXACT]:
        ss[L.S_QOUT], ss[L.S_QOUT + 1] = x[0], x[1]
        ss[L.S_DQOUT], ss[L.S_DQOUT + 1] = x[2], x[3]
        if noisy:
            for j in range(2):
                if pp[L.P_QNOISE + j] != 0.0:
                    ss[L.S_QOUT + j] = x[j] + (nq1 if j == 0 else nq2)
                if pp[L.P_DQNOISE + j] != 0.0:
                    ss[L.S_DQOUT + j] = x[2 + j] + (ndq1 if j == 0 else ndq2)
        return
    res, ts = fcfg[L.F_RES], fcfg[L.F_TS]
    for j in range(2):
        qj = x[j]
        if noisy and pp[L.P_QNOISE + j] != 0.0:
            qj = qj + (nq1 if j == 0 else nq2)
        qq = quantize(qj, res)
        vraw = (qq - ss[L.S_QPREV + j]) / ts
        ss[L.S_QPREV + j] = qq
        if icfg[L.I_FILT_VEL]:
            k = L.S_VZ + 2 * j
            y, ss[k], ss[k + 1] = biquad_step(vraw, ss[k], ss[k + 1], fcfg[L.F_VF],
                                              fcfg[L.F_VF + 1], fcfg[L.F_VF + 2],
                                              fcfg[L.F_VF + 3], fcfg[L.F_VF + 4])
            ss[L.S_DQOUT + j] = y
        else:
            ss[L.S_DQOUT + j] = vraw
        if noisy and pp[L.P_DQNOISE + j] != 0.0:
            ss[L.S_DQOUT + j] = ss[L.S_DQOUT + j] + (ndq1 if j == 0 else ndq2)
        if icfg[L.I_FILT_ANG]:
            k = L.S_AZ + 2 * j
            y, ss[k], ss[k + 1] = biquad_step(qq, ss[k], ss[k + 1], fcfg[L.F_AF],
                                              fcfg[L.F_AF + 1], fcfg[L.F_AF + 2],
                                              fcfg[L.F_AF + 3], fcfg[L.F_AF + 4])
            ss[L.S_QOUT + j] = y
        else:
            ss[L.S_QOUT + j] = qq


@njit
def _pi_joint(j, x, ss, pp, fcfg, tc, h):
    """PI current control of joint j on its filtered current; returns the held voltage."""
    vmax, imax = pp[L.P_VMAX], pp[L.P_IMAX]
    k = L.S_CZ + 2 * j
    i_f, ss[k], ss[k + 1] = biquad_step(x[4 + j], ss[k], ss[k + 1], fcfg[L.F_CF],
                                        fcfg[L.F_CF + 1], fcfg[L.F_CF + 2],
                                        fcfg[L.F_CF + 3], fcfg[L.F_CF + 4])
    ss[L.S_IF + j] = i_f
    i_ref = min(imax, max(-imax, tc / (pp[L.P_KT] * pp[L.P_N1 + j])))
    err = i_ref - i_f
    integ = min(vmax, max(-vmax, ss[L.S_IINT + j] + pp[L.P_KI] * err * h))  # anti-windup
    ss[L.S_IINT + j] = integ
    return min(vmax, max(-vmax, pp[L.P_KP] * err + integ))


@njit
def _run_arm(n, n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
             x, sens, cstate, tick, status, residual, fx, rec, record, steps_done):
    """Advance arm ``n`` by up to ``n_steps`` control steps (fewer if it diverges).

    ``record`` is ``REC_NONE``, ``REC_FULL`` (rows of ``N_REC`` fields) or ``REC_COMPACT``
    (rows of ``N_REC_COMPACT``: q, q_d, tau -- what the metrics need).
    """
    pp, mp, cp, tp = plant[n], model[n], cparams[n], tparams[n]
    xs, ss, cs, fxs = x[n], sens[n], cstate[n], fx[n]
    fxon, noisy, pulsed = effects_on(pp)
    h = fcfg[L.F_DT]
    tc_dt = fcfg[L.F_TC]
    n_ctrl, n_sens = icfg[L.I_CTRL_TICKS], icfg[L.I_SENS_TICKS]
    elec = icfg[L.I_ELEC] != 0
    dqmax, qmax = fcfg[L.F_DQMAX], fcfg[L.F_QMAX]
    emax, vlim = fcfg[L.F_EMAX], fcfg[L.F_VLIM]
    tmax1, tmax2 = pp[L.P_TMAX1], pp[L.P_TMAX2]
    r1, r2 = residual[n, 0], residual[n, 1]
    k_done = 0
    for k in range(n_steps):
        if status[n] != L.STATUS_OK:
            break
        t = tick[n] * h
        qd1, qd2, dqd1, dqd2, ddqd1, ddqd2 = traj_terms(tkind[n], tp, t)
        if abs(qd1 - xs[0]) > emax or abs(qd2 - xs[1]) > emax:  # the arm is lost
            status[n] = L.STATUS_LOST_TRACKING
            break
        tau1, tau2, cs[0], cs[1], cs[2], cs[3], f1, f2 = control_law(
            cid[n], cp, mp, ss[L.S_QOUT], ss[L.S_QOUT + 1], ss[L.S_DQOUT],
            ss[L.S_DQOUT + 1], qd1, qd2, dqd1, dqd2, ddqd1, ddqd2,
            cs[0], cs[1], cs[2], cs[3], tc_dt)
        u1 = tau1 + r1
        u2 = tau2 + r2
        tau1 = min(tmax1, max(-tmax1, u1))  # min/max would turn a NaN into a limit
        tau2 = min(tmax2, max(-tmax2, u2))
        if not (u1 == u1 and u2 == u2 and abs(tau1) < np.inf and abs(tau2) < np.inf
                and abs(f1) < np.inf and abs(f2) < np.inf and abs(cs[0]) < np.inf
                and abs(cs[1]) < np.inf and abs(cs[2]) < np.inf and abs(cs[3]) < np.inf):
            status[n] = L.STATUS_DIVERGED  # the controller's output or state overflowed
            break
        ta1, ta2, tb1, tb2, tn1, tn2, b = tau1, tau2, tau1, tau2, 0.0, 0.0, 0
        if fxon:
            ta1, ta2, tb1, tb2, tn1, tn2, b = command_effects(pp, fxs, tick[n], n_ctrl, tau1,
                                                              tau2)
        if record == L.REC_COMPACT:
            row = rec[n, k]
            row[L.RC_Q], row[L.RC_Q + 1] = xs[0], xs[1]
            row[L.RC_QD], row[L.RC_QD + 1] = qd1, qd2
            row[L.RC_TAU], row[L.RC_TAU + 1] = tau1, tau2
        elif record == L.REC_FULL:
            row = rec[n, k]
            row[L.R_T] = t
            row[L.R_Q], row[L.R_Q + 1] = xs[0], xs[1]
            row[L.R_DQ], row[L.R_DQ + 1] = xs[2], xs[3]
            row[L.R_QD], row[L.R_QD + 1] = qd1, qd2
            row[L.R_DQD], row[L.R_DQD + 1] = dqd1, dqd2
            row[L.R_TAU], row[L.R_TAU + 1] = tau1, tau2
            row[L.R_QM], row[L.R_QM + 1] = ss[L.S_QOUT], ss[L.S_QOUT + 1]
            row[L.R_DQM], row[L.R_DQM + 1] = ss[L.S_DQOUT], ss[L.S_DQOUT + 1]
            row[L.R_F], row[L.R_F + 1] = f1, f2
            row[L.R_TAUA], row[L.R_TAUA + 1] = tau1, tau2
        k_done = k + 1
        v1, v2 = 0.0, 0.0
        tc1, tc2, ex1, ex2 = tau1, tau2, 0.0, 0.0
        for r in range(n_ctrl):
            if fxon:
                m1, m2, ap1, ap2 = tick_torque(pp, fxs, r, b, ta1, ta2, tb1, tb2, tn1, tn2,
                                               xs[0], xs[1], tick[n] * h, h, pulsed)
                if record == L.REC_FULL and r == 0:
                    rec[n, k, L.R_TAUA], rec[n, k, L.R_TAUA + 1] = ap1, ap2
                if elec:  # the lagged, delayed command to the current loop, the rest added
                    tc1, tc2, ex1, ex2 = m1, m2, ap1 - m1, ap2 - m2
                else:
                    tc1, tc2 = ap1, ap2
            if elec:
                v1 = _pi_joint(0, xs, ss, pp, fcfg, tc1, h)
                v2 = _pi_joint(1, xs, ss, pp, fcfg, tc2, h)
            _rk4(tick[n] * h, h, xs, tc1, tc2, v1, v2, pp, elec, ex1, ex2, fxon)
            tick[n] += 1
            if not (abs(xs[0]) < qmax and abs(xs[1]) < qmax and abs(xs[2]) < dqmax
                    and abs(xs[3]) < dqmax and abs(xs[4]) < 1e6 and abs(xs[5]) < 1e6):
                status[n] = L.STATUS_DIVERGED
                break
            if abs(xs[2]) > vlim or abs(xs[3]) > vlim:
                status[n] = L.STATUS_OVERSPEED
                break
            if tick[n] % n_sens == 0:
                _sample(xs, ss, fcfg, icfg, pp, fxs, tick[n], noisy)
    steps_done[n] = k_done


@njit
def run_serial(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
               x, sens, cstate, tick, status, residual, fx, rec, record,
               steps_done):
    """Advance every arm by ``n_steps`` control steps, one after another."""
    for n in range(x.shape[0]):
        _run_arm(n, n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
                 x, sens, cstate, tick, status, residual, fx, rec, record, steps_done)


@njit_parallel
def run_parallel(n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
                 x, sens, cstate, tick, status, residual, fx, rec, record,
                 steps_done):
    """As :func:`run_serial`, arms spread over numba's threads (same results, bit for bit)."""
    for n in prange(x.shape[0]):
        _run_arm(n, n_steps, plant, model, cid, cparams, tkind, tparams, fcfg, icfg,
                 x, sens, cstate, tick, status, residual, fx, rec, record, steps_done)


@njit
def init_arms(idx, q0, dq0, plant, fcfg, icfg, x, sens, cstate, tick, status, fx):
    """Reset arms ``idx`` to rest state (q0, dq0) [rows of q0/dq0 match idx] at tick 0.

    The sensor starts as if the arm had been moving steadily at ``dq0``: its last quantised
    angle is that of ``q0 - dq0 Ts`` and the filters rest at their inputs. Currents start at
    zero, the controller integrators at zero, the effects' lag, response and delay states at
    zero (the drive outputs nothing before its first command); each arm's noise key is kept.
    """
    res, ts = fcfg[L.F_RES], fcfg[L.F_TS]
    for r in range(idx.shape[0]):
        n = idx[r]
        xs, ss = x[n], sens[n]
        ss[:] = 0.0
        cstate[n, :] = 0.0
        fx[n, L.FX_LAG:] = 0.0
        for j in range(2):
            xs[j] = q0[r, j]
            xs[2 + j] = dq0[r, j]
            xs[4 + j] = 0.0
            if icfg[L.I_EXACT]:
                ss[L.S_QOUT + j] = q0[r, j]
                ss[L.S_DQOUT + j] = dq0[r, j]
                continue
            qq = quantize(q0[r, j], res)
            ss[L.S_QPREV + j] = qq
            vel = (qq - quantize(q0[r, j] - dq0[r, j] * ts, res)) / ts
            ss[L.S_QOUT + j] = qq
            ss[L.S_DQOUT + j] = vel
            if icfg[L.I_FILT_VEL]:
                ss[L.S_VZ + 2 * j] = fcfg[L.F_VZ] * vel
                ss[L.S_VZ + 2 * j + 1] = fcfg[L.F_VZ + 1] * vel
            if icfg[L.I_FILT_ANG]:
                ss[L.S_AZ + 2 * j] = fcfg[L.F_AZ] * qq
                ss[L.S_AZ + 2 * j + 1] = fcfg[L.F_AZ + 1] * qq
        tick[n] = 0
        status[n] = L.STATUS_OK
