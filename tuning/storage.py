"""Optuna storages: the default SQLite file, any database URL, or a journal file.

``--storage`` takes an Optuna/SQLAlchemy URL (``sqlite:///path.db``,
``postgresql+psycopg://user@host:port/db``, ``mysql+pymysql://...``) or the path of a journal
file (anything without ``://``). Without it the study lives in ``<out>/study.db`` (SQLite:
embedded, nothing to start). ``postgresql://`` and ``postgres://`` are read as
``postgresql+psycopg://`` when psycopg2 is not installed (the ``tuning`` extra ships psycopg 3).

Database storages get Optuna's heartbeat (``heartbeat_interval``, ``grace_period``) and its
retry of stale trials (:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`); journal
files have no heartbeat in Optuna 5.1, so :mod:`tuning.heartbeat` keeps one for them.

Bad storages fail up front with a ``ValueError`` that names ``storage`` (passwords shown as
``***``): a URL that does not parse, a missing driver, a database server that does not answer
within :data:`CONNECT_TIMEOUT` seconds (tried once, not retried), an SQLite or journal file
whose folder cannot be created or that is not a database.
"""

from __future__ import annotations

import importlib.util
import re
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import optuna
from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalStorage

from twolink_gym.errors import InputError
from twolink_gym.validation import check_int

__all__ = ["StorageSpec", "resolve_storage", "open_storage", "DEFAULT_DB", "CONNECT_TIMEOUT"]

DEFAULT_DB = "study.db"
CONNECT_TIMEOUT = 10
"""Seconds to wait for a database server (PostgreSQL, MySQL) before giving up."""


def _shown(url: str) -> str:
    """``url`` with its password hidden, for messages."""
    try:
        from sqlalchemy.engine import make_url  # noqa: PLC0415  database URLs only

        return make_url(url).render_as_string(hide_password=True)
    except Exception:  # noqa: BLE001 - an unparsable URL: hide what follows "user:"
        return re.sub(r"(://[^:/@]*:)[^@]*@", r"\1***@", url)


def _seconds(name: str, value: object) -> int:
    """An integer number of seconds >= 1 (:func:`twolink_gym.validation.check_int`, with the
    unit in the message: ``heartbeat must be an integer number of seconds >= 1, got 0``)."""
    try:
        return check_int(name, value, low=1)
    except ValueError:
        raise InputError(f"{name} must be an integer number of seconds >= 1, got {value!r}"
                         ) from None


def _one_line(exc: BaseException) -> str:
    """The first line of a driver's error (they add hints and links on further lines)."""
    orig = getattr(exc, "orig", None) or exc
    text = str(orig).strip()
    return text.splitlines()[0] if text else type(orig).__name__


@dataclass(frozen=True)
class StorageSpec:
    """Where a study lives: ``url`` for a database, or ``journal`` for a journal file."""

    url: str | None = None
    journal: str | None = None

    @property
    def display(self) -> str:
        """What to pass to ``--storage`` (and to ``optuna-dashboard``) to reach it."""
        return self.url if self.url is not None else str(self.journal)

    @property
    def is_sqlite(self) -> bool:
        return self.url is not None and self.url.startswith("sqlite")


def resolve_storage(storage: str | None, out: str | Path) -> StorageSpec:
    """The storage a ``--storage`` value (None: ``<out>/study.db``) names."""
    if storage is None or storage == "":
        path = Path(out).resolve() / DEFAULT_DB
        return StorageSpec(url=f"sqlite:///{path}")
    if not isinstance(storage, str):
        raise InputError(f"storage must be a URL or a journal file path, got {storage!r}")
    if "://" in storage:
        scheme = storage.split("://", 1)[0]
        if scheme in ("postgresql", "postgres"):
            rest = storage.split("://", 1)[1]
            driver = "postgresql" if importlib.util.find_spec("psycopg2") else \
                "postgresql+psycopg"
            storage = f"{driver}://{rest}"
        if not scheme or not scheme.replace("+", "").replace("_", "").isalnum():
            raise InputError(f"storage: not a database URL: {_shown(storage)!r}")
        from sqlalchemy.engine import make_url  # noqa: PLC0415  database URLs only

        try:
            make_url(storage)
        except Exception as exc:  # noqa: BLE001 - sqlalchemy raises ArgumentError or ValueError
            raise InputError(f"storage: not a usable database URL {_shown(storage)!r}: "
                             f"{_one_line(exc)}") from None
        return StorageSpec(url=storage)
    path = Path(storage)
    if path.exists() and not path.is_file():
        raise InputError(f"storage: journal file {storage!r} exists and is not a file")
    return StorageSpec(journal=str(path.resolve()))


def _sqlite_path(url: str) -> Path | None:
    rest = url.split(":///", 1)[1] if ":///" in url else ""
    if not rest or rest.startswith(":memory:"):
        return None
    return Path(rest.split("?", 1)[0])


def _prepare_sqlite(url: str) -> None:
    """Create the folder and put a new SQLite file in WAL mode (kept by the file itself):
    readers such as optuna-dashboard then never block the workers' writes."""
    path = _sqlite_path(url)
    if path is None:
        return
    _make_parent(path, "SQLite file")
    if path.exists() and not path.is_file():
        raise InputError(f"storage: SQLite file {str(path)!r} exists and is not a file")
    try:
        con = sqlite3.connect(path, timeout=60)
        try:
            con.execute("PRAGMA journal_mode=WAL")
        finally:
            con.close()
    except sqlite3.Error as exc:  # e.g. "file is not a database"
        raise InputError(f"storage: cannot use {str(path)!r} as an SQLite database: {exc}"
                         ) from None


def _make_parent(path: Path, what: str) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"storage: cannot create the folder of the {what} {str(path)!r}: "
                         f"{exc.strerror or exc}") from None


def _check_server(url: str, connect_args: dict[str, Any]) -> None:
    """Connect once to a database server: a clear error now instead of retries and a
    traceback later (a wrong host, port, user or database name)."""
    from sqlalchemy import create_engine  # noqa: PLC0415  database URLs only
    from sqlalchemy import exc as sa_exc  # noqa: PLC0415  database URLs only
    from sqlalchemy.pool import NullPool  # noqa: PLC0415  database URLs only

    engine = create_engine(url, connect_args=connect_args, poolclass=NullPool)
    try:
        with engine.connect():
            pass
    except sa_exc.DBAPIError as exc:
        raise InputError(f"storage {_shown(url)!r}: cannot connect (waited up to "
                         f"{connect_args['connect_timeout']} s): {_one_line(exc)}") from None
    finally:
        engine.dispose()


def _sqlite_normal_sync(engine: Any) -> None:
    """``PRAGMA synchronous=NORMAL`` on every connection: in WAL mode a commit then skips the
    fsync (about half of SQLite's time per trial here). A killed process still leaves a
    consistent database; only a power cut can lose the last commits."""
    from sqlalchemy import event  # noqa: PLC0415  database URLs only

    def on_connect(dbapi_con: Any, _record: Any) -> None:
        dbapi_con.execute("PRAGMA synchronous=NORMAL")

    event.listen(engine, "connect", on_connect)
    engine.dispose()  # connections opened before the listener are replaced


def open_storage(spec: StorageSpec, *, heartbeat: int = 10, max_retry: int = 3,
                 attempts: int = 6, connect_timeout: int = CONNECT_TIMEOUT) -> Any:
    """An Optuna storage object for ``spec``.

    Database storages get ``heartbeat_interval = heartbeat`` [s], ``grace_period = 3 x
    heartbeat`` and a retry of stale trials (up to ``max_retry`` times each). Connecting is
    retried ``attempts`` times with a growing pause, because several machines that create the
    tables of a new database at once can collide; a server that does not answer at all fails
    at once (``ValueError``, after at most ``connect_timeout`` seconds; PostgreSQL's libpq
    counts at least 2).
    """
    heartbeat = _seconds("heartbeat", heartbeat)
    if spec.journal is not None:
        path = Path(spec.journal)
        _make_parent(path, "journal file")
        try:
            return JournalStorage(JournalFileBackend(spec.journal))
        except OSError as exc:
            raise InputError(f"storage: cannot open journal file {spec.journal!r}: "
                             f"{exc.strerror or exc}") from None
    assert spec.url is not None
    from sqlalchemy import exc as sa_exc  # noqa: PLC0415  database URLs only

    kwargs: dict[str, Any] = {}
    shown = _shown(spec.url)
    if spec.is_sqlite:
        _prepare_sqlite(spec.url)
        kwargs = {"connect_args": {"timeout": 60}}
    elif spec.url.split(":", 1)[0].split("+", 1)[0] in ("postgresql", "mysql", "mariadb"):
        connect_timeout = _seconds("connect_timeout", connect_timeout)
        kwargs = {"connect_args": {"connect_timeout": connect_timeout}}
        try:
            _check_server(spec.url, kwargs["connect_args"])
        except ImportError as exc:
            raise InputError(f"storage {shown!r} needs a database driver that is not "
                             f"installed: {exc}") from None
        except (sa_exc.ArgumentError, sa_exc.NoSuchModuleError) as exc:
            raise InputError(f"storage: not a usable database URL {shown!r}: {exc}") from None
    last: Exception | None = None
    for i in range(attempts):
        try:
            storage = RDBStorage(
                spec.url, engine_kwargs=kwargs, heartbeat_interval=heartbeat,
                grace_period=3 * heartbeat,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(
                    max_retry=max_retry),
            )
            if spec.is_sqlite:
                _sqlite_normal_sync(storage.engine)
            return storage
        except ImportError as exc:
            raise InputError(f"storage {shown!r} needs a database driver that is not "
                             f"installed: {exc}") from None
        except (sa_exc.ArgumentError, sa_exc.NoSuchModuleError) as exc:
            raise InputError(f"storage: not a usable database URL {shown!r}: {exc}") from None
        except (sa_exc.OperationalError, sa_exc.IntegrityError, sa_exc.ProgrammingError,
                optuna.exceptions.StorageInternalError) as exc:
            last = exc  # e.g. two machines creating the tables of a new database at once
            time.sleep(0.2 * 2 ** i)
    raise InputError(f"storage {shown!r}: could not connect after {attempts} attempts: "
                     f"{_one_line(last) if last else ''}")
