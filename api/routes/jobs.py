"""Job status and progress; the queue, and cancelling what is in it."""

from typing import Literal

from fastapi import APIRouter, HTTPException, Query

from labeling import Job

from .. import jobs
from ..deps import Admin, ReaderDep, SessionDep, Viewer
from ..schemas import JobPublic, errors

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=errors(401, 403, 422, 404))


@router.get("", response_model=list[JobPublic])
def list_jobs(
    session: ReaderDep,
    _: Viewer,
    state: Literal["queued", "running", "succeeded", "failed"] | None = None,
    kind: str | None = Query(None, max_length=32),
    limit: int = Query(100, ge=1, le=1000),
) -> list[Job]:
    """The newest jobs first."""
    return jobs.list_jobs(session, state, kind, limit)


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: str, session: ReaderDep, _: Viewer) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    return job


@router.post("/{job_id}/cancel", response_model=JobPublic, responses=errors(409))
def cancel_job(job_id: str, session: SessionDep, token: Admin) -> Job:
    """A queued job fails at once; a running training is stopped by the worker within a poll
    (its training process is killed) and registers nothing. Its error: "cancelled by NAME"."""
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    try:
        return jobs.cancel(session, job, token.name or f"an {token.role} token")
    except jobs.NotCancellableError as err:
        raise HTTPException(409, str(err)) from err
