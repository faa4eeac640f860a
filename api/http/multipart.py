"""Upload bodies: the multipart form streamed to disk, hashed, under the size limit.

The body is never held whole in memory and is refused the moment it passes the limit. It lands
in the upload's own staging folder; ``api.services.log_store`` unpacks, checks and stores it,
and ``api.jobs.finish_upload`` queues its ingest.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO

from python_multipart import MultipartParser
from python_multipart.exceptions import MultipartParseError
from python_multipart.multipart import parse_options_header
from starlette.concurrency import run_in_threadpool
from starlette.requests import Request

from dataset.schema import CONTACT_LABELS

from ..services.errors import UploadTooLargeError
from ..services.log_archives import UPLOAD_CHUNK_BYTES
from ..services.log_store import (
    BadUploadError,
    Received,
    new_staging,
    original_name,
    remove_staging,
)

if TYPE_CHECKING:  # a TypedDict that python_multipart defines for type checkers only
    from python_multipart.multipart import MultipartCallbacks

# The form's text fields and their longest values.
FIELDS = {"robot": 64, "topic": 256, "contact_label": 64}


def check_contact_label(value: str | None) -> None:
    """A named contact label is one of the vocabulary's, whatever the log (as the CLI's
    ``--contact-label`` choice): refused before the log is stored, a tus upload before its
    first byte. Empty or absent: none."""
    if value and value not in CONTACT_LABELS:
        raise BadUploadError(
            f"contact_label {value[:64]!r} is not one of {', '.join(CONTACT_LABELS)}"
        )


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
                # disk writes and hashing off the event loop, a chunk at a time
                if len(form.pending) >= UPLOAD_CHUNK_BYTES:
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

    def callbacks(self) -> MultipartCallbacks:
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
            filename = options.get(b"filename", b"").decode("utf-8", "replace")
            if original := original_name(filename):
                self.fields["filename"] = original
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
            if self._part == "contact_label":
                check_contact_label(value)
            self.fields[self._part] = value

    def flush(self) -> None:
        self.digest.update(self.pending)
        self.out.write(self.pending)
        self.pending.clear()

    def close(self) -> None:
        if not self.out.closed:
            self.flush()
            self.out.close()
