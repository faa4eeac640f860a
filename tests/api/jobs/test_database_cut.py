"""The database cut from under a leased job, for real: on SQLite another connection holds the
write lock (every write waits out ``db_wait_s`` and fails, reads go on), on PostgreSQL the
job's database stops accepting connections and its open ones are terminated.

A renewal the database does not confirm loses the lease: a training stops, registers nothing,
and once the database answers again its job fails with the reason. A lease that lapses while
both lanes are busy is failed by the worker's periodic sweep.
"""

from __future__ import annotations

import sqlite3
import threading
import uuid
from collections.abc import Callable, Iterator
from contextlib import AbstractContextManager, contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime, timedelta

import psutil
import pytest
import sqlalchemy as sa

from api.jobs import queue
from api.jobs.lease import Lease
from api.jobs.models import Job
from api.jobs.requests import TrainJob
from api.jobs.worker import Worker
from api.services.settings import Settings
from api.services.training import registry_for
from api.services.workspace import Workspace
from tests.api.jobs.test_jobs import labelled_dataset, training_process, wait_for

UNCONFIRMED = "stopped: the database did not confirm this worker's lease on the job ("
# A lease long enough that the database is back well before it runs out: the worker, not the
# sweep of lapsed leases, then records why its job stopped.
LONG_LEASE = {"job_lease_s": 60.0, "job_heartbeat_s": 0.5, "db_wait_s": 0.5}


@dataclass
class CutDatabase:
    url: str | None  # None: the data dir's SQLite file
    cut: Callable[[Settings], AbstractContextManager[None]]


@contextmanager
def _sqlite_write_lock(settings: Settings) -> Iterator[None]:
    holder = sqlite3.connect(settings.layout.database_file, isolation_level=None)
    holder.execute("BEGIN IMMEDIATE")  # the write lock, until the cut ends
    try:
        yield
    finally:
        holder.execute("ROLLBACK")
        holder.close()


@pytest.fixture(params=["sqlite", "postgresql"])
def cut_database(request) -> Iterator[CutDatabase]:
    if request.param == "sqlite":
        yield CutDatabase(None, _sqlite_write_lock)
        return
    base = request.getfixturevalue("postgres_url")
    name = f"cl_cut_{uuid.uuid4().hex[:10]}"  # a database of its own: the cut is all of it
    admin = sa.create_engine(base, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"CREATE DATABASE {name}"))

    @contextmanager
    def refuse(_settings: Settings) -> Iterator[None]:
        with admin.connect() as conn:
            conn.execute(sa.text(f"ALTER DATABASE {name} ALLOW_CONNECTIONS false"))
            conn.execute(
                sa.text(
                    "SELECT pg_terminate_backend(pid) FROM pg_stat_activity"
                    " WHERE datname = :name AND pid <> pg_backend_pid()"
                ),
                {"name": name},
            )
        try:
            yield
        finally:
            with admin.connect() as conn:
                conn.execute(sa.text(f"ALTER DATABASE {name} ALLOW_CONNECTIONS true"))

    url = sa.make_url(base).set(database=name).render_as_string(hide_password=False)
    try:
        yield CutDatabase(url, refuse)
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        admin.dispose()


def job_state(ws: Workspace, job_id: str) -> tuple[str, str | None]:
    with ws.reader() as session:
        job = session.get(Job, job_id)
        assert job is not None
        return job.state, job.error


def test_a_renewal_the_database_does_not_confirm_loses_the_lease(cut_database, tmp_path):
    settings = Settings(data_dir=tmp_path / "data", database_url=cut_database.url, **LONG_LEASE)
    ws = Workspace(settings)
    with ws.session() as session:
        job_id = queue.submit(session, "dataset_build", "k", {"name": "x"}).id
    with ws.session() as session:
        claim = queue.claim_next(session, "worker-a", settings.job_lease_s)
    assert claim is not None
    lease = Lease(ws, claim)  # not entered: no heartbeat thread, the test renews by hand
    assert lease.renew() and not lease.lost.is_set()
    with cut_database.cut(settings):
        assert not lease.renew()  # was "still held" on any database error
    assert lease.lost.is_set() and lease.reason.startswith(UNCONFIRMED)
    # Lost for good: the database answers again and still confirms the claim, but the
    # job must stop all the same (what it did meanwhile was not covered by a lease).
    with ws.session() as session:
        assert queue.renew(session, job_id, claim.token, settings.job_lease_s)
    assert not lease.renew()
    ws.close()


@contextmanager
def running_worker(settings: Settings) -> Iterator[Workspace]:
    ws = Workspace(settings)
    worker = Worker(ws)
    worker.start()
    try:
        yield ws
    finally:
        worker.stop()
        ws.close()


def training(ws: Workspace, job_id: str) -> psutil.Process:
    """The job's training process, once it is past its start-up and training."""
    child = training_process()

    def progress() -> float:
        with ws.reader() as session:
            job = session.get(Job, job_id)
            return job.progress if job is not None else 0.0

    wait_for(lambda: progress() > 0, timeout=180)
    return child


def test_a_database_cut_mid_training_stops_it_and_registers_nothing(cut_database, tmp_path):
    settings = Settings(data_dir=tmp_path / "data", database_url=cut_database.url, **LONG_LEASE)
    labelled_dataset(settings, tmp_path)
    with running_worker(settings) as ws:
        with ws.session() as session:
            job_id = queue.enqueue(session, TrainJob("three", 1, {"epochs": 500})).id
        child = training(ws, job_id)
        with cut_database.cut(settings):
            child.wait(timeout=60)  # the worker killed its training: no lease, no training
        state, error = wait_for(lambda: (s := job_state(ws, job_id))[0] != "running" and s)
        assert state == "failed" and error.startswith(UNCONFIRMED), error
        assert registry_for(settings).names() == []
        with ws.session() as session:  # both lanes came through the cut: the worker goes on
            build = queue.submit(session, "dataset_build", "after", {"name": "three"}).id
        assert wait_for(lambda: job_state(ws, build)[0] in ("succeeded", "failed"))
        assert job_state(ws, build) == ("succeeded", None)


def test_the_sweep_fails_a_lapsed_lease_while_both_lanes_are_busy(tmp_path):
    """Both lanes are held by jobs that do not end until the test lets them, so neither looks
    between jobs; a third job's lease lapses (its worker, elsewhere, died) and the sweep fails
    it all the same. (The jobs' work is replaced by a wait: what is tested is the worker.)"""
    from api.jobs.requests import RetrainJob

    settings = Settings(data_dir=tmp_path / "data", job_lease_s=2.0, job_heartbeat_s=0.5)
    ws = Workspace(settings)
    worker = Worker(ws)
    release = threading.Event()

    def busy(_job_id: str, _job: object) -> dict:
        release.wait(120)
        return {}

    worker.handlers |= {"dataset_build": busy, "retrain": busy}
    worker.start()
    try:
        with ws.session() as session:
            build = queue.submit(session, "dataset_build", "busy", {"name": "x"}).id
            retrain = queue.enqueue(session, RetrainJob("x", 1)).id
        wait_for(lambda: [job_state(ws, j)[0] for j in (build, retrain)] == ["running"] * 2)
        with ws.session() as session:  # a job a dead worker elsewhere held, lapsed a minute ago
            dead = queue.submit(session, "dataset_build", "dead", {"name": "x"}).id
            session.execute(
                sa.update(Job)
                .where(Job.id == dead)
                .values(
                    state="running",
                    worker="worker-dead",
                    claim_token="t",
                    lease_expires_at=datetime.now(UTC) - timedelta(minutes=1),
                )
            )
        state, error = wait_for(lambda: (s := job_state(ws, dead))[0] != "running" and s, 60)
        assert state == "failed" and "worker-dead stopped renewing its lease" in error
        # The sweep did it, not a lane between jobs: both are still in theirs.
        assert [job_state(ws, j)[0] for j in (build, retrain)] == ["running"] * 2
        release.set()
        wait_for(lambda: [job_state(ws, j)[0] for j in (build, retrain)] == ["succeeded"] * 2)
    finally:
        release.set()
        worker.stop()
        ws.close()


@pytest.fixture(autouse=True)
def _no_stray_trainers():
    yield
    for child in psutil.Process().children(recursive=True):  # a failed test's leftovers
        try:
            if "spawn_main" in " ".join(child.cmdline()):
                child.kill()
        except psutil.Error:
            continue
