"""The simulator playing the rig over UDP (protocol v1, :mod:`twolink_gym.rig.protocol`).

:class:`RigServer` binds a UDP port, waits for a runner's HELLO, checks its periods, answers
START (the plant's start state, the periods, the mode) and then plays a :class:`~twolink_gym.
rig.plant.RigPlant`:

- **lockstep** (``lockstep=True``): the plant advances exactly one control period per TORQUE
  of the expected control index ``k``: the rig sends the Hall samples of ``(t_{k-1}, t_k]``
  in one SAMPLES message for ``k``, waits for TORQUE ``k``, applies it from ``t_k`` and
  steps to ``t_{k+1}``. A runner against it reproduces ``twolink simulate`` torque for torque.
  A TORQUE of an index already applied (a duplicate) is ignored; any other index is an
  ERROR (the lockstep is lost) and the rig stops.
- **real time** (default): the plant follows the rig's wall clock (``time.monotonic_ns``):
  one SAMPLES message per sensing instant, sent when the wall clock reaches it; a TORQUE is
  applied from the first plant tick after it arrived, whatever its index, so a late command
  acts late, as on a rig. The plant never runs ahead of the clock. A pause of this process
  longer than ``max_lag`` (the host's scheduling, not the rig's physics) shifts the rig's clock
  by the pause instead of running the plant through it unattended; the pauses are counted
  and reported.

The rig stops on the runner's final TORQUE (:data:`~twolink_gym.rig.protocol.FLAG_STOP`) or
its BYE, at ``duration`` seconds of plant time (BYE reason
:data:`~twolink_gym.rig.protocol.REASON_DONE`), when the simulated arm leaves the scenario's
limits (BYE :data:`~twolink_gym.rig.protocol.REASON_ARM_LOST`), when no message comes for
``idle_timeout`` seconds, and on Ctrl-C / SIGTERM (BYE
:data:`~twolink_gym.rig.protocol.REASON_INTERRUPTED`).

Faults (:class:`Faults`, ``--fault KIND=VALUE``): ``drop=P`` drops each SAMPLES message with
probability P; ``duplicate=P`` sends it twice; ``delay=MS`` sends it MS milliseconds late;
``stop-after=S`` sends no sample from plant time S on (the sensor went silent; the plant runs
on); ``nan-after=S`` sends NaN angles from S on; ``glitch-after=S`` adds
:data:`GLITCH` rad to q1 from S on (a sensor fault, far outside any end stop).

The log (``log=``) is the rig's own view, one row per TORQUE received, in the rig-log format
(:mod:`twolink_gym.riglog`) plus extra columns: ``t`` the plant time it was applied from [s],
``q1, q2`` the true angles then [rad], ``tau1, tau2`` the torque applied (after the actuator
limit) [N m], then ``dq1, dq2`` [rad/s], ``k``, ``recv_s`` the rig's wall clock when it
arrived [s since START], ``tau1_cmd, tau2_cmd`` as received, ``stop`` (1 on the final one).
"""

from __future__ import annotations

import gc
import math
import os
import select
import signal
import socket
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from types import FrameType
from typing import Any, TextIO

import numpy as np

from ..errors import InputError
from ..validation import check_int, check_real, check_seed
from . import protocol as P
from .plant import RigPlant, Sample

__all__ = ["Faults", "RigServer", "RigResult", "parse_faults", "FAULT_KINDS", "GLITCH",
           "LOG_COLUMNS"]

GLITCH = 10.0
"""What ``glitch-after`` adds to the sensed q1 [rad]."""

FAULT_KINDS = ("drop", "duplicate", "delay", "stop-after", "nan-after", "glitch-after")
"""The ``--fault`` kinds (module docstring)."""

LOG_COLUMNS = ("t", "q1", "q2", "tau1", "tau2", "dq1", "dq2", "k", "recv_s", "tau1_cmd",
               "tau2_cmd", "stop")
"""The columns of the rig's log (module docstring)."""


@dataclass(frozen=True)
class Faults:
    """Faults the rig injects (module docstring): probabilities in [0, 1], ``delay`` [s],
    the ``*_after`` plant times [s] (None: never); ``seed`` of the drop/duplicate draws."""

    drop: float = 0.0
    duplicate: float = 0.0
    delay: float = 0.0
    stop_after: float | None = None
    nan_after: float | None = None
    glitch_after: float | None = None
    seed: int = 0

    def __post_init__(self) -> None:
        for f in ("drop", "duplicate"):
            check_real(f, getattr(self, f), low=0.0, high=1.0)
        check_real("delay", self.delay, low=0.0, high=10.0)
        for f in ("stop_after", "nan_after", "glitch_after"):
            if getattr(self, f) is not None:
                check_real(f, getattr(self, f), low=0.0)
        check_seed("seed", self.seed, allow_none=False)

    @property
    def any(self) -> bool:
        """True when some fault is on."""
        return any(getattr(self, f.name) not in (0.0, None) for f in fields(self)
                   if f.name != "seed")


def parse_faults(items: Sequence[str], seed: int = 0, name: str = "--fault") -> Faults:
    """``["drop=0.1", "stop-after=2"]`` as :class:`Faults` (``delay`` given in ms)."""
    got: dict[str, Any] = {}
    for item in items:
        kind, eq, value = (s.strip() for s in str(item).partition("="))
        if not eq or kind not in FAULT_KINDS:
            raise InputError(f"{name}: {item!r} is not KIND=VALUE with KIND one of "
                             f"{list(FAULT_KINDS)}")
        try:
            x = float(value)
        except ValueError:
            raise InputError(f"{name}: {item!r}: {value!r} is not a number") from None
        key = kind.replace("-", "_")
        if key in got:
            raise InputError(f"{name}: {kind} given twice")
        if key in ("drop", "duplicate") and not 0.0 <= x <= 1.0:
            raise InputError(f"{name}: {kind} is a probability in [0, 1], got {value}")
        if key == "delay" and not 0.0 <= x <= 10000.0:
            raise InputError(f"{name}: delay is in ms, in [0, 10000], got {value}")
        if key.endswith("_after") and not (math.isfinite(x) and x >= 0.0):
            raise InputError(f"{name}: {kind} is a time in s, >= 0, got {value}")
        got[key] = x / 1000.0 if key == "delay" else x
    return Faults(**got, seed=seed)


@dataclass(frozen=True)
class RigResult:
    """How a :meth:`RigServer.serve` ended: ``exit_code`` (0: the runner stopped it or the
    duration ran out; 1: the arm was lost, the lockstep broke or the runner went silent; 130:
    interrupted), ``reason`` (one line), ``torques`` received, ``samples_sent``,
    ``plant_time`` [s]; ``pauses`` of the emulator's process that shifted its clock and the
    ``longest_pause`` [s] (real time)."""

    exit_code: int
    reason: str
    torques: int
    samples_sent: int
    plant_time: float
    pauses: int = 0
    longest_pause: float = 0.0


class _Stop(Exception):
    def __init__(self, code: int, reason: str) -> None:
        super().__init__(reason)
        self.code = code
        self.reason = reason


class RigServer:
    """A rig emulator on ``host:port`` (``port=0``: a free one, see :attr:`port`).

    ``scenario``, ``seed``, ``trajectory`` (its value at t = 0 is the plant's start, as in
    :func:`twolink_gym.simulate`), ``q0``/``dq0``: the plant (:class:`~twolink_gym.rig.
    plant.RigPlant`). ``lockstep``, ``duration`` [s of plant time; None: until the runner
    stops], ``faults``, ``log`` (a CSV path) and ``idle_timeout`` [s]: module docstring.
    ``max_lag`` [s]: in real time, when this process finds itself that far behind the wall
    clock (the host paused it: not the rig's physics), it shifts its clock by the lag instead
    of running the plant ahead unattended; :attr:`pauses` counts those, ``longest_pause`` [s]
    the longest. ``priority``: ask for SCHED_FIFO at this priority (1-99) while serving (the
    emulator's own pauses are then rarer; where not permitted it says so and serves as it
    is). ``say``: where status lines go (default: print, flushed).
    """

    def __init__(self, scenario: Any = "paper", *, port: int = 0, host: str = "127.0.0.1",
                 lockstep: bool = False, duration: float | None = None, seed: int = 0,
                 trajectory: Any = None, q0: Any = None, dq0: Any = None,
                 faults: Faults | None = None, log: str | os.PathLike[str] | None = None,
                 idle_timeout: float = 30.0, max_lag: float = 0.02, priority: int | None = None,
                 say: Callable[[str], None] | None = None) -> None:
        self.plant = RigPlant(scenario, seed=seed, trajectory=trajectory, q0=q0, dq0=dq0)
        if duration is not None:
            duration = check_real("duration", duration, low=0.0, low_open=True)
        self.duration = duration
        self.lockstep = bool(lockstep)
        self.faults = faults or Faults()
        self.idle_timeout = check_real("idle_timeout", idle_timeout, low=0.0, low_open=True)
        self.max_lag_ns = int(check_real("max_lag", max_lag, low=0.0, low_open=True) * 1e9)
        self.pauses = 0
        self.longest_pause = 0.0
        self.priority = None if priority is None else check_int("priority", priority, low=1,
                                                                 high=99)
        self.log_path = None if log is None else Path(log)
        self.say = say or (lambda s: print(s, flush=True))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind((host, int(port)))
        except OSError as exc:
            self.sock.close()
            raise InputError(f"port: cannot bind udp://{host}:{port}: "
                             f"{exc.strerror or exc}") from None
        self.host, self.port = self.sock.getsockname()[:2]
        self._rng = np.random.default_rng(self.faults.seed)
        self._seq = 0
        self._peer: Any = None
        self._t0 = 0
        self._queue: list[tuple[int, bytes]] = []  # delayed datagrams: (send at ns, bytes)
        self._log: TextIO | None = None
        self.torques = 0
        self.samples_sent = 0

    # --- sending -----------------------------------------------------------------------------

    def _now(self) -> int:
        return time.monotonic_ns() - self._t0

    def _send(self, data: bytes) -> None:
        try:
            self.sock.sendto(data, self._peer)
        except OSError:  # the runner's socket went away: nothing to tell
            pass

    def _next_seq(self) -> int:
        s = self._seq
        self._seq += 1
        return s

    def _send_samples(self, samples: list[Sample], k: int) -> None:
        f = self.faults
        out = []
        for t_ns, q1, q2 in samples:
            t = t_ns * 1e-9
            if f.stop_after is not None and t >= f.stop_after:
                continue
            if f.nan_after is not None and t >= f.nan_after:
                q1 = q2 = math.nan
            if f.glitch_after is not None and t >= f.glitch_after:
                q1 = q1 + GLITCH
            out.append((t_ns, q1, q2))
        if not out and samples:
            return
        if f.drop > 0.0 and self._rng.random() < f.drop:
            self._next_seq()  # a lost datagram: its number is used
            return
        copies = 2 if f.duplicate > 0.0 and self._rng.random() < f.duplicate else 1
        data = P.pack_samples(self._next_seq(), out, k, t_ns=self._now())
        self.samples_sent += len(out)
        for _ in range(copies):
            if f.delay > 0.0:
                self._queue.append((self._now() + int(f.delay * 1e9), data))
            else:
                self._send(data)

    def _flush_queue(self, all_now: bool = False) -> None:
        now = self._now()
        keep = []
        for at, data in self._queue:
            if all_now or at <= now:
                self._send(data)
            else:
                keep.append((at, data))
        self._queue = keep

    def _bye(self, reason: int, text: str, error: bool = False) -> None:
        if self._peer is not None:
            self._flush_queue(all_now=True)
            self._send(P.pack_bye(self._next_seq(), reason, text, error=error,
                                  t_ns=self._now()))

    # --- the log -------------------------------------------------------------------------------

    def _log_row(self, k: int, cmd: tuple[float, float], applied: np.ndarray, recv_ns: int,
                 stop: bool) -> None:
        if self._log is None:
            return
        x = self.plant.state
        vals = [self.plant.time, x[0], x[1], applied[0], applied[1], x[2], x[3]]
        row = ",".join(f"{v:.17g}" for v in vals)
        self._log.write(f"{row},{k},{recv_ns * 1e-9:.9f},{cmd[0]:.17g},{cmd[1]:.17g},"
                        f"{int(stop)}\n")

    # --- serving -------------------------------------------------------------------------------

    def _recv(self, timeout: float) -> tuple[P.Message | None, int]:
        """One message from the runner within ``timeout`` s (None on timeout), and when."""
        r, _, _ = select.select([self.sock], [], [], max(timeout, 0.0))
        if not r:
            return None, self._now()
        data, addr = self.sock.recvfrom(65536)
        at = self._now()
        if self._peer is not None and addr != self._peer:
            return None, at  # another sender: ignored
        try:
            return P.unpack(data), at
        except P.ProtocolError as exc:
            if self._peer is None:
                self._peer = addr
            self._bye(P.REASON_PROTOCOL, f"rig: {exc}", error=True)
            raise _Stop(1, f"a message the rig cannot read: {exc}") from None

    def _handshake(self) -> None:
        deadline = time.monotonic() + self.idle_timeout
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise _Stop(1, f"no HELLO within {self.idle_timeout:g} s")
            r, _, _ = select.select([self.sock], [], [], left)
            if not r:
                continue
            data, addr = self.sock.recvfrom(65536)
            try:
                m = P.unpack(data)
            except P.ProtocolError as exc:
                self._peer = addr
                self._bye(P.REASON_PROTOCOL, f"rig: {exc}", error=True)
                self._peer = None
                self.say(f"rig: refused a datagram from {addr[0]}:{addr[1]}: {exc}")
                continue
            if m.type != P.HELLO:
                continue
            self._peer = addr
            pl = self.plant
            if (m.control_ns, m.sense_ns) != (pl.control_ns, pl.sense_ns):
                text = (f"rig: periods control {m.control_ns} ns / sensing {m.sense_ns} ns are "
                        f"not this rig's {pl.control_ns} / {pl.sense_ns} ns")
                self._bye(P.REASON_PERIODS, text, error=True)
                self.say(text)
                self._peer = None
                continue
            return

    def serve(self) -> RigResult:
        """Serve one runner, from its HELLO to the end (module docstring)."""
        old = signal.getsignal(signal.SIGTERM)
        in_main = True

        def on_term(signum: int, frame: FrameType | None) -> None:
            raise KeyboardInterrupt

        try:
            signal.signal(signal.SIGTERM, on_term)
        except ValueError:  # not the main thread: no handler
            in_main = False
        if self.log_path is not None:
            self._log = open(self.log_path, "w", encoding="utf-8")
            self._log.write(",".join(LOG_COLUMNS) + "\n")
        try:
            try:
                if self.priority is not None:
                    try:
                        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                        self.say(f"rig: SCHED_FIFO priority {self.priority}")
                    except (OSError, AttributeError) as exc:
                        self.say(f"rig: could not get SCHED_FIFO ({exc}); serving without")
                if not self.lockstep:  # what exists now is never collected: shorter pauses
                    gc.collect()
                    gc.freeze()
                self._handshake()
                pl = self.plant
                self._t0 = time.monotonic_ns()
                self._send(P.pack_start(self._next_seq(), (float(pl.q0[0]), float(pl.q0[1])),
                                        (float(pl.dq0[0]), float(pl.dq0[1])), pl.control_ns,
                                        pl.sense_ns, self.lockstep, t_ns=0))
                self._send_samples([pl.sample()], 0)
                if self.lockstep:
                    self._lockstep()
                else:
                    self._realtime()
                raise _Stop(0, "done")
            except KeyboardInterrupt:
                self._bye(P.REASON_INTERRUPTED, "rig: interrupted")
                raise _Stop(130, "interrupted") from None
        except _Stop as stop:
            return RigResult(stop.code, stop.reason, self.torques, self.samples_sent,
                             self.plant.time, self.pauses, self.longest_pause)
        finally:
            if self._log is not None:
                self._log.close()
            self.sock.close()
            if in_main:
                signal.signal(signal.SIGTERM, old)

    def _end_checks(self) -> None:
        pl = self.plant
        if pl.lost is not None:
            self._bye(P.REASON_ARM_LOST, f"rig: the arm was lost at t = {pl.time:.4f} s: "
                                         f"{pl.lost}")
            raise _Stop(1, f"the arm was lost at t = {pl.time:.4f} s: {pl.lost}")
        if self.duration is not None and pl.time >= self.duration - 0.5 * pl.h:
            pl.set_torque((0.0, 0.0))
            self._bye(P.REASON_DONE, f"rig: the duration ({self.duration:g} s) is over")
            raise _Stop(0, f"the duration ({self.duration:g} s) is over")

    def _torque(self, m: P.Message, at: int) -> bool:
        """Apply a TORQUE; True when it is the final one."""
        cmd = m.tau
        if not (math.isfinite(cmd[0]) and math.isfinite(cmd[1])):
            cmd_use: tuple[float, float] = (0.0, 0.0)  # a rig refuses a non-finite command
        else:
            cmd_use = cmd
        applied = self.plant.set_torque((0.0, 0.0) if m.stop else cmd_use)
        self.torques += 1
        self._log_row(m.k, cmd, applied, at, m.stop)
        return m.stop

    def _other(self, m: P.Message) -> None:
        if m.type == P.BYE or m.type == P.ERROR:
            self.plant.set_torque((0.0, 0.0))
            raise _Stop(0, f"the runner said {m.name} ({m.reason}): {m.text}")

    def _lockstep(self) -> None:
        pl = self.plant
        expected = 0
        last: list[Sample] = [pl.sample()]
        while True:
            self._flush_queue()
            wait = self.idle_timeout
            if self._queue:
                wait = min(wait, max(0.0, (self._queue[0][0] - self._now()) * 1e-9))
            m, at = self._recv(wait)
            if m is None:
                if self._queue:
                    continue
                raise _Stop(1, f"no TORQUE for {self.idle_timeout:g} s")
            if m.type != P.TORQUE:
                self._other(m)
                continue
            if m.k < expected:
                continue  # a duplicate: already applied
            if m.k != expected:
                text = f"rig: TORQUE for control step {m.k}, expected {expected} (lockstep lost)"
                self._bye(P.REASON_PROTOCOL, text, error=True)
                raise _Stop(1, text)
            if self._torque(m, at):
                raise _Stop(0, "the runner stopped (zero torque)")
            last = pl.advance(pl.control_ticks)
            expected += 1
            self._end_checks()
            self._send_samples(last, expected)

    def _realtime(self) -> None:
        pl = self.plant
        next_sense = pl.sense_ticks
        last_msg = self._now()

        def advance_to(tick: int) -> None:
            nonlocal next_sense
            while pl.tick < tick:
                stop = min(tick, next_sense)
                got = pl.advance(stop - pl.tick)
                if got:
                    self._send_samples(got, 0)
                if pl.tick >= next_sense:
                    next_sense += pl.sense_ticks
                self._end_checks()

        def paused(now: int) -> bool:
            lag = now - next_sense * pl.h_ns
            if lag <= self.max_lag_ns:
                return False
            self._t0 += lag  # this process was paused (the host's): shift its clock
            self.pauses += 1
            self.longest_pause = max(self.longest_pause, lag * 1e-9)
            return True

        while True:
            self._flush_queue()
            now = self._now()
            due = next_sense * pl.h_ns
            if paused(now):
                continue
            if now >= due:
                advance_to(now // pl.h_ns)
                continue
            wait = due - now
            if self._queue:
                wait = min(wait, max(0, self._queue[0][0] - now))
            m, at = self._recv(wait * 1e-9)
            if m is None:
                if (at - last_msg) * 1e-9 > self.idle_timeout:
                    raise _Stop(1, f"no message from the runner for {self.idle_timeout:g} s")
                continue
            last_msg = at
            if m.type != P.TORQUE:
                self._other(m)
                continue
            if paused(at):
                at = self._now()
            advance_to(-(-at // pl.h_ns))  # the first plant tick at or after its arrival
            if self._torque(m, at):
                raise _Stop(0, "the runner stopped (zero torque)")
