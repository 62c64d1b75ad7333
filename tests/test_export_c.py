"""The controllers as C99 (twolink_gym.export), checked in the loop against the kernel.

Every controller with gains is exported for `paper`, `uncertain` and `rig` (`uncertain` with a
distributed arm: centres of mass inside the links, link inertias; the controller's model is
that arm), compiled with the system ``cc`` and run AS the simulator's controller
(twolink_gym.export.loop.run_in_loop) on `paper`, three `uncertain` worlds and one `rig` world
for 10 s, all 30 (controller, world) pairs as arms of one simulator. In double precision the
C's torque equals the built-in controller's at every control step (measured: identical, a
largest difference of 0.0 N m), and what its law used equals the kernel's sensed angle and
velocity. float32 is checked for keeping the arm, and
against bounds measured on these runs (in the tests' docstrings).
"""

from __future__ import annotations

import ctypes
import os
import shutil
import subprocess

import numpy as np
import pytest

from twolink_gym import NCSMC, ArmParams, get_scenario, make_controller
from twolink_gym.export import (
    EXPORTABLE_CONTROLLERS,
    CController,
    build_command,
    build_executable,
    build_shared,
    export_controller,
    find_compiler,
)
from twolink_gym.export.cbuild import STRICT_FLAGS
from twolink_gym.export.loop import CControllerBank, run_in_loop, run_reference
from twolink_gym.sensing import quantize

if shutil.which("cc") is None and os.environ.get("CI"):  # CI machines have cc: a failure there
    raise RuntimeError("tests/test_export_c.py: no C compiler (cc) on PATH")
pytestmark = pytest.mark.skipif(shutil.which("cc") is None,
                                reason="needs the system C compiler (cc), absent here")

RIG_ARM = ArmParams(L1=0.32, L2=0.36, m1=0.9, m2=0.7, lc1=0.13, lc2=0.21, I1=0.006, I2=0.004)
SCENARIOS = {"paper": "paper", "uncertain": "uncertain",
             "rig": get_scenario("uncertain").replace(name="rig", arm=RIG_ARM)}
WORLDS = [("paper", 0), ("uncertain", 0), ("uncertain", 1), ("uncertain", 2), ("rig", 3)]
ARMS = [(c, sc, sd) for c in EXPORTABLE_CONTROLLERS for sc, sd in WORLDS]


def _controller(name, scenario):
    """The controller of an arm: on `rig` it knows the rig's distributed arm as its model."""
    return make_controller(name, model=RIG_ARM) if scenario == "rig" else name


@pytest.fixture(scope="module")
def libs(tmp_path_factory):
    """Shared libraries of every controller x scenario, double and float32."""
    root = tmp_path_factory.mktemp("export")
    out = {}
    for f32 in (False, True):
        for c in EXPORTABLE_CONTROLLERS:
            for sc in SCENARIOS:
                ex = export_controller(_controller(c, sc), scenario=SCENARIOS[sc],
                                       out=root / f"{c}_{sc}_{int(f32)}", float32=f32)
                out[c, sc, f32] = ex.build()
    return out


@pytest.fixture(scope="module")
def reference():
    return run_reference([_controller(c, sc) for c, sc, _ in ARMS],
                         [SCENARIOS[a[1]] for a in ARMS], [a[2] for a in ARMS])


def _bank(libs, f32, **kw):
    return CControllerBank([libs[c, sc, f32] for c, sc, _ in ARMS], **kw)


def _loop(control, init):
    return run_in_loop(control, [SCENARIOS[a[1]] for a in ARMS], [a[2] for a in ARMS],
                       init=init)


def test_c_equals_kernel_in_the_loop(libs, reference):
    """Double: the C's torque equals the kernel's at every one of the 8000 control steps of all
    30 arms, the distributed rig's included (largest difference measured: 0.0 N m, bound
    1e-9); the sensed state its law used equals the kernel's; every Hall sample fed is the
    quantised true angle.

    The float32 export shadows on the same inputs (its torque not applied). Measured: within
    6e-3 N m at every step (median 1e-4 to 6e-4 N m), except at 12 of the 120 000 NSMC, NCSMC
    and SMC steps where e (s for SMC) is within float32 rounding of 0 and the switching term
    flips (6.7 to 12.3 N m: one switch of 30 rad/s^2 through the model's inertia). Bounds:
    1e-2 N m on the continuous laws (BL-SMC, super-twisting, PD), the same bound on 99.9 %
    of the switching laws' steps."""
    bank = _bank(libs, False, log_measured=True)
    shadow = _bank(libs, True)
    diffs = []

    def both(k, t, samples, qd, dqd, ddqd):
        tau = bank(k, t, samples, qd, dqd, ddqd)
        tau32 = shadow(k, t, samples, qd, dqd, ddqd)
        diffs.append(np.abs(tau32 - tau).max(axis=1))
        return tau

    def init(q0, dq0):
        bank.init(q0, dq0)
        shadow.init(q0, dq0)

    run = _loop(both, init)
    assert np.all(reference.status == 0) and np.all(run.status == 0)
    assert np.all(run.steps_done == 8000)
    assert run.samples_checked == len(ARMS) * 10001  # 1 kHz for 10 s, and the one at t = 0
    diff = np.abs(run.tau - reference.tau)
    assert diff.max() <= 1e-9, f"largest torque difference {diff.max():.3g} N m"
    np.testing.assert_array_equal(run.q, reference.q)
    meas = bank.measured
    np.testing.assert_array_equal(meas[:, :, 0:2], reference.q_meas.transpose(1, 0, 2))
    np.testing.assert_array_equal(meas[:, :, 2:4], reference.dq_meas.transpose(1, 0, 2))
    for a, b in zip(run.metrics, reference.metrics, strict=True):
        for key in ("rms_error", "tv_rate"):
            np.testing.assert_array_equal(a[key], b[key])
    d32 = np.array(diffs)  # (control steps, arms)
    switching = np.array([c in ("nsmc", "ncsmc", "smc") for c, _, _ in ARMS])
    assert d32[:, ~switching].max() < 1e-2, d32[:, ~switching].max()
    assert np.quantile(d32[:, switching], 0.999) < 1e-2
    assert (d32[:, switching] > 1e-2).mean() < 1e-3


def test_float32_keeps_the_arm(libs, reference):
    """float32 in the loop: every arm is kept, and rms_error and tv_rate stay near the kernel's.
    The chattering laws (NSMC limit cycle between the +-40 N m limits) make the pointwise
    torque diverge from the double run's within seconds, so only the metrics compare. Measured
    over the 30 runs: rms_error within 12 %, tv_rate within 13 %, of the double run's
    (bounds: 30 %, 40 %)."""
    bank = _bank(libs, True)
    run = _loop(bank, bank.init)
    assert np.all(run.status == 0) and np.all(run.steps_done == 8000)
    assert np.all(np.isfinite(run.tau))
    for i, (a, b) in enumerate(zip(run.metrics, reference.metrics, strict=True)):
        rel_rms = np.abs(a["rms_error"] / b["rms_error"] - 1).max()
        rel_tv = np.abs(a["tv_rate"] / b["tv_rate"] - 1).max()
        assert rel_rms < 0.30 and rel_tv < 0.40, (ARMS[i], rel_rms, rel_tv)


def test_example_builds_with_the_documented_command_and_runs(tmp_path):
    for f32 in (False, True):
        ex = export_controller("ncsmc", out=tmp_path / f"ex{int(f32)}", float32=f32,
                               source="tests/test_export_c.py")
        assert ex.build_command == build_command()
        text = ex.example.read_text()
        assert ex.build_command in text and ex.build_command in ex.readme.read_text()
        res = subprocess.run(ex.build_command, shell=True, cwd=ex.folder, capture_output=True,
                             text=True, check=False, timeout=120)
        assert res.returncode == 0, res.stderr
        assert res.stdout.strip().splitlines()[-1] == "ok"
        header = ex.header.read_text()
        assert "gains: tests/test_export_c.py; scenario: paper" in header
        real = "float" if f32 else "double"
        assert f"void twolink_init(twolink_state *s, const {real} q0[2]" in header


@pytest.mark.parametrize("name", EXPORTABLE_CONTROLLERS)
def test_strict_c99_and_state_size(tmp_path, name):
    """The generated C compiles with -std=c99 -Wall -Wextra -Werror -pedantic, includes only
    <math.h> and <stddef.h>, has no mutable globals, and twolink_state_size() is sizeof."""
    for f32 in (False, True):
        ex = export_controller(name, out=tmp_path / f"{name}{int(f32)}", float32=f32)
        build_shared([ex.source], tmp_path / f"lib{name}{int(f32)}.so",
                     include_dirs=[ex.folder], strict=True)
        prog = build_executable([ex.example, ex.source], tmp_path / f"ex{name}{int(f32)}",
                                include_dirs=[ex.folder], strict=True)
        assert subprocess.run([str(prog)], capture_output=True, check=False).returncode == 0
        src = ex.source.read_text() + ex.header.read_text()
        includes = {ln.split()[1] for ln in src.splitlines() if ln.startswith("#include")}
        assert includes == {"<math.h>", "<stddef.h>", '"twolink_controller.h"'}
        for ln in ex.source.read_text().splitlines():
            if ln.startswith("static ") and "(" not in ln:
                assert ln.startswith("static const "), ln
        assert "malloc" not in src
        c = CController(build_shared([ex.source], include_dirs=[ex.folder]))
        assert c.state_size == ctypes.sizeof(ctypes.c_double if not f32 else ctypes.c_float) \
            * 24 + 2 * ctypes.sizeof(ctypes.c_int)
        assert c.dtype == (np.float32 if f32 else np.float64)


def test_c_api_from_python(tmp_path):
    """The extra API: the residual is added before the limit; a NaN latches a fault (zero
    torque until twolink_init); the measured state follows the samples."""
    ex = export_controller("pd", out=tmp_path / "pd", gains={"Kp": 100.0, "Kd": 10.0})
    c = CController(ex.build())
    hall = quantize(np.array([0.1, 0.2]), get_scenario("paper").hall_resolution)
    c.init([0.1, 0.2], [0.0, 0.0])
    c.sense(hall)  # the sample at t = 0: the chain starts at rest on it
    q, dq = c.measured()
    np.testing.assert_array_equal(q, hall)
    np.testing.assert_array_equal(dq, [0.0, 0.0])
    tau = c.control([0.1, 0.2], [0, 0], [0, 0])
    big = c.control([0.1, 0.2], [0, 0], [0, 0], residual=[1e3, -1e3])
    np.testing.assert_array_equal(big, [40.0, -40.0])
    assert abs(tau[0]) < 40 and not c.fault
    assert np.all(c.control([np.nan, 0.2], [0, 0], [0, 0]) == 0.0) and c.fault
    assert np.all(c.control([0.1, 0.2], [0, 0], [0, 0]) == 0.0)  # latched
    c.init([0.1, 0.2], [0.0, 0.0])
    assert not c.fault
    np.testing.assert_array_equal(c.control([0.1, 0.2], [0, 0], [0, 0]), tau)


# --- bad input ------------------------------------------------------------------------------


@pytest.mark.parametrize("kwargs, word", [
    ({"controller": "nope"}, "controller"),
    ({"controller": "passive"}, "controller"),
    ({"controller": 3}, "controller"),
    ({"controller": "ncsmc", "gains": {"k1": float("nan")}}, "gains"),
    ({"controller": "smc", "gains": {"K": -1.0}}, "gains"),
    ({"controller": "pd", "gains": {"nope": 1.0}}, "gains"),
    ({"controller": "ncsmc", "scenario": "ideal"}, "scenario"),
    ({"controller": "ncsmc", "scenario": "nope"}, "scenario"),
    ({"controller": "ncsmc", "float32": "yes"}, "float32"),
])
def test_bad_input_names_the_argument(tmp_path, kwargs, word):
    with pytest.raises(ValueError, match=word):
        export_controller(out=tmp_path / "x", **kwargs)
    assert not (tmp_path / "x").exists()  # checked before anything is written


def test_bad_gains_file_and_output_folder(tmp_path):
    bad = tmp_path / "g.json"
    bad.write_text('{"k1": -5}')
    with pytest.raises(ValueError, match="gains"):
        export_controller("ncsmc", gains=bad, out=tmp_path / "x")
    with pytest.raises(ValueError, match="out"):
        export_controller("ncsmc", out="/proc/twolink_export")
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="out"):
        export_controller("ncsmc", out=tmp_path / "file")


def test_gains_source_says_where_the_gains_came_from(tmp_path):
    path = tmp_path / "g.json"
    NCSMC().gains.replace(k1=7.0).save(path)
    for gains, said in ((None, "the controller's defaults"), (path, str(path)),
                        (str(path), str(path)), ({"k1": 7.0}, "given in Python"),
                        (NCSMC().gains, "given in Python")):
        ex = export_controller("ncsmc", gains=gains, out=tmp_path / "x")
        assert ex.gains_source == said
        assert f"gains: {said};" in ex.header.read_text()
    assert export_controller("ncsmc", out=tmp_path / "x", source="a tuner").gains_source == \
        "a tuner"


def test_missing_compiler(tmp_path, monkeypatch):
    ex = export_controller("smc", out=tmp_path / "smc")
    monkeypatch.setenv("PATH", str(tmp_path / "empty"))
    with pytest.raises(ValueError, match="compiler"):
        find_compiler()
    with pytest.raises(ValueError, match="compiler"):
        ex.build()


def test_strict_flags_are_the_documented_ones():
    assert STRICT_FLAGS == ("-Wall", "-Wextra", "-Werror", "-pedantic")
    assert find_compiler().endswith("cc")
