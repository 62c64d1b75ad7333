"""Scenario.loads (TOML text in memory) against Scenario.load (a file), and get_scenario's
names in messages."""

from __future__ import annotations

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
