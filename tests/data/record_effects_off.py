"""Record what the kernels computed before the loop's effects existed: ``effects_off.json``.

With every effect off (docs/model.md, "The loop's effects") the simulator must give the results
of the code before them bit for bit. This script runs a tree of that code and keeps, per
(scenario, controller), the SHA-256 of the full record (its 17 columns of then, float64, every
control step of 2 s, seeds 0 and 1), of the final plant state and of the status;
``tests/test_effects.py`` computes the same with the current code. To make it again::

    git archive 88a9a23 | tar -x -C /tmp/before
    python tests/data/record_effects_off.py /tmp/before tests/data/effects_off.json 88a9a23
"""

from __future__ import annotations

import hashlib
import json
import sys

import numpy as np

SEEDS = (0, 1)
DURATION = 2.0
N_COLUMNS = 17  # the record's columns before R_TAUA


def digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.float64).tobytes()).hexdigest()


def runs(tg) -> dict[str, dict[str, str]]:
    """Per "scenario/controller", the digests of the record, the final state and the status."""
    scenarios = {name: tg.get_scenario(name) for name in ("ideal", "paper", "uncertain")}
    scenarios["current_loop"] = tg.get_scenario("uncertain").replace(
        name="current_loop", actuator={"current_loop": True})
    out = {}
    for sname, scen in scenarios.items():
        for ctrl in sorted(tg.CONTROLLERS):
            sim = tg.BatchSimulator(ctrl, scen, n_arms=len(SEEDS), seeds=list(SEEDS),
                                    parallel=False)
            sim.reset()
            rec, _ = sim.step(int(round(DURATION / sim.control_period)), record=True)
            out[f"{sname}/{ctrl}"] = {"record": digest(rec[:, :, :N_COLUMNS]),
                                      "x": digest(sim.x[:, :4]),
                                      "status": digest(sim.status.astype(np.float64))}
    return out


def record(tree: str, path: str, source: str) -> None:
    sys.path.insert(0, tree)
    import twolink_gym as tg  # noqa: PLC0415  the package of the tree named on the command line

    with open(path, "w") as f:
        json.dump({"source": source, "runs": runs(tg)}, f, indent=1, sort_keys=True)
        f.write("\n")


if __name__ == "__main__":
    record(sys.argv[1], sys.argv[2], sys.argv[3])
