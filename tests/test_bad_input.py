"""Bad input for the simulator, the envs and ``twolink simulate|reproduce|bench``.

THE table: every bad input tried, one case each, with an id that says what is wrong. A case
passes only if the input is refused with a ``ValueError`` whose message names the argument (the
``needle``), or, from the command line, with exit code 2, no traceback and a last stderr line
``twolink <sub>: error: ...`` naming the flag (our own errors print exactly one line; argparse's
print its usage line before it). Command-line cases run ``main([...])`` in-process;
tests/test_cli.py spawns the installed ``twolink`` script for one of them.

Choices this table pins:

- seeds are integers in [0, 2**63) (or None where a fresh, unseeded world is allowed),
  checked everywhere a seed enters, even where the world draws nothing from it;
- env actions that are NaN, the wrong shape or outside the action space [-1, 1]^d raise
  ``ValueError`` (never clipped, so a NaN can never reach the kernel);
- ``twolink reproduce`` checks every argument, then creates ``--out``, then simulates: a bad
  input leaves no folder behind.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from twolink_gym import BatchSimulator, Gains, evaluate, simulate
from twolink_gym.cli import main
from twolink_gym.controllers import make_controller
from twolink_gym.envs import ResidualEnv, ResidualVectorEnv
from twolink_gym.params import ArmParams
from twolink_gym.reproduce import reproduce
from twolink_gym.scenarios import Scenario, Timing, get_scenario
from twolink_gym.trajectories import (
    CartesianCircle,
    RandomSinusoid,
    Sinusoid,
    make_trajectory,
    trajectory_from_dict,
)

# --- the bad files --------------------------------------------------------------------------

FILES: dict[str, str] = {
    # scenarios (TOML)
    "scen_malformed.toml": "[arm\nm1 = 1\n",
    "scen_section.toml": "[gearbox]\nratio = 100\n",
    "scen_field.toml": "[arm]\nmass1 = 0.4\n",
    "scen_string_mass.toml": "[arm]\nm1 = \"heavy\"\n",
    "scen_negative_mass.toml": "[arm]\nm2 = -0.7\n",
    "scen_negative_length.toml": "[arm]\nL1 = -0.32\n",
    "scen_zero_dt.toml": "[timing]\ncontrol_period_us = 0\n",
    "scen_negative_step.toml": "[timing]\nplant_step_us = -250\n",
    "scen_float_dt.toml": "[timing]\ncontrol_period_us = 1250.5\n",
    "scen_step_mismatch.toml": "[timing]\nplant_step_us = 300\n",
    "scen_nan_list.toml": "[disturbance]\nconstant = [nan, 0.0]\n",
    "scen_inf.toml": "[actuator]\nviscous = inf\n",
    "scen_limits_nan.toml": "[limits]\nmax_error = nan\n",
    "scen_limits_minus_inf.toml": "[limits]\nmax_speed = -inf\n",
    "scen_limits_zero.toml": "[limits]\nmax_error = 0.0\n",
    "scen_list_length.toml": "[actuator]\nviscous = [0.3, 0.3, 0.3]\n",
    "scen_extends.toml": "extends = \"moon\"\n",
    "scen_not_table.toml": "arm = 3\n",
    "scen_bool.toml": "[sensing]\nfilter_angle = \"yes\"\n",
    "scen_choice.toml": "[sensing]\nmode = \"laser\"\n",
    "scen_uncertainty.toml": "[uncertainty]\nmass_rel = 1.5\n",
    "scen.json": "{\"arm\": {\"m1\": 0.4}}",
    # gains (TOML and JSON)
    "g_malformed.toml": "k1 = [580\n",
    "g_malformed.json": "{\"k1\": 580,}",
    "g_unknown.toml": "k1 = 580.0\nk3 = 1.0\n",
    "g_string.toml": "k1 = \"580\"\n",
    "g_negative.toml": "k1 = -1.0\n",
    "g_nan.json": "{\"k1\": NaN}",
    "g_nan.toml": "k2 = nan\n",
    "g_inf.toml": "Kr = inf\n",
    "g_length.json": "{\"k1\": [1, 2, 3]}",
    "g_list.json": "[580, 50]",
    "g_smc.toml": "lam = 20.0\nK = 30.0\n",
    "g_ok.toml": "k1 = 400.0\n",
}


@pytest.fixture(scope="module")
def d(tmp_path_factory) -> Path:
    """The bad files, a plain file ``file.txt`` and empty folders ``folder``, ``folder.toml``."""
    root = tmp_path_factory.mktemp("bad")
    for name, text in FILES.items():
        (root / name).write_text(text)
    (root / "file.txt").write_text("not a folder\n")
    (root / "folder").mkdir()
    (root / "folder.toml").mkdir()
    return root


# --- the command line -------------------------------------------------------------------------

SIM = ["simulate", "ncsmc", "--duration", "0.3"]
REP = ["reproduce", "--out", "{d}/rep_out", "--duration", "0.3", "--no-baselines"]

CLI_CASES: list[tuple[str, list[str], str]] = [
    # (id, argv with {d} for the fixture folder, needle the last stderr line must contain)
    ("simulate-duration-zero", ["simulate", "ncsmc", "--duration", "0"], "--duration"),
    ("simulate-duration-negative", ["simulate", "ncsmc", "--duration", "-1"], "--duration"),
    ("simulate-duration-nan", ["simulate", "ncsmc", "--duration", "nan"], "--duration"),
    ("simulate-duration-inf", ["simulate", "ncsmc", "--duration", "inf"], "--duration"),
    ("simulate-duration-not-a-number", ["simulate", "ncsmc", "--duration", "ten"], "--duration"),
    ("simulate-duration-too-short", ["simulate", "ncsmc", "--duration", "0.01"], "duration"),
    ("simulate-duration-beyond-memory", ["simulate", "ncsmc", "--duration", "1e9"], "GiB"),
    ("simulate-t-start-at-duration", [*SIM, "--t-start", "0.3"], "t_start"),
    ("simulate-t-start-negative", [*SIM, "--t-start", "-0.1"], "--t-start"),
    ("simulate-t-start-nan", [*SIM, "--t-start", "nan"], "--t-start"),
    ("simulate-seed-negative", [*SIM, "--seed", "-3"], "--seed"),
    ("simulate-seed-2**63", [*SIM, "--seed", str(2**63)], "--seed"),
    ("simulate-seed-not-integer", [*SIM, "--seed", "1.5"], "--seed"),
    ("simulate-controller-unknown", ["simulate", "lqr"], "controller"),
    ("simulate-trajectory-unknown", [*SIM, "--trajectory", "spiral"], "--trajectory"),
    ("simulate-scenario-unknown-name", [*SIM, "--scenario", "moon"], "--scenario"),
    ("simulate-scenario-not-toml", [*SIM, "--scenario", "{d}/scen.json"], "--scenario"),
    ("scenario-file-missing", [*SIM, "--scenario", "{d}/missing.toml"], "--scenario"),
    ("scenario-file-is-a-folder", [*SIM, "--scenario", "{d}/folder.toml"], "--scenario"),
    ("scenario-file-malformed", [*SIM, "--scenario", "{d}/scen_malformed.toml"], "not valid TOML"),
    ("scenario-unknown-section", [*SIM, "--scenario", "{d}/scen_section.toml"], "gearbox"),
    ("scenario-unknown-field", [*SIM, "--scenario", "{d}/scen_field.toml"], "mass1"),
    ("scenario-string-mass", [*SIM, "--scenario", "{d}/scen_string_mass.toml"], "[arm] m1"),
    ("scenario-negative-mass", [*SIM, "--scenario", "{d}/scen_negative_mass.toml"], "[arm] m2"),
    ("scenario-negative-length", [*SIM, "--scenario", "{d}/scen_negative_length.toml"],
     "[arm] L1"),
    ("scenario-zero-control-period", [*SIM, "--scenario", "{d}/scen_zero_dt.toml"],
     "control_period_us"),
    ("scenario-negative-plant-step", [*SIM, "--scenario", "{d}/scen_negative_step.toml"],
     "plant_step_us"),
    ("scenario-fractional-control-period", [*SIM, "--scenario", "{d}/scen_float_dt.toml"],
     "control_period_us"),
    ("scenario-plant-step-not-dividing", [*SIM, "--scenario", "{d}/scen_step_mismatch.toml"],
     "plant step"),
    ("scenario-nan-in-list", [*SIM, "--scenario", "{d}/scen_nan_list.toml"],
     "disturbance.constant[0]"),
    ("scenario-inf-friction", [*SIM, "--scenario", "{d}/scen_inf.toml"], "actuator.viscous"),
    ("scenario-wrong-list-length", [*SIM, "--scenario", "{d}/scen_list_length.toml"],
     "[actuator] viscous"),
    ("scenario-extends-unknown", [*SIM, "--scenario", "{d}/scen_extends.toml"], "extends"),
    ("scenario-section-not-a-table", [*SIM, "--scenario", "{d}/scen_not_table.toml"], "[arm]"),
    ("scenario-string-for-bool", [*SIM, "--scenario", "{d}/scen_bool.toml"], "filter_angle"),
    ("scenario-unknown-sensing-mode", [*SIM, "--scenario", "{d}/scen_choice.toml"], "mode"),
    ("scenario-uncertainty-out-of-range", [*SIM, "--scenario", "{d}/scen_uncertainty.toml"],
     "mass_rel"),
    ("gains-file-missing", [*SIM, "--gains", "{d}/missing.toml"], "--gains"),
    ("gains-file-is-a-folder", [*SIM, "--gains", "{d}/folder"], "--gains"),
    ("gains-malformed-toml", [*SIM, "--gains", "{d}/g_malformed.toml"], "not valid TOML"),
    ("gains-malformed-json", [*SIM, "--gains", "{d}/g_malformed.json"], "not valid JSON"),
    ("gains-unknown-key", [*SIM, "--gains", "{d}/g_unknown.toml"], "k3"),
    ("gains-string-value", [*SIM, "--gains", "{d}/g_string.toml"], "k1"),
    ("gains-negative-k1", [*SIM, "--gains", "{d}/g_negative.toml"], "k1"),
    ("gains-json-nan", [*SIM, "--gains", "{d}/g_nan.json"], "NaN"),
    ("gains-toml-nan", [*SIM, "--gains", "{d}/g_nan.toml"], "k2"),
    ("gains-toml-inf", [*SIM, "--gains", "{d}/g_inf.toml"], "Kr"),
    ("gains-wrong-list-length", [*SIM, "--gains", "{d}/g_length.json"], "k1"),
    ("gains-top-level-list", [*SIM, "--gains", "{d}/g_list.json"], "table"),
    ("gains-of-another-controller", [*SIM, "--gains", "{d}/g_smc.toml"], "unknown gain name"),
    ("gains-for-controller-without-gains",
     ["simulate", "passive", "--duration", "0.3", "--gains", "{d}/g_ok.toml"], "--gains"),
    ("json-into-missing-folder", [*SIM, "--json", "{d}/no/such/m.json"], "--json"),
    ("json-is-a-folder", [*SIM, "--json", "{d}/folder"], "--json"),
    ("npz-into-missing-folder", [*SIM, "--npz", "{d}/no/such/r.npz"], "--npz"),
    ("npz-under-a-file", [*SIM, "--npz", "{d}/file.txt/r.npz"], "--npz"),
    ("npz-wrong-suffix", [*SIM, "--npz", "{d}/r.txt"], "--npz"),
    ("json-into-unwritable-folder", [*SIM, "--json", "/proc/m.json"], "--json"),
    ("npz-into-unwritable-folder", [*SIM, "--npz", "/proc/r.npz"], "--npz"),
    ("reproduce-out-unwritable-folder", ["reproduce", "--out", "/proc"], "--out"),
    ("bench-json-into-unwritable-folder", ["bench", "--json", "/proc/b.json"], "--json"),
    ("reproduce-out-under-a-file", ["reproduce", "--out", "{d}/file.txt/sub"], "--out"),
    ("reproduce-out-is-a-file", ["reproduce", "--out", "{d}/file.txt"], "--out"),
    ("reproduce-out-under-proc", ["reproduce", "--out", "/proc/twolink-out"], "--out"),
    ("reproduce-scenarios-unknown", [*REP, "--scenarios", "paper", "moon"], "scenarios"),
    ("reproduce-scenarios-twice", [*REP, "--scenarios", "paper", "paper"], "scenarios"),
    ("reproduce-scenario-file-bad", [*REP, "--scenarios", "{d}/scen_negative_mass.toml"],
     "[arm] m2"),
    ("reproduce-duration-zero", [*REP, "--duration", "0"], "--duration"),
    ("reproduce-duration-too-short", [*REP, "--duration", "0.01"], "duration"),
    ("reproduce-t-start-beyond-duration", [*REP, "--t-start", "5"], "t_start"),
    ("reproduce-gains-missing", [*REP, "--gains", "{d}/missing.json"], "--gains"),
    ("reproduce-gains-nan", [*REP, "--gains", "{d}/g_nan.toml"], "--gains"),
    ("reproduce-gains-of-another-controller", [*REP, "--gains", "{d}/g_smc.toml"], "--gains"),
    ("bench-wait-quiet-negative", ["bench", "--wait-quiet", "-1"], "--wait-quiet"),
    ("bench-wait-quiet-nan", ["bench", "--wait-quiet", "nan"], "--wait-quiet"),
    ("bench-json-into-missing-folder", ["bench", "--json", "{d}/no/such/b.json"], "--json"),
    ("bench-unknown-flag", ["bench", "--fast"], "--fast"),
    ("unknown-subcommand", ["simulat"], "simulat"),
]


CLI_IDS = [f"cli-{c[0]}" for c in CLI_CASES]


@pytest.mark.parametrize("argv,needle", [c[1:] for c in CLI_CASES], ids=CLI_IDS)
def test_cli_bad_input_exits_2_with_one_line(d, capsys, argv, needle):
    argv = [a.format(d=d) for a in argv]
    code = main(argv)  # every subcommand returns its exit code (commands.run_command)
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    argparse_error = bool(err) and err[0].startswith("usage: ")  # usage line + error line
    assert code == 2, captured.err
    assert "Traceback" not in captured.err
    assert err and err[-1].startswith("twolink") and ": error: " in err[-1], err
    assert needle in err[-1], err[-1]
    if not argparse_error:
        assert len(err) == 1, err  # our own errors: one line, nothing else
        assert err[-1].startswith(f"twolink {argv[0]}: error: "), err
    if argv[0] == "reproduce" and "rep_out" in " ".join(argv):
        assert not (d / "rep_out").exists()  # checked before the output folder is made


# --- the public functions -----------------------------------------------------------------------


@dataclass(frozen=True)
class Case:
    id: str
    call: Callable[[Path], object]  # gets the fixture folder
    needle: str  # the message must contain this (the argument's name)


def _step(env_id: str, action: object, **kw: object) -> object:
    env = gym.make(env_id, duration=0.5, **kw)
    env.reset(seed=0)
    return env.step(action)


def _vector_step(action: object) -> object:
    env = ResidualVectorEnv(num_envs=2, duration=0.5)
    env.reset(seed=0)
    return env.step(action)


RES = "twolink_gym/Residual-v0"
GAINS_ENV = "twolink_gym/Gains-v0"
TORQUE = "twolink_gym/Torque-v0"
UNC = get_scenario("uncertain")

API_CASES: list[Case] = [
    # gains and parameters
    Case("Gains-negative-k1", lambda d: Gains(k1=-1.0), "k1"),
    Case("Gains-zero-Kr", lambda d: Gains(Kr=0.0), "Kr"),
    Case("Gains-negative-mu1", lambda d: Gains(mu1=-1.0), "mu1"),
    Case("Gains-inf-k1", lambda d: Gains(k1=math.inf), "k1"),
    Case("Gains-nan-k2", lambda d: Gains(k2=math.nan), "k2"),
    Case("Gains-nan-in-pair", lambda d: Gains(mu2=(40.0, math.nan)), "mu2[1]"),
    Case("Gains-string-k1", lambda d: Gains(k1="580"), "k1"),
    Case("Gains-bool-k1", lambda d: Gains(k1=True), "k1"),
    Case("Gains-pair-of-three", lambda d: Gains(k1=(1.0, 2.0, 3.0)), "k1"),
    Case("Gains-replace-unknown", lambda d: Gains().replace(k3=1.0), "k3"),
    Case("Gains-from-dict-not-a-table", lambda d: Gains.from_dict([580.0]), "table"),
    Case("Gains-load-missing", lambda d: Gains.load(d / "missing.json"), "gains file"),
    Case("Gains-load-nan", lambda d: Gains.load(d / "g_nan.toml"), "k2"),
    Case("Gains-save-missing-folder", lambda d: Gains().save(d / "no" / "g.json"), "gains file"),
    Case("Gains-save-unwritable-folder", lambda d: Gains().save("/proc/g.toml"), "gains file"),
    Case("ArmParams-zero-mass", lambda d: ArmParams(m1=0.0), "m1"),
    Case("ArmParams-negative-length", lambda d: ArmParams(L2=-0.36), "L2"),
    Case("ArmParams-nan-gravity", lambda d: ArmParams(g=math.nan), "g must"),
    Case("ArmParams-unknown-coriolis", lambda d: ArmParams(coriolis="paper"), "coriolis"),
    Case("ArmParams-replace-unknown", lambda d: ArmParams().replace(mass=1.0), "mass"),
    # scenarios
    Case("Scenario-load-missing", lambda d: Scenario.load(d / "missing.toml"), "scenario"),
    Case("Scenario-load-json", lambda d: Scenario.load(d / "scen.json"), "toml"),
    Case("Scenario-load-negative-mass", lambda d: Scenario.load(d / "scen_negative_mass.toml"),
         "[arm] m2"),
    # [limits] takes inf (a bound off: tests/test_limits.py) but nothing else non-positive/NaN
    Case("Scenario-load-limits-nan", lambda d: Scenario.load(d / "scen_limits_nan.toml"),
         "max_error"),
    Case("Scenario-load-limits-minus-inf",
         lambda d: Scenario.load(d / "scen_limits_minus_inf.toml"), "max_speed"),
    Case("Scenario-load-limits-zero", lambda d: Scenario.load(d / "scen_limits_zero.toml"),
         "max_error"),
    Case("Scenario-save-missing-folder", lambda d: Scenario().save(d / "no" / "s.toml"),
         "scenario file"),
    Case("Scenario-save-unwritable-folder", lambda d: Scenario().save("/proc/s.toml"),
         "scenario file"),
    Case("Scenario-replace-unknown", lambda d: Scenario().replace(gearbox=1), "gearbox"),
    Case("Scenario-replace-unknown-field", lambda d: Scenario().replace(arm={"mass1": 1.0}),
         "mass1"),
    Case("Scenario-replace-bad-value", lambda d: Scenario().replace(arm={"m1": -1.0}),
         "[arm] m1"),
    Case("Scenario-from-dict-not-a-table", lambda d: Scenario.from_dict([1]), "table"),
    Case("Scenario-zero-control-period",
         lambda d: Scenario(timing=Timing(control_period_us=0)), "control_period_us"),
    Case("Scenario-negative-payload", lambda d: Scenario(payload=-0.1), "payload"),
    Case("get_scenario-unknown", lambda d: get_scenario("moon"), "scenario"),
    Case("get_scenario-int", lambda d: get_scenario(3), "scenario"),
    Case("realize-seed-negative", lambda d: UNC.realize(-1), "seed"),
    Case("realize-seed-negative-no-uncertainty", lambda d: get_scenario("paper").realize(-1),
         "seed"),
    Case("realize-seed-float", lambda d: UNC.realize(1.5), "seed"),
    Case("realize-seed-string", lambda d: UNC.realize("0"), "seed"),
    # simulate
    Case("simulate-q0-wrong-shape", lambda d: simulate(q0=[0.0, 0.0, 0.0], duration=0.3), "q0"),
    Case("simulate-q0-nan", lambda d: simulate(q0=[math.nan, 0.0], duration=0.3), "q0"),
    Case("simulate-dq0-inf", lambda d: simulate(dq0=[0.0, math.inf], duration=0.3), "dq0"),
    Case("simulate-seed-negative", lambda d: simulate(seed=-3, duration=0.3), "seed"),
    Case("simulate-seed-2**63", lambda d: simulate(seed=2**63, duration=0.3), "seed"),
    Case("simulate-seed-float", lambda d: simulate(seed=1.5, duration=0.3), "seed"),
    Case("simulate-seed-bool", lambda d: simulate(seed=True, duration=0.3), "seed"),
    Case("simulate-duration-zero", lambda d: simulate(duration=0.0), "duration"),
    Case("simulate-duration-nan", lambda d: simulate(duration=math.nan), "duration"),
    Case("simulate-duration-string", lambda d: simulate(duration="1"), "duration"),
    # a record larger than any machine's memory (1e9 s: 1e5 GiB): not numpy's MemoryError
    Case("simulate-duration-beyond-memory", lambda d: simulate(duration=1e9), "duration = "),
    Case("evaluate-duration-beyond-memory",
         lambda d: evaluate("ncsmc", seeds=[0], duration=1e9), "duration = "),
    Case("BatchSimulator-step-beyond-memory",
         lambda d: BatchSimulator(n_arms=2).step(10**12), "n_steps = "),
    Case("simulate-t-start-beyond", lambda d: simulate(duration=0.3, t_start=1.0), "t_start"),
    Case("simulate-controller-unknown", lambda d: simulate("lqr", duration=0.3), "controller"),
    Case("simulate-controller-option-unknown",
         lambda d: simulate("ncsmc", duration=0.3, beta=1.0), "beta"),
    Case("simulate-gains-of-another-controller",
         lambda d: simulate("smc", gains=Gains(), duration=0.3), "SMCGains"),
    Case("simulate-gains-dict-unknown-key",
         lambda d: simulate("ncsmc", gains={"k3": 1.0}, duration=0.3), "k3"),
    Case("simulate-gains-a-path", lambda d: simulate("ncsmc", gains=str(d / "g_ok.toml"),
                                                     duration=0.3), "gains"),
    Case("simulate-scenario-missing-file",
         lambda d: simulate(scenario=str(d / "missing.toml"), duration=0.3), "scenario"),
    Case("simulate-trajectory-unknown", lambda d: simulate(trajectory="spiral", duration=0.3),
         "trajectory"),
    # BatchSimulator
    Case("BatchSimulator-zero-arms", lambda d: BatchSimulator(n_arms=0), "n_arms"),
    Case("BatchSimulator-seed-negative", lambda d: BatchSimulator(seeds=-1), "seeds"),
    Case("BatchSimulator-seed-list-negative",
         lambda d: BatchSimulator(scenarios="uncertain", seeds=[0, -1]), "seeds[1]"),
    Case("BatchSimulator-seed-list-length", lambda d: BatchSimulator(n_arms=3, seeds=[0, 1]),
         "seeds"),
    Case("BatchSimulator-python-controller-name", lambda d: BatchSimulator("lqr"), "controller"),
    Case("BatchSimulator-step-zero", lambda d: BatchSimulator().step(0), "n_steps"),
    Case("BatchSimulator-step-negative", lambda d: BatchSimulator().step(-5), "n_steps"),
    Case("BatchSimulator-step-float", lambda d: BatchSimulator().step(2.5), "n_steps"),
    Case("BatchSimulator-record-unknown", lambda d: BatchSimulator().step(1, record="all"),
         "record"),
    Case("BatchSimulator-out-wrong-shape",
         lambda d: BatchSimulator().step(2, out=np.empty((1, 3, 4))), "out"),
    Case("BatchSimulator-set-world-seed-negative",
         lambda d: BatchSimulator().set_world(seeds=-1), "seeds"),
    Case("BatchSimulator-set-residual-nan",
         lambda d: BatchSimulator().set_residual([[math.nan, 0.0]]), "residual"),
    Case("BatchSimulator-set-gains-nan",
         lambda d: BatchSimulator().set_gains(np.full((1, 5, 2), math.nan)), "k1"),
    Case("BatchSimulator-set-gains-wrong-shape",
         lambda d: BatchSimulator().set_gains(np.ones((1, 4, 2))), "gains"),
    Case("BatchSimulator-reset-arm-out-of-range", lambda d: BatchSimulator().reset(arms=[3]),
         "arms"),
    Case("BatchSimulator-reset-q0-shape", lambda d: BatchSimulator(n_arms=2).reset(
        q0=np.zeros((3, 2))), "q0"),
    # evaluate
    Case("evaluate-seed-negative", lambda d: evaluate("ncsmc", seeds=[0, -1], duration=0.3),
         "seeds[1]"),
    Case("evaluate-seeds-not-a-list", lambda d: evaluate("ncsmc", seeds=3, duration=0.3),
         "seeds"),
    Case("evaluate-seeds-empty", lambda d: evaluate("ncsmc", seeds=[], duration=0.3), "seeds"),
    Case("evaluate-seed-none", lambda d: evaluate("ncsmc", seeds=[None], duration=0.3),
         "seeds[0]"),
    Case("evaluate-gains-empty", lambda d: evaluate("ncsmc", gains=[], duration=0.3), "gains"),
    Case("evaluate-block-zero", lambda d: evaluate("ncsmc", block=0, duration=0.3), "block"),
    Case("evaluate-duration-inf", lambda d: evaluate("ncsmc", duration=math.inf), "duration"),
    # controllers and trajectories
    Case("controller-alpha-above-one", lambda d: make_controller("ncsmc", alpha=2.0), "alpha"),
    Case("controller-switch-on-unknown", lambda d: make_controller("nsmc", switch_on="x"),
         "switch_on"),
    Case("controller-model-not-arm", lambda d: make_controller("ncsmc", model="paper"), "model"),
    Case("controller-gains-for-passive", lambda d: make_controller("passive", gains=Gains()),
         "gains"),
    Case("controller-torque-nan-state",
         lambda d: make_controller("ncsmc").torque([math.nan, 0], [0, 0], [0, 0], [0, 0],
                                                   [0, 0]), "q must"),
    Case("controller-torque-zero-dt",
         lambda d: make_controller("ncsmc").torque([0, 0], [0, 0], [0, 0], [0, 0], [0, 0],
                                                   dt=0.0), "dt"),
    Case("trajectory-unknown-name", lambda d: make_trajectory("spiral"), "trajectory"),
    Case("trajectory-unknown-argument", lambda d: make_trajectory("sinusoid", speed=1.0),
         "speed"),
    Case("trajectory-zero-frequency", lambda d: Sinusoid(frequency=0.0), "frequency"),
    Case("trajectory-nan-amplitude", lambda d: Sinusoid(amplitude=math.nan), "amplitude"),
    Case("trajectory-circle-unreachable", lambda d: CartesianCircle(radius=5.0), "radius"),
    Case("trajectory-dict-without-kind", lambda d: trajectory_from_dict({"offset": 0.0}),
         "kind"),
    Case("trajectory-evaluate-nan-time", lambda d: Sinusoid().evaluate(math.nan), "t must"),
    Case("trajectory-random-range-reversed",
         lambda d: RandomSinusoid(frequency=(2.0, 0.5)), "frequency"),
    # reproduce (the Python entry point)
    Case("reproduce-scenarios-empty", lambda d: reproduce(d / "r1", scenarios=[]), "scenarios"),
    Case("reproduce-scenario-object", lambda d: reproduce(d / "r1", scenarios=[Scenario()]),
         "scenarios"),
    Case("reproduce-zoom-reversed", lambda d: reproduce(d / "r1", duration=0.3, zoom=(5, 4)),
         "zoom"),
    Case("reproduce-baselines-string", lambda d: reproduce(d / "r1", duration=0.3,
                                                           baselines="no"), "baselines"),
    Case("reproduce-gains-of-another-controller",
         lambda d: reproduce(d / "r1", gains={"k1": 1.0}), "gains"),
    Case("reproduce-out-under-a-file", lambda d: reproduce(d / "file.txt" / "r", duration=0.3),
         "--out"),
    # environments: settings
    Case("env-decision-period-zero", lambda d: gym.make(RES, decision_period=0),
         "decision_period"),
    Case("env-decision-period-float", lambda d: gym.make(RES, decision_period=1.5),
         "decision_period"),
    Case("env-episode-length-zero", lambda d: gym.make(RES, duration=0.0), "duration"),
    Case("env-episode-length-nan", lambda d: gym.make(GAINS_ENV, duration=math.nan), "duration"),
    Case("env-residual-scale-negative", lambda d: gym.make(RES, residual_scale=-1.0),
         "residual_scale"),
    Case("env-residual-scale-inf", lambda d: gym.make(RES, residual_scale=math.inf),
         "residual_scale"),
    Case("env-unknown-kwarg", lambda d: gym.make(RES, horizon=10), "horizon"),
    Case("env-scenario-file-missing", lambda d: gym.make(RES, scenario=str(d / "no.toml")),
         "scenario"),
    Case("env-scenario-file-bad", lambda d: gym.make(RES, scenario=str(
        d / "scen_negative_mass.toml")), "[arm] m2"),
    Case("env-gains-file-missing", lambda d: gym.make(RES, gains=str(d / "no.json")), "gains"),
    Case("env-gains-file-nan", lambda d: gym.make(RES, gains=str(d / "g_nan.json")), "gains"),
    Case("env-preview-too-far", lambda d: gym.make(RES, preview=[2.0]), "preview[0]"),
    Case("env-reward-weights-unknown", lambda d: gym.make(RES, reward_weights={"speed": 1.0}),
         "reward_weights"),
    Case("env-controller-unknown", lambda d: gym.make(RES, controller="lqr"), "controller"),
    Case("env-gains-env-controller-without-gains",
         lambda d: gym.make(GAINS_ENV, controller="passive"), "controller"),
    Case("env-torque-scale-zero", lambda d: gym.make(TORQUE, torque_scale=0.0), "torque_scale"),
    Case("env-q0-wrong-shape", lambda d: gym.make(RES, q0=[0.0, 0.0, 0.0]), "q0"),
    Case("env-num-envs-zero", lambda d: ResidualVectorEnv(num_envs=0), "num_envs"),
    Case("env-scenario-table-bad", lambda d: gym.make(RES, scenario={"arm": {"m1": -1.0}}),
         "[arm] m1"),
    Case("env-gain-ranges-reversed", lambda d: gym.make(GAINS_ENV, gain_ranges={"k1": (10, 1)}),
         "gain_ranges['k1']"),
    Case("env-gain-ranges-unknown-gain",
         lambda d: gym.make(GAINS_ENV, gain_ranges={"k3": (1, 2)}), "gain_ranges"),
    Case("env-gain-ranges-nan",
         lambda d: gym.make(GAINS_ENV, gain_ranges={"k1": (math.nan, 2.0)}), "gain_ranges"),
    Case("env-reward-weight-nan", lambda d: gym.make(RES, reward_weights={"track": math.nan}),
         "reward_weights.track"),
    Case("env-reward-weight-negative", lambda d: gym.make(RES, reward_weights={"effort": -1}),
         "reward_weights.effort"),
    Case("env-reward-weight-too-large",
         lambda d: gym.make(RES, reward_weights={"track": 1e308}), "reward_weights.track"),
    Case("env-reward-penalty-too-large",
         lambda d: gym.make(RES, reward_weights={"divergence_penalty": 1e300}),
         "reward_weights.divergence_penalty"),
    Case("env-reward-ref-too-small",
         lambda d: gym.make(RES, reward_refs={"error": 1e-200, "tv_rate": 414.0,
                                              "dtau_sq": 7.1, "torque": 10.0}),
         "reward_refs.error"),
    Case("env-reward-refs-unknown", lambda d: gym.make(RES, reward_refs={"rms": 1.0}),
         "reward_refs"),
    Case("env-trajectory-table-bad-value",
         lambda d: gym.make(RES, trajectory={"kind": "sinusoid", "frequency": -1.0}),
         "trajectory: frequency"),
    Case("env-trajectory-random-range-scalar",
         lambda d: gym.make(RES, trajectory={"kind": "random", "frequency": 3.0}),
         "trajectory: frequency"),
    Case("env-episode-metrics-string", lambda d: gym.make(RES, episode_metrics="yes"),
         "episode_metrics"),
    Case("env-shared-gains-int", lambda d: gym.make(GAINS_ENV, shared_gains=1), "shared_gains"),
    Case("env-action-filter-nan", lambda d: gym.make(RES, action_filter_hz=math.nan),
         "action_filter_hz"),
    Case("env-render-mode-unknown", lambda d: ResidualEnv(render_mode="video"), "render_mode"),
    Case("env-torque-scale-three", lambda d: gym.make(TORQUE, torque_scale=[1.0, 2.0, 3.0]),
         "torque_scale"),
    Case("env-preview-string", lambda d: gym.make(RES, preview="0.1"), "preview"),
    Case("env-residual-gains-of-another-controller",
         lambda d: gym.make(RES, controller="smc", gains={"k1": 1.0}), "k1"),
    # environments: reset and step
    Case("env-reset-seed-negative", lambda d: gym.make(RES).reset(seed=-1), "seed"),
    Case("env-reset-seed-float", lambda d: gym.make(RES).reset(seed=1.5), "seed"),
    Case("env-reset-scenario-seed-negative",
         lambda d: gym.make(RES).reset(options={"scenario_seed": -1}), "scenario_seed"),
    Case("env-reset-option-unknown", lambda d: gym.make(RES).reset(options={"seed": 1}),
         "options"),
    Case("env-reset-trajectory-unknown",
         lambda d: gym.make(RES).reset(options={"trajectory": "spiral"}), "options['trajectory']"),
    Case("env-reset-options-not-a-dict", lambda d: gym.make(RES).reset(options=[1]), "options"),
    Case("env-reset-q0-nan", lambda d: gym.make(RES).reset(options={"q0": [math.nan, 0.0]}),
         "q0"),
    Case("env-step-nan-action", lambda d: _step(RES, np.array([math.nan, 0.0])), "action"),
    Case("env-step-inf-action", lambda d: _step(TORQUE, np.array([0.0, -math.inf])), "action"),
    Case("env-step-action-wrong-shape", lambda d: _step(RES, np.zeros(3)), "action"),
    Case("env-step-action-out-of-space", lambda d: _step(RES, np.array([1.5, 0.0])), "action"),
    Case("env-step-action-string", lambda d: _step(GAINS_ENV, "up"), "action"),
    Case("env-vector-reset-seed-negative", lambda d: ResidualVectorEnv(num_envs=2).reset(
        seed=[0, -1]), "seed"),
    Case("env-vector-step-nan-action", lambda d: _vector_step(np.full((2, 2), math.nan)),
         "action"),
]


def test_case_ids_are_unique():
    ids = CLI_IDS + [c.id for c in API_CASES]
    assert len(ids) == len(set(ids))
    assert len(ids) >= 100  # the table stays at least this large


@pytest.mark.parametrize("case", API_CASES, ids=[c.id for c in API_CASES])
def test_public_function_bad_input_raises_value_error(d, case):
    with pytest.raises(ValueError) as info:
        case.call(d)
    assert case.needle in str(info.value), str(info.value)
    assert not (d / "r1").exists()  # reproduce checks before it creates its folder


def test_seed_zero_and_the_largest_seed_are_accepted():
    # the bounds of [0, 2**63) are inclusive / exclusive as documented
    for seed in (0, 2**63 - 1, np.int64(7)):
        r = simulate("ncsmc", scenario="uncertain", seed=seed, duration=0.3)
        assert not r.diverged and r.seed == int(seed)
    assert UNC.realize(2**63 - 1) == UNC.realize(2**63 - 1)
