"""The one place that decides how numba compiles this package's kernels.

``cache=True`` writes the machine code next to the sources, so a second process loads it in
well under a second instead of compiling for several (mind this in tests and CI). Setting
``NUMBA_DISABLE_JIT=1`` runs the very same functions as plain Python: slow, but identical in
behaviour, which is how the kernels are debugged and how their pure-Python path is tested.
"""

from __future__ import annotations

import numba
from numba.extending import register_jitable

__all__ = [
    "jitable",
    "njit",
    "njit_inline",
    "njit_inline_fma",
    "njit_lanes",
    "njit_lanes_fma",
    "njit_lanes_parallel",
    "njit_parallel",
    "prange",
]


def njit(fn):
    """Compile ``fn`` in nopython mode, cached on disk, releasing the GIL."""
    return numba.njit(cache=True, nogil=True)(fn)


def njit_parallel(fn):
    """Like :func:`njit`, with ``prange`` loops spread over threads."""
    return numba.njit(cache=True, nogil=True, parallel=True)(fn)


def njit_inline(fn):
    """A compiled helper that numba inlines into its compiled callers (no call is left)."""
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always")(fn)


def njit_lanes_fma(fn):
    """:func:`njit_lanes` that may fuse ``a * b + c`` into one multiply-add (FMA).

    The only ``fastmath`` flag used anywhere (``contract``): no reordering, no approximate
    functions, NaN and inf kept. Whether a pair fuses is decided on the operations, the same
    way on a vector lane as in the scalar remainder of the loop (the tests compare an arm run
    alone with the same arm in every lane position), so results still do not depend on the
    batch. The plant's integrator uses it; the controller and the sensing do not, so that the
    exported C code (compiled with ``-ffp-contract=off``) reproduces them bit for bit.
    """
    return numba.njit(cache=True, nogil=True, error_model="numpy", fastmath={"contract"})(fn)


def njit_inline_fma(fn):
    """:func:`njit_inline` for helpers of :func:`njit_lanes_fma` functions."""
    return numba.njit(cache=True, nogil=True, error_model="numpy", inline="always",
                      fastmath={"contract"})(fn)


def njit_lanes(fn):
    """Like :func:`njit`, with numpy's error model: what lets LLVM run loops on SIMD lanes.

    Under numba's default (Python's) error model every division checks for a zero divisor
    and raises, a branch that stops vectorisation; with ``error_model="numpy"`` it gives inf
    or NaN, as IEEE 754 says, and the kernel's checks flag the arm. No ``fastmath``: nothing is
    contracted or reordered, so a lane computes exactly what scalar code does.
    """
    return numba.njit(cache=True, nogil=True, error_model="numpy")(fn)


def njit_lanes_parallel(fn):
    """:func:`njit_lanes` with ``prange`` loops spread over threads."""
    return numba.njit(cache=True, nogil=True, parallel=True, error_model="numpy")(fn)


prange = numba.prange


def jitable(fn):
    """Mark a plain elementwise function as callable from compiled code too.

    ``fn`` itself is returned unchanged, so numpy callers use it on arrays; a compiled caller
    gets it compiled on scalars. This is how the physics exists in one copy.
    """
    return register_jitable(fn)
