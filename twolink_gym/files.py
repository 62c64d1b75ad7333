"""Reading settings files and writing results safely.

Every file the project reads from a user (scenario, gains, search-space and training-config
TOML or JSON) goes through :func:`read_settings`, which turns a missing file, a folder, an
unreadable file or malformed syntax into a ``ValueError`` that names the argument and the file;
the readers of other formats (rig logs, reference tables) start with its first check,
:func:`input_file`.
Only safe parsers are used (``tomllib``, ``json``): these files cannot run code.

Every file the project writes (tables, gains, figures, models, rollouts) goes through
:func:`atomic_write_text`, :func:`atomic_write_bytes` or :func:`atomic_output`: the content is
written to a temporary file in the same folder, flushed to disk, then renamed over the target
(``os.replace``, atomic on POSIX and Windows). A run killed mid-write leaves the old file or
none, never half a file. :func:`ensure_dir` checks an output folder up front, so an unwritable
``--out`` fails before any work is done.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import platform
import secrets
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import numpy as np
import tomllib

from .errors import InputError

__all__ = ["input_file", "read_settings", "ensure_dir", "output_file", "atomic_write_text",
           "atomic_write_bytes", "atomic_output", "check_finite_tree", "jsonable",
           "package_versions"]

_FORMATS = {".toml": "toml", ".json": "json"}


def package_versions(*distributions: str) -> dict[str, str]:
    """The installed version of each named distribution (``"twolink-gym"``, ``"torch"``), read
    from the installed metadata without importing it ("unknown" when not installed), and the
    Python version under ``"python"``: what a result file records of how it was made.

    >>> sorted(package_versions("numpy"))
    ['numpy', 'python']
    """
    out: dict[str, str] = {}
    for dist in distributions:
        try:
            out[dist] = version(dist)
        except PackageNotFoundError:
            out[dist] = "unknown"
    out["python"] = platform.python_version()
    return out


def jsonable(value: Any) -> Any:
    """Plain JSON data from numpy values, tuples, dataclasses, mappings and paths; NaN and inf
    (JSON has neither) become None, so that the file is valid JSON for every reader.

    >>> jsonable({"x": np.array([1.0, np.nan]), 2: (np.int64(3), Path("a"))})
    {'x': [1.0, None], '2': [3, 'a']}
    """
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        f = float(value)
        return f if math.isfinite(f) else None
    if isinstance(value, Path):
        return str(value)
    return value


def _reject_constant(token: str) -> float:
    raise InputError(f"non-finite number {token} (JSON allows only finite numbers)")


def input_file(path: str | os.PathLike[str], name: str = "file") -> Path:
    """``path`` as a :class:`~pathlib.Path`, checked to be a file path that exists and is a
    file (not a folder): the first check of every reader of a user's file.

    ``name`` is how the caller refers to the file (``"LOG"``, ``"--gains"``) in messages.
    Raises :class:`~twolink_gym.errors.InputError` (a ``ValueError``) naming ``name``.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"{name} must be a file path, got {type(path).__name__}")
    p = Path(path)
    if not p.exists():
        raise InputError(f"{name}: no such file {str(p)!r}")
    if not p.is_file():
        raise InputError(f"{name}: {str(p)!r} is not a file")
    return p


def read_settings(path: str | os.PathLike[str], name: str = "file",
                  formats: tuple[str, ...] = ("toml", "json")) -> dict[str, Any]:
    """Parse a TOML (``.toml``) or JSON (any other suffix) settings file into a dict.

    ``name`` is how the caller refers to the file (``"--gains"``, ``"scenario"``) in messages.
    Raises ``ValueError`` for a missing path, a folder, an unreadable or non-UTF-8 file, a syntax
    error (with its line), a JSON ``NaN``/``Infinity`` literal, or a top level that is not a table.
    """
    if not isinstance(path, (str, os.PathLike)):
        raise InputError(f"{name} must be a file path, got {type(path).__name__}")
    p = Path(path)
    kind = _FORMATS.get(p.suffix.lower(), "json")
    if kind not in formats:
        raise InputError(f"{name}: {str(p)!r} must be a {' or '.join(formats)} file")
    input_file(p, name)
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{name}: {str(p)!r} is not UTF-8 text") from None
    except OSError as exc:
        raise InputError(f"{name}: cannot read {str(p)!r}: {exc.strerror or exc}") from None
    try:
        if kind == "toml":
            data: Any = tomllib.loads(text)
        else:
            data = json.loads(text, parse_constant=_reject_constant)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{name}: {str(p)!r} is not valid TOML: {exc}") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{name}: {str(p)!r} is not valid JSON: {exc}") from None
    except ValueError as exc:  # the JSON NaN/Infinity hook
        raise InputError(f"{name}: {str(p)!r}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(f"{name}: {str(p)!r} must hold a table (key = value pairs), got "
                         f"{type(data).__name__}")
    return data


def check_finite_tree(name: str, data: Any) -> None:
    """Raise ``ValueError`` if any float inside nested dicts/lists is NaN or infinite.

    TOML allows ``nan`` and ``inf``; settings never mean them. The message names the key path.
    """
    if isinstance(data, float) and not math.isfinite(data):
        raise InputError(f"{name} must be a finite number, got {data!r}")
    if isinstance(data, dict):
        for k, v in data.items():
            check_finite_tree(f"{name}.{k}", v)
    elif isinstance(data, (list, tuple)):
        for i, v in enumerate(data):
            check_finite_tree(f"{name}[{i}]", v)


def ensure_dir(path: str | os.PathLike[str], name: str = "--out") -> Path:
    """Create folder ``path`` (and parents) if needed and check it is writable.

    Raises ``ValueError`` naming ``name`` when the path is a file, cannot be created or cannot
    be written to (checked by creating and removing an empty hidden file in it).
    """
    if not isinstance(path, (str, os.PathLike)) or str(path) == "":
        raise InputError(f"{name} must be a folder path, got {path!r}")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise InputError(f"{name}: {str(p)!r} exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{name}: cannot create folder {str(p)!r}: {exc.strerror or exc}") \
            from None
    if not os.access(p, os.W_OK | os.X_OK):
        raise InputError(f"{name}: folder {str(p)!r} is not writable")
    probe = p / f".twolink-probe-{os.getpid()}-{secrets.token_hex(4)}"
    try:  # os.access says yes to root everywhere; /proc, /sys or a read-only mount still refuse
        probe.touch(exist_ok=False)
    except OSError as exc:
        raise InputError(f"{name}: cannot write in folder {str(p)!r}: {exc.strerror or exc}") \
            from None
    probe.unlink(missing_ok=True)
    return p


def output_file(path: str | os.PathLike[str], name: str = "--out", *, suffix: str | None = None,
                create_folder: bool = True) -> Path:
    """Check a file we will write, before any work is done: not a folder, ending in ``suffix``
    (if given), in a folder that exists (created if ``create_folder``) and takes files
    (:func:`ensure_dir`). Raises ``ValueError`` naming ``name``."""
    p = Path(path)
    if suffix is not None and p.suffix.lower() != suffix:
        raise InputError(f"{name}: {str(path)!r} must end in {suffix}")
    if p.is_dir():
        raise InputError(f"{name}: {str(path)!r} is a folder, not a file name")
    if not create_folder and not p.parent.is_dir():
        raise InputError(f"{name}: folder {str(p.parent)!r} does not exist (create it first)")
    ensure_dir(p.parent, name)
    return p


def _temp_name(target: Path) -> Path:
    # same folder (so the rename is atomic), same suffix (np.savez and SB3 add theirs otherwise)
    return target.with_name(f".{target.stem}.tmp-{os.getpid()}-{secrets.token_hex(4)}"
                            f"{target.suffix}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextmanager
def atomic_output(path: str | os.PathLike[str], name: str = "output") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed over ``path``.

    For writers that take a file name (``np.savez``, ``Figure.savefig``, SB3's ``save``). The
    temporary file keeps ``path``'s suffix. On an exception it is removed and ``path`` is left
    as it was. The parent folder must exist (``ValueError`` otherwise).
    """
    target = Path(path)
    if not target.parent.is_dir():
        raise InputError(f"{name}: folder {str(target.parent)!r} does not exist")
    tmp = _temp_name(target)
    try:
        yield tmp
        if not tmp.exists():
            raise RuntimeError(f"the writer did not create {tmp}")
        _fsync(tmp)
        os.replace(tmp, target)
    except PermissionError as exc:
        tmp.unlink(missing_ok=True)
        raise InputError(f"{name}: cannot write {str(target)!r}: {exc.strerror or exc}") \
            from None
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: str | os.PathLike[str], data: bytes, name: str = "output") -> Path:
    """Write ``data`` to ``path`` atomically (temporary file, fsync, rename). Returns the path."""
    with atomic_output(path, name) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
    return Path(path)


def atomic_write_text(path: str | os.PathLike[str], text: str, name: str = "output") -> Path:
    """Write UTF-8 ``text`` to ``path`` atomically. Returns the path."""
    return atomic_write_bytes(path, text.encode("utf-8"), name)
