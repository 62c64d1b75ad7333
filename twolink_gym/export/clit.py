"""C literals of the generated code: :func:`c_literal`, the one writer of a real constant.

Every real constant in the exported C (:mod:`twolink_gym.export.c_controller`,
:mod:`twolink_gym.export.c_policy`) is spelled here, so the C reads back the value the
simulator uses: for ``double`` the shortest decimal that round-trips (Python's ``repr``), so
the literal is the float64 bit for bit; for ``float`` the nearest float32 in 9 significant
digits (enough to round-trip a float32) with the ``f`` suffix.
"""

from __future__ import annotations

import math

import numpy as np

from ..errors import InputError

__all__ = ["c_literal"]


def c_literal(x: float, float32: bool = False) -> str:
    """The C literal of ``x``: a ``double`` that reads back exactly, or (``float32``) the
    nearest ``float`` with an ``f`` suffix; infinities (and, for ``float``, values beyond its
    range) as ``HUGE_VAL`` / ``HUGE_VALF`` (``<math.h>``). ``ValueError`` for NaN, which C has
    no literal for.

    >>> c_literal(0.1), c_literal(2.0), c_literal(1e300), c_literal(0.1, float32=True)
    ('0.1', '2.0', '1e+300', '0.100000001f')
    >>> c_literal(-math.inf), c_literal(1e39, float32=True)
    ('(-HUGE_VAL)', 'HUGE_VALF')
    """
    x = float(x)
    if math.isnan(x):
        raise InputError("a constant of the generated C is NaN (C has no NaN literal)")
    if float32:
        with np.errstate(over="ignore"):  # beyond the float range: HUGE_VALF, as C rounds it
            x = float(np.float32(x))
    if math.isinf(x):
        huge = "HUGE_VALF" if float32 else "HUGE_VAL"
        return huge if x > 0 else f"(-{huge})"
    text = f"{x:.9g}" if float32 else repr(x)
    if not any(c in text for c in ".e"):
        text += ".0"
    return text + ("f" if float32 else "")
