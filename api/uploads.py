"""Uploaded logs into the content-addressed store: logs/<sha256>.bag|.mcap or a folder.

The multipart body streams to disk while it is hashed, never held whole in memory, and is
refused the moment it passes the size limit. Each upload works in a private staging folder
(``logs/.incoming-<uuid>``): the log is unpacked and checked there, then moved into place with
one atomic link or rename, so a refused upload only ever removes its own staging folder, and
identical uploads racing each other all end at the same stored entry. A rosbag2 folder arrives
as a .zip or .tar archive; an entry that would land outside the folder (absolute, '..', a link)
is refused, and so is an archive that expands past its size or entry cap.
"""

from __future__ import annotations

import errno
import hashlib
import os
import shutil
import tarfile
import uuid
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path, PurePosixPath
from typing import BinaryIO

from python_multipart import MultipartParser
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import parse_options_header
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request

from ingest import open_log
from ingest.errors import UnsupportedLogError
from ingest.pipeline import panda_topics
from ingest.readers import MCAP_MAGIC, ROSBAG1_MAGIC

CHUNK = 1 << 20
FIELDS = {"robot": 64, "topic": 256}  # the form's text fields and their longest values
STAGING_PREFIX = ".incoming-"


class UploadTooLargeError(Exception):
    pass


class BadArchiveError(UnsupportedLogError):
    pass


class BadUploadError(UnsupportedLogError):
    """The request is not the multipart form the upload expects."""


@dataclass(frozen=True)
class ArchiveLimits:
    max_bytes: int  # what all entries may expand to together
    max_files: int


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


async def receive_upload(request: Request, logs_dir: Path, limit_bytes: int) -> Received:
    """Stream the form's ``file`` part to disk (hashed, under the limit) and keep its fields."""
    kind, options = parse_options_header(request.headers.get("content-type", ""))
    if kind != b"multipart/form-data" or not options.get(b"boundary"):
        raise BadUploadError("the upload must be multipart/form-data with a 'file' part")
    staging = new_staging(logs_dir)
    try:
        form = _Form(staging / "body", limit_bytes)
        parser = MultipartParser(options[b"boundary"], form.callbacks())
        try:
            async for chunk in request.stream():
                parser.write(chunk)
                if len(form.pending) >= CHUNK:  # disk writes and hashing off the event loop
                    await run_in_threadpool(form.flush)
            parser.finalize()
        except MultipartParseError as err:
            raise BadUploadError(f"malformed multipart body: {err}") from err
        finally:
            await run_in_threadpool(form.close)
        if not form.ended:
            raise BadUploadError("the multipart body ends before its closing boundary")
        if not form.has_file:
            raise BadUploadError("the upload has no 'file' part")
        return Received(staging, form.body, form.digest.hexdigest(), form.fields)
    except BaseException:
        remove_staging(staging, logs_dir)
        raise


class _Form:
    """python-multipart callbacks: the file part to disk, text fields to memory, both bounded."""

    def __init__(self, body: Path, limit_bytes: int) -> None:
        self.body, self.limit = body, limit_bytes
        self.out: BinaryIO = body.open("wb")
        self.digest = hashlib.sha256()
        self.size = 0
        self.pending = bytearray()
        self.fields: dict[str, str] = {}
        self.has_file = self.ended = False
        self._header_name = self._header_value = b""
        self._disposition = b""
        self._part: str | None = None  # "file", a field's name, or None: ignored
        self._value = bytearray()

    def callbacks(self) -> dict:
        return {
            "on_part_begin": self._begin,
            "on_header_field": lambda d, s, e: self._add("_header_name", d[s:e]),
            "on_header_value": lambda d, s, e: self._add("_header_value", d[s:e]),
            "on_header_end": self._header_end,
            "on_headers_finished": self._headers_finished,
            "on_part_data": self._data,
            "on_part_end": self._end,
            "on_end": lambda: setattr(self, "ended", True),
        }

    def _add(self, attr: str, data: bytes) -> None:
        setattr(self, attr, getattr(self, attr) + data)

    def _begin(self) -> None:
        self._disposition, self._part = b"", None
        self._value.clear()

    def _header_end(self) -> None:
        if self._header_name.lower() == b"content-disposition":
            self._disposition = self._header_value
        self._header_name = self._header_value = b""

    def _headers_finished(self) -> None:
        _, options = parse_options_header(self._disposition)
        name = options.get(b"name", b"").decode("latin-1")
        if name == "file":
            if self.has_file:
                raise BadUploadError("the upload has more than one 'file' part")
            self.has_file = True
        self._part = name if name == "file" or name in FIELDS else None

    def _data(self, data: bytes, start: int, end: int) -> None:
        if self._part == "file":
            self.size += end - start
            if self.size > self.limit:
                raise UploadTooLargeError(f"upload exceeds the {self.limit} byte limit")
            self.pending += data[start:end]
        elif self._part is not None:
            self._value += data[start:end]
            if len(self._value) > 4 * FIELDS[self._part]:  # UTF-8: at most 4 bytes a character
                raise BadUploadError(f"{self._part} is longer than {FIELDS[self._part]} characters")

    def _end(self) -> None:
        if self._part in FIELDS:
            try:
                value = self._value.decode()
            except UnicodeDecodeError as err:
                raise BadUploadError(f"{self._part} is not valid UTF-8") from err
            if len(value) > FIELDS[self._part]:
                raise BadUploadError(f"{self._part} is longer than {FIELDS[self._part]} characters")
            self.fields[self._part] = value

    def flush(self) -> None:
        self.digest.update(self.pending)
        self.out.write(self.pending)
        self.pending.clear()

    def close(self) -> None:
        if not self.out.closed:
            self.flush()
            self.out.close()


def store_upload(
    received: Received, logs_dir: Path, limits: ArchiveLimits, topic: str | None
) -> StoredLog:
    """Unpack and check the log in staging, then move it into the store (once, atomically).

    A log that cannot be ingested raises IngestError, and the store is left as it was.
    """
    staging, name = received.staging, received.digest
    try:
        kind = sniff(received.body)
        if kind in ("bag", "mcap"):
            entry, staged = logs_dir / f"{name}.{kind}", staging / f"{name}.{kind}"
            received.body.rename(staged)
        else:
            entry, staged = logs_dir / name, staging / name
            if not entry.exists():
                unpack(received.body, kind, staged, limits)
            received.body.unlink()
        if entry.exists():  # stored before: check it as it is, never touch it
            path = entry if kind in ("bag", "mcap") else rosbag2_root(entry)
            check_log(path, topic)
            return StoredLog(path, entry, name, created=False)
        root = staged if kind in ("bag", "mcap") else rosbag2_root(staged)
        check_log(root, topic)
        created = _place(staged, entry)
        return StoredLog(entry / root.relative_to(staged), entry, name, created)
    finally:
        remove_staging(staging, logs_dir)


def check_log(path: Path, topic: str | None) -> None:
    """A quick look, so a log that cannot be ingested is refused now rather than queued."""
    with open_log(path) as reader:
        panda_topics(reader, topic)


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
    logs_dir.mkdir(parents=True, exist_ok=True)
    staging = logs_dir / f"{STAGING_PREFIX}{uuid.uuid4().hex}"
    staging.mkdir()
    return staging


def remove_staging(staging: Path, logs_dir: Path) -> None:
    """Remove one upload's own staging folder, and refuse to remove anything else."""
    resolved = staging.resolve()
    if resolved.parent != logs_dir.resolve() or not resolved.name.startswith(STAGING_PREFIX):
        raise ValueError(f"refusing to remove {staging.name!r}: not an upload's staging folder")
    shutil.rmtree(resolved, ignore_errors=True)


def remove_partial_uploads(logs_dir: Path) -> None:
    """On start-up: what an upload or unpack cut short by a dying process left behind."""
    if logs_dir.exists():
        for leftover in [*logs_dir.glob(".incoming-*"), *logs_dir.glob(".unpack-*")]:
            shutil.rmtree(leftover) if leftover.is_dir() else leftover.unlink(missing_ok=True)


def sniff(path: Path) -> str:
    with path.open("rb") as f:
        head = f.read(512)
    if head.startswith(ROSBAG1_MAGIC):
        return "bag"
    if head.startswith(MCAP_MAGIC):
        return "mcap"
    if zipfile.is_zipfile(path):
        return "zip"
    if len(head) >= 262 and head[257:262] == b"ustar":
        return "tar"
    if not head:
        raise UnsupportedLogError("the upload is empty")
    raise UnsupportedLogError(
        "not a ROS1 bag (.bag), an MCAP file (.mcap) or a rosbag2 folder as .zip/.tar"
    )


def _check_member(name: str) -> PurePosixPath:
    member = PurePosixPath(name)
    if member.is_absolute() or ".." in member.parts or name.startswith("\\"):
        raise BadArchiveError(f"archive entry {name!r} would escape its folder; refused")
    return member


class _Budget:
    """What an archive may still expand to; counted as bytes are written, not from headers."""

    def __init__(self, limits: ArchiveLimits) -> None:
        self.limits, self.files, self.bytes = limits, 0, 0

    def entry(self) -> None:
        self.files += 1
        if self.files > self.limits.max_files:
            raise BadArchiveError(f"the archive holds more than {self.limits.max_files} entries")

    def spend(self, n: int) -> None:
        self.bytes += n
        if self.bytes > self.limits.max_bytes:
            raise UploadTooLargeError(
                f"the archive expands past the {self.limits.max_bytes} byte limit"
            )


def _extract(src: BinaryIO, folder: Path, member: PurePosixPath, budget: _Budget) -> None:
    target = folder.joinpath(*member.parts)
    target.parent.mkdir(parents=True, exist_ok=True)
    with target.open("wb") as dst:
        while chunk := src.read(CHUNK):
            budget.spend(len(chunk))
            dst.write(chunk)


def unpack(archive: Path, kind: str, folder: Path, limits: ArchiveLimits) -> None:
    """Extract into ``folder`` (inside the upload's staging folder, removed on any failure)."""
    folder.mkdir()
    budget = _Budget(limits)
    try:
        if kind == "zip":
            with zipfile.ZipFile(archive) as zf:
                for info in zf.infolist():
                    member = _check_member(info.filename)
                    if (info.external_attr >> 16) & 0o170000 == 0o120000:
                        raise BadArchiveError(f"archive entry {info.filename!r} is a link; refused")
                    budget.entry()
                    if not info.is_dir():
                        with zf.open(info) as src:
                            _extract(src, folder, member, budget)
        else:
            with tarfile.open(archive) as tf:
                for info in tf:  # one header at a time: a million entries is not a million objects
                    member = _check_member(info.name)
                    if not (info.isfile() or info.isdir()):
                        raise BadArchiveError(
                            f"archive entry {info.name!r} is not a plain file; refused"
                        )
                    budget.entry()
                    if info.isfile():
                        src = tf.extractfile(info)
                        assert src is not None  # a regular file always has content
                        _extract(src, folder, member, budget)
    except (
        zipfile.BadZipFile,
        tarfile.TarError,
        zlib.error,
        EOFError,
        NotImplementedError,
        RuntimeError,
    ) as err:  # RuntimeError: an encrypted zip
        raise BadArchiveError(f"unreadable archive: {err}") from err
    except OSError as err:  # its message would name server paths; the reason is enough
        raise BadArchiveError(f"unreadable archive: {err.strerror or type(err).__name__}") from err


def rosbag2_root(folder: Path) -> Path:
    """The folder holding metadata.yaml: the archive's top level or its single subfolder."""
    if (folder / "metadata.yaml").is_file():
        return folder
    subdirs = [p for p in folder.iterdir() if p.is_dir()]
    if len(subdirs) == 1 and (subdirs[0] / "metadata.yaml").is_file():
        return subdirs[0]
    raise BadArchiveError("the archive holds no rosbag2 folder (no metadata.yaml)")
