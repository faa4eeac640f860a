"""Jobs in the database: created idempotently, claimed atomically, finished once."""

from __future__ import annotations

import hashlib
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import select, text, update
from sqlalchemy.orm import Session

from labeling import Job

INTERRUPTED = "interrupted: the server stopped while the job ran"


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
    """On start-up: jobs left running by a process that died are failed, with the reason."""
    result = session.execute(
        update(Job)
        .where(Job.state == "running")
        .values(state="failed", error=INTERRUPTED, updated_at=datetime.now(UTC))
    )
    return result.rowcount
