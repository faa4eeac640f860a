"""Uploaded logs into the content-addressed store: logs/<sha256>.bag|.mcap or a folder.

Each upload works in a private staging folder (``logs/.incoming-<uuid>``): the log is unpacked
and checked there, then moved into place with one atomic link or rename, so a refused upload
only ever removes its own staging folder, and identical uploads racing each other all end at
the same stored entry. A rosbag2 folder arrives as a .zip or .tar archive, which ``log_archives``
unpacks within its limits.
"""

from __future__ import annotations

import errno
import fcntl
import os
import shutil
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from dataset.storage import copy_to_store
from ingest import open_log
from ingest.errors import UnsupportedLogError
from ingest.pipeline import panda_topics

from .log_archives import ArchiveLimits, rosbag2_root, sniff, unpack
from .workspace import Workspace

SINGLE_FILES = ("bag", "mcap", "csv")  # stored as logs/<digest>.<kind>; the others unpack
STAGING_PREFIX = ".incoming-"
CREATING_PREFIX = ".creating-"  # a staging folder before its owner's lock is taken
OWNER = ".owner"  # flock'ed by the process the staging folder belongs to
UNOWNED_GRACE_S = 3600.0
_HELD: dict[Path, TextIO] = {}  # this process's staging folders: their locked owner files


class BadUploadError(UnsupportedLogError):
    """The request is not the multipart form the upload expects."""


@dataclass
class StoredLog:
    path: Path  # the file, or the rosbag2 folder inside the stored archive
    entry: Path  # what the store holds for this upload: logs/<digest>.<kind> or logs/<digest>
    digest: str
    created: bool  # False: the same bytes were uploaded before


@dataclass
class Received:
    """A multipart upload streamed into its staging folder, not yet in the store."""

    staging: Path
    body: Path
    digest: str
    fields: dict[str, str] = field(default_factory=dict)


def stored_for_ingest(ws: Workspace, received: Received) -> dict[str, Any]:
    """Store a received upload and return what its ingest job needs to know.

    On S3 the raw log is copied beside the tables, for workers on other machines. A log that
    cannot be ingested raises IngestError, and the store is left as it was.
    """
    settings = ws.settings
    robot = received.fields.get("robot") or "panda"
    topic = received.fields.get("topic") or None
    contact_label = received.fields.get("contact_label") or None
    limits = ArchiveLimits(
        settings.archive_size_factor * settings.upload_limit_bytes, settings.archive_max_files
    )
    stored = store_upload(received, settings.layout.logs_dir, limits, topic, contact_label)
    params = {"path": str(stored.path), "robot": robot, "topic": topic, "digest": stored.digest}
    if contact_label is not None:
        params["contact_label"] = contact_label
    params["filename"] = original_name(received.fields.get("filename", ""))
    if settings.storage_url and not ws.tables.is_local:
        uri = f"{settings.storage_url.rstrip('/')}/logs/{stored.entry.name}"
        if stored.created:
            copy_to_store(stored.entry, uri, ws.tables.storage_options or {})
        params |= {"log_uri": uri, "log_entry": str(stored.entry)}
    return params


FILENAME_CHARS = 255  # of an uploaded file's name, kept as the run's ``filename``


def original_name(sent: str) -> str | None:
    """The name a client gave its file (multipart filename or tus metadata), as the run keeps
    it: the last path component, without control characters, at most FILENAME_CHARS."""
    base = sent.replace("\\", "/").rsplit("/", 1)[-1]
    return "".join(c for c in base if c.isprintable())[:FILENAME_CHARS] or None


def store_upload(
    received: Received,
    logs_dir: Path,
    limits: ArchiveLimits,
    topic: str | None,
    contact_label: str | None = None,
) -> StoredLog:
    """Unpack and check the log in staging, then move it into the store (once, atomically).

    A log that cannot be ingested raises IngestError, and the store is left as it was.
    """
    staging, name = received.staging, received.digest
    try:
        kind = sniff(received.body)
        if kind in SINGLE_FILES:
            entry, staged = logs_dir / f"{name}.{kind}", staging / f"{name}.{kind}"
            received.body.rename(staged)
        else:
            entry, staged = logs_dir / name, staging / name
            if not entry.exists():
                unpack(received.body, kind, staged, limits)
            received.body.unlink()
        if entry.exists():  # stored before: check it as it is, never touch it
            path = entry if kind in SINGLE_FILES else rosbag2_root(entry)
            check_log(path, topic, contact_label)
            return StoredLog(path, entry, name, created=False)
        root = staged if kind in SINGLE_FILES else rosbag2_root(staged)
        check_log(root, topic, contact_label)
        created = _place(staged, entry)
        return StoredLog(entry / root.relative_to(staged), entry, name, created)
    finally:
        remove_staging(staging, logs_dir)


def check_log(path: Path, topic: str | None, contact_label: str | None = None) -> None:
    """A quick look, so a log that cannot be ingested is refused now rather than queued: its
    Panda topics, and the labels it carries (a CSV recording's, read whole: they are small)."""
    with open_log(path) as reader:
        for found in panda_topics(reader, topic):
            reader.labels(found, contact_label)


def _place(staged: Path, entry: Path) -> bool:
    """Move ``staged`` to ``entry``; False if an identical upload got there first."""
    try:
        if staged.is_dir():
            staged.rename(entry)  # a folder onto an existing, non-empty one fails: no mixing
        else:
            os.link(staged, entry)  # unlike a rename, refuses to replace an existing file
    except OSError as err:
        if err.errno in (errno.EEXIST, errno.ENOTEMPTY) and entry.exists():
            return False
        raise
    return True


def new_staging(logs_dir: Path) -> Path:
    """A private staging folder, locked by this process until ``remove_staging``.

    The owner's lock is taken inside a ``.creating-`` folder that is then renamed, so a
    ``.incoming-`` folder never exists unlocked while its process lives."""
    logs_dir.mkdir(parents=True, exist_ok=True)
    name = uuid.uuid4().hex
    creating = logs_dir / f"{CREATING_PREFIX}{name}"
    creating.mkdir()
    owner = (creating / OWNER).open("w")
    fcntl.flock(owner, fcntl.LOCK_EX)
    staging = logs_dir / f"{STAGING_PREFIX}{name}"
    creating.rename(staging)
    _HELD[staging] = owner
    return staging


def remove_staging(staging: Path, logs_dir: Path) -> None:
    """Remove one upload's own staging folder, and refuse to remove anything else."""
    resolved = staging.resolve()
    if resolved.parent != logs_dir.resolve() or not resolved.name.startswith(STAGING_PREFIX):
        raise ValueError(f"refusing to remove {staging.name!r}: not an upload's staging folder")
    shutil.rmtree(resolved, ignore_errors=True)
    owner = _HELD.pop(staging, None)
    if owner is not None:
        owner.close()  # the lock goes with the descriptor


def remove_partial_uploads(logs_dir: Path) -> None:
    """On start-up: what an upload or unpack cut short by a dying process left behind.

    Uploads of live processes, this data dir's other servers and workers included, stay: their
    staging folder's owner file is locked (``flock``, released by the kernel when its process
    dies). A folder with no owner file is an older version's, or a ``.creating-`` one a moment
    old: it goes once it is an hour old."""
    if not logs_dir.exists():
        return
    for pattern in (f"{STAGING_PREFIX}*", f"{CREATING_PREFIX}*", ".unpack-*"):
        for leftover in logs_dir.glob(pattern):
            if not leftover.is_dir():
                leftover.unlink(missing_ok=True)
            elif not _owned(leftover):
                shutil.rmtree(leftover, ignore_errors=True)


def _owned(folder: Path) -> bool:
    """Whether a live process holds ``folder`` (or may be about to: a young unowned one)."""
    try:
        owner = (folder / OWNER).open("r")
    except FileNotFoundError:
        return time.time() - folder.stat().st_mtime < UNOWNED_GRACE_S
    with owner:
        try:
            fcntl.flock(owner, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
    return False
