"""`contactlab serve --workers 2`: two API processes and the job worker in a third, on one
data dir; every acknowledged label is read back, and SIGTERM stops all of them."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import httpx

from ingest.simulate import simulate_run, write_log
from tests.conftest import SERVER_START_S, free_port, make_tokens

CLIENTS = 8
POSTS = 15


def children(pid: int) -> dict[int, str]:
    """The live child processes of ``pid``: their command lines (Linux /proc)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        fields = stat.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, ...
        if int(fields[1]) == pid and fields[0] != "Z":
            found[int(entry.name)] = cmdline
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_two_api_processes_keep_every_label_and_stop_on_sigterm(api_settings, tmp_path: Path):
    tokens = make_tokens(api_settings)
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    port = free_port()
    base = f"http://127.0.0.1:{port}/api/v1"
    env = dict(os.environ)
    if api_settings.database_url:
        env["CONTACTLAB_DATABASE_URL"] = api_settings.database_url
    command = [sys.executable, "-m", "api", "serve", "--data-dir", str(api_settings.data_dir)]
    log = tmp_path / "serve.log"
    proc = subprocess.Popen(
        [*command, "--port", str(port), "--workers", "2"],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=log.open("w"),
    )
    spawned: dict[int, str] = {}
    try:
        deadline = time.monotonic() + SERVER_START_S
        while True:
            try:
                httpx.get(f"{base}/health")
                break
            except httpx.TransportError:
                assert proc.poll() is None, log.read_text()
                assert time.monotonic() < deadline, "server did not start"
                time.sleep(0.1)
        spawned = children(proc.pid)
        api_processes = [p for p, cmd in spawned.items() if "multiprocessing.spawn" in cmd]
        workers = [p for p, cmd in spawned.items() if " -m api worker " in cmd]
        assert len(api_processes) == 2, spawned
        assert len(workers) == 1, spawned

        # The job worker is the third process: an upload is ingested by it.
        path = tmp_path / "run.bag"
        write_log(simulate_run(4.0, seed=1), path, "rosbag1")
        with path.open("rb") as f:
            files = {"file": (path.name, f)}
            job_id = httpx.post(f"{base}/runs", headers=headers, files=files, timeout=60).json()[
                "job_id"
            ]
        deadline = time.monotonic() + 120
        while (job := httpx.get(f"{base}/jobs/{job_id}", headers=headers).json())["state"] in (
            "queued",
            "running",
        ):
            assert time.monotonic() < deadline, job
            time.sleep(0.1)
        assert job["state"] == "succeeded", job
        (run_id,) = job["result"]["run_ids"]
        t0 = httpx.get(f"{base}/runs/{run_id}", headers=headers).json()["t_start_ns"]

        acknowledged: list[str] = []
        refused: list[int] = []
        lock = threading.Lock()

        def client(k: int) -> None:
            with httpx.Client(headers=headers, timeout=60) as http:
                for i in range(POSTS):
                    start = t0 + (k * POSTS + i) * 2_000_000
                    body = {"start_ns": start, "end_ns": start + 1_000_000, "label": "non_contact"}
                    response = http.post(f"{base}/runs/{run_id}/labels", json=body)
                    with lock:
                        if response.status_code == 201:
                            acknowledged.append(response.json()["label_id"])
                        else:
                            refused.append(response.status_code)

        threads = [threading.Thread(target=client, args=(k,)) for k in range(CLIENTS)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # A busy database may refuse with 503 (never acknowledged); nothing else fails.
        assert set(refused) <= {503}, refused
        assert len(acknowledged) + len(refused) == CLIENTS * POSTS
        assert acknowledged
        stored = httpx.get(f"{base}/runs/{run_id}/labels", headers=headers).json()
        assert {lab["label_id"] for lab in stored} == set(acknowledged)
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            raise
    assert proc.returncode is not None
    deadline = time.monotonic() + 30  # a reparented child the kernel has yet to reap
    while any(alive(p) for p in spawned) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in spawned if alive(p)], spawned
