r"""Logs of a run on a rig (or in the simulator): the input of ``twolink identify``.

The log format
--------------
A CSV file with one header row, SI units, one row per control step:

===============================  ==========================================================
column                           meaning
===============================  ==========================================================
``t`` [s]                        the control instants, strictly increasing, a regular step
                                 (jitter up to :data:`MAX_JITTER` = 5 % of the median step)
``q1``, ``q2`` [rad]             the **measured** angles the controller read at ``t`` (the
                                 simulator's ``q_meas``), from the upward vertical, joint 2
                                 relative to link 1 (docs/design.md §1)
``tau1``, ``tau2`` [N m]         the torque applied from ``t`` to the next row, after any
                                 limit (the rollout's ``tau``)
``q1_des``, ``q2_des`` [rad]     optional: the reference at ``t``
``dq1_meas``, ``dq2_meas``       optional: the measured (filtered) speeds [rad/s]
===============================  ==========================================================

Optional columns come in pairs (both joints or neither). Other columns are ignored, with a
note in :attr:`RigLog.notes`. Lines starting with ``#`` are comments, skipped anywhere.
:func:`write_log` writes floats with 17 significant digits, so a log read back is the written
arrays bit for bit.

:func:`read_log` refuses, with a ``ValueError`` naming the column or the data row (1-based,
comments not counted): an empty file, a missing required column (with the closest name
present), a duplicated column, a cell that is not a number, a row with NaN or inf, ``t`` not
strictly increasing, a step more than 5 % away from the median step, a log shorter than
:data:`MIN_DURATION` (2 s) or :data:`MIN_ROWS` (200 rows) -- the fit needs at least that --,
angles that look like degrees (any ``|q| > 3 pi`` or a range over ``4 pi``), and, up front, a
file over :data:`MAX_BYTES` (2 GB) or :data:`MAX_ROWS` (2e7 rows). A log whose every row sits
on the torque limit is readable; whether it can be fitted is the fit's call.
"""

from __future__ import annotations

import csv
import difflib
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .files import atomic_output, input_file

__all__ = ["RigLog", "read_log", "write_log", "log_from_rollout", "check_log",
           "REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "MAX_JITTER", "MIN_DURATION", "MIN_ROWS",
           "MAX_ROWS", "MAX_BYTES"]

REQUIRED_COLUMNS = ("t", "q1", "q2", "tau1", "tau2")
"""Columns every log has: time [s], measured angles [rad], applied torques [N m]."""
OPTIONAL_COLUMNS = ("q1_des", "q2_des", "dq1_meas", "dq2_meas")
"""Columns a log may have, in pairs: reference angles [rad], measured speeds [rad/s]."""
MAX_JITTER = 0.05
"""Largest allowed deviation of a step from the median step, as a fraction of it."""
MIN_DURATION = 2.0
"""Shortest log [s] (rows times the median step) the fit accepts."""
MIN_ROWS = 200
"""Fewest rows the fit accepts."""
MAX_ROWS = 20_000_000
"""Most rows :func:`read_log` reads (checked before parsing)."""
MAX_BYTES = 2_000_000_000
"""Largest file [bytes] :func:`read_log` reads (checked before parsing)."""
DEGREE_ABS = 1.5 * 2.0 * math.pi
"""An angle beyond this [rad] anywhere means the log is probably in degrees."""
DEGREE_RANGE = 4.0 * math.pi
"""A joint's range (max - min) beyond this [rad] means the log is probably in degrees."""

_FMT = "%.17g"  # repr-exact: 17 significant digits round-trip every float64


def _pairs(name: str, value: Any, n: int, optional: bool) -> np.ndarray | None:
    if value is None and optional:
        return None
    arr = np.array(value, dtype=np.float64, copy=True, order="C")
    if arr.shape != (n, 2):
        raise ValueError(f"RigLog.{name} must have shape ({n}, 2), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class RigLog:
    """One logged run, in the units of the log format (module docstring).

    ``t`` (n,) [s]; ``q`` (n, 2) measured angles [rad]; ``tau`` (n, 2) applied torque [N m],
    held from ``t[i]`` to ``t[i+1]``; optional ``q_des`` (n, 2) [rad] and ``dq_meas`` (n, 2)
    [rad/s]; ``source`` says where it came from (a path, or ``"<memory>"``), ``notes`` what
    reading it noticed (ignored columns). The arrays are float64 copies. Building one checks
    shapes only; :func:`check_log` checks the content as :func:`read_log` does.
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    q_des: np.ndarray | None = None
    dq_meas: np.ndarray | None = None
    source: str = "<memory>"
    notes: tuple[str, ...] = field(default=())

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64, copy=True)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"RigLog.t must be a 1-D array of at least 2 times, got shape "
                             f"{t.shape}")
        n = t.size
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", _pairs("q", self.q, n, False))
        object.__setattr__(self, "tau", _pairs("tau", self.tau, n, False))
        object.__setattr__(self, "q_des", _pairs("q_des", self.q_des, n, True))
        object.__setattr__(self, "dq_meas", _pairs("dq_meas", self.dq_meas, n, True))
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "notes", tuple(str(x) for x in self.notes))

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """The median step of ``t`` [s]: the control period."""
        return float(np.median(np.diff(self.t)))

    @property
    def duration(self) -> float:
        """Rows times the median step [s] (the last torque is held for one step)."""
        return len(self) * self.dt

    def window(self, start: int, stop: int) -> RigLog:
        """Rows ``start`` to ``stop - 1`` (0-based, ``0 <= start``, ``start + 2 <= stop <=
        len``) as a new log with the same source and notes."""
        n = len(self)
        for nm, v in (("start", start), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise ValueError(f"window {nm} must be an integer, got {v!r}")
        if not (0 <= start and start + 2 <= stop <= n):
            raise ValueError(f"window must keep at least 2 of the {n} rows: 0 <= start, "
                             f"start + 2 <= stop <= {n}; got start={start}, stop={stop}")
        sl = slice(int(start), int(stop))
        return RigLog(t=self.t[sl], q=self.q[sl], tau=self.tau[sl],
                      q_des=None if self.q_des is None else self.q_des[sl],
                      dq_meas=None if self.dq_meas is None else self.dq_meas[sl],
                      source=self.source, notes=self.notes)


def _columns(log: RigLog) -> tuple[list[str], np.ndarray]:
    names = list(REQUIRED_COLUMNS)
    blocks = [log.t[:, None], log.q, log.tau]
    if log.q_des is not None:
        names += ["q1_des", "q2_des"]
        blocks.append(log.q_des)
    if log.dq_meas is not None:
        names += ["dq1_meas", "dq2_meas"]
        blocks.append(log.dq_meas)
    return names, np.hstack(blocks)


def check_log(log: RigLog, name: str = "LOG") -> RigLog:
    """Check a log's content as :func:`read_log` does (module docstring); return it.

    ``ValueError`` naming ``name`` and the data row (1-based) for a non-finite value, ``t``
    not strictly increasing, a step more than :data:`MAX_JITTER` (5 %) from the median step,
    fewer than :data:`MIN_ROWS` rows or :data:`MIN_DURATION` seconds, or angles in degrees.
    """
    if not isinstance(log, RigLog):
        raise ValueError(f"{name} must be a RigLog, got {type(log).__name__}")
    names, table = _columns(log)
    finite = np.isfinite(table)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise ValueError(f"{name}: data row {row + 1}, column {names[col]!r} is "
                         f"{float(table[row, col])!r}; every value must be finite")
    n = len(log)
    if n < MIN_ROWS:
        raise ValueError(f"{name}: {n} rows; the fit needs at least {MIN_ROWS} rows and "
                         f"{MIN_DURATION:g} s")
    steps = np.diff(log.t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise ValueError(f"{name}: column 't' must be strictly increasing; data row {i + 2} "
                         f"(t = {log.t[i + 1]!r} s) does not come after row {i + 1} "
                         f"(t = {log.t[i]!r} s)")
    dt = float(np.median(steps))
    off = np.abs(steps - dt) > MAX_JITTER * dt
    if off.any():
        i = int(np.argmax(off))
        raise ValueError(f"{name}: column 't' must be regular (one row per control step, "
                         f"jitter up to {MAX_JITTER:.0%} of the median step {dt:.6g} s): the "
                         f"step to data row {i + 2} is {steps[i]:.6g} s")
    if n * dt < MIN_DURATION:
        raise ValueError(f"{name}: the log covers {n * dt:.4g} s; the fit needs at least "
                         f"{MIN_DURATION:g} s and {MIN_ROWS} rows")
    angles = [("q1", log.q[:, 0]), ("q2", log.q[:, 1])]
    if log.q_des is not None:
        angles += [("q1_des", log.q_des[:, 0]), ("q2_des", log.q_des[:, 1])]
    for col, a in angles:
        big = np.abs(a) > DEGREE_ABS
        if big.any():
            i = int(np.argmax(big))
            raise ValueError(f"{name}: column {col!r}, data row {i + 1} is {a[i]:.6g}: beyond "
                             f"3 pi rad, it looks like degrees; angles must be in rad")
        span = float(a.max() - a.min())
        if span > DEGREE_RANGE:
            raise ValueError(f"{name}: column {col!r} spans {span:.6g} rad, over 4 pi: it "
                             f"looks like degrees; angles must be in rad")
    return log


def _check_size(p: Path, where: str) -> None:
    size = p.stat().st_size
    if size == 0:
        raise ValueError(f"{where} is empty; a log needs a header row "
                         f"({','.join(REQUIRED_COLUMNS)}) and data rows")
    if size > MAX_BYTES:
        raise ValueError(f"{where} is {size / 1e9:.3g} GB, over the limit of "
                         f"{MAX_BYTES / 1e9:g} GB; cut it into windows")
    lines = 0
    with open(p, "rb") as f:
        while chunk := f.read(1 << 24):
            lines += chunk.count(b"\n")
            if lines > MAX_ROWS + 1:
                raise ValueError(f"{where} has over {MAX_ROWS:.3g} rows, the limit; cut it "
                                 "into windows")


def _header(p: Path, where: str) -> tuple[list[str], int]:
    """The header's column names and the number of lines up to and including it."""
    with open(p, encoding="utf-8-sig", newline="") as f:
        for i, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                return [c.strip() for c in next(csv.reader([s]))], i
    raise ValueError(f"{where} is empty (no header row); a log needs a header row "
                     f"({','.join(REQUIRED_COLUMNS)}) and data rows")


def _check_header(cols: list[str], where: str) -> None:
    seen = set()
    for c in cols:
        if c in seen:
            raise ValueError(f"{where}: column {c!r} appears twice in the header")
        seen.add(c)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        hints = []
        spare = [c for c in cols if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
        for c in missing:
            near = [x for x in spare if x.lower() == c] or difflib.get_close_matches(
                c, spare, n=1, cutoff=0.5)
            hints.append(f"{c!r} (did you mean {near[0]!r}?)" if near else repr(c))
        raise ValueError(f"{where}: missing required column(s) {', '.join(hints)}; the header "
                         f"must name {', '.join(REQUIRED_COLUMNS)} (SI units: s, rad, N m), got "
                         f"{cols[:12]}")
    for a, b in (("q1_des", "q2_des"), ("dq1_meas", "dq2_meas")):
        if (a in seen) != (b in seen):
            have, lack = (a, b) if a in seen else (b, a)
            raise ValueError(f"{where}: column {have!r} needs {lack!r} too (optional columns "
                             "come in pairs)")


def _find_bad_cell(p: Path, skip: int, cols: list[str], where: str) -> ValueError:
    """The first cell numpy could not read, as a ValueError naming its row and column."""
    with open(p, encoding="utf-8-sig", newline="") as f:
        for _ in range(skip):
            f.readline()
        row = 0
        for line in f:
            s = line.strip()
            if not s or s.startswith("#"):
                continue
            row += 1
            cells = next(csv.reader([s]))
            if len(cells) != len(cols):
                return ValueError(f"{where}: data row {row} has {len(cells)} cells, the header "
                                  f"{len(cols)}")
            for c, cell in zip(cols, cells, strict=True):
                try:
                    float(cell)
                except ValueError:
                    return ValueError(f"{where}: data row {row}, column {c!r}: {cell.strip()!r}"
                                      " is not a number")
    return ValueError(f"{where}: cannot be read as numbers")


def read_log(path: str | os.PathLike[str], name: str = "LOG") -> RigLog:
    """Read and check a log in the format of the module docstring.

    ``name`` is how the caller refers to the file (``"LOG"``, ``"--log"``) in messages. Steps
    of ``t`` may jitter by up to :data:`MAX_JITTER` (5 %) of the median step; larger ones are
    refused. Every refusal is a ``ValueError`` naming ``name``, the file and the column or the
    data row (1-based; comment lines not counted) -- the full list is in the module docstring.
    Columns outside the format are ignored and listed in :attr:`RigLog.notes`.
    """
    p = input_file(path, name)
    where = f"{name}: {str(p)!r}"
    try:
        _check_size(p, where)
        cols, skip = _header(p, where)
        _check_header(cols, where)
        try:
            with warnings.catch_warnings():  # no data rows: said below, not as a warning
                warnings.simplefilter("ignore", UserWarning)
                table = np.loadtxt(p, delimiter=",", skiprows=skip, comments="#", ndmin=2,
                                   dtype=np.float64, encoding="utf-8-sig")
        except ValueError:
            raise _find_bad_cell(p, skip, cols, where) from None
    except UnicodeDecodeError:
        raise ValueError(f"{where} is not UTF-8 text") from None
    except OSError as exc:
        raise ValueError(f"{where}: cannot read: {exc.strerror or exc}") from None
    if table.shape[0] == 0:
        raise ValueError(f"{where} has a header but no data rows")
    if table.shape[1] != len(cols):
        raise ValueError(f"{where}: rows have {table.shape[1]} cells, the header {len(cols)}")
    idx = {c: i for i, c in enumerate(cols)}
    finite = np.isfinite(table)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise ValueError(f"{where}: data row {row + 1}, column {cols[col]!r} is "
                         f"{float(table[row, col])!r}; every value must be finite (no NaN or "
                         "inf)")

    def pair(a: str, b: str) -> np.ndarray:
        return table[:, [idx[a], idx[b]]]

    def maybe(a: str, b: str) -> np.ndarray | None:
        return pair(a, b) if a in idx else None

    ignored = [c for c in cols if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
    notes = (f"ignored column(s) {ignored}",) if ignored else ()
    if table.shape[0] < 2:
        raise ValueError(f"{where}: {table.shape[0]} row; the fit needs at least {MIN_ROWS} "
                         f"rows and {MIN_DURATION:g} s")
    log = RigLog(t=table[:, idx["t"]], q=pair("q1", "q2"), tau=pair("tau1", "tau2"),
                 q_des=maybe("q1_des", "q2_des"), dq_meas=maybe("dq1_meas", "dq2_meas"),
                 source=str(p), notes=notes)
    return check_log(log, where)


def write_log(path: str | os.PathLike[str], log: RigLog, name: str = "--log") -> Path:
    """Write ``log`` to ``path`` in the log format, atomically (:mod:`twolink_gym.files`).

    Columns ``t, q1, q2, tau1, tau2`` then ``q1_des, q2_des`` and ``dq1_meas, dq2_meas`` when
    the log has them; floats with 17 significant digits (:func:`read_log` gives back the same
    arrays, bit for bit). The folder must exist (``ValueError`` naming ``name``). Returns the
    path.
    """
    if not isinstance(log, RigLog):
        raise ValueError(f"{name}: expected a RigLog, got {type(log).__name__}")
    names, table = _columns(log)
    row = ",".join([_FMT] * len(names)) + "\n"
    target = Path(path)
    with atomic_output(target, name=name) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(",".join(names) + "\n")
        for i in range(0, table.shape[0], 65536):  # a few times faster than np.savetxt
            f.write("".join(row % tuple(r) for r in table[i:i + 65536].tolist()))
    return target


def log_from_rollout(rollout: Any) -> RigLog:
    """The log a rig would have recorded of a simulated run (:class:`~twolink_gym.rollout.
    Rollout`): ``t``, ``q = q_meas`` (what the controller read), ``tau`` (applied, after the
    limit), ``q_des`` and ``dq_meas``."""
    for f in ("t", "q_meas", "tau", "q_des", "dq_meas"):
        if not hasattr(rollout, f):
            raise ValueError(f"rollout must be a twolink_gym Rollout (no field {f!r})")
    ctrl = getattr(rollout, "controller", None)
    scen = getattr(rollout, "scenario", None)
    what = ", ".join(str(x) for x in (getattr(ctrl, "name", None), getattr(scen, "name", None))
                     if x)
    return RigLog(t=rollout.t, q=rollout.q_meas, tau=rollout.tau, q_des=rollout.q_des,
                  dq_meas=rollout.dq_meas, source=f"<simulate {what}>" if what else "<simulate>")
