"""One Delta commit at a time: the writer's lock, the atomic write, and orphan cleanup.

A write that fails leaves no data file behind, and a writer killed mid-write leaves files the
next writer removes (``remove_orphans``) before it commits.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Literal
from urllib.parse import unquote

import pyarrow as pa
from deltalake import CommitProperties, DeltaTable, WriterProperties, write_deltalake
from deltalake.exceptions import TableNotFoundError

from .errors import StorageError
from .storage import TableStore

__all__ = ["atomic_write", "remove_orphans", "write_lock"]

# Readers decode a Parquet row group whole: a window's features are 3 KB, so 4,096 rows keep
# one row group near 13 MB (decoded, a few times that) however large the table grows.
ROW_GROUP_ROWS = 4096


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
                writer_properties=WriterProperties(max_row_group_size=ROW_GROUP_ROWS),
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
