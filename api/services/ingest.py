"""Ingest: logs into the windows table and the run list, atomically and idempotently."""

from __future__ import annotations

import os
from collections.abc import Callable, Generator, Iterator
from concurrent.futures import Future
from dataclasses import dataclass
from itertools import chain
from pathlib import Path
from typing import Any, cast

import pyarrow as pa

from dataset import WindowSpec
from dataset.pyramid import PyramidBuilder, SignalPyramid
from ingest import IngestError, LogPlan, RunIngest, plan_log
from labeling import Run, add_run, get_run, import_labels

from .workspace import Workspace

# Windows held while waiting for the digest: bounded, so a slow disk never means unbounded memory.
PREFETCH_BYTES = 64 << 20
# Who added the labels a log carries itself (a CSV recording's): as ``label import`` names it.
CARRIED_LABELS_ANNOTATOR = "import"

ProgressFactory = Callable[[RunIngest], Callable[[int], None] | None]


@dataclass
class IngestOutcome:
    run: Run
    created: bool  # False: the same log and topic were ingested before; nothing changed
    labels_added: int = 0  # the intervals the log carried itself (a CSV recording's)


def ingest_path(
    ws: Workspace,
    path: str | Path,
    *,
    topic: str | None = None,
    robot: str = "panda",
    spec: WindowSpec = WindowSpec(),
    progress: ProgressFactory | None = None,
    contact_label: str | None = None,
    filename: str | None = None,
) -> list[IngestOutcome]:
    """Ingest every Panda topic of one log, with the labels it carries (a CSV recording's,
    ``contact_label`` naming its 1s). A failure leaves table, runs and labels as they were."""
    try:
        plan = plan_log(path, topic=topic, spec=spec, contact_label=contact_label)
        try:
            return [
                _ingest_run(ws, plan, job, robot, progress(job) if progress else None, filename)
                for job in plan.runs
            ]
        finally:
            plan.close()
    except IngestError as err:  # its message becomes a job's error, shown to clients
        err.args = (ws.settings.without_paths(str(err)),)
        raise


def _ingest_run(
    ws: Workspace,
    plan: LogPlan,
    job: RunIngest,
    robot: str,
    progress: Callable[[int], None] | None,
    filename: str | None = None,
) -> IngestOutcome:
    # A generator (its close stops the decoding), though ``batches`` declares an Iterator.
    windows = cast("Generator[pa.RecordBatch, None, None]", job.batches(progress))
    # Decode while the digest thread hashes the log; the run id needs the digest.
    ahead = _prefetch(windows, plan.digest)
    plan.resolve()
    info = job.info
    with ws.session() as session:
        existing = get_run(session, info.run_id)
    if existing is not None:
        windows.close()  # its labels too are as they were: edited since, perhaps, and kept so
        return IngestOutcome(existing, created=False)
    # Windows without a run row are what a killed ingest leaves; start clean.
    if ws.windows.run_window_count(info.run_id):
        ws.windows.delete_run(info.run_id)
    pyramid = SignalPyramid(ws.tables, job.spec)
    builder = PyramidBuilder(ws.tables.lock_dir, job.spec)
    try:
        batches = (_with_run_id(b, info.run_id) for b in builder.tap(chain(ahead, windows)))
        version = ws.windows.append(batches, run_id=info.run_id, spec=job.spec)
        # The run exists once its row does: windows and pyramid are both committed before it,
        # and both are removed again if either the pyramid or the row fails.
        try:
            pyramid.write(info.run_id, builder.batches(info.run_id))
            with ws.session() as session:  # the run and its carried labels: one transaction
                run = add_run(session, _run_row(ws, job, robot, version, filename))
                added = import_labels(session, info.run_id, info.labels, CARRIED_LABELS_ANNOTATOR)
        except BaseException:
            ws.windows.delete_run(info.run_id)
            pyramid.delete_run(info.run_id)
            raise
    finally:
        builder.close()
    return IngestOutcome(run, created=True, labels_added=len(added))


def _prefetch(windows: Iterator[pa.RecordBatch], digest: Future[str]) -> list[pa.RecordBatch]:
    """Window batches made before the digest is ready, up to PREFETCH_BYTES of them."""
    ahead: list[pa.RecordBatch] = []
    size = 0
    while not digest.done() and size < PREFETCH_BYTES:
        batch = next(windows, None)
        if batch is None:
            break
        ahead.append(batch)
        size += batch.nbytes
    return ahead


def _with_run_id(batch: pa.RecordBatch, run_id: str) -> pa.RecordBatch:
    column = pa.array([run_id] * batch.num_rows, pa.string())
    return batch.add_column(0, pa.field("run_id", pa.string(), nullable=False), column)


def _run_row(ws: Workspace, job: RunIngest, robot: str, version: int, filename: str | None) -> Run:
    info = job.info
    assert info.t_start_ns is not None and info.t_end_ns is not None
    return Run(
        run_id=info.run_id,
        source=ws.settings.without_paths(info.source),  # an upload: logs/<digest>.bag
        filename=filename,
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
        "filename": run.filename,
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


def ingest_on_worker(
    settings_json: str,
    path: str,
    topic: str | None,
    robot: str,
    stride: int,
    contact_label: str | None = None,
) -> list[dict[str, object]]:
    """One log's ingest, in whatever process runs it (a Ray task); returns run summaries."""
    from .settings import Settings

    ws = Workspace(Settings.model_validate_json(settings_json))
    try:
        outcomes = ingest_path(
            ws,
            path,
            topic=topic,
            robot=robot,
            spec=WindowSpec(stride=stride),
            contact_label=contact_label,
        )
        return [
            run_summary(o.run) | {"created": o.created, "worker_pid": os.getpid()} for o in outcomes
        ]
    finally:
        ws.close()


def ingest_many_on_ray(
    ws: Workspace,
    paths: list[Path],
    *,
    topic: str | None,
    robot: str,
    stride: int,
    contact_label: str | None = None,
) -> Iterator[dict[str, object]]:
    """Bulk ingest as Ray tasks, one log each (``CONTACTLAB_RAY_ADDRESS``), in completion order.

    Each task commits its own windows: to a local table through the table's lock (the commits
    queue while the decoding runs in parallel), to an S3 table with conditional commits. The
    driver's AWS_* variables go with the tasks, which reach S3 with them.
    """
    import os

    import ray

    ray.init(address=ws.settings.ray_address, ignore_reinit_error=True, log_to_driver=False)
    aws = {k: v for k, v in os.environ.items() if k.startswith("AWS_")}
    env = {"env_vars": aws} if aws else None
    # Any: ray types remote functions of at most a few arguments, and this one takes six.
    task: Any = ray.remote(
        num_cpus=1,
        runtime_env=env,  # type: ignore[arg-type]  # None (no env) is ray's own default
    )(ingest_on_worker)
    settings_json = ws.settings.model_dump_json()
    pending = [
        task.remote(settings_json, str(p.resolve()), topic, robot, stride, contact_label)
        for p in paths
    ]
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        yield from ray.get(done[0])
