"""Which of the rollout kernel's loops LLVM put on SIMD lanes: an audit of the machine code.

Usage::

    python benchmarks/vector_audit.py [--only NAME,...] [--remarks] [--json PATH]

The command line of :func:`twolink_gym.kernel_audit.audit_lanes` (see its module for what is
counted and why): per lane function of the loop's effects and the plant's tick, its
instructions, ``ymm`` registers, packed (``*pd``) and scalar (``*sd``) double operations. A
function whose loops run on lanes has hundreds of ``ymm`` and ``*pd``; one left scalar a
handful. ``--only`` audits the named kernel functions (e.g. ``_sample_noisy,_fx_pulses``);
``--remarks`` also prints LLVM's loop-vectoriser remarks (why a loop was not vectorised) on
stderr. Recorded in benchmarks/RESULTS.md ("The effects' loops on the lanes again").
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict

import llvmlite.binding as llvm
import numba

from twolink_gym.kernel_audit import LANE_FUNCTIONS, audit_lanes


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--only", help="comma-separated kernel function names (default: all)")
    ap.add_argument("--remarks", action="store_true", help="print LLVM's vectoriser remarks")
    ap.add_argument("--json", help="write the counts here")
    args = ap.parse_args(argv)
    if args.remarks:  # before any compilation
        llvm.set_option("", "-pass-remarks-missed=loop-vectorize")
        llvm.set_option("", "-pass-remarks-analysis=loop-vectorize")
    wanted = args.only.split(",") if args.only else list(LANE_FUNCTIONS)
    try:
        rows = audit_lanes(wanted)
    except ValueError as exc:
        ap.error(str(exc))
    print(f"{'function':46s} {'instr':>6s} {'ymm':>6s} {'*pd':>6s} {'*sd':>6s}")
    for r in rows:
        print(f"{r.label:46s} {r.instructions:6d} {r.ymm:6d} {r.packed_double:6d} "
              f"{r.scalar_double:6d}")
    skipped = sorted(set(wanted) - {r.name for r in rows})
    if skipped:  # absent from this kernel, or called with other arguments (an older tree)
        print(f"not audited here: {', '.join(skipped)}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"numba": numba.__version__,
                       "functions": {r.label: asdict(r) for r in rows}}, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
