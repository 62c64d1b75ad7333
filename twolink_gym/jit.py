"""The one place that decides how numba compiles this package's kernels.

``cache=True`` writes the machine code next to the sources, so a second process loads it in
well under a second instead of compiling for several (mind this in tests and CI). Setting
``NUMBA_DISABLE_JIT=1`` runs the very same functions as plain Python: slow, but identical in
behaviour, which is how the kernels are debugged and how their pure-Python path is tested.
"""

from __future__ import annotations

import numba
from numba.extending import register_jitable

__all__ = ["jitable", "njit", "njit_parallel", "prange"]


def njit(fn):
    """Compile ``fn`` in nopython mode, cached on disk, releasing the GIL."""
    return numba.njit(cache=True, nogil=True)(fn)


def njit_parallel(fn):
    """Like :func:`njit`, with ``prange`` loops spread over threads."""
    return numba.njit(cache=True, nogil=True, parallel=True)(fn)


prange = numba.prange


def jitable(fn):
    """Mark a plain elementwise function as callable from compiled code too.

    ``fn`` itself is returned unchanged, so numpy callers use it on arrays; a compiled caller
    gets it compiled inline on scalars. This is how the physics exists in one copy.
    """
    return register_jitable(fn)
