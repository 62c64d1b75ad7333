"""The Fourier-series excitation: its kernel terms, the design, and the reference tables.

``FourierSeries`` (twolink_gym/trajectories.py, docs/design.md §4) is compiled like the other
references; ``twolink_gym.identify.design`` chooses its coefficients for identifying a rig and
writes it as a table that ``make_trajectory``/``simulate``/``twolink simulate`` read back.
"""

from __future__ import annotations

import json
import math

import numba
import numpy as np
import pytest
import tomli_w
import tomllib

import twolink_gym.trajectories as tr
from twolink_gym.cli import main
from twolink_gym.envs.config import trajectory_option
from twolink_gym.identify.design import (
    Q1_CENTER,
    Q1_HALF_RANGE,
    Q2_HALF_RANGE,
    design_excitation,
    regressor_condition,
    write_design,
)
from twolink_gym.riglog import read_log
from twolink_gym.rollout import simulate
from twolink_gym.scenarios import get_scenario
from twolink_gym.trajectories import (
    FourierSeries,
    load_fourier_table,
    make_trajectory,
    traj_terms,
    trajectory_from_dict,
)

SERIES = FourierSeries(period=7.0, offset=(1.4, -0.2), a1=(0.3, -0.1, 0.05),
                       b1=(0.2, 0.0, -0.07), a2=(-0.25, 0.12, 0.0), b2=(0.1, 0.3, 0.04))


def _by_hand(f: FourierSeries, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    q, dq, ddq = (np.zeros(t.shape + (2,)) for _ in range(3))
    q[..., 0], q[..., 1] = f.offset  # type: ignore[misc]  # a pair
    for j, (a, b) in enumerate(((f.a1, f.b1), (f.a2, f.b2))):
        for k in range(1, 4):
            w = k * 2 * np.pi / f.period
            s, c = np.sin(w * t), np.cos(w * t)
            q[..., j] += a[k - 1] * s + b[k - 1] * c
            dq[..., j] += w * (a[k - 1] * c - b[k - 1] * s)
            ddq[..., j] -= w * w * (a[k - 1] * s + b[k - 1] * c)
    return q, dq, ddq


def test_packing_and_formula() -> None:
    p = SERIES.params()
    assert p.shape == (16,) and p[15] == 0.0
    assert p[0] == 2 * np.pi / 7.0 and p[1] == 1.4 and p[8] == -0.2
    np.testing.assert_array_equal(p[2:8], [0.3, 0.2, -0.1, 0.0, 0.05, -0.07])
    np.testing.assert_array_equal(p[9:15], [-0.25, 0.1, 0.12, 0.3, 0.0, 0.04])
    t = np.linspace(-3.0, 20.0, 401)
    for got, ref in zip(SERIES.evaluate(t), _by_hand(SERIES, t), strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-13, atol=1e-13)
    assert tr.KIND_FOURIER == 4 and tr.TRAJECTORIES["fourier"] is FourierSeries


def test_compiled_equals_pure_python() -> None:
    compiled = numba.njit(traj_terms)
    rng = np.random.default_rng(5)
    for _ in range(20):
        f = FourierSeries(period=rng.uniform(0.5, 40), offset=tuple(rng.uniform(-3, 3, 2)),
                          a1=tuple(rng.normal(size=3)), b1=tuple(rng.normal(size=3)),
                          a2=tuple(rng.normal(size=3)), b2=tuple(rng.normal(size=3)))
        p = f.params()
        for t in rng.uniform(-1.0, 50.0, 10):
            ref = traj_terms(tr.KIND_FOURIER, p, float(t))
            np.testing.assert_allclose(compiled(tr.KIND_FOURIER, p, float(t)), ref,
                                       rtol=1e-12, atol=1e-12)
            np.testing.assert_array_equal(tr.traj_terms_jit(tr.KIND_FOURIER, p, float(t)),
                                          f.evaluate(float(t))[0].tolist()
                                          + f.evaluate(float(t))[1].tolist()
                                          + f.evaluate(float(t))[2].tolist())


def test_evaluate_matches_finite_differences() -> None:
    t = np.linspace(0.0, 14.0, 57)
    h = 1e-5
    q, dq, ddq = SERIES.evaluate(t)
    qp, dqp, _ = SERIES.evaluate(t + h)
    qm, dqm, _ = SERIES.evaluate(t - h)
    np.testing.assert_allclose((qp - qm) / (2 * h), dq, atol=1e-8)
    np.testing.assert_allclose((dqp - dqm) / (2 * h), ddq, atol=1e-8)
    np.testing.assert_allclose((qp - 2 * q + qm) / h**2, ddq, atol=2e-4)
    # periodic, with mean offset
    np.testing.assert_allclose(SERIES.evaluate(t + 7.0)[0], q, atol=1e-12)
    np.testing.assert_allclose(SERIES.evaluate(np.arange(700) * 0.01)[0].mean(0),
                               SERIES.offset, atol=1e-12)


def test_dict_toml_json_round_trip_and_make() -> None:
    d = SERIES.to_dict()
    assert d["kind"] == "fourier" and d["a1"] == [0.3, -0.1, 0.05]
    assert trajectory_from_dict(d) == SERIES
    assert trajectory_from_dict(tomllib.loads(tomli_w.dumps(d))) == SERIES
    assert trajectory_from_dict(json.loads(json.dumps(d))) == SERIES
    assert make_trajectory("fourier") == FourierSeries()
    assert make_trajectory("fourier", period=3.0).period == 3.0
    assert SERIES.replace(a2=[0.0, 0.0, 0.0]).a2 == (0.0, 0.0, 0.0)


@pytest.mark.parametrize("kwargs,needle", [
    ({"period": 0.0}, "period"), ({"period": math.inf}, "period"),
    ({"a1": (0.1, 0.2)}, "a1 must be a list of 3"), ({"b2": 0.3}, "b2 must be a list of 3"),
    ({"a2": (0.1, math.nan, 0.0)}, r"a2\[1\]"), ({"b1": ("x", 0, 0)}, r"b1\[0\]"),
    ({"offset": (1.0, 2.0, 3.0)}, "offset"), ({"harmonics": 4}, "allowed"),
])
def test_bad_fields(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        make_trajectory("fourier", **kwargs)


# --- the design ------------------------------------------------------------------------------


def test_design_is_seeded_within_bounds_and_well_conditioned() -> None:
    f = design_excitation(30.0, seed=3)
    assert f == design_excitation(30.0, seed=3)
    assert f != design_excitation(30.0, seed=4)
    assert f.period == 10.0 and f.offset == (Q1_CENTER, 0.0)  # DEFAULT_PERIOD, 3 repeats
    assert design_excitation(30.0, seed=3, period=30.0).period == 30.0
    t = np.linspace(0.0, 30.0, 60001)
    q, dq, _ = f.evaluate(t)
    assert np.all(np.abs(q[:, 0] - Q1_CENTER) <= Q1_HALF_RANGE)
    assert np.all(np.abs(q[:, 1]) <= Q2_HALF_RANGE)
    # each joint uses its range (a larger motion excites more)
    assert np.ptp(q[:, 0]) > Q1_HALF_RANGE and np.ptp(q[:, 1]) > Q2_HALF_RANGE
    cond = regressor_condition(f)
    assert 1.0 <= cond < 10.0
    assert cond < regressor_condition(FourierSeries(period=10.0))
    # a short design is limited by the speed, half the scenario's limit by default
    vmax = 0.5 * get_scenario("paper").limits.max_speed
    short = design_excitation(2.0)
    _, dq, _ = short.evaluate(np.linspace(0.0, 2.0, 40001))
    assert np.abs(dq).max() <= vmax and np.abs(dq).max() > 0.9 * vmax
    slow = design_excitation(2.0, max_speed=1.0)
    assert np.abs(slow.evaluate(np.linspace(0.0, 2.0, 40001))[1]).max() <= 1.0


@pytest.mark.parametrize("kwargs,needle", [
    ({"duration": 0.0}, "duration"), ({"duration": math.nan}, "duration"),
    ({"duration": 5.0, "period": 6.0}, "period"),
    ({"seed": -1}, "seed"), ({"seed": 1.5}, "seed"), ({"max_speed": 0.0}, "max_speed"),
    ({"max_speed": 100.0}, "max_speed"), ({"scenario": "moon"}, "moon"),
])
def test_design_bad_arguments(kwargs: dict, needle: str) -> None:
    with pytest.raises(ValueError, match=needle):
        design_excitation(**kwargs)


# --- the tables ------------------------------------------------------------------------------


def test_table_round_trip_and_simulate(tmp_path) -> None:
    f = design_excitation(3.0, seed=1)
    path = write_design(tmp_path / "exc.csv", f, 3.0)
    lines = path.read_text().splitlines()
    assert lines[0].startswith("# twolink-fourier: {")
    assert lines[1] == "t,q1_des,q2_des,dq1_des,dq2_des,ddq1_des,ddq2_des"
    assert len(lines) == 2 + 2400
    assert load_fourier_table(path) == f
    assert make_trajectory(str(path)) == f and make_trajectory(path) == f
    table = np.loadtxt(path, delimiter=",", skiprows=2)
    q, dq, ddq = f.evaluate(table[:, 0])
    np.testing.assert_array_equal(table[:, 1:], np.hstack([q, dq, ddq]))
    np.testing.assert_array_equal(table[:, 0], np.arange(2400) * 1.25e-3)
    r = simulate("ncsmc", duration=3.0, trajectory=str(path))
    assert not r.diverged and r.trajectory == f
    np.testing.assert_array_equal(r.q_des, f.evaluate(r.t)[0])


def test_tables_refused(tmp_path) -> None:
    good = write_design(tmp_path / "good.csv", SERIES, 2.0)
    lines = good.read_text().splitlines()
    plain = tmp_path / "plain.csv"
    plain.write_text("\n".join(lines[1:]) + "\n")
    with pytest.raises(ValueError, match="only tables written by twolink identify --design "
                                         r"\(Fourier series\).*analytic derivatives"):
        make_trajectory(str(plain))
    edited = tmp_path / "edited.csv"
    cells = lines[10].split(",")
    cells[1] = repr(float(cells[1]) + 1e-6)
    edited.write_text("\n".join(lines[:10] + [",".join(cells)] + lines[11:]) + "\n")
    with pytest.raises(ValueError, match="data row 9, column 'q1_des'.*edited"):
        load_fourier_table(edited)
    other = tmp_path / "other.csv"
    other.write_text(f"# twolink-fourier: {json.dumps(tr.Sinusoid().to_dict())}\n"
                     + "\n".join(lines[1:]) + "\n")
    with pytest.raises(ValueError, match="kind 'fourier'"):
        load_fourier_table(other)
    with pytest.raises(ValueError, match="no such file"):
        make_trajectory(str(tmp_path / "missing.csv"))
    with pytest.raises(ValueError, match="not allowed"):
        make_trajectory(str(good), period=2.0)


def test_env_option_takes_a_table(tmp_path) -> None:
    path = write_design(tmp_path / "exc.csv", SERIES, 2.0)
    assert trajectory_option("trajectory", str(path)) == SERIES
    with pytest.raises(ValueError, match="trajectory: .*no such file"):
        trajectory_option("trajectory", str(tmp_path / "none.csv"))


def test_cli_simulate_runs_a_table_and_logs_it(tmp_path, capsys) -> None:
    path = write_design(tmp_path / "exc.csv", design_excitation(2.5), 2.5)
    log = tmp_path / "run.csv"
    assert main(["simulate", "ncsmc", "--trajectory", str(path), "--duration", "2.5",
                 "--log", str(log)]) == 0
    got = read_log(log)
    assert len(got) == 2000 and got.q_des is not None
    np.testing.assert_array_equal(got.q_des, load_fourier_table(path).evaluate(got.t)[0])
    capsys.readouterr()
    plain = tmp_path / "plain.csv"
    plain.write_text("t,q1_des\n0,1\n")
    assert main(["simulate", "ncsmc", "--trajectory", str(plain), "--duration", "0.3"]) == 2
    assert "--trajectory" in capsys.readouterr().err
    assert main(["simulate", "ncsmc", "--trajectory", "spiral", "--duration", "0.3"]) == 2
    assert "--trajectory must be one of" in capsys.readouterr().err
