"""The paper's verdict and the field's ranking (twolink_gym.verdict), and PD + gravity's
dependence on Coulomb friction as benchmarks/bench_reversal.py measures it (docs/paper.md, "What can
reverse the verdict" and "Against the field"; benchmarks/REVERSAL.md).

A failure of the friction pins means the simulator no longer shows what docs/paper.md and
benchmarks/REVERSAL.md say: rerun ``python benchmarks/bench_reversal.py --out
benchmarks/REVERSAL.md`` and update them.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.reproduce import EXTRA_CONTROLLERS, PAPER_CONTROLLERS, reproduce
from twolink_gym.verdict import (
    NCSMC_SATURATES_MAX,
    NSMC_SATURATES,
    RANKED_CONTROLLERS,
    TV_CUT,
    Verdict,
    paper_verdict,
    rank_controllers,
    rank_key,
    ranking_markdown,
    run_controller,
    tracks_better,
    verdict_markdown,
)


def _bench():
    if "bench_reversal" in sys.modules:  # tests/test_claims.py loads it the same way
        return sys.modules["bench_reversal"]
    path = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_reversal.py"
    spec = importlib.util.spec_from_file_location("bench_reversal", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["bench_reversal"] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


rev = _bench()


def _coulomb(fc: float) -> tg.Scenario:
    return tg.get_scenario("paper").replace(actuator={"coulomb": fc})


# ------------------------------------------------------------------------- the verdict itself

@pytest.fixture(scope="module")
def paper():
    return paper_verdict("paper")


def test_the_benchmark_uses_the_package_thresholds():
    assert (rev.NSMC_SATURATES, rev.NCSMC_SATURATES_MAX, rev.TV_CUT) == \
        (NSMC_SATURATES, NCSMC_SATURATES_MAX, TV_CUT) == (0.10, 0.01, 0.90)
    assert issubclass(rev.Row, Verdict)


def test_paper_verdict_on_paper_is_the_benchmark_default_row(paper):
    row = rev.compute_row("default")
    assert paper.parts == {"nsmc_saturates": row.nsmc_saturates,
                           "ncsmc_cuts_tv": row.ncsmc_cuts_tv,
                           "ncsmc_tracks_better": row.ncsmc_tracks_better}
    assert paper.parts == {"nsmc_saturates": True, "ncsmc_cuts_tv": True,
                           "ncsmc_tracks_better": True} and paper.holds
    for a, b in ((paper.nsmc, row.nsmc), (paper.ncsmc, row.ncsmc)):
        for key in ("rms_error", "tv_rate", "saturation"):
            np.testing.assert_array_equal(getattr(a, key), getattr(b, key))
    np.testing.assert_array_equal(paper.tv_ratio, row.tv_ratio)
    np.testing.assert_array_equal(paper.rms_ratio, row.rms_ratio)
    # the numbers of docs/paper.md: NSMC 47 % on the limit, ratios 0.71 / 0.46 and 0.26 / 0.36
    assert paper.nsmc.saturation[0] == pytest.approx(0.47, abs=0.02)
    np.testing.assert_allclose(paper.tv_ratio, [0.71, 0.46], atol=0.02)
    np.testing.assert_allclose(paper.rms_ratio, [0.26, 0.36], atol=0.02)


def test_paper_verdict_accepts_a_scenario_and_matches_the_benchmark_per_case():
    for key in ("coulomb_2", "filter_angle"):
        case = rev.CASE_BY_KEY[key]
        v, row = paper_verdict(case.scenario()), rev.compute_row(key)
        assert v.parts == {k: getattr(row, k) for k in v.parts}, key
    lost = paper_verdict(rev.CASE_BY_KEY["filter_angle"].scenario())
    assert not lost.nsmc.kept and not lost.ncsmc.kept
    assert not any(lost.parts.values()) and not lost.holds


def test_verdict_summaries(paper):
    d = paper.to_dict()
    json.dumps(d, allow_nan=False)  # JSON-able, no nan / inf
    assert d["holds"] is True and d["thresholds"]["tv_cut"] == TV_CUT
    assert d["tv_ratio"] == pytest.approx(list(paper.tv_ratio))
    md = verdict_markdown(paper)
    assert md.count("**holds**") == 3 and "0.71 / 0.46" in md
    lost = paper_verdict(rev.CASE_BY_KEY["filter_angle"].scenario())
    json.dumps(lost.to_dict(), allow_nan=False)
    text = verdict_markdown(lost)
    assert text.count("does not hold") == 3 and "lost the arm" in text


# -------------------------------------------------------------------------------- the ranking

def test_rank_controllers_matches_twolink_reproduce_bit_for_bit(tmp_path):
    res = reproduce(tmp_path, scenarios=("paper",), duration=3.0, t_start=0.5, log=None)
    ranking = rank_controllers("paper", duration=3.0, t_start=0.5)
    assert RANKED_CONTROLLERS == (*PAPER_CONTROLLERS, *EXTRA_CONTROLLERS)
    assert sorted(r.controller for r in ranking) == sorted(RANKED_CONTROLLERS)
    for r in ranking:
        want = res.rollouts[("paper", r.controller)].metrics
        assert set(r.metrics) == set(want)
        for key, value in want.items():
            np.testing.assert_array_equal(np.asarray(r.metrics[key]), np.asarray(value),
                                          err_msg=f"{r.controller}: {key}")
        assert r.mean_rms_error == float(np.mean(want["rms_error"]))
        assert r.mean_tv_rate == float(np.mean(want["tv_rate"]))


def test_ranking_on_paper_puts_pd_first_then_ncsmc():
    ranking = rank_controllers("paper")
    order = [r.controller for r in ranking]
    assert ranking == sorted(ranking, key=rank_key)
    assert all(r.kept for r in ranking)
    # docs/paper.md's ranking, means over the joints: PD 0.0115, NCSMC 0.040, NSMC 0.121,
    # SMC 0.129, BL-SMC 0.134, super-twisting 0.189 rad (its joint 2 lags: 0.355 rad)
    assert order[:2] == ["pd", "ncsmc"] and order[-1] == "sta", order
    means = [r.mean_rms_error for r in ranking]
    assert means == sorted(means)
    md = ranking_markdown(ranking)
    assert md.splitlines()[2].startswith("| 1 | PD + gravity |") and md.count("| kept |") == 6


def test_ranking_puts_lost_arms_last_latest_loss_first():
    ranking = rank_controllers(rev.CASE_BY_KEY["filter_angle"].scenario())
    kept = [r for r in ranking if r.kept]
    lost = [r for r in ranking if not r.kept]
    assert {r.controller for r in lost} >= {"nsmc", "ncsmc", "pd"}
    assert ranking == kept + lost
    assert [r.lost_at for r in lost] == sorted((r.lost_at for r in lost), reverse=True)
    assert all(np.isinf(r.mean_rms_error) for r in lost)
    assert "lost: " in ranking_markdown(ranking)


def test_tracks_better_rule():
    a = run_controller("pd", "paper", 2.0)
    b = run_controller("nsmc", "paper", 2.0)
    gone = run_controller("ncsmc", rev.CASE_BY_KEY["filter_angle"].scenario(), 2.0)
    assert tracks_better(a, b) and not tracks_better(b, a)
    assert tracks_better(a, gone) and not tracks_better(gone, a)
    assert not tracks_better(gone, gone)


@pytest.mark.parametrize("bad", [[], "pd", ["nope"]], ids=["empty", "a-string", "unknown"])
def test_rank_controllers_rejects_bad_controllers(bad):
    with pytest.raises(ValueError, match="controller"):
        rank_controllers("paper", duration=1.0, controllers=bad)


# ------------------------------------------- PD + gravity's dependence on friction (measured)

@pytest.fixture(scope="module")
def sweep():
    rows = [rev.compute_row(k) for k in ("default", "coulomb_0", "coulomb_0.5", "coulomb_2",
                                         "coulomb_3.4")]
    return {p.coulomb: p for p in rev.friction_sweep(rows)}


def test_friction_sweep_covers_the_levels(sweep):
    assert sorted(sweep) == [0.0, 0.25, 0.5, 0.75, 0.8, 1.0, 1.5, 2.0, 3.4]


@pytest.mark.parametrize("fc", [0.0, 0.25, 0.5])
def test_pd_gravity_at_low_friction_falls_into_a_saturated_limit_cycle(sweep, fc):
    """docs/paper.md: at Fc <= 0.5 N m, PD + gravity at its default gains cycles on the limits
    (rms 0.11-0.13 rad, tv_rate 527-635 N m/s, 36-50 % on the limit) and tracks about 3x
    worse than NCSMC."""
    p = sweep[fc]
    assert p.pd.kept and p.ncsmc.kept
    assert 0.10 < p.pd.mean_rms_error < 0.14, p.pd.rms_error
    assert 500 < p.pd.mean_tv_rate < 650, p.pd.tv_rate
    assert 0.30 < np.max(p.pd.saturation) < 0.55, p.pd.saturation
    assert p.rms_ratio > 2.4, p.rms_ratio  # 2.71 / 3.15 / 3.53 today
    assert not p.pd_tracks_better


@pytest.mark.parametrize("fc", [0.8, 1.0, 1.5, 2.0, 3.4])
def test_pd_gravity_at_default_friction_and_above_tracks_better_than_ncsmc(sweep, fc):
    p = sweep[fc]
    assert p.pd.kept and np.all(p.pd.saturation == 0.0)
    assert p.pd.mean_tv_rate < 100, p.pd.tv_rate  # 47-92 N m/s: no limit cycle
    assert p.rms_ratio < 0.5, p.rms_ratio  # 0.20-0.42 today
    assert p.pd_tracks_better


def test_pd_gravity_switch_lies_between_0_75_and_0_8_n_m(sweep):
    below, above = sweep[0.75], sweep[0.8]
    assert below.rms_ratio > 1.3 and not below.pd_tracks_better  # 1.60 today
    assert above.rms_ratio < 0.6 and above.pd_tracks_better  # 0.42 today
    assert np.max(below.pd.saturation) > 0.05 and np.max(above.pd.saturation) == 0.0


def test_at_1_5_n_m_ncsmc_tracks_joint_1_slightly_better_than_pd(sweep):
    p = sweep[1.5]  # 0.014 vs 0.016 rad on joint 1; PD better on the mean (0.31)
    assert p.ncsmc.rms_error[0] < p.pd.rms_error[0] < 1.5 * p.ncsmc.rms_error[0]
    assert p.pd.rms_error[1] < 0.3 * p.ncsmc.rms_error[1]


def test_the_default_row_states_pd_gravity_against_ncsmc():
    row = rev.compute_row("default")
    assert row.pd is not None and row.pd_tracks_better
    np.testing.assert_allclose(row.pd.rms_error, [0.012, 0.011], atol=0.0015)
    np.testing.assert_allclose(row.pd.tv_rate, [47, 55], rtol=0.05)
    assert "**yes** (0.29)" in rev.format_row(row)


def test_pd_gravity_loses_the_arm_with_the_rotor_alone():
    row = rev.compute_row("inertia_0.135")  # J = 0.135 kg m^2: PD over-speeds at 1.29 s
    assert row.pd is not None and not row.pd.kept and "max_speed" in str(row.pd.lost)
    assert not row.pd_tracks_better and row.holds  # the paper's picture still holds there


def test_benchmark_writes_both_tables(tmp_path):
    out = tmp_path / "R.md"
    assert rev.main(["--out", str(out), "--duration", "2"]) == 0
    text = out.read_text()
    assert text.count("\n| ") == len(rev.CASES) + 1  # the verdict table's header and rows
    sweep = text.split("## PD + gravity against NCSMC over Coulomb friction")[1]
    assert sweep.count("\n") >= 2 + 9 and "\n0.25 | " in sweep and "\n3.4 | " in sweep


def test_unknown_case_key_is_rejected():
    with pytest.raises(ValueError, match="case must be one of"):
        rev.compute_row("no_such_case")
