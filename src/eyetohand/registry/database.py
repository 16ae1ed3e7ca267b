"""The registry's database: its URL, the engine set up for it, and what every part of
:class:`~eyetohand.registry.Registry` shares (the engine, its write transactions, the cache).

SQLite (a file, WAL mode, busy timeout; the default, in the data folder) or PostgreSQL
(``postgresql+psycopg://...``) for several machines.  A write transaction (:meth:`Database.write`)
takes the database's write lock at its start on SQLite (``BEGIN IMMEDIATE``), so that two writers
wait for each other instead of failing at their commit.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import sqlalchemy as sa
from sqlalchemy import event

from . import schema as S
from .cache import Cache
from .schema import RegistryError

#: the SQLite file of a data folder
SQLITE_NAME = "registry.sqlite3"


def sqlite_url(folder: str | Path) -> str:
    """The URL of the SQLite registry of a data folder."""
    return f"sqlite:///{Path(folder).resolve() / SQLITE_NAME}"


def make_engine(url: str) -> sa.Engine:
    """An engine for ``url`` set up for the registry: SQLite gets WAL mode, a 30 s busy timeout,
    foreign keys, and ``BEGIN IMMEDIATE`` for write transactions (see :meth:`Database.write`)."""
    try:
        u = sa.make_url(url)
    except sa.exc.ArgumentError:
        raise RegistryError(f"--db {url!r}: not a database URL (sqlite:///FILE or "
                            "postgresql+psycopg://USER@HOST/DB)") from None
    if u.get_backend_name() == "sqlite":
        if u.database and u.database != ":memory:":
            Path(u.database).parent.mkdir(parents=True, exist_ok=True)
        eng = sa.create_engine(u, connect_args={"timeout": 30, "check_same_thread": False},
                               poolclass=sa.pool.QueuePool, pool_size=8, max_overflow=8)

        @event.listens_for(eng, "connect")
        def _connect(dbapi, record):  # noqa: ANN001
            dbapi.isolation_level = None            # the driver opens no transactions; "begin" below does
            cur = dbapi.cursor()
            cur.execute("PRAGMA journal_mode=WAL")
            cur.execute("PRAGMA busy_timeout=30000")
            cur.execute("PRAGMA foreign_keys=ON")
            cur.execute("PRAGMA synchronous=NORMAL")
            cur.close()

        @event.listens_for(eng, "begin")
        def _begin(conn):  # noqa: ANN001
            conn.exec_driver_sql("BEGIN IMMEDIATE" if conn.get_execution_options().get("registry_write")
                                 else "BEGIN")
        return eng
    if u.get_backend_name() == "postgresql":
        return sa.create_engine(u, pool_pre_ping=True, pool_size=8, max_overflow=8)
    raise RegistryError(f"--db {u.render_as_string(hide_password=True)}: only sqlite and postgresql are supported")


class Database:
    """The database at ``url`` (its schema created or upgraded on open) and the cache of this
    process (:class:`~.cache.Cache`, ``cache_ttl`` seconds): what every part of the registry uses."""

    def __init__(self, url: str, *, cache_ttl: float = 1.0):
        self.url = url
        self.engine = make_engine(url)
        self._writer = self.engine.execution_options(registry_write=True)
        try:
            S.upgrade(self._writer)
        except sa.exc.OperationalError as exc:
            raise RegistryError(f"cannot open the registry database {self.shown_url}: "
                                f"{str(exc.orig).strip().splitlines()[0]}") from None
        self.cache = Cache(cache_ttl)

    @property
    def cache_ttl(self) -> float:
        """Seconds a cached existence check or active id is trusted (settable)."""
        return self.cache.ttl

    @cache_ttl.setter
    def cache_ttl(self, seconds: float) -> None:
        self.cache.ttl = float(seconds)

    @property
    def shown_url(self) -> str:
        return sa.make_url(self.url).render_as_string(hide_password=True)

    @property
    def dialect(self) -> str:
        return self.engine.dialect.name

    def write(self) -> Any:
        """A write transaction (``with reg.write() as conn``)."""
        return self._writer.begin()

    def first(self, query: sa.Select) -> Any:
        """The first row ``query`` reads, by column name too (None: no row), in a connection of its own."""
        with self.engine.connect() as conn:
            return conn.execute(query).mappings().first()

    def get_meta(self, key: str) -> str | None:
        """The value of ``key`` in the ``meta`` table (None: not set)."""
        r = self.first(sa.select(S.meta.c.value).where(S.meta.c.key == key))
        return None if r is None else r["value"]


__all__ = ["Database", "SQLITE_NAME", "make_engine", "sqlite_url"]
