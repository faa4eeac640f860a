"""Resumable uploads (tus 1.0.0): an upload's state between its requests, on disk.

Each upload has its own folder, ``logs/.tus-<uuid>``, holding ``state.json`` (length,
metadata, and once complete its job or its error) and ``body``, the bytes received so far: the
upload's offset is the body's size, so a PATCH cut off mid-way keeps what arrived, and a
restarted server still knows where every upload stands. When the last byte arrives the body is
linked into a fresh ``.incoming-`` staging folder and goes the way of a ``POST /runs`` upload;
the upload keeps its own link until its outcome is saved, so a server that dies while storing
it leaves every byte, and the next request about the upload (or the worker's sweep) finishes it.
An upload left unwritten for the data dir's ``upload_ttl_s`` expires: it is gone for every
request, and the sweep removes its folder. Removing an upload only ever removes its own
``.tus-`` folder, and never one a request holds (its ``lock`` file is ``flock``ed)."""

from __future__ import annotations

import base64
import binascii
import contextlib
import fcntl
import hashlib
import json
import os
import re
import shutil
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .errors import UnknownUploadError, UploadOffsetError, UploadTooLargeError
from .log_archives import UPLOAD_CHUNK_BYTES
from .log_store import BadUploadError, Received, new_staging

TUS_PREFIX = ".tus-"
METADATA_LIMITS = {"filename": 255, "robot": 64, "topic": 256, "contact_label": 64}
METADATA_HEADER_LIMIT = 4096  # base64 of the longest known values, with room to spare
_ID = re.compile(r"[0-9a-f]{32}")


@dataclass
class UploadState:
    id: str
    length: int
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = False
    job_id: str | None = None
    error: str | None = None
    owner: str | None = None  # the id of the token that created it (None: made before owners)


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
        try:
            return self.body.stat().st_size
        except FileNotFoundError:  # completed (and its body let go) since its state was read
            return self.state.length

    @property
    def unfinished(self) -> bool:
        """Every byte is here but the log was never stored: its server died while storing it,
        or the database was busy. Storing it again is safe: the same bytes are the same job."""
        return not self.state.complete and self.offset == self.state.length

    def last_active(self) -> float:
        """When the upload last changed (its last byte written, or its outcome saved), in
        seconds since the epoch."""
        times = []
        for path in (self.body, self.folder / "state.json"):
            with contextlib.suppress(FileNotFoundError):
                times.append(path.stat().st_mtime)
        return max(times, default=0.0)

    def expires_at(self, ttl_s: float) -> float | None:
        """When the upload expires unless written to first; None while every byte is here and
        the log is not stored yet: nobody needs to send anything, the server owes the store."""
        return None if self.unfinished else self.last_active() + ttl_s

    def finished(self, job_id: str | None, error: str | None) -> None:
        """Record the outcome, then let go of the body (the store has its own link)."""
        self.state.complete, self.state.job_id, self.state.error = True, job_id, error
        self.save()
        self.body.unlink(missing_ok=True)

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
    """tus ``Upload-Metadata``: comma-separated ``key base64value`` pairs (value optional).

    Only the keys this server uses are kept (``METADATA_LIMITS``); others are checked and
    dropped, and the header as a whole is bounded, so a client cannot park data in the state."""
    if len(header) > METADATA_HEADER_LIMIT:
        raise BadUploadError(f"Upload-Metadata is longer than {METADATA_HEADER_LIMIT} bytes")
    metadata: dict[str, str] = {}
    for pair in filter(None, (p.strip() for p in header.split(","))):
        key, _, encoded = pair.partition(" ")
        try:
            value = base64.b64decode(encoded.strip(), validate=True).decode()
        except (binascii.Error, UnicodeDecodeError) as err:
            raise BadUploadError(f"Upload-Metadata {key}: not base64 of UTF-8 text") from err
        if key not in METADATA_LIMITS:
            continue
        if len(value) > METADATA_LIMITS[key]:
            raise BadUploadError(f"{key} is longer than {METADATA_LIMITS[key]} characters")
        metadata[key] = value
    return metadata


def create(
    logs_dir: Path, length: int, metadata: dict[str, str], limit_bytes: int, owner: str
) -> Resumable:
    if length > limit_bytes:
        raise UploadTooLargeError(f"Upload-Length {length} exceeds the {limit_bytes} byte limit")
    upload_id = uuid.uuid4().hex
    folder = logs_dir / f"{TUS_PREFIX}{upload_id}"
    logs_dir.mkdir(parents=True, exist_ok=True)
    folder.mkdir()
    upload = Resumable(folder, UploadState(upload_id, length, metadata, owner=owner))
    upload.body.touch()
    upload.save()
    return upload


def find(
    logs_dir: Path, upload_id: str, caller: str | None = None, ttl_s: float | None = None
) -> Resumable:
    """The upload ``upload_id`` if ``caller`` (a token id) owns it; None: any caller (an admin).

    Another caller's upload is "no upload", exactly as one that does not exist: its id says
    nothing about who uploads what. So is one that expired (``ttl_s``) and awaits the sweep:
    the client was told when (``Upload-Expires``) and starts a new upload. One a request holds
    has not expired: a PATCH stalled with its last bytes not yet flushed goes on."""
    folder = logs_dir / f"{TUS_PREFIX}{upload_id}"
    if not _ID.fullmatch(upload_id) or not (folder / "state.json").is_file():
        raise UnknownUploadError(f"no upload {upload_id[:64]}")
    upload = Resumable(folder, _read_state(folder))
    if caller is not None and upload.state.owner != caller:
        raise UnknownUploadError(f"no upload {upload_id}")
    if ttl_s is not None and (at := upload.expires_at(ttl_s)) is not None and at <= time.time():
        with held(folder) as idle:
            if idle:
                raise UnknownUploadError(f"no upload {upload_id}")
    if not upload.state.complete and not upload.body.exists():
        upload.state = _read_state(folder)  # it may have completed since
        if not upload.state.complete:
            # Its bytes were lost (a server older than this one died while storing it): the
            # upload starts again at offset 0, which HEAD tells the client.
            upload.body.touch()
    return upload


def _read_state(folder: Path) -> UploadState:
    return UploadState(**json.loads((folder / "state.json").read_text()))


def upload_folders(logs_dir: Path) -> list[Path]:
    """Every upload's folder under ``logs_dir`` (not every folder named like one)."""
    if not logs_dir.is_dir():
        return []
    found = logs_dir.glob(f"{TUS_PREFIX}*")
    return sorted(f for f in found if _ID.fullmatch(f.name.removeprefix(TUS_PREFIX)) and f.is_dir())


def remove(logs_dir: Path, upload: Resumable) -> None:
    """Remove one upload's own folder, and refuse to remove anything else."""
    resolved = upload.folder.resolve()
    if resolved.parent != logs_dir.resolve() or not resolved.name.startswith(TUS_PREFIX):
        raise ValueError(f"refusing to remove {upload.folder.name!r}: not an upload's folder")
    shutil.rmtree(resolved, ignore_errors=True)


@contextmanager
def held(folder: Path) -> Iterator[bool]:
    """The upload's lock, across processes, if nobody holds it: True while this holds it;
    False if another request (or the sweep) does, or the folder is gone."""
    try:
        lock = (folder / "lock").open("w")
    except FileNotFoundError:  # removed (tus termination, expiry) since it was found
        yield False
        return
    with lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        try:
            yield True
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@contextmanager
def patching(upload: Resumable) -> Iterator[None]:
    """One PATCH (or finishing, or removal) of an upload at a time, across processes: a second
    one is refused (409).

    The state is read again under the lock: another request may have finished or removed the
    upload since it was found."""
    with held(upload.folder) as ours:
        if not ours and not upload.folder.is_dir():
            raise UnknownUploadError(f"no upload {upload.state.id}")
        if not ours:
            raise UploadOffsetError(
                f"upload {upload.state.id} is being written by another request; retry after it"
            )
        upload.state = find(upload.folder.parent, upload.state.id).state
        yield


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
    os.link(upload.body, body)  # the upload keeps its bytes until its outcome is saved
    digest = hashlib.sha256()
    with body.open("rb") as f:
        while chunk := f.read(UPLOAD_CHUNK_BYTES * 4):
            digest.update(chunk)
    fields = {k: v for k, v in upload.state.metadata.items() if k in METADATA_LIMITS}
    return Received(staging, body, digest.hexdigest(), fields)
