"""``twolink identify`` end to end: a simulated rig with known parameters is logged, fitted,
and the fitted scenario is checked against the truth and fed to the other commands.

The loop of docs/identify.md, through the command line: ``twolink identify --design`` writes
the excitation, ``twolink simulate --trajectory ... --log`` runs it on a world with known
actuator parameters and payload (``paper`` with rotor inertia 0.3 kg m^2, Coulomb 2.0 N m,
viscous 0.2 N m s/rad, payload 0.2 kg, 30 s under NCSMC), ``twolink identify`` fits it. The
fitted ``scenario.toml`` must give the truth within 5 % (payload within 0.01 kg), predict the
held-out data better than the base, and give the same verdict as the true world; ``twolink
tune``, ``evaluate`` and ``reproduce`` must accept it. Three more worlds of the ten of
``benchmarks/bench_identify.py`` (which runs all ten and records benchmarks/IDENTIFY.md) keep
this file near two minutes; a rig simulated independently of the simulator, with Stribeck
friction (tests/independent_rig.py), checks the linear fit on data the simulator did not make
(the refinement is biased there: an expected failure, with the warning identify gives). Bad
input is one line and exit code 2.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import math
import sys
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import independent_rig as rig
import numpy as np
import pytest
import rig_writer as W

from twolink_gym import riglog
from twolink_gym.cli import main
from twolink_gym.errors import InputError
from twolink_gym.identify import cli as identify_cli
from twolink_gym.identify import identify
from twolink_gym.identify.api import scenario_value
from twolink_gym.identify.design import design_excitation
from twolink_gym.identify.timebase import scenario_at_log_period
from twolink_gym.riglog import RigLog
from twolink_gym.scenarios import Scenario, get_scenario
from twolink_gym.trajectories import FourierSeries, make_trajectory
from twolink_gym.verdict import paper_verdict

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    name = "bench_identify"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


B = _bench()
WORLD = B.WORLDS[0]  # paper + J 0.3, Fc 2.0, b 0.2, payload 0.2, NCSMC
assert (WORLD.rotor_inertia, WORLD.coulomb, WORLD.viscous, WORLD.payload) == (0.3, 2.0, 0.2, 0.2)


def _cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in argv])
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def known(tmp_path_factory):
    """The whole loop on the known world, through the command line."""
    d = tmp_path_factory.mktemp("identify")
    rc, out, err = _cli("identify", "--design", d / "excitation.csv", "--duration", "30",
                        "--model", "point-mass")
    assert rc == 0, err
    assert "excitation.csv" in out
    WORLD.scenario().save(d / "world.toml")
    rc, _, err = _cli("simulate", WORLD.controller, "--scenario", d / "world.toml",
                      "--trajectory", d / "excitation.csv", "--duration", "30",
                      "--log", d / "log.csv")
    assert rc == 0, err
    rc, out, err = _cli("identify", d / "log.csv", "--out", d / "fit", "--model", "point-mass")
    assert rc == 0, err
    return SimpleNamespace(dir=d, out_dir=d / "fit", stdout=out,
                           fit=json.loads((d / "fit" / "fit.json").read_text()))


def _assert_close(world, scen: Scenario, rel: float = 0.05) -> None:
    fitted = {n: scenario_value(scen, n) for n in world.truth()}
    ok = B.within(world, fitted, rel)
    bad = {n: (fitted[n], world.truth()[n]) for n, good in ok.items() if not good}
    assert not bad, f"{world.name}: (fitted, true) outside tolerance: {bad}"


# --- the known world ----------------------------------------------------------------------------

def test_the_fitted_scenario_gives_the_known_parameters(known):
    scen = Scenario.load(known.out_dir / "scenario.toml")
    _assert_close(WORLD, scen)
    # strictly as the brief puts it: 5 % on every parameter, payload within 0.01 kg
    act = scen.actuator
    for got, true in ((act.rotor_inertia, 0.3), (act.coulomb, 2.0), (act.viscous, 0.2)):
        assert np.allclose(got, true, rtol=0.05, atol=0), (got, true)
    assert abs(scen.payload - 0.2) <= 0.01


def test_scenario_toml_extends_the_base_and_loads_exactly_the_fit(known):
    text = (known.out_dir / "scenario.toml").read_text()
    assert 'extends = "paper"' in text and "[actuator]" in text
    for key in ("payload", "rotor_inertia", "viscous", "coulomb"):
        assert key in text
    scen = Scenario.load(known.out_dir / "scenario.toml")
    base = get_scenario("paper")
    # only the fitted fields differ from the base
    assert scen.replace(name="paper", payload=0.0, actuator=dict(
        rotor_inertia=base.actuator.rotor_inertia, viscous=base.actuator.viscous,
        coulomb=base.actuator.coulomb)) == base

    for p in known.fit["parameters"]:  # JSON floats are repr-exact
        assert scenario_value(scen, p["name"]) == p["value"]


def test_fit_json_has_every_section(known):
    fit = known.fit
    for key in ("log", "base_scenario", "parameters", "linear", "refinement", "validation",
                "warnings", "verdict", "ranking", "versions", "files"):
        assert key in fit, key
    names = [p["name"] for p in fit["parameters"]]
    assert names == ["rotor_inertia_1", "rotor_inertia_2", "viscous_1", "viscous_2",
                     "coulomb_1", "coulomb_2", "payload"]
    for p in fit["parameters"]:
        assert {"value", "unit", "identified", "linear", "refined", "base"} <= set(p)
        for stage in ("linear", "refined"):
            est = p[stage]
            assert {"value", "stderr", "ci95"} <= set(est)
            if est["stderr"] is not None:
                lo, hi = est["ci95"]
                assert lo <= est["value"] <= hi
                assert math.isclose(hi - est["value"], 1.959963984540054 * est["stderr"],
                                    rel_tol=1e-9)
        assert p["value"] == p["refined"]["value"]
    lin = fit["linear"]
    assert lin["condition_number"] > 1 and len(lin["residual_rms_n_m"]) == 2
    assert set(lin["excluded"]) >= {"filter_edge", "torque_limit", "slow"}
    assert fit["refinement"]["windows"] > 0 and fit["refinement"]["nfev"] > 0
    val = fit["validation"]
    assert len(val["rms_fitted_rad"]) == len(val["rms_base_rad"]) == 2
    assert set(fit["verdict"]) >= {"nsmc_saturates", "ncsmc_cuts_tv", "ncsmc_tracks_better",
                                   "holds", "lines"}
    assert fit["versions"]["twolink-gym"] and fit["versions"]["numpy"]
    assert len(fit["ranking"]) == 6
    # the folder holds what fit.json lists and nothing else (no scratch or temporary file)
    assert sorted(p.name for p in known.out_dir.iterdir()) == sorted(fit["files"].values())


def test_report_md_has_every_section(known):
    text = (known.out_dir / "report.md").read_text()
    for heading in ("# Identification of", "## Parameters", "## What the fit bought on "
                    "held-out data", "## Warnings", "## The verdict on your rig",
                    "## Controller ranking on your rig", "## Limits of the method"):
        assert heading in text, heading
    assert "| `coulomb_1` | N m |" in text and "| fitted |" in text and "| base (`paper`) |" \
        in text
    assert "| rank | controller |" in text and "NSMC saturates" in text


def test_figures_are_pngs(known):
    for name in ("torque_fit.png", "validation.png"):
        assert (known.out_dir / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_fit_predicts_held_out_data_better_than_the_base(known):
    val = known.fit["validation"]
    assert val["improved"]
    assert np.all(np.array(val["rms_fitted_rad"]) < np.array(val["rms_base_rad"]))
    assert np.all(np.array(val["rms_fitted_rad"]) < 0.5 * np.array(val["rms_base_rad"]))


def test_the_verdict_on_the_fitted_rig_is_the_true_worlds(known):
    fitted = paper_verdict(known.out_dir / "scenario.toml")
    true = paper_verdict(WORLD.scenario())
    assert fitted.parts == true.parts
    assert {k: known.fit["verdict"][k] for k in true.parts} == true.parts


def test_the_summary_names_parameters_errors_verdict_and_files(known):
    out = known.stdout
    for word in ("rotor_inertia_1", "coulomb_2", "payload", "held-out", "fitted", "base",
                 "NSMC saturates", "NCSMC tracks better", "scenario.toml", "report.md"):
        assert word in out, word


# --- the other commands accept the fitted scenario ----------------------------------------------

def test_reproduce_accepts_the_fitted_scenario(known, tmp_path):
    rc, _, err = _cli("reproduce", "--scenarios", known.out_dir / "scenario.toml", "--duration",
                      "0.5", "--no-baselines", "--out", tmp_path / "r")
    assert rc == 0, err
    assert (tmp_path / "r" / "metrics_scenario.md").exists()


def test_tune_accepts_the_fitted_scenario(known, tmp_path):
    pytest.importorskip("optuna")
    pytest.importorskip("cmaes")
    rc, _, err = _cli("tune", "--scenarios", known.out_dir / "scenario.toml", "--trials", "2",
                      "--seeds", "1", "--holdout-seeds", "1", "--duration", "0.5", "--batch",
                      "1", "--no-figures", "--no-report", "--no-progress", "--out",
                      tmp_path / "t")
    assert rc == 0, err


def test_evaluate_accepts_the_fitted_scenario(known, tmp_path):
    pytest.importorskip("stable_baselines3")
    rc, _, err = _cli("evaluate", "--scenario", known.out_dir / "scenario.toml", "--baseline",
                      "pd", "--seeds", "0-0", "--duration", "0.5", "--no-figure", "--out",
                      tmp_path / "e")
    assert rc == 0, err


# --- more worlds --------------------------------------------------------------------------------

MORE = ("w02-ncsmc-frictionless", "w03-ncsmc-heavy", "w10-pd-per-joint")


@pytest.fixture(scope="module")
def excitation():
    return B.excitation()


@pytest.mark.parametrize("name", MORE)
def test_more_worlds_are_recovered(name, excitation, tmp_path):
    """Three of the ten worlds (all ten: benchmarks/IDENTIFY.md): every parameter within 5 %
    (payload 0.01 kg; near zero, within the benchmark's absolute floors)."""

    world = next(w for w in B.WORLDS if w.name == name)
    log = B.make_log(world, tmp_path / "log.csv", trajectory=excitation)
    res = identify(log, tmp_path / "fit", model="point-mass", verdict=False, figures=False)
    _assert_close(world, res.scenario)
    assert res.improved and res.scenario == Scenario.load(res.files["scenario"])
    assert res.seconds["total"] < 60.0  # 2 cores shared with other work; alone about half


# --- a rig the simulator did not make -----------------------------------------------------------

@pytest.fixture(scope="module")
def stribeck_rig(excitation, tmp_path_factory):
    """tests/independent_rig.py run for 30 s on the excitation: (truth, log path)."""
    truth = rig.RigTruth(rotor_inertia=(0.3, 0.25), viscous=(0.2, 0.25), coulomb=(1.0, 1.0),
                         static=(1.3, 1.3), payload=0.15)
    path = tmp_path_factory.mktemp("rig") / "rig.csv"
    rig.write_csv(path, rig.run_rig(truth, excitation, duration=30.0))
    return truth, path


def _check_rig(truth, p: dict[str, float], rel: float, payload: float) -> None:
    for j in range(2):
        for field in ("rotor_inertia", "viscous", "coulomb"):
            true = getattr(truth, field)[j]
            got = p[f"{field}_{j + 1}"]
            assert abs(got / true - 1) < rel, (field, j + 1, got, true, p)
    assert abs(p["payload"] - truth.payload) < payload, p


def test_a_rig_modelled_independently_with_stribeck_friction(stribeck_rig, tmp_path):
    """tests/independent_rig.py: its own RK4, floor quantisation, Euler-discretised filter and
    Stribeck dry friction (breakaway 1.3 N m above a 1.0 N m Coulomb level), a law the
    simulator does not have. The linear fit (which leaves slow motion out) gets every
    parameter within 10 % and the payload within 0.01 kg, and predicts held-out data better
    than the nominal scenario."""

    truth, path = stribeck_rig
    res = identify(path, tmp_path / "fit", model="point-mass", refine=False, verdict=False,
                   figures=False)
    _check_rig(truth, res.parameters, 0.10, 0.01)
    assert res.improved


def test_the_refinement_on_the_stribeck_rig_predicts_best_and_says_it_moved(stribeck_rig,
                                                                          tmp_path):
    """With the refinement, the parameters are fitted to the rig's predicted angles with the
    simulator's smooth Coulomb law, which has no Stribeck peak: they move away from the
    physical values (the rotor inertia and viscous friction absorb the peak), while the refined
    model predicts the held-out angles better than the linear fit and than `paper`. identify
    says so in a warning naming the moved parameters, and keeps the linear values in
    fit.json."""

    truth, path = stribeck_rig
    res = identify(path, tmp_path / "fit", model="point-mass", verdict=False, figures=False)
    assert res.improved
    lin = identify(path, tmp_path / "lin", model="point-mass", refine=False, verdict=False,
                   figures=False)
    assert np.mean(res.rms_fitted) < np.mean(lin.rms_fitted)
    moved = [w for w in res.warnings if w.startswith("the rig may have effects the model lacks")
             and "the refinement moved" in w]
    assert moved and "rotor_inertia_1" in moved[0], res.warnings
    data = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert "Stribeck" in " ".join(data["warnings"])
    _check_rig(truth, lin.parameters, 0.10, 0.01)  # the linear fit stays physical


# --- bad input: one line, exit code 2 -----------------------------------------------------------

def _write_log(path: Path, rows: int = 4000, dt: float = 1.25e-3, **change) -> Path:
    t = np.arange(rows) * dt
    cols = {"t": t, "q1": 1.5 + 0.3 * np.sin(t), "q2": 0.2 * np.cos(2 * t),
            "tau1": 3.0 * np.sin(3 * t), "tau2": np.cos(t)}
    cols.update(change)
    header = ",".join(cols)
    np.savetxt(path, np.column_stack(list(cols.values())), delimiter=",", header=header,
               comments="", fmt="%.17g")
    return path


def _bad_logs(d: Path) -> dict[str, Path]:
    t = np.arange(4000) * 1.25e-3
    out = {}
    out["empty"] = d / "empty.csv"
    out["empty"].write_text("")
    out["missing-column"] = d / "missing.csv"
    out["missing-column"].write_text("t,q1,q2,tau1\n0,0,0,0\n")
    out["misnamed-column"] = d / "misnamed.csv"
    out["misnamed-column"].write_text("time,q1,q2,tau1,tau2\n0,0,0,0,0\n")
    t_back = t.copy()
    t_back[100] = t_back[99]
    out["non-increasing-t"] = _write_log(d / "back.csv", t=t_back)
    t_gaps = t + 0.01 * (np.arange(4000) // 1000)  # 4 segments of 1.25 s: none long enough
    out["segments-too-short"] = _write_log(d / "gaps.csv", t=t_gaps)
    t_wild = np.cumsum(np.random.default_rng(0).uniform(0.5, 1.5, 4000)) * 1.25e-3
    out["no-period"] = _write_log(d / "wild.csv", t=t_wild)
    q_nan = 1.5 + 0.3 * np.sin(t)
    q_nan[50] = np.nan
    out["nan-row"] = _write_log(d / "nan.csv", q1=q_nan)
    out["too-short"] = _write_log(d / "short.csv", rows=100)
    out["degrees"] = _write_log(d / "deg.csv", q1=np.degrees(1.5 + 0.3 * np.sin(t)))
    out["all-on-the-torque-limit"] = _write_log(d / "sat.csv", tau1=np.full(4000, 40.0),
                                                tau2=np.full(4000, -40.0))
    return out


BAD_LOGS = ("empty", "missing-column", "misnamed-column", "non-increasing-t",
            "segments-too-short", "no-period", "nan-row", "too-short", "degrees",
            "all-on-the-torque-limit")


@pytest.mark.parametrize("case", BAD_LOGS)
def test_a_bad_log_is_one_line_and_exit_2(case, tmp_path):
    path = _bad_logs(tmp_path)[case]
    rc, out, err = _cli("identify", path, "--out", tmp_path / "out", "--no-refine",
                        "--no-figures")
    assert rc == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twolink identify: error:"), err
    assert "Traceback" not in err


def test_a_huge_log_is_refused_before_reading(tmp_path, monkeypatch):
    monkeypatch.setattr(riglog, "MAX_BYTES", 1000)
    rc, _, err = _cli("identify", _write_log(tmp_path / "big.csv"), "--out", tmp_path / "o")
    assert rc == 2 and len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("case", ["out-under-a-file", "out-in-proc", "validate-missing",
                                  "scenario-unknown", "no-log-no-design", "log-and-design",
                                  "log-without-out", "design-with-out", "design-not-csv",
                                  "design-folder-missing", "log-with-seed", "bad-duration",
                                  "design-with-zero", "zero-sideways", "design-bad-center",
                                  "design-nan-center", "log-with-center"])
def test_bad_flags_are_one_line_and_exit_2(case, tmp_path):
    (tmp_path / "file.txt").write_text("x")
    log = _write_log(tmp_path / "log.csv")
    argv = {
        "out-under-a-file": [log, "--out", tmp_path / "file.txt" / "o"],
        "out-in-proc": [log, "--out", "/proc/twolink-identify"],
        "validate-missing": [log, "--out", tmp_path / "o", "--validate", tmp_path / "no.csv"],
        "scenario-unknown": [log, "--out", tmp_path / "o", "--scenario", "mars"],
        "no-log-no-design": [],
        "log-and-design": [log, "--design", tmp_path / "d.csv"],
        "log-without-out": [log],
        "design-with-out": ["--design", tmp_path / "d.csv", "--out", tmp_path / "o"],
        "design-not-csv": ["--design", tmp_path / "d.txt"],
        "design-folder-missing": ["--design", tmp_path / "nope" / "d.csv"],
        "log-with-seed": [log, "--out", tmp_path / "o", "--seed", "3"],
        "bad-duration": ["--design", tmp_path / "d.csv", "--duration", "-1"],
        "design-with-zero": ["--design", tmp_path / "d.csv", "--zero", "down"],
        "design-bad-center": ["--design", tmp_path / "d.csv", "--center", "3.1"],
        "design-nan-center": ["--design", tmp_path / "d.csv", "--center", "nan,0"],
        "log-with-center": [log, "--out", tmp_path / "o", "--center", "3.1,0"],
        "zero-sideways": [log, "--out", tmp_path / "o", "--zero", "sideways"],
    }[case]
    rc, out, err = _cli("identify", *argv)
    assert rc == 2, (out, err)
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1].startswith("twolink identify: error:"), err
    assert not (tmp_path / "o" / "scenario.toml").exists()


def test_design_writes_a_reference_the_simulator_reads(tmp_path):
    rc, out, err = _cli("identify", "--design", tmp_path / "x.csv", "--duration", "12",
                        "--seed", "1")
    assert rc == 0, err

    traj = make_trajectory(str(tmp_path / "x.csv"))
    assert isinstance(traj, FourierSeries) and 0 < traj.period <= 12.0
    assert str(tmp_path / "x.csv") in out


def test_design_takes_the_model_the_posture_and_the_scenario_s_period(tmp_path):
    """--model and --center reach design_excitation (the same series as from Python), and the
    table is sampled at the base scenario's control period."""
    scen = tmp_path / "slow.toml"
    get_scenario("paper").replace(timing={"control_period_us": 2000}).save(scen)
    for model in ("rigid", "point-mass"):
        path = tmp_path / f"{model}.csv"
        rc, out, err = _cli("identify", "--design", path, "--duration", "6", "--model", model,
                            "--center", "3.14159,0.2", "--scenario", scen)
        assert rc == 0, err
        want = design_excitation(6.0, scenario=Scenario.load(scen), seed=0, model=model,
                                 center=(3.14159, 0.2))
        assert make_trajectory(str(path)) == want
        t = np.loadtxt(path, delimiter=",", skiprows=2, usecols=0)
        assert t.size == 3000 and t[1] == 0.002
    assert make_trajectory(str(tmp_path / "rigid.csv")) != make_trajectory(
        str(tmp_path / "point-mass.csv"))


# --- logs as rigs write them ---------------------------------------------------------------------

def test_zero_goes_from_the_command_line_to_the_reader(tmp_path, monkeypatch):
    """--zero down reaches identify (and so read_log); without it, the upward zero."""

    seen = []

    def fake(*args, **kw):
        seen.append(kw.get("zero"))
        raise InputError("stop here")

    monkeypatch.setattr(identify_cli, "identify", fake)  # the name the command calls
    log = _write_log(tmp_path / "log.csv")
    assert _cli("identify", log, "--out", tmp_path / "o", "--zero", "down")[0] == 2
    assert _cli("identify", log, "--out", tmp_path / "o")[0] == 2
    assert seen == ["down", "up"]


def test_a_rig_log_with_late_rows_drift_a_gap_and_the_hanging_zero(tmp_path):
    """A 500 Hz rig (tests/rig_writer.py) whose clock runs 45 ppm fast, 30 late updates, a gap,
    angles from the hanging position and extra columns: identify fits its longest segment at the
    log's period (the fitted scenario runs at 2000 us, not paper's 1250), and report.md and
    fit.json say what reading did. The late rows cost the linear fit nothing: it gives the
    values it gives on the same rig logged without them to 0.3 %, within 5 % of the truth."""


    spec = W.RigSpec(duration=16.0, late=30, gaps=((12.0, 0.2),), zero="down",
                     extra_columns=True, seed=21)
    run = W.run_rig(spec)
    path = run.write_csv(tmp_path / "rig.csv")
    res = identify(path, tmp_path / "fit", model="point-mass", refine=False, verdict=False,
                   figures=False, zero="down")
    clean = W.run_rig(replace(spec, late=0)).write_csv(tmp_path / "clean.csv")
    ref = identify(clean, tmp_path / "ref", model="point-mass", refine=False, verdict=False,
                   figures=False, zero="down")
    assert res.scenario.timing.control_period_us == 2000
    assert res.scenario == Scenario.load(res.files["scenario"])
    for name, true in (("rotor_inertia", spec.rotor_inertia), ("viscous", spec.viscous),
                       ("coulomb", spec.coulomb)):
        for j in range(2):
            key = f"{name}_{j + 1}"
            assert abs(res.parameters[key] / ref.parameters[key] - 1) < 0.003, (key, res, ref)
            assert abs(res.parameters[key] / true[j] - 1) < 0.05, res.parameters
    assert any("2 segments" in w and "longest" in w for w in res.warnings), res.warnings
    assert res.improved
    report = (tmp_path / "fit" / "report.md").read_text()
    late = len(run.late_rows)  # the late rows logged (not in the gap)
    assert late >= 25 and "How the log was read" in report and f"{late} late rows" in report
    assert "hanging position" in report and "ignored columns: loop, current1, current2" in report
    data = json.loads((tmp_path / "fit" / "fit.json").read_text())
    cond = data["log"]["conditioning"]
    assert tuple(cond["late_rows"]) == run.late_rows and cond["zero"] == "down"
    assert abs(cond["drift_ppm"] - spec.clock_ppm) < 1.0
    assert data["log"]["control_period_us"] == 2000


def test_the_base_scenario_takes_the_logs_period():
    """scenario_at_log_period: the log's period rounded to whole microseconds; the plant step
    shrinks to a common divisor when it must; a period sharing no step of 10 us is refused."""

    def log(period: float) -> RigLog:
        t = np.arange(400) * period
        return RigLog(t=t, q=np.zeros((400, 2)), tau=np.zeros((400, 2)))

    paper = get_scenario("paper")
    assert scenario_at_log_period(paper, log(1.25e-3)) is paper
    at500 = scenario_at_log_period(paper, log(2.00009e-3))
    assert at500.timing.control_period_us == 2000 and at500.plant_step_us == 250
    odd = scenario_at_log_period(paper, log(1.7e-3))
    assert odd.timing.control_period_us == 1700 and odd.plant_step_us == 50
    with pytest.raises(InputError, match=r"LOG: its control period 1003 us shares no plant step"):
        scenario_at_log_period(paper, log(1.003e-3))
