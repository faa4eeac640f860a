"""Bulk ingest of many logs as Ray tasks (CONTACTLAB_RAY_ADDRESS set)."""

from __future__ import annotations

import json
import os

from ingest.simulate import simulate_run, write_log
from tests.api.storage.test_s3 import s3_server  # noqa: F401  (the moto server fixture)
from tests.conftest import Cli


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


def test_twenty_logs_on_ray_with_the_tables_on_s3(ray_cluster, s3_server, tmp_path, monkeypatch):  # noqa: F811
    """Twenty Ray tasks commit to one S3 table at once, with no lock: every run lands."""
    from tests.api.storage.test_s3 import BUCKET

    paths = []
    for seed in range(20):
        path = tmp_path / f"log{seed}.bag"
        write_log(simulate_run(3.0, seed=100 + seed), path, "rosbag1")
        paths.append(str(path))
    monkeypatch.setenv("CONTACTLAB_STORAGE_URL", f"s3://{BUCKET}/many")
    monkeypatch.setenv("CONTACTLAB_RAY_ADDRESS", ray_cluster)
    cli = Cli(tmp_path / "data")
    ingested = cli.json("ingest", *paths)
    assert sorted(r["source"] for r in ingested) == sorted(paths)
    monkeypatch.delenv("CONTACTLAB_RAY_ADDRESS")
    listed = {r["run_id"]: r["windows"] for r in cli.json("runs")}
    assert listed == {r["run_id"]: r["windows"] for r in ingested}
    for run_id, windows in listed.items():  # every window is in the table on S3
        (row,) = cli.json("windows", run_id, "--out", str(tmp_path / f"{run_id}.parquet"))
        assert row["windows"] == windows > 0
    assert not any((tmp_path / "data" / "tables").rglob("*"))
