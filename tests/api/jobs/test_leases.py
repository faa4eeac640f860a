"""Leased jobs: a lapsed lease fails the job with the reason, a worker that lost its claim
writes nothing and stops, a new worker leaves live jobs alone, and racing submits and racing
first migrations each get one outcome. On SQLite and, where configured, PostgreSQL."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime, timedelta
from pathlib import Path

import psutil
import pytest
import sqlalchemy as sa

from api.jobs import cancellation, queue
from api.jobs.models import Job
from api.jobs.requests import TrainJob
from api.jobs.worker import Worker, start_up
from api.services.settings import Settings
from api.services.training import registry_for
from api.services.workspace import Workspace
from labeling import make_engine
from labeling.db import SCHEMA_REVISION, current_revision
from tests.api.jobs.test_jobs import labelled_dataset, training_process, wait_for

SHORT_LEASE = {"job_lease_s": 2.0, "job_heartbeat_s": 0.5}


def job_state(ws: Workspace, job_id: str) -> tuple[str, str | None, str | None]:
    with ws.reader() as session:
        job = session.get(Job, job_id)
        assert job is not None
        return job.state, job.error, job.worker


def test_racing_submits_of_one_key_get_one_job(api_settings):
    ws = Workspace(api_settings)
    racers = 8
    barrier, ids = threading.Barrier(racers), []

    def submit() -> None:
        barrier.wait()
        with ws.session() as session:
            ids.append(queue.submit(session, "train", "train:same", {"dataset": "x"}).id)

    threads = [threading.Thread(target=submit) for _ in range(racers)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert len(ids) == racers and len(set(ids)) == 1
    with ws.reader() as session:
        assert session.scalar(sa.select(sa.func.count()).select_from(Job)) == 1
    # A failed job frees its key: the retry is a new job.
    with ws.session() as session:
        claim = queue.claim_next(session, "w", 60)
        assert claim is not None and queue.finish(session, claim.job_id, claim.token, error="x")
    with ws.session() as session:
        assert queue.submit(session, "train", "train:same", {"dataset": "x"}).id != ids[0]
    ws.close()


def test_a_claim_lost_to_a_lapsed_lease_writes_nothing(api_settings):
    ws = Workspace(api_settings)
    with ws.session() as session:
        job_id = queue.submit(session, "dataset_build", "k", {"name": "x"}).id
    with ws.session() as session:
        claim = queue.claim_next(session, "worker-a", 60)
    assert claim is not None and claim.job_id == job_id
    other = Workspace(api_settings)  # another process on the same database
    start_up(other)
    assert job_state(ws, job_id) == ("running", None, "worker-a")  # a live lease: untouched
    with ws.session() as session:
        assert queue.renew(session, job_id, claim.token, 60)
        assert queue.set_progress(session, job_id, claim.token, 0.5)
        expires = session.get(Job, job_id, populate_existing=True).lease_expires_at
    with other.session() as session:
        assert queue.expire_lapsed(session, now=expires - timedelta(seconds=1)) == []
        assert queue.expire_lapsed(session, now=expires + timedelta(seconds=1)) == [job_id]
    state, error, _ = job_state(ws, job_id)
    assert state == "failed" and "worker-a stopped renewing its lease" in error
    with ws.session() as session:  # the old holder wakes up: every write is refused
        assert not queue.renew(session, job_id, claim.token, 60)
        assert not queue.set_progress(session, job_id, claim.token, 0.9)
        assert not queue.finish(session, job_id, claim.token, result={"version": 1})
    assert job_state(ws, job_id)[:2] == (state, error)
    other.close()
    ws.close()


def test_three_processes_migrate_a_fresh_postgres_database_at_once(postgres_url):
    name = f"cl_migrate_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"CREATE DATABASE {name}"))
    url = sa.make_url(postgres_url).set(database=name).render_as_string(hide_password=False)
    start_at = time.time() + 3  # all three past their imports, then migrating together
    script = (
        "import sys, time; from labeling import make_engine, migrate;"
        "engine = make_engine(sys.argv[1]);"
        "time.sleep(max(0.0, float(sys.argv[2]) - time.time())); migrate(engine)"
    )
    try:
        procs = [
            subprocess.Popen(
                [sys.executable, "-c", script, url, str(start_at)], stderr=subprocess.PIPE
            )
            for _ in range(3)
        ]
        errors = [proc.communicate(timeout=120)[1].decode() for proc in procs]
        assert [proc.returncode for proc in procs] == [0, 0, 0], errors
        engine = make_engine(url)
        assert current_revision(engine) == SCHEMA_REVISION
        engine.dispose()
    finally:
        with admin.connect() as conn:
            conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
        admin.dispose()


@contextmanager
def worker_on_three_runs(tmp_path: Path) -> Iterator[tuple[Settings, Workspace]]:
    """An in-process worker, running, on a data dir of three labelled runs (dataset "three")."""
    settings = Settings(data_dir=tmp_path / "data", **SHORT_LEASE)
    labelled_dataset(settings, tmp_path)
    ws = Workspace(settings)
    worker = Worker(ws)
    worker.start()
    try:
        yield settings, ws
    finally:
        worker.stop()
        ws.close()


def test_a_worker_that_lost_its_lease_stops_its_training_and_registers_nothing(tmp_path):
    with worker_on_three_runs(tmp_path) as (settings, ws):
        with ws.session() as session:
            job_id = queue.enqueue(session, TrainJob("three", 1, {"epochs": 500})).id
        child = training_process()
        # The worker stalls past its lease (as if cut off from the database), and another
        # process fails the job meanwhile (one transaction: no heartbeat comes in between).
        with ws.session() as session:
            session.execute(
                sa.update(Job)
                .where(Job.id == job_id)
                .values(lease_expires_at=datetime.now(UTC) - timedelta(minutes=5))
            )
            assert queue.expire_lapsed(session) == [job_id]
        failed = job_state(ws, job_id)
        child.wait(timeout=60)  # the worker noticed at its next heartbeat and killed its child
        assert job_state(ws, job_id) == failed  # and did not overwrite what was decided
        assert failed[0] == "failed" and "stopped renewing its lease" in failed[1]
        assert registry_for(settings).names() == []
        with ws.session() as session:  # the worker goes on with the next job
            build = queue.submit(session, "dataset_build", "b", {"name": "three"}).id
        assert wait_for(lambda: job_state(ws, build)[0] in ("succeeded", "failed"))
        assert job_state(ws, build)[0] == "succeeded"


def worker_process(settings: Settings, log: Path) -> subprocess.Popen:
    env = dict(os.environ)
    env.update({f"CONTACTLAB_{k.upper()}": str(v) for k, v in SHORT_LEASE.items()})
    return subprocess.Popen(
        [sys.executable, "-m", "api", "worker", "--data-dir", str(settings.data_dir)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("w"),
    )


def trainer_of(worker: subprocess.Popen) -> psutil.Process:
    """The training process a ``contactlab worker`` started, once it has."""
    return wait_for(
        lambda: [
            c
            for c in psutil.Process(worker.pid).children()
            if "spawn_main" in " ".join(c.cmdline())
        ],
        timeout=120,
    )[0]


def test_a_sigkilled_worker_s_job_fails_once_its_lease_lapses(tmp_path):
    settings = Settings(data_dir=tmp_path / "data", **SHORT_LEASE)
    labelled_dataset(settings, tmp_path)
    ws = Workspace(settings)
    first = worker_process(settings, tmp_path / "first.log")
    second = None
    try:
        with ws.session() as session:
            job_id = queue.enqueue(session, TrainJob("three", 1, {"epochs": 500})).id
        owner = wait_for(lambda: job_state(ws, job_id)[2], timeout=120)
        trainer = trainer_of(first)
        second = worker_process(settings, tmp_path / "second.log")
        wait_for(lambda: "running on" in (tmp_path / "second.log").read_text(), timeout=120)
        time.sleep(3 * SHORT_LEASE["job_lease_s"])  # several leases' worth with both alive
        assert job_state(ws, job_id) == ("running", None, owner)  # starting a worker: untouched
        first.send_signal(signal.SIGKILL)
        first.wait()
        state = wait_for(lambda: (s := job_state(ws, job_id))[0] != "running" and s, timeout=60)
        assert state[0] == "failed" and f"{owner} stopped renewing its lease" in state[1]
        assert "its lease ran out" in (tmp_path / "second.log").read_text()  # the second did
        trainer.wait(timeout=120)  # the orphaned training process ends too (its pipe broke)
        assert registry_for(settings).names() == []
    finally:
        for proc in (first, second):
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
                proc.wait(timeout=60)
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


def test_a_sigkilled_worker_s_training_process_dies_with_it(tmp_path):
    """Stopped (SIGSTOP), the training process sends no progress that would find the pipe
    broken: only its tie to the worker (PR_SET_PDEATHSIG) can end it once the worker dies."""
    settings = Settings(data_dir=tmp_path / "data", **SHORT_LEASE)
    labelled_dataset(settings, tmp_path)
    ws = Workspace(settings)
    worker = worker_process(settings, tmp_path / "worker.log")
    trainer = None
    try:
        with ws.session() as session:
            job_id = queue.enqueue(session, TrainJob("three", 1, {"epochs": 500})).id
        trainer = trainer_of(worker)

        def progress() -> float:
            with ws.reader() as session:
                job = session.get(Job, job_id)
                return job.progress if job is not None else 0.0

        wait_for(lambda: progress() > 0, timeout=120)  # past its start-up: training
        trainer.send_signal(signal.SIGSTOP)
        worker.send_signal(signal.SIGKILL)
        worker.wait()
        trainer.wait(timeout=10)  # killed with its worker, though stopped
    finally:
        if trainer is not None and trainer.is_running():
            trainer.kill()
        if worker.poll() is None:
            worker.kill()
        ws.close()


def test_a_user_s_dataset_build_runs_beside_a_background_retrain(tmp_path):
    """One worker: its retrain (a long training) is running when a labeller asks for a
    dataset build, which finishes while the retrain still runs instead of waiting behind it."""
    from api.jobs.requests import RetrainJob

    with worker_on_three_runs(tmp_path) as (_settings, ws):
        with ws.session() as session:
            retrain = queue.enqueue(session, RetrainJob("three", 1, {"epochs": 500})).id
        child = training_process()  # the retrain is training
        with ws.session() as session:
            build = queue.submit(session, "dataset_build", "user", {"name": "user-built"}).id
        assert wait_for(lambda: job_state(ws, build)[0] in ("succeeded", "failed"), timeout=120)
        assert job_state(ws, build)[0] == "succeeded"
        with ws.session() as session:
            jobs = {j: session.get(Job, j) for j in (retrain, build)}
            assert all(jobs.values())
            # Beside it, not after it: the build ended while the retrain ran (early stopping
            # may end the retrain soon after).
            assert jobs[retrain].state == "running" or (
                jobs[retrain].updated_at > jobs[build].updated_at
            )
            if jobs[retrain].state == "running":
                cancellation.cancel(session, jobs[retrain], "the test")
        child.wait(timeout=60)
