"""Worlds that draw the loop's delay and noise (Uncertainty's ``delay_max_us`` and
``*_noise_max``, docs/model.md "Drawing the loop's effects"): seeded, in range, uniform, the
other draws untouched, validated, and per arm in a batch."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from agents.config import load_config
from twolink_gym import layout as L
from twolink_gym.envs import REWARD_REFS
from twolink_gym.errors import InputError
from twolink_gym.scenarios import Scenario

ROOT = Path(__file__).resolve().parents[1]

LOOP = {"delay_max_us": 2500, "angle_noise_max": 0.004, "speed_noise_max": (0.2, 0.1),
        "torque_noise_max": 1.0}
U_FIELDS = {"mass_rel": 0.2, "length_rel": 0.05, "payload_max": 0.3, "friction_rel": 0.3,
            "disturbance_constant": 1.0, "disturbance_amplitude": 2.0}


def _loop(base="uncertain", **extra):
    s = tg.get_scenario(base)
    return s.replace(name="loop", uncertainty={**U_FIELDS, **LOOP, **extra})


def test_the_draw_is_seeded_and_differs_between_seeds():
    s = _loop()
    a, b, c = s.realize(7), s.realize(7), s.realize(8)
    assert a == b
    assert (a.timing.delay_us, a.sensing.angle_noise) != (c.timing.delay_us, c.sensing.angle_noise)
    assert a.uncertainty.is_zero and not s.uncertainty.is_zero


def test_the_other_draws_are_those_of_the_world_without_the_loop():
    """The loop's draws come last: adding them leaves every other part of a world as it was."""
    plain, loop = tg.get_scenario("uncertain"), _loop()
    for seed in range(5):
        p, q = plain.realize(seed), loop.realize(seed)
        assert (q.arm, q.payload, q.disturbance) == (p.arm, p.payload, p.disturbance)
        assert (q.actuator.viscous, q.actuator.coulomb) == (p.actuator.viscous, p.actuator.coulomb)
        assert p.timing.delay_us == 0 and p.sensing.angle_noise == 0.0
        assert p.actuator.torque_noise == 0.0


def test_the_delay_is_uniform_over_whole_plant_steps_and_the_levels_in_range():
    s = _loop()
    step = s.plant_step_us
    n = 1100
    worlds = [s.realize(seed) for seed in range(n)]
    delays = np.array([w.timing.delay_us for w in worlds])
    assert np.all(delays % step == 0)
    counts = np.bincount(delays // step, minlength=11)
    assert counts.size == 11                       # 0 .. 2500 us: 11 values, all drawn
    # each value 1/11 of the draws: binomial standard deviation sqrt(n p (1 - p)) = 9.5
    assert np.all(np.abs(counts - n / 11) < 5 * np.sqrt(n / 11 * (10 / 11)))
    for name, top in (("angle_noise", (0.004, 0.004)), ("speed_noise", (0.2, 0.1))):
        pairs = np.array([np.broadcast_to(np.asarray(getattr(w.sensing, name), float), 2)
                          for w in worlds])
        assert np.all(pairs >= 0) and np.all(pairs <= np.array(top))
        # U(0, top) per joint: mean top / 2 within 5 standard errors (top / sqrt(12 n))
        assert np.all(np.abs(pairs.mean(axis=0) - np.array(top) / 2)
                      < 5 * np.array(top) / np.sqrt(12 * n))


def test_a_drawn_noise_adds_to_the_scenario_s_own_as_independent_noise():
    own = tg.get_scenario("paper").replace(sensing={"angle_noise": 0.003},
                                           timing={"delay_us": 500})
    s = own.replace(uncertainty={"angle_noise_max": 0.004, "delay_max_us": 1000})
    bare = tg.get_scenario("paper").replace(uncertainty={"angle_noise_max": 0.004,
                                                         "delay_max_us": 1000})
    for seed in range(5):
        w, b = s.realize(seed), bare.realize(seed)
        assert w.timing.delay_us == 500 + b.timing.delay_us
        drawn = np.broadcast_to(np.asarray(b.sensing.angle_noise, float), 2)
        got = np.broadcast_to(np.asarray(w.sensing.angle_noise, float), 2)
        np.testing.assert_allclose(got, np.sqrt(0.003 ** 2 + drawn ** 2), rtol=1e-15)


@pytest.mark.parametrize(("changes", "message"), [
    ({"delay_max_us": 300}, "uncertainty.delay_max_us (300) must be a whole multiple"),
    ({"delay_max_us": -250}, "delay_max_us"),
    ({"angle_noise_max": -1e-3}, "angle_noise_max"),
    ({"speed_noise_max": float("nan")}, "speed_noise_max"),
    ({"torque_noise_max": (1.0, -1.0)}, "torque_noise_max"),
])
def test_bad_ranges_raise_input_error_naming_the_field(changes, message):
    with pytest.raises(InputError) as exc:
        tg.get_scenario("paper").replace(uncertainty=changes)
    assert message in str(exc.value)


def test_each_arm_of_a_batch_gets_its_own_draw_and_runs_as_its_world_alone():
    s = _loop()
    seeds = [3, 11, 12, 40]
    worlds = [s.realize(sd) for sd in seeds]
    assert len({w.timing.delay_us for w in worlds}) > 1
    sim = tg.BatchSimulator("ncsmc", s, n_arms=4, seeds=seeds, parallel=False)
    np.testing.assert_array_equal(sim.plant[:, L.P_DELAY],
                                  [w.timing.delay_us // w.plant_step_us for w in worlds])
    sim.reset()
    rec, _ = sim.step(400)
    for i, (w, sd) in enumerate(zip(worlds, seeds, strict=True)):
        one = tg.BatchSimulator("ncsmc", w, n_arms=1, seeds=sd, parallel=False)
        one.reset()
        r1, _ = one.step(400)
        np.testing.assert_array_equal(rec[i], r1[0])


def test_the_loop_training_config_is_uncertain_plus_the_loop_and_its_toml_the_same():
    """agents/configs/sac_residual_loop.toml trains on benchmarks/uncertain_loop.toml's worlds:
    `uncertain`'s draws, bit for bit, plus the delay and the noise, under `uncertain`'s reward
    references (the shipped agent's: a scenario of another name would take `paper`'s)."""
    cfg = load_config(path=ROOT / "agents" / "configs" / "sac_residual_loop.toml")
    assert cfg.env_kwargs["reward_refs"] == dataclasses.asdict(REWARD_REFS["uncertain"])
    trained = Scenario.from_dict(dict(cfg.env_kwargs["scenario"]))
    assert trained == tg.get_scenario(ROOT / "benchmarks" / "uncertain_loop.toml")
    plain = tg.get_scenario("uncertain")
    assert trained.uncertainty.delay_max_us == 2 * trained.timing.control_period_us
    for seed in range(3):
        w, p = trained.realize(seed), plain.realize(seed)
        assert (w.arm, w.payload, w.disturbance) == (p.arm, p.payload, p.disturbance)
