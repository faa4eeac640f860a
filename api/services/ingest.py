"""Ingest: logs into the windows table and the run list, atomically and idempotently."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from dataset import WindowSpec
from ingest import RunIngest, plan_log
from labeling import Run, add_run, get_run

from ..workspace import Workspace

ProgressFactory = Callable[[RunIngest], Callable[[int], None] | None]


@dataclass
class IngestOutcome:
    run: Run
    created: bool  # False: the same log and topic were ingested before; nothing changed


def ingest_path(
    ws: Workspace,
    path: str | Path,
    *,
    topic: str | None = None,
    robot: str = "panda",
    spec: WindowSpec = WindowSpec(),
    progress: ProgressFactory | None = None,
) -> list[IngestOutcome]:
    """Ingest every Panda topic of one log. A failure leaves table and runs as they were."""
    plan = plan_log(path, topic=topic, spec=spec)
    try:
        return [
            _ingest_run(ws, job, robot, progress(job) if progress else None) for job in plan.runs
        ]
    finally:
        plan.reader.close()


def _ingest_run(
    ws: Workspace, job: RunIngest, robot: str, progress: Callable[[int], None] | None
) -> IngestOutcome:
    info = job.info
    with ws.session() as session:
        existing = get_run(session, info.run_id)
    if existing is not None:
        return IngestOutcome(existing, created=False)
    # Windows without a run row are what a killed ingest leaves; start clean.
    if ws.windows.run_window_count(info.run_id):
        ws.windows.delete_run(info.run_id)
    version = ws.windows.append(job.batches(progress), run_id=info.run_id)
    try:
        with ws.session() as session:
            run = add_run(session, _run_row(job, robot, version))
    except BaseException:
        ws.windows.delete_run(info.run_id)
        raise
    return IngestOutcome(run, created=True)


def _run_row(job: RunIngest, robot: str, version: int) -> Run:
    info = job.info
    assert info.t_start_ns is not None and info.t_end_ns is not None
    return Run(
        run_id=info.run_id,
        source=info.source,
        format=info.format,
        topic=info.topic,
        msgtype=info.msgtype,
        digest=info.digest,
        robot=robot,
        samples=info.samples,
        windows=info.windows,
        t_start_ns=info.t_start_ns,
        t_end_ns=info.t_end_ns,
        rate_hz=job.spec.rate_hz,
        source_rate_hz=round(info.quality.source_rate_hz, 3),
        quality=info.quality.as_dict() | {"bulk_decoded_fraction": round(info.bulk_fraction, 4)},
        table_version=version,
    )


def run_summary(run: Run) -> dict[str, object]:
    """The fields INTERFACE.md promises for a run, plus its quality."""
    return {
        "run_id": run.run_id,
        "source": run.source,
        "format": run.format,
        "topic": run.topic,
        "msgtype": run.msgtype,
        "robot": run.robot,
        "samples": run.samples,
        "windows": run.windows,
        "t_start_ns": run.t_start_ns,
        "t_end_ns": run.t_end_ns,
        "rate_hz": run.rate_hz,
        "quality": run.quality,
    }
