"""The worker's threads: three lanes that run queued jobs, one at a time each: one runs what
users asked for, one the automatic retrains, one the champions' scoring of runs ahead of their
first view (``api.jobs.scoring``), so none waits for another. A fourth thread runs the periodic
sweeps (``Scheduler.sweeps``: lapsed leases, abandoned uploads), whatever the lanes run.

A lane claims the next job of its kinds, runs it (``api.jobs.dispatch``) under a lease renewed
while it runs, and records its outcome only if the claim still holds. The requests lane also
looks after the retrain policy, every ``check_every_s``.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
import uuid
from collections.abc import Callable

from ..services.errors import job_error, status_for
from ..services.workspace import Workspace
from . import queue
from .dispatch import Dispatch
from .finish_upload import sweep_every_s, sweep_uploads
from .lease import JobStoppedError, Lease, finish
from .requests import JobKind, RetrainJob, job_request
from .scoring import SCORE_KINDS, ScoreSweep

log = logging.getLogger("contactlab.worker")
RETRAIN_KINDS = (RetrainJob.kind,)
BACKGROUND_KINDS = RETRAIN_KINDS + SCORE_KINDS  # what the worker starts by itself
REQUEST_KINDS = tuple(k for k in JobKind if k not in BACKGROUND_KINDS)  # what users ask for


class Scheduler:
    """The lanes and the sweep thread of one worker, running its jobs through ``dispatch``."""

    def __init__(
        self, ws: Workspace, dispatch: Dispatch, scores: ScoreSweep, poll_s: float = 0.2
    ) -> None:
        self.ws = ws
        self.dispatch = dispatch
        self.scores = scores  # the scoring lane's look for unscored runs
        self.poll_s = poll_s
        self.name = f"worker-{uuid.uuid4().hex[:8]}"
        self._stop = dispatch.stop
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
        self._last_check = float("-inf")
        self._last_upload_sweep = float("-inf")

    def start(self) -> None:
        for thread in self._threads:
            thread.start()

    def stop(self) -> None:
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout=30)

    def _loop(self, kinds: tuple[JobKind, ...]) -> None:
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

    def run_one(self, kinds: tuple[JobKind, ...] | None = None) -> bool:
        """Run the next queued job (of ``kinds``, default any), if any, under a lease renewed
        while it runs; True if one ran. Its outcome is recorded only if the claim still holds."""
        with self.ws.reader() as session:  # idle lanes poll this often: no write lock for it
            if not queue.any_queued(session, kinds):
                return False
        with self.ws.session() as session:
            claim = queue.claim_next(session, self.name, self.ws.settings.job_lease_s, kinds)
        if claim is None:
            return False
        log.info("%s claimed job %s (%s)", self.name, claim.job_id, claim.kind)
        outcome: queue.Outcome
        with Lease(self.ws, claim) as self.dispatch.lease:
            try:
                handler = self.dispatch.handlers[claim.kind]
                result = handler(claim.job_id, job_request(claim.kind, claim.params))
            except JobStoppedError as err:
                outcome = queue.Outcome(error=self.ws.settings.without_paths(str(err)))
            except Exception as err:
                if status_for(err) is None:
                    log.error("job %s failed:\n%s", claim.job_id, traceback.format_exc())
                outcome = queue.Outcome(error=self.ws.settings.without_paths(job_error(err)))
            else:
                outcome = queue.Outcome(result=result)
        self.dispatch.lease = None
        if not finish(self.ws, claim, outcome, self._stop):
            log.warning("job %s: outcome not recorded, the claim was lost", claim.job_id)
        return True
