"""Which of the rollout kernel's lane loops LLVM compiled to SIMD code: counts in machine code.

A loop that numba compiles without vectorising it gives the right numbers, only slower, so a
change that pushes a loop off the lanes (a load under a condition, an index into the block at
an offset known only at run time, a loop body that LLVM's cost model finds not worth it) shows
in no result. :func:`audit_lanes` compiles each lane function of the loop's effects and the
plant's tick on its own, with arguments of the types the kernel passes (a block of
``LANES`` arms), and counts in its machine code the packed double operations (``*pd``: 4 lanes
at once with AVX2) against the scalar ones (``*sd``) and the 256-bit registers used. A function
whose loops run on lanes has hundreds of ``ymm`` and ``*pd``; one left scalar a handful.

The counts depend on the CPU (``ymm`` needs AVX2) and on numba's LLVM: compare them on one
machine. ``benchmarks/vector_audit.py`` is the command line; its results are in
benchmarks/RESULTS.md.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable
from dataclasses import dataclass

import numba
import numpy as np

from . import _kernel
from .rollout import BatchSimulator

__all__ = ["LaneCounts", "LANE_FUNCTIONS", "audit_lanes"]

LANE_FUNCTIONS = {
    "_tick_of": "tick (plant, effects off)",
    "_sample": "sample (no noise)",
    "_sample_noisy": "sample (sensor noise)",
    "_fx_sense": "sensor noise draws",
    "_fx_command": "command (response, delay ring, torque noise)",
    "_fx_tick": "torque over a tick (lag, noise, ripple)",
    "_fx_pulses": "pulses",
}
"""The kernel functions audited, by name, with what each does."""


@dataclass(frozen=True)
class LaneCounts:
    """Counts in one function's machine code: all instructions, ``ymm`` register uses, packed
    (``*pd``) and scalar (``*sd``) double-precision operations."""

    name: str
    label: str
    instructions: int
    ymm: int
    packed_double: int
    scalar_double: int


def _counts(asm: str) -> tuple[int, int, int, int]:
    ops = collections.Counter(line.split()[0] for line in asm.splitlines()
                              if line.startswith("\t") and not line.strip().startswith("."))
    return (sum(ops.values()), asm.count("ymm"),
            sum(v for k, v in ops.items() if k.endswith("pd")),
            sum(v for k, v in ops.items() if k.endswith("sd")))


def _calls(fcfg: np.ndarray) -> dict[str, tuple]:
    """Arguments of the kernel's types for each audited function (a zeroed block)."""
    lanes = _kernel.LANES
    keys = np.zeros(2 * lanes, np.int64)

    def block() -> np.ndarray:
        return np.zeros((_kernel.N_FIELDS + 40) * lanes)

    return {
        "_tick_of": (block(), lanes, 2.5e-4, 1e4, 1e3, 1e3, False),
        "_sample": (block(), lanes, fcfg, False, True, False, 4, True),
        "_sample_noisy": (block(), lanes, fcfg, False, True, False, 4, True),
        "_fx_sense": (block(), lanes, keys),
        "_fx_command": (block(), lanes, keys, 5, 3, True, True, True, 0, 1, 2),
        "_fx_tick": (block(), lanes, 1, True),
        "_fx_pulses": (block(), lanes, 2.5e-4, 1, _kernel.N_FIELDS + 6),
    }


def audit_lanes(names: Iterable[str] | None = None) -> list[LaneCounts]:
    """Compile each of ``names`` (default: every one of :data:`LANE_FUNCTIONS`) on its own and
    count its machine code. Raises ``ValueError`` for a name not audited. A function the kernel
    does not have, or whose arguments differ from those above, is left out: so this module,
    copied into an older tree, audits that tree (how RESULTS.md's "before" was counted)."""
    wanted = list(LANE_FUNCTIONS) if names is None else list(names)
    unknown = [n for n in wanted if n not in LANE_FUNCTIONS]
    if unknown:
        raise ValueError(f"names: {unknown} not audited; choose from {sorted(LANE_FUNCTIONS)}")
    calls = _calls(BatchSimulator("ncsmc", "uncertain", n_arms=1).fcfg)
    out = []
    for name in wanted:
        fn = getattr(_kernel, name, None)
        if fn is None:
            continue
        jit = numba.njit(error_model="numpy",
                         fastmath=fn.targetoptions.get("fastmath", False))(fn.py_func)
        try:
            jit(*calls[name])
        except (TypeError, numba.core.errors.TypingError):  # another signature (older kernel)
            continue
        asm = next(iter(jit.inspect_asm().values()))
        out.append(LaneCounts(name, LANE_FUNCTIONS[name], *_counts(asm)))
    return out
