"""Killing the server mid-job leaves no partial run or version; once its lease lapses, the
restarted server fails the job."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx
from deltalake import DeltaTable

from ingest.simulate import simulate_run, write_log
from tests.conftest import free_port, make_tokens


def start_server(settings, port: int) -> subprocess.Popen:
    # Short leases: the killed server's job lapses in seconds rather than a minute.
    env = dict(os.environ, CONTACTLAB_JOB_LEASE_S="2", CONTACTLAB_JOB_HEARTBEAT_S="0.5")
    if settings.database_url:
        env["CONTACTLAB_DATABASE_URL"] = settings.database_url
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "api",
            "serve",
            "--data-dir",
            str(settings.data_dir),
            "--port",
            str(port),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health").status_code == 200:
                return proc
        except httpx.TransportError:
            time.sleep(0.05)
    proc.kill()
    raise AssertionError("server did not start")


def test_kill_during_ingest_then_restart(api_settings, tmp_path: Path):
    log = tmp_path / "long"
    write_log(simulate_run(90.0, seed=12), log, "rosbag2")  # ~90,000 messages: about a second
    archive = tmp_path / "long.tar"
    subprocess.run(["tar", "-cf", str(archive), "-C", str(tmp_path), "long"], check=True)
    token = make_tokens(api_settings)["admin"]
    headers = {"Authorization": f"Bearer {token}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    server = start_server(api_settings, port)
    try:
        with archive.open("rb") as f:
            job_id = httpx.post(
                f"{base}/runs", headers=headers, files={"file": ("long.tar", f)}, timeout=60
            ).json()["job_id"]
        while httpx.get(f"{base}/jobs/{job_id}", headers=headers).json()["state"] == "queued":
            time.sleep(0.005)
        server.send_signal(signal.SIGKILL)  # mid-ingest: the worker is decoding
        server.wait()
    finally:
        server.kill()
    windows = api_settings.layout.windows_table
    assert not (windows / "_delta_log").exists() or DeltaTable(str(windows)).version() is None
    (api_settings.layout.logs_dir / ".incoming-leftover").write_bytes(b"half an upload")

    server = start_server(api_settings, port)
    try:
        # Its lease lapses, and the new server's worker fails it with the reason.
        while (job := httpx.get(f"{base}/jobs/{job_id}", headers=headers).json())["state"] == (
            "running"
        ):
            time.sleep(0.05)
        assert job["state"] == "failed" and "stopped renewing its lease" in job["error"]
        assert httpx.get(f"{base}/runs", headers=headers).json() == []
        assert not (api_settings.layout.logs_dir / ".incoming-leftover").exists()
        with archive.open("rb") as f:  # the same upload again: a new job, which now succeeds
            retry = httpx.post(
                f"{base}/runs", headers=headers, files={"file": ("long.tar", f)}, timeout=60
            ).json()["job_id"]
        assert retry != job_id
        while (state := httpx.get(f"{base}/jobs/{retry}", headers=headers).json())["state"] in (
            "queued",
            "running",
        ):
            time.sleep(0.05)
        assert state["state"] == "succeeded"
        (run,) = httpx.get(f"{base}/runs", headers=headers).json()
        assert run["windows"] > 0
    finally:
        server.send_signal(signal.SIGTERM)
        server.wait(timeout=30)
