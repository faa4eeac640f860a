"""Start-up cleanup of upload staging folders: only what a dead process left."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

from api.jobs.worker import start_up
from api.services.settings import Settings
from api.services.workspace import Workspace
from tests.api.uploads.test_uploads import FILE_HEAD, FORM_END, MULTIPART, SQLITE_ONLY, stream_post


def _staging(logs: Path) -> list[Path]:
    return sorted(logs.glob(".incoming-*"))


@SQLITE_ONLY
def test_a_worker_starting_keeps_an_upload_in_flight(live_server, api_settings: Settings, log_file):
    """A worker starts while a multipart upload streams: the upload still succeeds."""
    base, tokens = live_server
    logs = api_settings.layout.logs_dir
    data = log_file.read_bytes()
    half = len(data) // 2

    def worker_starts() -> None:
        deadline = time.monotonic() + 30
        while not _staging(logs):  # the upload's staging folder exists: the body is arriving
            assert time.monotonic() < deadline, "the upload never reached its staging folder"
            time.sleep(0.01)
        ws = Workspace(api_settings)
        try:
            start_up(ws)
        finally:
            ws.close()

    status, body, _ = stream_post(
        base,
        "/api/v1/runs",
        MULTIPART | {"Authorization": f"Bearer {tokens['labeler']}"},
        FILE_HEAD + data[:half],
        0,
        worker_starts,
        data[half:] + FORM_END,
    )
    assert status == 202, body
    assert json.loads(body)["job_id"]


@SQLITE_ONLY
def test_start_up_removes_what_a_dead_process_left(api_settings: Settings, workspace):
    """A staging folder whose process died goes; one a live process holds stays."""
    from api.services.log_store import new_staging, remove_staging

    logs = api_settings.layout.logs_dir
    # A process that began an upload and died: the kernel dropped its lock.
    script = (
        "import sys; from pathlib import Path; from api.services.log_store import new_staging;"
        " (new_staging(Path(sys.argv[1])) / 'body').write_bytes(b'half')"
    )
    subprocess.run([sys.executable, "-c", script, str(logs)], check=True)
    assert len(_staging(logs)) == 1
    live = new_staging(logs)
    (live / "body").write_bytes(b"arriving")
    start_up(workspace)
    assert _staging(logs) == [live] and (live / "body").read_bytes() == b"arriving"
    remove_staging(live, logs)
    assert _staging(logs) == []
