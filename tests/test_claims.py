"""The paper's claims as the README states them, pinned (issue 9 item 6).

The rows and verdicts come from benchmarks/bench_reversal.py (one code path for the benchmark,
its REVERSAL.md table, the README's table and these tests; thresholds and their reasons are in
its docstring). Each row is two 10 s rollouts (about 20 ms): every row runs at full length.
A failure here means the simulator no longer shows what README.md and benchmarks/REVERSAL.md
say: rerun ``python benchmarks/bench_reversal.py --out benchmarks/REVERSAL.md`` and update them.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_reversal.py"
_spec = importlib.util.spec_from_file_location("bench_reversal", _PATH)
rev = importlib.util.module_from_spec(_spec)
sys.modules["bench_reversal"] = rev  # dataclasses look their module up there
_spec.loader.exec_module(rev)


@pytest.fixture(scope="module")
def default_row():
    return rev.compute_row("default")


def test_paper_gains_nsmc_saturates(default_row):
    # NSMC's limit cycle between the +-40 N m limits: 47 % of the time on joint 1 (README).
    # The threshold (10 %) separates a limit cycle on the limits (24-55 %) from none (<= 1 %).
    r = default_row.nsmc
    assert r.lost is None
    assert r.saturation[0] > rev.NSMC_SATURATES, r.saturation
    assert r.saturation[0] > 0.3, r.saturation  # and clearly so: 0.47 today, README says 47 %


def test_paper_gains_ncsmc_cuts_tv_rate_on_both_joints_without_saturating(default_row):
    row = default_row
    assert row.ncsmc.lost is None
    assert np.all(row.ncsmc.saturation < rev.NCSMC_SATURATES_MAX), row.ncsmc.saturation
    # 0.71 / 0.46 today (README: "drops by 29 % on joint 1 and 54 % on joint 2")
    assert np.all(row.tv_ratio <= rev.TV_CUT), row.tv_ratio
    assert row.ncsmc_cuts_tv


def test_paper_gains_ncsmc_tracks_better(default_row):
    assert np.all(default_row.rms_ratio < 1.0), default_row.rms_ratio
    assert default_row.holds


# (NSMC saturates, NCSMC cuts tv_rate on both joints, NCSMC tracks better) per case of the
# benchmark; None = within a few % of its threshold there, so not pinned (see REVERSAL.md).
EXPECTED = {
    "default": (True, True, True),
    "coulomb_0": (True, False, True),        # NCSMC saturates 12 %, joint-1 ratio 1.08
    "coulomb_0.5": (True, None, True),       # ratio 0.93 / 0.60, NCSMC saturates 2 %
    "coulomb_2": (False, False, True),       # friction damps NSMC's limit cycle
    "coulomb_3.4": (False, None, None),      # ratios 0.86 / 0.84; rms ratio 1.04
    "inertia_0.135": (True, True, True),
    "tustin": (True, True, True),
    "filter_angle": (False, False, False),   # both lose the arm (over-speed)
    "filter_angle_nolimits": (True, False, False),
    "filter_angle_only": (False, False, False),
    "filter_angle_only_nolimits": (False, False, False),
    "no_filter": (False, True, False),
}


def test_every_benchmark_case_has_a_pinned_verdict():
    assert set(EXPECTED) == set(rev.CASE_BY_KEY)


@pytest.mark.parametrize("key", list(EXPECTED))
def test_verdicts_of_the_reversal_benchmark(key):
    row = rev.compute_row(key)
    got = (row.nsmc_saturates, row.ncsmc_cuts_tv, row.ncsmc_tracks_better)
    for name, want, have in zip(("nsmc_saturates", "ncsmc_cuts_tv", "ncsmc_tracks_better"),
                                EXPECTED[key], got, strict=True):
        if want is not None:
            assert have == want, f"{key}: {name} is {have}, REVERSAL.md says {want}"
    assert row.holds == (key in ("default", "inertia_0.135", "tustin"))


def test_filtering_the_angle_loses_the_arm():
    """The README: with filter_angle=True both lose the arm; without limits NCSMC spins."""
    row = rev.compute_row("filter_angle")
    for run in (row.nsmc, row.ncsmc):
        assert run.lost is not None and "max_speed" in run.lost
    free = rev.compute_row("filter_angle_nolimits")
    assert free.nsmc.lost is None and free.ncsmc.lost is None
    np.testing.assert_allclose(free.ncsmc.rms_error, [3.75, 5.44], rtol=0.05)
    assert np.all(free.ncsmc.saturation > 0.9)
    assert free.ncsmc.peak_speed > 4 * 10.5  # far beyond the motor's limit: the arm spins
    np.testing.assert_allclose(free.nsmc.rms_error, [0.32, 0.64], rtol=0.05)
    assert free.nsmc.peak_speed > 10.5  # why the limits stop NSMC too


def test_tustin_changes_little():
    z, t = rev.compute_row("default"), rev.compute_row("tustin")
    np.testing.assert_allclose(t.ncsmc.tv_rate, z.ncsmc.tv_rate, rtol=0.1)
    np.testing.assert_allclose(t.nsmc.saturation[0], z.nsmc.saturation[0], atol=0.05)


def test_reversal_benchmark_cli_writes_its_table(tmp_path):
    out = tmp_path / "REVERSAL.md"
    assert rev.main(["--out", str(out), "--duration", "2"]) == 0
    text = out.read_text()
    assert text.count("\n| ") == len(rev.CASES) + 1  # header + one row per case
    assert "bench_reversal.py --out" in text and "--duration 2" in text


@pytest.mark.parametrize("bad", ["0", "-1", "nan", "inf"], ids=lambda b: f"duration-{b}")
def test_reversal_benchmark_rejects_bad_duration(bad, capsys):
    with pytest.raises(SystemExit) as exc:
        rev.main(["--duration", bad])
    assert exc.value.code == 2
    assert "--duration" in capsys.readouterr().err
