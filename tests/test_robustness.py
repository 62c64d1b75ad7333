"""The robustness protocol, its scoring and ``twolink robustness`` (twolink_gym/robustness/,
agents/robustness.py).

- protocols parse (the built-ins, a file with its own base) and bad ones are refused with a
  message naming the entry, before any run;
- the scoring on hand-made metrics: means over the worlds, the worse joint, the bounds
  inclusive, a lost world fails, a criterion's fraction, the overall mean, the ranking;
- every level's scenario reaches the policy (a policy that reports the field it was given);
- the command: tests/test_robustness_cli.py.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.errors import InputError
from twolink_gym.metrics import METRIC_KEYS
from twolink_gym.robustness import (
    Bounds,
    ControllerPolicy,
    LevelResult,
    Outcome,
    PolicyResult,
    RobustnessResult,
    criterion_scores,
    field_value,
    get_protocol,
    leaderboard,
    load_protocol,
    parse_protocol,
    passes,
    result_data,
    run_robustness,
    summarize,
)

ROOT = Path(__file__).resolve().parents[1]

MINIMAL = {
    "format": "twolink-robustness-protocol/1", "name": "mini", "version": 1,
    "base": "paper", "duration": 0.5, "seeds": [0],
    "bounds": {"rms_error": 0.1, "tv_rate": 600.0},
    "criteria": [{"name": "payload", "sweeps": [{"field": "payload", "values": [0.5]}]}],
}


def _with(**changes):
    data = json.loads(json.dumps(MINIMAL))
    data.update(changes)
    return data


def _sweep(**sweep):
    return _with(criteria=[{"name": "c", "sweeps": [sweep]}])


# --- protocols -------------------------------------------------------------------------------


def test_builtin_protocols_parse_with_their_levels():
    std = get_protocol("standard")
    assert std.name == "standard" and std.version >= 1 and std.base.name == "paper"
    assert [c.name for c in std.criteria] == [
        "model", "coulomb", "payload", "sensor_period", "delay", "angle_noise", "speed_noise",
        "torque_noise", "torque_response", "perturbation"]
    assert std.n_points == sum(len(s.levels) for c in std.criteria for s in c.sweeps)
    model = std.criterion("model")
    m1 = [p for p in model.points if p.field == "arm.m1"]
    assert [p.value for p in m1] == pytest.approx([0.386 * f for f in (0.5, 0.75, 1.5, 2.0)])
    for p in model.points:  # each parameter alone: every other field is nominal
        others = [q for q in ("arm.m1", "arm.m2", "arm.L1", "arm.L2", "actuator.viscous",
                              "actuator.rotor_inertia") if q != p.field]
        for q in others:
            assert field_value(p.scenario, q) == field_value(tg.get_scenario("paper"), q)
    period = std.criterion("sensor_period").points
    assert all(isinstance(p.scenario.sensing.period_us, int) for p in period)
    quick = get_protocol("quick")
    assert quick.seeds == (0,) and quick.duration < std.duration
    assert quick.bounds == std.bounds


def test_the_hash_is_of_the_content_not_the_layout(tmp_path):
    text = (ROOT / "twolink_gym/robustness/protocols/quick.toml").read_text()
    f = tmp_path / "q.toml"
    f.write_text("# another comment\n\n" + text.replace(" = ", "   =   "))
    assert load_protocol(f).sha256 == get_protocol("quick").sha256
    f.write_text(text.replace("tv_rate = 600.0", "tv_rate = 601.0"))
    assert load_protocol(f).sha256 != get_protocol("quick").sha256


def test_a_sweep_with_fixed_fields_and_a_base_file_next_to_the_protocol(tmp_path):
    (tmp_path / "rig.toml").write_text('extends = "paper"\nname = "rig"\npayload = 0.1\n')
    f = tmp_path / "p.toml"
    f.write_text("""
format = "twolink-robustness-protocol/1"
name = "mine"
version = 3
base = "rig.toml"
duration = 1.0
seeds = [5, 7]
[bounds]
rms_error = 0.2
tv_rate = 100.0
[[criteria]]
name = "coulomb_unfiltered"
[[criteria.sweeps]]
field = "actuator.coulomb"
values = [0.0, 2.0]
set = {"sensing.filter_velocity" = false}
""")
    p = load_protocol(f)
    assert p.base.name == "rig" and p.base.payload == 0.1 and p.seeds == (5, 7)
    pts = p.criterion("coulomb_unfiltered").points
    assert [pt.scenario.actuator.coulomb for pt in pts] == [0.0, 2.0]
    assert all(pt.scenario.sensing.filter_velocity is False for pt in pts)
    assert all(pt.scenario.payload == 0.1 for pt in pts)


def test_the_effects_criteria_of_the_standard_protocol():
    std = get_protocol("standard")
    delay = std.criterion("delay").points
    assert [p.scenario.timing.delay_us for p in delay] == [250, 1250, 2500, 3750, 5000]
    speed = std.criterion("speed_noise")
    assert [s.fixed for s in speed.sweeps] == [{}, {"sensing.filter_velocity": False}]
    assert [p.scenario.sensing.filter_velocity for p in speed.points] == [True] * 4 + [False] * 2
    pulses = std.criterion("perturbation")
    sweep = pulses.sweeps[0]
    assert sweep.unit_scale and sweep.axis == "pulse size [N m]"
    pert = pulses.points[2].scenario.perturbation  # x20 of the set 1 N m pulses
    assert pert.times == (2.0, 4.0, 6.0, 8.0) and pert.sizes == (20.0,) * 4
    resp = std.criterion("torque_response").points
    assert {p.field for p in resp} == {"actuator.response_factor", "actuator.time_constant"}


def test_a_field_twice_in_a_criterion_needs_another_set():
    two = [{"field": "payload", "values": [0.5]},
           {"field": "payload", "values": [0.5], "set": {"actuator.coulomb": 0.0}}]
    ok = parse_protocol(_with(criteria=[{"name": "c", "sweeps": two}]), "p")
    assert [p.scenario.actuator.coulomb for p in ok.criteria[0].points] == [1.0, 0.0]
    with pytest.raises(InputError, match="sweeps a field twice with the same set"):
        parse_protocol(_with(criteria=[{"name": "c", "sweeps": [two[0], two[0]]}]), "p")


@pytest.mark.parametrize(("data", "words"), [
    (_with(format="other/1"), "format must be"),
    (_with(extra=1), "unknown key(s) ['extra']"),
    (_with(name="Big Name"), "name must be a name"),
    (_with(version=0), "version"),
    (_with(base="nowhere"), "base must be one of"),
    (_with(trajectory="zigzag"), "trajectory must be one of"),
    (_with(duration=0.0011), "whole number"),
    (_with(seeds=[]), "seeds must be a non-empty list"),
    (_with(seeds=[1, 1]), "must not repeat a seed"),
    (_with(seeds=[-1]), "seeds[0]"),
    (_with(bounds={"rms_error": 0.1}), "bounds.tv_rate"),
    (_with(bounds={"rms_error": -0.1, "tv_rate": 5.0}), "bounds.rms_error"),
    (_with(bounds={"rms_error": 0.1, "tv_rate": 5.0, "x": 1}), "unknown key(s) ['x']"),
    (_with(criteria=[]), "criteria must be a non-empty array"),
    (_with(criteria=[{"name": "a", "sweeps": [{"field": "payload", "values": [1.0]}]},
                     {"name": "a", "sweeps": [{"field": "payload", "values": [2.0]}]}]),
     "given twice"),
    (_with(criteria=[{"name": "a", "sweeps": []}]), "non-empty array of sweeps"),
    (_sweep(field="payload"), "exactly one of values"),
    (_sweep(field="payload", values=[1.0], scale=[2.0]), "exactly one of values"),
    (_sweep(field="payload", values=[]), "non-empty list of numbers"),
    (_sweep(field="payload", values=[1.0, 1.0]), "must not repeat a level"),
    (_sweep(field="payload", values=["a"]), "values[0]"),
    (_sweep(field="payload", scale=[-1.0]), "factors >= 0"),
    (_sweep(field="a.b.c", values=[1.0]), "'section.field'"),
    (_sweep(field="actuator.nothing", values=[1.0]), "nothing"),
    (_sweep(field="arm.lc1", scale=[2.0]), "only numbers can be scaled"),
    (_sweep(field="payload", values=[-1.0]), "payload"),
    (_sweep(field="sensing.period_us", values=[300]), "multiple of the plant step"),
    (_sweep(field="payload", values=[1.0], set={"payload": 2.0}), "must not set the swept"),
    (_sweep(field="payload", values=[1.0], colour="red"), "unknown key(s) ['colour']"),
])
def test_bad_protocols_are_refused_naming_the_entry(data, words):
    with pytest.raises(InputError) as err:
        parse_protocol(data, "p.toml")
    msg = str(err.value)
    assert msg.startswith("p.toml: ") and words in msg, msg
    assert "\n" not in msg


def test_a_level_the_scenario_refuses_names_its_criterion_and_sweep():
    with pytest.raises(InputError, match=r"criterion 'c' sweep 0: sensing.period_us = 300"):
        parse_protocol(_sweep(field="sensing.period_us", values=[300]), "p.toml")


def test_get_protocol_names_the_builtins_for_anything_else():
    with pytest.raises(InputError, match=r"--protocol must be one of \['standard', 'quick'\]"):
        get_protocol("nonesuch")
    with pytest.raises(InputError, match="--protocol"):
        get_protocol("missing_file.toml")


# --- scoring ---------------------------------------------------------------------------------


def _outcome(rms, tv, diverged=None):
    """Metrics (worlds, 2) with rms_error ``rms`` and tv_rate ``tv``; the others zero."""
    rms, tv = np.asarray(rms, float), np.asarray(tv, float)
    m = {k: np.zeros_like(rms) for k in METRIC_KEYS}
    m["rms_error"], m["tv_rate"] = rms, tv
    d = np.zeros(len(rms), bool) if diverged is None else np.asarray(diverged)
    return Outcome(metrics=m, diverged=d)


B = Bounds(rms_error=0.1, tv_rate=100.0)


def test_a_level_is_the_worse_joint_of_the_mean_over_the_worlds():
    # joint 2's mean rms is (0.05 + 0.13) / 2 = 0.09 <= 0.1 although world 1 alone is above
    lv = summarize(_outcome([[0.01, 0.05], [0.02, 0.13]], [[10, 20], [30, 40]]), B)
    assert lv.metrics["rms_error"].tolist() == pytest.approx([0.015, 0.09])
    assert lv.worst["rms_error"] == pytest.approx(0.09) and lv.worst["tv_rate"] == 30.0
    assert lv.passed and lv.diverged == 0
    assert not summarize(_outcome([[0.01, 0.05], [0.02, 0.16]], [[10, 20], [30, 40]]),
                         B).passed  # mean 0.105
    assert not summarize(_outcome([[0.01, 0.01]], [[10, 101]]), B).passed


def test_the_bounds_are_inclusive_and_a_lost_world_fails():
    assert passes(0.1, 100.0, 0, B)
    assert not passes(np.nextafter(0.1, 1), 100.0, 0, B)
    assert not passes(0.1, np.nextafter(100.0, 200), 0, B)
    assert not passes(0.0, 0.0, 1, B)
    lost = summarize(_outcome([[0.01, 0.01], [np.inf, np.inf]], [[1, 1], [np.inf, np.inf]],
                              diverged=[False, True]), B)
    assert lost.diverged == 1 and not lost.passed and lost.worst["rms_error"] == np.inf


def test_criterion_scores_are_fractions_and_overall_their_mean():
    proto = parse_protocol(_with(criteria=[
        {"name": "a", "sweeps": [{"field": "payload", "values": [0.1, 0.2, 0.3]},
                                 {"field": "actuator.coulomb", "values": [0.5]}]},
        {"name": "b", "sweeps": [{"field": "actuator.viscous", "scale": [0.0, 2.0]}]}]), "p")
    flags = {"a": [True, False, True, True], "b": [False, False]}
    levels = []
    for c in proto.criteria:
        for pt, ok in zip(c.points, flags[c.name], strict=True):
            levels.append(LevelResult(point=pt, metrics={}, worst={}, diverged=0, passed=ok))
    scores = criterion_scores(levels)
    assert scores == {"a": 0.75, "b": 0.0}


class _FieldPolicy:
    """A policy whose tracking error is the payload it was given and whose tv_rate is 10x the
    Coulomb friction: what the runner gives it is visible in its metrics."""

    kind = "test"
    source = "test"

    def __init__(self, name):
        self.name = name
        self.seen = []

    def run(self, scenario, seeds, duration, trajectory):
        self.seen.append((scenario.name, tuple(seeds), duration, trajectory))
        n = len(seeds)
        c = float(np.max(scenario.actuator.coulomb))
        return _outcome(np.full((n, 2), scenario.payload), np.full((n, 2), 10 * c))


def test_every_level_reaches_the_policy_and_is_scored():
    proto = parse_protocol(_with(seeds=[3, 4], criteria=[
        {"name": "payload", "sweeps": [{"field": "payload", "values": [0.05, 0.1, 0.5]}]},
        {"name": "coulomb", "sweeps": [{"field": "actuator.coulomb", "values": [5.0, 80.0]}]},
    ]), "p")
    pol = _FieldPolicy("field")
    calls = []
    res = run_robustness(proto, [pol], progress=lambda d, t, s: calls.append((d, t)))
    assert [s[1:] for s in pol.seen] == [((3, 4), 0.5, "sinusoid")] * 6
    assert pol.seen[0][0] == "paper" and "payload=0.5" in pol.seen[3][0]
    r = res.policies[0]
    assert [lv.worst["rms_error"] for lv in r.levels[:3]] == [0.05, 0.1, 0.5]
    assert r.scores == {"payload": pytest.approx(2 / 3), "coulomb": 0.5}
    assert r.overall == pytest.approx((2 / 3 + 0.5) / 2)
    assert r.nominal.worst["tv_rate"] == 10.0 and r.nominal.passed  # paper: 1 N m, no payload
    assert calls == [(i, 6) for i in range(1, 7)]


def _result(overall_and_rms):
    proto = parse_protocol(MINIMAL, "p")
    pols = []
    for name, (overall, rms) in overall_and_rms.items():
        nominal = LevelResult(point=None, metrics={}, worst={"rms_error": rms, "tv_rate": 1.0},
                              diverged=0, passed=True)
        pols.append(PolicyResult(name=name, kind="x", source="", nominal=nominal, levels=(),
                                 scores={"payload": overall}, overall=overall))
    return RobustnessResult(protocol=proto, policies=tuple(pols))


def test_ranking_by_overall_then_nominal_tracking_then_name():
    res = _result({"b": (0.5, 0.02), "a": (0.5, 0.02), "c": (1.0, 0.5), "d": (0.5, 0.01)})
    assert [p.name for p in res.ranked()] == ["c", "d", "a", "b"]


def test_policy_names_must_be_unique():
    with pytest.raises(InputError, match="unique"):
        run_robustness(get_protocol("quick"), [_FieldPolicy("x"), _FieldPolicy("x")])


def test_controller_policy_is_the_kernels_evaluate():
    scen = tg.get_scenario("paper").replace(payload=0.3)
    out = ControllerPolicy("ncsmc").run(scen, [0, 1], 1.0, "sinusoid")
    ref = tg.evaluate("ncsmc", scenario=scen, seeds=[0, 1], duration=1.0)
    for k in METRIC_KEYS:
        assert np.array_equal(out.metrics[k], ref.metrics[k][0])
    assert ControllerPolicy("pd").name == "PD + gravity (default gains)"
    with pytest.raises(InputError, match="controller must be one of"):
        ControllerPolicy("lqr")


def test_leaderboard_text_of_hand_made_results():
    res = _result({"good": (1.0, 0.01), "bad": (0.0, 0.2)})
    text = leaderboard(res)
    assert text.index("| 1 | good | 1.00 | 1.00 |") < text.index("| 2 | bad | 0.00 | 0.00 |")
    data = result_data(res)
    assert [p["name"] for p in data["policies"]] == ["good", "bad"]
