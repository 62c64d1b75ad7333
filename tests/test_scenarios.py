"""Scenario.loads (TOML text in memory) against Scenario.load (a file), get_scenario's
names in messages, and the optional [model] section: the arm the controllers assume."""

from __future__ import annotations

import re

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym.errors import InputError

GOOD = [
    'extends = "paper"\nname = "light"\npayload = 0.2\n\n[actuator]\ntorque_limit = 25.0\n',
    'name = "bare"\n',
    'extends = "ideal"\n[limits]\nmax_speed = inf\n',
]

BAD = [  # (text, what the message must name)
    ('extends = "paper"\n[bogus_section]\nx = 1\n', "bogus_section"),
    ('extends = "paper"\n[actuator]\nbogus_field = 1.0\n', "bogus_field"),
    ('extends = "nowhere"\n', "extends"),
    ('[actuator]\ntorque_limit = -1.0\n', "torque_limit"),
    ('payload = nan\n', "payload"),
    ('[limits]\nmax_error = 0.0\n', "max_error"),
    ('name = = 1\n', "not valid TOML"),
]


@pytest.mark.parametrize("text", GOOD)
def test_loads_reads_what_load_reads_from_a_file(text, tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(text, encoding="utf-8")
    assert tg.Scenario.loads(text) == tg.Scenario.load(path)


def test_loads_round_trips_a_saved_scenario(tmp_path):
    world = tg.get_scenario("uncertain").realize(3)
    path = tmp_path / "w.toml"
    world.save(path)
    assert tg.Scenario.loads(path.read_text(encoding="utf-8")) == world


@pytest.mark.parametrize("text, needle", BAD)
def test_loads_refuses_what_load_refuses(text, needle, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(ValueError, match=needle):
        tg.Scenario.load(path)
    with pytest.raises(InputError, match=needle) as info:
        tg.Scenario.loads(text, name="--scenario")
    assert str(info.value).startswith("--scenario: ")


def test_loads_refuses_what_is_not_text():
    with pytest.raises(InputError, match="scenario must be TOML text"):
        tg.Scenario.loads(b'name = "x"\n')  # type: ignore[arg-type]  # the bad input


def test_get_scenario_names_the_argument(tmp_path):
    with pytest.raises(InputError, match=r"^--scenario must be one of \['ideal'"):
        tg.get_scenario("nowhere", name="--scenario")
    with pytest.raises(ValueError, match=r"^--scenario: no such file"):
        tg.get_scenario(tmp_path / "missing.toml", name="--scenario")
    path = tmp_path / "s.toml"
    path.write_text(GOOD[0], encoding="utf-8")
    assert tg.get_scenario(path) == tg.get_scenario(str(path)) == tg.Scenario.load(path)


# --- [model]: the arm the controllers assume ---------------------------------------------------

MODEL_TOML = """extends = "paper"
[arm]
m2 = 1.1
[model]
m2 = 0.9
lc2 = 0.3
I2 = 0.004
"""


def test_model_section_is_read_written_and_kept_by_realize(tmp_path):
    scen = tg.Scenario.loads(MODEL_TOML)
    assert scen.model == tg.ArmParams(m2=0.9, lc2=0.3, I2=0.004)  # from the paper's nominal arm
    assert scen.controller_model is scen.model and scen.arm.m2 == 1.1
    assert tg.get_scenario("paper").model is None
    assert tg.get_scenario("paper").controller_model == tg.ArmParams()
    path = tmp_path / "s.toml"
    scen.save(path)
    assert tg.Scenario.load(path) == scen
    world = scen.replace(uncertainty={"mass_rel": 0.2}).realize(4)
    assert world.model == scen.model and world.arm != scen.arm  # the plant varies, not the model
    assert scen.replace(model={"m1": 0.5}).model == scen.model.replace(m1=0.5)
    assert scen.replace(model=None).controller_model == tg.ArmParams()


@pytest.mark.parametrize("text, words", [
    ('[model]\nm9 = 1.0', "unknown field(s) ['m9'] in [model]"),
    ('[model]\nm2 = -1.0', "[model] m2 must be"),
    ('[model]\nlc2 = "a"', "[model]"),
])
def test_bad_model_section_is_refused_with_its_name(text, words):
    with pytest.raises(ValueError, match=re.escape(words)):
        tg.Scenario.loads(text)
    with pytest.raises(ValueError, match="model must be an ArmParams or None"):
        tg.Scenario(model={"m2": 1.0})


@pytest.mark.parametrize("name", ["ncsmc", "pd"])
def test_controllers_assume_the_scenario_model_unless_given_their_own(name):
    """A named controller in a scenario with ``[model]`` runs exactly as the same controller
    given that model explicitly, and not as the one assuming the paper's arm; a controller's
    own model wins over the scenario's. Both law families with model terms are checked:
    NCSMC's M U + c + G and PD + gravity's G."""
    scen = tg.Scenario.loads(MODEL_TOML)
    bare = scen.replace(model=None)
    run = tg.simulate(name, scenario=scen, duration=1.0)
    explicit = tg.simulate(name, scenario=bare, duration=1.0, model=scen.model)
    paper = tg.simulate(name, scenario=bare, duration=1.0)
    own = tg.simulate(name, scenario=scen, duration=1.0, model=tg.ArmParams())
    np.testing.assert_array_equal(run.tau, explicit.tau)
    np.testing.assert_array_equal(own.tau, paper.tau)
    assert not np.array_equal(run.tau, paper.tau)


def test_set_world_takes_the_new_world_s_model():
    scen = tg.Scenario.loads(MODEL_TOML)
    sim = tg.BatchSimulator(["ncsmc", "ncsmc"], "paper")
    before = sim.model.copy()
    sim.set_world([1], scenarios=scen)
    np.testing.assert_array_equal(sim.model[0], before[0])
    np.testing.assert_array_equal(sim.model[1], tg.make_controller("ncsmc").model_params(
        scen.model))
    assert not np.array_equal(sim.model[1], before[1])
