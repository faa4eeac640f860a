"""Atomic Delta commits, on a local folder or on S3, and the files failed writes leave.

Local tables: writers on this machine take turns through a lock file, so a write that fails
removes the data files it wrote, and a writer killed mid-write leaves files the next writer
removes (``remove_orphans``) before it commits.

S3: no lock, and no shared folder. delta-rs (>= 1.0) writes each commit with a conditional
put (``If-None-Match: *``): of two writers racing for version N one wins, the other re-reads
the log and commits N+1 (appends never conflict). Data files have unique names, so a failed
write's files are named by no commit and harm nothing; ``vacuum`` removes them once older
than a retention period. A table being created by several writers at once is created empty
first (``_ensure_table``): the losers of that race re-open the winner's table and append.
"""

from __future__ import annotations

import fcntl
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal

import pyarrow as pa
from deltalake import CommitProperties, DeltaTable, WriterProperties, write_deltalake
from deltalake.exceptions import CommitFailedError, TableNotFoundError

from .errors import StorageError
from .storage import TableStore
from .vacuum import named_files

__all__ = ["atomic_write", "remove_orphans", "write_lock"]

# Readers decode a Parquet row group whole: a window's features are 3 KB, so 4,096 rows keep
# one row group near 13 MB (decoded, a few times that) however large the table grows.
ROW_GROUP_ROWS = 4096


@contextmanager
def write_lock(lock_path: Path | None) -> Iterator[None]:
    """One writer per local table at a time (across processes on this machine); on S3
    (``lock_path`` None) the conditional commit orders writers instead."""
    if lock_path is None:
        yield
        return
    lock_path.parent.mkdir(parents=True, exist_ok=True)
    with lock_path.open("w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def _guarded(
    batches: Iterable[pa.RecordBatch], schema: pa.Schema, errors: list[BaseException]
) -> Iterator[pa.RecordBatch]:
    """The batches in the table's schema; an exception of their own is kept in ``errors``, so it
    can be re-raised as it was rather than as delta-rs wraps it."""
    try:
        for batch in batches:
            yield _to_table_batch(batch, schema)
    except BaseException as err:
        errors.append(err)
        raise


def atomic_write(
    store: TableStore,
    parts: tuple[str, ...],
    batches: Iterable[pa.RecordBatch],
    schema: pa.Schema,
    *,
    mode: Literal["append", "overwrite"],
    description: str | None = None,
    metadata: dict[str, str] | None = None,
    as_version: int | None = None,
    row_group_rows: int = ROW_GROUP_ROWS,
) -> int:
    """Write ``batches`` as one Delta commit and return the table's new version.

    If ``batches`` raises, or the write fails, nothing is committed, the data files written so
    far are deleted, and the batches' own exception is re-raised (delta-rs would wrap it).
    With ``as_version`` the commit must become that version (a dataset version's number is in
    its manifest): if another writer commits first, it fails rather than land one later.
    """
    source_errors: list[BaseException] = []
    reader = pa.RecordBatchReader.from_batches(schema, _guarded(batches, schema, source_errors))
    uri = store.uri(*parts)
    local = Path(uri) if store.is_local else None
    with write_lock(store.lock_path(*parts)):
        if local:
            remove_orphans(local)
        elif mode == "append":
            _ensure_table(store, parts, schema, description)
        target = uri if as_version is None else _at_version(store, parts, as_version - 1)
        before = _data_files(local) if local else set()
        retries = None if as_version is None else 0  # no retry at a later version
        try:
            write_deltalake(
                target,
                reader,
                mode=mode,
                description=description,
                commit_properties=CommitProperties(
                    custom_metadata=metadata, max_commit_retries=retries
                ),
                storage_options=store.storage_options,
                writer_properties=WriterProperties(max_row_group_size=row_group_rows),
            )
        except BaseException as err:
            if local:  # on S3 the unreferenced files stay until a vacuum; the log never names them
                _remove_uncommitted(local, before)
            if source_errors:
                raise source_errors[0] from None
            if as_version is not None and isinstance(err, CommitFailedError):
                raise _taken(parts, as_version) from err
            raise
        return store.table(*parts).version()


def _at_version(store: TableStore, parts: tuple[str, ...], version: int) -> str | DeltaTable:
    """The table to commit on, checked to be at ``version`` (-1: not created yet)."""
    try:
        table = store.table(*parts)
    except TableNotFoundError:
        table = None
    current = -1 if table is None else table.version()
    if current != version:
        raise _taken(parts, version + 1)
    return store.uri(*parts) if table is None else table


def _taken(parts: tuple[str, ...], version: int) -> StorageError:
    return StorageError(
        f"another writer committed to {'/'.join(parts)} first (version {version} is taken):"
        " build again"
    )


def _ensure_table(
    store: TableStore, parts: tuple[str, ...], schema: pa.Schema, description: str | None
) -> None:
    """Create the table empty unless it exists. Of several creators racing, one commits
    version 0 and the others fail ("Protocol changed since last commit") and find it made."""
    uri = store.uri(*parts)
    try:
        DeltaTable.create(
            uri,
            schema,
            mode="ignore",
            description=description,
            storage_options=store.storage_options,
        )
    except CommitFailedError:
        store.table(*parts)  # made by the writer that won; anything else is a real failure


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
    from pyarrow import fs

    log = path / "_delta_log"
    commits = sorted(log.glob("*.json")) if log.is_dir() else []
    listed = named_files(fs.LocalFileSystem(), str(path.absolute()))
    named = {os.path.normpath(path / p) for p in listed}
    last_commit = commits[-1].stat().st_mtime if commits else 0.0
    orphans = [
        Path(f)
        for f in _data_files(path)
        if os.path.normpath(f) not in named and Path(f).stat().st_mtime >= last_commit
    ]
    for orphan in orphans:
        orphan.unlink(missing_ok=True)
    return orphans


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
