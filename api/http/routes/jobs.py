"""Job status and progress; the queue, and cancelling what is in it."""

from fastapi import APIRouter, Query

from ...jobs import cancellation, queue
from ...jobs.models import Job
from ..deps import Admin, ReaderDep, SessionDep, Viewer
from ..schemas import JobPublic, JobStateName, PathName, errors

router = APIRouter(prefix="/jobs", tags=["jobs"])


@router.get("", response_model=list[JobPublic])
def list_jobs(
    session: ReaderDep,
    _: Viewer,
    state: JobStateName | None = None,
    kind: str | None = Query(None, max_length=32),
    limit: int = Query(100, ge=1, le=1000),
) -> list[Job]:
    """The newest jobs first."""
    return queue.list_jobs(session, state, kind, limit)


@router.get("/{job_id}", response_model=JobPublic, responses=errors(404))
def get_job(job_id: PathName, session: ReaderDep, _: Viewer) -> Job:
    return queue.require_job(session, job_id)


@router.post("/{job_id}/cancel", response_model=JobPublic, responses=errors(404, 409))
def cancel_job(job_id: PathName, session: SessionDep, token: Admin) -> Job:
    """A queued job fails at once; a running training is stopped by the worker within a poll
    (its training process is killed) and registers nothing. Its error: "cancelled by NAME"."""
    job = queue.require_job(session, job_id)
    return cancellation.cancel(session, job, token.name or f"an {token.role} token")
