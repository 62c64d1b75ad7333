"""Optuna storages: the default SQLite file, any database URL, or a journal file.

``--storage`` takes an Optuna/SQLAlchemy URL (``sqlite:///path.db``,
``postgresql+psycopg://user@host:port/db``, ``mysql+pymysql://...``) or the path of a journal
file (anything without ``://``). Without it the study lives in ``<out>/study.db`` (SQLite:
embedded, nothing to start). ``postgresql://`` and ``postgres://`` are read as
``postgresql+psycopg://`` when psycopg2 is not installed (the ``tuning`` extra ships psycopg 3).

Database storages get Optuna's heartbeat (``heartbeat_interval``, ``grace_period``) and its
retry of stale trials (:class:`optuna.storages.RetryHeartbeatStaleTrialCallback`); journal
files have no heartbeat in Optuna 5.1, so :mod:`tuning.heartbeat` keeps one for them.
"""

from __future__ import annotations

import importlib.util
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["StorageSpec", "resolve_storage", "open_storage", "DEFAULT_DB"]

DEFAULT_DB = "study.db"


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
        raise ValueError(f"storage must be a URL or a journal file path, got {storage!r}")
    if "://" in storage:
        scheme = storage.split("://", 1)[0]
        if scheme in ("postgresql", "postgres"):
            rest = storage.split("://", 1)[1]
            driver = "postgresql" if importlib.util.find_spec("psycopg2") else \
                "postgresql+psycopg"
            storage = f"{driver}://{rest}"
        if not scheme.replace("+", "").replace("_", "").isalnum():
            raise ValueError(f"storage: not a database URL: {storage!r}")
        return StorageSpec(url=storage)
    return StorageSpec(journal=str(Path(storage).resolve()))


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
    path.parent.mkdir(parents=True, exist_ok=True)
    con = sqlite3.connect(path, timeout=60)
    try:
        con.execute("PRAGMA journal_mode=WAL")
    finally:
        con.close()


def _sqlite_normal_sync(engine: Any) -> None:
    """``PRAGMA synchronous=NORMAL`` on every connection: in WAL mode a commit then skips the
    fsync (about half of SQLite's time per trial here). A killed process still leaves a
    consistent database; only a power cut can lose the last commits."""
    from sqlalchemy import event

    def on_connect(dbapi_con: Any, _record: Any) -> None:
        dbapi_con.execute("PRAGMA synchronous=NORMAL")

    event.listen(engine, "connect", on_connect)
    engine.dispose()  # connections opened before the listener are replaced


def open_storage(spec: StorageSpec, *, heartbeat: int = 10, max_retry: int = 3,
                 attempts: int = 6) -> Any:
    """An Optuna storage object for ``spec``.

    Database storages get ``heartbeat_interval = heartbeat`` [s], ``grace_period = 3 x
    heartbeat`` and a retry of stale trials (up to ``max_retry`` times each). Connecting is
    retried ``attempts`` times with a growing pause, because several machines that create the
    tables of a new database at once can collide.
    """
    import optuna
    from optuna.storages import RDBStorage, RetryHeartbeatStaleTrialCallback

    if isinstance(heartbeat, bool) or not isinstance(heartbeat, int) or heartbeat < 1:
        raise ValueError(f"heartbeat must be an integer number of seconds >= 1, got "
                         f"{heartbeat!r}")
    if spec.journal is not None:
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        Path(spec.journal).parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(spec.journal))
    assert spec.url is not None
    from sqlalchemy import exc as sa_exc

    kwargs: dict[str, Any] = {}
    if spec.is_sqlite:
        _prepare_sqlite(spec.url)
        kwargs = {"connect_args": {"timeout": 60}}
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
            raise ValueError(f"storage {spec.url!r} needs a database driver that is not "
                             f"installed: {exc}") from None
        except (sa_exc.ArgumentError, sa_exc.NoSuchModuleError) as exc:
            raise ValueError(f"storage: not a usable database URL {spec.url!r}: {exc}") from None
        except (sa_exc.OperationalError, sa_exc.IntegrityError, sa_exc.ProgrammingError,
                optuna.exceptions.StorageInternalError) as exc:
            last = exc  # e.g. two machines creating the tables of a new database at once
            time.sleep(0.2 * 2 ** i)
    raise ValueError(f"storage {spec.url!r}: could not connect after {attempts} attempts: "
                     f"{last}")
