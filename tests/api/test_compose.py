"""docker/compose.yaml runs what the tests run: its services, commands and variables are read
here and compared with the loopback tests' (no Docker engine runs on these machines)."""

from __future__ import annotations

import itertools
import re
import shlex
from importlib.metadata import version
from pathlib import Path

import sqlalchemy as sa
import yaml

from api.services.settings import Settings
from dataset.storage import s3_options_from_env
from tests.api.test_mlflow_server import MLFLOW_ENV, MLFLOW_FLAGS

ROOT = Path(__file__).parents[2]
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
