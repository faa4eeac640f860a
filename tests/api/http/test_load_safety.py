"""Many concurrent writers against a real server: no deadlock, nothing lost, backpressure as 503.

Issue 9 item 2: with 40 or more concurrent label POSTs every threadpool thread blocked on the
write lock, /health never answered again and SIGTERM did not stop the process.
"""

from __future__ import annotations

import signal
import sqlite3
import threading
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
import sqlalchemy as sa

from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.workspace import Workspace
from ingest.simulate import simulate_run, write_log
from tests.api.jobs.test_restart import start_server
from tests.conftest import free_port, make_tokens

CLIENTS = 64  # more than the 40 threads of the server's threadpool
POSTS = 4  # per client
TIMEOUT_S = 10.0  # per request: a hung server fails the test instead of hanging it


def ingest_one(settings: Settings, tmp_path: Path) -> str:
    log = tmp_path / "run.bag"
    write_log(simulate_run(6.0, seed=5), log, "rosbag1")
    ws = Workspace(settings)
    try:
        (outcome,) = ingest_path(ws, log)
        return outcome.run.run_id
    finally:
        ws.close()


def test_many_concurrent_writers_neither_hang_nor_lose_writes(api_settings, tmp_path: Path):
    run_id = ingest_one(api_settings, tmp_path)
    token = make_tokens(api_settings)["labeler"]
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    headers = {"Authorization": f"Bearer {token}"}
    server = start_server(api_settings, port)
    try:
        t0 = httpx.get(f"{base}/runs/{run_id}", headers=headers).json()["t_start_ns"]
        start_together = threading.Barrier(CLIENTS)

        def client(k: int) -> list[tuple[int, dict, httpx.Headers] | str]:
            outcomes: list[tuple[int, dict, httpx.Headers] | str] = []
            with httpx.Client(headers=headers, timeout=TIMEOUT_S) as http:
                start_together.wait(timeout=30)
                for i in range(POSTS):
                    start = t0 + (k * POSTS + i) * 2_000_000  # disjoint 1 ms intervals
                    body = {"start_ns": start, "end_ns": start + 1_000_000, "label": "non_contact"}
                    try:
                        r = http.post(f"{base}/runs/{run_id}/labels", json=body)
                    except httpx.TimeoutException:
                        outcomes.append("timeout")
                        continue
                    outcomes.append((r.status_code, r.json(), r.headers))
            return outcomes

        with ThreadPoolExecutor(CLIENTS) as pool:
            results = [o for outcomes in pool.map(client, range(CLIENTS)) for o in outcomes]

        assert "timeout" not in results
        assert {status for status, _, _ in results} <= {201, 503}
        for status, body, response_headers in results:
            if status == 503:  # backpressure: a clear reason and when to come back
                assert "Retry-After" in response_headers
                assert "database is busy" in body["detail"]
        acknowledged = {
            body["label_id"]: (body["start_ns"], body["end_ns"])
            for status, body, _ in results
            if status == 201
        }
        assert acknowledged
        assert httpx.get(f"{base}/health", timeout=5).status_code == 200
        stored = httpx.get(f"{base}/runs/{run_id}/labels", headers=headers, timeout=30).json()
        assert {lab["label_id"]: (lab["start_ns"], lab["end_ns"]) for lab in stored} == (
            acknowledged
        )
        server.send_signal(signal.SIGTERM)
        assert server.wait(timeout=20) is not None
    finally:
        server.kill()
        server.wait()


@pytest.fixture
def busy_api(data_dir: Path, database_url, tmp_path: Path):
    """A TestClient on an app that waits at most 0.3 s for the database, and one run."""
    from fastapi.testclient import TestClient

    from api.http.app import create_app

    settings = Settings(data_dir=data_dir, database_url=database_url, db_wait_s=0.3)
    run_id = ingest_one(settings, tmp_path)
    token = make_tokens(settings)["labeler"]
    with TestClient(create_app(settings, run_worker=False)) as client:
        client.headers["Authorization"] = f"Bearer {token}"
        yield client, settings, run_id


def test_a_write_that_cannot_get_the_database_in_time_gets_503_with_retry_after(busy_api):
    client, settings, run_id = busy_api
    t0 = client.get(f"/api/v1/runs/{run_id}").json()["t_start_ns"]
    body = {"start_ns": t0, "end_ns": t0 + 1_000_000, "label": "non_contact"}
    if settings.database_url is None:  # another process holds SQLite's write lock
        holder = sqlite3.connect(settings.layout.database_file, isolation_level=None)
        holder.execute("BEGIN IMMEDIATE")
        release = holder.rollback
    else:  # another client holds the run's row lock
        engine = sa.create_engine(settings.database_url)
        conn = engine.connect()
        conn.execute(sa.text("SELECT 1 FROM runs WHERE run_id = :r FOR UPDATE"), {"r": run_id})

        def release() -> None:
            conn.rollback()
            engine.dispose()

    try:
        refused = client.post(f"/api/v1/runs/{run_id}/labels", json=body)
    finally:
        release()
    assert refused.status_code == 503
    assert refused.headers["Retry-After"] == "1"
    assert refused.json()["detail"].startswith("the database is busy")
    assert client.get(f"/api/v1/runs/{run_id}/labels").json() == []  # nothing half-written
    assert client.post(f"/api/v1/runs/{run_id}/labels", json=body).status_code == 201


def test_plots_wait_for_a_bulk_read_turn_while_label_writes_go_past(busy_api):
    """Every bulk-read turn taken (plots and window pages being served): another plot, a run's
    windows and a page of a version's windows wait out db_wait_s and get 503 with Retry-After,
    while a label write and its read-back go through at once; once a turn is free, the plot
    and the page are served."""
    from api.services.datasets import build_dataset
    from dataset.versions import BuildRequest

    client, settings, run_id = busy_api
    turns = client.app.state.workspace.bulk_reads
    run = client.get(f"/api/v1/runs/{run_id}").json()
    t0, t1 = run["t_start_ns"], run["t_end_ns"]
    last_ms = t1 - 1_000_000
    most = {"start_ns": t0, "end_ns": last_ms, "label": "non_contact"}
    assert client.post(f"/api/v1/runs/{run_id}/labels", json=most).status_code == 201
    ws = Workspace(settings)
    try:
        build_dataset(ws, BuildRequest("held", split_method="random"))
    finally:
        ws.close()
    reads = (
        f"/api/v1/runs/{run_id}/signals",
        f"/api/v1/runs/{run_id}/windows",
        "/api/v1/datasets/held/versions/1/windows?format=arrow&offset=0&limit=10",
    )
    body = {"start_ns": last_ms, "end_ns": t1, "label": "non_contact"}
    with ExitStack() as held:
        for _ in range(turns.slots):
            held.enter_context(client.portal.wrap_async_context_manager(turns.take()))
        for path in reads:
            refused = client.get(path)
            assert refused.status_code == 503, (path, refused.text)
            assert refused.headers["Retry-After"] == "1"
            assert refused.json()["detail"].startswith("the server is busy")
        assert client.post(f"/api/v1/runs/{run_id}/labels", json=body).status_code == 201
        labels = client.get(f"/api/v1/runs/{run_id}/labels").json()
        assert [label["end_ns"] for label in labels] == [last_ms, t1]
    for path in reads:
        assert client.get(path).status_code == 200, path


def server_timing(response: httpx.Response) -> dict[str, float]:
    """``Server-Timing: name;dur=<ms>, ...`` as {name: ms}."""
    figures = {}
    for entry in response.headers["Server-Timing"].split(","):
        name, duration = entry.strip().split(";")
        figures[name] = float(duration.removeprefix("dur="))
    return figures


def test_server_timing_holds_the_apps_wait_for_a_turn(busy_api):
    """A plot that waits out db_wait_s (0.3 s) for a bulk-read turn says so in Server-Timing,
    as the app's time and as its turn's; a label write that goes past waited less, and says
    how long its token check and its work took; a refusal and a page carry the app's time."""
    client, settings, run_id = busy_api
    turns = client.app.state.workspace.bulk_reads
    t0 = client.get(f"/api/v1/runs/{run_id}").json()["t_start_ns"]
    body = {"start_ns": t0, "end_ns": t0 + 1_000_000, "label": "non_contact"}
    with ExitStack() as held:
        for _ in range(turns.slots):
            held.enter_context(client.portal.wrap_async_context_manager(turns.take()))
        waited = client.get(f"/api/v1/runs/{run_id}/signals")
        written = client.post(f"/api/v1/runs/{run_id}/labels", json=body)
    assert waited.status_code == 503 and written.status_code == 201
    plot, write = server_timing(waited), server_timing(written)
    wait_ms = 1000 * settings.db_wait_s
    assert plot["app"] >= plot["turn"] >= wait_ms and "work" not in plot
    assert write["turn"] < wait_ms and write["app"] >= write["turn"] + write["work"]
    assert set(write) == {"app", "auth", "turn", "work"}
    # A request that takes no turn has the app's figure alone: nothing carried over.
    assert set(server_timing(client.get("/"))) == {"app"}
    missing = client.get("/api/v1/runs/nosuchrun")
    assert missing.status_code == 404 and set(server_timing(missing)) == {"app", "auth", "turn"}
