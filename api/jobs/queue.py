"""Jobs in the database: created idempotently, claimed atomically, finished once."""

from __future__ import annotations

import hashlib
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import func, select, text, update
from sqlalchemy.orm import Session

from labeling import Job

from ..services.errors import NotCancellableError, UnknownJobError
from .requests import REQUESTS, JobRequest

KINDS = tuple(REQUESTS)
INTERRUPTED = "interrupted: the server stopped while the job ran"
STATES = ("queued", "running", "succeeded", "failed")
# Kinds whose running work happens in a child process the worker can stop: the others (ingest,
# dataset build) run in the worker's thread and can only be cancelled while queued.
STOPPABLE = ("train", "retrain")


def submit(session: Session, kind: str, key: str, params: dict[str, Any]) -> Job:
    """The job for this work: an existing queued, running or succeeded one, else a new one.

    Identical submits racing each other get one job. On PostgreSQL a transaction-scoped
    advisory lock on (kind, key) orders them, so the later one finds the first one's row once
    that commits. On SQLite a writing session holds the database's write lock from its start
    (``BEGIN IMMEDIATE``, labeling.db), so the look-up and the insert never interleave.
    """
    if session.get_bind().dialect.name == "postgresql":
        digest = hashlib.sha256(f"{kind}\0{key}".encode()).digest()
        lock = int.from_bytes(digest[:8], "big", signed=True)
        session.execute(text("SELECT pg_advisory_xact_lock(:lock)"), {"lock": lock})
    existing = session.scalar(
        select(Job)
        .where(Job.kind == kind, Job.key == key, Job.state != "failed")
        .order_by(Job.created_at.desc())
    )
    if existing is not None:
        return existing
    job = Job(id=uuid.uuid4().hex, kind=kind, key=key, state="queued", progress=0.0, params=params)
    session.add(job)
    session.flush()
    return job


def enqueue(session: Session, request: JobRequest) -> Job:
    """``submit`` for a typed request: its kind, its key and its params."""
    return submit(session, request.kind, request.key(), request.params())


def claim_next(session: Session, worker: str) -> Job | None:
    """Move the oldest queued job to running for ``worker``; None if there is none.

    The conditional UPDATE is the claim: of two workers racing for a job, one matches a row.
    """
    candidate = session.scalar(
        select(Job.id).where(Job.state == "queued").order_by(Job.created_at).limit(1)
    )
    if candidate is None:
        return None
    claimed = session.execute(
        update(Job)
        .where(Job.id == candidate, Job.state == "queued")
        .values(state="running", worker=worker, updated_at=datetime.now(UTC))
    )
    if claimed.rowcount != 1:
        return None
    return session.get(Job, candidate)


def set_progress(session: Session, job_id: str, progress: float) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id, Job.state == "running")
        .values(progress=min(max(progress, 0.0), 1.0), updated_at=datetime.now(UTC))
    )


def finish(
    session: Session, job_id: str, *, result: dict | None = None, error: str | None = None
) -> None:
    session.execute(
        update(Job)
        .where(Job.id == job_id)
        .values(
            state="failed" if error else "succeeded",
            progress=1.0 if error is None else Job.progress,
            result=result,
            error=error[:2000] if error else None,
            updated_at=datetime.now(UTC),
        )
    )


def fail_interrupted(session: Session) -> int:
    """On start-up: jobs left running by a process that died are failed, with the reason (a
    job cancelled while it ran keeps "cancelled by ...")."""
    result = session.execute(
        update(Job)
        .where(Job.state == "running")
        .values(
            state="failed",
            error=func.coalesce(Job.error, INTERRUPTED),
            updated_at=datetime.now(UTC),
        )
    )
    return result.rowcount


def require_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise UnknownJobError(f"no job {job_id}")
    return job


def list_jobs(
    session: Session, state: str | None = None, kind: str | None = None, limit: int = 100
) -> list[Job]:
    """The newest jobs first, optionally of one state and kind."""
    query = select(Job).order_by(Job.created_at.desc()).limit(limit)
    if state:
        query = query.where(Job.state == state)
    if kind:
        query = query.where(Job.kind == kind)
    return list(session.scalars(query))


def cancel(session: Session, job: Job, by: str) -> Job:
    """Cancel a job: a queued one fails at once; a running training is marked, and the worker
    stops its training process and fails it. Either way the error says who cancelled it.

    The request is recorded in ``error`` while the job still runs (no new column: a running
    job has no error otherwise), so ``GET /jobs/{id}`` shows it before the worker acts.
    """
    reason = f"cancelled by {by}"
    now = datetime.now(UTC)
    queued = session.execute(
        update(Job)
        .where(Job.id == job.id, Job.state == "queued")
        .values(state="failed", error=reason, updated_at=now)
    )
    if queued.rowcount != 1:  # not (or no longer) queued
        session.refresh(job)
        if job.state != "running":
            raise NotCancellableError(f"job {job.id} has already {job.state}")
        if job.kind not in STOPPABLE:
            raise NotCancellableError(
                f"a running {job.kind} job cannot be stopped; only queued jobs and running "
                "trainings can be cancelled"
            )
        session.execute(
            update(Job)
            .where(Job.id == job.id, Job.state == "running", Job.error.is_(None))
            .values(error=reason, updated_at=now)
        )
    session.flush()
    session.refresh(job)
    return job


def cancel_requested(session: Session, job_id: str) -> str | None:
    """The cancel reason recorded on a running job, if someone cancelled it."""
    return session.scalar(select(Job.error).where(Job.id == job_id, Job.state == "running"))
