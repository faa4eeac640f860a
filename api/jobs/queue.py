"""Jobs in the database: created idempotently, claimed atomically under a lease, finished once.

A claim is leased: the worker renews it while the job runs (api.jobs.lease), and a job whose
lease ran out is failed by whichever process looks next. Every write of a claim names its
token, so a worker whose claim was taken from it cannot overwrite what was decided since.
"""

from __future__ import annotations

import uuid
from collections.abc import Collection, Mapping
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta
from typing import Any, cast

from sqlalchemy import ColumnElement, CursorResult, Executable, func, or_, select, text, update
from sqlalchemy.dialects.postgresql import insert as pg_insert
from sqlalchemy.dialects.sqlite import insert as sqlite_insert
from sqlalchemy.orm import Session

from ..services.errors import UnknownJobError
from .models import Job, JobState
from .requests import JobKind, JobRequest, Params, StoredParams

# The predicate of the unique index uq_jobs_live_key.
LIVE = text(f"state != '{JobState.FAILED}'")
INTERRUPTED = "interrupted: the server stopped while the job ran"


def submit(session: Session, kind: JobKind, key: str, params: Params) -> Job:
    """The job for this work: an existing queued, running or succeeded one, else a new one.

    Identical submits racing each other get one job: a unique index on (kind, key) over the
    jobs not failed lets one insert land, and the others' ``ON CONFLICT DO NOTHING`` waits for
    it to commit and then finds its row. (On SQLite a writing session also holds the write lock
    from its start, ``BEGIN IMMEDIATE`` in labeling.db, so the two never interleave at all.)
    """
    existing = _live(session, kind, key)
    if existing is not None:
        return existing
    now = _now(session)
    insert = pg_insert if session.get_bind().dialect.name == "postgresql" else sqlite_insert
    session.execute(
        insert(Job)
        .values(id=uuid.uuid4().hex, kind=kind, key=key, state=JobState.QUEUED, progress=0.0)
        .values(params=params, created_at=now, updated_at=now)
        .on_conflict_do_nothing(index_elements=["kind", "key"], index_where=LIVE)
    )
    job = _live(session, kind, key)
    assert job is not None  # ours, or the one whose insert won
    return job


def _live(session: Session, kind: JobKind, key: str) -> Job | None:
    return session.scalar(
        select(Job)
        .where(Job.kind == kind, Job.key == key, Job.state != JobState.FAILED)
        .execution_options(populate_existing=True)
    )


def _now(session: Session) -> datetime:
    """The database's clock on PostgreSQL, so that workers on machines whose clocks disagree
    still agree on when a lease runs out; SQLite is on this machine anyway."""
    if session.get_bind().dialect.name == "postgresql":
        now = session.scalar(select(func.clock_timestamp()))
        assert isinstance(now, datetime)
        return now
    return datetime.now(UTC)


def enqueue(session: Session, request: JobRequest) -> Job:
    """``submit`` for a typed request: its kind, its key and its params."""
    return submit(session, request.kind, request.key(), request.params())


# A job's result: the JSON object its handler made (``api.jobs.dispatch``).
JobResult = Mapping[str, object]


@dataclass(frozen=True)
class Outcome:
    """How a claimed job ended: its result, or the error that stopped it."""

    result: JobResult | None = None
    error: str | None = None


@dataclass(frozen=True)
class Claim:
    """A job claimed by one worker: what to run, and the token its every write names."""

    job_id: str
    kind: JobKind
    params: StoredParams
    token: str


def _oldest_queued(session: Session, kinds: Collection[JobKind] | None) -> str | None:
    queued = select(Job.id).where(Job.state == JobState.QUEUED)
    if kinds is not None:
        queued = queued.where(Job.kind.in_(list(kinds)))
    return session.scalar(queued.order_by(Job.created_at).limit(1))


def any_queued(session: Session, kinds: Collection[JobKind] | None = None) -> bool:
    """Whether a job (of ``kinds``) waits: the check an idle worker makes in a reading session,
    so that polling takes no write lock (on SQLite, one writer at a time) from the labellers."""
    return _oldest_queued(session, kinds) is not None


def claim_next(
    session: Session, worker: str, lease_s: float, kinds: Collection[JobKind] | None = None
) -> Claim | None:
    """Move the oldest queued job (of ``kinds``, default any) to running for ``worker``, leased
    for ``lease_s``; None if there is none. The conditional UPDATE is the claim: of two
    workers racing, one matches."""
    candidate = _oldest_queued(session, kinds)
    if candidate is None:
        return None
    now, token = _now(session), uuid.uuid4().hex
    claimed = rows_changed(
        session,
        update(Job)
        .where(Job.id == candidate, Job.state == JobState.QUEUED)
        .values(
            state=JobState.RUNNING,
            worker=worker,
            claim_token=token,
            lease_expires_at=now + timedelta(seconds=lease_s),
            updated_at=now,
        ),
    )
    if claimed != 1:
        return None
    job = session.get(Job, candidate, populate_existing=True)
    assert job is not None
    return Claim(job.id, job.kind, dict(job.params), token)


def rows_changed(session: Session, statement: Executable) -> int:
    """The rows an UPDATE changed. Its result is a CursorResult, which has a rowcount; the
    type of ``Session.execute`` says only Result, which has not."""
    return cast("CursorResult[Any]", session.execute(statement)).rowcount


def _held(job_id: str, token: str) -> Any:
    """The rows a claim may still write: its job, running, under its token."""
    return (Job.id == job_id) & (Job.state == JobState.RUNNING) & (Job.claim_token == token)


def renew(session: Session, job_id: str, token: str, lease_s: float) -> bool:
    """Extend a claim's lease; False if the claim is lost (expired and failed by another
    worker, or finished)."""
    expires = _now(session) + timedelta(seconds=lease_s)
    result = rows_changed(
        session, update(Job).where(_held(job_id, token)).values(lease_expires_at=expires)
    )
    return result == 1


def set_progress(session: Session, job_id: str, token: str, progress: float) -> bool:
    result = rows_changed(
        session,
        update(Job)
        .where(_held(job_id, token))
        .values(progress=min(max(progress, 0.0), 1.0), updated_at=_now(session)),
    )
    return result == 1


def finish(
    session: Session,
    job_id: str,
    token: str,
    *,
    result: JobResult | None = None,
    error: str | None = None,
) -> bool:
    """Record a claim's outcome; False (and nothing written) if the claim was lost meanwhile."""
    written = rows_changed(
        session,
        update(Job)
        .where(_held(job_id, token))
        .values(
            state=JobState.FAILED if error else JobState.SUCCEEDED,
            progress=1.0 if error is None else Job.progress,
            result=result,
            error=error[:2000] if error else None,
            lease_expires_at=None,
            updated_at=_now(session),
        ),
    )
    return written == 1


def expire_lapsed(session: Session, now: datetime | None = None) -> list[str]:
    """Fail the running jobs whose lease ran out, with the reason; their ids.

    Any process may call this at any time: a live worker renews its lease long before it runs
    out, so only a dead (or cut-off) worker's jobs match. Each row is failed only under the
    token and expiry read here, so a claim renewed in between is left alone. A job cancelled
    while it ran keeps "cancelled by ...".
    """
    now = now or _now(session)
    lapsed = session.execute(
        select(Job.id, Job.worker, Job.claim_token, Job.lease_expires_at).where(
            Job.state == JobState.RUNNING,
            or_(Job.lease_expires_at.is_(None), Job.lease_expires_at < now),
        )
    ).all()
    failed = []
    for job_id, worker, token, expires in lapsed:
        same_claim: ColumnElement[bool]
        if expires is None:
            reason = f"{INTERRUPTED} (it ran before job leases existed)"
            same_claim = Job.lease_expires_at.is_(None)
        else:
            reason = (
                f"interrupted: {worker} stopped renewing its lease, which ran out at"
                f" {expires:%Y-%m-%d %H:%M:%S} UTC (the worker died or lost the database)"
            )
            same_claim = Job.lease_expires_at == expires
        token_matches = Job.claim_token.is_(None) if token is None else Job.claim_token == token
        done = rows_changed(
            session,
            update(Job)
            .where(Job.id == job_id, Job.state == JobState.RUNNING, token_matches, same_claim)
            .values(
                state=JobState.FAILED,
                error=func.coalesce(Job.error, reason),
                lease_expires_at=None,
                updated_at=now,
            ),
        )
        if done == 1:
            failed.append(job_id)
    return failed


def require_job(session: Session, job_id: str) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise UnknownJobError(f"no job {job_id}")
    return job


def list_jobs(
    session: Session, state: str | None = None, kind: str | None = None, limit: int = 100
) -> list[Job]:
    """The newest jobs first, optionally of one state and kind. A kind this code does not
    know has no jobs (the HTTP filter is free text; the column refuses what it does not know)."""
    if kind and kind not in {k.value for k in JobKind}:
        return []
    query = select(Job).order_by(Job.created_at.desc()).limit(limit)
    if state:
        query = query.where(Job.state == state)
    if kind:
        query = query.where(Job.kind == kind)
    return list(session.scalars(query))
