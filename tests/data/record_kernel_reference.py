"""Record the scalar kernel's trajectories: the fixture ``kernel_reference.npz``.

The SIMD kernel must stay within 1e-9 rad of the kernel it replaced (the scalar loop of
commit 27d5537) over 10 s, on every built-in scenario and controller.
``tests/test_kernel_simd.py`` holds it to this recording. To make it again::

    git archive 27d5537 | tar -x -C /tmp/scalar
    python tests/data/record_kernel_reference.py /tmp/scalar tests/data/kernel_reference.npz 27d5537

Per (scenario, controller, seed) the file keeps the true angles every 10th control step (the
record's ``R_Q`` columns, 800 rows of 10 s at 800 Hz), each arm's status and steps done, and
the final plant state.
"""

from __future__ import annotations

import sys

import numpy as np

SEEDS = (0, 1)
EVERY = 10  # keep every 10th control step


def record(tree: str, out: str, source: str) -> None:
    sys.path.insert(0, tree)
    # after the sys.path insert: the package of the tree named on the command line
    import twolink_gym as tg  # noqa: PLC0415  the tree's own package (see above)
    from twolink_gym import layout as L  # noqa: PLC0415  the tree's own package
    from twolink_gym.scenarios import SCENARIO_NAMES  # noqa: PLC0415  the tree's own package

    arrays: dict[str, np.ndarray] = {}
    for scen in SCENARIO_NAMES:
        for ctrl in sorted(tg.CONTROLLERS):
            sim = tg.BatchSimulator(ctrl, scen, n_arms=len(SEEDS), seeds=list(SEEDS),
                                    parallel=False)
            n = int(round(10.0 / sim.control_period))
            sim.reset()
            rec, done = sim.step(n, record=True)
            key = f"{scen}/{ctrl}"
            arrays[key + "/q"] = rec[:, ::EVERY, L.R_Q:L.R_Q + 2].copy()
            arrays[key + "/status"] = sim.status.copy()
            arrays[key + "/done"] = done
            arrays[key + "/x"] = sim.x.copy()
    arrays["meta/source"] = np.array(source)
    np.savez_compressed(out, **arrays)


if __name__ == "__main__":
    record(sys.argv[1], sys.argv[2], sys.argv[3])
