"""`contactlab serve --no-worker` with two separate `contactlab worker` processes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import httpx

from ingest.simulate import simulate_run, write_log
from tests.conftest import free_port, make_tokens


def spawn(settings, *args: str, log: Path | None = None) -> subprocess.Popen:
    env = dict(os.environ)
    if settings.database_url:
        env["CONTACTLAB_DATABASE_URL"] = settings.database_url
    return subprocess.Popen(
        [sys.executable, "-m", "api", *args, "--data-dir", str(settings.data_dir)],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("w") if log else subprocess.DEVNULL,
    )


def test_separate_workers_share_the_jobs_and_never_run_one_twice(api_settings, tmp_path: Path):
    headers = {"Authorization": f"Bearer {make_tokens(api_settings)['labeler']}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    procs = [spawn(api_settings, "serve", "--port", str(port), "--no-worker")]
    try:
        for _ in range(600):
            try:
                httpx.get(f"{base}/health")
                break
            except httpx.TransportError:
                time.sleep(0.05)
        job_ids = []
        for seed in range(4):
            path = tmp_path / f"run{seed}.bag"
            write_log(simulate_run(8.0, seed=seed), path, "rosbag1")
            with path.open("rb") as f:
                job_ids.append(
                    httpx.post(
                        f"{base}/runs", headers=headers, files={"file": (path.name, f)}, timeout=60
                    ).json()["job_id"]
                )
        time.sleep(1.0)  # no worker yet: the jobs wait
        assert {
            httpx.get(f"{base}/jobs/{j}", headers=headers).json()["state"] for j in job_ids
        } == {"queued"}
        logs = [tmp_path / "worker-a.log", tmp_path / "worker-b.log"]
        procs += [spawn(api_settings, "worker", log=log) for log in logs]
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            states = [
                httpx.get(f"{base}/jobs/{j}", headers=headers).json()["state"] for j in job_ids
            ]
            if all(s in ("succeeded", "failed") for s in states):
                break
            time.sleep(0.1)
        assert states == ["succeeded"] * 4
        assert len(httpx.get(f"{base}/runs", headers=headers).json()) == 4
    finally:
        for proc in procs:
            proc.send_signal(signal.SIGTERM)
        for proc in procs:
            proc.wait(timeout=30)

    from api.jobs.models import Job
    from api.services.workspace import Workspace

    ws = Workspace(api_settings)
    with ws.reader() as session:
        claimed = {job.id: job.worker for job in session.query(Job).all()}
    ws.close()
    assert all(claimed[j] and claimed[j].startswith("worker-") for j in job_ids)
    # Each worker logs every job it claims: across both logs, every job appears exactly once.
    claims = [
        line.split(" claimed job ")[1].split()[0]
        for log in logs
        for line in log.read_text().splitlines()
        if " claimed job " in line
    ]
    assert sorted(claims) == sorted(job_ids)
