"""The public rollout API (docs/design.md §6): ``simulate``, ``evaluate``, Python controllers
and scenarios as data (TOML in and out, ``extends``, seeds, timing checks)."""

from __future__ import annotations

import fnmatch
import math
import sys
from importlib import resources
from pathlib import Path

import numpy as np
import pytest

import twolink_gym as tg
from twolink_gym import dynamics

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ARRAYS = ("q", "dq", "q_des", "dq_des", "tau", "q_meas", "dq_meas", "sliding")


# --- simulate ------------------------------------------------------------------------------


@pytest.mark.parametrize("scenario", ["ideal", "paper"])
@pytest.mark.parametrize("controller", sorted(tg.CONTROLLERS))
def test_every_controller_runs(controller, scenario):
    run = tg.simulate(controller, scenario=scenario, duration=1.0)
    assert run.diverged is False and run.diverged_at is None
    assert run.t.shape == (800,)
    np.testing.assert_allclose(run.t, np.arange(800) * 1.25e-3, rtol=0, atol=1e-15)
    for name in ARRAYS:
        arr = getattr(run, name)
        assert arr.shape == (800, 2), name
        assert np.all(np.isfinite(arr)), name
    for key in tg.METRIC_KEYS:
        m = run.metrics[key]
        assert isinstance(m, np.ndarray) and m.shape == (2,), key
        assert np.all(np.isfinite(m)), key
    assert run.metrics["diverged"] is False
    assert run.scenario.name == scenario
    if controller == "passive":
        assert np.all(run.tau == 0.0)
    lo, hi = np.divide(MAX_ERROR_1S[scenario][controller], 1.5), \
        np.multiply(MAX_ERROR_1S[scenario][controller], 1.5)
    err = run.metrics["max_error"]
    assert np.all((lo <= err) & (err <= hi)), (controller, scenario, err)


# max_error [rad] per joint over the first second, default sinusoid, default gains, as measured
# (`tg.simulate(c, scenario=s, duration=1.0).metrics["max_error"]`, 3 digits). Rollouts are
# deterministic, so the factor-1.5 band above only leaves room for deliberate model changes.
# It is far narrower than what it must tell apart: each controller's error differs between
# `ideal` and `paper` by 6.7x (PD) to 1e5x (STA), and on joint 1 the passive arm, which falls
# away (1.8-2.4 rad), is 28x above the worst tracking loop. (The old bound, < 0.5 rad for
# all, lay 1.5x to 1e6x above what the controllers achieve.)
MAX_ERROR_1S = {
    "ideal": {
        "blsmc": (1.09e-5, 2.69e-5), "ncsmc": (2.13e-3, 3.49e-3), "nsmc": (4.50e-4, 4.50e-4),
        "pd": (6.35e-3, 3.15e-3), "smc": (8.61e-4, 8.25e-4), "sta": (4.99e-7, 7.35e-7),
        "passive": (2.43, 1.05),
    },
    "paper": {
        "blsmc": (5.82e-2, 0.225), "ncsmc": (1.73e-2, 7.54e-2), "nsmc": (4.84e-2, 7.10e-2),
        "pd": (4.28e-2, 3.59e-2), "smc": (6.32e-2, 0.206), "sta": (5.30e-2, 0.343),
        "passive": (1.77, 0.217),
    },
}


def test_default_start_is_on_the_reference():
    run = tg.simulate("ncsmc", scenario="paper", duration=0.1)
    np.testing.assert_array_equal(run.q[0], run.q_des[0])
    np.testing.assert_array_equal(run.dq[0], run.dq_des[0])
    qd, dqd, _ = run.trajectory.evaluate(0.0)
    np.testing.assert_array_equal(run.q[0], qd)
    np.testing.assert_array_equal(run.dq[0], dqd)


def test_initial_state_is_respected():
    q0, dq0 = (0.123456789, -0.987654321), (0.5, -1.5)
    for scenario in ("ideal", "paper"):
        run = tg.simulate("ncsmc", scenario=scenario, duration=0.1, q0=q0, dq0=dq0)
        assert tuple(run.q[0]) == q0 and tuple(run.dq[0]) == dq0
    # exact sensing: the controller's first reading is the initial state itself
    run = tg.simulate("ncsmc", scenario="ideal", duration=0.1, q0=q0, dq0=dq0)
    assert tuple(run.q_meas[0]) == q0 and tuple(run.dq_meas[0]) == dq0


def test_t_start_sets_the_metrics_window():
    full = tg.simulate("ncsmc", scenario="paper", duration=1.0)
    late = tg.simulate("ncsmc", scenario="paper", duration=1.0, t_start=0.5)
    assert full.metrics["t_start"] == 0.0
    assert full.metrics["duration"] == pytest.approx(1.0, rel=1e-12)
    assert late.metrics["t_start"] == pytest.approx(0.5, abs=1e-12)
    assert late.metrics["duration"] == pytest.approx(0.5, rel=1e-12)
    # the runs are the same; only the window differs
    np.testing.assert_array_equal(late.tau, full.tau)
    assert not np.allclose(late.metrics["rms_error"], full.metrics["rms_error"])
    k = 400  # t[400] = 0.5 s
    ref = tg.compute_metrics(full.t[k:], full.q[k:], full.q_des[k:], full.tau[k:],
                             tau_limit=(40.0, 40.0))
    for key in tg.METRIC_KEYS:
        np.testing.assert_allclose(late.metrics[key], ref[key], rtol=1e-12, atol=0, err_msg=key)


NAN = float("nan")


@pytest.mark.parametrize("kwargs, name", [
    (dict(controller="foo"), "controller"),
    (dict(controller=42), "controller"),
    (dict(scenario="nope"), "scenario"),
    (dict(duration=-1.0), "duration"),
    (dict(duration=0.0), "duration"),
    (dict(duration=NAN), "duration"),
    (dict(duration=math.inf), "duration"),
    (dict(controller="smc", gains=tg.Gains()), "gains"),
    (dict(controller="ncsmc", gains=tg.SMCGains()), "gains"),
    (dict(q0=np.zeros(3)), "q0"),
    (dict(q0=np.zeros((2, 2))), "q0"),
    (dict(q0=(NAN, 0.0)), "q0"),
    (dict(q0=(0.0, math.inf)), "q0"),
    (dict(dq0=np.zeros(1)), "dq0"),
    (dict(dq0=(0.0, NAN)), "dq0"),
    (dict(t_start=-0.1), "t_start"),
    (dict(t_start=NAN), "t_start"),
    (dict(t_start=5.0), "t_start"),  # past the end: an empty metrics window
    (dict(trajectory="nope"), "trajectory"),
])
def test_bad_input_names_the_argument(kwargs, name):
    args = {"controller": "ncsmc", "scenario": "ideal", "duration": 0.1, **kwargs}
    with pytest.raises(ValueError, match=name):
        tg.simulate(**args)


@pytest.mark.parametrize("field, value", [
    ("k1", NAN), ("k2", math.inf), ("mu1", NAN), ("k2", 0.0), ("Kr", -1.0), ("k1", (580.0, 0.0)),
    ("mu2", -1.0),
])
def test_bad_gains_name_the_gain(field, value):
    with pytest.raises(ValueError, match=field):
        tg.Gains(**{field: value})


def test_bad_gains_dict_is_rejected_by_simulate():
    with pytest.raises(ValueError, match="Kr"):
        tg.simulate("ncsmc", gains={"Kr": -1.0}, scenario="ideal", duration=0.1)
    with pytest.raises(ValueError, match="bogus"):
        tg.simulate("ncsmc", gains={"bogus": 1.0}, scenario="ideal", duration=0.1)


# --- evaluate ------------------------------------------------------------------------------

GAIN_SETS = [tg.Gains(), tg.Gains(k1=300.0, mu2=20.0), tg.Gains(k2=(40.0, 60.0), Kr=20.0)]
SEEDS = (1, 2)


def test_evaluate_equals_simulate_per_pair():
    """3 gain sets x 2 seeds on "uncertain": metrics (3, 2, 2) equal to one ``simulate`` per
    pair with the same seed, to a relative 1e-12 (observed: bit for bit)."""
    res = tg.evaluate("ncsmc", GAIN_SETS, scenario="uncertain", seeds=SEEDS, duration=2.0)
    assert res.diverged.shape == (3, 2) and not res.diverged.any()
    assert res.seeds == list(SEEDS)
    for key in tg.METRIC_KEYS:
        assert res.metrics[key].shape == (3, 2, 2), key
    for b, g in enumerate(GAIN_SETS):
        for s, seed in enumerate(SEEDS):
            run = tg.simulate("ncsmc", g, scenario="uncertain", seed=seed, duration=2.0)
            for key in tg.METRIC_KEYS:
                np.testing.assert_allclose(res.metrics[key][b, s], run.metrics[key],
                                           rtol=1e-12, atol=0, err_msg=f"{key} [{b}, {s}]")
    # the seeds really draw different worlds
    assert not np.allclose(res.metrics["rms_error"][:, 0], res.metrics["rms_error"][:, 1])


def test_evaluate_diverging_gain_set_is_isolated():
    """Without the actuator's inertia and limit, k2 = 1e6 blows up (exact sensing keeps the
    other gain sets stable): inf metrics, flagged, and the other gain sets score exactly as
    when evaluated without it."""
    scen = tg.get_scenario("uncertain").replace(actuator=dict(enabled=False),
                                                sensing=dict(mode="exact"))
    bad = tg.Gains(k2=1e6)
    res = tg.evaluate("ncsmc", [GAIN_SETS[0], bad, GAIN_SETS[1]], scenario=scen, seeds=SEEDS,
                      duration=2.0)
    np.testing.assert_array_equal(res.diverged, [[False, False], [True, True], [False, False]])
    good = tg.evaluate("ncsmc", [GAIN_SETS[0], GAIN_SETS[1]], scenario=scen, seeds=SEEDS,
                       duration=2.0)
    for key in tg.METRIC_KEYS:
        m = res.metrics[key]
        assert np.all(np.isinf(m[1])), key
        assert np.all(np.isfinite(m[[0, 2]])), key
        np.testing.assert_array_equal(m[[0, 2]], good.metrics[key], err_msg=key)
    assert np.all(np.isinf(res.mean("rms_error")[1]))


# --- Python controllers --------------------------------------------------------------------


class NumpyNCSMC(tg.PythonController):
    """The paper's NCSMC written out in numpy (Eq. 6, 10-12, 21-22), alpha = 1, sign(e).

    e = q_d - q, de = dq_d - dq; lin = k1 e + k2 de; surface f = de + integral (the integral up
    to the previous sample); U = ddq_d + lin + Kr sign(e) - mu1 e - mu2 de; the integral then
    grows by dt * lin (rectangle rule at the control period); tau = M(q) U + c(q, dq) + G(q)
    with the controller's model ArmParams(). The same order as twolink_gym.controllers.
    """

    def __init__(self, gains: tg.Gains | None = None, dt: float = 1.25e-3) -> None:
        g = gains if gains is not None else tg.Gains()
        self.k1, self.k2, self.kr, self.mu1, self.mu2 = (g.per_joint(n) for n in g.names())
        self.dt = dt
        self.model = tg.ArmParams()
        self.surface: list[np.ndarray] = []

    def reset(self, n_arms: int) -> None:
        self.integ = np.zeros((n_arms, 2))
        self.surface = []

    def __call__(self, t, q, dq, q_d, dq_d, ddq_d):
        assert q.shape == dq.shape == q_d.shape == dq_d.shape == ddq_d.shape == (1, 2)
        e = q_d - q
        de = dq_d - dq
        lin = self.k1 * e + self.k2 * de
        self.surface.append(de + self.integ)
        u = ddq_d + lin + self.kr * np.sign(e)
        u = u + (-self.mu1 * e - self.mu2 * de)
        self.integ = self.integ + self.dt * lin
        return dynamics.inverse_dynamics(q, dq, u, self.model)


def test_python_ncsmc_matches_compiled():
    """The numpy NCSMC through the Python-controller loop reproduces the compiled one (to 1e-9;
    observed bit for bit, as both evaluate the same expressions in the same order)."""
    mine = NumpyNCSMC()
    run = tg.simulate(mine, scenario="paper", duration=1.0)
    ref = tg.simulate("ncsmc", scenario="paper", duration=1.0)
    assert not run.diverged and run.q.shape == (800, 2)
    assert np.ptp(ref.tau[:, 0]) > 10.0  # the chattering torque of the paper rig
    np.testing.assert_allclose(run.tau, ref.tau, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.q, ref.q, rtol=0, atol=1e-9)
    np.testing.assert_allclose(run.q_meas, ref.q_meas, rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.concatenate(mine.surface), ref.sliding, rtol=0, atol=1e-9)
    for key in tg.METRIC_KEYS:
        np.testing.assert_allclose(run.metrics[key], ref.metrics[key], rtol=1e-9, atol=1e-12,
                                   err_msg=key)


class _Fixed(tg.PythonController):
    def __init__(self, out):
        self.out = out

    def __call__(self, t, q, dq, q_d, dq_d, ddq_d):
        return self.out


@pytest.mark.parametrize("out", [
    np.array([[NAN, 0.0]]), np.array([[0.0, math.inf]]), np.zeros(2), np.zeros((1, 3)),
    np.zeros((2, 2)),
])
def test_python_controller_bad_output_raises(out):
    with pytest.raises(ValueError, match="controller"):
        tg.simulate(_Fixed(out), scenario="ideal", duration=0.1)


def test_python_controller_zero_torque_is_passive():
    run = tg.simulate(_Fixed(np.zeros((1, 2))), scenario="paper", duration=0.5)
    ref = tg.simulate("passive", scenario="paper", duration=0.5)
    np.testing.assert_array_equal(run.q, ref.q)
    np.testing.assert_array_equal(run.tau, ref.tau)


# --- scenarios as data --------------------------------------------------------------------


@pytest.mark.parametrize("scen", [
    tg.get_scenario("paper"),
    tg.get_scenario("uncertain"),
    tg.get_scenario("uncertain").realize(7),
    tg.get_scenario("paper").replace(name="custom", actuator=dict(torque_limit=(30.0, 20.0)),
                                     sensing=dict(resolution=1e-3, discretization="tustin"),
                                     timing=dict(plant_step_us=125)),
])
def test_scenario_save_load_round_trip(scen, tmp_path):
    path = tmp_path / "s.toml"
    scen.save(path)
    back = tg.Scenario.load(path)
    assert back == scen
    np.testing.assert_array_equal(back.plant_row(), scen.plant_row())


def test_scenario_extends_with_one_override(tmp_path):
    path = tmp_path / "light.toml"
    path.write_text('extends = "paper"\nname = "light"\n\n[actuator]\ntorque_limit = 25.0\n')
    s = tg.Scenario.load(path)
    paper = tg.get_scenario("paper")
    assert s.name == "light" and s.actuator.torque_limit == 25.0
    assert s.replace(name="paper", actuator=dict(torque_limit=40.0)) == paper
    assert tg.get_scenario(str(path)) == s  # a .toml path is accepted wherever a name is
    run = tg.simulate("ncsmc", scenario=path, duration=0.1)
    assert run.scenario == s


@pytest.mark.parametrize("text, name", [
    ('extends = "paper"\n[bogus_section]\nx = 1\n', "bogus_section"),
    ('extends = "paper"\n[actuator]\nbogus_field = 1.0\n', "bogus_field"),
    ('[sensing]\nmode = "psychic"\n', "mode"),
    ('[actuator]\ntorque_limit = -1.0\n', "torque_limit"),
    ('[timing]\ncontrol_period_us = 1100\n', "control_period_us"),
])
def test_scenario_file_errors_name_the_culprit(text, name, tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ValueError, match=name):
        tg.Scenario.load(path)


@pytest.mark.parametrize("name", tg.SCENARIO_NAMES)
def test_builtin_scenarios_load(name):
    s = tg.get_scenario(name)
    assert s.name == name
    path = resources.files("twolink_gym") / "scenario_files" / f"{name}.toml"
    assert tg.Scenario.load(Path(str(path))) == s
    if name == "ideal":
        assert not s.actuator.enabled and s.sensing.mode == "exact"
        assert np.all(np.isinf(s.torque_limit))
    else:
        assert s.actuator.enabled and s.sensing.mode == "hall"
        np.testing.assert_array_equal(s.torque_limit, [40.0, 40.0])
    assert s.uncertainty.is_zero == (name != "uncertain")


def test_builtin_scenario_files_are_package_data():
    """A wheel must ship the built-in TOML files, or ``get_scenario("paper")`` -- and so every
    default call -- fails outside an editable install. pyproject's package-data must match
    each file under twolink_gym/scenario_files/."""
    root = Path(__file__).resolve().parents[1]
    cfg = tomllib.loads((root / "pyproject.toml").read_text())["tool"]["setuptools"]
    package_data = cfg.get("package-data", {})
    files = sorted((root / "twolink_gym" / "scenario_files").glob("*.toml"))
    assert files
    for f in files:
        shipped = False
        for pkg, patterns in package_data.items():  # patterns are relative to the package dir
            base = root / pkg.replace(".", "/")
            if pkg in cfg["packages"] and f.is_relative_to(base):
                rel = f.relative_to(base).as_posix()
                shipped |= any(fnmatch.fnmatch(rel, p) for p in patterns)
        assert shipped, (f, package_data)


def test_realize_is_deterministic_per_seed():
    u = tg.get_scenario("uncertain")
    a, b, c = u.realize(3), u.realize(3), u.realize(4)
    assert a == b
    np.testing.assert_array_equal(a.plant_row(), b.plant_row())
    assert a != c and not np.array_equal(a.plant_row(), c.plant_row())
    assert a.uncertainty.is_zero  # a realised world draws nothing more
    assert a.realize(5) == a
    assert a.arm != u.arm and a.payload > 0.0
    # without uncertainty a seed changes nothing
    assert tg.get_scenario("paper").realize(3) == tg.get_scenario("paper")


def test_timing_must_sit_on_the_plant_step():
    ok = tg.get_scenario("paper").replace(timing=dict(control_period_us=1000))
    assert ok.plant_step_us == 250 and ok.control_period == pytest.approx(1e-3)
    run = tg.simulate("ncsmc", scenario=ok, duration=0.1)
    assert run.t.shape == (100,)
    np.testing.assert_allclose(np.diff(run.t), 1e-3, rtol=1e-12)
    assert tg.Timing(control_period_us=1000).control_period_us == 1000
    with pytest.raises(ValueError, match="plant step"):
        tg.get_scenario("paper").replace(timing=dict(control_period_us=1100))
    with pytest.raises(ValueError, match="plant step"):
        tg.Scenario(timing=tg.Timing(control_period_us=1100))
    with pytest.raises(ValueError, match="control_period_us"):
        tg.Timing(control_period_us=0)
