"""What a resumable upload keeps of its Upload-Metadata."""

from __future__ import annotations

import base64
import json

import httpx
import pytest

from tests.api.uploads.test_resumable_uploads import TUS, auth, create

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def _b64(text: str) -> str:
    return base64.b64encode(text.encode()).decode()


def test_upload_metadata_is_bounded_and_only_known_keys_are_kept(live_server, tmp_path):
    base, tokens = live_server
    uploads = f"{base}/api/v1/uploads"
    headers = TUS | auth(tokens) | {"Upload-Length": "10"}
    long = httpx.post(uploads, headers=headers | {"Upload-Metadata": f"junk {_b64('x' * 6000)}"})
    assert long.status_code == 422
    assert long.json()["detail"] == "Upload-Metadata is longer than 4096 bytes"
    url = create(base, tokens, 10, filename="run.bag", robot="arm-7", junk="y" * 500)
    folder = tmp_path / "data" / "logs" / f".tus-{url.rsplit('/', 1)[1]}"
    kept = json.loads((folder / "state.json").read_text())["metadata"]
    assert kept == {"filename": "run.bag", "robot": "arm-7"}  # "junk" is not stored
