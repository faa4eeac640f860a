"""Job status and progress."""

from fastapi import APIRouter, HTTPException

from labeling import Job

from ..deps import ReaderDep, Viewer
from ..schemas import JobPublic, errors

router = APIRouter(prefix="/jobs", tags=["jobs"], responses=errors(401, 403, 422, 404))


@router.get("/{job_id}", response_model=JobPublic)
def get_job(job_id: str, session: ReaderDep, _: Viewer) -> Job:
    job = session.get(Job, job_id)
    if job is None:
        raise HTTPException(404, f"no job {job_id}")
    return job
