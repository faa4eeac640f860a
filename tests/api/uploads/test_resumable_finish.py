"""A resumable upload's last PATCH while the database refuses its ingest job: tried again, and
if the database stays away, stored by the worker once it is back; never complete with an error.

The refusal is real: another connection holds SQLite's write lock (``BEGIN IMMEDIATE``), or
on PostgreSQL an exclusive lock on the jobs table, so every attempt to queue the job gives up
after ``db_wait_s``."""

from __future__ import annotations

import json
import logging
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from api.services.settings import Settings
from tests.api.uploads.test_resumable_uploads import TUS, auth, create
from tests.api.uploads.test_uploads import sim_log, wait

pytestmark = pytest.mark.parametrize("database_url", ["sqlite", "postgresql"], indirect=True)


@pytest.fixture
def api_settings(data_dir: Path, database_url) -> Settings:
    # A refused attempt gives up after 0.5 s; the worker sweeps uploads every second.
    return Settings(data_dir=data_dir, database_url=database_url, db_wait_s=0.5, upload_ttl_s=4)


@contextmanager
def database_refusing(settings: Settings) -> Iterator[Callable[[], None]]:
    """Writes to the jobs table refused until the returned ``release()`` (or the end)."""
    if settings.database_url is None:
        import sqlite3

        held = sqlite3.connect(settings.layout.database_file, isolation_level=None)
        held.execute("BEGIN IMMEDIATE")
        done = [held.rollback, held.close]
    else:
        engine = sa.create_engine(settings.database_url)
        connection = engine.connect()
        transaction = connection.begin()
        connection.execute(sa.text("LOCK TABLE jobs IN ACCESS EXCLUSIVE MODE"))
        done = [transaction.rollback, connection.close, engine.dispose]

    def release() -> None:
        while done:
            done.pop(0)()

    try:
        yield release
    finally:
        release()


class Retries(logging.Handler):
    """Notices the upload code saying it will try the database again."""

    def __init__(self) -> None:
        super().__init__()
        self.seen = threading.Event()

    def emit(self, record: logging.LogRecord) -> None:
        if "the database refused" in record.getMessage():
            self.seen.set()


@pytest.fixture
def retries() -> Iterator[Retries]:
    handler = Retries()
    logger = logging.getLogger("contactlab.uploads")
    logger.addHandler(handler)
    yield handler
    logger.removeHandler(handler)


def last_patch(url: str, tokens: dict[str, str], data: bytes) -> httpx.Response:
    """The whole body in one PATCH, waiting as long as the server's retries take."""
    headers = TUS | auth(tokens) | {"Upload-Offset": "0"}
    headers["Content-Type"] = "application/offset+octet-stream"
    return httpx.patch(url, headers=headers, content=data, timeout=60)


def upload_state(settings: Settings, url: str) -> dict:
    folder = settings.layout.logs_dir / f".tus-{url.rsplit('/', 1)[1]}"
    return json.loads((folder / "state.json").read_text())


def test_the_last_patch_outlasts_a_database_refusing_for_a_moment(
    live_server, api_settings: Settings, tmp_path: Path, retries: Retries
):
    """The job's first write is refused; the lock goes; the same PATCH then queues the job."""
    base, tokens = live_server
    data = sim_log(tmp_path, "run.bag", seed=8).read_bytes()
    url = create(base, tokens, len(data), filename="run.bag")
    outcome: list[httpx.Response] = []
    sender = threading.Thread(target=lambda: outcome.append(last_patch(url, tokens, data)))
    with database_refusing(api_settings) as release:
        sender.start()
        while not retries.seen.is_set():  # an attempt was refused, and another is coming
            assert sender.is_alive(), f"the PATCH gave up without a retry: {outcome[0].text}"
            time.sleep(0.01)
        release()
    sender.join(timeout=60)
    assert outcome[0].status_code == 204, outcome[0].text
    assert outcome[0].headers["Upload-Offset"] == str(len(data))
    state = httpx.get(url, headers=auth(tokens)).json()
    assert state["complete"] is True and state["error"] is None and state["job_id"], state
    assert wait(base, tokens["labeler"], state["job_id"])["state"] == "succeeded"


def test_a_database_away_past_the_retries_leaves_the_upload_to_the_worker(
    live_server, api_settings: Settings, tmp_path: Path
):
    """The PATCH gives up with 503, the upload keeps every byte and no error; once the
    database is back, the worker's sweep stores it without the client asking again."""
    base, tokens = live_server
    data = sim_log(tmp_path, "run.bag", seed=9).read_bytes()
    url = create(base, tokens, len(data), filename="run.bag")
    upload_id = url.rsplit("/", 1)[1]
    with database_refusing(api_settings):
        refused = last_patch(url, tokens, data)
        assert refused.status_code == 503, refused.text
        assert refused.headers["Retry-After"] == "5"
        assert refused.json()["detail"] == (
            f"upload {upload_id} has all its bytes, but the database is unavailable: it is"
            " stored and its ingest queued once the database is back"
            f" (GET /api/v1/uploads/{upload_id} gives its job)"
        )
        state = upload_state(api_settings, url)
        assert state["complete"] is False and state["error"] is None and state["job_id"] is None
    viewer = {"Authorization": f"Bearer {tokens['viewer']}"}
    deadline = time.monotonic() + 60
    while not (jobs := httpx.get(f"{base}/api/v1/jobs?kind=ingest", headers=viewer).json()):
        assert time.monotonic() < deadline, "the worker never stored the upload"
        time.sleep(0.1)
    (job,) = jobs
    state = upload_state(api_settings, url)  # read from disk: a GET would store it itself
    assert state["complete"] is True and state["error"] is None and state["job_id"] == job["id"]
    assert wait(base, tokens["labeler"], job["id"])["state"] == "succeeded"
