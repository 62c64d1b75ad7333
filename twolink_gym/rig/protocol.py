r"""The rig protocol, version 1: the one Python definition of its packets (docs/deploy.md).

One UDP datagram per message, little-endian, every message starting with the 24-byte header

=======  ======  ====  ===========================================================
offset   field   type  meaning
=======  ======  ====  ===========================================================
0        magic   u32   :data:`MAGIC` = 0x4B4C5754 (the bytes ``TWLK`` on the wire)
4        version u16   :data:`VERSION` = 1
6        type    u16   :data:`HELLO`, :data:`START`, :data:`SAMPLES`, :data:`TORQUE`,
                       :data:`BYE` or :data:`ERROR`
8        seq     u32   the sender's message counter: 0 for its first message, +1 for
                       each message it sends (of any type), wrapping at 2**32
12       flags   u32   :data:`FLAG_STOP` on the final TORQUE (zero torque); else 0
16       t_ns    i64   the sender's clock [ns] when it sent the message
=======  ======  ====  ===========================================================

and then the payload of its type:

- ``HELLO`` (runner -> rig, the start): ``control_ns`` i64, ``sense_ns`` i64, the runner's
  control and sensing periods [ns]; the rig refuses (``ERROR``) periods that are not its own.
- ``START`` (rig -> runner): ``q0`` f64[2] [rad], ``dq0`` f64[2] [rad/s] (the plant's start),
  ``control_ns`` i64, ``sense_ns`` i64, ``lockstep`` u32 (1: the plant advances one control
  period per TORQUE), ``pad`` u32.
- ``SAMPLES`` (rig -> runner): ``count`` u16, ``pad`` u16, ``k`` u32 (lockstep: the control
  step these samples are for; real time: 0), then ``count`` x (``t_ns`` i64 the sampling
  instant on the plant's clock [ns], ``q1``, ``q2`` f64 the sensed angles [rad]). In lockstep
  one message per control period holds that period's Hall samples (those of
  ``(t_{k-1}, t_k]``; at k = 0 the one at t = 0); in real time one message per sensing
  instant holds one sample.
- ``TORQUE`` (runner -> rig): ``k`` u64 the control index, ``tau1``, ``tau2`` f64 [N m], held
  until the next; :data:`FLAG_STOP` marks the final one (zero torque: the runner stopped).
- ``BYE`` / ``ERROR`` (either side): ``reason`` u32 (the runner's exit code, or one of the
  ``REASON_*`` of the rig), ``length`` u16, ``pad`` u16, then ``length`` bytes of UTF-8 text
  (at most :data:`MAX_TEXT`).

>>> pack_torque(3, 7, 1.5, -2.0, t_ns=10)[:4]
b'TWLK'
>>> m = unpack(pack_torque(3, 7, 1.5, -2.0, t_ns=10))
>>> (m.type == TORQUE, m.seq, m.k, m.tau)
(True, 3, 7, (1.5, -2.0))
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field

from ..errors import InputError

__all__ = ["MAGIC", "VERSION", "HEADER", "HEADER_SIZE", "HELLO", "START", "SAMPLES", "TORQUE",
           "BYE", "ERROR", "TYPE_NAMES", "FLAG_STOP", "MAX_TEXT", "MAX_SAMPLES",
           "REASON_DONE", "REASON_PROTOCOL", "REASON_PERIODS", "REASON_ARM_LOST",
           "REASON_INTERRUPTED", "Message", "ProtocolError", "pack_hello", "pack_start",
           "pack_samples", "pack_torque", "pack_bye", "unpack"]

MAGIC = 0x4B4C5754
"""The first four bytes of every message (``TWLK`` as little-endian bytes)."""
VERSION = 1
"""The protocol version this module speaks; a message of another version is refused."""

HEADER = struct.Struct("<IHHIIq")
"""magic u32, version u16, type u16, seq u32, flags u32, t_ns i64."""
HEADER_SIZE = HEADER.size
assert HEADER_SIZE == 24

HELLO, START, SAMPLES, TORQUE, BYE, ERROR = 1, 2, 3, 4, 5, 6
TYPE_NAMES = {HELLO: "HELLO", START: "START", SAMPLES: "SAMPLES", TORQUE: "TORQUE",
              BYE: "BYE", ERROR: "ERROR"}
"""Message type -> its name."""

FLAG_STOP = 1
"""TORQUE flag: the runner's last command, zero torque."""

MAX_TEXT = 200
"""Longest text of a BYE or ERROR [bytes]."""
MAX_SAMPLES = 64
"""Most samples in one SAMPLES message."""

REASON_DONE = 0
"""BYE reason: the run's duration is over."""
REASON_PROTOCOL = 100
"""ERROR reason: a message the receiver cannot use (version, type, size, control index)."""
REASON_PERIODS = 101
"""ERROR reason: the runner's periods are not the rig's."""
REASON_ARM_LOST = 102
"""BYE reason: the simulated arm left its limits (the simulator's stop)."""
REASON_INTERRUPTED = 103
"""BYE reason: the rig process was interrupted."""

_HELLO = struct.Struct("<qq")
_START = struct.Struct("<4dqqII")
_SAMPLES = struct.Struct("<HHI")
_SAMPLE = struct.Struct("<qdd")
_TORQUE = struct.Struct("<Qdd")
_BYE = struct.Struct("<IHH")


class ProtocolError(InputError):
    """A datagram that is not a message of this protocol version."""


@dataclass(frozen=True)
class Message:
    """One decoded message: the header fields and the payload's, by type (others default).

    ``samples``: ((t_ns, q1, q2), ...) of a SAMPLES; ``q0``, ``dq0`` of a START; ``k`` the
    control index of a TORQUE (or of a lockstep SAMPLES); ``tau`` of a TORQUE;
    ``control_ns``, ``sense_ns`` of a HELLO or START; ``reason``, ``text`` of a BYE/ERROR.
    """

    type: int
    seq: int
    flags: int
    t_ns: int
    control_ns: int = 0
    sense_ns: int = 0
    q0: tuple[float, float] = (0.0, 0.0)
    dq0: tuple[float, float] = (0.0, 0.0)
    lockstep: bool = False
    k: int = 0
    samples: tuple[tuple[int, float, float], ...] = field(default=())
    tau: tuple[float, float] = (0.0, 0.0)
    reason: int = 0
    text: str = ""

    @property
    def name(self) -> str:
        """The type's name (``"TORQUE"``)."""
        return TYPE_NAMES.get(self.type, str(self.type))

    @property
    def stop(self) -> bool:
        """A TORQUE with :data:`FLAG_STOP`: the runner's final, zero command."""
        return bool(self.flags & FLAG_STOP)


def _header(kind: int, seq: int, flags: int, t_ns: int) -> bytes:
    return HEADER.pack(MAGIC, VERSION, kind, seq & 0xFFFFFFFF, flags, t_ns)


def pack_hello(seq: int, control_ns: int, sense_ns: int, *, t_ns: int = 0) -> bytes:
    """A HELLO: the runner's control and sensing periods [ns]."""
    return _header(HELLO, seq, 0, t_ns) + _HELLO.pack(control_ns, sense_ns)


def pack_start(seq: int, q0: tuple[float, float], dq0: tuple[float, float], control_ns: int,
               sense_ns: int, lockstep: bool, *, t_ns: int = 0) -> bytes:
    """A START: the plant's start [rad, rad/s], the rig's periods [ns], lockstep or not."""
    return _header(START, seq, 0, t_ns) + _START.pack(float(q0[0]), float(q0[1]),
                                                      float(dq0[0]), float(dq0[1]), control_ns,
                                                      sense_ns, int(bool(lockstep)), 0)


def pack_samples(seq: int, samples: list[tuple[int, float, float]], k: int = 0, *,
                 t_ns: int = 0) -> bytes:
    """A SAMPLES: ``samples`` = [(t_ns, q1, q2), ...] (at most :data:`MAX_SAMPLES`)."""
    if len(samples) > MAX_SAMPLES:
        raise InputError(f"samples: at most {MAX_SAMPLES} per message, got {len(samples)}")
    body = b"".join(_SAMPLE.pack(int(t), float(a), float(b)) for t, a, b in samples)
    return (_header(SAMPLES, seq, 0, t_ns) + _SAMPLES.pack(len(samples), 0, k & 0xFFFFFFFF)
            + body)


def pack_torque(seq: int, k: int, tau1: float, tau2: float, *, stop: bool = False,
                t_ns: int = 0) -> bytes:
    """A TORQUE: control index ``k``, torques [N m]; ``stop`` sets :data:`FLAG_STOP`."""
    return (_header(TORQUE, seq, FLAG_STOP if stop else 0, t_ns)
            + _TORQUE.pack(k, float(tau1), float(tau2)))


def pack_bye(seq: int, reason: int, text: str, *, error: bool = False, t_ns: int = 0) -> bytes:
    """A BYE (or an ERROR with ``error=True``): a reason code and a short text."""
    raw = text.encode("utf-8")[:MAX_TEXT]
    return (_header(ERROR if error else BYE, seq, 0, t_ns) + _BYE.pack(reason, len(raw), 0)
            + raw)


def unpack(data: bytes) -> Message:
    """Decode one datagram; :class:`ProtocolError` for a wrong magic, version, type or size."""
    if len(data) < HEADER_SIZE:
        raise ProtocolError(f"datagram of {len(data)} bytes, shorter than the "
                            f"{HEADER_SIZE}-byte header")
    magic, version, kind, seq, flags, t_ns = HEADER.unpack_from(data)
    if magic != MAGIC:
        raise ProtocolError(f"magic 0x{magic:08X}, expected 0x{MAGIC:08X}")
    if version != VERSION:
        raise ProtocolError(f"protocol version {version}, this side speaks {VERSION}")
    body = data[HEADER_SIZE:]
    head = {"type": kind, "seq": seq, "flags": flags, "t_ns": t_ns}

    def need(st: struct.Struct, extra: int = 0) -> None:
        if len(body) != st.size + extra:
            raise ProtocolError(f"{TYPE_NAMES.get(kind, kind)} payload of {len(body)} bytes, "
                                f"expected {st.size + extra}")

    if kind == HELLO:
        need(_HELLO)
        c, s = _HELLO.unpack(body)
        return Message(**head, control_ns=c, sense_ns=s)
    if kind == START:
        need(_START)
        a, b, c, d, cn, sn, lock, _ = _START.unpack(body)
        return Message(**head, q0=(a, b), dq0=(c, d), control_ns=cn, sense_ns=sn,
                       lockstep=bool(lock))
    if kind == SAMPLES:
        if len(body) < _SAMPLES.size:
            raise ProtocolError(f"SAMPLES payload of {len(body)} bytes, shorter than "
                                f"{_SAMPLES.size}")
        count, _, k = _SAMPLES.unpack_from(body)
        need(_SAMPLES, count * _SAMPLE.size)
        samples = tuple(_SAMPLE.unpack_from(body, _SAMPLES.size + i * _SAMPLE.size)
                        for i in range(count))
        return Message(**head, k=k, samples=samples)
    if kind == TORQUE:
        need(_TORQUE)
        k, t1, t2 = _TORQUE.unpack(body)
        return Message(**head, k=k, tau=(t1, t2))
    if kind in (BYE, ERROR):
        if len(body) < _BYE.size:
            raise ProtocolError(f"{TYPE_NAMES[kind]} payload of {len(body)} bytes, shorter "
                                f"than {_BYE.size}")
        reason, n, _ = _BYE.unpack_from(body)
        need(_BYE, n)
        text = body[_BYE.size:].decode("utf-8", errors="replace")
        return Message(**head, reason=reason, text=text)
    raise ProtocolError(f"unknown message type {kind}")
