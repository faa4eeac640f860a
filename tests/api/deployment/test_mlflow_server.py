"""MLflow as a tracking server: PostgreSQL backend store (a database of its own) and S3 (moto)
artifacts. One process trains and registers; another, on a data dir of its own, downloads the
artifact through contactlab's API and sees the lineage."""

from __future__ import annotations

import io
import json
import os
import signal
import subprocess
import sys
import time
import uuid

import httpx
import pytest
import sqlalchemy as sa

from api.services.settings import Settings
from dataset.versions import get_manifest
from tests.api.jobs.test_jobs import labelled_dataset
from tests.api.storage.test_s3 import s3_server  # noqa: F401  (the moto server fixture)
from tests.conftest import free_port, make_tokens

torch = pytest.importorskip("torch")


def wait_up(url: str, proc: subprocess.Popen, what: str, timeout: float = 180.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"{what} exited with {proc.returncode}"
        try:
            if httpx.get(url, timeout=5).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    raise AssertionError(f"{what} did not start")


def database(postgres_url: str, name: str) -> str:
    admin = sa.create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"CREATE DATABASE {name}"))
    admin.dispose()
    return sa.make_url(postgres_url).set(database=name).render_as_string(hide_password=False)


def drop(postgres_url: str, name: str) -> None:
    admin = sa.create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
    admin.dispose()


# What docker/compose.yaml's mlflow service runs (deployment/test_compose.py compares them).
MLFLOW_FLAGS = {"--workers": "1", "--artifacts-destination": "s3://mlflow"}
MLFLOW_ENV = ("MLFLOW_S3_ENDPOINT_URL", "AWS_ACCESS_KEY_ID", "AWS_SECRET_ACCESS_KEY")


def mlflow_server(backend: str, port: int, log) -> subprocess.Popen:  # type: ignore[no-untyped-def]
    """The mlflow service of docker/compose.yaml, on loopback."""
    env = dict(os.environ, MLFLOW_S3_ENDPOINT_URL=os.environ["AWS_ENDPOINT_URL"])
    assert all(env.get(name) for name in MLFLOW_ENV)
    command = ["mlflow", "server", "--host", "127.0.0.1", "--port", str(port)]
    command += ["--backend-store-uri", backend, *(x for kv in MLFLOW_FLAGS.items() for x in kv)]
    return subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)


def test_train_registers_on_an_mlflow_server_another_process_downloads(
    s3_server,  # noqa: F811
    postgres_url,
    tmp_path,
):
    s3_server.create_bucket(Bucket="mlflow")
    name = f"cl_mlflow_{uuid.uuid4().hex[:10]}"
    backend = database(postgres_url, name)
    port = free_port()
    uri = f"http://127.0.0.1:{port}"
    server = mlflow_server(backend, port, (tmp_path / "mlflow.log").open("w"))
    api = None
    try:
        wait_up(f"{uri}/health", server, "mlflow server")
        trainer_side = Settings(data_dir=tmp_path / "trainer", mlflow_uri=uri)
        labelled_dataset(trainer_side, tmp_path)
        env = dict(os.environ, CONTACTLAB_MLFLOW_URI=uri)
        train = [sys.executable, "-m", "api", "train", "--dataset", "three", "--epochs", "2"]
        trained = subprocess.run(
            [*train, "--data-dir", str(trainer_side.data_dir), "--json"],
            env=env,
            capture_output=True,
        )
        assert trained.returncode == 0, trained.stderr.decode()[-3000:]
        result = json.loads(trained.stdout.decode().splitlines()[-1])
        assert (result["model"], result["version"]) == ("contact-3class", 1)
        # The artifacts are in the bucket, not in the trainer's data dir.
        keys = [o["Key"] for o in s3_server.list_objects_v2(Bucket="mlflow")["Contents"]]
        assert any(key.endswith("deploy/model.pt") for key in keys), keys
        assert not (trainer_side.data_dir / "mlartifacts").exists()

        # Another process, a data dir of its own: only the MLflow server is shared.
        reader_side = Settings(data_dir=tmp_path / "reader", mlflow_uri=uri)
        token = make_tokens(reader_side)["viewer"]
        api_port = free_port()
        serve = [sys.executable, "-m", "api", "serve", "--no-worker", "--port", str(api_port)]
        api = subprocess.Popen(
            [*serve, "--data-dir", str(reader_side.data_dir)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=(tmp_path / "api.log").open("w"),
        )
        base = f"http://127.0.0.1:{api_port}/api/v1"
        wait_up(f"{base}/health", api, "contactlab serve")
        headers = {"Authorization": f"Bearer {token}"}
        body = httpx.get(
            f"{base}/models/contact-3class/versions/1/artifact", headers=headers, timeout=120
        )
        assert body.status_code == 200, body.text
        extra = {"contactlab.json": ""}
        module = torch.jit.load(io.BytesIO(body.content), _extra_files=extra)
        assert json.loads(extra["contactlab.json"])["classes"] == result["metrics"]["classes"]
        assert module.embed(torch.zeros(2, 28, 28)).shape == (2, 64)
        # Lineage: the version names the dataset version it was trained on, by content digest.
        (version,) = httpx.get(
            f"{base}/models/contact-3class/versions", headers=headers, timeout=60
        ).json()
        manifest = get_manifest(trainer_side.table_store(), "three", 1)
        assert version["tags"]["dataset_digest"] == manifest["digest"]
        assert version["metrics"]["accuracy"] == result["metrics"]["accuracy"]
        assert version["tags"]["dataset"] == "three"
        assert version["tags"]["dataset_version"] == "1"
        assert version["champion"] is True
    finally:
        for proc in (api, server):
            if proc is not None:
                proc.send_signal(signal.SIGTERM)
                try:
                    proc.wait(timeout=30)
                except subprocess.TimeoutExpired:
                    proc.kill()
        drop(postgres_url, name)
