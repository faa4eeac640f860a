"""Killing the server mid-job leaves no partial run or version; once its lease lapses, the
restarted server fails the job."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
from deltalake import DeltaTable

from ingest.simulate import simulate_run, write_log
from tests.conftest import SERVER_START_S, free_port, make_tokens

# A job's every step here takes seconds; a loaded machine may need minutes.
JOB_S = 300.0


def start_server(settings, port: int) -> subprocess.Popen:
    """``contactlab serve`` in a process of its own, once it answers; one that exits or does
    not answer in time fails the test with the end of its stderr (kept beside the data dir,
    every start of the test appending to it)."""
    stderr = settings.data_dir.with_name("server.stderr")
    # Short leases: the killed server's job lapses in seconds rather than a minute.
    env = dict(os.environ, CONTACTLAB_JOB_LEASE_S="2", CONTACTLAB_JOB_HEARTBEAT_S="0.5")
    if settings.database_url:
        env["CONTACTLAB_DATABASE_URL"] = settings.database_url
    command = ["serve", "--data-dir", str(settings.data_dir), "--port", str(port)]
    with stderr.open("ab") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", "api", *command], env=env, stdout=subprocess.DEVNULL, stderr=err
        )
    deadline = time.monotonic() + SERVER_START_S
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health").status_code == 200:
                return proc
        except httpx.TransportError:
            pass
        time.sleep(0.05)
    proc.kill()
    said = stderr.read_text(errors="replace")[-3000:]
    raise AssertionError(f"the server (exit {proc.wait()}) did not answer in time:\n{said}")


def poll(read: Callable[[], Any], until: Callable[[Any], bool], what: str) -> Any:
    """``read()`` again and again until ``until`` holds of it; JOB_S at most."""
    deadline = time.monotonic() + JOB_S
    while not until(value := read()):
        if time.monotonic() > deadline:
            raise AssertionError(f"{what}: not within {JOB_S:.0f} s; last seen {value}")
        time.sleep(0.05)
    return value


def test_kill_during_ingest_then_restart(api_settings, tmp_path: Path):
    log = tmp_path / "long"
    write_log(simulate_run(90.0, seed=12), log, "rosbag2")  # ~90,000 messages: about a second
    archive = tmp_path / "long.tar"
    subprocess.run(["tar", "-cf", str(archive), "-C", str(tmp_path), "long"], check=True)
    token = make_tokens(api_settings)["admin"]
    headers = {"Authorization": f"Bearer {token}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"

    def job(job_id: str) -> dict:
        return httpx.get(f"{base}/jobs/{job_id}", headers=headers).json()

    server = start_server(api_settings, port)
    try:
        with archive.open("rb") as f:
            job_id = httpx.post(
                f"{base}/runs", headers=headers, files={"file": ("long.tar", f)}, timeout=60
            ).json()["job_id"]
        started = poll(lambda: job(job_id), lambda j: j["state"] != "queued", "the ingest started")
        server.send_signal(signal.SIGKILL)  # mid-ingest: the worker is decoding
        server.wait()
    finally:
        server.kill()
    # Killed a second of decoding before its one commit: the ingest committed nothing, so the
    # windows table (created by the first commit) does not exist.
    assert started["state"] == "running", started
    windows = api_settings.layout.windows_table
    assert not (windows / "_delta_log").exists(), list((windows / "_delta_log").iterdir())
    (api_settings.layout.logs_dir / ".incoming-leftover").write_bytes(b"half an upload")

    server = start_server(api_settings, port)
    try:
        # Its lease lapses, and the new server's worker fails it with the reason.
        lapsed = poll(lambda: job(job_id), lambda j: j["state"] != "running", "the lease lapsed")
        assert lapsed["state"] == "failed" and "stopped renewing its lease" in lapsed["error"]
        assert httpx.get(f"{base}/runs", headers=headers).json() == []
        assert not (api_settings.layout.logs_dir / ".incoming-leftover").exists()
        with archive.open("rb") as f:  # the same upload again: a new job, which now succeeds
            retry = httpx.post(
                f"{base}/runs", headers=headers, files={"file": ("long.tar", f)}, timeout=60
            ).json()["job_id"]
        assert retry != job_id
        done = poll(
            lambda: job(retry),
            lambda j: j["state"] not in ("queued", "running"),
            f"the retried ingest {retry} finished",
        )
        assert done["state"] == "succeeded", done
        (run,) = httpx.get(f"{base}/runs", headers=headers).json()
        assert run["windows"] > 0
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
    # The killed writer's data files were removed, not committed: the table holds the retry's
    # windows once, and no file that its log does not name.
    table = DeltaTable(str(windows))
    assert table.to_pyarrow_dataset().count_rows() == run["windows"]
    named = {os.path.normpath(uri.removeprefix("file://")) for uri in table.file_uris()}
    data = [p for p in windows.rglob("*.parquet") if "_delta_log" not in p.parts]
    assert {os.path.normpath(p.absolute()) for p in data} == named
