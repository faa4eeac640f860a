"""Automatic retraining end to end against a live server: labels in, champion out."""

from __future__ import annotations

import math
import time
from datetime import datetime, timedelta
from pathlib import Path

import httpx
import pytest
from sqlalchemy import event

from api.jobs import queue
from api.jobs.models import RetrainEvent
from api.jobs.requests import RetrainJob
from api.jobs.retrain import evaluate_trigger, history
from api.services.ingest import ingest_path
from api.services.workspace import Workspace
from ingest.simulate import simulate_run, write_log
from labeling import import_labels


def wait_for(check, what: str, timeout: float = 180.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError(f"{what}: not within {timeout:.0f} s")


def test_labels_arriving_retrain_and_promote_only_better_models(live_server, tmp_path: Path):
    base, tokens = live_server
    api = httpx.Client(
        base_url=f"{base}/api/v1",
        timeout=60,
        headers={"Authorization": f"Bearer {tokens['admin']}"},
    )
    # Off while the first labels arrive, so it never fires on a half-labelled state.
    policy = {
        "enabled": False,
        "min_new_windows": 100,
        "debounce_minutes": 0,
        "check_every_s": 0.3,
        "epochs": 3,
    }
    assert api.put("/retrain/policy", json=policy).json()["min_new_windows"] == 100
    assert api.get("/retrain/policy").json()["arch"] == "conv1d"  # the default recipe

    def add_run(seed: int) -> None:
        sim = simulate_run(15.0, seed=seed)
        path = tmp_path / f"run{seed}.bag"
        write_log(sim, path, "rosbag1")
        with path.open("rb") as f:
            job_id = api.post("/runs", files={"file": (path.name, f)}).json()["job_id"]
        job = wait_for(
            lambda: (j := api.get(f"/jobs/{job_id}").json())["state"] == "succeeded" and j,
            f"ingest job {job_id} succeeded",
        )
        run_id = job["result"]["run_ids"][0]
        for item in sim.truth:
            assert api.post(f"/runs/{run_id}/labels", json=item).status_code == 201

    add_run(1)
    add_run(2)
    assert api.get("/models/contact-3class/champion").status_code == 404
    api.put("/retrain/policy", json={"enabled": True})
    # No training request: the worker notices the labelled windows and retrains.
    champion = wait_for(
        lambda: (r := api.get("/models/contact-3class/champion")).status_code == 200 and r.json(),
        "a champion of contact-3class",
    )
    assert champion["version"] == 1
    (first,) = wait_for(
        lambda: [e for e in api.get("/retrain/history").json() if e["state"] == "succeeded"],
        "a succeeded retrain",
    )
    assert "newly labelled windows" in first["reason"] and first["new_windows"] >= 100
    assert first["result"]["promoted"] and first["result"]["dataset"] == "auto"

    add_run(3)  # more labels: a second retrain on a new dataset version
    events = wait_for(
        lambda: (
            len(
                done := [e for e in api.get("/retrain/history").json() if e["state"] == "succeeded"]
            )
            >= 2
            and done
        ),
        "a second succeeded retrain",
    )
    second = events[1]["result"]
    assert second["dataset_version"] == 2 and second["version"] == 2
    now = api.get("/models/contact-3class/champion").json()
    # The champion moved only if the new model beat it on the new test split.
    assert now["version"] == (2 if second["promoted"] else 1)
    # The gate's comparison is on the version and in the history, with the test it ran.
    comparison = second["comparison"]
    assert comparison["champion_version"] == 1 and comparison["promote"] == second["promoted"]
    assert comparison["reason"] == second["champion_reason"]
    assert f"McNemar b={comparison['new_only_correct']}" in second["champion_reason"]
    # The decision is the one the recorded counts call for, worked out here independently:
    # an exact two-sided binomial test on the disagreements, and the false-alarm veto.
    b, c = comparison["new_only_correct"], comparison["champion_only_correct"]
    tail = sum(math.comb(b + c, k) for k in range(min(b, c) + 1)) / 2 ** (b + c)
    p = min(1.0, 2 * tail) if b + c else 1.0
    assert comparison["p_value"] == pytest.approx(p)
    fewer_alarms = comparison["false_alarms"] <= comparison["champion_false_alarms"]
    assert second["promoted"] == (b > c and p < 0.05 and fewer_alarms)
    assert events[1]["comparison"] == comparison
    v2 = api.get("/models/contact-3class/versions").json()[1]
    assert v2["version"] == 2 and v2["comparison"] == comparison
    api.put("/retrain/policy", json={"enabled": False})


def test_a_failing_retrain_backs_off_and_says_so(live_server, api_settings, tmp_path: Path):
    base, tokens = live_server
    api = httpx.Client(
        base_url=f"{base}/api/v1",
        timeout=60,
        headers={"Authorization": f"Bearer {tokens['admin']}"},
    )
    # One labelled run: the policy's dataset has no test split, so every retrain fails.
    ws = Workspace(api_settings)
    sim = simulate_run(12.0, seed=1)
    write_log(sim, tmp_path / "run.bag", "rosbag1")
    (outcome,) = ingest_path(ws, tmp_path / "run.bag")
    with ws.session() as session:
        import_labels(session, outcome.run.run_id, sim.truth, "truth")
    policy = {"enabled": True, "min_new_windows": 50, "debounce_minutes": 0, "check_every_s": 0.3}
    api.put("/retrain/policy", json=policy | {"epochs": 2})

    def failed() -> list[dict]:
        return [e for e in api.get("/retrain/history").json() if e["state"] == "failed"]

    (first,) = wait_for(failed, "a failed retrain")
    assert first["error"] == (
        "auto@1 has no test windows: build it from more runs (or with the random split)"
    )
    revision = first["label_revision"]
    assert first["backoff"] == (
        f"failure 1 in a row on label revision {revision}: the next retry on it waits 60 s"
    )
    # The server checks the policy every 0.3 s, yet fires no retry before that time...
    retry_after = datetime.fromisoformat(first["retry_after"])
    assert evaluate_trigger(ws, now=retry_after - timedelta(seconds=1)) is None
    assert len(api.get("/retrain/history").json()) == 1
    # ...and once it has come, it retries; a second failure doubles the wait.
    assert evaluate_trigger(ws, now=retry_after + timedelta(seconds=1)) is not None
    second = wait_for(lambda: len(rows := failed()) == 2 and rows[1], "a second failed retrain")
    assert second["label_revision"] == revision
    assert second["backoff"] == (
        f"failure 2 in a row on label revision {revision}: the next retry on it waits 120 s"
    )
    api.put("/retrain/policy", json={"enabled": False})
    ws.close()


def test_the_policy_s_batch_size_is_the_retrain_s(api_settings, tmp_path: Path):
    """``batch_size`` is a recipe field of the policy, bounded as ``train --batch-size``, and
    the retrain job it fires trains with it."""
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from api.jobs.models import Job
    from api.jobs.requests import job_request
    from tests.conftest import make_tokens

    ws = Workspace(api_settings)
    sim = simulate_run(12.0, seed=1)
    write_log(sim, tmp_path / "run.bag", "rosbag1")
    (outcome,) = ingest_path(ws, tmp_path / "run.bag")
    with ws.session() as session:
        import_labels(session, outcome.run.run_id, sim.truth, "truth")
    admin = {"Authorization": f"Bearer {make_tokens(api_settings)['admin']}"}
    with TestClient(create_app(api_settings, run_worker=False)) as client:
        assert client.get("/api/v1/retrain/policy", headers=admin).json()["batch_size"] == 64
        policy = {"enabled": True, "min_new_windows": 50, "debounce_minutes": 0}
        small = client.put("/api/v1/retrain/policy", headers=admin, json={"batch_size": 3})
        assert small.status_code == 422 and "batch_size" in small.text
        changed = client.put(
            "/api/v1/retrain/policy", headers=admin, json=policy | {"batch_size": 16}
        )
        assert changed.status_code == 200 and changed.json()["batch_size"] == 16
    event = evaluate_trigger(ws)
    assert event is not None
    with ws.reader() as session:
        job = session.get(Job, event.job_id)
        assert job is not None and job.params["recipe"]["batch_size"] == 16
        assert job_request(job.kind, job.params).config().batch_size == 16
    ws.close()


def test_the_history_reads_a_row_s_state_and_its_backoff_together(api_settings):
    """A retrain whose job fails while the history is being read shows as it was when read:
    running, without a backoff. (On PostgreSQL each statement sees the latest commits: read
    twice, the job showed as failed without the backoff its failure sets.)"""
    ws = Workspace(api_settings)
    with ws.session() as session:
        job = queue.enqueue(session, RetrainJob("auto", 1))
        session.add(RetrainEvent(reason="test", new_windows=60, label_revision=1, job_id=job.id))
    with ws.session() as session:
        claim = queue.claim_next(session, "a worker", lease_s=60)
    assert claim is not None and claim.job_id == job.id
    failed: list[str] = []

    def fail_after_the_first_read_of_jobs(conn, cursor, statement, *_) -> None:
        if failed or " jobs" not in statement:
            return
        failed.append(statement)
        with ws.session() as other:  # another connection: committed before history goes on
            assert queue.finish(other, claim.job_id, claim.token, error="out of memory")

    event.listen(ws.engine, "after_cursor_execute", fail_after_the_first_read_of_jobs)
    try:
        with ws.reader() as session:
            (row,) = history(session)
    finally:
        event.remove(ws.engine, "after_cursor_execute", fail_after_the_first_read_of_jobs)
    assert failed, "history never read the jobs table"
    assert (row["state"], row["backoff"]) == ("running", None)
    with ws.reader() as session:
        (row,) = history(session)
    assert (row["state"], row["error"]) == ("failed", "out of memory")
    assert row["backoff"] == (
        "failure 1 in a row on label revision 1: the next retry on it waits 60 s"
    )
    ws.close()
