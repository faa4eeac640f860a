"""20 clients posting, editing and deleting labels at once against a live server."""

from __future__ import annotations

import threading
import time
from pathlib import Path

import httpx

from ingest.simulate import simulate_run, write_log

CLIENTS = 20
OPS = 12  # intervals per client
INGEST_S = 300.0  # a 30 s log ingests in seconds; a loaded machine may take minutes
RETRY_S = 120.0  # how long a client keeps coming back after deliberate 503s


def send(client: httpx.Client, method: str, url: str, **kwargs) -> httpx.Response:
    """As a well-behaved client does: a 503 is the server saying "the database is busy, nothing
    was written, come back after Retry-After"; so it comes back. The read-back at the end shows
    that a refused write really left nothing behind (a duplicate would be an extra label)."""
    deadline = time.monotonic() + RETRY_S
    while (response := client.request(method, url, **kwargs)).status_code == 503:
        assert "retry-after" in response.headers, response.text  # deliberate, and says so
        assert time.monotonic() < deadline, f"{method} {url} still refused after {RETRY_S} s"
        time.sleep(min(float(response.headers["retry-after"]), 1.0))
    return response


def test_concurrent_label_writes_are_all_kept_and_consistent(live_server, tmp_path: Path):
    base, tokens = live_server
    headers = {"Authorization": f"Bearer {tokens['labeler']}"}
    path = tmp_path / "run.bag"
    write_log(simulate_run(30.0, seed=8), path, "rosbag1")
    with httpx.Client(base_url=f"{base}/api/v1", headers=headers, timeout=60) as client:
        with path.open("rb") as f:
            job_id = client.post("/runs", files={"file": ("run.bag", f)}).json()["job_id"]
        deadline = time.monotonic() + INGEST_S
        while (job := client.get(f"/jobs/{job_id}").json())["state"] not in ("succeeded", "failed"):
            assert time.monotonic() < deadline, f"ingest job {job_id} not done in {INGEST_S:.0f} s"
            time.sleep(0.05)
        assert job["state"] == "succeeded", job
        (run_id,) = job["result"]["run_ids"]
        t0 = client.get(f"/runs/{run_id}").json()["t_start_ns"]

    statuses: list[int] = []
    expected: dict[str, tuple[int, int, str]] = {}  # label_id -> what the server acknowledged
    lock = threading.Lock()

    def work(k: int) -> None:
        span = 10**9  # each client owns one second of the run, split into OPS intervals
        with httpx.Client(base_url=f"{base}/api/v1", headers=headers, timeout=60) as client:
            for i in range(OPS):
                start = t0 + k * span + i * span // OPS
                end = start + span // OPS
                created = send(
                    client,
                    "POST",
                    f"/runs/{run_id}/labels",
                    json={"start_ns": start, "end_ns": end, "label": "non_contact"},
                )
                with lock:
                    statuses.append(created.status_code)
                if created.status_code != 201:
                    continue
                label_id = created.json()["label_id"]
                final: tuple[int, int, str] | None = (start, end, "non_contact")
                if i % 3 == 1:
                    edited = send(
                        client,
                        "PATCH",
                        f"/runs/{run_id}/labels/{label_id}",
                        json={"label": "intentional_link6"},
                    )
                    with lock:
                        statuses.append(edited.status_code)
                    if edited.status_code == 200:
                        final = (start, end, "intentional_link6")
                elif i % 3 == 2:
                    deleted = send(client, "DELETE", f"/runs/{run_id}/labels/{label_id}")
                    with lock:
                        statuses.append(deleted.status_code)
                    if deleted.status_code == 204:
                        final = None
                with lock:
                    if final is not None:
                        expected[label_id] = final

    threads = [threading.Thread(target=work, args=(k,)) for k in range(CLIENTS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()

    assert not [s for s in statuses if s >= 500]
    assert statuses.count(201) == CLIENTS * OPS  # disjoint intervals: none may be refused
    with httpx.Client(base_url=f"{base}/api/v1", headers=headers, timeout=60) as client:
        labels = client.get(f"/runs/{run_id}/labels").json()
        assert {
            lab["label_id"]: (lab["start_ns"], lab["end_ns"], lab["label"]) for lab in labels
        } == expected
        revisions = []
        for label_id in list(expected)[:40]:
            history = client.get(f"/runs/{run_id}/labels/{label_id}/history").json()
            assert history[0]["action"] == "create"
            assert "delete" not in [h["action"] for h in history]
            revisions += [h["revision"] for h in history]
    assert len(revisions) == len(set(revisions))  # every write got its own revision number
