"""A claimed job's lease, renewed by a heartbeat thread while the worker runs the job.

The worker's own thread runs the job; this thread only renews. A renewal that fails loses the
lease: the claim is gone (the lease ran out, another process failed the job), or the database
did not answer, and then the lease may run out unseen and another worker fail or take the job.
``lost`` is then set, with the ``reason``, and the worker stops the job at its next check: the
training child is killed, an ingest is aborted at its next progress report. Only a renewal the
database confirmed counts as held, and the worker renews once more right before registering a
model. Its writes would be refused anyway once the claim is gone (``queue.finish`` compares
the token). Its outcome is written once the database answers again (``finish``), unless the
lease has run out meanwhile: the sweep of lapsed leases then fails the job.
"""

from __future__ import annotations

import logging
import threading
import time
import traceback
from collections.abc import Iterator
from contextlib import contextmanager
from types import TracebackType

from sqlalchemy.exc import DBAPIError

from ..services.errors import one_line
from ..services.workspace import Workspace
from . import queue

log = logging.getLogger("contactlab.worker")
LOST = "stopped: this worker's lease on the job ran out and another process failed it"
UNCONFIRMED = "stopped: the database did not confirm this worker's lease on the job ({})"


class JobStoppedError(Exception):
    """The job stopped before it finished (its lease lost, a cancel, its training process
    dead); the message says why."""


class Lease:
    def __init__(self, ws: Workspace, claim: queue.Claim) -> None:
        self.ws = ws
        self.claim = claim
        self.lost = threading.Event()
        self.reason = LOST  # why it was lost, once ``lost`` is set
        self._done = threading.Event()
        self._thread = threading.Thread(
            target=self._beat, name=f"lease-{claim.job_id[:8]}", daemon=True
        )

    def __enter__(self) -> Lease:
        self._thread.start()
        return self

    def __exit__(
        self,
        _type: type[BaseException] | None,
        _value: BaseException | None,
        _tb: TracebackType | None,
    ) -> None:
        self._done.set()
        self._thread.join()

    def _beat(self) -> None:
        # Lost or not, the beat goes on extending a claim the database still has: a job that
        # cannot stop half-way (a dataset build) then still gets its outcome recorded.
        while not self._done.wait(self.ws.settings.job_heartbeat_s):
            self.renew()

    def lose(self, reason: str) -> None:
        """Give the lease up, saying why (the first reason stays)."""
        if not self.lost.is_set():
            self.reason = reason
            self.lost.set()

    def lose_to(self, err: BaseException) -> None:
        """Give the lease up because the database failed with ``err``: the claim may be lost
        unseen, and the job must not go on as if it were held."""
        # The driver's own message: SQLAlchemy's adds the statement and a link.
        cause = err.orig if isinstance(err, DBAPIError) and err.orig else err
        self.lose(UNCONFIRMED.format(one_line(cause)))

    @contextmanager
    def held(self) -> Iterator[None]:
        """Database work the worker does for the job (progress, the cancel check): if the
        database fails it, the lease is lost and the job stops, with that reason."""
        try:
            yield
        except Exception as err:
            self.lose_to(err)
            raise JobStoppedError(self.reason) from err

    def renew(self) -> bool:
        """Extend the lease now; True only if the database confirmed that the claim holds and
        the lease was never lost. Anything else (the claim gone, a database error) loses it,
        for good: the job stops even if a later renewal gets through."""
        try:
            with self.ws.session() as session:
                held = queue.renew(
                    session, self.claim.job_id, self.claim.token, self.ws.settings.job_lease_s
                )
        except Exception as err:
            log.warning(
                "renewing the lease of job %s failed:\n%s",
                self.claim.job_id,
                traceback.format_exc(),
            )
            self.lose_to(err)
            return False
        if not held and not self.lost.is_set():
            log.warning("job %s: %s", self.claim.job_id, LOST)
            self.lose(LOST)
        return held and not self.lost.is_set()


def finish(
    ws: Workspace, claim: queue.Claim, outcome: queue.Outcome, stop: threading.Event
) -> bool:
    """Write the claim's outcome (``queue.finish``); True if it was recorded. A database that
    does not answer is retried every heartbeat for at most a lease: past that, the sweep of
    lapsed leases fails the job, and a writer that waited longer could not be told apart from
    a bug that fails every time. The token check keeps a late write from overwriting anything."""
    give_up = time.monotonic() + ws.settings.job_lease_s
    while True:
        try:
            with ws.session() as session:
                return queue.finish(
                    session, claim.job_id, claim.token, result=outcome.result, error=outcome.error
                )
        except Exception:
            if stop.is_set() or time.monotonic() >= give_up:
                raise
            log.warning(
                "job %s: recording its outcome failed, retrying:\n%s",
                claim.job_id,
                traceback.format_exc(),
            )
            stop.wait(ws.settings.job_heartbeat_s)
