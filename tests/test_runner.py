"""The real-time runner ``twolink_run`` (written by ``twolink export``) against the rig emulator.

Real parts, really started: the runner is compiled with the system ``cc`` with ``-Wall
-Wextra -Werror -pedantic`` (``cbuild.STRICT_FLAGS``) and also under
``-fsanitize=address,undefined`` (that binary runs the lockstep comparison and a fault), and
``twolink rig serve`` runs as a subprocess on loopback (the fault rigs as
:class:`~twolink_gym.rig.RigServer` threads of this process, to keep the suite short; the
same code).

- lockstep: runner + rig reproduce ``twolink simulate`` (gains and a world of its own) and
  the residual agent's env (``Residual-v0`` driven by the exported network) torque for torque;
- every fault path -- the sensor goes silent (watchdog), NaN, an angle beyond the end stops,
  SIGTERM, SIGINT, a controller fault, the rig stopping, other periods -- ends with the final
  zero torque received by the rig within one control period of the detection, the reason as
  the log's last line, the log flushed and the documented exit code;
- the runner's own torque limit holds when the law's is higher; lost and duplicated packets
  are counted; bad arguments get one line and exit code 2.
"""

from __future__ import annotations

import ctypes
import json
import os
import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from cc_util import require_compiler
from rig_process import read_csv, start_rig

import twolink_gym.envs  # noqa: F401  # registers the envs
from twolink_gym.export import export_controller
from twolink_gym.export.c_policy import export_residual
from twolink_gym.export.cbuild import build_executable, build_shared, load_library
from twolink_gym.export.policy import load_policy
from twolink_gym.export.runner import EXIT_CODES, ExportedRunner, export_runner
from twolink_gym.params import Gains
from twolink_gym.rig import Faults, RigResult, RigServer
from twolink_gym.riglog import log_from_rollout, read_log
from twolink_gym.rollout import simulate
from twolink_gym.scenarios import get_scenario

require_compiler()

ROOT = Path(__file__).resolve().parents[1]
AGENT = ROOT / "agents" / "models" / "residual_sac"
PERIOD = 1.25e-3
GAINS = Gains(k1=600.0, k2=55.0, Kr=25.0, mu1=35.0, mu2=42.0)  # not the defaults
SANITIZE = ("-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-g")
SAN_ENV = {"ASAN_OPTIONS": "detect_leaks=0:abort_on_error=0", "UBSAN_OPTIONS":
           "print_stacktrace=1:halt_on_error=1"}


def _build(run: ExportedRunner, name: str, *flags: str) -> Path:
    return build_executable(list(run.sources), run.folder / name, include_dirs=[run.folder],
                            strict=True, extra_flags=flags)


@pytest.fixture(scope="module")
def law(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("law")
    export_controller("ncsmc", GAINS, "uncertain", d)
    run = export_runner(d, "ncsmc", "uncertain")
    return {"run": run, "exe": _build(run, "twolink_run_strict"),
            "asan": _build(run, "twolink_run_asan", *SANITIZE),
            "low_limit": _build(run, "twolink_run_limit5", "-DTWOLINK_RUN_TORQUE_LIMIT_1=5.0")}


def runner(exe: Path, uri: str, *args: str, timeout: float = 60.0,
           sanitized: bool = False) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, **(SAN_ENV if sanitized else {})}
    return subprocess.run([str(exe), "--rig", uri, *args], capture_output=True, text=True,
                          timeout=timeout, env=env, check=False)


class ThreadRig:
    """A :class:`RigServer` serving in a thread of this process."""

    def __init__(self, **kwargs: Any) -> None:
        self.server = RigServer(say=lambda s: None, **kwargs)
        self.result: RigResult | None = None
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        self.result = self.server.serve()

    @property
    def uri(self) -> str:
        return f"udp://127.0.0.1:{self.server.port}"

    def join(self, timeout: float = 30.0) -> RigResult:
        self.thread.join(timeout)
        assert self.result is not None, "the rig did not end"
        return self.result


# --- lockstep: the simulator, torque for torque ---------------------------------------------


def test_make_builds_the_runner_and_the_stub(law: dict[str, Any]) -> None:
    folder = law["run"].folder
    for target in ("twolink_run", "twolink_run_stub"):
        res = subprocess.run(["make", target], cwd=folder, capture_output=True, text=True,
                             check=False)
        assert res.returncode == 0, res.stderr
        assert (folder / target).is_file()
    assert "-ffp-contract=off" in (folder / "Makefile").read_text()
    stub = subprocess.run([str(folder / "twolink_run_stub"), "--rig", "udp://127.0.0.1:1",
                           "--duration", "1", "--no-rt"], capture_output=True, text=True,
                          check=False, timeout=30)
    assert stub.returncode == 3 and "rig_stub.c is a skeleton" in stub.stderr


def test_lockstep_runner_equals_twolink_simulate(law: dict[str, Any], tmp_path: Path) -> None:
    """The sanitizer build against ``twolink rig serve --lockstep`` on an uncertain world:
    every column of ``twolink simulate --log`` of the same run, bit for bit."""
    rig = start_rig("--lockstep", "--scenario", "uncertain", "--seed", "5")
    res = runner(law["asan"], rig.uri, "--duration", "10", "--no-rt", "--log",
                 str(tmp_path / "run.csv"), "--stats", str(tmp_path / "stats.json"),
                 sanitized=True)
    code, out, err = rig.finish()
    assert res.returncode == 0, res.stderr
    assert code == 0, out + err
    mine = read_log(tmp_path / "run.csv")  # the runner's log is identify's format as it is
    assert "ignored column(s) ['k', 'deadline_miss', 'latency_us', 'samples']" in mine.notes
    ref = log_from_rollout(simulate("ncsmc", gains=GAINS, scenario="uncertain", seed=5,
                                    duration=10.0))
    assert len(mine) == len(ref) == 8000
    for f in ("t", "q", "tau", "q_des", "dq_meas"):
        np.testing.assert_array_equal(getattr(mine, f), getattr(ref, f), err_msg=f)
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["lockstep"] and stats["periods"] == 8000 and stats["exit_code"] == 0
    assert stats["samples"] == 9999 and stats["samples_lost"] == 0  # t = 0 .. 9.999 s


@pytest.fixture(scope="module")
def residual(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    d = tmp_path_factory.mktemp("residual")
    kwargs = json.loads((AGENT / "agent.json").read_text())["env_kwargs"]
    ex = export_residual(load_policy(AGENT / "agent.safetensors"), kwargs, d)
    run = export_runner(d, "ncsmc + residual agent", ex.settings.config.scenario,
                        ex.settings.config.trajectory, residual=True)
    lib = build_shared(list(ex.sources), d / "libresidual.so", include_dirs=[d])
    return {"run": run, "exe": _build(run, "twolink_run_strict"), "kwargs": kwargs,
            "lib": lib}


def test_lockstep_residual_agent_equals_the_env(residual: dict[str, Any],
                                                tmp_path: Path) -> None:
    """The exported residual agent in the runner against the lockstep rig gives the torques
    of ``Residual-v0`` (the env ``twolink evaluate`` runs) driven by the same network."""
    seed = 101
    rig = start_rig("--lockstep", "--scenario", "uncertain", "--seed", str(seed))
    res = runner(residual["exe"], rig.uri, "--duration", "10", "--no-rt", "--log",
                 str(tmp_path / "run.csv"))
    code, out, err = rig.finish()
    assert res.returncode == 0 and code == 0, res.stderr + err
    assert "+ residual agent" in res.stderr
    lib = load_library(residual["lib"])
    lib.twolink_residual_policy.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
    lib.twolink_residual_policy.restype = None
    env = gym.make("twolink_gym/Residual-v0", **residual["kwargs"])
    obs, _ = env.reset(options={"scenario_seed": seed})
    done = False
    while not done:
        o = np.ascontiguousarray(obs, dtype=np.float32)
        a = np.zeros(2)
        lib.twolink_residual_policy(o.ctypes.data, a.ctypes.data)
        obs, _, term, trunc, _ = env.step(a.astype(np.float32))
        done = term or trunc
    rec = env.unwrapped.episode_record()
    env.close()
    log, _ = read_csv(tmp_path / "run.csv")
    np.testing.assert_array_equal(np.c_[log["tau1"], log["tau2"]], rec["tau"])


# --- the fault paths ------------------------------------------------------------------------


def _check_stop(res: subprocess.CompletedProcess[str], code: int, needle: str,
                tmp_path: Path, rig: ThreadRig | None) -> dict[str, Any]:
    assert res.returncode == code, (res.returncode, res.stderr)
    assert code in EXIT_CODES
    lines = [x for x in res.stderr.splitlines() if "stopped:" in x]
    assert len(lines) == 1 and needle in lines[0], res.stderr
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["exit_code"] == code and needle in stats["reason"]
    stop = stats["stop"]
    assert 0.0 <= stop["t_zero_sent_s"] - stop["t_detect_s"] < PERIOD  # zero torque at once
    log, comments = read_csv(tmp_path / "run.csv")
    assert comments[-1].startswith("# stop: ") and needle in comments[-1]  # flushed, last
    assert len(log["k"]) == stats["periods"]  # every period run is in the log
    if rig is not None:
        rig.join()
        rig_log, _ = read_csv(tmp_path / "rig.csv")
        assert rig_log["stop"][-1] == 1  # the rig received the final command ...
        assert rig_log["tau1"][-1] == 0.0 and rig_log["tau2"][-1] == 0.0  # ... zero torque
        assert rig_log["k"][-1] == stop["k"]
    return stats


@pytest.mark.parametrize("fault, code, needle", [
    ("stop-after=0.3", 4, "watchdog: no fresh sample for 8 control periods"),
    ("nan-after=0.3", 5, "non-finite angle"),
    ("glitch-after=0.3", 5, "beyond the end stops"),
])
def test_sensor_faults_stop_with_zero_torque(law: dict[str, Any], tmp_path: Path, fault: str,
                                             code: int, needle: str) -> None:
    kind, _, value = fault.partition("=")
    rig = ThreadRig(scenario="uncertain", seed=1, log=tmp_path / "rig.csv",
                    faults=Faults(**{kind.replace("-", "_"): float(value)}))
    res = runner(law["exe"], rig.uri, "--duration", "5", "--log", str(tmp_path / "run.csv"),
                 "--stats", str(tmp_path / "stats.json"))
    stats = _check_stop(res, code, needle, tmp_path, rig)
    assert 0.3 <= stats["stop"]["t_detect_s"] < 0.3 + 0.2  # detected when it happened
    if code == 4:  # N periods after the last sample
        assert stats["stale_periods_max"] == 8


@pytest.mark.parametrize("signo, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signals_stop_with_zero_torque(law: dict[str, Any], tmp_path: Path, signo: int,
                                       code: int) -> None:
    rig = ThreadRig(scenario="uncertain", seed=2, log=tmp_path / "rig.csv")
    # --watchdog 40: the emulator is Python on a shared machine; a pause of its thread over
    # 8 periods (10 ms) must not end this run before the signal does
    proc = subprocess.Popen([str(law["exe"]), "--rig", rig.uri, "--duration", "30", "--log",
                             str(tmp_path / "run.csv"), "--stats", str(tmp_path / "stats.json"),
                             "--watchdog", "40"], stderr=subprocess.PIPE,
                            stdout=subprocess.PIPE, text=True)
    time.sleep(1.0)
    proc.send_signal(signo)
    out, err = proc.communicate(timeout=30)
    res = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    stats = _check_stop(res, code, signal.Signals(signo).name, tmp_path, rig)
    assert stats["periods"] > 100  # it was running


def test_controller_fault_stops_with_zero_torque(tmp_path: Path) -> None:
    """Gains that overflow make the law latch its fault (twolink_fault); the sanitizer build
    runs this path too."""
    d = tmp_path / "law"
    export_controller("ncsmc", Gains(k1=1e308, k2=1e308, Kr=30.0, mu1=40.0, mu2=40.0),
                      "paper", d)
    exe = _build(export_runner(d, "ncsmc", "paper"), "twolink_run_asan", *SANITIZE)
    rig = ThreadRig(scenario="paper", lockstep=True, log=tmp_path / "rig.csv")
    res = runner(exe, rig.uri, "--duration", "2", "--no-rt", "--log",
                 str(tmp_path / "run.csv"), "--stats", str(tmp_path / "stats.json"),
                 sanitized=True)
    stats = _check_stop(res, 6, "controller fault", tmp_path, rig)
    assert 0 < stats["stop"]["k"] < 1600


def test_rig_that_stops_and_rig_of_other_periods(law: dict[str, Any], tmp_path: Path) -> None:
    rig = ThreadRig(scenario="uncertain", lockstep=True, duration=0.5, log=tmp_path / "rig.csv")
    res = runner(law["exe"], rig.uri, "--duration", "2", "--no-rt", "--log",
                 str(tmp_path / "run.csv"), "--stats", str(tmp_path / "stats.json"))
    stats = _check_stop(res, 7, "the rig said BYE (0)", tmp_path, None)
    assert stats["periods"] == 400
    assert rig.join().exit_code == 0
    other = ThreadRig(scenario=law_scenario_with_control_us(1000), lockstep=True,
                      idle_timeout=3.0)
    res = runner(law["exe"], other.uri, "--duration", "1", "--no-rt", "--stats",
                 str(tmp_path / "stats2.json"))
    assert res.returncode == 3 and "periods control 1250000 ns" in res.stderr
    assert other.join().exit_code == 1  # no runner with its periods came


def law_scenario_with_control_us(us: int) -> Any:
    return get_scenario("paper").replace(timing={"control_period_us": us})


# --- limits, lost packets, arguments ----------------------------------------------------------


def test_runner_enforces_its_own_torque_limit(law: dict[str, Any], tmp_path: Path) -> None:
    """Built with TWOLINK_RUN_TORQUE_LIMIT_1 = 5 N m (the law's is 40): joint 1 never gets
    more, joint 2 keeps the law's."""
    rig = ThreadRig(scenario="uncertain", seed=3, lockstep=True, log=tmp_path / "rig.csv")
    res = runner(law["low_limit"], rig.uri, "--duration", "1", "--no-rt", "--log",
                 str(tmp_path / "run.csv"))
    assert res.returncode == 0, res.stderr
    rig.join()
    log, _ = read_csv(tmp_path / "run.csv")
    applied, _ = read_csv(tmp_path / "rig.csv")
    assert np.max(np.abs(log["tau1"])) == 5.0 and np.max(np.abs(applied["tau1"])) == 5.0
    assert np.max(np.abs(log["tau2"])) > 5.0


def test_lost_and_duplicated_packets_are_counted(law: dict[str, Any], tmp_path: Path) -> None:
    rig = ThreadRig(scenario="uncertain", seed=4, faults=Faults(drop=0.2, duplicate=0.2,
                                                                 seed=1))
    # --watchdog 40: 20 % of the packets lost leaves gaps of a few periods, and the emulator's
    # Python thread may pause on a shared machine; the watchdog is tested on its own above
    res = runner(law["exe"], rig.uri, "--duration", "1.5", "--no-rt", "--watchdog", "40",
                 "--stats", str(tmp_path / "stats.json"))
    assert res.returncode == 0, res.stderr
    stats = json.loads((tmp_path / "stats.json").read_text())
    assert stats["messages_lost"] > 100 and stats["samples_lost"] >= stats["messages_lost"] - 5
    assert stats["messages_duplicate"] > 100
    rig.join()


@pytest.mark.parametrize("argv, needle", [
    ([], "--rig udp://HOST:PORT is required"),
    (["--rig", "udp://127.0.0.1:9"], "--duration S is required"),
    (["--rig", "tcp://x:1", "--duration", "1"], "--rig must be udp://HOST:PORT"),
    (["--rig", "udp://127.0.0.1:9", "--duration", "-2"], "--duration must be a number"),
    (["--rig", "udp://127.0.0.1:9", "--duration", "1", "--watchdog", "0"], "--watchdog must"),
    (["--rig", "udp://127.0.0.1:9", "--duration", "1", "--residual"], "no residual agent"),
    (["--rig", "udp://127.0.0.1:9", "--duration", "1", "--log", "/nonexistent/x.csv"],
     "--log: cannot write"),
    (["--rig", "udp://127.0.0.1:99999", "--duration", "1", "--no-rt"], "port must be in"),
])
def test_bad_arguments_one_line(law: dict[str, Any], argv: list[str], needle: str) -> None:
    res = subprocess.run([str(law["exe"]), *argv], capture_output=True, text=True, timeout=30,
                         check=False)
    lines = [x for x in res.stderr.splitlines() if "error" in x or "stopped" in x]
    assert len(lines) == 1 and needle in lines[0], res.stderr
    assert res.returncode == 2
