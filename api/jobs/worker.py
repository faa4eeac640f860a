"""The background worker, as the server and ``contactlab worker`` run it: ``start_up``, then a
``Worker``. A worker is three parts: its threads (``api.jobs.scheduler``: the lanes that claim
jobs and the sweep thread), what running one job of a kind means (``api.jobs.dispatch``), and
the training child's supervision (``api.jobs.supervisor``).
"""

from __future__ import annotations

import threading

from ..services.log_store import remove_partial_uploads
from ..services.workspace import Workspace
from . import queue
from .dispatch import Dispatch
from .scheduler import Scheduler
from .scoring import ScoreSweep


def start_up(ws: Workspace) -> None:
    """What a process that runs jobs does first: jobs whose lease ran out (their worker died)
    are failed, with the reason, and uploads this data dir left half-copied are removed. Jobs
    other workers are running, and renewing, are not touched."""
    with ws.session() as session:
        queue.expire_lapsed(session)
    remove_partial_uploads(ws.settings.layout.logs_dir)


class Worker:
    """A scheduler running jobs through a dispatch, with the parts' public names at hand:
    ``handlers`` (by kind), ``sweeps``, ``scores`` (the scoring lane's look), ``run_one``."""

    def __init__(self, ws: Workspace, poll_s: float = 0.2) -> None:
        self.ws = ws
        self.poll_s = poll_s
        self.scores = ScoreSweep(ws)
        self.dispatch = Dispatch(ws, self.scores, threading.Event(), poll_s)
        self.scheduler = Scheduler(ws, self.dispatch, self.scores, poll_s)
        self.name = self.scheduler.name
        self.handlers = self.dispatch.handlers  # the same dict: a kind's handler may be swapped
        self.sweeps = self.scheduler.sweeps  # the same list: a sweep may be added
        self.run_one = self.scheduler.run_one

    def start(self) -> None:
        self.scheduler.start()

    def stop(self) -> None:
        self.scheduler.stop()
