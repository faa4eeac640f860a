"""docker/compose.yaml's deployment, service for service, without containers, on loopback:
PostgreSQL, moto's S3 (for MinIO), an MLflow server, the API and two workers, each process with
a data dir of its own. A log goes from upload to a champion model and its artifact; a worker
SIGKILLed mid-training has its job failed, with the reason, once its lease lapses."""

from __future__ import annotations

import io
import os
import re
import signal
import subprocess
import sys
import time
import uuid

import httpx
import pytest

from api.jobs.models import Job
from api.services.settings import Settings
from api.services.workspace import Workspace
from ingest.simulate import simulate_run, write_log
from tests.api.deployment.test_mlflow_server import database, drop, mlflow_server, wait_up
from tests.api.jobs.test_jobs import wait_for
from tests.api.storage.test_s3 import BUCKET, s3_server  # noqa: F401  (the moto server fixture)
from tests.conftest import free_port, make_tokens

torch = pytest.importorskip("torch")
LEASE = {"CONTACTLAB_JOB_LEASE_S": "3", "CONTACTLAB_JOB_HEARTBEAT_S": "1"}
# The variables compose.yaml gives api and worker (besides the data dir and AWS_*).
SERVICE_ENV = {"CONTACTLAB_DATABASE_URL", "CONTACTLAB_STORAGE_URL", "CONTACTLAB_MLFLOW_URI"}


def test_upload_to_champion_across_processes_and_a_killed_worker(
    s3_server,  # noqa: F811
    postgres_url,
    tmp_path,
):
    s3_server.create_bucket(Bucket="mlflow")
    names = [f"cl_deploy_{uuid.uuid4().hex[:8]}", f"cl_deploy_mlflow_{uuid.uuid4().hex[:8]}"]
    db, mlflow_db = (database(postgres_url, name) for name in names)
    mlflow_port = free_port()
    procs: list[subprocess.Popen] = []
    try:
        procs.append(mlflow_server(mlflow_db, mlflow_port, (tmp_path / "mlflow.log").open("w")))
        wait_up(f"http://127.0.0.1:{mlflow_port}/health", procs[0], "mlflow server")
        service_env = {
            "CONTACTLAB_DATABASE_URL": db,
            "CONTACTLAB_STORAGE_URL": f"s3://{BUCKET}/data",
            "CONTACTLAB_MLFLOW_URI": f"http://127.0.0.1:{mlflow_port}",
        }
        assert set(service_env) == SERVICE_ENV
        # AWS_* come from the moto fixture; short leases and retraining off are the test's.
        env = dict(os.environ, **service_env, **LEASE, CONTACTLAB_RETRAIN_ENABLED="false")
        dirs = {name: tmp_path / name for name in ("api", "worker-a", "worker-b")}
        api_settings = Settings(data_dir=dirs["api"], database_url=db)
        tokens = make_tokens(api_settings)
        port = free_port()

        def start(name: str, *args: str) -> subprocess.Popen:
            command = [sys.executable, "-m", "api", *args, "--data-dir", str(dirs[name])]
            log = (tmp_path / f"{name}.log").open("w")
            proc = subprocess.Popen(command, env=env, stdout=subprocess.DEVNULL, stderr=log)
            procs.append(proc)
            return proc

        api_proc = start("api", "serve", "--no-worker", "--port", str(port))
        workers = {name: start(name, "worker") for name in ("worker-a", "worker-b")}
        base = f"http://127.0.0.1:{port}/api/v1"
        wait_up(f"{base}/health", api_proc, "contactlab serve")
        api = httpx.Client(
            base_url=base, timeout=120, headers={"Authorization": f"Bearer {tokens['admin']}"}
        )

        def finished(job_id: str) -> dict:
            return wait_for(
                lambda: (
                    (j := api.get(f"/jobs/{job_id}").json())["state"] in ("succeeded", "failed")
                    and j
                ),
                timeout=300,
            )

        # Upload → ingested by a worker → labelled over HTTP.
        for seed in (1, 2):
            sim = simulate_run(15.0, seed=seed)
            path = tmp_path / f"run{seed}.bag"
            write_log(sim, path, "rosbag1")
            with path.open("rb") as f:
                job_id = api.post("/runs", files={"file": (path.name, f)}).json()["job_id"]
            job = finished(job_id)
            assert job["state"] == "succeeded", job
            (run_id,) = job["result"]["run_ids"]
            for item in sim.truth:
                assert api.post(f"/runs/{run_id}/labels", json=item).status_code == 201

        # Retrained automatically on a worker → champion visible → artifact downloaded.
        policy = {"enabled": True, "min_new_windows": 100, "debounce_minutes": 0}
        api.put("/retrain/policy", json=policy | {"check_every_s": 0.5, "epochs": 3})
        champion = wait_for(
            lambda: (
                (r := api.get("/models/contact-3class/champion")).status_code == 200 and r.json()
            ),
            timeout=600,
        )
        assert champion["version"] == 1
        api.put("/retrain/policy", json={"enabled": False})
        artifact = api.get("/models/contact-3class/versions/1/artifact")
        assert artifact.status_code == 200
        module = torch.jit.load(io.BytesIO(artifact.content))
        assert module.embed(torch.zeros(1, 28, 28)).shape == (1, 64)

        # A training on one worker; SIGKILL that worker mid-training.
        body = {"dataset": champion["tags"]["dataset"], "epochs": 500, "seed": 7}
        body["version"] = int(champion["tags"]["dataset_version"])
        doomed = api.post("/training-jobs", json=body).json()["job_id"]
        ws = Workspace(api_settings)

        def holder() -> str | None:
            with ws.reader() as session:
                job = session.get(Job, doomed)
                return job.worker if job and job.state == "running" else None

        owner = wait_for(holder, timeout=120)
        name_of = {
            re.search(r"worker (worker-\w+) running", (tmp_path / f"{n}.log").read_text())[1]: n
            for n in workers
        }
        time.sleep(2)  # into the training
        killed = workers[name_of[owner]]
        killed.send_signal(signal.SIGKILL)
        killed.wait()
        job = finished(doomed)
        assert job["state"] == "failed"
        assert f"{owner} stopped renewing its lease" in job["error"]
        survivor = next(p for n, p in workers.items() if n != name_of[owner])
        assert survivor.poll() is None and api.get("/health").status_code == 200
        assert [v["version"] for v in api.get("/models/contact-3class/versions").json()] == [1]
        ws.close()

        # No process keeps a table, or a lock, in its own folder, and no folder is shared.
        assert len(set(dirs.values())) == 3
        for folder in dirs.values():
            assert not any((folder / "tables").rglob("*")), folder
    finally:
        for proc in reversed(procs):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
        for name in names:
            drop(postgres_url, name)


def test_the_deployment_mirrors_compose():
    """The processes above are compose.yaml's services, with its variables."""
    from tests.api.deployment.test_compose import SERVICES, command

    assert command("api")[:2] == ["contactlab", "serve"] and "--no-worker" in command("api")
    assert command("worker") == ["contactlab", "worker"]
    for service in ("api", "worker"):
        env = set(SERVICES[service]["environment"])
        assert {k for k in env if k.startswith("CONTACTLAB_")} == SERVICE_ENV | {
            "CONTACTLAB_DATA_DIR"
        }
        assert {k for k in env if k.startswith("AWS_")} == {
            "AWS_ENDPOINT_URL",
            "AWS_ACCESS_KEY_ID",
            "AWS_SECRET_ACCESS_KEY",
            "AWS_REGION",
        }  # the variables the moto fixture sets
