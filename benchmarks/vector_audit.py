"""Which of the rollout kernel's loops LLVM put on SIMD lanes: an audit of the machine code.

Usage::

    python benchmarks/vector_audit.py [--only NAME,...] [--remarks] [--json PATH]

A loop that numba compiles without vectorising it gives the right numbers, only slower, so a
change that pushes a loop off the lanes (a load under a condition, an index into the block at
an offset known only at run time, a loop body that LLVM's cost model finds not worth it) shows
in no test. This compiles each of the kernel's lane functions of the loop's effects and the
plant's tick on its own, with arguments of the types the kernel passes (32 lanes), and counts
in its machine code the packed double operations (``*pd``: 4 lanes at once with AVX2) against
the scalar ones (``*sd``) and the 256-bit registers used. A function whose loops run on lanes
has many ``ymm`` and ``*pd``; one left scalar has a handful (its constants) and ``*sd`` only.
``--only`` audits the named kernel functions (e.g. ``_sample_noisy,_fx_pulses``); ``--remarks``
also prints LLVM's loop-vectoriser remarks (why a loop was not vectorised).
Functions that the checkout does not have are skipped, so the same script audits older trees.

The counts depend on the CPU (``ymm`` needs AVX2) and on numba's LLVM; compare them on one
machine. Recorded in benchmarks/RESULTS.md ("The effects' loops on the lanes again").
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from typing import Any

import llvmlite.binding as llvm
import numba
import numpy as np

import twolink_gym as tg
from twolink_gym import _kernel as K


def _counts(asm: str) -> dict[str, int]:
    ops = collections.Counter(line.split()[0] for line in asm.splitlines()
                              if line.startswith("\t") and not line.strip().startswith("."))
    return {"instructions": sum(ops.values()), "ymm": asm.count("ymm"),
            "packed_double": sum(v for k, v in ops.items() if k.endswith("pd")),
            "scalar_double": sum(v for k, v in ops.items() if k.endswith("sd"))}


def _cases(fcfg: np.ndarray) -> dict[str, tuple[str, tuple]]:
    S = K._SLOT
    keys = np.zeros(2 * S, np.int64)

    def buf() -> np.ndarray:
        return np.zeros((K.N_FIELDS + 40) * S)

    return {
        "tick (plant, effects off)": ("_tick_of", (buf(), 32, 2.5e-4, 1e4, 1e3, 1e3, False)),
        "sample (no noise)": ("_sample", (buf(), 32, fcfg, False, True, False, 4, True)),
        "sample (sensor noise)": ("_sample_noisy", (buf(), 32, fcfg, False, True, False, 4,
                                                    True)),
        "sensor noise draws": ("_fx_sense", (buf(), 32, keys)),
        "command (response, delay ring, torque noise)": (
            "_fx_command", (buf(), 32, keys, 5, 3, True, True, True, 0, 1, 2)),
        "torque over a tick (lag, noise, ripple)": ("_fx_tick", (buf(), 32, 1, True)),
        "pulses": ("_fx_pulses", (buf(), 32, 2.5e-4, 1, K.N_FIELDS + 6)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--remarks", action="store_true", help="print LLVM's vectoriser remarks")
    ap.add_argument("--only", help="comma-separated kernel function names (default: all)")
    ap.add_argument("--json", help="write the counts here")
    args = ap.parse_args(argv)
    only = set(args.only.split(",")) if args.only else None
    if args.remarks:  # before any compilation below
        llvm.set_option("", "-pass-remarks-missed=loop-vectorize")
        llvm.set_option("", "-pass-remarks-analysis=loop-vectorize")
    fcfg = tg.BatchSimulator("ncsmc", "uncertain", n_arms=1).fcfg
    out: dict[str, Any] = {"numba": numba.__version__, "functions": {}}
    print(f"{'function':46s} {'instr':>6s} {'ymm':>6s} {'*pd':>6s} {'*sd':>6s}")
    for label, (name, call) in _cases(fcfg).items():
        if only is not None and name not in only:
            continue
        fn = getattr(K, name, None)
        if fn is None:
            print(f"{label:46s} (not in this checkout)")
            continue
        if args.remarks:
            print(f"-- {label}: {name}", file=sys.stderr, flush=True)
        opts = dict(fn.targetoptions)
        jit = numba.njit(error_model="numpy", fastmath=opts.get("fastmath", False))(fn.py_func)
        try:
            jit(*call)
        except Exception as exc:  # an older tree's signature: report, go on
            print(f"{label:46s} (not compiled: {type(exc).__name__})")
            continue
        c = _counts(next(iter(jit.inspect_asm().values())))
        out["functions"][label] = {"name": name, **c}
        print(f"{label:46s} {c['instructions']:6d} {c['ymm']:6d} {c['packed_double']:6d} "
              f"{c['scalar_double']:6d}", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
