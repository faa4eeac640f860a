"""What running one job of a kind means: the handlers (ingest, dataset build, train, retrain,
calibrate, score) keyed by kind in ``Dispatch.handlers``, and what they check as they go under
their lane's lease: progress written only while the claim holds, a cancel or a stopping server
seen between steps, a renewal the database confirms before a model is registered.

Training runs in a child process (``api.jobs.supervisor``); the rest in the lane's thread.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypedDict

from dataset.versions import BuildRequest
from ingest import RunIngest

from ..services.datasets import build_dataset, manifest_summary
from ..services.ingest import ingest_path, run_summary
from ..services.models import calibrate_model
from ..services.workspace import Workspace
from . import cancellation, queue
from .lease import LOST, JobStoppedError, Lease
from .requests import (
    BuildJob,
    CalibrateJob,
    IngestJob,
    JobKind,
    RetrainJob,
    ScoreJob,
    TrainJob,
)
from .scoring import ScoreResult, ScoreSweep, score_runs
from .supervisor import train_isolated

if TYPE_CHECKING:
    from trainer.train import TrainConfig

PROGRESS_EVERY_S = 0.5
Handler = Callable[[str, Any], queue.JobResult]  # (job id, its request) -> its result


class IngestResult(TypedDict):
    run_ids: list[str]
    runs: list[dict[str, object]]  # each run's summary, and whether this ingest created it


class Dispatch:
    """The handlers of one worker, and the lease each of its lanes holds while one runs."""

    def __init__(
        self, ws: Workspace, scores: ScoreSweep, stop: threading.Event, poll_s: float
    ) -> None:
        self.ws = ws
        self.scores = scores  # woken by an ingest: the champion scores the new runs next
        self.stop = stop  # set when the worker stops: a running job ends now, not at exit
        self.poll_s = poll_s
        self.handlers: dict[JobKind, Handler] = {
            JobKind.INGEST: self._ingest,
            JobKind.DATASET_BUILD: self._dataset_build,
            JobKind.TRAIN: self._train,
            JobKind.RETRAIN: self._retrain,
            JobKind.CALIBRATE: self._calibrate,
            JobKind.SCORE: self._score,
        }
        self._lanes = threading.local()  # per lane: the lease of the job it runs

    @property
    def lease(self) -> Lease | None:
        return getattr(self._lanes, "lease", None)

    @lease.setter
    def lease(self, lease: Lease | None) -> None:
        self._lanes.lease = lease

    def _check_lease(self) -> None:
        if self.lease is not None and self.lease.lost.is_set():
            raise JobStoppedError(self.lease.reason)

    def _require_lease(self) -> None:
        """Before registering: a renewal the database confirms, or the job stops. The
        registry's writes then finish well within the fresh lease."""
        lease = self.lease
        if lease is None or not lease.renew():
            raise JobStoppedError(LOST if lease is None else lease.reason)

    def _set_progress(self, job_id: str, progress: float) -> None:
        self._check_lease()
        lease = self.lease
        if lease is None:
            return
        with lease.held(), self.ws.session() as session:
            held = queue.set_progress(session, job_id, lease.claim.token, progress)
        if not held:
            lease.lose(LOST)
            raise JobStoppedError(LOST)

    def _stop_if_cancelled(self, job_id: str) -> None:
        if self.stop.is_set():  # the server is stopping: end the child now, not at exit
            raise JobStoppedError(queue.INTERRUPTED)
        self._check_lease()
        with self.lease.held() if self.lease else nullcontext(), self.ws.reader() as session:
            reason = cancellation.cancel_requested(session, job_id)
        if reason:
            raise JobStoppedError(reason)

    def _progress(self, job_id: str) -> Callable[[RunIngest], Callable[[int], None]]:
        """Ingest progress: messages decoded out of those the log's index announced."""

        def factory(run: RunIngest) -> Callable[[int], None]:
            update, done = self._fraction_progress(job_id), 0

            def count(n: int) -> None:
                nonlocal done
                done += n
                update(done / max(run.info.messages_expected, 1), "decoding")

            return count

        return factory

    def _fraction_progress(self, job_id: str, start: float = 0.0) -> Callable[[float, str], None]:
        """A trainer progress callback mapping its 0–1 onto ``start``–1 of the job, throttled."""
        last = 0.0

        def update(fraction: float, _what: str) -> None:
            nonlocal last
            self._check_lease()  # an ingest stops here once its claim is lost
            if time.monotonic() - last >= PROGRESS_EVERY_S:
                last = time.monotonic()
                self._set_progress(job_id, start + (1 - start) * fraction)

        return update

    def _ingest(self, job_id: str, job: IngestJob) -> IngestResult:
        if job.log_uri and job.log_entry and not Path(job.log_entry).exists():
            from dataset.storage import fetch_from_store

            fetch_from_store(job.log_uri, Path(job.log_entry), self.ws.tables.storage_options or {})
        outcomes = ingest_path(
            self.ws,
            Path(job.path),
            topic=job.topic,
            robot=job.robot,
            progress=self._progress(job_id),
            contact_label=job.contact_label,
            filename=job.filename,
        )
        self.scores.wake()  # the champion scores the new runs next
        return {
            "run_ids": [o.run.run_id for o in outcomes],
            "runs": [run_summary(o.run) | {"created": o.created} for o in outcomes],
        }

    def _score(self, job_id: str, job: ScoreJob) -> ScoreResult:
        """Score in the lane's thread: reading windows and the forward pass release the GIL."""
        check = lambda: self._stop_if_cancelled(job_id)  # noqa: E731
        return score_runs(self.ws, job, self._fraction_progress(job_id), check)

    def _train(self, job_id: str, job: TrainJob) -> queue.JobResult:
        return self._train_isolated(job_id, job.dataset, job.version, job.config())

    def _calibrate(self, job_id: str, job: CalibrateJob) -> queue.JobResult:
        """Fit and register in the worker's thread: one run's stretch, seconds of work."""
        self._require_lease()  # its registration comes within seconds of this
        return calibrate_model(self.ws, job.model, job.version, job.run_id, job.start_s, job.end_s)

    def _retrain(self, job_id: str, job: RetrainJob) -> queue.JobResult:
        """Build the next version of the policy's dataset, train, register, maybe promote."""
        config = job.config()
        manifest, created = build_dataset(self.ws, BuildRequest(job.dataset))
        self._set_progress(job_id, 0.1)
        result = self._train_isolated(job_id, job.dataset, manifest["version"], config, start=0.1)
        return {**result, "dataset_created": created, "promoted": result["champion"]}

    def _train_isolated(
        self, job_id: str, dataset: str, version: int, config: TrainConfig, start: float = 0.0
    ) -> queue.JobResult:
        """Train in a child process (``api.jobs.supervisor``) under this lane's lease."""
        return train_isolated(
            self.ws,
            job_id,
            dataset,
            version,
            config,
            update=self._fraction_progress(job_id, start),
            check=lambda: self._stop_if_cancelled(job_id),
            require_lease=self._require_lease,
            poll_s=self.poll_s,
        )

    def _dataset_build(self, job_id: str, job: BuildJob) -> queue.JobResult:
        manifest, created = build_dataset(self.ws, job.request)
        return manifest_summary(manifest) | {"created": created}
