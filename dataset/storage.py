"""Where things live in the data directory, and the windows Delta table.

Layout of a data dir::

    contactlab.db            runs, labels, jobs, tokens (SQLite, unless a database URL is set)
    logs/<sha256>[.ext]      content-addressed raw logs (uploads)
    tables/windows/          Delta table of all windows, one atomic commit per ingest
"""

from __future__ import annotations

import fcntl
import json
import os
import re
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal
from urllib.parse import unquote

import pyarrow as pa
import pyarrow.compute as pc
from deltalake import CommitProperties, DeltaTable, write_deltalake
from deltalake.exceptions import DeltaError, TableNotFoundError

from .errors import CorruptTableError, StorageError
from .schema import WindowSpec, window_schema


@contextmanager
def reading(name: str) -> Iterator[None]:
    """Report a damaged table as such: a missing data file or an unreadable log is not a
    bad request, and the message names neither the server's paths nor a Rust trace."""
    try:
        yield
    except TableNotFoundError:
        raise
    except (OSError, DeltaError, pa.ArrowException) as err:
        first = (str(err).strip().splitlines() or [type(err).__name__])[0]
        first = re.sub(r"(?:file://)?/\S*/", "", first)
        if isinstance(err, FileNotFoundError):
            reason = "a data file it lists is missing"
        elif isinstance(err, DeltaError):
            reason = "its transaction log cannot be read"
        else:
            reason = "it cannot be read"
        raise CorruptTableError(
            f"the {name} table is damaged: {reason} ({first.strip()}); restore it from a backup"
        ) from err


class DataLayout:
    """Paths inside one data directory."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    @property
    def logs_dir(self) -> Path:
        return self.root / "logs"

    @property
    def tables_dir(self) -> Path:
        return self.root / "tables"

    @property
    def windows_table(self) -> Path:
        return self.tables_dir / "windows"

    @property
    def database_file(self) -> Path:
        return self.root / "contactlab.db"

    def ensure(self) -> None:
        for path in (self.root, self.logs_dir, self.tables_dir):
            path.mkdir(parents=True, exist_ok=True)


@dataclass(frozen=True)
class TableStore:
    """Where the Delta tables live: a local folder or ``s3://bucket/prefix``.

    Writers lock a file in ``lock_dir`` (always local): on S3, delta-rs is told that renames
    are safe, which holds because writers on this machine take turns.
    """

    root: str
    lock_dir: Path
    storage_options: dict[str, str] | None = field(default=None, hash=False, compare=False)

    @classmethod
    def local(cls, path: Path) -> TableStore:
        return cls(str(path), path)

    @property
    def is_local(self) -> bool:
        return "://" not in self.root

    def uri(self, *parts: str) -> str:
        return "/".join([self.root.rstrip("/"), *parts])

    def table(self, *parts: str, version: int | None = None) -> DeltaTable:
        with reading("/".join(parts)):
            return DeltaTable(
                self.uri(*parts), version=version, storage_options=self.storage_options
            )

    def lock_path(self, *parts: str) -> Path:
        return self.lock_dir / f".{'.'.join(parts)}.lock"

    def list_tables(self, *parts: str) -> list[str]:
        """Names of the Delta tables directly under ``parts``."""
        if self.is_local:
            folder = Path(self.uri(*parts))
            if not folder.is_dir():
                return []
            return sorted(p.name for p in folder.iterdir() if (p / "_delta_log").is_dir())
        fs, base = _s3_filesystem(self.uri(*parts), self.storage_options or {})
        from pyarrow import fs as pafs

        entries = fs.get_file_info(pafs.FileSelector(base, recursive=False, allow_not_found=True))
        names = []
        for entry in entries:
            if entry.type == pafs.FileType.Directory:
                log = fs.get_file_info(f"{entry.path}/_delta_log")
                if log.type == pafs.FileType.Directory:
                    names.append(entry.base_name)
        return sorted(names)


def _s3_filesystem(uri: str, options: dict[str, str]) -> tuple[Any, str]:
    # (a pyarrow S3FileSystem, the path in it); Any: pyarrow ships no type stubs.
    from pyarrow import fs

    endpoint = options.get("AWS_ENDPOINT_URL", "")
    s3 = fs.S3FileSystem(
        access_key=options.get("AWS_ACCESS_KEY_ID"),
        secret_key=options.get("AWS_SECRET_ACCESS_KEY"),
        session_token=options.get("AWS_SESSION_TOKEN"),
        region=options.get("AWS_REGION", "us-east-1"),
        endpoint_override=endpoint.split("://", 1)[-1] or None,
        scheme="http" if endpoint.startswith("http://") else "https",
    )
    return s3, uri.removeprefix("s3://")


def s3_options_from_env(environ: dict[str, str]) -> dict[str, str]:
    """delta-rs storage options for S3 from the usual AWS_* variables."""
    keys = ("AWS_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY", "AWS_SESSION_TOKEN")
    options = {k: environ[k] for k in keys if environ.get(k)}
    options["AWS_REGION"] = (
        environ.get("AWS_REGION") or environ.get("AWS_DEFAULT_REGION") or "us-east-1"
    )
    if options.get("AWS_ENDPOINT_URL", "").startswith("http://"):
        options["AWS_ALLOW_HTTP"] = "true"
    options["AWS_S3_ALLOW_UNSAFE_RENAME"] = "true"  # see TableStore: writers take a lock
    return options


def copy_to_store(local: Path, uri: str, options: dict[str, str]) -> None:
    """Copy a file or a folder to an s3:// location (raw logs beside the tables)."""
    from pyarrow import fs as pafs

    s3, base = _s3_filesystem(uri, options)
    if local.is_dir():
        pafs.copy_files(
            str(local), base, source_filesystem=pafs.LocalFileSystem(), destination_filesystem=s3
        )
    else:
        pafs.copy_files(
            str(local), base, source_filesystem=pafs.LocalFileSystem(), destination_filesystem=s3
        )


def fetch_from_store(uri: str, local: Path, options: dict[str, str]) -> None:
    """Copy an s3:// file or folder to ``local`` (a worker that lacks the uploaded log)."""
    from pyarrow import fs as pafs

    s3, base = _s3_filesystem(uri, options)
    local.parent.mkdir(parents=True, exist_ok=True)
    pafs.copy_files(
        base, str(local), source_filesystem=s3, destination_filesystem=pafs.LocalFileSystem()
    )


class WindowsTable:
    """The Delta table holding every ingested window.

    Writers take an exclusive lock on the table directory, so a failed append can delete the
    data files it wrote before they were committed without touching another writer's files.
    """

    def __init__(self, store: TableStore, spec: WindowSpec = WindowSpec()) -> None:
        self.store = store
        self.uri = store.uri("windows")
        self.spec = spec

    def _table(self) -> DeltaTable | None:
        try:
            return self.store.table("windows")
        except TableNotFoundError:
            return None

    def version(self) -> int | None:
        """The current table version, or None before the first ingest."""
        table = self._table()
        return None if table is None else table.version()

    def append(self, batches: Iterable[pa.RecordBatch], *, run_id: str) -> int:
        """Append windows in one commit and return the new version.

        ``batches`` may be a lazy generator (the ingest pipeline streams through here); if it
        raises, nothing is committed and the files written so far are removed.
        """
        return atomic_write(
            self.store,
            ("windows",),
            batches,
            window_schema(self.spec, fixed_size=False),
            mode="append",
            description=json.dumps({"window": json.loads(self.spec.to_json())}),
        )

    def delete_run(self, run_id: str) -> None:
        """Remove a run's windows (a compensating commit after a failed run record)."""
        table = self._table()
        if table is not None:
            with write_lock(self.store.lock_path("windows")):
                table.delete(f"run_id = '{_quote(run_id)}'")

    def run_window_count(self, run_id: str) -> int:
        table = self._table()
        if table is None:
            return 0
        with reading("windows"):
            rows: int = table.to_pyarrow_dataset().count_rows(filter=pc.field("run_id") == run_id)
            return rows

    def read_range(self, run_id: str, start_ns: int, end_ns: int) -> pa.Table:
        """Windows of a run with any sample in [start_ns, end_ns), by time."""
        table = self._table()
        schema = window_schema(self.spec)
        if table is None:
            return schema.empty_table()
        where = (
            (pc.field("run_id") == run_id)
            & (pc.field("t_end_ns") > start_ns)
            & (pc.field("t_start_ns") < end_ns)
        )
        with reading("windows"):
            data = table.to_pyarrow_dataset().to_table(filter=where)
        return in_order(data, ["t_start_ns"]).select(schema.names).cast(schema)

    def read_run(self, run_id: str, *, version: int | None = None) -> pa.Table:
        """A run's windows sorted by time, with fixed-size features and the schema metadata."""
        table = self._table()
        schema = window_schema(self.spec)
        if table is None:
            return schema.empty_table()
        with reading("windows"):
            if version is not None:
                table.load_as_version(version)
            data = table.to_pyarrow_dataset().to_table(filter=pc.field("run_id") == run_id)
        data = in_order(data, ["segment", "t_start_ns"])
        return data.select(schema.names).cast(schema)


@contextmanager
def write_lock(lock_path: Path) -> Iterator[None]:
    """One writer per table at a time (across processes on this machine)."""
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with lock_path.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def atomic_write(
    store: TableStore,
    parts: tuple[str, ...],
    batches: Iterable[pa.RecordBatch],
    schema: pa.Schema,
    *,
    mode: Literal["append", "overwrite"],
    description: str | None = None,
    metadata: dict[str, str] | None = None,
) -> int:
    """Write ``batches`` as one Delta commit and return the table's new version.

    If ``batches`` raises, or the write fails, nothing is committed, the data files written so
    far are deleted, and the batches' own exception is re-raised (delta-rs would wrap it).
    """
    source_errors: list[BaseException] = []

    def guarded() -> Iterator[pa.RecordBatch]:
        try:
            for batch in batches:
                yield _to_table_batch(batch, schema)
        except BaseException as err:
            source_errors.append(err)
            raise

    reader = pa.RecordBatchReader.from_batches(schema, guarded())
    uri = store.uri(*parts)
    local = Path(uri) if store.is_local else None
    with write_lock(store.lock_path(*parts)):
        if local:
            remove_orphans(local)
        before = _data_files(local) if local else set()
        try:
            write_deltalake(
                uri,
                reader,
                mode=mode,
                description=description,
                commit_properties=CommitProperties(custom_metadata=metadata) if metadata else None,
                storage_options=store.storage_options,
            )
        except BaseException:
            if local:  # on S3 the unreferenced files stay until a vacuum; the log never names them
                _remove_uncommitted(local, before)
            if source_errors:
                raise source_errors[0] from None
            raise
        return store.table(*parts).version()


def _remove_uncommitted(path: Path, before: set[str]) -> None:
    try:
        committed = {
            os.path.normpath(p.removeprefix("file://")) for p in DeltaTable(str(path)).file_uris()
        }
    except TableNotFoundError:
        committed = set()
    for file in _data_files(path) - before:
        if os.path.normpath(file) not in committed:
            Path(file).unlink(missing_ok=True)


def remove_orphans(path: Path) -> list[Path]:
    """Delete data files a killed writer left: named by no commit and newer than the last one.

    Only a writer holding the table's lock may call this. Files of old versions stay (every
    commit still in the log names its files), so time travel is untouched.
    """
    log = path / "_delta_log"
    commits = sorted(log.glob("*.json")) if log.is_dir() else []
    named: set[str] = set()
    for commit in commits:
        for line in commit.read_text().splitlines():
            action = json.loads(line) if line.strip() else {}
            if "add" in action:
                named.add(os.path.normpath(path / unquote(action["add"]["path"])))
    last_commit = commits[-1].stat().st_mtime if commits else 0.0
    orphans = [
        Path(f)
        for f in _data_files(path)
        if os.path.normpath(f) not in named and Path(f).stat().st_mtime >= last_commit
    ]
    for orphan in orphans:
        orphan.unlink(missing_ok=True)
    return orphans


def in_order(table: pa.Table, keys: list[str]) -> pa.Table:
    """``table`` sorted by ``keys``; free when it already is (tables are written in order).

    Sorting decides on the key columns alone, and only a table out of order pays for moving
    its 3 KB feature rows.
    """
    order = pc.sort_indices(table.select(keys), sort_keys=[(k, "ascending") for k in keys])
    if pc.all(pc.equal(order, pa.array(range(len(order)), order.type))).as_py() in (True, None):
        return table
    return table.take(order)


def _to_table_batch(batch: pa.RecordBatch, schema: pa.Schema) -> pa.RecordBatch:
    if batch.schema.equals(schema):
        return batch
    try:
        return batch.select(schema.names).cast(schema)
    except (pa.ArrowInvalid, KeyError) as err:
        raise StorageError(f"window batch does not match the table schema: {err}") from err


def _data_files(path: Path) -> set[str]:
    if not path.exists():
        return set()
    log = path / "_delta_log"  # checkpoints are Parquet too, and never data
    return {str(p) for p in path.rglob("*.parquet") if log not in p.parents}


def _quote(value: str) -> str:
    return value.replace("'", "''")
