"""Uploaded logs into ingest jobs, for both upload routes (the multipart form and tus), and the
worker's upkeep of resumable uploads: the abandoned expire, the stranded are finished.

Queueing the job is the one database write of an upload; a database that refuses it for a
moment (a lock held past ``db_wait_s``, a connection cut, a server restarting) is tried again
a few times, backing off, before the request gives up with 503. A resumable upload that gives
up records nothing: it keeps every byte, and the worker's next sweep (or the client's next
HEAD, GET or empty PATCH) stores it, so an upload is only ever complete with the error of a log
that cannot be ingested.
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable
from typing import TypeVar

from sqlalchemy.exc import DBAPIError, OperationalError

from ..services import resumable
from ..services.errors import (
    DatabaseMissingError,
    DatabaseUnavailableError,
    UnknownUploadError,
    UploadNotStoredError,
    UploadOffsetError,
    one_line,
    status_for,
)
from ..services.log_store import Received, remove_partial_uploads, stored_for_ingest
from ..services.resumable_sweep import remove_expired, stranded
from ..services.workspace import Workspace
from . import queue
from .requests import IngestJob

log = logging.getLogger("contactlab.uploads")
RETRY_DELAYS_S = (0.25, 0.5, 1.0, 2.0)  # the waits between the attempts to queue the job
RETRY_FOR_S = 10.0  # no new attempt past this: each may itself wait db_wait_s for a lock
SWEEP_EVERY_S = 60.0  # at most; a shorter upload_ttl_s sweeps every quarter of it
T = TypeVar("T")


def store_and_submit(ws: Workspace, received: Received) -> str:
    """Store a received log and queue its ingest; the job's id (the same bytes: the same job).

    The log is stored once; only the job's write is retried (``submit_retrying``)."""
    job = IngestJob(**stored_for_ingest(ws, received))

    def enqueue() -> str:
        with ws.session() as session:  # only now: storing the log must not hold a write session
            return queue.enqueue(session, job).id

    return submit_retrying(enqueue, f"queueing the ingest of {job.digest[:12]}")


def submit_retrying(attempt: Callable[[], T], what: str) -> T:
    """``attempt()``, tried again after each of ``RETRY_DELAYS_S`` while the database refuses
    it for a reason that passes (``transient``), for up to ``RETRY_FOR_S``; the last refusal
    is raised."""
    start = time.monotonic()
    for delay in RETRY_DELAYS_S:
        try:
            return attempt()
        except Exception as err:
            if not transient(err) or time.monotonic() - start + delay > RETRY_FOR_S:
                raise
            log.warning("%s: the database refused (%s); again in %g s", what, _reason(err), delay)
            time.sleep(delay)
    return attempt()  # the last: its refusal is the caller's


def transient(err: BaseException) -> bool:
    """A refusal that waiting may cure: the database busy or unreachable, a connection lost.
    A deleted database file is not one (it needs a person), nor is any bug."""
    if isinstance(err, DatabaseMissingError):
        return False
    if isinstance(err, DatabaseUnavailableError | OperationalError):
        return True
    return isinstance(err, DBAPIError) and err.connection_invalidated


def _reason(err: BaseException) -> str:
    orig = getattr(err, "orig", None)  # a driver's error, without SQLAlchemy's statement dump
    return one_line(orig if orig is not None else err)


def finish(ws: Workspace, upload: resumable.Resumable) -> None:
    """Store and submit a resumable upload whose last byte is here, under its lock, and record
    the outcome. A log that cannot be ingested is refused (4xx) and the upload records why; a
    database that still refuses after the retries raises ``UploadNotStoredError`` (503) and
    records nothing; any other failure (a crash) records nothing either."""
    received = resumable.staged_for_store(ws.settings.layout.logs_dir, upload)
    try:
        job_id = store_and_submit(ws, received)
    except Exception as err:
        status = status_for(err)
        if status is not None and status < 500:
            upload.finished(None, ws.settings.without_paths(one_line(err)))
        elif transient(err):
            log.warning("upload %s not stored yet: %s", upload.state.id, _reason(err))
            raise UploadNotStoredError(
                f"upload {upload.state.id} has all its bytes, but the database is unavailable:"
                " it is stored and its ingest queued once the database is back"
                f" (GET /api/v1/uploads/{upload.state.id} gives its job)"
            ) from err
        raise
    upload.finished(job_id, None)


def sweep_every_s(ws: Workspace) -> float:
    return min(SWEEP_EVERY_S, ws.settings.upload_ttl_s / 4)


def sweep_uploads(ws: Workspace) -> None:
    """The worker's periodic upkeep: staging folders of dead processes removed, expired
    resumable uploads removed with their bytes, stranded ones stored and their jobs queued.
    Whatever a live request holds is left to it."""
    logs = ws.settings.layout.logs_dir
    remove_partial_uploads(logs)
    for upload_id in remove_expired(logs, ws.settings.upload_ttl_s):
        log.info("upload %s expired: removed with its bytes", upload_id)
    for upload in stranded(logs):
        _store_stranded(ws, upload)


def _store_stranded(ws: Workspace, upload: resumable.Resumable) -> None:
    # UploadOffsetError: a request holds it (and is finishing it); UnknownUploadError: it was
    # removed (DELETE) since it was listed. Either way it is not the sweep's.
    with contextlib.suppress(UploadOffsetError, UnknownUploadError), resumable.patching(upload):
        if not upload.unfinished:
            return
        try:
            finish(ws, upload)
        except Exception as err:
            if status_for(err) is None:  # a refused log's state says why, a 503 was logged
                log.exception("storing upload %s failed", upload.state.id)
            return
        log.info("upload %s stored: ingest job %s", upload.state.id, upload.state.job_id)
