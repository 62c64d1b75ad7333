"""Input checks shared by every public entry point of ``twolink_gym``, ``tuning`` and ``agents``.

Every check raises :class:`~twolink_gym.errors.InputError` (a :class:`ValueError`) naming the
argument and its allowed range, so that a bad
gain, a NaN or a wrong shape is caught where it enters rather than deep inside the kernel. The
``*_arg`` functions make argparse ``type=`` callables from the same checks, so that a flag and
the library argument behind it are refused with the same words (argparse adds the flag's name).

>>> check_int("n_arms", 4, low=1)
4
>>> check_real("duration", 0.0, low=0.0, low_open=True)
Traceback (most recent call last):
    ...
twolink_gym.errors.InputError: duration must be in (0, inf], got 0.0
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence

import numpy as np

from .errors import InputError

__all__ = ["check_finite_array", "check_per_joint", "check_real", "check_choice", "check_int",
           "check_seed", "check_fields", "SEED_HIGH", "int_arg", "real_arg", "seed_arg"]

SEED_HIGH = 2**63
"""Seeds are integers in [0, SEED_HIGH): what numpy's ``SeedSequence`` takes, kept to int64."""


def check_real(
    name: str,
    value: object,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a float after checking it is finite and inside the given interval.

    Strings and booleans are rejected (a gain of ``"1"`` or ``True`` is a mistake, not a number).
    """
    if isinstance(value, (str, bytes, bool, np.bool_)):
        raise InputError(f"{name} must be a real number, got {value!r}")
    try:
        x = float(value)  # type: ignore[arg-type]  # any object: float() itself refuses
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a real number, got {value!r}") from None
    lo = "(" if low_open else "["
    hi = ")" if high_open else "]"
    rng = f"{lo}{low:g}, {high:g}{hi}"
    if not math.isfinite(x):
        raise InputError(f"{name} must be finite and in {rng}, got {x!r}")
    if (x < low) or (low_open and x == low) or (x > high) or (high_open and x == high):
        raise InputError(f"{name} must be in {rng}, got {x!r}")
    return x


def check_per_joint(
    name: str,
    value: object,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    low_open: bool = False,
) -> tuple[float, float]:
    """A scalar (both joints) or a pair (joint 1, joint 2), each checked with :func:`check_real`."""
    if isinstance(value, str):
        raise InputError(f"{name} must be a number or a pair of numbers, got {value!r}")
    if isinstance(value, (Sequence, np.ndarray)):
        arr = np.asarray(value, dtype=object).ravel()
        if arr.size != 2 or np.ndim(value) != 1:
            raise InputError(
                f"{name} must be a scalar or a per-joint pair of shape (2,), got shape "
                f"{np.shape(value)}"
            )
        a = check_real(f"{name}[0]", arr[0], low=low, high=high, low_open=low_open)
        b = check_real(f"{name}[1]", arr[1], low=low, high=high, low_open=low_open)
        return (a, b)
    x = check_real(name, value, low=low, high=high, low_open=low_open)
    return (x, x)


def check_finite_array(name: str, value: object, shape_tail: tuple[int, ...] = ()) -> np.ndarray:
    """A float64 array whose trailing dimensions equal ``shape_tail``, with no NaN or inf."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array, got {type(value).__name__}") from None
    if shape_tail and arr.shape[arr.ndim - len(shape_tail):] != shape_tail:
        raise InputError(
            f"{name} must have shape (..., {', '.join(map(str, shape_tail))}), got {arr.shape}"
        )
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} must contain only finite values (no NaN or inf)")
    return arr


def check_choice(name: str, value: object, choices: Sequence[str]) -> str:
    """``value`` must be one of ``choices`` (strings)."""
    if not isinstance(value, str) or value not in choices:
        raise InputError(f"{name} must be one of {sorted(choices)}, got {value!r}")
    return value


def _int_range(low: int, high: int | None) -> str:
    return f">= {low}" if high is None else f"in [{low}, {high}]"


def check_int(name: str, value: object, *, low: int = 0, high: int | None = None) -> int:
    """An integer (not a bool, not a float) in ``[low, high]`` (``high=None``: no upper bound).

    The message gives the range: ``n_trials must be an integer >= 1, got 0``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise InputError(f"{name} must be an integer {_int_range(low, high)}, got {value!r}")
    v = int(value)
    if v < low or (high is not None and v > high):
        raise InputError(f"{name} must be an integer {_int_range(low, high)}, got {v}")
    return v


def check_seed(name: str, value: object, *, allow_none: bool = True) -> int | None:
    """A seed: an integer (not a bool) in [0, 2**63), or None (fresh entropy) if allowed.

    numpy's ``SeedSequence`` rejects negative entropy only when it draws, and a world without
    uncertainty never draws: so every entry point checks its seeds here, up front.
    """
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        extra = ", or None" if allow_none else ""
        raise InputError(f"{name} must be an integer in [0, 2**63){extra}, got {value!r}")
    v = int(value)
    if not 0 <= v < SEED_HIGH:
        raise InputError(f"{name} must be an integer in [0, 2**63), got {v}")
    return v


def check_fields(name: str, changes: object, allowed: Sequence[str]) -> None:
    """``changes`` (keyword names) must all be in ``allowed`` (the fields of ``name``)."""
    bad = sorted(set(changes) - set(allowed))  # type: ignore[call-overload]  # an iterable of names
    if bad:
        raise InputError(f"unknown field(s) {bad} for {name}; allowed: {list(allowed)}")


def int_arg(low: int = 0, high: int | None = None) -> Callable[[str], int]:
    """An argparse ``type=``: the text of an integer in ``[low, high]``, checked by
    :func:`check_int` (argparse prints ``--trials: must be an integer >= 1, got 0``)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"must be an integer {_int_range(low, high)}, got {text!r}") from None
        try:
            return check_int("value", value, low=low, high=high)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None

    parse.__name__ = f"integer {_int_range(low, high)}"
    return parse


def real_arg(low: float = -math.inf, high: float = math.inf, *, low_open: bool = False,
             high_open: bool = False) -> Callable[[str], float]:
    """An argparse ``type=``: a finite number in the interval, checked by :func:`check_real`."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
        try:
            return check_real("value", value, low=low, high=high, low_open=low_open,
                              high_open=high_open)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc).removeprefix("value ")) from None

    parse.__name__ = "number"
    return parse


def seed_arg(text: str) -> int:
    """An argparse ``type=``: a seed, an integer in [0, 2**63) (:func:`check_seed`)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer in [0, 2**63), got {text!r}") \
            from None
    try:
        seed = check_seed("seed", value, allow_none=False)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).removeprefix("seed ")) from None
    assert seed is not None
    return seed
