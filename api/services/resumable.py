"""Resumable uploads (tus 1.0.0): an upload's state between its requests, on disk.

Each upload has its own folder, ``logs/.tus-<uuid>``, holding ``state.json`` (length,
metadata, and once complete its job or its error) and ``body``, the bytes received so far: the
upload's offset is the body's size, so a PATCH cut off mid-way keeps what arrived, and a
restarted server still knows where every upload stands (start-up removes ``.incoming-``
staging folders, not these). When the last byte arrives the body moves into a fresh
``.incoming-`` staging folder and goes the way of a ``POST /runs`` upload. Removing an upload
only ever removes its own ``.tus-`` folder.
"""

from __future__ import annotations

import base64
import binascii
import fcntl
import hashlib
import json
import os
import re
import shutil
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .errors import UnknownUploadError, UploadOffsetError, UploadTooLargeError
from .uploads import CHUNK, BadUploadError, Received, new_staging

TUS_PREFIX = ".tus-"
METADATA_LIMITS = {"filename": 255, "robot": 64, "topic": 256, "contact_label": 64}
_ID = re.compile(r"[0-9a-f]{32}")


@dataclass
class UploadState:
    id: str
    length: int
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    job_id: str | None = None
    error: str | None = None


@dataclass
class Resumable:
    """One upload's folder and state."""

    folder: Path
    state: UploadState

    @property
    def body(self) -> Path:
        return self.folder / "body"

    @property
    def offset(self) -> int:
        if self.state.complete:
            return self.state.length
        # No body and not complete: the last PATCH has moved it to be stored and is finishing.
        return self.body.stat().st_size if self.body.exists() else self.state.length

    def save(self) -> None:
        """Written aside, then renamed: a reader never sees half a state file."""
        tmp = self.folder / "state.json.tmp"
        tmp.write_text(json.dumps(asdict(self.state)))
        tmp.replace(self.folder / "state.json")

    def public(self) -> dict[str, object]:
        s = self.state
        return {
            "id": s.id,
            "offset": self.offset,
            "length": s.length,
            "complete": s.complete,
            "job_id": s.job_id,
            "error": s.error,
        }


def parse_metadata(header: str) -> dict[str, str]:
    """tus ``Upload-Metadata``: comma-separated ``key base64value`` pairs (value optional)."""
    metadata: dict[str, str] = {}
    for pair in filter(None, (p.strip() for p in header.split(","))):
        key, _, encoded = pair.partition(" ")
        try:
            value = base64.b64decode(encoded.strip(), validate=True).decode()
        except (binascii.Error, UnicodeDecodeError) as err:
            raise BadUploadError(f"Upload-Metadata {key}: not base64 of UTF-8 text") from err
        if key in METADATA_LIMITS and len(value) > METADATA_LIMITS[key]:
            raise BadUploadError(f"{key} is longer than {METADATA_LIMITS[key]} characters")
        metadata[key] = value
    return metadata


def create(logs_dir: Path, length: int, metadata: dict[str, str], limit_bytes: int) -> Resumable:
    if length > limit_bytes:
        raise UploadTooLargeError(f"Upload-Length {length} exceeds the {limit_bytes} byte limit")
    upload_id = uuid.uuid4().hex
    folder = logs_dir / f"{TUS_PREFIX}{upload_id}"
    logs_dir.mkdir(parents=True, exist_ok=True)
    folder.mkdir()
    upload = Resumable(folder, UploadState(upload_id, length, metadata))
    upload.body.touch()
    upload.save()
    return upload


def find(logs_dir: Path, upload_id: str) -> Resumable:
    folder = logs_dir / f"{TUS_PREFIX}{upload_id}"
    if not _ID.fullmatch(upload_id) or not (folder / "state.json").is_file():
        raise UnknownUploadError(f"no upload {upload_id[:64]}")
    return Resumable(folder, UploadState(**json.loads((folder / "state.json").read_text())))


def remove(logs_dir: Path, upload: Resumable) -> None:
    """Remove one upload's own folder, and refuse to remove anything else."""
    resolved = upload.folder.resolve()
    if resolved.parent != logs_dir.resolve() or not resolved.name.startswith(TUS_PREFIX):
        raise ValueError(f"refusing to remove {upload.folder.name!r}: not an upload's folder")
    shutil.rmtree(resolved, ignore_errors=True)


@contextmanager
def patching(upload: Resumable) -> Iterator[None]:
    """One PATCH of an upload at a time, across processes: a second one is refused (409).

    The state is read again under the lock: another request may have finished or removed the
    upload since it was found."""
    try:
        lock = (upload.folder / "lock").open("w")
    except FileNotFoundError:  # removed (tus termination) since it was found
        raise UnknownUploadError(f"no upload {upload.state.id}") from None
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise UploadOffsetError(
                f"upload {upload.state.id} is being written by another request; retry after it"
            ) from None
        try:
            upload.state = find(upload.folder.parent, upload.state.id).state
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


class Appender:
    """Appends a PATCH's bytes at the upload's offset, never past its length. ``abandon``
    cuts the body back to where the PATCH began (a PATCH refused half-way adds nothing)."""

    def __init__(self, upload: Resumable, start: int) -> None:
        self.upload, self.start = upload, start
        self.out = upload.body.open("r+b")
        self.out.seek(start)
        self.written = 0
        self.pending = bytearray()

    def add(self, data: bytes) -> None:
        room = self.upload.state.length - self.start - self.written - len(self.pending)
        if len(data) > room:
            raise UploadTooLargeError(
                f"the PATCH goes past the upload's Upload-Length of {self.upload.state.length}"
            )
        self.pending += data

    def flush(self) -> None:
        self.out.write(self.pending)
        self.written += len(self.pending)
        self.pending.clear()

    def close(self) -> None:
        self.flush()
        self.out.flush()
        os.fsync(self.out.fileno())
        self.out.close()

    def abandon(self) -> None:
        self.pending.clear()
        self.out.truncate(self.start)
        self.out.close()


def staged_for_store(logs_dir: Path, upload: Resumable) -> Received:
    """The complete body, moved into a fresh ``.incoming-`` staging folder and hashed, as a
    multipart upload would arrive at ``stored_for_ingest``."""
    staging = new_staging(logs_dir)
    body = staging / "body"
    upload.body.rename(body)
    digest = hashlib.sha256()
    with body.open("rb") as f:
        while chunk := f.read(CHUNK * 4):
            digest.update(chunk)
    fields = {
        k: v for k, v in upload.state.metadata.items() if k in METADATA_LIMITS and k != "filename"
    }
    return Received(staging, body, digest.hexdigest(), fields)
