"""Fuzz the API from its own OpenAPI spec: ``schemathesis run --checks all``, 0 failures.

The real CLI against the real server (uvicorn on 127.0.0.1), every phase and every check:
no 5xx, every status, header and body as documented, invalid data refused, OPTIONS and other
unsupported methods answered 405 with ``Allow``. Run on SQLite and PostgreSQL.
"""

from __future__ import annotations

import re
import subprocess
import sys
import time
from pathlib import Path

import httpx

EXAMPLES = 8  # per operation and phase; bounded so the test runs in about a minute
INGEST_S = 300  # the one run's ingest: seconds, minutes on a loaded machine
# A schema cannot say "a ROS bag" or "inside the run": besides the usual statuses, a
# schema-valid request may meet the domain's documented refusals (412 for a tus request
# without its Tus-Resumable header, 413, 415, 422).
CONFIG = """
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "3xx", "401", "403", "404", "409", "412", "413", "415", "422", "429"]
"""


def test_every_operation_conforms_to_the_spec(live_server, log_file, tmp_path):
    base, tokens = live_server
    headers = {"Authorization": f"Bearer {tokens['admin']}"}
    with log_file.open("rb") as f:  # one real run, which every run_id parameter names
        job = httpx.post(
            f"{base}/api/v1/runs", headers=headers, files={"file": ("a.bag", f)}, timeout=60
        ).json()
    deadline = time.monotonic() + INGEST_S
    while (done := httpx.get(f"{base}/api/v1/jobs/{job['job_id']}", headers=headers).json())[
        "state"
    ] in ("queued", "running"):
        assert time.monotonic() < deadline, f"ingest job {job['job_id']} not done in {INGEST_S} s"
        time.sleep(0.05)
    assert done["state"] == "succeeded", done
    (run_id,) = done["result"]["run_ids"]
    spec = httpx.get(f"{base}/openapi.json").json()
    assert "put" in spec["paths"]["/api/v1/retrain/policy"]
    config = tmp_path / "schemathesis.toml"
    config.write_text(CONFIG + f'\n[parameters]\n"path.run_id" = "{run_id}"\n')
    st = Path(sys.executable).with_name("schemathesis")
    result = subprocess.run(
        [
            str(st),
            "--config-file",
            str(config),
            "--no-color",
            "run",
            f"{base}/openapi.json",
            "--checks",
            "all",
            "--header",
            f"Authorization: Bearer {tokens['admin']}",
            "--max-examples",
            str(EXAMPLES),
            "--workers",
            "1",
            "--seed",
            "1",
            # Generous time limits: on a shared machine a first MLflow access, or a retrain the
            # fuzzer's own policy PUT switched on, makes a request wait seconds.
            "--request-timeout",
            "120",
            "--max-response-time",
            "60",
            "--generation-database",
            "none",
            "--report-dir",
            str(tmp_path / "report"),
        ],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=tmp_path,  # it keeps replay data in .schemathesis/
    )
    assert result.returncode == 0, result.stdout[-20_000:] + result.stderr[-2_000:]
    passed = re.search(r"(\d+) generated, (\d+) passed", result.stdout)
    assert passed and passed[1] == passed[2] and "Failures:" not in result.stdout, result.stdout
