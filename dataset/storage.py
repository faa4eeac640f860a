"""Where things live: the data directory's layout, the table store (a folder or S3), reading.

Layout of a data dir::

    contactlab.db            runs, labels, jobs, tokens (SQLite, unless a database URL is set)
    logs/<sha256>[.ext]      content-addressed raw logs (uploads)
    tables/windows/          Delta table of all windows, one atomic commit per ingest

Writing a table is ``commits``' job; the windows table is ``windows.WindowsTable``.
"""

from __future__ import annotations

import re
import shutil
import threading
import uuid
from collections import OrderedDict
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from deltalake import DeltaTable
from deltalake.exceptions import DeltaError, TableNotFoundError

from .errors import CorruptTableError

__all__ = [
    "DataLayout",
    "TableStore",
    "copy_to_store",
    "fetch_from_store",
    "in_order",
    "is_in_order",
    "open_parquet",
    "reading",
    "s3_options_from_env",
    "table_filesystem",
]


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

    Writers of a local table lock a file in ``lock_dir``. On S3 there is no lock and nothing
    local: delta-rs commits with conditional puts, safe across machines (``commits``).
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

    def lock_path(self, *parts: str) -> Path | None:
        """The lock file of a local table; None on S3, where writers need none."""
        if not self.is_local:
            return None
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


def table_filesystem(store: TableStore, *parts: str) -> tuple[Any, str]:
    """(a pyarrow filesystem, the table's path in it), on a local folder or on S3."""
    if store.is_local:
        from pyarrow import fs

        return fs.LocalFileSystem(), str(Path(store.uri(*parts)).absolute())
    return _s3_filesystem(store.uri(*parts), store.storage_options or {})


# A Delta table never rewrites a file (a commit writes files of new names), so a footer
# parsed once holds while its file exists. An hour-long run's pyramid has a 0.5 MB footer
# (160 row groups) that took 3.5 ms to parse on every plot read. A few files' worth: the
# runs that labellers have open.
FOOTERS_KEPT = 32
_footers: OrderedDict[str, Any] = OrderedDict()
_footers_lock = threading.Lock()


@contextmanager
def open_parquet(filesystem: Any, path: str) -> Iterator[pq.ParquetFile]:
    """A table's data file at ``path`` (absolute, or bucket/key: the footers' key) in
    ``filesystem``, its footer parsed once per process; closed on leaving. (A ParquetFile
    leaves a file it was handed open, so the file is closed here.)"""
    with _footers_lock:
        footer = _footers.get(path)
        if footer is not None:
            _footers.move_to_end(path)
    with filesystem.open_input_file(path) as source:
        file = pq.ParquetFile(source, metadata=footer)
        if footer is None:
            with _footers_lock:
                _footers[path] = file.metadata
                while len(_footers) > FOOTERS_KEPT:
                    _footers.popitem(last=False)
        yield file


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
    # No AWS_S3_ALLOW_UNSAFE_RENAME: delta-rs then commits with If-None-Match conditional puts,
    # which AWS S3 and MinIO honour (and moto, tests/api/storage/test_s3_commits.py).
    return options


def copy_to_store(local: Path, uri: str, options: dict[str, str]) -> None:
    """Copy a file or a folder to an s3:// location (raw logs beside the tables)."""
    from pyarrow import fs as pafs

    s3, base = _s3_filesystem(uri, options)
    pafs.copy_files(
        str(local), base, source_filesystem=pafs.LocalFileSystem(), destination_filesystem=s3
    )


def fetch_from_store(uri: str, local: Path, options: dict[str, str]) -> None:
    """Copy an s3:// file or folder to ``local`` (a worker that lacks the uploaded log)."""
    from pyarrow import fs as pafs

    s3, base = _s3_filesystem(uri, options)
    local.parent.mkdir(parents=True, exist_ok=True)
    # Into a hidden name first, then one rename: a worker killed mid-copy leaves no entry that
    # looks whole (start-up removes the ``.incoming-`` leftovers).
    partial = local.with_name(f".incoming-fetch-{uuid.uuid4().hex}-{local.name}")
    try:
        pafs.copy_files(
            base, str(partial), source_filesystem=s3, destination_filesystem=pafs.LocalFileSystem()
        )
        partial.rename(local)
    except BaseException:
        shutil.rmtree(partial) if partial.is_dir() else partial.unlink(missing_ok=True)
        raise


def in_order(table: pa.Table, keys: list[str]) -> pa.Table:
    """``table`` sorted by ``keys``; free when it already is (tables are written in order).

    Sorting decides on the key columns alone, and only a table out of order pays for moving
    its 3 KB feature rows.
    """
    order = _order(table, keys)
    return table if _identity_order(order) else table.take(order)


def is_in_order(table: pa.Table, keys: list[str]) -> bool:
    """Whether ``in_order`` would leave ``table`` as it is (ties keep their order)."""
    return _identity_order(_order(table, keys))


def _order(table: pa.Table, keys: list[str]) -> pa.Array:
    return pc.sort_indices(table.select(keys), sort_keys=[(k, "ascending") for k in keys])


def _identity_order(order: pa.Array) -> bool:
    return pc.all(pc.equal(order, pa.array(range(len(order)), order.type))).as_py() in (True, None)
