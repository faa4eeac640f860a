"""Removing data files no commit names: what failed or killed writers left on S3.

A failed S3 write leaves its data files (unique names, named by no commit) rather than take a
lock to clean them up. ``vacuum`` deletes such files once older than a retention period:
longer than any write in progress takes, whose files are not committed yet. Files that any
commit in the log names are kept, removed ones too, so every old version stays readable
(dataset version N is Delta version N - 1). delta-rs's own vacuum would delete those.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any
from urllib.parse import unquote

from .storage import TableStore, table_filesystem

__all__ = ["Vacuumed", "named_files", "table_parts", "vacuum"]


@dataclass(frozen=True)
class Vacuumed:
    table: str
    files: list[str]  # relative to the table's root
    bytes: int
    deleted: bool  # False on a dry run


def table_parts(store: TableStore) -> list[tuple[str, ...]]:
    """Every table of a store: the windows table and each dataset's."""
    windows = [("windows",)] if "windows" in store.list_tables() else []
    return windows + [("datasets", name) for name in store.list_tables("datasets")]


def named_files(fs: Any, base: str) -> set[str]:
    """Paths (relative to the table) that a commit still in the log adds or removes."""
    from pyarrow import fs as pafs

    log = fs.get_file_info(pafs.FileSelector(f"{base}/_delta_log", allow_not_found=True))
    named: set[str] = set()
    for entry in log:
        if not entry.path.endswith(".json"):
            continue
        with fs.open_input_stream(entry.path) as stream:
            lines = stream.read().decode().splitlines()
        for line in lines:
            action = json.loads(line) if line.strip() else {}
            for kind in ("add", "remove"):
                if kind in action:
                    named.add(unquote(action[kind]["path"]))
    return named


def vacuum(
    store: TableStore, parts: tuple[str, ...], retention_hours: float, *, dry_run: bool
) -> Vacuumed:
    """Delete (or, on a dry run, list) the table's unnamed data files older than the retention."""
    from pyarrow import fs as pafs

    fs, base = table_filesystem(store, *parts)
    # Live files a checkpoint holds (its older JSON commits cleaned up) count as named too.
    table = store.table(*parts)
    # file_uris() are absolute: s3://bucket/prefix/… on S3 but a bare /path/… for a local table,
    # whose table_uri is file:///path/: strip either root.
    root = table.table_uri.rstrip("/") + "/"
    roots = (root, root.removeprefix("file://"))
    live = set()
    for uri in table.file_uris():
        path = unquote(uri)
        for prefix in roots:
            path = path.removeprefix(prefix)
        live.add(path)
    named = named_files(fs, base) | live
    cutoff = datetime.now(UTC) - timedelta(hours=retention_hours)
    found = []
    for entry in fs.get_file_info(pafs.FileSelector(base, recursive=True)):
        relative = entry.path[len(base) + 1 :]
        if (
            entry.type == pafs.FileType.File
            and relative.endswith(".parquet")
            and not relative.startswith("_delta_log/")
            and relative not in named
            and entry.mtime is not None
            and entry.mtime.astimezone(UTC) < cutoff
        ):
            found.append(entry)
    if not dry_run:
        for entry in found:
            fs.delete_file(entry.path)
    return Vacuumed(
        "/".join(parts),
        sorted(e.path[len(base) + 1 :] for e in found),
        sum(e.size for e in found),
        not dry_run,
    )
