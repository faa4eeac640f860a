"""Everything one data directory needs at run time, built once per process or test."""

from __future__ import annotations

import threading
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext

from sqlalchemy import Engine
from sqlalchemy.orm import Session, sessionmaker

from dataset import WindowsTable
from labeling import make_engine, migrate, session_factory

from .settings import Settings


class Workspace:
    """The data dir's engine, sessions and windows table; the schema is migrated on open."""

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        settings.layout.ensure()
        self.engine: Engine = make_engine(settings.resolved_database_url)
        migrate(self.engine)
        self._sessions: sessionmaker[Session] = session_factory(self.engine)
        self._readers: sessionmaker[Session] = session_factory(self.engine, readonly=True)
        # SQLite has one writer at a time; queueing writers here, in order, beats its busy
        # handler's sleep-and-retry (which gave p99 latencies of a second under 20 clients).
        sqlite = self.engine.dialect.name == "sqlite"
        self._write_lock = threading.Lock() if sqlite else None
        self.tables = settings.table_store()
        self.windows = WindowsTable(self.tables)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A writing session: commits on success, rolls back on any error."""
        with self._write_lock or nullcontext(), self._sessions() as session, session.begin():
            yield session

    @contextmanager
    def reader(self) -> Iterator[Session]:
        """A session for reads only; on SQLite it never waits for a writer."""
        with self._readers() as session, session.begin():
            yield session

    def close(self) -> None:
        self.engine.dispose()
