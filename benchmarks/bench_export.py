"""Time per control step of the exported C, against the 1250 us control period.

    python benchmarks/bench_export.py                 # 10^6 calls each, writes nothing
    python benchmarks/bench_export.py --calls 100000 --json /tmp/export.json

Measured in one run on this machine:

1. the exported control law (``twolink export --controller ncsmc``, double and float32): a C
   program built with the system ``cc -O2`` calls ``twolink_sense`` + ``twolink_control`` on a
   moving reference N times and times every call with ``clock_gettime(CLOCK_MONOTONIC)``;
2. the exported residual controller of the shipped agent (NCSMC + its network, observation
   builder and action filter; the network runs every decision period, 8 control steps), timed
   the same way;
3. beside them, the same policy's per-call time in onnxruntime (``policy.onnx``, one
   observation, one thread) and in torch (the SB3 actor, ``torch.no_grad``, one thread).

Each prints median, 99.9th percentile and maximum [us] per call. The targets: the law <= 2 us
median, the residual controller <= 20 us median, both far inside 1250 us. The figures are of
one process on a shared 2-core VM: the maximum is the host's scheduling, not the code.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort  # the export and rl extras: every run times the shipped agent
import torch

from agents.model_io import load_agent, load_settings, shipped_model
from agents.portable import export_agent, policy_from_model
from twolink_gym.bench.common import machine_info
from twolink_gym.export import export_controller
from twolink_gym.export.c_policy import export_residual
from twolink_gym.export.cbuild import find_compiler
from twolink_gym.files import atomic_write_text

_LAW_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <time.h>
#include "twolink_controller.h"

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    long n = atol(argv[1]);
    double *dt = malloc(sizeof(double) * (size_t)n);
    twolink_state state;
    twolink_state *s = &state;
    double q0[2] = {1.5707963267948966, 0.0}, dq0[2] = {0.0, 0.0}, tau[2];
    double res = 2.0 * 3.141592653589793 / 4800.0;   /* Hall resolution [rad] */
    if (twolink_state_size() != sizeof state) return 2;
    twolink_init(s, q0, dq0);
    double sink = 0.0;
    for (long k = 0; k < n; ++k) {
        double t = 1.25e-3 * (double)k, w = 2.0 * 3.141592653589793 * 0.25;
        double qd[2] = {1.5707963267948966 + 0.5 * sin(w * t), 0.5 * sin(w * t)};
        double dqd[2] = {0.5 * w * cos(w * t), 0.5 * w * cos(w * t)};
        double ddqd[2] = {-0.5 * w * w * sin(w * t), -0.5 * w * w * sin(w * t)};
        double qs[2] = {res * floor((qd[0] + 0.01 * sin(40.0 * t)) / res),
                        res * floor((qd[1] - 0.01 * cos(40.0 * t)) / res)};
        double t0 = now_ns();
        twolink_sense(s, qs);
        twolink_control(s, qd, dqd, ddqd, tau);
        dt[k] = now_ns() - t0;
        sink += tau[0] + tau[1];
    }
    fwrite(dt, sizeof(double), (size_t)n, stdout);
    fprintf(stderr, "%g\n", sink);
    free(dt);
    return 0;
}
"""


def _stats(ns: np.ndarray) -> dict[str, float]:
    us = ns / 1e3
    return {"median_us": float(np.median(us)), "p99_9_us": float(np.percentile(us, 99.9)),
            "max_us": float(us.max()), "calls": int(us.size)}


def _run_c(folder: Path, sources: list[str], main_src: str, calls: int) -> dict[str, float]:
    return _stats(_run_c_raw(folder, sources, main_src, calls))


def _run_c_raw(folder: Path, sources: list[str], main_src: str, calls: int) -> np.ndarray:
    """Build ``main_src`` with ``sources`` in ``folder`` and return its per-call times [ns]."""
    (folder / "bench_main.c").write_text(main_src)
    exe = folder / "bench"
    subprocess.run([find_compiler(), "-std=c99", "-O2", "-ffp-contract=off",
                    "-D_POSIX_C_SOURCE=199309L", "-o", str(exe), str(folder / "bench_main.c"),
                    *[str(folder / s) for s in sources], "-lm"],
                   check=True, capture_output=True, text=True)
    out = subprocess.run([str(exe), str(calls)], check=True, capture_output=True)
    return np.frombuffer(out.stdout, dtype=np.float64)


def bench_law(calls: int, float32: bool) -> dict[str, float]:
    """The exported NCSMC law with the paper's gains on `paper` (double or float32)."""
    with tempfile.TemporaryDirectory() as d:
        export_controller("ncsmc", None, "paper", d, float32=float32)
        return _run_c(Path(d), ["twolink_controller.c"], _LAW_MAIN, calls)


def bench_python_policy(calls: int) -> dict[str, dict[str, float]]:
    """onnxruntime and torch per call (one observation) for the shipped agent's policy."""
    torch.set_num_threads(1)
    model, _ = load_agent(shipped_model("residual_sac"))
    obs = np.zeros((1, int(model.observation_space.shape[0])), dtype=np.float32)
    out: dict[str, dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as d:
        paths = export_agent(shipped_model("residual_sac"), d)
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        sess = ort.InferenceSession(str(paths["onnx"]), opts,
                                    providers=["CPUExecutionProvider"])
        name = sess.get_inputs()[0].name
        ts = np.empty(calls)
        for k in range(calls):
            t0 = time.perf_counter_ns()
            sess.run(None, {name: obs})
            ts[k] = time.perf_counter_ns() - t0
        out["onnxruntime"] = _stats(ts)
    actor = model.actor
    x = torch.as_tensor(obs)
    ts = np.empty(calls)
    with torch.no_grad():
        for k in range(calls):
            t0 = time.perf_counter_ns()
            actor(x, deterministic=True)
            ts[k] = time.perf_counter_ns() - t0
    out["torch"] = _stats(ts)
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--calls", type=int, default=1_000_000, help="C calls per item (10^6)")
    p.add_argument("--python-calls", type=int, default=20_000,
                   help="onnxruntime / torch calls (default 20000)")
    p.add_argument("--json", metavar="PATH", help="write every number and machine info here")
    args = p.parse_args(argv)
    if args.calls < 1000 or args.python_calls < 100:
        p.error("--calls must be >= 1000 and --python-calls >= 100")
    rows: dict[str, Any] = {
        "exported law, NCSMC, double": bench_law(args.calls, False),
        "exported law, NCSMC, float32": bench_law(args.calls, True),
    }
    for part, r in bench_residual(args.calls).items():
        rows[f"exported residual controller (NCSMC + shipped SAC), double, {part}"] = r
    rows.update({f"policy alone, {k}": v for k, v in bench_python_policy(
        args.python_calls).items()})
    print("| per control step | median [us] | p99.9 [us] | max [us] | calls | of 1250 us |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, r in rows.items():
        print(f"| {name} | {r['median_us']:.3f} | {r['p99_9_us']:.3f} | {r['max_us']:.1f} | "
              f"{r['calls']:,} | {100 * r['median_us'] / 1250:.3f} % |")
    if args.json:
        atomic_write_text(args.json, json.dumps({"rows": rows, "machine": machine_info()},
                                                indent=1) + "\n", "--json")
    return 0


_RESIDUAL_MAIN = r"""
#include <stdio.h>
#include <stdlib.h>
#include <math.h>
#include <time.h>
#include "twolink_residual.h"

static double now_ns(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec * 1e9 + (double)ts.tv_nsec;
}

int main(int argc, char **argv) {
    long n = atol(argv[1]);
    double *dt = malloc(sizeof(double) * (size_t)n);
    twolink_residual_state state;
    twolink_residual_state *s = &state;
    double p[TWOLINK_RESIDUAL_N_PREVIEW];
    double q0[2] = {1.5707963267948966, 0.0}, dq0[2] = {0.0, 0.0}, tau[2];
    double res = 2.0 * 3.141592653589793 / 4800.0, w = 2.0 * 3.141592653589793 * 0.25;
    if (twolink_residual_state_size() != sizeof state) return 2;
    twolink_residual_preview_times(p);
    twolink_residual_init(s, q0, dq0);
    double sink = 0.0;
    for (long k = 0; k < n; ++k) {
        double t = 1.25e-3 * (double)k;
        double qd[2] = {1.5707963267948966 + 0.5 * sin(w * t), 0.5 * sin(w * t)};
        double dqd[2] = {0.5 * w * cos(w * t), 0.5 * w * cos(w * t)};
        double ddqd[2] = {-0.5 * w * w * sin(w * t), -0.5 * w * w * sin(w * t)};
        double qp[2 * TWOLINK_RESIDUAL_N_PREVIEW];
        for (int i = 0; i < TWOLINK_RESIDUAL_N_PREVIEW; ++i) {
            qp[2 * i] = 1.5707963267948966 + 0.5 * sin(w * (t + p[i]));
            qp[2 * i + 1] = 0.5 * sin(w * (t + p[i]));
        }
        double qs[2] = {res * floor((qd[0] + 0.01 * sin(40.0 * t)) / res),
                        res * floor((qd[1] - 0.01 * cos(40.0 * t)) / res)};
        double t0 = now_ns();
        twolink_residual_sense(s, qs);
        twolink_residual_control(s, qd, dqd, ddqd, qp, tau);
        dt[k] = now_ns() - t0;
        sink += tau[0] + tau[1];
    }
    fwrite(dt, sizeof(double), (size_t)n, stdout);
    fprintf(stderr, "%g\n", sink);
    free(dt);
    return 0;
}
"""


def bench_residual(calls: int) -> dict[str, dict[str, float]]:
    """The exported residual controller of the shipped agent (NCSMC + SAC), double: every
    control step, and the decision steps alone (the network runs every 8th step)."""
    path = shipped_model("residual_sac")
    model, _ = load_agent(path)
    settings = load_settings(path)
    with tempfile.TemporaryDirectory() as d:
        export_residual(policy_from_model(model), settings.env_kwargs, d)
        ns = _run_c_raw(Path(d), ["twolink_controller.c", "twolink_residual.c"],
                        _RESIDUAL_MAIN, calls)
    period = int(settings.env_kwargs.get("decision_period", 8))
    return {"every step": _stats(ns), "decision steps": _stats(ns[::period])}


if __name__ == "__main__":
    sys.exit(main())
