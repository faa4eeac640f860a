"""Shared fixtures: small simulated logs written in tmp_path, a CLI runner, workspaces."""

from __future__ import annotations

import json
import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from api.cli import main
from api.services.settings import Settings
from api.services.workspace import Workspace
from ingest.simulate import SimulatedRun, simulate_run, write_log

SUFFIX = {"rosbag1": ".bag", "mcap": ".mcap", "rosbag2": ""}
# The two real Panda recordings beside the repository (shared/real-sample, see its README),
# with the label a 1 in each one's label column stands for (a contact on the file's link).
REAL_SAMPLE = Path(__file__).resolve().parents[2] / "shared" / "real-sample"
REAL_FILES = {"link5_c2_5.csv": "incidental_link5", "link6_b2_4.csv": "incidental_link6"}

# Automatic retraining stays off unless a test turns it on (tests/api/jobs/test_retrain.py does):
# a retrain firing in the background of an unrelated test would change what it sees.
os.environ.setdefault("CONTACTLAB_RETRAIN_ENABLED", "false")

# (format, writer options) for every log variant ingest must read.
LOG_VARIANTS = {
    "rosbag1": ("rosbag1", {}),
    "rosbag1-frankapy": ("rosbag1", {"msgtype": "frankapy"}),
    "rosbag2-sqlite3": ("rosbag2", {"storage": "sqlite3"}),
    "rosbag2-mcap": ("rosbag2", {"storage": "mcap"}),
    "mcap-cdr-zstd": ("mcap", {"compression": "zstd"}),
    "mcap-cdr-lz4": ("mcap", {"compression": "lz4"}),
    "mcap-cdr-unchunked": ("mcap", {"compression": "none"}),
    "mcap-ros1": ("mcap", {"encoding": "ros1"}),
}


def real_sample(name: str) -> Path:
    """One of the real recordings; the test is skipped where the folder is not checked out."""
    path = REAL_SAMPLE / name
    if not path.is_file():
        pytest.skip(f"{path} is not here (the real sample lies beside the repository)")
    return path


@pytest.fixture(scope="session")
def short_run() -> SimulatedRun:
    return simulate_run(6.0, seed=3)


def write_variant(run: SimulatedRun, directory: Path, variant: str) -> Path:
    fmt, options = LOG_VARIANTS[variant]
    path = directory / f"{variant}{SUFFIX[fmt]}"
    write_log(run, path, fmt, **options)
    return path


@pytest.fixture
def log_file(tmp_path: Path, short_run: SimulatedRun) -> Path:
    return write_variant(short_run, tmp_path, "rosbag1")


@pytest.fixture
def data_dir(tmp_path: Path) -> Path:
    return tmp_path / "data"


@pytest.fixture
def workspace(data_dir: Path):
    ws = Workspace(Settings(data_dir=data_dir))
    yield ws
    ws.close()


class Cli:
    """Runs ``contactlab`` in-process against one data dir."""

    def __init__(self, data_dir: Path) -> None:
        self.data_dir = data_dir
        self.runner = CliRunner()

    def __call__(self, *args: str) -> Result:
        return self.runner.invoke(
            main, [*args, "--data-dir", str(self.data_dir)], catch_exceptions=False
        )

    def json(self, *args: str) -> list[dict]:
        result = self(*args, "--json")
        assert result.exit_code == 0, result.stderr
        return [json.loads(line) for line in result.stdout.splitlines()]


@pytest.fixture
def cli(data_dir: Path) -> Cli:
    return Cli(data_dir)


@pytest.fixture
def postgres_url() -> str:
    url = os.environ.get("CONTACTLAB_TEST_DATABASE_URL")
    if not url:
        pytest.skip(
            "CONTACTLAB_TEST_DATABASE_URL is not set (no PostgreSQL server to test against)"
        )
    return url


@pytest.fixture(params=["sqlite", "postgresql"])
def database_url(request, tmp_path: Path):
    """Each service test runs on SQLite and, where a server is configured, PostgreSQL."""
    if request.param == "sqlite":
        yield None  # the embedded default: a file in the data dir
        return
    url = os.environ.get("CONTACTLAB_TEST_DATABASE_URL")
    if not url:
        pytest.skip(
            "CONTACTLAB_TEST_DATABASE_URL is not set (no PostgreSQL server to test against)"
        )
    import uuid

    import sqlalchemy as sa

    schema = f"t{uuid.uuid4().hex[:12]}"
    admin = sa.create_engine(url)
    with admin.begin() as conn:
        conn.execute(sa.text(f"CREATE SCHEMA {schema}"))
    scoped = sa.make_url(url).update_query_dict({"options": f"-csearch_path={schema}"})
    yield scoped.render_as_string(hide_password=False)
    with admin.begin() as conn:
        conn.execute(sa.text(f"DROP SCHEMA {schema} CASCADE"))
    admin.dispose()


class Api:
    """A TestClient on a fresh app, with one token per role."""

    def __init__(self, client, tokens: dict[str, str], settings: Settings) -> None:
        self.client = client
        self.tokens = tokens
        self.settings = settings

    def __call__(self, method: str, path: str, role: str | None = "admin", **kwargs):
        headers = kwargs.pop("headers", {})
        if role:
            headers["Authorization"] = f"Bearer {self.tokens[role]}"
        return self.client.request(method, f"/api/v1{path}", headers=headers, **kwargs)

    def wait(self, job_id: str, timeout: float = 60.0) -> dict:
        import time

        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            job = self("GET", f"/jobs/{job_id}", role="viewer").json()
            if job["state"] in ("succeeded", "failed"):
                return job
            time.sleep(0.05)
        raise AssertionError(f"job {job_id} did not finish")


def make_tokens(settings: Settings) -> dict[str, str]:
    from labeling import create_token

    ws = Workspace(settings)
    with ws.session() as session:
        tokens = {
            role: create_token(session, role, f"{role}-user")
            for role in ("viewer", "labeler", "admin")
        }
    ws.close()
    return tokens


@pytest.fixture
def api_settings(data_dir: Path, database_url) -> Settings:
    return Settings(data_dir=data_dir, database_url=database_url)


@pytest.fixture
def api(api_settings: Settings):
    from fastapi.testclient import TestClient

    from api.http.app import create_app

    tokens = make_tokens(api_settings)
    with TestClient(create_app(api_settings)) as client:
        yield Api(client, tokens, api_settings)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# A healthy start takes seconds; a loaded 2-core machine may need tens of them.
SERVER_START_S = 120.0


class _ServerLog(logging.Handler):
    """What a server in a thread logs (its stderr, were it a process of its own)."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.lines: list[str] = []
        self.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(self.format(record))


@contextmanager
def serving(app) -> Iterator[int]:
    """``app`` under a real uvicorn server on 127.0.0.1, in a thread: yields its port once it
    has started (lifespan done, socket bound) and answers /api/v1/health. A server that stops
    or does not answer within SERVER_START_S fails the test with what it logged and raised;
    one that stops before the test ends fails it at teardown."""
    import threading
    import time
    import traceback

    import httpx
    import uvicorn

    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    log, raised = _ServerLog(), []
    loggers = [logging.getLogger("uvicorn"), logging.getLogger()]  # uvicorn's do not propagate

    def run() -> None:
        try:
            server.run()
        except BaseException:  # uvicorn exits (SystemExit) when it cannot bind or start
            raised.append(traceback.format_exc())

    def what_it_said() -> str:
        return "\n".join(log.lines + raised) or "(it logged nothing)"

    for logger in loggers:
        logger.addHandler(log)
    thread = threading.Thread(target=run, daemon=True, name=f"uvicorn-{port}")
    thread.start()
    try:
        deadline, last = time.monotonic() + SERVER_START_S, "no answer"
        while True:
            if not thread.is_alive():
                pytest.fail(
                    f"the server stopped before it answered:\n{what_it_said()}", pytrace=False
                )
            if server.started:
                try:
                    health = httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=10)
                    if health.status_code == 200:
                        break
                    last = f"{health.status_code} {health.text[:200]}"
                except httpx.TransportError as err:
                    last = repr(err)
            if time.monotonic() > deadline:
                pytest.fail(
                    f"the server did not answer /api/v1/health within {SERVER_START_S:.0f} s"
                    f" (last: {last}):\n{what_it_said()}",
                    pytrace=False,
                )
            time.sleep(0.05)
        yield port
        if not thread.is_alive():
            pytest.fail(f"the server stopped during the test:\n{what_it_said()}", pytrace=False)
    finally:
        server.should_exit = True
        thread.join(timeout=20)
        for logger in loggers:
            logger.removeHandler(log)


@pytest.fixture
def live_server(api_settings: Settings):
    """contactlab's app under a real uvicorn server on 127.0.0.1, in a thread."""
    yield from _serve(api_settings, run_worker=True)


@pytest.fixture
def live_server_without_worker(api_settings: Settings):
    """As ``live_server``, with no background worker: queued jobs wait until a test runs one."""
    yield from _serve(api_settings, run_worker=False)


def _serve(api_settings: Settings, run_worker: bool):  # type: ignore[no-untyped-def]
    from api.http.app import create_app

    tokens = make_tokens(api_settings)
    with serving(create_app(api_settings, run_worker=run_worker)) as port:
        yield f"http://127.0.0.1:{port}", tokens


@pytest.fixture(scope="session")
def ray_cluster(tmp_path_factory):
    """A local Ray cluster for the session: ``ray start --head``, loopback only, token auth.

    Ray otherwise binds the machine's interface address; RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0
    keeps every socket on 127.0.0.1. Yields the address for CONTACTLAB_RAY_ADDRESS.
    """
    import secrets
    import shutil
    import subprocess
    import sys
    import tempfile

    token = tmp_path_factory.mktemp("ray") / "token"
    token.write_text(secrets.token_hex(32))
    env = {
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
        "RAY_USAGE_STATS_ENABLED": "0",
        "RAY_AUTH_TOKEN_PATH": str(token),
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)  # the driver (this process) needs them too
    ray_bin = str(Path(sys.executable).with_name("ray"))
    port = free_port()
    temp = Path(tempfile.mkdtemp(prefix="ray-"))  # socket paths must stay under 108 bytes
    subprocess.run(
        [
            ray_bin,
            "start",
            "--head",
            f"--port={port}",
            "--num-cpus=2",
            "--include-dashboard=false",
            f"--temp-dir={temp}",
        ],
        check=True,
        capture_output=True,
    )
    try:
        yield f"127.0.0.1:{port}"
    finally:
        import ray

        ray.shutdown()
        subprocess.run([ray_bin, "stop", "--force"], capture_output=True)
        shutil.rmtree(temp, ignore_errors=True)
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value
