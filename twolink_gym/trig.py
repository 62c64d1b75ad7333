r"""Sine and cosine in plain arithmetic, so the rollout kernel's arm loops vectorise.

A call to the C library's ``sin`` inside a loop stops the compiler from running that loop on
SIMD lanes; these functions use only ``+ - *``, ``floor`` and selects, which it vectorises (4
doubles per instruction with AVX2). They are the Cephes library's double-precision ``sin`` and
``cos`` (S. L. Moshier, *Methods and Programs for Mathematical Functions*, 1989), with the
octant arithmetic done in floating point rather than integers (vector integer conversions are
slow on AVX2):

.. math::  x = y\,\tfrac{\pi}{4} + z, \quad |z| \le \tfrac{\pi}{4}, \qquad
           \sin z \approx z + z^3 P(z^2), \quad \cos z \approx 1 - \tfrac{z^2}{2} + z^4 Q(z^2)

with the reduction ``z = ((x - y DP1) - y DP2) - y DP3`` (pi/4 split in three parts, so the
products are exact for |x| below about 1e9) and the minimax polynomials P, Q of degree 5.
Measured against numpy's ``sin``/``cos`` (``tests/test_trig.py``): at most 2 ulp apart over
|x| <= 1e4, which covers the kernel's numerical guard on the joint angles; NaN and inf give NaN.

The functions take scalars (the kernel calls them compiled, inside its loops over arms).
"""

from __future__ import annotations

import numpy as np

from .jit import jitable

__all__ = ["sin", "cos", "sincos", "sincos_small", "sin_odd", "CEPHES_CONSTANTS"]

FOPI = 1.27323954473516268615  # 4 / pi
DP1 = 7.85398125648498535156e-1  # pi/4 = DP1 + DP2 + DP3, DP1 and DP2 with trailing zeros
DP2 = 3.77489470793079817668e-8
DP3 = 2.69515142907905952645e-15

S0, S1, S2 = 1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6
S3, S4, S5 = -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1
C0, C1, C2 = -1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7
C3, C4, C5 = 2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2

CEPHES_CONSTANTS = {"FOPI": FOPI, "DP1": DP1, "DP2": DP2, "DP3": DP3, "S0": S0, "S1": S1,
                    "S2": S2, "S3": S3, "S4": S4, "S5": S5, "C0": C0, "C1": C1, "C2": C2,
                    "C3": C3, "C4": C4, "C5": C5}
"""The constants above by name (4/pi, the three parts of pi/4, the sine and cosine
coefficients), for code generators that repeat these functions in another language."""


@jitable
def _reduce(x):
    """|x| split into its octant and remainder: ``(y mod 8, z)`` with ``|x| = y pi/4 + z``.

    ``y`` is the octant index rounded up to even (Cephes' rule), taken modulo 8 as a float in
    {0, 2, 4, 6}; ``z`` lies in [-pi/4, pi/4].
    """
    ax = np.abs(x)
    y = np.floor(ax * FOPI)
    y = y + (y - 2.0 * np.floor(0.5 * y))  # odd octants round up to the next even one
    z = ((ax - y * DP1) - y * DP2) - y * DP3
    return y - 8.0 * np.floor(0.125 * y), z


@jitable
def _sin_poly(z, zz):
    """sin z for |z| <= pi/4, with zz = z^2."""
    p = ((((S0 * zz + S1) * zz + S2) * zz + S3) * zz + S4) * zz + S5
    return z + z * zz * p


@jitable
def _cos_poly(zz):
    """cos z for |z| <= pi/4, from zz = z^2."""
    p = ((((C0 * zz + C1) * zz + C2) * zz + C3) * zz + C4) * zz + C5
    return 1.0 - 0.5 * zz + zz * zz * p


@jitable
def sincos(x):
    """``(sin x, cos x)`` [dimensionless] of an angle x [rad], sharing one range reduction."""
    j, z = _reduce(x)
    zz = z * z
    ps = _sin_poly(z, zz)
    pc = _cos_poly(zz)
    # octant j of |x|: sin = (ps, pc, -ps, -pc)[j / 2], cos = (pc, -ps, -pc, ps)[j / 2]
    swap = (j == 2.0) | (j == 6.0)
    s = pc if swap else ps
    c = ps if swap else pc
    s = -s if j >= 4.0 else s
    c = -c if (j == 2.0) | (j == 4.0) else c
    return (-s if x < 0.0 else s), c


@jitable
def sincos_small(x):
    """``(sin x, cos x)`` for |x| <= pi/4 [rad]: the polynomials without the range reduction.

    For a small step ``x`` added to an angle whose sine and cosine are known (the rollout
    kernel's RK4 stages: sin(q + x) = sin q cos x + cos q sin x); outside that range the result
    is wrong, so the caller checks |x|.
    """
    zz = x * x
    return _sin_poly(x, zz), _cos_poly(zz)


_INV_PI = 0.31830988618379067154  # 1 / pi
_PP1, _PP2, _PP3 = 4.0 * DP1, 4.0 * DP2, 4.0 * DP3  # pi in three parts (the DP scaled by 4)
# sin z = z + z^3 U(z^2) on |z| <= pi/2: the polynomial of SLEEF's xsin (3.5-ulp version;
# N. Shibata and F. Petrogalli, "SLEEF: A Portable Vectorized Library of C Standard
# Mathematical Functions", IEEE Trans. Parallel Distrib. Syst. 31(6), 2020)
U0 = -7.97255955009037868891952e-18
U1 = 2.81009972710863200091251e-15
U2 = -7.64712219118158833288484e-13
U3 = 1.60590430605664501629054e-10
U4 = -2.50521083763502045810755e-08
U5 = 2.75573192239198747630416e-06
U6 = -1.98412698412696162806809e-4
U7 = 8.33333333333332974823815e-3
U8 = -1.66666666666666657414808e-1


@jitable
def sin_odd(x):
    r"""sin x of an angle x [rad] from one odd polynomial, for loops that need only a sine.

    .. math::  x = k\pi + z, \quad k = \lfloor x/\pi + \tfrac12 \rfloor, \quad
               \sin x = (-1)^k \left(z + z^3 U(z^2)\right), \quad |z| \le \tfrac{\pi}{2}

    with pi in the three parts of :func:`sincos`' reduction (scaled by 4) and SLEEF's degree-19
    polynomial ``U0..U8``. Within 2 ulp of the C library's over :math:`|x| \le 10^4`
    (``tests/test_trig.py``), as :func:`sin`, and not always equal to it: one polynomial and
    one select where :func:`sincos` has two of each and an octant's arithmetic. The kernels'
    torque ripple uses it (both kernels, so they agree bit for bit).
    """
    k = np.floor(x * _INV_PI + 0.5)
    z = ((x - k * _PP1) - k * _PP2) - k * _PP3
    zz = z * z
    u = (((((((U0 * zz + U1) * zz + U2) * zz + U3) * zz + U4) * zz + U5) * zz + U6) * zz
         + U7) * zz + U8
    v = z + z * zz * u
    return -v if k - 2.0 * np.floor(0.5 * k) != 0.0 else v


@jitable
def sin(x):
    """sin x of an angle x [rad]: Cephes' ``sin`` (see the module docstring)."""
    return sincos(x)[0]


@jitable
def cos(x):
    """cos x of an angle x [rad]: Cephes' ``cos`` (see the module docstring)."""
    return sincos(x)[1]
