"""Everything one data directory needs at run time, built once per process or test."""

from __future__ import annotations

from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from pathlib import Path

import anyio
from sqlalchemy import Engine
from sqlalchemy.exc import OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeoutError
from sqlalchemy.orm import Session, sessionmaker

from dataset import DataLayout, WindowsTable
from labeling import make_engine, migrate, session_factory
from labeling.db import lock_wait_expired

from .errors import DatabaseBusyError, DatabaseMissingError, ServerBusyError
from .settings import Settings, usable_cores


class Turns:
    """At most ``slots`` holders at once. Waiters wait on the event loop, never on a thread,
    and for at most ``wait_s``: a full service answers 503 instead of queueing without bound.
    """

    def __init__(
        self,
        slots: int,
        wait_s: float,
        what: str,
        busy: type[DatabaseBusyError] = DatabaseBusyError,
    ) -> None:
        self.slots = slots
        self._free = anyio.Semaphore(slots)
        self._wait_s = wait_s
        self._what = what
        self._busy = busy

    @asynccontextmanager
    async def take(self) -> AsyncIterator[None]:
        try:
            with anyio.fail_after(self._wait_s):
                await self._free.acquire()
        except TimeoutError:
            raise self._busy(
                f"the {self._busy.subject} is busy: no {self._what} turn within {self._wait_s:g} s"
            ) from None
        try:
            yield
        finally:
            self._free.release()


class Workspace:
    """The data dir's engine, sessions and windows table; the schema is migrated on open.

    No Python lock: a session takes its connection, and on SQLite the write lock (BEGIN
    IMMEDIATE), at its first statement, in the thread that runs it, and every wait for either
    is bounded by ``db_wait_s``. Requests first take one of ``read_turns`` or ``write_turns``
    (``deps``), which leave connections to spare for authentication and the worker.
    """

    def __init__(self, settings: Settings) -> None:
        self.settings = settings
        layout = settings.layout
        _refuse_missing_database(settings)
        layout.ensure()
        size, wait_s = settings.db_pool_size, settings.db_wait_s
        self.engine: Engine = make_engine(
            settings.resolved_database_url, pool_size=size, wait_s=wait_s
        )
        migrate(self.engine)
        self._file = _database_file(self.engine)
        self._identity = _identity(self._file) if self._file else None
        self._sessions: sessionmaker[Session] = session_factory(self.engine)
        self._readers: sessionmaker[Session] = session_factory(self.engine, readonly=True)
        sqlite = self.engine.dialect.name == "sqlite"
        self.read_turns = Turns(size // 2, wait_s, "read")
        self.write_turns = Turns(1 if sqlite else size // 4, wait_s, "write")
        # Reads that decode and encode megabytes (a plot's signals, a page of windows) take
        # turns of their own, one per core: twenty of them at once only shared the cores and
        # the GIL with every label POST, which then waited behind all of them. Each holds a
        # connection for its run's row outside the read and write turns, so they are at most
        # a quarter of the pool: authentication and the worker keep theirs.
        slots = settings.bulk_read_slots or max(1, min(usable_cores(), size // 4))
        self.bulk_reads = Turns(slots, wait_s, "bulk read", ServerBusyError)
        self.tables = settings.table_store()
        self.windows = WindowsTable(self.tables)

    @contextmanager
    def session(self) -> Iterator[Session]:
        """A writing session: commits on success, rolls back on any error."""
        self.check_database()
        with _busy_as_unavailable(), self._sessions() as session, session.begin():
            yield session
        self.check_database(committed=True)

    @contextmanager
    def reader(self) -> Iterator[Session]:
        """A session for reads only; on SQLite it never waits for a writer."""
        self.check_database()
        with _busy_as_unavailable(), self._readers() as session, session.begin():
            yield session

    def check_database(self, *, committed: bool = False) -> None:
        """SQLite keeps writing to a deleted file's inode: notice that, rather than say 201."""
        if self._file is None or _identity(self._file) == self._identity:
            return
        lost = " The write just made went to the deleted file and is lost." if committed else ""
        raise DatabaseMissingError(
            f"the database file {self._file.name} was deleted or replaced while the service ran:"
            f" restore it and restart the service.{lost}"
        )

    def close(self) -> None:
        self.engine.dispose()


@contextmanager
def _busy_as_unavailable() -> Iterator[None]:
    try:
        yield
    except PoolTimeoutError as err:
        raise DatabaseBusyError("the database is busy: every connection is in use") from err
    except OperationalError as err:
        if not lock_wait_expired(err):
            raise
        raise DatabaseBusyError("the database is busy: another writer holds the lock") from err


def _database_file(engine: Engine) -> Path | None:
    name = engine.url.database
    if engine.dialect.name != "sqlite" or name in (None, "", ":memory:"):
        return None
    return Path(name)


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = path.stat()
    except FileNotFoundError:
        return None
    return st.st_dev, st.st_ino


def _refuse_missing_database(settings: Settings) -> None:
    """A data dir with logs or tables but no database lost it; a new empty one would hide that."""
    if settings.database_url:
        return
    layout: DataLayout = settings.layout
    if layout.database_file.exists():
        return
    used = [d.name for d in (layout.logs_dir, layout.tables_dir) if d.is_dir() and any(d.iterdir())]
    if used:
        raise DatabaseMissingError(
            f"the data dir {layout.root} has {' and '.join(used)} but no database"
            f" ({layout.database_file.name}): it was deleted or moved; restore it, or point"
            " --data-dir at a new folder (refusing to start with an empty database)"
        )
