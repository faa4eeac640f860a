"""Shared fixtures: small simulated logs written in tmp_path, a CLI runner, workspaces."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
from click.testing import CliRunner, Result

from api.cli import main
from api.settings import Settings
from api.workspace import Workspace
from ingest.simulate import simulate_run, write_log
from ingest.simulate.scenario import SimulatedRun

SUFFIX = {"rosbag1": ".bag", "mcap": ".mcap", "rosbag2": ""}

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
