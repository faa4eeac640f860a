"""A lost SQLite file is reported, not papered over (issue 9 item 9).

Before: writes after the file was deleted went to the unlinked inode and got 201, and a
restart silently made a fresh database, with a new admin token.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from fastapi.testclient import TestClient

from api.http.app import create_app
from api.services.settings import Settings
from tests.api.http.test_load_safety import ingest_one
from tests.conftest import free_port, make_tokens

REFUSAL = (
    r"contactlab: error: the data dir .* has tables but no database \(contactlab.db\):"
    r" it was deleted or moved; restore it, or point --data-dir at a new folder"
    r" \(refusing to start with an empty database\)\n"
)


def test_a_used_data_dir_without_its_database_refuses_to_start(cli, log_file, data_dir: Path):
    assert cli("ingest", str(log_file)).exit_code == 0
    database = data_dir / "contactlab.db"
    database.unlink()

    listed = cli("runs")
    assert listed.exit_code == 2
    assert listed.stdout == ""
    assert re.fullmatch(REFUSAL, listed.stderr)

    env = {k: v for k, v in os.environ.items() if k != "CONTACTLAB_DATABASE_URL"}
    serve = ["serve", "--data-dir", str(data_dir), "--port", str(free_port())]
    served = subprocess.run(
        [sys.executable, "-m", "api", *serve],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert served.returncode == 2
    assert re.fullmatch(REFUSAL, served.stderr)
    assert "admin token" not in served.stderr
    assert not database.exists()


def test_a_database_deleted_while_serving_answers_503_instead_of_201(data_dir, tmp_path):
    settings = Settings(data_dir=data_dir)
    run_id = ingest_one(settings, tmp_path)
    token = make_tokens(settings)["labeler"]
    with TestClient(create_app(settings, run_worker=False)) as client:
        client.headers["Authorization"] = f"Bearer {token}"
        t0 = client.get(f"/api/v1/runs/{run_id}").json()["t_start_ns"]
        label = {"start_ns": t0, "end_ns": t0 + 1_000_000, "label": "non_contact"}
        assert client.post(f"/api/v1/runs/{run_id}/labels", json=label).status_code == 201

        settings.layout.database_file.unlink()
        later = label | {"start_ns": t0 + 2_000_000, "end_ns": t0 + 3_000_000}
        refused = client.post(f"/api/v1/runs/{run_id}/labels", json=later)
        read = client.get(f"/api/v1/runs/{run_id}/labels")

    for response in (refused, read):
        assert response.status_code == 503
        assert response.json()["detail"] == (
            "the database file contactlab.db was deleted or replaced while the service ran:"
            " restore it and restart the service."
        )
        assert "Retry-After" not in response.headers  # waiting will not bring it back
