r"""What makes a real loop chatter: delay, noise, ripple, the actuator's response and pulses.

The elementwise helpers here are compiled by numba inside both rollout kernels (the SIMD one,
:mod:`twolink_gym._kernel`, and the scalar one of the motor electrics,
:mod:`twolink_gym._scalar_kernel`), so each effect exists in one copy and the kernels compute
it with the same operations. docs/model.md ("The loop's effects") gives each equation and the
order in which they enter the loop:

    sense -> angle noise -> quantise -> difference, filter -> speed noise -> law -> limit
          -> response factor -> delay -> first-order lag -> + torque noise, ripple, pulses
          -> plant

**Randomness.** The noise of a world is a pure function of (its seed, the plant tick, the
channel): a counter-based generator, not a stream that advances. :func:`stream_key` turns the
world's seed into two 32-bit words; :func:`normal_pair` hashes (key, tick, channel) with a
32-bit integer hash (Wellons' ``lowbias32``, chained) into two uniforms and maps them to two
standard normals by Box-Muller. The integer arithmetic is on 32-bit unsigned words, each product
formed in 64 bits and cut back (no overflow anywhere), so compiled code and plain Python
(``NUMBA_DISABLE_JIT``, numpy's integers) agree bit for bit; a world's noise depends on nothing
but its seed -- not on the other worlds of its batch, its lane, its block, the thread or the
kernel.
"""

from __future__ import annotations

import numpy as np

from . import layout as L
from .jit import jitable
from .trig import sin_odd, sincos

__all__ = ["stream_key", "normal_pair", "uniform_pair", "box_muller", "hash32", "CH_ANGLE",
           "CH_SPEED", "CH_TORQUE", "effects_on", "sense_noise", "command_effects", "tick_torque",
           "delayed", "lag_step", "response_step", "ripple", "pulse_torque", "add_pulse",
           "ring_push"]

_M32 = 0xFFFFFFFF
_TWO_PI = 6.283185307179586
_INV_2_32 = 1.0 / 4294967296.0

CH_ANGLE, CH_SPEED, CH_TORQUE = 0, 1, 2
"""Channels of a world's noise: the sensed angles, the measured speeds, the applied torques."""

_KEY_STREAM = 0x6566666563747321  # "effects!": the noise stream, apart from realize()'s draws


def stream_key(seed: int) -> tuple[int, int]:
    """The two 32-bit words that key a world's noise, from its seed (an integer >= 0).

    splitmix64 (Steele, Lea and Flood, 2014) of ``seed`` xor a fixed stream constant: nearby
    seeds get unrelated keys. Plain Python integers (no overflow).
    """
    z = (int(seed) ^ _KEY_STREAM) + 0x9E3779B97F4A7C15 & 0xFFFFFFFFFFFFFFFF
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9 & 0xFFFFFFFFFFFFFFFF
    z = (z ^ (z >> 27)) * 0x94D049BB133111EB & 0xFFFFFFFFFFFFFFFF
    z = z ^ (z >> 31)
    return z & _M32, z >> 32


_U32, _U64, _I32 = np.uint32, np.uint64, np.int32
_LB1, _LB2 = np.uint64(0x7FEB352D), np.uint64(0x846CA68B)  # lowbias32's multipliers
_GOLDEN = np.uint64(0x9E3779B9)  # the channel's multiplier
_FIN1, _FIN2 = np.uint32(0x68E31DA4), np.uint32(0x1B56C4E9)  # the two words' last constants
_TOP = np.uint32(0x80000000)
_SH15, _SH16 = np.uint32(15), np.uint32(16)
_TWO_31, _TWO_32 = 2147483648.0, 4294967296.0


@jitable
def hash32(x):
    """Wellons' ``lowbias32`` integer hash of a 32-bit value (a bijection of [0, 2**32)).

    In 32-bit unsigned words (``np.uint32``): each product of a word and a multiplier is
    formed in 64 bits and cut back to 32 (exact; no overflow in compiled code or in numpy),
    which compiles to one 32-bit multiply per SIMD lane.
    """
    x = _U32(x)
    x = _U32(x ^ (x >> _SH16))
    x = _U32(_U64(x) * _LB1)
    x = _U32(x ^ (x >> _SH15))
    x = _U32(_U64(x) * _LB2)
    return _U32(x ^ (x >> _SH16))


@jitable
def _word_float(w):
    """The 32-bit word ``w`` as a float, exactly: ``w - 2**31`` as a signed 32-bit integer,
    whose conversion is one instruction on SIMD lanes (AVX2 has none for unsigned or 64-bit
    integers), plus 2**31."""
    return float(_I32(_U32(w ^ _TOP))) + _TWO_31


@jitable
def uniform_pair(k0, k1, counter, channel):
    r"""The two uniforms behind :func:`normal_pair`: 32-bit words :math:`w_1, w_2` hashed from
    (key ``k0``, ``k1``; ``counter`` >= 0, a whole number below :math:`2^{53}`, integer or
    float; ``channel``), :math:`u_1 = (w_1 + 1)/2^{32} \in (0, 1]` and
    :math:`u_2 = w_2/2^{32} \in [0, 1)`:

    .. math::  x = h(c_0 \oplus k_0), \quad x = h(x \oplus c_1 \oplus (9E3779B9_{16}\,\mathrm{ch}
               \bmod 2^{32})), \quad x = h(x \oplus k_1), \quad w_{1,2} = h(x \oplus f_{1,2})

    with :func:`hash32` :math:`h`, :math:`c_0, c_1` the counter's low and high words (split in
    floating point, exactly) and the constants :math:`f_1, f_2`. Arithmetic on words only (no
    call): the part of a draw that runs on SIMD lanes."""
    c = float(counter)
    hi = np.floor(c * _INV_2_32)
    lo = c - hi * _TWO_32  # in [0, 2**32): the low word, as a signed 32-bit integer - 2**31
    x = hash32(_U32(_U32(_I32(lo - _TWO_31)) ^ _TOP) ^ _U32(k0))
    x = hash32(_U32(x ^ _U32(_I32(hi))) ^ _U32(_U64(channel) * _GOLDEN))
    x = hash32(_U32(x ^ _U32(k1)))
    w1 = hash32(_U32(x ^ _FIN1))
    w2 = hash32(_U32(x ^ _FIN2))
    return (_word_float(w1) + 1.0) * _INV_2_32, _word_float(w2) * _INV_2_32


@jitable
def box_muller(log_u1, u2):
    r"""Box-Muller from :math:`\ln u_1` and :math:`u_2`: :math:`(r\cos\theta, r\sin\theta)`,
    :math:`r = \sqrt{-2\ln u_1}`, :math:`\theta = 2\pi u_2`. The logarithm is the caller's
    (``np.log``: the C library's, which no SIMD loop here vectorises), so a kernel can take
    the logarithms of a block's draws in a loop of their own."""
    r = np.sqrt(-2.0 * log_u1)
    s, co = sincos(_TWO_PI * u2)
    return r * co, r * s


@jitable
def normal_pair(k0, k1, counter, channel):
    r"""Two independent standard normals for (key ``k0``, ``k1``; ``counter`` >= 0; ``channel``).

    Two 32-bit words :math:`w_1, w_2` hashed from the inputs give :math:`u_1 = (w_1 + 1)/2^{32}
    \in (0, 1]` and :math:`u_2 = w_2/2^{32}` (:func:`uniform_pair`); Box-Muller
    (:func:`box_muller`): :math:`z_0 = r\cos\theta`, :math:`z_1 = r\sin\theta`,
    :math:`r = \sqrt{-2\ln u_1}`, :math:`\theta = 2\pi u_2` (:math:`|z| \le 6.67`).
    ``counter`` is the plant tick of the draw.
    """
    u1, u2 = uniform_pair(k0, k1, counter, channel)
    return box_muller(np.log(u1), u2)


@jitable
def delayed(r, b, ta, tb):
    """The delayed command at plant tick ``r`` of a control step, with the delay's remainder
    ``b`` (delay ticks mod control ticks): the older command ``ta`` before tick ``b``, else
    ``tb``."""
    return ta if r < b else tb


@jitable
def lag_step(u, y, a, c):
    r"""One plant step of the first-order lag :math:`T\dot y = u - y` under the held input ``u``.

    Exact: :math:`y' = u + (y - u)\,a`, :math:`a = e^{-h/T}`; returns ``(mean, y')`` with the
    plant's torque over the step the lag's mean :math:`u + (y - u)\,c`,
    :math:`c = (T/h)(1 - e^{-h/T})` (so the impulse it delivers is exact). ``c == 0``: no lag.
    """
    if c != 0.0:
        d = y - u
        return u + d * c, u + d * a
    return u, u


@jitable
def response_step(cmd, prev, k):
    r"""The response factor, once per control period:
    :math:`\tau_k = \tau_{k-1} + k\,(\tau_\mathrm{des} - \tau_{k-1})`, ``k`` in (0, 1] (1: the
    command itself)."""
    if k != 1.0:
        return prev + k * (cmd - prev)
    return cmd


@jitable
def ripple(q, amp, harm, phase):
    r"""Cogging torque :math:`A \sin(n N q + \varphi)` [N m] at joint angle ``q`` [rad];
    ``harm`` is :math:`n N` (harmonics per motor revolution times the gear ratio). Computed
    whatever ``amp``: the callers add it only where ``amp != 0`` (:func:`tick_torque`, the
    SIMD kernel), so that it needs no branch on the lanes."""
    return amp * sin_odd(harm * q + phase)


@jitable
def pulse_torque(t, h, t0, dur, size):
    """A torque pulse ``size`` [N m] on [t0, t0 + dur) as the plant gets it over the step
    [t, t + h): ``size`` times the overlap over ``h``, so its impulse ``size * dur`` is exact
    whatever the grid."""
    lo = max(t, t0)
    hi = min(t + h, t0 + dur)
    return size * (hi - lo) / h if hi > lo else 0.0


@jitable
def add_pulse(u, t, h, t0, dur, size):
    """``u`` plus the pulse (:func:`pulse_torque`) over the step [t, t + h), added only where
    it is not zero: elsewhere ``u`` itself, not ``u + 0.0`` (which turns -0.0 into 0.0), so
    a kernel may skip the steps that no pulse reaches and stay bit for bit the same."""
    p = pulse_torque(t, h, t0, dur, size)
    return u + p if p != 0.0 else u


@jitable
def ring_push(fx, step, delay, n_ctrl, c1, c2):
    """Store the commands ``c1``, ``c2`` of control step ``step`` in the arm's ring ``fx`` (its
    row of the kernel's ``fx`` array) and return the two the delay selects: ``(a1, a2, b1, b2)``,
    those of steps ``step - d - 1`` and ``step - d`` (d = delay // n_ctrl; zero before the
    first command)."""
    d = delay // n_ctrl
    n_ring = d + 2
    base = L.FX_RING
    s = step % n_ring
    fx[base + 2 * s] = c1
    fx[base + 2 * s + 1] = c2
    sb = (step - d) % n_ring
    sa = (step - d - 1) % n_ring
    b1, b2 = fx[base + 2 * sb], fx[base + 2 * sb + 1]
    a1, a2 = fx[base + 2 * sa], fx[base + 2 * sa + 1]
    if step - d < 0:
        b1, b2 = 0.0, 0.0
    if step - d - 1 < 0:
        a1, a2 = 0.0, 0.0
    return a1, a2, b1, b2


@jitable
def effects_on(pp):
    """``(any, sense_noise, pulses)``: which effects the plant row ``pp`` switches on."""
    noisy = (pp[L.P_QNOISE] != 0.0 or pp[L.P_QNOISE + 1] != 0.0 or pp[L.P_DQNOISE] != 0.0
             or pp[L.P_DQNOISE + 1] != 0.0)
    pulsed = pp[L.P_NPULSE] != 0.0
    anyfx = (noisy or pulsed or pp[L.P_DELAY] != 0.0 or pp[L.P_LAGC] != 0.0
             or pp[L.P_LAGC + 1] != 0.0 or pp[L.P_RESP] != 1.0 or pp[L.P_RESP + 1] != 1.0
             or pp[L.P_TNOISE] != 0.0 or pp[L.P_TNOISE + 1] != 0.0 or pp[L.P_RIPA] != 0.0
             or pp[L.P_RIPA + 1] != 0.0)
    return anyfx, noisy, pulsed


@jitable
def sense_noise(pp, fxs, tick):
    """The angle and speed noise of a sensor sample at plant tick ``tick``:
    ``(nq1, nq2, ndq1, ndq2)`` [rad, rad/s], standard deviations ``P_QNOISE``, ``P_DQNOISE``."""
    z0, z1 = normal_pair(fxs[L.FX_KEY], fxs[L.FX_KEY + 1], tick, CH_ANGLE)
    w0, w1 = normal_pair(fxs[L.FX_KEY], fxs[L.FX_KEY + 1], tick, CH_SPEED)
    return (pp[L.P_QNOISE] * z0, pp[L.P_QNOISE + 1] * z1, pp[L.P_DQNOISE] * w0,
            pp[L.P_DQNOISE + 1] * w1)


@jitable
def command_effects(pp, fxs, tick, n_ctrl, tau1, tau2):
    """At a control step (plant tick ``tick``), the saturated command ``tau`` through the
    response factor and into the delay's ring; the step's torque noise drawn.

    Returns ``(a1, a2, b1, b2, n1, n2, b)``: the delayed commands before and from the plant
    tick ``b`` of the step (:func:`delayed`) and the noise [N m] held over the step.
    """
    c1 = response_step(tau1, fxs[L.FX_RESP], pp[L.P_RESP])
    c2 = response_step(tau2, fxs[L.FX_RESP + 1], pp[L.P_RESP + 1])
    fxs[L.FX_RESP], fxs[L.FX_RESP + 1] = c1, c2
    d = int(pp[L.P_DELAY])
    a1, a2, b1, b2, b = c1, c2, c1, c2, 0
    if d > 0:
        a1, a2, b1, b2 = ring_push(fxs, int(tick) // n_ctrl, d, n_ctrl, c1, c2)
        b = d % n_ctrl
    n1, n2 = 0.0, 0.0
    if pp[L.P_TNOISE] != 0.0 or pp[L.P_TNOISE + 1] != 0.0:
        z0, z1 = normal_pair(fxs[L.FX_KEY], fxs[L.FX_KEY + 1], tick, CH_TORQUE)
        n1, n2 = pp[L.P_TNOISE] * z0, pp[L.P_TNOISE + 1] * z1
    return a1, a2, b1, b2, n1, n2, b


@jitable
def tick_torque(pp, fxs, r, b, a1, a2, b1, b2, n1, n2, q1, q2, t, h, pulsed):
    """The torque over plant tick ``r`` of a control step (time ``t``, step ``h``, joint angles
    ``q``): the delayed command through the lag (its state in ``fxs`` advanced), plus torque
    noise, ripple and pulses. Returns ``(m1, m2, tau1, tau2)``: the lag's mean over the tick and
    the whole torque [N m]."""
    m1, y1 = lag_step(delayed(r, b, a1, b1), fxs[L.FX_LAG], pp[L.P_LAGA], pp[L.P_LAGC])
    m2, y2 = lag_step(delayed(r, b, a2, b2), fxs[L.FX_LAG + 1], pp[L.P_LAGA + 1],
                      pp[L.P_LAGC + 1])
    fxs[L.FX_LAG], fxs[L.FX_LAG + 1] = y1, y2
    u1, u2 = m1, m2
    if pp[L.P_TNOISE] != 0.0:
        u1 = u1 + n1
    if pp[L.P_TNOISE + 1] != 0.0:
        u2 = u2 + n2
    if pp[L.P_RIPA] != 0.0:
        u1 = u1 + ripple(q1, pp[L.P_RIPA], pp[L.P_RIPH], pp[L.P_RIPP])
    if pp[L.P_RIPA + 1] != 0.0:
        u2 = u2 + ripple(q2, pp[L.P_RIPA + 1], pp[L.P_RIPH + 1], pp[L.P_RIPP + 1])
    if pulsed:
        for p in range(int(pp[L.P_NPULSE])):
            o = L.P_PULSE + 4 * p
            u1 = add_pulse(u1, t, h, pp[o], pp[o + 1], pp[o + 2])
            u2 = add_pulse(u2, t, h, pp[o], pp[o + 1], pp[o + 3])
    return m1, m2, u1, u2
