r"""Tracking-error and torque-chattering metrics (docs/design.md §5).

All metrics are computed on the **true** joint angles ``q`` (not the Hall-sensor readings) at
the controller samples, per joint ``j`` (joint 1 = index 0, joint 2 = index 1).

**Window.** Only the samples with ``t[k] >= t_start`` are used (``t_start`` defaults to 0, so
the whole record; pass a larger value to leave out a start-up transient). If that window holds
``n_w`` samples at the controller period ``dt``, its duration is ``T = n_w * dt``: each torque
sample is held for one period (zero-order hold), so the window covers
``[t[k0], t[k0] + T)`` with ``t[k0]`` the first sample in it. The returned dict reports the
window as ``"t_start"`` (= ``t[k0]``, the time of the first sample used) and ``"duration"``
(= ``T``); say which window a figure or table uses. Samples before the window do not affect any
metric (the low-pass filter below is run on the window only).

With ``e = q_des - q`` and ``k`` running over the window's samples:

=======================  ==========================================================  ==========
key                      definition                                                  unit
=======================  ==========================================================  ==========
``rms_error``            :math:`\sqrt{\operatorname{mean}_k e_j[k]^2}`                rad
``max_error``            :math:`\max_k |e_j[k]|`                                      rad
``tv_rate``              :math:`\sum_k |\tau_j[k+1] - \tau_j[k]| / T`: the primary    N·m/s
                         chattering measure (total variation per second)
``hf_rms``               RMS of :math:`\tau_j - \mathrm{LP}(\tau_j)`, ``LP`` the       N·m
                         zero-phase 4th-order Butterworth low-pass at ``cutoff_hz``
                         (default 10 Hz): ``scipy.signal.butter(4, cutoff_hz,
                         fs=1/dt, output="sos")`` applied with ``sosfiltfilt``
                         (default odd padding) along time
``saturation_fraction``  fraction of samples with                                    1
                         :math:`|\tau_j[k]| \ge \tau_{\lim,j}(1 - 10^{-9})`; 0 when
                         ``tau_limit`` is None (no limit known)
``control_energy``       :math:`\sum_k \tau_j[k]^2\,dt = \int \tau_j^2\,dt`, exact   N²·m²·s
                         for the held (ZOH) torque
``rms_torque``           :math:`\sqrt{\operatorname{mean}_k \tau_j[k]^2}`            N·m
=======================  ==========================================================  ==========

Every metric is a float64 array of shape ``(..., 2)``: the inputs may carry leading batch axes
(e.g. ``(N_arms, n, 2)``), which are broadcast together and reduced in one compiled pass per
signal, the zero-phase filter included (scipy's ``sosfiltfilt`` algorithm, operation for
operation; ``tests/test_metrics.py`` compares the two), with no copy of strided records.

The metrics never contain NaN: a non-finite sample inside the window raises
:class:`ValueError` naming the argument (the simulator flags a divergence itself and truncates
the record before calling :func:`compute_metrics`), and so do finite samples so large that a
metric overflows float64 (|x| beyond about 1e150: the squares of the rms).
"""

from __future__ import annotations

import csv
import functools
import io
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy import signal

from .errors import InputError
from .jit import njit_lanes
from .validation import check_choice, check_finite_array, check_per_joint, check_real

__all__ = [
    "METRIC_KEYS",
    "METRIC_UNITS",
    "compute_metrics",
    "min_samples",
    "metrics_table",
    "metrics_to_jsonable",
]

METRIC_KEYS: tuple[str, ...] = (
    "rms_error",
    "max_error",
    "tv_rate",
    "hf_rms",
    "saturation_fraction",
    "control_energy",
    "rms_torque",
)
"""The per-joint metric names, in the order used by tables."""

METRIC_UNITS: dict[str, str] = {
    "rms_error": "rad",
    "max_error": "rad",
    "tv_rate": "N·m/s",
    "hf_rms": "N·m",
    "saturation_fraction": "1",
    "control_energy": "N²·m²·s",
    "rms_torque": "N·m",
}
"""Unit of each metric in :data:`METRIC_KEYS` (``"1"``: dimensionless)."""

_CSV_UNITS: dict[str, str] = {
    "rms_error": "rad",
    "max_error": "rad",
    "tv_rate": "N m/s",
    "hf_rms": "N m",
    "saturation_fraction": "1",
    "control_energy": "N^2 m^2 s",
    "rms_torque": "N m",
}

_UNIFORM_RTOL = 1e-9  # relative tolerance on the sample spacing
_SAT_RTOL = 1e-9  # |tau| >= limit * (1 - _SAT_RTOL) counts as saturated
_BUTTER_ORDER = 4


def _check_times(t: object) -> tuple[np.ndarray, float]:
    """``t`` as a 1-D float64 array and its sample period, after the uniformity check."""
    try:
        arr = np.asarray(t, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"t must be a numeric 1-D array, got {type(t).__name__}") from None
    if arr.ndim != 1:
        raise InputError(f"t must be a 1-D array of sample times, got shape {arr.shape}")
    n = arr.size
    if n < 2:
        raise InputError(f"t must hold at least 2 samples, got {n}")
    if not np.all(np.isfinite(arr)):
        raise InputError("t must contain only finite values (no NaN or inf)")
    dt = (arr[-1] - arr[0]) / (n - 1)
    steps = np.diff(arr)
    if not dt > 0.0 or np.any(steps <= 0.0):
        raise InputError("t must be strictly increasing")
    # Relative tolerance on the period, plus a few ulps of the largest time for large offsets.
    tol = _UNIFORM_RTOL * dt + 4.0 * float(np.spacing(np.max(np.abs(arr))))
    worst = float(np.max(np.abs(steps - dt)))
    if worst > tol:
        raise InputError(
            f"t must be uniformly spaced (to {_UNIFORM_RTOL:g} relative): its steps differ from "
            f"the mean period {dt:.6g} s by up to {worst:.3g} s"
        )
    return arr, float(dt)


def _check_signal(name: str, value: object, n: int) -> np.ndarray:
    """A float64 array of shape (..., n, 2); finiteness is checked later, on the window."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    if arr.ndim < 2 or arr.shape[-1] != 2 or arr.shape[-2] != n:
        raise InputError(
            f"{name} must have shape (..., n, 2) with n = len(t) = {n} samples and 2 joints, "
            f"got {arr.shape}"
        )
    return arr


def _check_tau_limit(tau_limit: object, batch_shape: tuple[int, ...]) -> np.ndarray | None:
    """``tau_limit`` broadcast to ``batch_shape + (2,)``, or None."""
    if tau_limit is None:
        return None
    if isinstance(tau_limit, str) or np.ndim(tau_limit) <= 1:  # type: ignore[arg-type]  # any object: np.ndim of a non-array is 0
        pair = check_per_joint("tau_limit", tau_limit, low=0.0, low_open=True)
        lim = np.asarray(pair, dtype=np.float64)
    else:
        lim = check_finite_array("tau_limit", tau_limit)
        if not np.all(lim > 0.0):
            raise InputError(f"tau_limit must be > 0 N·m everywhere, got a minimum {lim.min()!r}")
    try:
        return np.broadcast_to(lim, batch_shape + (2,))
    except ValueError:
        raise InputError(
            f"tau_limit of shape {lim.shape} does not broadcast to the per-arm shape "
            f"{batch_shape + (2,)} (batch shape + 2 joints)"
        ) from None


def _lowpass_sos(cutoff_hz: float, fs: float) -> np.ndarray:
    """The hf_rms low-pass (second-order sections), designed once per (cutoff, rate)."""
    return _lowpass_sos_cached(cutoff_hz, fs).copy()


@functools.lru_cache(maxsize=32)
def _lowpass_sos_cached(cutoff_hz: float, fs: float) -> np.ndarray:
    return signal.butter(_BUTTER_ORDER, cutoff_hz, fs=fs, output="sos")


@functools.lru_cache(maxsize=32)
def _lowpass_zi(cutoff_hz: float, fs: float) -> np.ndarray:
    """``scipy.signal.sosfilt_zi`` of the low-pass: its state at rest per unit input."""
    return signal.sosfilt_zi(_lowpass_sos_cached(cutoff_hz, fs))


# the order of the metrics in the compiled reduction's output
_COMPILED_ORDER = ("rms_error", "max_error", "tv_rate", "hf_rms", "saturation_fraction",
                   "control_energy", "rms_torque")


def _min_window(sos: np.ndarray) -> tuple[int, int]:
    """(minimum number of samples, padlen) for ``sosfiltfilt`` with its default padding."""
    # Same count as scipy.signal.sosfiltfilt: it needs more samples than padlen = 3 * ntaps.
    ntaps = 2 * sos.shape[0] + 1
    ntaps -= min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    padlen = 3 * ntaps
    return max(2, padlen + 1), padlen


def min_samples(dt: float = 1.25e-3, cutoff_hz: float = 10.0) -> int:
    """Fewest samples in a window that :func:`compute_metrics` accepts at period ``dt`` [s]."""
    return _min_window(_lowpass_sos(float(cutoff_hz), 1.0 / dt))[0]


_LANES = 16
"""Signals filtered side by side in :func:`_sosfilt_lanes` (each a chain of dependent
operations: side by side they fill the SIMD lanes and the pipeline)."""


@njit_lanes
def _sosfilt_lanes(sos, zi, x, m, backward):
    """scipy.signal.sosfilt on the first ``m`` columns of ``x`` (n, _LANES) in place, each
    column a signal, from the state ``zi`` times the column's first sample (its last with
    ``backward``, which filters the columns from the end, as sosfilt on ``x[::-1]``).

    Operation for operation scipy's own loop (transposed direct form II per section) on each
    column; the columns run in the inner loop, so the arithmetic of one signal does not depend
    on its neighbours."""
    ns = sos.shape[0]
    n = x.shape[0]
    z0 = np.empty((ns, _LANES))
    z1 = np.empty((ns, _LANES))
    first = n - 1 if backward else 0
    for s in range(ns):
        for c in range(m):
            z0[s, c] = zi[s, 0] * x[first, c]
            z1[s, c] = zi[s, 1] * x[first, c]
    for k in range(n):
        i = n - 1 - k if backward else k
        for s in range(ns):
            b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
            for c in range(m):
                xc = x[i, c]
                xn = b0 * xc + z0[s, c]
                z0[s, c] = b1 * xc - a1 * xn + z1[s, c]
                z1[s, c] = b2 * xc - a2 * xn
                x[i, c] = xn


@njit_lanes
def _window_metrics(q, qd, tau, k0, thr, sos, zi, padlen, dt, out):
    """The metrics of the windows ``[k0:]`` of (B, n, 2) records, in one pass per signal.

    ``out`` (7, B, 2) receives rms_error, max_error, tv_rate, hf_rms, saturation_fraction,
    control_energy, rms_torque (``thr`` (B, 2): the saturation threshold, or inf). ``hf_rms``
    runs ``scipy.signal.sosfiltfilt``'s algorithm (odd extension of ``padlen`` samples,
    steady-state start ``sosfilt_zi``, forward then backward) on :data:`_LANES` torque signals
    at a time. Returns 0, or 1, 2, 3 for the first non-finite sample found in q, q_des or tau.
    """
    n_w = q.shape[1] - k0
    duration = n_w * dt
    n_sig = 2 * q.shape[0]
    for c in range(n_sig):
        b, j = c // 2, c % 2
        se = 0.0
        me = 0.0
        tv = 0.0
        st = 0.0
        sat = 0
        for k in range(k0, k0 + n_w):
            qk, qdk, tk = q[b, k, j], qd[b, k, j], tau[b, k, j]
            if not np.isfinite(qk):
                return 1
            if not np.isfinite(qdk):
                return 2
            if not np.isfinite(tk):
                return 3
            e = qdk - qk
            se += e * e
            me = max(me, abs(e))
            st += tk * tk
            if k > k0:
                tv += abs(tk - tau[b, k - 1, j])
            if abs(tk) >= thr[b, j]:
                sat += 1
        out[0, b, j] = np.sqrt(se / n_w)
        out[1, b, j] = me
        out[2, b, j] = tv / duration
        out[4, b, j] = sat / n_w
        out[5, b, j] = st * dt
        out[6, b, j] = np.sqrt(st / n_w)
    ext = np.zeros((n_w + 2 * padlen, _LANES))
    hf = np.empty(_LANES)
    for g in range(0, n_sig, _LANES):
        m = min(_LANES, n_sig - g)
        for c in range(m):
            b, j = (g + c) // 2, (g + c) % 2
            x0 = tau[b, k0, j]
            x1 = tau[b, k0 + n_w - 1, j]
            for i in range(padlen):
                ext[i, c] = 2.0 * x0 - tau[b, k0 + padlen - i, j]
                ext[padlen + n_w + i, c] = 2.0 * x1 - tau[b, k0 + n_w - 2 - i, j]
            for k in range(n_w):
                ext[padlen + k, c] = tau[b, k0 + k, j]
        _sosfilt_lanes(sos, zi, ext, m, False)
        _sosfilt_lanes(sos, zi, ext, m, True)
        for c in range(m):
            b, j = (g + c) // 2, (g + c) % 2
            acc = 0.0
            for k in range(n_w):
                d = tau[b, k0 + k, j] - ext[padlen + k, c]
                acc += d * d
            hf[c] = acc
        for c in range(m):
            b, j = (g + c) // 2, (g + c) % 2
            out[3, b, j] = np.sqrt(hf[c] / n_w)
    return 0


def compute_metrics(
    t: np.ndarray | Sequence[float],
    q: np.ndarray,
    q_des: np.ndarray,
    tau: np.ndarray,
    *,
    tau_limit: float | Sequence[float] | np.ndarray | None = None,
    t_start: float = 0.0,
    cutoff_hz: float = 10.0,
) -> dict[str, Any]:
    """Tracking-error and chattering metrics of one or many runs (docs/design.md §5).

    Parameters
    ----------
    t
        Controller sample times [s], shape ``(n,)``, uniformly spaced (to 1e-9 relative) with
        period ``dt``.
    q, q_des
        True and desired joint angles [rad], shape ``(..., n, 2)``.
    tau
        Torque applied at each controller sample and held until the next [N·m], shape
        ``(..., n, 2)``. The batch axes ``...`` of ``q``, ``q_des`` and ``tau`` must broadcast.
    tau_limit
        Torque limit [N·m], > 0: a scalar, a per-joint pair, or an array broadcastable to
        ``(..., 2)`` (per-arm limits). None: no limit known, ``saturation_fraction`` is 0.
    t_start
        Start of the window [s], >= 0: the samples with ``t >= t_start`` are used (with a
        tolerance of 1e-9·dt for rounding in ``t``). The window must hold enough samples for
        the zero-phase filter of ``hf_rms`` (16 for the 4th-order Butterworth, i.e. 20 ms at
        800 Hz).
    cutoff_hz
        Cut-off of the low-pass that ``hf_rms`` removes [Hz], in (0, 1/(2 dt)).

    Returns
    -------
    dict
        The keys of :data:`METRIC_KEYS`, each a float64 array of shape ``(..., 2)`` (the
        broadcast batch shape, then the joint), plus ``"t_start"`` (time of the first sample
        in the window [s]) and ``"duration"`` (``T = n_w * dt`` [s]) as floats.

    Raises
    ------
    ValueError
        Naming the offending argument: non-uniform or too short ``t``, shapes that do not
        agree, NaN/inf inside the window, negative ``t_start``, a window too short for the
        filter, ``tau_limit <= 0``, ``cutoff_hz`` out of range.
    """
    t_arr, dt = _check_times(t)
    n = t_arr.size
    fs = 1.0 / dt
    cutoff = check_real("cutoff_hz", cutoff_hz, low=0.0, low_open=True)
    if cutoff >= 0.5 * fs:
        raise InputError(
            f"cutoff_hz must be below the Nyquist frequency 1/(2 dt) = {0.5 * fs:g} Hz, "
            f"got {cutoff:g}"
        )
    t0 = check_real("t_start", t_start, low=0.0)

    q_arr = _check_signal("q", q, n)
    qd_arr = _check_signal("q_des", q_des, n)
    tau_arr = _check_signal("tau", tau, n)
    try:
        batch = np.broadcast_shapes(q_arr.shape[:-2], qd_arr.shape[:-2], tau_arr.shape[:-2])
    except ValueError:
        raise InputError(
            f"the batch axes of q {q_arr.shape}, q_des {qd_arr.shape} and tau {tau_arr.shape} "
            f"do not broadcast together"
        ) from None
    limit = _check_tau_limit(tau_limit, batch)

    sos = _lowpass_sos(float(cutoff), float(fs))
    n_min, padlen = _min_window(sos)
    k0 = int(np.searchsorted(t_arr, t0 - _UNIFORM_RTOL * dt, side="left"))
    n_w = n - k0
    if n_w < n_min:
        need = (
            f"at least {n_min} samples ({n_min * dt:g} s at dt = {dt:g} s) are needed, because "
            f"the zero-phase filter of hf_rms (scipy sosfiltfilt, padlen {padlen}) needs more "
            f"than {padlen}"
        )
        if k0 > 0:
            raise InputError(
                f"t_start = {t0:g} s leaves {n_w} samples in the window (t runs to "
                f"{t_arr[-1]:g} s); {need}"
            )
        raise InputError(f"t holds only {n} samples; {need}")
    duration = n_w * dt

    # Flatten the (broadcast) batch axes; reshape copies only if the layout requires it.
    n_batch = math.prod(batch)
    full = batch + (n, 2)
    windows = {
        name: np.broadcast_to(arr, full).reshape(n_batch, n, 2)
        for name, arr in (("q", q_arr), ("q_des", qd_arr), ("tau", tau_arr))
    }
    thr = (np.full((n_batch, 2), np.inf) if limit is None
           else np.ascontiguousarray(limit.reshape(n_batch, 2) * (1.0 - _SAT_RTOL)))
    res = np.empty((len(_COMPILED_ORDER), n_batch, 2))
    code = _window_metrics(windows["q"], windows["q_des"], windows["tau"], k0, thr, sos,
                           _lowpass_zi(float(cutoff), float(fs)), padlen, dt, res)
    if code:
        name = ("q", "q_des", "tau")[code - 1]
        raise InputError(
            f"{name} contains NaN or inf inside the window t >= {t_arr[k0]:g} s; "
            f"the metrics would be undefined (truncate a diverged run first)"
        )
    out = {key: res[i] for i, key in enumerate(_COMPILED_ORDER)}
    windows = {name: arr[:, k0:] for name, arr in windows.items()}

    _check_no_overflow(out, windows)
    result: dict[str, Any] = {key: out[key].reshape(batch + (2,)) for key in METRIC_KEYS}
    result["t_start"] = float(t_arr[k0])
    result["duration"] = float(duration)
    return result


_ERROR_KEYS = ("rms_error", "max_error")


def _check_no_overflow(out: dict[str, np.ndarray], windows: dict[str, np.ndarray]) -> None:
    """Finite inputs whose squares or sums overflow float64 (|x| near 1e154 and beyond) give
    inf or NaN metrics: a ValueError naming the signal instead (the metrics never hold NaN)."""
    bad = [k for k in METRIC_KEYS if not np.isfinite(out[k]).all()]
    if not bad:
        return
    names = ["q", "q_des"] if any(k in _ERROR_KEYS for k in bad) else []
    if any(k not in _ERROR_KEYS for k in bad):
        names.append("tau")
    big = max(float(np.abs(windows[n]).max()) for n in names)
    raise InputError(f"{' and '.join(names)}: values up to {big:g} in magnitude overflow float64 "
                     f"in the metrics {bad}; rescale the signals (a simulated run never gets "
                     "there: it is flagged as diverged first)")


def _row_value(controller: str, metrics: Mapping[str, Any], key: str) -> np.ndarray:
    if key not in metrics:
        raise InputError(f"rows[{controller!r}] has no metric {key!r}")
    value = np.asarray(metrics[key], dtype=np.float64)
    if value.shape != (2,):
        raise InputError(
            f"rows[{controller!r}][{key!r}] must have shape (2,) (one arm, two joints), got "
            f"{value.shape}: select one arm or reduce over the batch axes first"
        )
    return value


def _window_of(metrics: Mapping[str, Any]) -> tuple[float, float] | None:
    if "t_start" in metrics and "duration" in metrics:
        return float(metrics["t_start"]), float(metrics["duration"])
    return None


def metrics_table(
    rows: Mapping[str, Mapping[str, Any]],
    keys: Sequence[str] = METRIC_KEYS,
    fmt: str = "markdown",
    *,
    precision: int = 4,
) -> str:
    """Format per-controller metric dicts as a Markdown table or CSV text.

    ``rows`` maps a controller name to the dict returned by :func:`compute_metrics` for one
    arm (every metric of shape ``(2,)``). There is one table row per (controller, joint) and
    one column per metric in ``keys`` (a subset of :data:`METRIC_KEYS`), with its unit in the
    header. ``fmt="markdown"`` rounds to ``precision`` significant digits and states the
    window(s) under the table; ``fmt="csv"`` writes full precision and adds ``t_start [s]``
    and ``duration [s]`` columns (empty when a dict has no window).
    """
    check_choice("fmt", fmt, ("markdown", "csv"))
    keys = tuple(keys)
    if not keys:
        raise InputError("keys must name at least one metric")
    for key in keys:
        if key not in METRIC_UNITS:
            raise InputError(f"keys must be drawn from {list(METRIC_KEYS)}, got {key!r}")
    if not rows:
        raise InputError("rows must hold at least one controller")
    digits = int(precision)
    if digits < 1:
        raise InputError(f"precision must be >= 1 significant digit, got {precision!r}")
    values = {
        str(name): np.stack([_row_value(str(name), m, key) for key in keys])
        for name, m in rows.items()
    }  # each (len(keys), 2)

    if fmt == "csv":
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(
            ["controller", "joint"]
            + [f"{key} [{_CSV_UNITS[key]}]" for key in keys]
            + ["t_start [s]", "duration [s]"]
        )
        for name, m in rows.items():
            window = _window_of(m)
            extra = ["", ""] if window is None else [repr(window[0]), repr(window[1])]
            for j in range(2):
                cells = [repr(float(v)) for v in values[str(name)][:, j]]
                writer.writerow([str(name), j + 1, *cells, *extra])
        return buf.getvalue()

    header = ["controller", "joint"] + [f"{key} [{METRIC_UNITS[key]}]" for key in keys]
    lines = [
        "| " + " | ".join(header) + " |",
        "|" + "|".join(["---", "---:"] + ["---:"] * len(keys)) + "|",
    ]
    for name in values:
        label = name.replace("|", "\\|")
        for j in range(2):
            cells = [f"{float(v):.{digits}g}" for v in values[name][:, j]]
            lines.append("| " + " | ".join([label, str(j + 1), *cells]) + " |")
    windows = {str(name): _window_of(m) for name, m in rows.items()}
    known = {name: w for name, w in windows.items() if w is not None}
    if known:
        lines.append("")
        if len(set(known.values())) == 1 and len(known) == len(windows):
            t0, dur = next(iter(known.values()))
            lines.append(f"Window: t ≥ {t0:g} s, duration {dur:g} s.")
        else:
            parts = [f"{name}: t ≥ {w[0]:g} s, duration {w[1]:g} s" for name, w in known.items()]
            lines.append("Windows: " + "; ".join(parts) + ".")
    return "\n".join(lines) + "\n"


def metrics_to_jsonable(m: Any) -> Any:
    """``m`` (a metrics dict, or a dict of them) with arrays as lists and numpy scalars as floats.

    The result can be passed to :func:`json.dumps` directly.
    """
    if isinstance(m, Mapping):
        return {str(k): metrics_to_jsonable(v) for k, v in m.items()}
    if isinstance(m, np.ndarray):
        return m.tolist()
    if isinstance(m, np.generic):
        return m.item()
    if isinstance(m, (list, tuple)):
        return [metrics_to_jsonable(v) for v in m]
    return m
