"""The worker's sweep of resumable uploads (``api.services.resumable``): expired ones removed
with their bytes, stranded ones (every byte here, the log never stored) listed for finishing.

An upload a request holds (its ``lock`` file ``flock``ed: a PATCH streaming into it, a request
finishing it) is never touched, however old its last byte; the sweep takes the same lock
before it removes anything, so no request can start on an upload while it goes."""

from __future__ import annotations

import shutil
import time
from collections.abc import Iterator
from pathlib import Path

from .errors import UnknownUploadError
from .resumable import TUS_PREFIX, Resumable, find, held, remove, upload_folders


def remove_expired(logs_dir: Path, ttl_s: float, now: float | None = None) -> list[str]:
    """Remove every upload expired by ``now`` (default: the time); the ids removed."""
    now = time.time() if now is None else now
    removed = []
    for folder in upload_folders(logs_dir):
        made = _mtime(folder)  # before the lock file, made in it, changes the folder's time
        with held(folder) as ours:
            if not ours:
                continue
            try:
                upload = find(logs_dir, folder.name.removeprefix(TUS_PREFIX))
            except UnknownUploadError:  # no state: created this instant, or a crash mid-create
                if made + ttl_s <= now:
                    shutil.rmtree(folder, ignore_errors=True)
                continue
            at = upload.expires_at(ttl_s)
            if at is not None and at <= now:
                remove(logs_dir, upload)
                removed.append(upload.state.id)
    return removed


def stranded(logs_dir: Path) -> Iterator[Resumable]:
    """Uploads whose every byte arrived but whose log was never stored (``unfinished``)."""
    for folder in upload_folders(logs_dir):
        try:
            upload = find(logs_dir, folder.name.removeprefix(TUS_PREFIX))
        except UnknownUploadError:  # no state yet, or removed since the folder was listed
            continue
        if upload.unfinished:
            yield upload


def _mtime(folder: Path) -> float:
    try:
        return folder.stat().st_mtime
    except FileNotFoundError:
        return float("inf")  # gone already: nothing to remove
