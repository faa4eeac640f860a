"""docker/compose.yaml runs what the tests run: its services, commands and variables are read
here and compared with the loopback tests', and with what contactlab reads from them (no
Docker engine runs on these machines)."""

from __future__ import annotations

import itertools
import os
import re
import shlex
import tomllib
from importlib.metadata import version
from pathlib import Path

import httpx
import sqlalchemy as sa
import yaml

from api.services.settings import Settings
from dataset.storage import s3_options_from_env
from tests.api.deployment.test_mlflow_server import MLFLOW_ENV, MLFLOW_FLAGS

ROOT = Path(__file__).parents[3]
DOCKER = ROOT / "docker"
COMPOSE = yaml.safe_load((DOCKER / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]


def command(service: str) -> list[str]:
    value = SERVICES[service]["command"]
    return shlex.split(value) if isinstance(value, str) else list(value)


def flags(tokens: list[str]) -> dict[str, str]:
    return {a: b for a, b in itertools.pairwise(tokens) if a.startswith("--")}


def test_the_services_are_the_deployment_s():
    assert set(SERVICES) == {"postgres", "minio", "buckets", "mlflow", "api", "worker"}


def test_every_image_is_pinned_and_every_build_file_exists():
    for name, service in SERVICES.items():
        if "image" in service:
            image, _, tag = service["image"].rpartition(":")
            assert image and tag and tag != "latest", f"{name}: {service['image']}"
        else:
            build = service["build"]
            assert (DOCKER / build["context"] / build["dockerfile"]).is_file(), name


def test_mlflow_has_its_own_database_and_the_server_test_s_flags():
    tokens = command("mlflow")
    assert tokens[:2] == ["mlflow", "server"]
    given = flags(tokens)
    assert {k: given[k] for k in MLFLOW_FLAGS} == MLFLOW_FLAGS
    backend = sa.make_url(given["--backend-store-uri"])
    ours = sa.make_url(SERVICES["api"]["environment"]["CONTACTLAB_DATABASE_URL"])
    assert backend.drivername == ours.drivername == "postgresql+psycopg"
    assert backend.database != ours.database
    init = (DOCKER / "postgres-init.sql").read_text()
    assert re.search(rf"CREATE DATABASE {backend.database}\b", init)
    mounted = [v.split(":")[0] for v in SERVICES["postgres"]["volumes"]]
    assert "./postgres-init.sql" in mounted
    env = SERVICES["mlflow"]["environment"]
    assert set(MLFLOW_ENV) <= set(env)
    contactlab = SERVICES["api"]["environment"]
    assert env["MLFLOW_S3_ENDPOINT_URL"] == contactlab["AWS_ENDPOINT_URL"]
    bucket = MLFLOW_FLAGS["--artifacts-destination"].removeprefix("s3://")
    assert f"lab/{bucket}" in SERVICES["buckets"]["entrypoint"]


def constraints() -> dict[str, str]:
    """constraints.txt as {distribution: version}: the one place the shared pins live."""
    lines = (ROOT / "constraints.txt").read_text().splitlines()
    pins = [line.split("#")[0].strip() for line in lines]
    return {
        re.sub(r"\[.*\]", "", name): pinned
        for name, _, pinned in (pin.partition("==") for pin in pins if pin)
    }


def test_both_images_install_from_the_constraints_file_and_pin_nothing_else():
    for dockerfile in ("mlflow.Dockerfile", "Dockerfile"):
        text = (DOCKER / dockerfile).read_text()
        assert re.search(r"^COPY .*constraints\.txt", text, re.M), dockerfile
        installs = re.findall(r"pip install (?:--\S+ )*(.*)", text)
        shared = [line for line in installs if "-c" in line.split()]
        assert shared, f"{dockerfile} installs nothing with -c constraints.txt"
        for line in shared:
            assert "==" not in line, f"{dockerfile} pins a version of its own: {line}"
    mlflow_build = SERVICES["mlflow"]["build"]
    assert (DOCKER / mlflow_build["context"] / "constraints.txt").is_file()


def test_the_tests_run_the_versions_the_constraints_pin():
    # .ci/run and the README's test command install with -c constraints.txt; an environment
    # installed otherwise runs other versions than the images, and this says which.
    pinned = constraints()
    assert {"mlflow", "psycopg", "boto3"} <= set(pinned)
    assert {name: version(name) for name in pinned} == pinned
    for setup in (ROOT / ".ci" / "run", ROOT / "README.md"):
        assert "-c constraints.txt" in setup.read_text(), setup


def test_api_and_worker_run_the_commands_the_tests_start():
    assert command("api")[:2] == ["contactlab", "serve"] and "--no-worker" in command("api")
    assert command("worker") == ["contactlab", "worker"]

    # Each keeps a data dir of its own: no volume is mounted into both.
    def mounts(name: str) -> set[str]:
        return {v.split(":")[0] for v in SERVICES[name]["volumes"] if ":" in v}

    assert not mounts("api") & mounts("worker")


def test_their_variables_are_settings_contactlab_reads():
    env = SERVICES["api"]["environment"]
    assert env == SERVICES["worker"]["environment"]
    fields = {f"CONTACTLAB_{name.upper()}" for name in Settings.model_fields}
    assert {k for k in env if k.startswith("CONTACTLAB_")} <= fields
    aws = {k: v for k, v in env.items() if k.startswith("AWS_")}
    assert set(s3_options_from_env(aws)) - {"AWS_ALLOW_HTTP"} == set(aws)
    bucket = env["CONTACTLAB_STORAGE_URL"].removeprefix("s3://").split("/")[0]
    assert f"lab/{bucket}" in SERVICES["buckets"]["entrypoint"]


def published(name: str) -> list[tuple[str, int, int]]:
    """A service's published ports as (host address, host port, container port)."""
    out = []
    for port in SERVICES[name].get("ports", []):
        *host, container = str(port).split(":")
        address = host[0] if len(host) == 2 else "0.0.0.0"  # no address: every interface
        out.append((address, int(host[-1]) if host else 0, int(container)))
    return out


def test_every_published_port_is_on_loopback_and_one_the_service_listens_on():
    # Nothing is reachable from the network until someone puts a proxy in front on purpose.
    for name in SERVICES:
        for address, _, _ in published(name):
            assert address == "127.0.0.1", f"{name} publishes on {address}"
    assert published("api") == [("127.0.0.1", 8000, int(flags(command("api"))["--port"]))]
    console = command("minio")[command("minio").index("--console-address") + 1]
    assert published("minio") == [("127.0.0.1", 9001, int(console.rpartition(":")[2]))]


def test_contactlab_s_addresses_name_the_services_and_their_credentials():
    env = SERVICES["api"]["environment"]
    database = sa.make_url(env["CONTACTLAB_DATABASE_URL"])
    postgres = SERVICES["postgres"]["environment"]
    assert (database.host, database.port) == ("postgres", 5432)  # PostgreSQL's own port
    assert (database.username, database.password, database.database) == (
        postgres["POSTGRES_USER"],
        postgres["POSTGRES_PASSWORD"],
        postgres["POSTGRES_DB"],
    )
    # The healthcheck the others wait on asks for the same user and database.
    check = " ".join(SERVICES["postgres"]["healthcheck"]["test"])
    assert f"-U {database.username} -d {database.database}" in check
    s3 = httpx.URL(env["AWS_ENDPOINT_URL"])
    minio = SERVICES["minio"]["environment"]
    assert (s3.host, s3.port) == ("minio", 9000)  # MinIO's API port: `server` has no --address
    assert "--address" not in command("minio")
    assert (env["AWS_ACCESS_KEY_ID"], env["AWS_SECRET_ACCESS_KEY"]) == (
        minio["MINIO_ROOT_USER"],
        minio["MINIO_ROOT_PASSWORD"],
    )
    alias = f"mc alias set lab {s3} {minio['MINIO_ROOT_USER']} {minio['MINIO_ROOT_PASSWORD']}"
    assert alias in SERVICES["buckets"]["entrypoint"]
    mlflow = httpx.URL(env["CONTACTLAB_MLFLOW_URI"])
    assert (mlflow.host, mlflow.port) == ("mlflow", int(flags(command("mlflow"))["--port"]))


def test_the_settings_read_from_the_service_environment(monkeypatch):
    """What `contactlab serve` in the api container gets: its settings built from exactly
    that environment, and its tables on the bucket the buckets service creates."""
    env = SERVICES["api"]["environment"]
    for key in [k for k in os.environ if k.startswith(("CONTACTLAB_", "AWS_"))]:
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    settings = Settings()
    assert settings.data_dir == Path("/data")
    assert settings.resolved_database_url == env["CONTACTLAB_DATABASE_URL"]
    assert settings.mlflow_uri == env["CONTACTLAB_MLFLOW_URI"]
    store = settings.table_store()
    assert store.uri("windows") == "s3://contactlab/data/tables/windows"
    assert store.lock_path("windows") is None  # no shared folder: S3's conditional commits
    assert store.storage_options["AWS_ENDPOINT_URL"] == env["AWS_ENDPOINT_URL"]


def test_the_data_dir_is_a_volume_in_both_contactlab_containers():
    data_dir = SERVICES["api"]["environment"]["CONTACTLAB_DATA_DIR"]
    for name in ("api", "worker"):
        targets = [v.split(":")[1] if ":" in v else v for v in SERVICES[name]["volumes"]]
        assert data_dir in targets, name
    dockerfile = (DOCKER / "Dockerfile").read_text()
    assert f"CONTACTLAB_DATA_DIR={data_dir}" in dockerfile
    assert re.search(rf"^VOLUME {data_dir}$", dockerfile, re.M)
    named = {v.split(":")[0] for s in SERVICES.values() for v in s.get("volumes", []) if ":" in v}
    assert {v for v in named if not v.startswith(".")} == set(COMPOSE["volumes"])


def test_services_wait_only_on_what_can_say_it_is_ready():
    for name, service in SERVICES.items():
        depends = service.get("depends_on") or {}
        if isinstance(depends, list):  # the short form: started is enough
            depends = {other: {"condition": "service_started"} for other in depends}
        for other, wait in depends.items():
            assert other in SERVICES, f"{name} depends on {other}, no such service"
            condition = wait["condition"]
            if condition == "service_healthy":
                assert "healthcheck" in SERVICES[other], f"{name} waits on {other}'s health"
            if condition == "service_completed_successfully":
                assert "entrypoint" in SERVICES[other] or "command" in SERVICES[other], other


def test_the_image_copies_every_package_the_project_installs():
    text = (ROOT / "pyproject.toml").read_text()
    packages = tomllib.loads(text)["tool"]["setuptools"]["packages"]
    roots = {p.split(".")[0] for p in packages}
    copied = set(re.findall(r"^COPY (\w+) \./\1$", (DOCKER / "Dockerfile").read_text(), re.M))
    assert roots == copied
