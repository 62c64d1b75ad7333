r"""Hall-sensor sensing and the paper's 2nd-order filter (paper section 5.2, docs/design.md §2).

The arm's only position sensors are the motors' built-in Hall sensors, read every 1 ms. The
simulator models them as:

- **quantisation** of the joint angle to the Hall resolution
  :math:`\Delta = 2\pi / (6 \cdot p \cdot N)` (``p`` pole pairs, ``N`` gear ratio; 6 Hall states
  per electrical turn), rounding to the nearest state (:func:`quantize`);
- **velocity** as the backward difference of the quantised angle over the sensor period, so a
  velocity quantum of :math:`\Delta / T_s`;
- the **filter** :math:`H(s) = \omega_0^2 / (s^2 + 2\zeta\omega_0 s + \omega_0^2)` with
  :math:`\zeta = 0.9`, :math:`\omega_0 = 30` rad/s, discretised at the sensor period exactly
  for piecewise-constant input (``"zoh"``, default) or by the bilinear transform (``"tustin"``)
  (:func:`design_lowpass`), run as a biquad in transposed direct form II (:func:`biquad_step`).

The elementwise functions here are compiled by numba inside the rollout kernel too.
"""

from __future__ import annotations

import functools

import numpy as np
from scipy import signal

from .jit import jitable
from .validation import check_choice, check_int, check_real

__all__ = ["design_lowpass", "biquad_step", "biquad_steady_state", "quantize", "hall_resolution"]


def hall_resolution(pole_pairs: int, gear_ratio: float) -> float:
    """Joint-angle resolution of a Hall-commutated motor behind a gear [rad]: 2π/(6 p N)."""
    p = check_int("pole_pairs", pole_pairs, low=1)
    n = check_real("gear_ratio", gear_ratio, low=0.0, low_open=True)
    return 2.0 * np.pi / (6.0 * p * n)


def design_lowpass(zeta: float, omega0: float, dt: float, method: str = "zoh") -> np.ndarray:
    r"""Discrete coefficients ``[b0, b1, b2, a1, a2]`` of the 2nd-order low-pass filter.

    Continuous prototype :math:`H(s) = \omega_0^2/(s^2 + 2\zeta\omega_0 s + \omega_0^2)` (unit DC
    gain); discrete form :math:`H(z) = (b_0 + b_1 z^{-1} + b_2 z^{-2})/(1 + a_1 z^{-1} +
    a_2 z^{-2})`. ``method``: ``"zoh"`` (exact at the samples for an input held between them)
    or ``"tustin"`` (bilinear). ``dt`` is the filter's sample period [s].
    """
    zeta = check_real("zeta", zeta, low=0.0, low_open=True)
    omega0 = check_real("omega0", omega0, low=0.0, low_open=True)
    dt = check_real("dt", dt, low=0.0, low_open=True)
    check_choice("method", method, ("zoh", "tustin"))
    return np.array(_design_lowpass(zeta, omega0, dt, method))


@functools.lru_cache(maxsize=64)
def _design_lowpass(zeta: float, omega0: float, dt: float, method: str) -> tuple[float, ...]:
    """The design itself, cached: every scenario asks for the same few filters."""
    num = [omega0 * omega0]
    den = [1.0, 2.0 * zeta * omega0, omega0 * omega0]
    method_name = "zoh" if method == "zoh" else "bilinear"
    bd, ad, _ = signal.cont2discrete((num, den), dt, method=method_name)
    b = np.zeros(3)
    bb = np.ravel(bd)[-3:]
    b[3 - bb.size:] = bb
    b = b / ad[0]
    a = np.asarray(ad, dtype=np.float64) / ad[0]
    b *= (1.0 + a[1] + a[2]) / b.sum()  # unit DC gain to round-off, as the steady state assumes
    return (float(b[0]), float(b[1]), float(b[2]), float(a[1]), float(a[2]))


@jitable
def biquad_step(x, z1, z2, b0, b1, b2, a1, a2):
    """One sample of a biquad in transposed direct form II: returns ``(y, z1', z2')``.

    ``y = b0 x + z1``, ``z1' = b1 x - a1 y + z2``, ``z2' = b2 x - a2 y``. Elementwise.
    """
    y = b0 * x + z1
    return y, b1 * x - a1 * y + z2, b2 * x - a2 * y


def biquad_steady_state(coeffs) -> tuple[float, float]:
    """State ``(z1, z2)`` per unit input at which the filter rests (input = output = 1).

    Multiply by the held value to start the filter in steady state.
    """
    b0, b1, b2, a1, a2 = (float(c) for c in coeffs)
    y = 1.0  # unit DC gain: (b0 + b1 + b2) / (1 + a1 + a2) == 1
    z2 = b2 - a2 * y
    z1 = y - b0
    return z1, z2


@jitable
def quantize(x, resolution):
    """Round ``x`` to the nearest multiple of ``resolution``; ``resolution <= 0`` passes ``x``.

    Rounding to the nearest state (rather than truncating) keeps the error in
    ``[-resolution/2, resolution/2]`` with zero mean. Elementwise.
    """
    if resolution > 0.0:
        return resolution * np.floor(x / resolution + 0.5)
    return x + 0.0
