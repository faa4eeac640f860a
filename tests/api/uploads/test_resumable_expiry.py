"""Abandoned resumable uploads expire (tus expiration): ``Upload-Expires`` says when, the upload
is then gone (404), and the worker's sweep removes its files; an upload a request is writing,
or one whose every byte arrived but whose log is not stored yet, is never removed."""

from __future__ import annotations

import fcntl
import os
import socket
import time
from collections.abc import Iterator
from contextlib import contextmanager
from email.utils import parsedate_to_datetime
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import pytest

from api.services import resumable
from api.services.errors import UnknownUploadError
from api.services.resumable_sweep import remove_expired
from api.services.settings import Settings
from tests.api.uploads.test_resumable_uploads import TUS, auth, create, head_offset, patch
from tests.api.uploads.test_uploads import sim_log, wait

TTL_S = 3600.0
OLD = 2 * TTL_S  # how long ago an aged upload was last written


@pytest.fixture
def api_settings(data_dir: Path, database_url) -> Settings:
    # The worker sweeps every quarter of the TTL: every second.
    return Settings(data_dir=data_dir, database_url=database_url, upload_ttl_s=4.0)


def make(logs: Path, length: int = 10, sent: bytes = b"") -> resumable.Resumable:
    upload = resumable.create(logs, length, {"filename": "x.bag"}, 1 << 20, owner="token-1")
    if sent:
        appender = resumable.Appender(upload, 0)
        appender.add(sent)
        appender.close()
    return upload


def age(upload: resumable.Resumable, seconds: float = OLD) -> None:
    """Last written ``seconds`` ago (its files' times, which is all expiry reads)."""
    then = time.time() - seconds
    for path in (upload.body, upload.folder / "state.json"):
        if path.exists():
            os.utime(path, (then, then))


def test_the_sweep_removes_what_expired_and_nothing_else(tmp_path: Path) -> None:
    logs = tmp_path / "logs"
    idle, fresh = make(logs, sent=b"12345"), make(logs, sent=b"12345")
    stranded = make(logs, sent=b"0123456789")  # every byte, the log not stored yet
    done_long_ago, done_now = make(logs), make(logs)
    for done in (done_long_ago, done_now):
        done.finished("job-1", None)
    held = make(logs, sent=b"1")
    for upload in (idle, stranded, done_long_ago, held):
        age(upload)
    stateless_old, stateless_new = logs / f".tus-{'a' * 32}", logs / f".tus-{'b' * 32}"
    for folder in (stateless_old, stateless_new):
        folder.mkdir()  # what a crash between create's mkdir and its state file leaves
    os.utime(stateless_old, (time.time() - OLD, time.time() - OLD))
    not_ours = logs / ".tus-notes"
    not_ours.mkdir()
    os.utime(not_ours, (time.time() - OLD, time.time() - OLD))
    stored_log = logs / f"{'c' * 64}.bag"
    stored_log.write_bytes(b"a stored log")

    # Expired and not yet swept: gone for a request, still there for a PATCH holding it.
    with pytest.raises(UnknownUploadError, match=f"^no upload {idle.state.id}$"):
        resumable.find(logs, idle.state.id, ttl_s=TTL_S)
    assert resumable.find(logs, idle.state.id).state.id == idle.state.id  # no TTL: found
    assert idle.expires_at(TTL_S) == pytest.approx(idle.body.stat().st_mtime + TTL_S)
    assert stranded.expires_at(TTL_S) is None

    with resumable.patching(held):  # a PATCH streaming into it, as the route holds it
        assert resumable.find(logs, held.state.id, ttl_s=TTL_S).state.id == held.state.id
        removed = remove_expired(logs, TTL_S)
    assert sorted(removed) == sorted([idle.state.id, done_long_ago.state.id])
    assert not idle.folder.exists() and not done_long_ago.folder.exists()
    assert not stateless_old.exists()
    for kept in (fresh.folder, stranded.folder, done_now.folder, held.folder, stateless_new):
        assert kept.is_dir(), kept.name
    assert stranded.body.read_bytes() == b"0123456789"
    assert not_ours.is_dir() and stored_log.read_bytes() == b"a stored log"
    # Its request over, the held one is an abandoned upload like any other.
    assert remove_expired(logs, TTL_S) == [held.state.id]
    assert not held.folder.exists()


@pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)
def test_an_abandoned_upload_expires_while_one_being_written_stays(
    live_server, api_settings: Settings, tmp_path: Path
) -> None:
    """Two uploads left unwritten past the TTL: the worker removes the abandoned one, and the
    one whose PATCH is still streaming (stalled before its bytes reach the disk) completes."""
    base, tokens = live_server
    logs, ttl = api_settings.layout.logs_dir, api_settings.upload_ttl_s
    options = httpx.options(f"{base}/api/v1/uploads")
    assert options.headers["Tus-Extension"] == "creation,termination,expiration"

    data = sim_log(tmp_path, "run.bag", seed=11).read_bytes()
    written = create(base, tokens, len(data), filename="run.bag")
    written_folder = logs / f".tus-{written.rsplit('/', 1)[1]}"
    with _stalled_patch(written, tokens, data, written_folder) as finish_body:
        before = time.time()
        made = httpx.post(
            f"{base}/api/v1/uploads", headers=TUS | auth(tokens) | {"Upload-Length": "100"}
        )
        after = time.time()
        assert made.status_code == 201
        assert before + ttl - 1 <= _expires(made) <= after + ttl + 1
        abandoned = base + made.headers["Location"]
        sent = patch(abandoned, tokens, 0, b"a" * 40)
        assert sent.status_code == 204 and _expires(sent) >= _expires(made)
        asked = httpx.head(abandoned, headers=TUS | auth(tokens))
        assert asked.status_code == 200 and _expires(asked) == _expires(sent)
        folder = logs / f".tus-{abandoned.rsplit('/', 1)[1]}"
        assert (folder / "body").read_bytes() == b"a" * 40
        deadline = time.monotonic() + 60
        while folder.exists():  # the worker's sweep, once the TTL has passed
            assert time.monotonic() < deadline, "the abandoned upload was never removed"
            time.sleep(0.1)
        assert httpx.head(abandoned, headers=TUS | auth(tokens)).status_code == 404
        gone = patch(abandoned, tokens, 40, b"b")
        assert gone.status_code == 404 and gone.json()["detail"].startswith("no upload")
        # The other was created first and has had no byte on disk since: only its lock kept it.
        assert (written_folder / "state.json").is_file()
        response = finish_body()
    assert response.startswith("HTTP/1.1 204"), response
    assert f"upload-offset: {len(data)}" in response.lower()
    assert "upload-expires" not in response.lower()  # complete: nothing left to expire
    assert head_offset(written, tokens) == len(data)
    state = httpx.get(written, headers=auth(tokens)).json()
    assert state["complete"] and state["error"] is None, state
    assert wait(base, tokens["labeler"], state["job_id"])["state"] == "succeeded"


def _expires(response: httpx.Response) -> float:
    return parsedate_to_datetime(response.headers["Upload-Expires"]).timestamp()


@contextmanager
def _stalled_patch(url: str, tokens: dict[str, str], data: bytes, folder: Path) -> Iterator:
    """A PATCH of ``data`` with its first 100 bytes sent and the rest held back: entered once
    the server holds the upload's lock (it is receiving the PATCH); yields ``finish_body()``,
    which sends the rest and returns the raw response."""
    parts = urlsplit(url)
    with socket.create_connection((parts.hostname, parts.port)) as sock:
        head = (
            f"PATCH {parts.path} HTTP/1.1\r\nHost: x\r\nTus-Resumable: 1.0.0\r\n"
            f"Authorization: Bearer {tokens['labeler']}\r\nUpload-Offset: 0\r\n"
            "Content-Type: application/offset+octet-stream\r\n"
            f"Content-Length: {len(data)}\r\nConnection: close\r\n\r\n"
        )
        sock.sendall(head.encode() + data[:100])
        deadline = time.monotonic() + 30
        while not _locked(folder / "lock"):
            assert time.monotonic() < deadline, "the server never took the upload's lock"
            time.sleep(0.01)

        def finish_body() -> str:
            sock.sendall(data[100:])
            sock.settimeout(60)
            received = b""
            while chunk := sock.recv(65536):
                received += chunk
            return received.decode("latin-1")

        yield finish_body


def _locked(lock: Path) -> bool:
    """Whether a process holds the upload's lock (what the route takes for a PATCH)."""
    if not lock.exists():
        return False
    with lock.open("r") as f:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            return True
        fcntl.flock(f, fcntl.LOCK_UN)
        return False
