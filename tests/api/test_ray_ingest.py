"""Bulk ingest of many logs as Ray tasks (CONTACTLAB_RAY_ADDRESS set)."""

from __future__ import annotations

import json
import os

from ingest.simulate import simulate_run, write_log


def test_bulk_ingest_runs_on_ray(ray_cluster, tmp_path, cli, monkeypatch):
    paths = []
    for seed in range(3):
        path = tmp_path / f"log{seed}.bag"
        write_log(simulate_run(6.0, seed=seed), path, "rosbag1")
        paths.append(str(path))
    monkeypatch.setenv("CONTACTLAB_RAY_ADDRESS", ray_cluster)
    result = cli("ingest", *paths, "--json")
    assert result.exit_code == 0, result.stderr
    ingested = [json.loads(line) for line in result.stdout.splitlines()]
    assert sorted(r["source"] for r in ingested) == sorted(paths)
    assert all(r["worker_pid"] != os.getpid() for r in ingested)  # decoded in Ray workers
    monkeypatch.delenv("CONTACTLAB_RAY_ADDRESS")
    listed = {r["run_id"]: r["windows"] for r in cli.json("runs")}
    assert listed == {r["run_id"]: r["windows"] for r in ingested}  # all committed, none twice
