"""An idle worker's lanes poll every 0.2 s each. On SQLite only one writer holds the database
at a time, so a poll that took the write lock made every label POST queue behind it (11 % of
the server's busy samples under benchmarks/load.py). Polling must read, and write only to
claim."""

from __future__ import annotations

import sqlite3

from api.jobs import queue
from api.jobs.requests import ScoreJob
from api.jobs.worker import Worker
from api.services.settings import Settings
from api.services.workspace import Workspace


def test_an_idle_worker_polls_while_another_writer_holds_sqlite(data_dir):
    ws = Workspace(Settings(data_dir=data_dir, db_wait_s=0.5))
    database = ws.engine.url.database
    assert database is not None
    holder = sqlite3.connect(database, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # a labeller's write, in flight
    try:
        # A poll that wrote would wait db_wait_s for the lock, then fail as "database busy".
        assert Worker(ws).run_one() is False
    finally:
        holder.execute("ROLLBACK")
        holder.close()


def test_a_poll_that_finds_work_still_claims_it(data_dir):
    ws = Workspace(Settings(data_dir=data_dir))
    with ws.session() as session:
        assert not queue.any_queued(session)
        job = queue.enqueue(session, ScoreJob(model="contact-3class", version=1, run_ids=("r1",)))
        assert queue.any_queued(session)
        assert not queue.any_queued(session, ())  # a lane of no kinds has nothing to claim
        claim = queue.claim_next(session, "w", 60)
    assert claim is not None and claim.job_id == job.id
