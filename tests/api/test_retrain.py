"""Automatic retraining end to end against a live server: labels in, champion out."""

from __future__ import annotations

import time
from pathlib import Path

import httpx

from ingest.simulate import simulate_run, write_log


def wait_for(check, timeout: float = 180.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = check()
        if value:
            return value
        time.sleep(0.25)
    raise AssertionError("timed out")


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
            lambda: (j := api.get(f"/jobs/{job_id}").json())["state"] == "succeeded" and j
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
        lambda: (r := api.get("/models/contact-3class/champion")).status_code == 200 and r.json()
    )
    assert champion["version"] == 1
    (first,) = wait_for(
        lambda: [e for e in api.get("/retrain/history").json() if e["state"] == "succeeded"]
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
        )
    )
    second = events[1]["result"]
    assert second["dataset_version"] == 2 and second["version"] == 2
    now = api.get("/models/contact-3class/champion").json()
    # The champion moved only if the new model beat it on the new test split.
    assert now["version"] == (2 if second["promoted"] else 1)
    assert "vs champion v1" in second["champion_reason"]
    api.put("/retrain/policy", json={"enabled": False})
