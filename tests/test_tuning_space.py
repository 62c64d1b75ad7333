"""Search spaces as data: the built-ins load, map trials to gains and back; bad spaces say why."""

from __future__ import annotations

import pytest

from tuning.space import BUILTIN_SPACES, builtin_space, load_space
from twolink_gym import CONTROLLERS, Gains


@pytest.mark.parametrize("name", BUILTIN_SPACES)
def test_builtin_spaces_hold_the_default_gains(name):
    space = builtin_space(name)
    gtype = CONTROLLERS[name].gains_type
    assert space.controller == name and space.gains_type is gtype
    dists = space.distributions()
    assert dists and all(d.log and 0 < d.low < d.high for d in dists.values())
    # the controller's defaults (the paper's for NSMC/NCSMC) lie in the space, and map back
    params = space.params(gtype())
    assert params is not None and set(params) == set(dists)
    assert space.gains(params) == gtype()


def test_per_joint_and_fixed_entries():
    space = load_space({"controller": "ncsmc", "per_joint": True, "gains": {
        "k1": {"low": 10.0, "high": 1000.0},
        "Kr": {"low": 0.5, "high": 50.0, "log": False, "per_joint": False},
        "mu1": {"value": 12.5}}})
    assert list(space.distributions()) == ["k1_1", "k1_2", "Kr"]
    assert not space.distributions()["Kr"].log
    g = space.gains({"k1_1": 100.0, "k1_2": 200.0, "Kr": 3.0})
    assert g == Gains(k1=(100.0, 200.0), Kr=3.0, mu1=12.5)  # k2, mu2: the paper's defaults
    assert space.params(g) == {"k1_1": 100.0, "k1_2": 200.0, "Kr": 3.0}
    assert space.params(Gains(k1=(100.0, 2000.0), mu1=12.5)) is None  # k1_2 out of range
    assert space.params(Gains()) is None  # mu1 = 40 is not the fixed 12.5


def test_space_round_trips_through_its_dict_and_a_file(tmp_path):
    space = builtin_space("sta")
    assert load_space(space.to_dict()).to_dict() == space.to_dict()
    f = tmp_path / "pd.toml"
    f.write_text('controller = "pd"\n[gains]\nKp = { low = 5.0, high = 50.0 }\n')
    s = load_space(f)
    assert s.controller == "pd" and list(s.distributions()) == ["Kp"]
    assert s.gains({"Kp": 7.0}).Kd == 10.0  # not searched: the default


BAD = [
    ({"gains": {"k1": {"low": 100.0, "high": 100.0}}}, r"gains\.k1: low \(100\) must be < high"),
    ({"gains": {"k1": {"low": 200.0, "high": 100.0}}}, r"gains\.k1: low \(200\) must be < high"),
    ({"gains": {"Kr": {"low": 0.0, "high": 10.0}}}, r"gains\.Kr: a log-uniform range needs low"),
    ({"gains": {"mu1": {"low": -1.0, "high": 10.0}}}, r"gains\.mu1: a log-uniform"),
    ({"gains": {"mu1": {"low": -1.0, "high": 10.0, "log": False}}},
     r"gains\.mu1\.low = -1 is outside the gain's domain"),
    ({"gains": {"k1": {"low": 0.0, "high": 10.0, "log": False}}},
     r"gains\.k1\.low = 0 is outside the gain's domain"),
    ({"gains": {"lam": {"low": 1.0, "high": 10.0}}}, r"gains\.lam: unknown gain name 'lam'"),
    ({"gains": {"k1": {"low": 1.0, "high": 10.0, "step": 2}}}, r"gains\.k1: unknown key"),
    ({"gains": {"k1": {"low": "1", "high": 10.0}}}, r"gains\.k1\.low must be a number"),
    ({"gains": {"k1": {"low": 1.0, "high": float("nan")}}}, r"gains\.k1\.high must be finite"),
    ({"gains": {"k1": {"high": 10.0}}}, r"gains\.k1: 'low' is missing"),
    ({"gains": {"k1": {"value": 5.0, "low": 1.0}}}, r"gains\.k1: a fixed gain takes 'value'"),
    ({"gains": {"k1": 5.0}}, r"gains\.k1 must be a table"),
    ({"gains": {"k1": {"low": 1.0, "high": 10.0, "log": "yes"}}}, r"gains\.k1\.log must be"),
    ({"gains": {}}, r"\[gains\] must be a non-empty table"),
    ({"gains": {"k1": {"low": 1.0, "high": 10.0}}, "bounds": 1}, r"unknown key\(s\) \['bounds'\]"),
]


@pytest.mark.parametrize(("patch", "message"), BAD)
def test_bad_spaces_raise_naming_the_entry(patch, message):
    with pytest.raises(ValueError, match=message):
        load_space({"controller": "ncsmc", **patch})


def test_bad_controller_and_files(tmp_path):
    with pytest.raises(ValueError, match="controller must be one of"):
        load_space({"controller": "passive", "gains": {"k1": {"low": 1.0, "high": 2.0}}})
    with pytest.raises(ValueError, match="'controller' is missing"):
        load_space({"gains": {"k1": {"low": 1.0, "high": 2.0}}})
    with pytest.raises(ValueError, match="the space is for controller 'ncsmc'"):
        load_space({"controller": "ncsmc", "gains": {"k1": {"low": 1.0, "high": 2.0}}},
                   controller="pd")
    with pytest.raises(ValueError, match="no such file"):
        load_space(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("controller = ncsmc\n")
    with pytest.raises(ValueError, match="not valid TOML"):
        load_space(bad)
    with pytest.raises(ValueError, match="built-in search space"):
        builtin_space("passive")
