"""The benchmarks' shared helpers (twolink_gym.bench.common) and the speed benchmark's parts.

The benchmarks themselves run in tests/test_benchmarks.py; here the timing, load and JSON
helpers are checked on known inputs, and the plain-Python closed loop against the package.
"""

from __future__ import annotations

import gc
import json
import sys
import time

import numba
import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.bench import common
from twolink_gym.bench.common import (
    QUIET,
    Times,
    cpu_snapshot,
    machine_info,
    other_cores,
    repeat,
    summary,
    wait_quiet,
)
from twolink_gym.bench.reference import PlainLoop, reference
from twolink_gym.bench.speed import FULL, QUICK, warmup
from twolink_gym.files import jsonable


def test_summary_of_known_times():
    s = summary([0.3, 0.1, 0.2, 0.4, 0.5], steps=1000)
    assert s["median_s"] == pytest.approx(0.3) and s["min_s"] == pytest.approx(0.1)
    assert s["max_s"] == pytest.approx(0.5) and s["repeats"] == 5
    assert s["rate"] == pytest.approx(1000 / 0.3) and s["rate_best"] == pytest.approx(1e4)
    assert s["steps"] == 1000 and s["unit"] == "control"
    assert s["times_s"] == [0.3, 0.1, 0.2, 0.4, 0.5]
    assert s["other_cores"] is None  # a plain list carries no load figure


def test_summary_keeps_the_unit_and_the_load_of_times():
    t = Times([2.0, 4.0])
    t.other_cores = 0.25
    s = summary(t, steps=8, unit="env")
    assert s["median_s"] == pytest.approx(3.0) and s["rate"] == pytest.approx(8 / 3)
    assert s["unit"] == "env" and s["other_cores"] == 0.25
    assert type(s["times_s"]) is list


def _snapshots(monkeypatch, *loads: float | None) -> list[tuple]:
    """Make ``common.cpu_snapshot`` read a machine whose other processes keep ``loads[k]``
    cores busy over the k-th pair of readings (None: no /proc/stat), this process using half
    a core and each pair one second apart. Returns the list of readings handed out."""
    pairs = []
    for k, load in enumerate(loads):
        busy = None if load is None else 100.0 * k
        pairs += [(busy, 10.0 * k, 2.0 * k),
                  (None if load is None else busy + load + 0.5, 10.0 * k + 0.5, 2.0 * k + 1.0)]
    given: list[tuple] = []

    def snapshot():
        given.append(pairs[len(given)])
        return given[-1]

    monkeypatch.setattr(common, "cpu_snapshot", snapshot)
    return given


def test_repeat_calls_setup_and_fn_that_many_times_and_times_only_fn(monkeypatch):
    calls: list[str] = []

    def setup():
        calls.append("setup")
        time.sleep(0.2)

    monkeypatch.setitem(QUIET, "max_wait_s", 0.0)
    given = _snapshots(monkeypatch, 1.25)
    times = repeat(lambda: calls.append("fn"), 4, setup=setup)
    assert calls == ["setup", "fn"] * 4
    assert isinstance(times, Times) and len(times) == 4
    assert all(0.0 <= t < 0.2 for t in times)  # the setup's sleep is not in the times
    assert len(given) == 2  # one reading before the repeats, one after
    assert times.other_cores == pytest.approx(1.25)  # the others' load over the repeats
    _snapshots(monkeypatch, None)
    assert repeat(lambda: None, 2).other_cores is None  # no /proc/stat: no load figure


@pytest.mark.parametrize("enabled", [True, False])
def test_repeat_turns_gc_off_meanwhile_and_restores_it(enabled):
    seen: list[bool] = []
    was = gc.isenabled()
    try:
        (gc.enable if enabled else gc.disable)()
        repeat(lambda: seen.append(gc.isenabled()), 2)
        assert seen == [False, False]
        assert gc.isenabled() is enabled
    finally:
        (gc.enable if was else gc.disable)()


def test_repeat_waits_for_a_quiet_machine_only_when_asked(monkeypatch):
    waits: list[float] = []
    monkeypatch.setattr(common, "wait_quiet", lambda s: waits.append(s))
    monkeypatch.setitem(QUIET, "max_wait_s", 0.0)
    repeat(lambda: None, 1)
    assert waits == []
    monkeypatch.setitem(QUIET, "max_wait_s", 3.0)
    repeat(lambda: None, 1)
    assert waits == [3.0]


def test_jsonable_turns_numpy_values_and_tuples_into_python():
    obj = {1: np.arange(3), "x": (np.float64(0.5), np.int64(7), np.bool_(True)),
           "m": np.eye(2, dtype=np.float32), "n": None, "s": "a"}
    out = jsonable(obj)
    assert out == {"1": [0, 1, 2], "x": [0.5, 7, True], "m": [[1.0, 0.0], [0.0, 1.0]],
                   "n": None, "s": "a"}
    assert type(out["x"][0]) is float and type(out["x"][1]) is int
    assert type(out["x"][2]) is bool
    json.dumps(out)  # no TypeError


def test_other_cores_of_known_snapshots():
    # 3 busy CPU s on the machine, 1 of them ours, over 2 s of wall time: 1 other core
    assert other_cores((10.0, 1.0, 5.0), (13.0, 2.0, 7.0)) == pytest.approx(1.0)
    assert other_cores((10.0, 1.0, 5.0), (10.5, 2.0, 7.0)) == 0.0  # clipped, never negative
    assert other_cores((None, 1.0, 5.0), (13.0, 2.0, 7.0)) is None  # no /proc/stat
    assert other_cores((10.0, 1.0, 5.0), (13.0, 2.0, 5.0)) is None  # no wall time passed


def test_cpu_snapshot_counts_this_process():
    a = cpu_snapshot()
    sum(i * i for i in range(200_000))
    b = cpu_snapshot()
    assert len(a) == 3 and b[1] >= a[1] and b[2] > a[2]
    assert (a[0] is None) == (b[0] is None)
    if a[0] is not None:
        assert b[0] >= a[0]


def test_wait_quiet_waits_for_a_quiet_window_and_books_it(monkeypatch):
    monkeypatch.setitem(QUIET, "waited_s", 0.0)
    monkeypatch.setitem(QUIET, "gave_up", 0)
    given = _snapshots(monkeypatch, 1.0, 0.5, 0.05, 2.0)
    load = wait_quiet(60.0, window=0.01, threshold=0.1)  # two busy windows, then a quiet one
    assert load == pytest.approx(0.05) and len(given) == 6
    assert QUIET["waited_s"] > 0.0 and QUIET["gave_up"] == 0
    waited = QUIET["waited_s"]
    _snapshots(monkeypatch, 1.0, 0.5)
    t0 = time.perf_counter()
    assert wait_quiet(0.0, window=0.01, threshold=0.1) == pytest.approx(1.0)  # gives up at once
    assert time.perf_counter() - t0 < 5.0
    assert QUIET["gave_up"] == 1 and QUIET["waited_s"] > waited
    _snapshots(monkeypatch, None, 2.0)
    assert wait_quiet(60.0, window=0.01, threshold=0.1) is None  # no /proc/stat: no waiting
    assert QUIET["gave_up"] == 1


def test_wait_quiet_reads_this_machines_load(monkeypatch):
    """The real readings: on Linux the load is read from /proc/stat (a number, not None), and
    a wait that gives up is booked."""
    monkeypatch.setitem(QUIET, "waited_s", 0.0)
    monkeypatch.setitem(QUIET, "gave_up", 0)
    load = wait_quiet(0.0, window=0.05, threshold=-1.0)  # never quiet: gives up at once
    if sys.platform.startswith("linux"):
        assert isinstance(load, float)
    assert QUIET["gave_up"] == (0 if load is None else 1) and QUIET["waited_s"] > 0.0


def test_machine_info_names_the_versions_and_is_json():
    info = machine_info()
    assert info["twolink-gym"] == tg.__version__
    assert info["numba"] == numba.__version__ and info["numpy"] == np.__version__
    for key in ("platform", "cpu", "cpu_count", "python", "scipy", "gymnasium",
                "NUMBA_NUM_THREADS", "numba_num_threads_used", "git_commit"):
        assert key in info
    json.dumps(jsonable(info))


def test_the_plain_python_ncsmc_torque_is_the_packages():
    loop, ctrl = PlainLoop("ncsmc"), tg.NCSMC()
    qd, dqd, ddqd = reference(50)
    rng = np.random.default_rng(1)
    for k in range(0, 50, 7):
        q, dq = qd[k] + rng.normal(0, 0.05, 2), dqd[k] + rng.normal(0, 0.2, 2)
        mine = loop.torque(q.tolist(), dq.tolist(), qd[k].tolist(), dqd[k].tolist(),
                           ddqd[k].tolist())
        theirs, _ = ctrl.torque(q, dq, qd[k], dqd[k], ddqd[k], state=np.zeros((1, 4)),
                                dt=1.25e-3)
        np.testing.assert_allclose(np.asarray(theirs).reshape(2), mine, rtol=1e-9, atol=1e-9)


def test_speed_config_sizes():
    assert FULL.n_steps == 8000 and QUICK.n_steps == 8000  # 10 s of 1.25 ms control steps
    assert (FULL.n_arms, QUICK.n_arms) == (1024, 64)


def test_warmup_reports_a_timed_import_and_the_cache():
    wu = warmup(import_s=1.5)
    assert wu["first_call_s"]["import twolink_gym"] == 1.5
    assert wu["total_s"] == pytest.approx(sum(wu["first_call_s"].values()))
    assert wu["cache_hits"] >= 0 and wu["cache_misses"] >= 0
    json.dumps(jsonable(wu))
