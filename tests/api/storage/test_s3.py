"""Raw logs and Delta tables on S3: a real S3-protocol server (moto's) on 127.0.0.1."""

from __future__ import annotations

import subprocess
import sys
import time

import boto3
import httpx
import numpy as np
import pyarrow as pa
import pytest

from ingest.simulate import simulate_run, write_log
from tests.conftest import free_port

BUCKET = "lab"


@pytest.fixture
def s3_server(monkeypatch):
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    endpoint = f"http://127.0.0.1:{port}"
    for _ in range(200):
        try:
            httpx.get(endpoint)
            break
        except httpx.TransportError:
            time.sleep(0.05)
    for key, value in {
        "AWS_ENDPOINT_URL": endpoint,
        "AWS_ACCESS_KEY_ID": "contactlab",
        "AWS_SECRET_ACCESS_KEY": "contactlab-secret",
        "AWS_REGION": "us-east-1",
    }.items():
        monkeypatch.setenv(key, value)
    client = boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1")
    client.create_bucket(Bucket=BUCKET)
    yield client
    proc.terminate()
    proc.wait()


def test_logs_tables_build_and_download_on_s3(s3_server, data_dir, tmp_path):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from api.services.settings import Settings
    from tests.conftest import Api, make_tokens

    settings = Settings(data_dir=data_dir, storage_url=f"s3://{BUCKET}/contactlab")
    with TestClient(create_app(settings)) as client:
        api = Api(client, make_tokens(settings), settings)
        for seed in (1, 2, 3):
            sim = simulate_run(10.0, seed=seed)
            path = tmp_path / f"run{seed}.bag"
            write_log(sim, path, "rosbag1")
            with path.open("rb") as f:
                response = api("POST", "/runs", role="labeler", files={"file": (path.name, f)})
            job = api.wait(response.json()["job_id"])
            assert job["state"] == "succeeded", job
            run_id = job["result"]["run_ids"][0]
            for item in sim.truth:
                assert (
                    api("POST", f"/runs/{run_id}/labels", role="labeler", json=item).status_code
                    == 201
                )
        # The plot reads the run's signal pyramid from S3 too: every sample, on the 5 ms grid.
        run = api("GET", f"/runs/{run_id}", role="viewer").json()
        signals = api("GET", f"/runs/{run_id}/signals", role="viewer").json()
        stamps = np.array(signals["t_ns"])
        assert not signals["downsampled"] and len(stamps) > 1900  # about 10 s at 200 Hz
        assert run["t_start_ns"] <= stamps[0] and stamps[-1] <= run["t_end_ns"]
        assert (np.diff(stamps) == signals["period_ns"]).all()
        build = api("POST", "/datasets/s3set/versions", json={})
        assert api.wait(build.json()["job_id"])["state"] == "succeeded"
        manifest = api("GET", "/datasets/s3set/versions/1", role="viewer").json()
        assert [d["name"] for d in api("GET", "/datasets", role="viewer").json()] == ["s3set"]
        body = api("GET", "/datasets/s3set/versions/1/windows?format=arrow", role="viewer").content
        table = pa.ipc.open_stream(body).read_all()
        assert table.num_rows == manifest["windows"] > 0

    keys = [o["Key"] for o in s3_server.list_objects_v2(Bucket=BUCKET)["Contents"]]
    assert sum(k.startswith("contactlab/logs/") and k.endswith(".bag") for k in keys) == 3
    assert any(k.startswith("contactlab/tables/windows/_delta_log/") for k in keys)
    assert any(k.startswith("contactlab/tables/datasets/s3set/_delta_log/") for k in keys)
    assert not list((data_dir / "tables").rglob("*.parquet"))  # nothing of the tables stays local
