"""``contactlab jobs``: the job queue."""

from __future__ import annotations

from typing import Any

import click

from ..jobs import cancellation, queue
from ..jobs.models import Job, JobKind, JobState
from ..services.workspace import Workspace
from .main import Output, choice, main, with_workspace


@main.group("jobs")
def jobs_group() -> None:
    """The job queue (ingest, dataset builds, trainings, retrains)."""


def _job_summary(job: Job) -> dict[str, Any]:
    return {
        "id": job.id,
        "kind": job.kind,
        "state": job.state,
        "progress": round(job.progress, 3),
        "error": job.error,
        "created_at": job.created_at,
        "updated_at": job.updated_at,
    }


def _job_line(job: Job) -> str:
    when = f"{job.created_at:%F %T}"
    tail = f"  {job.error}" if job.error else ""
    return f"{job.id}  {job.kind:13s} {job.state:9s} {job.progress:4.0%}  {when}{tail}"


@jobs_group.command("list")
@click.option("--state", type=choice(tuple(s.value for s in JobState)))
@click.option("--kind", type=choice(tuple(k.value for k in JobKind)), default=None)
@with_workspace
def jobs_list(ws: Workspace, output: Output, state: str | None, kind: str | None) -> None:
    """List jobs, newest first."""
    with ws.reader() as session:
        for job in queue.list_jobs(session, state, kind):
            output.emit(_job_summary(job), _job_line(job))


@jobs_group.command("cancel")
@click.argument("job_id")
@with_workspace
def jobs_cancel(ws: Workspace, output: Output, job_id: str) -> None:
    """Cancel a queued job, or stop a running training (the worker kills its process)."""
    with ws.session() as session:
        job = cancellation.cancel(session, queue.require_job(session, job_id), "the command line")
        summary, line = _job_summary(job), _job_line(job)
    output.emit(summary, line)
