"""A resumable upload whose server died while storing its last piece, after a restart."""

from __future__ import annotations

import hashlib
import json
import signal
import sqlite3
import threading
import time

import httpx
import pytest

from api.services.settings import Settings
from tests.api.jobs.test_restart import start_server
from tests.api.uploads.test_resumable_uploads import auth, create, head_offset, patch
from tests.api.uploads.test_uploads import sim_log, wait
from tests.conftest import free_port, make_tokens

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def test_an_upload_cut_off_while_finishing_finishes_after_a_restart(
    api_settings: Settings, tmp_path, monkeypatch
):
    """The server is killed after the last byte arrived, while it stores the log: after a
    restart the upload finishes (its ingest is queued) instead of standing at its full length
    with no job for ever."""
    monkeypatch.setenv("CONTACTLAB_DB_WAIT_S", "60")  # the finisher waits, to be killed there
    tokens = make_tokens(api_settings)
    data = sim_log(tmp_path, "run.bag", seed=6).read_bytes()
    stored = api_settings.layout.logs_dir / f"{hashlib.sha256(data).hexdigest()}.bag"
    port = free_port()
    base = f"http://127.0.0.1:{port}"
    server = start_server(api_settings, port)
    try:
        url = create(base, tokens, len(data), filename="run.bag")
        assert patch(url, tokens, 0, data[:-100]).status_code == 204
        held = sqlite3.connect(api_settings.layout.database_file, isolation_level=None)
        held.execute("BEGIN IMMEDIATE")  # the ingest job cannot be queued while this is held
        outcome: list[object] = []

        def last_piece() -> None:
            try:
                outcome.append(patch(url, tokens, len(data) - 100, data[-100:]))
            except httpx.TransportError as err:
                outcome.append(err)

        sender = threading.Thread(target=last_piece)
        sender.start()
        deadline = time.monotonic() + 30
        while not stored.exists():  # the log is in the store; its job waits for the database
            assert time.monotonic() < deadline and not outcome, outcome
            time.sleep(0.01)
        server.send_signal(signal.SIGKILL)
        server.wait()
        sender.join(timeout=30)
        held.rollback()
        held.close()
        assert isinstance(outcome[0], httpx.TransportError)  # the client saw the server die
    finally:
        server.kill()
    server = start_server(api_settings, port)
    try:
        assert head_offset(url, tokens) == len(data)  # every byte arrived
        state = httpx.get(url, headers=auth(tokens)).json()
        assert state["complete"] is True and state["error"] is None and state["job_id"], state
        job = wait(base, tokens["labeler"], state["job_id"])
        assert job["state"] == "succeeded", job
        again = patch(url, tokens, len(data), b"")  # a client retrying the last PATCH
        assert again.status_code == 409 and "complete" in again.json()["detail"], again.text
        assert again.headers["X-Content-Type-Options"] == "nosniff"
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait()


def test_an_upload_whose_bytes_were_lost_starts_again_at_zero(live_server, tmp_path):
    """An older server moved the body out to store it and died: HEAD says 0, not the full
    length, and the client's upload from there finishes."""
    base, tokens = live_server
    data = sim_log(tmp_path, "run.bag", seed=7).read_bytes()
    url = create(base, tokens, len(data), filename="run.bag")
    assert patch(url, tokens, 0, data).status_code == 204
    folder = tmp_path / "data" / "logs" / f".tus-{url.rsplit('/', 1)[1]}"
    state = json.loads((folder / "state.json").read_text())
    (folder / "state.json").write_text(json.dumps(state | {"complete": False, "job_id": None}))
    assert head_offset(url, tokens) == 0
    assert httpx.get(url, headers=auth(tokens)).json()["complete"] is False
    assert patch(url, tokens, 0, data).status_code == 204
    state = httpx.get(url, headers=auth(tokens)).json()
    assert state["complete"] is True and state["job_id"], state
