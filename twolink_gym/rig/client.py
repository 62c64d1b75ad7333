"""A Python client of the rig protocol: drive a rig (real or :mod:`twolink_gym.rig.serve`)
from Python at the rig's own pace.

:class:`RigClient` is the runner's side of protocol v1 (:mod:`twolink_gym.rig.protocol`):
``start()`` sends HELLO and returns the rig's START; ``samples()`` waits for the next SAMPLES
message and returns its Hall samples; ``torque()`` sends a command; ``stop()`` sends the final
zero torque and BYE. Against a lockstep rig every ``torque(k, ...)`` is answered by the samples
of the next control period, so a loop of ``samples`` -> law -> ``torque`` runs the simulator at
whatever pace Python keeps (tests, fine-tuning an agent on the rig's terms); against a real-time
rig the samples come when the rig takes them.

:func:`drive` closes such a loop around a Python controller for ``n_steps`` control periods.
"""

from __future__ import annotations

import math
import select
import socket
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from . import protocol as P

__all__ = ["RigClient", "RigClosed", "DriveResult", "drive", "parse_rig_uri"]


class RigClosed(Exception):
    """The rig said BYE or ERROR (:attr:`message`), or went silent (``message`` None)."""

    def __init__(self, text: str, message: P.Message | None = None) -> None:
        super().__init__(text)
        self.message = message


def parse_rig_uri(uri: str, name: str = "rig") -> tuple[str, int]:
    """``udp://HOST:PORT`` as (HOST, PORT)."""
    text = str(uri)
    if not text.startswith("udp://"):
        raise InputError(f"{name} must be udp://HOST:PORT, got {text!r}")
    host, colon, port = text[len("udp://"):].rpartition(":")
    if not colon or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise InputError(f"{name} must be udp://HOST:PORT with a port in [1, 65535], got "
                         f"{text!r}")
    return host, int(port)


class RigClient:
    """The runner's side of the protocol, talking to the rig at ``uri`` (``udp://HOST:PORT``).

    ``control_ns`` and ``sense_ns`` are the periods this side runs at [ns] (the rig refuses
    others). Sequence numbers of what the rig sent are checked: :attr:`lost` counts the
    messages missing (gaps), :attr:`duplicates` and :attr:`reordered` those that came twice or
    late (both dropped).
    """

    def __init__(self, uri: str, control_ns: int, sense_ns: int, timeout: float = 5.0) -> None:
        self.host, self.port = parse_rig_uri(uri)
        self.control_ns = int(control_ns)
        self.sense_ns = int(sense_ns)
        self.timeout = float(timeout)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.connect((self.host, self.port))
        self._seq = 0
        self._last_seq: int | None = None
        self.lost = 0
        self.duplicates = 0
        self.reordered = 0
        self.start_message: P.Message | None = None

    def _next(self) -> int:
        s = self._seq
        self._seq += 1
        return s

    def _now(self) -> int:
        return time.monotonic_ns()

    def _recv(self, timeout: float) -> P.Message | None:
        end = time.monotonic() + timeout
        while True:
            left = end - time.monotonic()
            r, _, _ = select.select([self.sock], [], [], max(left, 0.0))
            if not r:
                return None
            try:
                data = self.sock.recv(65536)
            except ConnectionRefusedError:
                raise RigClosed(f"no rig at udp://{self.host}:{self.port}") from None
            m = P.unpack(data)
            if m.type in (P.BYE, P.ERROR):
                raise RigClosed(f"the rig said {m.name} ({m.reason}): {m.text}", m)
            if self._last_seq is not None:
                d = (m.seq - self._last_seq) & 0xFFFFFFFF
                if d == 0:
                    self.duplicates += 1
                    continue
                if d >= 0x80000000:
                    self.reordered += 1
                    continue
                self.lost += d - 1
            self._last_seq = m.seq
            return m

    def start(self) -> P.Message:
        """Send HELLO and return the rig's START (:class:`RigClosed` if it refuses)."""
        self.sock.send(P.pack_hello(self._next(), self.control_ns, self.sense_ns,
                                    t_ns=self._now()))
        m = self._recv(self.timeout)
        if m is None:
            raise RigClosed(f"no START from udp://{self.host}:{self.port} within "
                            f"{self.timeout:g} s")
        if m.type != P.START:
            raise RigClosed(f"expected START, got {m.name}", m)
        self.start_message = m
        return m

    def samples(self, timeout: float | None = None) -> P.Message:
        """The next SAMPLES message (:class:`RigClosed` on BYE/ERROR or after ``timeout``)."""
        t = self.timeout if timeout is None else timeout
        while True:
            m = self._recv(t)
            if m is None:
                raise RigClosed(f"no SAMPLES within {t:g} s")
            if m.type == P.SAMPLES:
                return m

    def torque(self, k: int, tau: tuple[float, float] | np.ndarray, stop: bool = False) -> None:
        """Send the command of control step ``k`` [N m]."""
        self.sock.send(P.pack_torque(self._next(), k, float(tau[0]), float(tau[1]), stop=stop,
                                     t_ns=self._now()))

    def stop(self, k: int, reason: int = 0, text: str = "done") -> None:
        """The final zero torque (step ``k``) and BYE."""
        self.torque(k, (0.0, 0.0), stop=True)
        self.sock.send(P.pack_bye(self._next(), reason, text, t_ns=self._now()))

    def close(self) -> None:
        """Close the socket."""
        self.sock.close()

    def __enter__(self) -> RigClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


ControlFn = Callable[[int, float, np.ndarray], np.ndarray]
"""``control(k, t, samples) -> tau``: ``samples`` (m, 2) [rad] the Hall angles received since
the last call, in time order; returns the command (2,) [N m]."""


@dataclass
class DriveResult:
    """What :func:`drive` did: ``tau`` (n, 2) the commands sent [N m], ``samples`` every
    (t_ns, q1, q2) received, ``steps`` control periods run, ``closed`` why the rig ended it
    early (None: it ran ``n_steps``)."""

    tau: np.ndarray
    samples: list[tuple[int, float, float]] = field(default_factory=list)
    steps: int = 0
    closed: str | None = None


def drive(client: RigClient, control: ControlFn, n_steps: int,
          init: Callable[[np.ndarray, np.ndarray], None] | None = None) -> DriveResult:
    """Run ``control`` against a lockstep rig for ``n_steps`` control periods: START (``init``
    gets its q0, dq0), then per step the samples, the command, and at the end the final zero
    torque and BYE. ``t = k T_c`` is passed as the control instant [s]."""
    start = client.start()
    if init is not None:
        init(np.array(start.q0), np.array(start.dq0))
    period = start.control_ns * 1e-9
    tau = np.full((n_steps, 2), math.nan)
    res = DriveResult(tau=tau)
    try:
        for k in range(n_steps):
            m = client.samples()
            res.samples.extend(m.samples)
            q = np.array([(a, b) for _, a, b in m.samples], dtype=np.float64).reshape(-1, 2)
            u = np.asarray(control(k, k * period, q), dtype=np.float64).reshape(2)
            client.torque(k, u)
            tau[k] = u
            res.steps = k + 1
        client.stop(n_steps)
    except RigClosed as exc:
        res.closed = str(exc)
    return res
