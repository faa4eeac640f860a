"""A claimed job's lease, renewed by a heartbeat thread while the worker runs the job.

The worker's own thread runs the job; this thread only renews. If a renewal finds the claim
gone (the lease ran out, another process failed the job), ``lost`` is set and the worker stops
the job at its next check: the training child is killed, an ingest is aborted at its next
progress report. Its writes would be refused anyway (``queue.finish`` compares the token).
"""

from __future__ import annotations

import logging
import threading
import traceback
from types import TracebackType

from ..services.workspace import Workspace
from . import queue

log = logging.getLogger("contactlab.worker")
LOST = "stopped: this worker's lease on the job ran out and another process failed it"


class Lease:
    def __init__(self, ws: Workspace, claim: queue.Claim) -> None:
        self.ws = ws
        self.claim = claim
        self.lost = threading.Event()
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
        while not self._done.wait(self.ws.settings.job_heartbeat_s):
            self.renew()

    def renew(self) -> bool:
        """Extend the lease now; False once the claim is lost. A database error is logged and
        retried at the next beat: the lease outlasts a few missed beats."""
        if self.lost.is_set():
            return False
        try:
            with self.ws.session() as session:
                held = queue.renew(
                    session, self.claim.job_id, self.claim.token, self.ws.settings.job_lease_s
                )
        except Exception:
            log.warning(
                "renewing the lease of job %s failed:\n%s",
                self.claim.job_id,
                traceback.format_exc(),
            )
            return True
        if not held:
            log.warning("job %s: %s", self.claim.job_id, LOST)
            self.lost.set()
        return held
