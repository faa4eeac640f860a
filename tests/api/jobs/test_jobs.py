"""Trainings run in a child process of the worker: killing it fails only the job, cancelling
stops it, and neither leaves a model registered. Against a live server, with real training."""

from __future__ import annotations

import time
from datetime import timedelta
from pathlib import Path

import httpx
import psutil
import pytest

from api.jobs import cancellation, queue
from api.jobs.models import Job
from api.services.datasets import build_dataset
from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.workspace import Workspace
from dataset.versions import BuildRequest
from ingest.simulate import simulate_run, write_log
from labeling import import_labels

pytest.importorskip("torch")


def wait_for(check, timeout: float = 180.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.1)
    raise AssertionError("timed out")


def labelled_dataset(settings: Settings, tmp_path: Path, name: str = "three") -> None:
    """Three short labelled runs: two to train on, one to test on."""
    ws = Workspace(settings)
    ids = []
    for seed in (1, 2, 3):
        sim = simulate_run(12.0, seed=seed)
        path = tmp_path / f"run{seed}.bag"
        write_log(sim, path, "rosbag1")
        (outcome,) = ingest_path(ws, path)
        with ws.session() as session:
            import_labels(session, outcome.run.run_id, sim.truth, "truth")
        ids.append(outcome.run.run_id)
    build_dataset(ws, BuildRequest(name, tuple(ids)))
    ws.close()


def training_process() -> psutil.Process:
    """The worker's training child: a spawned process of this one (the server runs here)."""

    def find() -> psutil.Process | None:
        for child in psutil.Process().children(recursive=True):
            try:
                if any("spawn_main" in part for part in child.cmdline()):
                    return child
            except psutil.Error:  # exited while we looked
                continue
        return None

    return wait_for(find)


def client(base: str, token: str) -> httpx.Client:
    return httpx.Client(
        base_url=f"{base}/api/v1", timeout=60, headers={"Authorization": f"Bearer {token}"}
    )


def finished(api: httpx.Client, job_id: str) -> dict:
    return wait_for(
        lambda: (j := api.get(f"/jobs/{job_id}").json())["state"] in ("succeeded", "failed") and j
    )


def test_a_killed_training_process_fails_its_job_and_the_service_goes_on(
    live_server, api_settings, tmp_path
):
    base, tokens = live_server
    labelled_dataset(api_settings, tmp_path)
    api = client(base, tokens["admin"])
    doomed = api.post("/training-jobs", json={"dataset": "three", "epochs": 3}).json()["job_id"]
    child = training_process()
    child.kill()  # what the kernel's OOM killer does
    job = finished(api, doomed)
    assert job["state"] == "failed"
    assert job["error"] == "training process killed by signal 9 (SIGKILL) — out of memory?"
    assert api.get("/health").status_code == 200
    assert api.get("/models/contact-3class/versions").status_code == 404  # nothing registered

    # The worker takes the next job and trains it to the end.
    body = {"dataset": "three", "epochs": 2, "seed": 1}
    after = finished(api, api.post("/training-jobs", json=body).json()["job_id"])
    assert after["state"] == "succeeded", after["error"]
    (version,) = api.get("/models/contact-3class/versions").json()
    assert version["version"] == 1 and version["champion"]
    assert version["comparison"] is None  # the first version has nothing to be compared with


def test_cancel_a_queued_job_and_a_running_training(live_server, api_settings, tmp_path):
    base, tokens = live_server
    labelled_dataset(api_settings, tmp_path)
    admin = client(base, tokens["admin"])
    # min_epochs keeps it training for at least ten epochs: long enough to be cancelled.
    running = admin.post("/training-jobs", json={"dataset": "three", "epochs": 500})
    queued = admin.post("/training-jobs", json={"dataset": "three", "epochs": 2, "seed": 1})
    running_id, queued_id = running.json()["job_id"], queued.json()["job_id"]
    child = training_process()
    assert admin.get(f"/jobs/{running_id}").json()["state"] == "running"

    assert client(base, tokens["viewer"]).post(f"/jobs/{queued_id}/cancel").status_code == 403
    job = admin.post(f"/jobs/{queued_id}/cancel").json()
    assert (job["state"], job["error"]) == ("failed", "cancelled by admin-user")

    job = admin.post(f"/jobs/{running_id}/cancel").json()
    assert (job["state"], job["error"]) == ("running", "cancelled by admin-user")  # requested
    job = finished(admin, running_id)
    assert (job["state"], job["error"]) == ("failed", "cancelled by admin-user")
    child.wait(timeout=30)  # the training process is gone, not left to finish in the background
    assert admin.get("/models/contact-3class/versions").status_code == 404
    assert admin.get("/health").status_code == 200

    again = admin.post(f"/jobs/{running_id}/cancel")
    assert again.status_code == 409
    assert again.json()["detail"] == f"job {running_id} has already failed"
    missing = admin.post("/jobs/0123/cancel")
    assert missing.status_code == 404 and missing.json()["detail"] == "no job 0123"
    listed = admin.get("/jobs", params={"state": "failed", "kind": "train"}).json()
    assert {j["id"] for j in listed} == {running_id, queued_id}
    assert admin.get("/jobs", params={"state": "succeeded"}).json() == []


def test_cli_lists_and_cancels_jobs(cli, data_dir):
    ws = Workspace(Settings(data_dir=data_dir))
    with ws.session() as session:
        queued = queue.submit(session, "train", "train:a", {"dataset": "x"}).id
        ingest = queue.submit(session, "ingest", "ingest:b", {"path": "x.bag"}).id
    with ws.session() as session:
        claim = queue.claim_next(session, "test-worker", 60)  # the oldest, the training...
    with ws.session() as session:
        queue.finish(session, queued, claim.token, error="boom")  # ...is over
        queue.claim_next(session, "test-worker", 60)  # and the ingest is now running
    ws.close()

    running = cli("jobs", "cancel", ingest)
    assert running.exit_code == 2
    assert "a running ingest job cannot be stopped" in running.stderr
    done = cli("jobs", "cancel", queued)
    assert done.exit_code == 2 and f"job {queued} has already failed" in done.stderr
    missing = cli("jobs", "cancel", "nope")
    assert missing.exit_code == 2 and "no job nope" in missing.stderr

    (row,) = cli.json("jobs", "list", "--state", "running")
    assert (row["id"], row["kind"]) == (ingest, "ingest")
    assert [r["id"] for r in cli.json("jobs", "list", "--kind", "train")] == [queued]
    bad = cli("jobs", "list", "--state", "cancelled")
    assert bad.exit_code == 2 and "'cancelled' is not one of" in bad.stderr


def test_cli_cancels_a_queued_job(cli, data_dir):
    ws = Workspace(Settings(data_dir=data_dir))
    with ws.session() as session:
        job_id = queue.submit(session, "train", "train:a", {"dataset": "x"}).id
    ws.close()
    (row,) = cli.json("jobs", "cancel", job_id)
    assert (row["state"], row["error"]) == ("failed", "cancelled by the command line")


def test_lapsed_leases_fail_running_jobs_and_keep_a_cancel_reason(data_dir):
    ws = Workspace(Settings(data_dir=data_dir))
    with ws.session() as session:
        cancelled = queue.submit(session, "train", "train:a", {"dataset": "x"})
        queue.submit(session, "retrain", "retrain:1", {"dataset": "auto"})
    claims = []
    for _ in range(2):
        with ws.session() as session:
            claims.append(queue.claim_next(session, "dead-worker", 60))
    with ws.session() as session:
        job = cancellation.cancel(session, session.get(Job, cancelled.id), "admin-user")
        assert (job.state, job.error) == ("running", "cancelled by admin-user")
        assert queue.expire_lapsed(session) == []  # both leases still run for a minute
    with ws.reader() as session:
        expires = max(j.lease_expires_at for j in queue.list_jobs(session))
    with ws.session() as session:
        lapsed = queue.expire_lapsed(session, now=expires + timedelta(seconds=1))
    assert sorted(lapsed) == sorted(c.job_id for c in claims)
    with ws.reader() as session:
        errors = {j.kind: (j.state, j.error) for j in queue.list_jobs(session)}
    assert errors["train"] == ("failed", "cancelled by admin-user")
    assert errors["retrain"][0] == "failed"
    assert "dead-worker stopped renewing its lease" in errors["retrain"][1]
    ws.close()
