"""Resumable uploads (tus 1.0.0) against a live server, with the tuspy client: an upload cut
off half-way resumes to an ingested run; bad requests get their status and change nothing."""

from __future__ import annotations

import base64
import hashlib
import socket
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest
from tusclient import client as tus

from api.services.settings import Settings
from tests.api.uploads.test_uploads import post, sim_log, stored, wait

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
TUS = {"Tus-Resumable": "1.0.0"}


@pytest.fixture
def api_settings(request, data_dir: Path, database_url) -> Settings:
    return Settings(data_dir=data_dir, database_url=database_url, **getattr(request, "param", {}))


def auth(tokens: dict[str, str], role: str = "labeler") -> dict[str, str]:
    return {"Authorization": f"Bearer {tokens[role]}"}


def create(base: str, tokens: dict[str, str], length: int, **metadata: str) -> str:
    encoded = ",".join(f"{k} {base64.b64encode(v.encode()).decode()}" for k, v in metadata.items())
    headers = TUS | auth(tokens) | {"Upload-Length": str(length), "Upload-Metadata": encoded}
    made = httpx.post(f"{base}/api/v1/uploads", headers=headers)
    assert made.status_code == 201, made.text
    assert made.headers["Location"].startswith("/api/v1/uploads/")
    return base + made.headers["Location"]


def head_offset(url: str, tokens: dict[str, str]) -> int:
    got = httpx.head(url, headers=TUS | auth(tokens))
    assert got.status_code == 200 and got.headers["Tus-Resumable"] == "1.0.0"
    return int(got.headers["Upload-Offset"])


def patch(url: str, tokens: dict[str, str] | None, offset: int, data: bytes, **extra: str):
    headers = TUS | {"Upload-Offset": str(offset)}
    headers |= {"Content-Type": "application/offset+octet-stream"} | extra
    return httpx.patch(url, headers=headers | (auth(tokens) if tokens else {}), content=data)


def finished(base: str, url: str, tokens: dict[str, str]) -> dict:
    state = httpx.get(url, headers=auth(tokens)).json()
    assert state["complete"] is True and state["job_id"], state
    return wait(base, tokens["labeler"], state["job_id"])


def test_interrupted_at_half_resumes_to_an_ingested_run(live_server, tmp_path: Path) -> None:
    base, tokens = live_server
    log = sim_log(tmp_path, "run.bag", seed=4)
    size = log.stat().st_size
    client = tus.TusClient(f"{base}/api/v1/uploads", headers=auth(tokens))
    first = client.uploader(
        str(log), chunk_size=size // 8 + 1, metadata={"filename": "run.bag", "robot": "arm-7"}
    )
    first.upload(stop_at=size // 2)  # the client goes away half-way
    url = first.url
    assert size // 2 <= head_offset(url, tokens) < size
    assert httpx.get(url, headers=auth(tokens)).json()["complete"] is False
    # A new client (after a reload, say) resumes where the server stands.
    again = client.uploader(str(log), url=url, chunk_size=size // 8 + 1)
    assert again.offset == head_offset(url, tokens)
    again.upload()
    state = httpx.get(url, headers=auth(tokens)).json()
    assert state["offset"] == state["length"] == size
    job = finished(base, url, tokens)
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    run = httpx.get(f"{base}/api/v1/runs/{run_id}", headers=auth(tokens, "viewer")).json()
    assert run["robot"] == "arm-7"
    digest = hashlib.sha256(log.read_bytes()).hexdigest()
    assert f"{digest}.bag" in stored(tmp_path / "data")
    # Exactly as POST /runs: the same bytes sent as a form are the same job.
    same = post(base, tokens["labeler"], log, robot="arm-7")
    assert same.json()["job_id"] == state["job_id"]
    assert not [p for p in (tmp_path / "data" / "logs").iterdir() if p.name.startswith(".inc")]


def test_a_patch_cut_off_mid_body_keeps_what_arrived(live_server, tmp_path: Path) -> None:
    base, tokens = live_server
    log = sim_log(tmp_path, "run.mcap", seed=5)
    data = log.read_bytes()
    url = create(base, tokens, len(data), filename="run.mcap")
    half = len(data) // 2
    path = urlsplit(url).path
    host, port = urlsplit(base).hostname, urlsplit(base).port
    with socket.create_connection((host, port)) as sock:
        head = (
            f"PATCH {path} HTTP/1.1\r\nHost: {host}\r\nTus-Resumable: 1.0.0\r\n"
            f"Authorization: Bearer {tokens['labeler']}\r\nUpload-Offset: 0\r\n"
            f"Content-Type: application/offset+octet-stream\r\nContent-Length: {len(data)}\r\n\r\n"
        )
        sock.sendall(head.encode() + data[:half])
    deadline = time.monotonic() + 10
    while head_offset(url, tokens) != half and time.monotonic() < deadline:
        time.sleep(0.05)
    assert head_offset(url, tokens) == half
    assert patch(url, tokens, half, data[half:]).status_code == 204
    job = finished(base, url, tokens)
    assert job["state"] == "succeeded", job


@pytest.mark.parametrize("api_settings", [{"upload_limit_bytes": 1 << 20}], indirect=True)
def test_bad_requests_are_refused_and_change_nothing(live_server, tmp_path: Path) -> None:
    base, tokens = live_server
    uploads = f"{base}/api/v1/uploads"
    options = httpx.options(uploads)
    assert options.status_code == 204
    assert options.headers["Tus-Version"] == "1.0.0"
    assert options.headers["Tus-Max-Size"] == str(1 << 20)
    assert "creation" in options.headers["Tus-Extension"]

    no_token = httpx.post(uploads, headers=TUS | {"Upload-Length": "10"})
    assert no_token.status_code == 401
    viewer = httpx.post(uploads, headers=TUS | auth(tokens, "viewer") | {"Upload-Length": "10"})
    assert viewer.status_code == 403
    too_big = httpx.post(uploads, headers=TUS | auth(tokens) | {"Upload-Length": str(2 << 20)})
    assert too_big.status_code == 413
    assert too_big.json()["detail"] == f"Upload-Length {2 << 20} exceeds the {1 << 20} byte limit"
    old = httpx.post(
        uploads, headers={"Tus-Resumable": "0.2.2", "Upload-Length": "10"} | auth(tokens)
    )
    assert old.status_code == 412 and "Tus-Resumable must be 1.0.0" in old.json()["detail"]
    no_length = httpx.post(uploads, headers=TUS | auth(tokens))
    assert no_length.status_code == 422 and "Upload-Length" in no_length.json()["detail"]
    for length in (b"9" * 5000, b"\xb2", b"-1"):  # too long for int(), '²', a sign
        bad = httpx.post(uploads, headers=TUS | auth(tokens) | {"Upload-Length": length})
        assert bad.status_code == 422 and "Upload-Length" in bad.json()["detail"]
    bad_meta = httpx.post(
        uploads, headers=TUS | auth(tokens) | {"Upload-Length": "10", "Upload-Metadata": "a !!"}
    )
    assert bad_meta.status_code == 422 and "not base64" in bad_meta.json()["detail"]

    url = create(base, tokens, 100, filename="x.bag")
    assert patch(url, tokens, 0, b"a" * 40).status_code == 204
    mismatch = patch(url, tokens, 10, b"b" * 10)
    assert mismatch.status_code == 409
    assert mismatch.json()["detail"] == "Upload-Offset 10 does not match the upload's offset 40"
    past = patch(url, tokens, 40, b"c" * 61)  # one byte past the length
    assert past.status_code == 413 and "Upload-Length of 100" in past.json()["detail"]
    assert patch(url, None, 40, b"d").status_code == 401
    wrong_type = patch(url, tokens, 40, b"d", **{"Content-Type": "application/octet-stream"})
    assert wrong_type.status_code == 415
    assert head_offset(url, tokens) == 40  # none of the refused PATCHes added a byte
    upload_id = url.rsplit("/", 1)[1]
    body = (tmp_path / "data" / "logs" / f".tus-{upload_id}" / "body").read_bytes()
    assert body == b"a" * 40

    # The last byte of something that is not a log: refused as POST /runs refuses it.
    last = patch(url, tokens, 40, b"e" * 60)
    assert last.status_code == 422 and "not a ROS1 bag" in last.json()["detail"]
    state = httpx.get(url, headers=auth(tokens)).json()
    assert state["complete"] and state["job_id"] is None and "not a ROS1 bag" in state["error"]
    assert not [p for p in stored(tmp_path / "data") if not p.startswith(".tus-")]

    # Termination: the upload and its folder are gone; an unknown id is 404.
    gone = httpx.delete(url, headers=TUS | auth(tokens))
    assert gone.status_code == 204
    assert httpx.head(url, headers=TUS | auth(tokens)).status_code == 404
    assert httpx.get(url, headers=auth(tokens)).status_code == 404
    assert stored(tmp_path / "data") == set()
    # httpx would collapse a literal "../" before sending: encode it so the route sees it.
    for bad in ("%2e%2e%2f%2e%2e%2ftokens", "ABC", "0" * 31):
        assert httpx.get(f"{uploads}/{bad}", headers=auth(tokens)).status_code == 404
