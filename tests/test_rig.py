"""The rig emulator (``twolink rig serve``), its protocol and the Python client.

- the protocol's packets round-trip and refuse what is not protocol v1;
- ``twolink rig serve --lockstep`` as a real subprocess on loopback, driven by the Python
  client with the exported C law (through ctypes), gives the built-in controller's run torque
  for torque: the rig's plant is the simulator's world;
- a runner with other periods, or of another protocol version, is refused with ERROR;
- faults change what the rig sends as documented; bad arguments get one line.
"""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest
from cc_util import require_compiler
from rig_process import read_csv, start_rig

from twolink_gym.commands import run_command
from twolink_gym.errors import InputError
from twolink_gym.export import CController, export_controller
from twolink_gym.export.loop import run_reference
from twolink_gym.rig import RigClient, RigClosed, drive, parse_faults
from twolink_gym.rig import protocol as P
from twolink_gym.rig.cli import COMMAND
from twolink_gym.trajectories import make_trajectory

require_compiler()

PERIODS = (1_250_000, 1_000_000)  # the built-in scenarios' control and sensing periods [ns]


def test_packets_round_trip() -> None:
    m = P.unpack(P.pack_hello(5, *PERIODS, t_ns=-3))
    assert (m.type, m.seq, m.control_ns, m.sense_ns, m.t_ns) == (P.HELLO, 5, *PERIODS, -3)
    m = P.unpack(P.pack_start(0, (1.0, 2.0), (3.0, -4.0), *PERIODS, True))
    assert (m.q0, m.dq0, m.lockstep) == ((1.0, 2.0), (3.0, -4.0), True)
    s = [(0, 0.5, -0.25), (1_000_000, np.nan, 1e300)]
    m = P.unpack(P.pack_samples(2**32 - 1, s, k=7))
    assert m.seq == 2**32 - 1 and m.k == 7 and m.samples[0] == s[0]
    assert np.isnan(m.samples[1][1]) and m.samples[1][2] == 1e300
    m = P.unpack(P.pack_torque(1, 2**40, -1.5, 2.5, stop=True))
    assert (m.k, m.tau, m.stop) == (2**40, (-1.5, 2.5), True)
    m = P.unpack(P.pack_bye(9, 4, "watchdog", error=True))
    assert (m.type, m.reason, m.text) == (P.ERROR, 4, "watchdog")
    raw = P.pack_torque(0, 0, 0.0, 0.0)
    # the layout of docs/deploy.md: the 24-byte header, little-endian
    assert raw[:4] == b"TWLK" and struct.unpack_from("<HH", raw, 4) == (1, P.TORQUE)
    assert len(raw) == 24 + 24 and P.HEADER_SIZE == 24


@pytest.mark.parametrize("data, needle", [
    (b"TWLK", "shorter than the 24-byte header"),
    (b"XXXX" + bytes(20), "magic"),
    (struct.pack("<IHHIIq", P.MAGIC, 2, P.TORQUE, 0, 0, 0) + bytes(24), "version 2"),
    (struct.pack("<IHHIIq", P.MAGIC, 1, 99, 0, 0, 0), "unknown message type 99"),
    (struct.pack("<IHHIIq", P.MAGIC, 1, P.TORQUE, 0, 0, 0) + bytes(23), "expected 24"),
    (struct.pack("<IHHIIq", P.MAGIC, 1, P.SAMPLES, 0, 0, 0) + struct.pack("<HHI", 2, 0, 0)
     + bytes(24), "expected 56"),
])
def test_bad_packets_are_refused(data: bytes, needle: str) -> None:
    with pytest.raises(P.ProtocolError, match=needle):
        P.unpack(data)


@pytest.fixture(scope="module")
def law(tmp_path_factory: pytest.TempPathFactory) -> CController:
    ex = export_controller("ncsmc", None, "uncertain", tmp_path_factory.mktemp("law"))
    return CController(ex.build())


def test_lockstep_rig_is_the_simulator(law: CController, tmp_path) -> None:
    """The exported law driven through ``twolink rig serve --lockstep`` (a subprocess) gives
    the built-in NCSMC's torques on the same world, bit for bit."""
    rig = start_rig("--lockstep", "--scenario", "uncertain", "--seed", "7", "--log",
                    str(tmp_path / "rig.csv"))
    traj = make_trajectory(None)
    h, ticks = 250e-6, 5

    def control(k: int, t: float, q: np.ndarray) -> np.ndarray:
        for s in q:
            law.sense(s)
        qd, dqd, ddqd = traj.evaluate((k * ticks) * h)  # the kernel's t = tick h
        return law.control(qd, dqd, ddqd)

    n = 2400  # 3 s
    with RigClient(rig.uri, *PERIODS) as client:
        run = drive(client, control, n, init=law.init)
    code, out, err = rig.finish()
    assert run.closed is None and run.steps == n
    assert code == 0, out + err
    assert "the runner stopped" in out
    ref = run_reference("ncsmc", "uncertain", 7, None, n * 1.25e-3)
    np.testing.assert_array_equal(run.tau, ref.tau[0])
    # every sample of the sensor: t = 0 and each 1 ms, in order
    t_ns = np.array([s[0] for s in run.samples])
    np.testing.assert_array_equal(t_ns, np.arange(len(t_ns)) * 1_000_000)
    log, _ = read_csv(tmp_path / "rig.csv")
    assert len(log["k"]) == n + 1 and log["stop"][-1] == 1 and log["tau1"][-1] == 0.0
    np.testing.assert_array_equal(np.c_[log["tau1"], log["tau2"]][:n], ref.tau[0])
    np.testing.assert_array_equal(np.c_[log["q1"], log["q2"]][:n], ref.q[0])  # true angles


def test_rig_refuses_other_periods_and_versions() -> None:
    rig = start_rig("--lockstep", "--idle-timeout", "3")
    with RigClient(rig.uri, 1_000_000, 1_000_000, timeout=3) as client:
        with pytest.raises(RigClosed, match="periods control 1000000 ns") as info:
            client.start()
        assert info.value.message is not None
        assert info.value.message.reason == P.REASON_PERIODS
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(3)
        bad = bytearray(P.pack_hello(0, *PERIODS))
        bad[4:6] = struct.pack("<H", 2)
        s.sendto(bytes(bad), ("127.0.0.1", rig.port))
        m = P.unpack(s.recv(1000))
        assert m.type == P.ERROR and m.reason == P.REASON_PROTOCOL and "version 2" in m.text
    with RigClient(rig.uri, *PERIODS) as client:  # still serving: a good runner starts
        assert client.start().lockstep
        client.stop(0)
    code, out, _ = rig.finish()
    assert code == 0 and "refused a datagram" in out


def test_faults_as_documented(law: CController) -> None:
    rig = start_rig("--lockstep", "--fault", "nan-after=0.01", "--fault", "stop-after=0.02",
                    "--idle-timeout", "3")
    with RigClient(rig.uri, *PERIODS, timeout=1.0) as client:
        run = drive(client, lambda k, t, q: np.zeros(2), 40)
    code, out, _ = rig.finish()
    assert run.closed is not None and "no SAMPLES" in run.closed  # silent from 20 ms on
    t = np.array([s[0] for s in run.samples]) * 1e-9
    q = np.array([s[1:] for s in run.samples])
    assert t.max() < 0.02 and np.isfinite(q[t < 0.01]).all() and np.isnan(q[t >= 0.01]).all()
    assert code == 1 and "no TORQUE" in out


def test_parse_faults() -> None:
    f = parse_faults(["drop=0.5", "delay=20", "glitch-after=1"])
    assert (f.drop, f.delay, f.glitch_after, f.any) == (0.5, 0.02, 1.0, True)
    for bad, needle in (("drop=2", "probability"), ("jam=1", "KIND=VALUE"),
                        ("delay=x", "not a number"), ("stop-after=-1", ">= 0")):
        with pytest.raises(InputError, match=needle):
            parse_faults([bad])


@pytest.mark.parametrize("argv, needle", [
    (["serve"], "--port"),
    (["serve", "--port", "70000"], "--port"),
    (["serve", "--port", "0", "--scenario", "nope"], "--scenario must be one of"),
    (["serve", "--port", "0", "--fault", "drop=3"], "--fault: drop is a probability"),
    (["serve", "--port", "0", "--duration", "-1"], "--duration"),
    (["serve", "--port", "0", "--scenario", "ideal"], "exact sensing"),
])
def test_bad_arguments_one_line(argv: list[str], needle: str, capsys) -> None:
    code = run_command(COMMAND, argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2
    assert needle in err[-1] and len([x for x in err if "error" in x]) == 1
