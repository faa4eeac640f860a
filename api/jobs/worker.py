"""The background worker: three threads (lanes) that run queued jobs, one at a time each: one
runs what users asked for, one the automatic retrains, one the champions' scoring of runs
ahead of their first view (``api.jobs.scoring``), so none waits for another. A fourth thread
runs the periodic sweeps (``Worker.sweeps``: lapsed leases, abandoned uploads), whatever the
lanes run.

Training (``train``, ``retrain``, and the champion's re-scoring for the gate) runs in a child
process started with ``spawn``: the child gets the job's parameters and the settings, never
live objects, and sends back progress and then its result through a pipe. If the child dies
(the kernel's OOM killer, a signal, a crash) only the job fails, with the cause. The model is
registered by the worker, after the child has returned a complete result: the registry's
several writes (run, artifacts, version, alias) then never start for a child that did not
finish, and a child killed at any point, by a cancel or otherwise, leaves nothing registered.
"""

from __future__ import annotations

import logging
import multiprocessing
import threading
import time
import traceback
import uuid
from collections.abc import Callable
from contextlib import nullcontext
from pathlib import Path
from typing import Any

from dataset.versions import BuildRequest
from ingest import RunIngest

from ..services.datasets import build_dataset, manifest_summary
from ..services.errors import job_error, status_for
from ..services.ingest import ingest_path, run_summary
from ..services.log_store import remove_partial_uploads
from ..services.models import calibrate_model
from ..services.workspace import Workspace
from . import queue
from .finish_upload import sweep_every_s, sweep_uploads
from .lease import LOST, JobStoppedError, Lease, finish
from .requests import (
    BuildJob,
    CalibrateJob,
    IngestJob,
    RetrainJob,
    ScoreJob,
    TrainJob,
    job_request,
)
from .scoring import SCORE_KINDS, ScoreSweep, score_runs
from .supervisor import death, train_child

log = logging.getLogger("contactlab.worker")
PROGRESS_EVERY_S = 0.5
RETRAIN_KINDS = (RetrainJob.kind,)
BACKGROUND_KINDS = RETRAIN_KINDS + SCORE_KINDS  # what the worker starts by itself
REQUEST_KINDS = tuple(k for k in queue.KINDS if k not in BACKGROUND_KINDS)  # what users ask for


def start_up(ws: Workspace) -> None:
    """What a process that runs jobs does first: jobs whose lease ran out (their worker died)
    are failed, with the reason, and uploads this data dir left half-copied are removed. Jobs
    other workers are running, and renewing, are not touched."""
    with ws.session() as session:
        queue.expire_lapsed(session)
    remove_partial_uploads(ws.settings.layout.logs_dir)


class Worker:
    def __init__(self, ws: Workspace, poll_s: float = 0.2) -> None:
        self.ws = ws
        self.poll_s = poll_s
        self.name = f"worker-{uuid.uuid4().hex[:8]}"
        self._stop = threading.Event()
        # Three lanes, so a user's request never waits behind a background retrain or scoring
        # (each holds its lane for minutes), nor a new run's scoring behind a retrain.
        lanes = (("requests", REQUEST_KINDS), ("retrain", RETRAIN_KINDS), ("scoring", SCORE_KINDS))
        self._threads = [
            threading.Thread(target=self._loop, args=(kinds,), name=f"{self.name}-{lane}")
            for lane, kinds in lanes
        ]
        # Periodic sweeps, on a thread of their own so they run while every lane is busy:
        # each is called every ``job_heartbeat_s``; a sweep that wants less often keeps time itself.
        self.sweeps: list[Callable[[], None]] = [self._expire_lapsed, self._sweep_uploads]
        self._threads.append(threading.Thread(target=self._sweep, name=f"{self.name}-sweep"))
        for thread in self._threads:
            thread.daemon = True
        self.handlers: dict[str, Callable[[str, Any], dict[str, Any]]] = {
            "ingest": self._ingest,
            "dataset_build": self._dataset_build,
            "train": self._train,
            "retrain": self._retrain,
            "calibrate": self._calibrate,
            "score": self._score,
        }
        self.scores = ScoreSweep(ws)  # the scoring lane's look for unscored runs
        self._last_check = float("-inf")
        self._last_upload_sweep = float("-inf")
        self._lanes = threading.local()  # per lane: the lease of the job it runs

    @property
    def _lease(self) -> Lease | None:
        return getattr(self._lanes, "lease", None)

    @_lease.setter
    def _lease(self, lease: Lease | None) -> None:
        self._lanes.lease = lease

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=30)

    def _loop(self, kinds: tuple[str, ...]) -> None:
        while not self._stop.is_set():
            if kinds is REQUEST_KINDS:  # the retrain policy: looked after by one lane
                self._check_retrain()
            try:
                if kinds is SCORE_KINDS:
                    self.scores.tick()
                ran = self.run_one(kinds)
            except Exception:  # the database down (claim or finish failed): the lane goes on
                log.error("%s: running a job failed:\n%s", self.name, traceback.format_exc())
                self._stop.wait(self.ws.settings.job_heartbeat_s)
                continue
            if not ran:
                self._stop.wait(self.poll_s)

    def _sweep(self) -> None:
        """Every ``job_heartbeat_s``, each of ``sweeps``, whatever the lanes are running."""
        while not self._stop.wait(self.ws.settings.job_heartbeat_s):
            for sweep in self.sweeps:
                try:
                    sweep()
                except Exception:  # a failed sweep must not stop the worker; the next retries
                    name = getattr(sweep, "__name__", repr(sweep))
                    log.error("sweep %s failed:\n%s", name, traceback.format_exc())

    def _check_retrain(self) -> None:
        """Evaluate the retrain policy every ``check_every_s`` seconds."""
        from .retrain import evaluate_trigger, get_policy

        try:
            with self.ws.reader() as session:  # read each time: the policy may just have changed
                interval = float(
                    get_policy(session, self.ws.settings.retrain_enabled)["check_every_s"]
                )
            if time.monotonic() - self._last_check < interval:
                return
            self._last_check = time.monotonic()
            evaluate_trigger(self.ws)
        except Exception:  # a failed check must not stop the worker; the next one retries
            log.error("retrain check failed:\n%s", traceback.format_exc())

    def _expire_lapsed(self) -> None:
        """Fail jobs whose worker stopped renewing (a sweep): any worker may."""
        with self.ws.session() as session:
            for job_id in queue.expire_lapsed(session):
                log.warning("%s failed job %s: its lease ran out", self.name, job_id)

    def _sweep_uploads(self) -> None:
        """Expire abandoned resumable uploads and store stranded ones (api.jobs.finish_upload)."""
        if time.monotonic() - self._last_upload_sweep < sweep_every_s(self.ws):
            return
        self._last_upload_sweep = time.monotonic()
        sweep_uploads(self.ws)

    def run_one(self, kinds: tuple[str, ...] | None = None) -> bool:
        """Run the next queued job (of ``kinds``, default any), if any, under a lease renewed
        while it runs; True if one ran. Its outcome is recorded only if the claim still holds."""
        with self.ws.session() as session:
            claim = queue.claim_next(session, self.name, self.ws.settings.job_lease_s, kinds)
        if claim is None:
            return False
        log.info("%s claimed job %s (%s)", self.name, claim.job_id, claim.kind)
        outcome: dict[str, Any]
        with Lease(self.ws, claim) as self._lease:
            try:
                result = self.handlers[claim.kind](
                    claim.job_id, job_request(claim.kind, claim.params)
                )
            except JobStoppedError as err:
                outcome = {"error": self.ws.settings.without_paths(str(err))}
            except Exception as err:
                if status_for(err) is None:
                    log.error("job %s failed:\n%s", claim.job_id, traceback.format_exc())
                outcome = {"error": self.ws.settings.without_paths(job_error(err))}
            else:
                outcome = {"result": result}
        self._lease = None
        if not finish(self.ws, claim, outcome, self._stop):
            log.warning("job %s: outcome not recorded, the claim was lost", claim.job_id)
        return True

    def _check_lease(self) -> None:
        if self._lease is not None and self._lease.lost.is_set():
            raise JobStoppedError(self._lease.reason)

    def _require_lease(self) -> None:
        """Before registering: a renewal the database confirms, or the job stops. The
        registry's writes then finish well within the fresh lease."""
        lease = self._lease
        if lease is None or not lease.renew():
            raise JobStoppedError(LOST if lease is None else lease.reason)

    def _set_progress(self, job_id: str, progress: float) -> None:
        self._check_lease()
        lease = self._lease
        if lease is None:
            return
        with lease.held(), self.ws.session() as session:
            held = queue.set_progress(session, job_id, lease.claim.token, progress)
        if not held:
            lease.lose(LOST)
            raise JobStoppedError(LOST)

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

    def _ingest(self, job_id: str, job: IngestJob) -> dict[str, Any]:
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

    def _score(self, job_id: str, job: ScoreJob) -> dict[str, Any]:
        """Score in the lane's thread: reading windows and the forward pass release the GIL."""
        check = lambda: self._stop_if_cancelled(job_id)  # noqa: E731
        return score_runs(self.ws, job, self._fraction_progress(job_id), check)

    def _train(self, job_id: str, job: TrainJob) -> dict[str, Any]:
        return self._train_isolated(job_id, job.dataset, job.version, job.config())

    def _calibrate(self, job_id: str, job: CalibrateJob) -> dict[str, Any]:
        """Fit and register in the worker's thread: one run's stretch, seconds of work."""
        self._require_lease()  # its registration comes within seconds of this
        return calibrate_model(self.ws, job.model, job.version, job.run_id, job.start_s, job.end_s)

    def _retrain(self, job_id: str, job: RetrainJob) -> dict[str, Any]:
        """Build the next version of the policy's dataset, train, register, maybe promote."""
        config = job.config()
        manifest, created = build_dataset(self.ws, BuildRequest(job.dataset))
        self._set_progress(job_id, 0.1)
        result = self._train_isolated(job_id, job.dataset, manifest["version"], config, start=0.1)
        return result | {"dataset_created": created, "promoted": result["champion"]}

    def _train_isolated(
        self, job_id: str, dataset: str, version: int, config: Any, start: float = 0.0
    ) -> dict[str, Any]:
        """Fit and score in a child process, then register here; JobStoppedError if the child died
        or the job was cancelled (the child is killed: at most one epoch's work is lost)."""
        from trainer.lifecycle import champion_for

        from ..services.training import register, registry_for

        config.validate()
        champion = champion_for(registry_for(self.ws.settings), config.target)
        ctx = multiprocessing.get_context("spawn")
        receive, send = ctx.Pipe(duplex=False)
        child = ctx.Process(
            target=train_child,
            args=(send, self.ws.settings, dataset, version, config.params(), champion),
            name=f"contactlab-train-{job_id[:8]}",
            daemon=True,  # ended when the worker exits; if it is killed: _die_with_parent
        )
        child.start()
        send.close()  # the child holds the only writing end: EOF once it is gone
        update = self._fraction_progress(job_id, start)
        message: tuple[Any, ...] = ("running",)
        try:
            while message[0] in ("running", "progress"):
                self._stop_if_cancelled(job_id)
                if receive.poll(self.poll_s):
                    try:
                        message = receive.recv()
                    except EOFError:  # the child is gone without a result
                        break
                    if message[0] == "progress":
                        update(message[1], message[2])
                elif not child.is_alive() and not receive.poll():
                    break
        finally:
            if child.is_alive() and message[0] != "done":
                child.kill()
            child.join()
            receive.close()
        if message[0] == "failed":
            raise JobStoppedError(message[1])
        if message[0] != "done":
            raise JobStoppedError(death(child.exitcode))
        self._stop_if_cancelled(job_id)  # a cancel that came while the child finished
        self._require_lease()  # a model is registered only by a worker that holds the job
        return register(self.ws, dataset, version, message[1])

    def _stop_if_cancelled(self, job_id: str) -> None:
        if self._stop.is_set():  # the server is stopping: end the child now, not at exit
            raise JobStoppedError(queue.INTERRUPTED)
        self._check_lease()
        with self._lease.held() if self._lease else nullcontext(), self.ws.reader() as session:
            reason = queue.cancel_requested(session, job_id)
        if reason:
            raise JobStoppedError(reason)

    def _dataset_build(self, job_id: str, job: BuildJob) -> dict[str, Any]:
        manifest, created = build_dataset(self.ws, job.request)
        return manifest_summary(manifest) | {"created": created}
