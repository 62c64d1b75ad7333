"""Checks of :mod:`twolink_gym.params`: the paper's numbers, gain sets, file input-output and
validation (paper section 5.3; docs/design.md §3 and §6)."""

from __future__ import annotations

import dataclasses
import json
import math
import sys

import numpy as np
import pytest

import twolink_gym as tg

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

# The gain sets, their fields, defaults, and which fields must be > 0 (the others >= 0).
GAIN_SETS = {
    tg.Gains: ({"k1": 580.0, "k2": 50.0, "Kr": 30.0, "mu1": 40.0, "mu2": 40.0},
               {"k1", "k2", "Kr"}),
    tg.SMCGains: ({"lam": 20.0, "K": 30.0}, {"lam", "K"}),
    tg.BoundaryLayerGains: ({"lam": 20.0, "K": 30.0, "phi": 0.5}, {"lam", "K", "phi"}),
    tg.SuperTwistingGains: ({"lam": 20.0, "alpha": 6.7, "beta": 22.0}, {"lam", "alpha", "beta"}),
    tg.PDGains: ({"Kp": 100.0, "Kd": 10.0}, {"Kp"}),
}
ALL_FIELDS = [(cls, name) for cls, (d, _) in GAIN_SETS.items() for name in d]
FIELD_IDS = [f"{cls.__name__}.{name}" for cls, name in ALL_FIELDS]


# --- ArmParams -----------------------------------------------------------------------------------


def test_arm_params_defaults_are_the_papers():
    p = tg.ArmParams()
    assert (p.L1, p.L2, p.m1, p.m2, p.g) == (0.320, 0.360, 0.386, 0.722, 9.81)
    assert p.coriolis == "lagrange" and p.coriolis_mode == 0
    assert tg.ArmParams(coriolis="appendix").coriolis_mode == 1
    assert [f.name for f in dataclasses.fields(p)][:5] == ["L1", "L2", "m1", "m2", "g"]
    assert tg.ArmParams(0.5, 0.4, 1.0, 2.0, 9.7) == tg.ArmParams(L1=0.5, L2=0.4, m1=1.0, m2=2.0,
                                                                 g=9.7)


def test_arm_params_frozen():
    p = tg.ArmParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.L1 = 1.0  # type: ignore[misc]
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.coriolis = "appendix"  # type: ignore[misc]
    assert p.L1 == 0.320


@pytest.mark.parametrize("field,value", [
    ("L1", 0.0), ("L1", -0.3), ("L2", 0.0), ("L2", -1.0), ("m1", 0.0), ("m1", -0.1),
    ("m2", 0.0), ("m2", -0.722), ("L1", math.nan), ("m2", math.nan), ("L2", math.inf),
    ("g", math.nan), ("g", -9.81), ("m1", "heavy"), ("L1", None),
])
def test_arm_params_validation(field, value):
    with pytest.raises(ValueError, match=field):
        tg.ArmParams(**{field: value})


def test_arm_params_coriolis_choice():
    with pytest.raises(ValueError, match="coriolis") as info:
        tg.ArmParams(coriolis="x")
    assert "lagrange" in str(info.value) and "appendix" in str(info.value)
    with pytest.raises(ValueError, match="coriolis"):
        tg.ArmParams(coriolis=1)


def test_arm_params_replace_validates():
    p = tg.ArmParams()
    q = p.replace(L1=0.5, coriolis="appendix")
    assert (q.L1, q.coriolis, q.L2) == (0.5, "appendix", 0.360)
    assert p.L1 == 0.320 and p.coriolis == "lagrange"
    for changes in ({"L1": -1.0}, {"m2": 0.0}, {"g": math.nan}, {"coriolis": "x"}):
        with pytest.raises(ValueError, match=next(iter(changes))):
            p.replace(**changes)


# --- Gains and the baseline gain sets -----------------------------------------------------------


@pytest.mark.parametrize("cls", list(GAIN_SETS), ids=lambda c: c.__name__)
def test_gain_defaults(cls):
    defaults, _ = GAIN_SETS[cls]
    g = cls()
    assert cls.names() == tuple(defaults)
    assert {n: getattr(g, n) for n in cls.names()} == defaults
    assert g.to_dict() == defaults
    np.testing.assert_array_equal(g.as_array(), np.array([[v, v] for v in defaults.values()]))


def test_gains_are_the_papers_and_frozen():
    g = tg.Gains()
    assert (g.k1, g.k2, g.Kr, g.mu1, g.mu2) == (580.0, 50.0, 30.0, 40.0, 40.0)
    assert tg.Gains(1, 2, 3, 4, 5) == tg.Gains(k1=1, k2=2, Kr=3, mu1=4, mu2=5)
    for cls in GAIN_SETS:
        inst = cls()
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(inst, cls.names()[0], 1.0)


def test_scalar_and_pair():
    g = tg.Gains(k1=(500, 600))
    k1 = g.per_joint("k1")
    assert k1.dtype == np.float64 and k1.shape == (2,) and list(k1) == [500.0, 600.0]
    assert list(g.per_joint("k2")) == [50.0, 50.0]
    k1[0] = -1.0  # a copy: the gain set is unchanged
    assert list(g.per_joint("k1")) == [500.0, 600.0]
    arr = g.as_array()
    assert arr.shape == (5, 2) and arr.dtype == np.float64
    np.testing.assert_array_equal(arr, [[500, 600], [50, 50], [30, 30], [40, 40], [40, 40]])
    # a numpy pair and a list are pairs too; a scalar stays a scalar
    assert tg.Gains(k1=np.array([1.0, 2.0])) == tg.Gains(k1=[1.0, 2.0]) == tg.Gains(k1=(1, 2))
    assert tg.Gains(k1=7).k1 == 7.0 and isinstance(tg.Gains(k1=7).k1, float)
    assert g.to_dict()["k1"] == [500.0, 600.0] and g.to_dict()["k2"] == 50.0
    for cls, (defaults, _) in GAIN_SETS.items():
        pairs = {n: (float(i + 1), float(i + 11)) for i, n in enumerate(defaults)}
        np.testing.assert_array_equal(cls(**pairs).as_array(), list(pairs.values()))


def test_replace_validates():
    g = tg.Gains(k1=(500, 600))
    h = g.replace(Kr=12.0)
    assert h.Kr == 12.0 and h.k1 == (500.0, 600.0) and g.Kr == 30.0
    with pytest.raises(ValueError, match="Kr"):
        g.replace(Kr=0.0)
    with pytest.raises(ValueError, match="lam"):
        tg.SMCGains().replace(lam=-1.0)


# --- save / load --------------------------------------------------------------------------------


@pytest.mark.parametrize("suffix", [".json", ".toml"])
@pytest.mark.parametrize("cls", list(GAIN_SETS), ids=lambda c: c.__name__)
def test_save_load_round_trip(tmp_path, suffix, cls):
    defaults, _ = GAIN_SETS[cls]
    names = list(defaults)
    mixed = {n: ((1.5 + i, 2.25 + i) if i % 2 == 0 else 3.0 + i) for i, n in enumerate(names)}
    for gains in (cls(), cls(**mixed), cls(**{n: (4.0, 4.0) for n in names})):
        path = tmp_path / f"gains{suffix}"
        gains.save(path)
        text = path.read_text()
        data = tomllib.loads(text) if suffix == ".toml" else json.loads(text)
        assert data == gains.to_dict()  # really the format the name says
        back = cls.load(path)
        assert back == gains and type(back) is cls
        for n in names:  # scalars stay scalars, pairs stay pairs
            assert isinstance(getattr(back, n), type(getattr(gains, n)))
        back = cls.load(str(path))  # a str path works too
        assert back == gains


@pytest.mark.parametrize("suffix,text", [
    (".json", '{"k1": 500.0, "kappa": 3.0}'),
    (".toml", "k1 = 500.0\nkappa = 3.0\n"),
])
def test_load_unknown_key(tmp_path, suffix, text):
    path = tmp_path / f"g{suffix}"
    path.write_text(text)
    with pytest.raises(ValueError, match="kappa"):
        tg.Gains.load(path)
    path.write_text(text.replace("kappa", "K"))
    with pytest.raises(ValueError, match="'K'"):
        tg.Gains.load(path)  # K belongs to SMCGains, not to Gains


@pytest.mark.parametrize("text", ["[580, 50, 30, 40, 40]", "580", '"k1"', "null"])
def test_load_not_a_table(tmp_path, text):
    path = tmp_path / "g.json"
    path.write_text(text)
    with pytest.raises(ValueError, match="table"):
        tg.Gains.load(path)


@pytest.mark.parametrize("suffix,text,field", [
    (".json", '{"k1": [1.0, 2.0, 3.0]}', "k1"),
    (".json", '{"k2": -5}', "k2"),
    (".json", '{"Kr": "30"}', "Kr"),
    (".json", '{"mu1": null}', "mu1"),
    (".toml", "mu2 = -1.0\n", "mu2"),
    (".toml", "[k1]\na = 1\n", "k1"),
    (".toml", "k1 = nan\n", "k1"),
])
def test_load_validates_values(tmp_path, suffix, text, field):
    path = tmp_path / f"g{suffix}"
    path.write_text(text)
    with pytest.raises(ValueError, match=field):
        tg.Gains.load(path)


def test_load_partial_file_keeps_defaults(tmp_path):
    path = tmp_path / "g.toml"
    path.write_text("k1 = [500, 600]\nmu2 = 0\n")
    assert tg.Gains.load(path) == tg.Gains(k1=(500, 600), mu2=0.0)


# --- validation of every gain field ----------------------------------------------------------


@pytest.mark.parametrize("cls,name", ALL_FIELDS, ids=FIELD_IDS)
def test_gain_field_validation(cls, name):
    _, strict = GAIN_SETS[cls]
    bad = [math.nan, math.inf, -math.inf, -1.0, -1e-12, (1.0, math.nan), (math.inf, 1.0),
           (1.0, -2.0), "1.0", "abc", None, {"a": 1.0}]
    if name in strict:
        bad += [0.0, (0.0, 1.0), (1.0, 0)]
    for value in bad:
        with pytest.raises(ValueError, match=name):
            cls(**{name: value})
    if name not in strict:  # zero is allowed (mu = 0 turns NCSMC into NSMC; Kd = 0 is P + G)
        assert getattr(cls(**{name: 0.0}), name) == 0.0
        assert getattr(cls(**{name: (0.0, 1.0)}), name) == (0.0, 1.0)
    assert getattr(cls(**{name: 1e-9}), name) == 1e-9


@pytest.mark.parametrize("cls,name", ALL_FIELDS, ids=FIELD_IDS)
def test_gain_pair_shape(cls, name):
    for value in ((1.0, 2.0, 3.0), [1.0], (), [[1.0, 2.0]], np.ones((2, 2)), np.array(5.0)):
        with pytest.raises(ValueError, match="shape"):
            cls(**{name: value})


def test_paper_named_validation_cases():
    """The cases docs/design.md §6 lists, on the paper's gain set."""
    for field, value in (("k1", 0.0), ("k1", -580.0), ("k2", 0.0), ("k2", -50.0),
                         ("Kr", 0.0), ("Kr", -30.0), ("mu1", -40.0), ("mu2", -0.5),
                         ("k1", math.nan), ("k2", math.inf), ("Kr", "30")):
        with pytest.raises(ValueError, match=field):
            tg.Gains(**{field: value})
    assert tg.Gains(mu1=0.0, mu2=0.0).mu1 == 0.0
    with pytest.raises(ValueError, match="shape"):
        tg.Gains(k1=(580.0, 580.0, 580.0))


def test_strings_inside_a_pair_are_rejected(tmp_path):
    """A string is not a gain, alone or inside a pair (a scalar string is already rejected).
    Today ``check_per_joint`` passes each element to ``check_real``, which calls ``float()`` and
    so accepts numeric strings: ``Gains(k1=("1", "2"))`` is silently ``(1.0, 2.0)``, and so is a
    JSON file holding ``{"k1": ["1", "2"]}``."""
    accepted = []
    for cls, name in ALL_FIELDS:
        for value in (("1", "2"), ["500", 600.0], (3.0, "4.5")):
            try:
                cls(**{name: value})
            except ValueError as exc:
                assert name in str(exc)
            else:
                accepted.append(f"{cls.__name__}({name}={value!r})")
    path = tmp_path / "g.json"
    path.write_text('{"k1": ["1", "2"]}')
    try:
        tg.Gains.load(path)
    except ValueError:
        pass
    else:
        accepted.append("Gains.load({'k1': ['1', '2']})")
    assert not accepted, f"{len(accepted)} string gains accepted, e.g. {accepted[:3]}"
