"""Cancelling a job: at once while it is queued; while it runs, a request its worker acts on."""

from __future__ import annotations

from datetime import UTC, datetime

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from ..services.errors import NotCancellableError
from .models import Job, JobState
from .queue import rows_changed
from .requests import JobKind

# Kinds whose running work the worker can stop: a training's child process, a scoring between
# chunks of windows (it writes nothing until a run is scored). The others (ingest, dataset
# build) can only be cancelled while queued.
STOPPABLE = (JobKind.TRAIN, JobKind.RETRAIN, JobKind.SCORE)


def cancel(session: Session, job: Job, by: str) -> Job:
    """Cancel a job: a queued one fails at once; a running training is marked, and the worker
    stops its training process and fails it. Either way the error says who cancelled it.

    The request is recorded in ``error`` while the job still runs (no new column: a running
    job has no error otherwise), so ``GET /jobs/{id}`` shows it before the worker acts.
    """
    reason = f"cancelled by {by}"
    now = datetime.now(UTC)
    queued = rows_changed(
        session,
        update(Job)
        .where(Job.id == job.id, Job.state == JobState.QUEUED)
        .values(state=JobState.FAILED, error=reason, updated_at=now),
    )
    if queued != 1:  # not (or no longer) queued
        session.refresh(job)
        if job.state != JobState.RUNNING:
            raise NotCancellableError(f"job {job.id} has already {job.state}")
        if job.kind not in STOPPABLE:
            raise NotCancellableError(
                f"a running {job.kind} job cannot be stopped; only queued jobs, running "
                "trainings and running scorings can be cancelled"
            )
        session.execute(
            update(Job)
            .where(Job.id == job.id, Job.state == JobState.RUNNING, Job.error.is_(None))
            .values(error=reason, updated_at=now)
        )
    session.flush()
    session.refresh(job)
    return job


def cancel_requested(session: Session, job_id: str) -> str | None:
    """The cancel reason recorded on a running job, if someone cancelled it."""
    return session.scalar(select(Job.error).where(Job.id == job_id, Job.state == JobState.RUNNING))
