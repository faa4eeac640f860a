"""Everything one data directory needs at run time, built once per process or test."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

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
        self.windows = WindowsTable(settings.layout.windows_table)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A session whose work commits on success and rolls back on any error."""
        with self._sessions() as session, session.begin():
            yield session

    def close(self) -> None:
        self.engine.dispose()
