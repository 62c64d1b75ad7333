r"""Logs of a run on a rig (or in the simulator): the input of ``twolink identify``.

The log format
--------------
A CSV file with one header row, SI units, one row per control step:

===============================  ==========================================================
column                           meaning
===============================  ==========================================================
``t`` [s]                        the control instants as the controller's clock wrote them,
                                 strictly increasing, one row per control period (late rows,
                                 clock drift and gaps are accepted: :mod:`twolink_gym.logtime`)
``q1``, ``q2`` [rad]             the **measured** angles the controller read at ``t`` (the
                                 simulator's ``q_meas``), from the upward vertical, joint 2
                                 relative to link 1 (docs/design.md §1); with ``zero="down"``
                                 ``q1`` from the hanging position
``tau1``, ``tau2`` [N m]         the torque applied from ``t`` to the next row, after any
                                 limit (the rollout's ``tau``)
``q1_des``, ``q2_des`` [rad]     optional: the reference at ``t``
``dq1_meas``, ``dq2_meas``       optional: the measured (filtered) speeds [rad/s]
===============================  ==========================================================

Optional columns come in pairs (both joints or neither). Other columns are ignored, with a
note in :attr:`RigLog.notes`. Lines starting with ``#`` are comments, skipped anywhere.
:func:`write_log` writes floats with 17 significant digits, so a log read back is the written
arrays bit for bit.

Reading conditions the log (:func:`condition_log`, :mod:`twolink_gym.logtime`): the period is
estimated from the regular steps; a segment with late (or early) rows is resampled onto a
uniform grid at that period, angles interpolated and the torque averaged over each grid step
as the rig held it; gaps (steps over 3 periods) cut the log into segments, and those too short
to fit are dropped. The :class:`RigLog` read has the longest segment as its arrays, every kept
segment in :meth:`RigLog.segments`, and what was done in :attr:`RigLog.conditioning`
(:class:`~twolink_gym.logtime.LogConditioning`). A log whose every step is regular is kept as
read.

Angle zero (``zero``): ``"up"`` (the default, the simulator's convention above) or ``"down"``:
``q1`` and ``q1_des`` measured from the hanging position, counted positive in the same sense
(the sense in which a positive ``tau1`` turns the link). Then ``q1_up = q1_down + pi`` (the
hanging arm is ``q1 = pi``), shifted by a whole turn if need be so that the median of ``q1``
lies in ``[-pi, pi]`` (a whole turn changes nothing in the dynamics and keeps the column
continuous); ``q2``, relative to link 1, and the speeds are unchanged.

:func:`read_log` refuses, with an :class:`~twolink_gym.errors.InputError` (a ``ValueError``)
naming the column or the data row (1-based, comments not counted): an empty file, a missing
required column (with the closest name present), a duplicated column, a cell that is not a
number, a row with NaN or inf, ``t`` not strictly increasing, ``t`` without a period (fewer
than half of its steps within 5 % of the median step), a log shorter than
:data:`MIN_DURATION` (2 s) or :data:`MIN_ROWS` (200 rows) -- or, cut at its gaps, no segment
that long -- the fit needs at least that, angles that look like degrees (any ``|q| > 3 pi`` or
a range over ``4 pi``, in the file's values), and, up front, a file over :data:`MAX_BYTES`
(2 GB) or :data:`MAX_ROWS` (2e7 rows). A log whose every row sits on the torque limit is
readable; whether it can be fitted is the fit's call.
"""

from __future__ import annotations

import csv
import dataclasses
import difflib
import math
import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .errors import InputError
from .files import atomic_output, input_file
from .logtime import MAX_JITTER, LogConditioning, TimePlan, plan_time, resample, robust_std

__all__ = ["RigLog", "read_log", "parse_columns", "write_log", "log_from_rollout", "check_log",
           "condition_log",
           "LogConditioning", "REQUIRED_COLUMNS", "OPTIONAL_COLUMNS", "MAX_JITTER",
           "MIN_DURATION", "MIN_ROWS", "MAX_ROWS", "MAX_BYTES", "ZEROS", "RESAMPLING"]

REQUIRED_COLUMNS = ("t", "q1", "q2", "tau1", "tau2")
"""Columns every log has: time [s], measured angles [rad], applied torques [N m]."""
OPTIONAL_COLUMNS = ("q1_des", "q2_des", "dq1_meas", "dq2_meas")
"""Columns a log may have, in pairs: reference angles [rad], measured speeds [rad/s]."""
MIN_DURATION = 2.0
"""Shortest log (or segment) [s] (rows times the period) the fit accepts."""
MIN_ROWS = 200
"""Fewest rows (of a log, or a segment) the fit accepts."""
MAX_ROWS = 20_000_000
"""Most rows :func:`read_log` reads (checked before parsing)."""
MAX_BYTES = 2_000_000_000
"""Largest file [bytes] :func:`read_log` reads (checked before parsing)."""
DEGREE_ABS = 1.5 * 2.0 * math.pi
"""An angle beyond this [rad] anywhere means the log is probably in degrees."""
DEGREE_RANGE = 4.0 * math.pi
"""A joint's range (max - min) beyond this [rad] means the log is probably in degrees."""
ZEROS = ("up", "down")
"""Where the log's angle zero is (module docstring): ``up`` the simulator's, ``down`` q1 from
the hanging position."""
RESAMPLING = ("angles, reference and speeds: the cubic through the 4 nearest rows; torque: the "
              "mean over each grid step of the torque held from row to row")
"""How a segment with late rows is resampled (:func:`twolink_gym.logtime.resample`)."""

_FMT = "%.17g"  # repr-exact: 17 significant digits round-trip every float64


def _pairs(name: str, value: Any, n: int, optional: bool) -> np.ndarray | None:
    if value is None and optional:
        return None
    arr = np.array(value, dtype=np.float64, copy=True, order="C")
    if arr.shape != (n, 2):
        raise InputError(f"RigLog.{name} must have shape ({n}, 2), got {arr.shape}")
    return arr


@dataclass(frozen=True, eq=False)
class RigLog:
    """One logged run, in the units of the log format (module docstring).

    ``t`` (n,) [s]; ``q`` (n, 2) measured angles [rad]; ``tau`` (n, 2) applied torque [N m],
    held from ``t[i]`` to ``t[i+1]``; optional ``q_des`` (n, 2) [rad] and ``dq_meas`` (n, 2)
    [rad/s]; ``source`` says where it came from (a path, or ``"<memory>"``), ``notes`` what
    reading it noticed (ignored columns, late rows, gaps). The arrays are float64 copies.

    A log read (or conditioned, :func:`condition_log`) also has ``conditioning``, the
    :class:`~twolink_gym.logtime.LogConditioning` of what reading did, and, when gaps cut it
    into several segments, ``parts``: every kept segment in time order, the arrays being the
    longest (:meth:`segments`). Building one checks shapes only.
    """

    t: np.ndarray
    q: np.ndarray
    tau: np.ndarray
    q_des: np.ndarray | None = None
    dq_meas: np.ndarray | None = None
    source: str = "<memory>"
    notes: tuple[str, ...] = field(default=())
    conditioning: LogConditioning | None = None
    parts: tuple[RigLog, ...] = field(default=())

    def __post_init__(self) -> None:
        t = np.array(self.t, dtype=np.float64, copy=True)
        if t.ndim != 1 or t.size < 2:
            raise InputError(f"RigLog.t must be a 1-D array of at least 2 times, got shape "
                             f"{t.shape}")
        n = t.size
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", _pairs("q", self.q, n, False))
        object.__setattr__(self, "tau", _pairs("tau", self.tau, n, False))
        object.__setattr__(self, "q_des", _pairs("q_des", self.q_des, n, True))
        object.__setattr__(self, "dq_meas", _pairs("dq_meas", self.dq_meas, n, True))
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "notes", tuple(str(x) for x in self.notes))
        if self.conditioning is not None and not isinstance(self.conditioning,
                                                            LogConditioning):
            raise InputError("RigLog.conditioning must be a LogConditioning or None, got "
                             f"{type(self.conditioning).__name__}")
        parts = tuple(self.parts)
        if not all(isinstance(p, RigLog) for p in parts):
            raise InputError("RigLog.parts must be RigLogs")
        object.__setattr__(self, "parts", parts)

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

    def segments(self) -> tuple[RigLog, ...]:
        """The log's segments, each with a uniform ``t``, in time order: ``parts`` when gaps
        cut the log, else the log itself."""
        return self.parts or (self,)

    def window(self, start: int, stop: int) -> RigLog:
        """Rows ``start`` to ``stop - 1`` (0-based, ``0 <= start``, ``start + 2 <= stop <=
        len``) as a new log with the same source, notes and conditioning (one segment)."""
        n = len(self)
        for nm, v in (("start", start), ("stop", stop)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise InputError(f"window {nm} must be an integer, got {v!r}")
        if not (0 <= start and start + 2 <= stop <= n):
            raise InputError(f"window must keep at least 2 of the {n} rows: 0 <= start, "
                             f"start + 2 <= stop <= {n}; got start={start}, stop={stop}")
        sl = slice(int(start), int(stop))
        return RigLog(t=self.t[sl], q=self.q[sl], tau=self.tau[sl],
                      q_des=None if self.q_des is None else self.q_des[sl],
                      dq_meas=None if self.dq_meas is None else self.dq_meas[sl],
                      source=self.source, notes=self.notes, conditioning=self.conditioning)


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


def _check_degrees(log: RigLog, name: str) -> None:
    angles = [("q1", log.q[:, 0]), ("q2", log.q[:, 1])]
    if log.q_des is not None:
        angles += [("q1_des", log.q_des[:, 0]), ("q2_des", log.q_des[:, 1])]
    for col, a in angles:
        big = np.abs(a) > DEGREE_ABS
        if big.any():
            i = int(np.argmax(big))
            raise InputError(f"{name}: column {col!r}, data row {i + 1} is {a[i]:.6g}: beyond "
                             f"3 pi rad, it looks like degrees; angles must be in rad")
        span = float(a.max() - a.min())
        if span > DEGREE_RANGE:
            raise InputError(f"{name}: column {col!r} spans {span:.6g} rad, over 4 pi: it "
                             f"looks like degrees; angles must be in rad")


def _zero_down(log: RigLog) -> tuple[RigLog, str]:
    """``log`` with ``q1`` (and ``q1_des``) from the hanging position turned into the
    simulator's: ``+ pi``, less a whole turn if that puts the median of ``q1`` in [-pi, pi]."""
    turns = round(float(np.median(log.q[:, 0]) + math.pi) / (2.0 * math.pi))
    shift = math.pi - 2.0 * math.pi * turns
    q = log.q.copy()
    q[:, 0] += shift
    q_des = None
    if log.q_des is not None:
        q_des = log.q_des.copy()
        q_des[:, 0] += shift
    cols = "q1 and q1_des" if q_des is not None else "q1"
    what = (f"{cols} from the hanging position (--zero down): {shift:+.6f} rad added "
            f"({'pi' if turns == 0 else f'pi - {2 * turns} pi'}; upward zero, docs/design.md "
            "§1); q2 relative to link 1, unchanged")
    return dataclasses.replace(log, q=q, q_des=q_des), what


def _piece(log: RigLog, a: int, b: int, grid: np.ndarray | None, period: float) -> RigLog:
    def cut(x: np.ndarray | None) -> np.ndarray | None:
        return None if x is None else x[a:b]

    if grid is None:
        return RigLog(t=log.t[a:b], q=log.q[a:b], tau=log.tau[a:b], q_des=cut(log.q_des),
                      dq_meas=cut(log.dq_meas), source=log.source)
    t = log.t[a:b]
    got = resample(t, grid, period,
                   angles={"q": log.q[a:b], "q_des": cut(log.q_des),
                           "dq_meas": cut(log.dq_meas)},
                   torques={"tau": log.tau[a:b]})
    return RigLog(t=grid, q=got["q"], tau=got["tau"], q_des=got["q_des"],
                  dq_meas=got["dq_meas"], source=log.source)


def _report(plan: TimePlan, log: RigLog, pieces: list[RigLog], zero: str,
            conversions: tuple[str, ...], ignored: tuple[str, ...]) -> LogConditioning:
    est = plan.period
    t = log.t
    steps = np.diff(t)
    nominal = max(round(est.value * 1e6), 1) * 1e-6
    regular = plan.kind == 0
    rel = steps[regular] / est.value - 1.0
    jitter_max = float(np.max(np.abs(rel))) if rel.size else 0.0
    late = plan.late
    return LogConditioning(
        rows=len(t), period=est.value, period_stderr=est.stderr, period_model=est.model,
        nominal_period=nominal, drift_ppm=(est.value / nominal - 1.0) * 1e6,
        drift_ppm_stderr=est.stderr / nominal * 1e6, jitter=robust_std(rel),
        jitter_max=jitter_max,
        late_rows=tuple(int(i) + 1 for i in late),
        late_steps=tuple(float(steps[i - 1] / est.value) for i in late),
        early_rows=tuple(int(i) + 1 for i in plan.early),
        gaps=tuple((int(i) + 1, float(steps[i - 1])) for i in plan.gaps),
        segments=tuple((a + 1, b) for a, b in plan.kept),
        segment_rows=tuple(len(p) for p in pieces),
        resampled=tuple(g is not None for g in plan.grids),
        dropped=tuple((a + 1, b) for a, b in plan.dropped),
        method=RESAMPLING if any(g is not None for g in plan.grids) else "",
        zero=zero, conversions=conversions, ignored_columns=ignored)


def _notes(cond: LogConditioning, longest: int) -> list[str]:
    notes = []
    if cond.ignored_columns:
        notes.append(f"ignored column(s) {list(cond.ignored_columns)}")
    notes += list(cond.conversions)
    if cond.late_rows or cond.early_rows:
        notes.append(f"column 't': {len(cond.late_rows)} late and {len(cond.early_rows)} early "
                     f"rows; resampled onto a uniform grid of {cond.period:.7g} s")
    if cond.gaps:
        a, b = cond.segments[longest]
        notes.append(f"column 't': {len(cond.gaps)} gap(s) cut the log into "
                     f"{len(cond.segments) + len(cond.dropped)} segments, {len(cond.dropped)} "
                     f"dropped as too short; the arrays are the longest kept, data rows {a}-{b}"
                     + (f" (RigLog.segments() has all {len(cond.segments)})"
                        if len(cond.segments) > 1 else ""))
    return notes


def condition_log(log: RigLog, name: str = "LOG", *, zero: str = "up",
                  ignored: tuple[str, ...] = ()) -> RigLog:
    """Check a log's content and condition its clock (module docstring); return the log read.

    ``zero``: ``"up"`` or ``"down"`` (module docstring). ``ignored``: the columns reading left
    out, for the report. Raises :class:`~twolink_gym.errors.InputError` naming ``name`` and the
    data row (1-based) for a non-finite value, ``t`` not strictly increasing or without a
    period, fewer than :data:`MIN_ROWS` rows or :data:`MIN_DURATION` seconds (in the longest
    segment), or angles in degrees. Returns a new :class:`RigLog`: the longest segment, with
    ``parts`` (when there are several), ``conditioning`` and ``notes``; a log whose every step
    is regular keeps its arrays bit for bit.
    """
    if not isinstance(log, RigLog):
        raise InputError(f"{name} must be a RigLog, got {type(log).__name__}")
    if zero not in ZEROS:
        raise InputError(f"zero must be one of {list(ZEROS)}, got {zero!r}")
    names, table = _columns(log)
    finite = np.isfinite(table)
    if not finite.all():
        row, col = np.argwhere(~finite)[0]
        raise InputError(f"{name}: data row {row + 1}, column {names[col]!r} is "
                         f"{float(table[row, col])!r}; every value must be finite (no NaN or "
                         "inf)")
    n = len(log)
    if n < MIN_ROWS:
        raise InputError(f"{name}: {n} rows; the fit needs at least {MIN_ROWS} rows and "
                         f"{MIN_DURATION:g} s")
    steps = np.diff(log.t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        raise InputError(f"{name}: column 't' must be strictly increasing; data row {i + 2} "
                         f"(t = {log.t[i + 1]!r} s) does not come after row {i + 1} "
                         f"(t = {log.t[i]!r} s)")
    plan = plan_time(log.t, name, min_rows=MIN_ROWS, min_duration=MIN_DURATION)
    _check_degrees(log, name)
    conversions: tuple[str, ...] = ()
    if zero == "down":
        log, what = _zero_down(log)
        conversions = (what,)
    pieces = [_piece(log, a, b, g, plan.period.value)
              for (a, b), g in zip(plan.kept, plan.grids, strict=True)]
    cond = _report(plan, log, pieces, zero, conversions, tuple(ignored))
    longest = int(np.argmax([len(p) for p in pieces]))
    notes = tuple(_notes(cond, longest))
    pieces = [dataclasses.replace(p, notes=notes, conditioning=cond) for p in pieces]
    return dataclasses.replace(pieces[longest], parts=tuple(pieces) if len(pieces) > 1 else ())


def check_log(log: RigLog, name: str = "LOG") -> RigLog:
    """:func:`condition_log` with the upward zero: check a log's content as :func:`read_log`
    does and return it conditioned (a regular log's arrays unchanged)."""
    return condition_log(log, name)


def _check_size(p: Path, where: str) -> None:
    size = p.stat().st_size
    if size == 0:
        raise InputError(f"{where} is empty; a log needs a header row "
                         f"({','.join(REQUIRED_COLUMNS)}) and data rows")
    if size > MAX_BYTES:
        raise InputError(f"{where} is {size / 1e9:.3g} GB, over the limit of "
                         f"{MAX_BYTES / 1e9:g} GB; cut it into windows")
    lines = 0
    with open(p, "rb") as f:
        while chunk := f.read(1 << 24):
            lines += chunk.count(b"\n")
            if lines > MAX_ROWS + 1:
                raise InputError(f"{where} has over {MAX_ROWS:.3g} rows, the limit; cut it "
                                 "into windows")


def _header(p: Path, where: str) -> tuple[list[str], int]:
    """The header's column names and the number of lines up to and including it."""
    with open(p, encoding="utf-8-sig", newline="") as f:
        for i, line in enumerate(f, 1):
            s = line.strip()
            if s and not s.startswith("#"):
                return [c.strip() for c in next(csv.reader([s]))], i
    raise InputError(f"{where} is empty (no header row); a log needs a header row "
                     f"({','.join(REQUIRED_COLUMNS)}) and data rows")


def _check_header(cols: list[str], where: str) -> None:
    seen = set()
    for c in cols:
        if c in seen:
            raise InputError(f"{where}: column {c!r} appears twice in the header")
        seen.add(c)
    missing = [c for c in REQUIRED_COLUMNS if c not in seen]
    if missing:
        hints = []
        spare = [c for c in cols if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS]
        for c in missing:
            near = [x for x in spare if x.lower() == c] or difflib.get_close_matches(
                c, spare, n=1, cutoff=0.5)
            hints.append(f"{c!r} (did you mean {near[0]!r}?)" if near else repr(c))
        raise InputError(f"{where}: missing required column(s) {', '.join(hints)}; the header "
                         f"must name {', '.join(REQUIRED_COLUMNS)} (SI units: s, rad, N m), got "
                         f"{cols[:12]}")
    for a, b in (("q1_des", "q2_des"), ("dq1_meas", "dq2_meas")):
        if (a in seen) != (b in seen):
            have, lack = (a, b) if a in seen else (b, a)
            raise InputError(f"{where}: column {have!r} needs {lack!r} too (optional columns "
                             "come in pairs)")


def _find_bad_cell(p: Path, skip: int, cols: list[str], where: str) -> InputError:
    """The first cell numpy could not read, as an InputError naming its row and column."""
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
                return InputError(f"{where}: data row {row} has {len(cells)} cells, the header "
                                  f"{len(cols)}")
            for c, cell in zip(cols, cells, strict=True):
                try:
                    float(cell)
                except ValueError:
                    return InputError(f"{where}: data row {row}, column {c!r}: "
                                      f"{cell.strip()!r} is not a number")
    return InputError(f"{where}: cannot be read as numbers")


def parse_columns(text: str, name: str = "--columns") -> dict[str, str]:
    """``"t=time,q1=pos_meas1"`` as ``{"time": "t", "pos_meas1": "q1"}``: the file's column
    for each of the format's (:data:`REQUIRED_COLUMNS`, :data:`OPTIONAL_COLUMNS`), for logs
    whose rig names its columns its own way.

    >>> parse_columns("t=time, tau1=tau_meas1")
    {'time': 't', 'tau_meas1': 'tau1'}
    """
    known = REQUIRED_COLUMNS + OPTIONAL_COLUMNS
    out: dict[str, str] = {}
    for item in (x.strip() for x in str(text).split(",")):
        ours, eq, theirs = (part.strip() for part in item.partition("="))
        if not eq or not ours or not theirs:
            raise InputError(f"{name}: {item!r} is not OURS=THEIRS (e.g. t=time,q1=pos1)")
        if ours not in known:
            raise InputError(f"{name}: {ours!r} is not a column of the format; the columns are "
                             f"{', '.join(known)}")
        if ours in out.values() or theirs in out:
            raise InputError(f"{name}: {item!r} names a column twice")
        out[theirs] = ours
    return out


def read_log(path: str | os.PathLike[str], name: str = "LOG", *, zero: str = "up",
             columns: dict[str, str] | None = None) -> RigLog:
    """Read a log in the format of the module docstring, check it and condition its clock.

    ``name`` is how the caller refers to the file (``"LOG"``, ``"--log"``) in messages;
    ``zero``: ``"up"`` (angles from the upward vertical) or ``"down"`` (``q1`` from the
    hanging position; module docstring). Late rows, clock drift and gaps are accepted and
    conditioned (:func:`condition_log`, :mod:`twolink_gym.logtime`); what was done is in the
    returned log's ``conditioning`` and ``notes``. Every refusal is an
    :class:`~twolink_gym.errors.InputError` naming ``name``, the file and the column or the
    data row (1-based; comment lines not counted) -- the full list is in the module docstring.
    Columns outside the format are ignored and listed in :attr:`RigLog.notes`. ``columns``
    renames the file's columns to the format's first (file's name -> format's name, as
    :func:`parse_columns` gives it): ``{"time": "t", "pos_meas1": "q1", ...}``; a column of the
    file that is renamed away is then ignored under its own name.
    """
    if zero not in ZEROS:
        raise InputError(f"zero must be one of {list(ZEROS)}, got {zero!r}")
    p = input_file(path, name)
    where = f"{name}: {str(p)!r}"
    try:
        _check_size(p, where)
        cols, skip = _header(p, where)
        if columns:
            absent = [c for c in columns if c not in cols]
            if absent:
                raise InputError(f"{where}: the columns to rename {absent} are not in its "
                                 f"header {cols[:12]}")
            taken = [c for c in cols if c in columns.values() and c not in columns]
            cols = [f"{c} (as in the file)" if c in taken else columns.get(c, c) for c in cols]
        _check_header(cols, where)
        try:
            with warnings.catch_warnings():  # no data rows: said below, not as a warning
                warnings.simplefilter("ignore", UserWarning)
                table = np.loadtxt(p, delimiter=",", skiprows=skip, comments="#", ndmin=2,
                                   dtype=np.float64, encoding="utf-8-sig")
        except ValueError:
            raise _find_bad_cell(p, skip, cols, where) from None
    except UnicodeDecodeError:
        raise InputError(f"{where} is not UTF-8 text") from None
    except OSError as exc:
        raise InputError(f"{where}: cannot read: {exc.strerror or exc}") from None
    if table.shape[0] == 0:
        raise InputError(f"{where} has a header but no data rows")
    if table.shape[1] != len(cols):
        raise InputError(f"{where}: rows have {table.shape[1]} cells, the header {len(cols)}")
    idx = {c: i for i, c in enumerate(cols)}

    def pair(a: str, b: str) -> np.ndarray:
        return table[:, [idx[a], idx[b]]]

    def maybe(a: str, b: str) -> np.ndarray | None:
        return pair(a, b) if a in idx else None

    ignored = tuple(c for c in cols if c not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS)
    if table.shape[0] < 2:
        raise InputError(f"{where}: {table.shape[0]} row; the fit needs at least {MIN_ROWS} "
                         f"rows and {MIN_DURATION:g} s")
    log = RigLog(t=table[:, idx["t"]], q=pair("q1", "q2"), tau=pair("tau1", "tau2"),
                 q_des=maybe("q1_des", "q2_des"), dq_meas=maybe("dq1_meas", "dq2_meas"),
                 source=str(p))
    return condition_log(log, where, zero=zero, ignored=ignored)


def write_log(path: str | os.PathLike[str], log: RigLog, name: str = "--log") -> Path:
    """Write ``log`` to ``path`` in the log format, atomically (:mod:`twolink_gym.files`).

    Columns ``t, q1, q2, tau1, tau2`` then ``q1_des, q2_des`` and ``dq1_meas, dq2_meas`` when
    the log has them; floats with 17 significant digits (:func:`read_log` gives back the same
    arrays, bit for bit). The folder must exist (``ValueError`` naming ``name``). Returns the
    path.
    """
    if not isinstance(log, RigLog):
        raise InputError(f"{name}: expected a RigLog, got {type(log).__name__}")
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
    Rollout`): ``t``, ``q = q_meas`` (what the controller read), ``tau`` (as commanded, after
    the limit; before a loop delay and the actuator's response, as a rig logs it), ``q_des``
    and ``dq_meas``."""
    for f in ("t", "q_meas", "tau", "q_des", "dq_meas"):
        if not hasattr(rollout, f):
            raise InputError(f"rollout must be a twolink_gym Rollout (no field {f!r})")
    ctrl = getattr(rollout, "controller", None)
    scen = getattr(rollout, "scenario", None)
    what = ", ".join(str(x) for x in (getattr(ctrl, "name", None), getattr(scen, "name", None))
                     if x)
    return RigLog(t=rollout.t, q=rollout.q_meas, tau=rollout.tau, q_des=rollout.q_des,
                  dq_meas=rollout.dq_meas, source=f"<simulate {what}>" if what else "<simulate>")
