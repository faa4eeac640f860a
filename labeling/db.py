"""Engines and schema migrations for SQLite (default) and PostgreSQL."""

from __future__ import annotations

import fcntl
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from sqlalchemy import Connection, Engine, create_engine, event, inspect, text
from sqlalchemy.engine.interfaces import DBAPIConnection
from sqlalchemy.exc import DBAPIError
from sqlalchemy.orm import Session, sessionmaker
from sqlalchemy.pool import ConnectionPoolEntry

MIGRATIONS = Path(__file__).with_name("migrations")
READONLY = "contactlab_readonly"
# The newest migration; a test keeps it equal to Alembic's head.
SCHEMA_REVISION = "0007"


def make_engine(url: str, *, pool_size: int = 5, wait_s: float = 30.0) -> Engine:
    """An engine for ``url`` whose waits are all bounded by ``wait_s``.

    A connection checkout waits at most ``wait_s`` (the pool never grows past ``pool_size``);
    so does a statement waiting for a lock: SQLite's busy timeout, PostgreSQL's lock_timeout.
    SQLite files also get WAL, so readers never wait for the writer.
    """
    pool = {"pool_size": pool_size, "max_overflow": 0, "pool_timeout": wait_s}
    if url.startswith("sqlite"):
        engine = create_engine(url, connect_args={"timeout": wait_s}, **pool)

        @event.listens_for(engine, "connect")
        def _sqlite_pragmas(dbapi_conn: sqlite3.Connection, _record: ConnectionPoolEntry) -> None:
            # Let SQLAlchemy, not the driver, open transactions, so "begin" below decides how.
            dbapi_conn.isolation_level = None
            cursor = dbapi_conn.cursor()
            cursor.execute("PRAGMA journal_mode=WAL")
            cursor.execute("PRAGMA foreign_keys=ON")
            cursor.close()

        @event.listens_for(engine, "begin")
        def _begin(conn: Connection) -> None:
            # Writers take the write lock up front: a read-then-write transaction (check
            # overlaps, then insert) cannot then lose a race to another writer mid-way.
            # Readers (see ``readonly``) begin deferred and never wait for writers (WAL).
            readonly = conn.get_execution_options().get(READONLY, False)
            conn.exec_driver_sql("BEGIN" if readonly else "BEGIN IMMEDIATE")

        return engine
    engine = create_engine(url, pool_pre_ping=True, **pool)

    @event.listens_for(engine, "connect")
    def _lock_timeout(dbapi_conn: DBAPIConnection, _record: ConnectionPoolEntry) -> None:
        # A row lock (``lock_run``'s FOR UPDATE) held elsewhere fails the wait, not hangs it.
        cursor = dbapi_conn.cursor()
        cursor.execute(f"SET lock_timeout = {max(int(wait_s * 1000), 1)}")
        cursor.close()
        dbapi_conn.commit()

    return engine


def lock_wait_expired(err: DBAPIError) -> bool:
    """Whether ``err`` says a lock wait ran out (SQLite busy, PostgreSQL lock_not_available)."""
    orig = err.orig
    return (getattr(orig, "sqlite_errorcode", 0) & 0xFF) == sqlite3.SQLITE_BUSY or (
        getattr(orig, "sqlstate", None) == "55P03"
    )


def current_revision(engine: Engine) -> str | None:
    with engine.connect() as connection:
        return _revision(connection)


# pg_advisory_lock key of start-up work ("contactlab" in ASCII): one process migrates,
# the others wait for it and then find the schema current.
MIGRATION_LOCK = 0x636F6E746163746C


@contextmanager
def startup_lock(engine: Engine) -> Iterator[None]:
    """Held by one process at a time, for the work every process would otherwise race to do
    first on a fresh database: the schema upgrade, and the model registry's own migrations.

    It blocks no other work: on PostgreSQL a session-level advisory lock on a connection of
    its own (waited for up to 120 s, longer than a request's lock wait: a first upgrade takes
    seconds); on SQLite an ``flock`` of a file beside the database, which every process
    sharing the database reaches (an in-memory database has a single process: no lock).
    """
    if engine.dialect.name == "postgresql":
        with engine.connect() as connection:
            with connection.begin():
                connection.execute(text("SET LOCAL lock_timeout = '120s'"))
                connection.execute(text("SELECT pg_advisory_lock(:key)"), {"key": MIGRATION_LOCK})
            try:
                yield
            finally:
                with connection.begin():
                    connection.execute(
                        text("SELECT pg_advisory_unlock(:key)"), {"key": MIGRATION_LOCK}
                    )
        return
    name = engine.url.database
    if name in (None, "", ":memory:"):
        yield
        return
    with Path(f"{name}.startup-lock").open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes, or its process dies
        yield


def migrate(engine: Engine) -> None:
    """Bring the schema to the newest Alembic revision (Alembic loads only when needed).

    Processes starting together on a fresh database would each create ``alembic_version`` and
    all but one fail: under ``startup_lock`` one upgrades while the others wait, then re-read
    the revision and find it done.
    """
    if current_revision(engine) == SCHEMA_REVISION:
        return
    from alembic import command
    from alembic.config import Config

    config = Config()
    config.set_main_option("script_location", str(MIGRATIONS))
    with startup_lock(engine), engine.begin() as connection:
        if _revision(connection) == SCHEMA_REVISION:
            return
        config.attributes["connection"] = connection
        command.upgrade(config, "head")


def _revision(connection: Connection) -> str | None:
    if not inspect(connection).has_table("alembic_version"):
        return None
    return connection.execute(text("SELECT version_num FROM alembic_version")).scalar()


def session_factory(engine: Engine, *, readonly: bool = False) -> sessionmaker[Session]:
    bind = engine.execution_options(**{READONLY: True}) if readonly else engine
    return sessionmaker(bind, expire_on_commit=False)
