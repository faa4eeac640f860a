"""Uploads against a live server: confined cleanup, auth and limits before the body, archive
caps, and identical uploads or builds racing each other (issue 9, items 1, 4, 5 and 8)."""

from __future__ import annotations

import contextlib
import hashlib
import http.client
import json
import select
import socket
import tarfile
import tempfile
import threading
import time
import zipfile
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import psutil
import pytest

from api.services.settings import Settings
from ingest.simulate import simulate_run, write_log
from tests.api.http.test_service import rosbag2_archive
from tests.conftest import write_variant

MiB = 1 << 20
SQLITE_ONLY = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


@pytest.fixture
def api_settings(request, data_dir: Path, database_url) -> Settings:
    """conftest's settings, with the limits a test names (indirect parametrisation)."""
    return Settings(data_dir=data_dir, database_url=database_url, **getattr(request, "param", {}))


def limits(**values):
    return pytest.mark.parametrize("api_settings", [values], indirect=True)


def post(base: str, token: str | None, path: Path, **form) -> httpx.Response:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    with path.open("rb") as f:
        return httpx.post(
            f"{base}/api/v1/runs",
            headers=headers,
            files={"file": (path.name, f)},
            data=form,
            timeout=60,
        )


def wait(base: str, token: str, job_id: str) -> dict:
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        job = httpx.get(
            f"{base}/api/v1/jobs/{job_id}", headers={"Authorization": f"Bearer {token}"}
        ).json()
        if job["state"] in ("succeeded", "failed"):
            return job
        time.sleep(0.05)
    raise AssertionError(f"job {job_id} did not finish")


def stored(data_dir: Path) -> set[str]:
    logs = data_dir / "logs"
    return {p.name for p in logs.iterdir()} if logs.exists() else set()


def sim_log(directory: Path, name: str, seed: int) -> Path:
    path = directory / name
    write_log(simulate_run(3.0, seed=seed), path, "mcap" if name.endswith(".mcap") else "rosbag1")
    return path


def zip_of(path: Path, files: dict[str, bytes | Path]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, content in files.items():
            if isinstance(content, Path):
                zf.write(content, name)
            else:
                zf.writestr(name, content)
    return path


# --- item 1: a failed upload removes only its own files -------------------------------------


@SQLITE_ONLY
def test_metadata_at_the_top_of_a_bad_zip_deletes_nothing_stored(live_server, tmp_path, data_dir):
    base, tokens = live_server
    first = post(base, tokens["labeler"], sim_log(tmp_path, "a.bag", 1))
    assert wait(base, tokens["viewer"], first.json()["job_id"])["state"] == "succeeded"
    second_log = sim_log(tmp_path, "b.mcap", 2)
    accepted = post(base, tokens["labeler"], second_log)  # accepted, its job not yet run
    assert accepted.status_code == 202, accepted.text
    before = stored(data_dir)

    evil = zip_of(tmp_path / "evil.zip", {"metadata.yaml": b"not: [valid"})
    refused = post(base, tokens["labeler"], evil)

    assert refused.status_code == 422
    assert stored(data_dir) == before and len(before) == 2
    digest = hashlib.sha256(evil.read_bytes()).hexdigest()
    assert refused.json()["detail"].startswith(f"{digest}: not a readable rosbag2: Could not load")
    assert str(tmp_path) not in refused.text  # no server path in the reason
    job = wait(base, tokens["viewer"], accepted.json()["job_id"])
    assert job["state"] == "succeeded", job
    later = post(base, tokens["labeler"], sim_log(tmp_path, "c.bag", 3))
    assert wait(base, tokens["viewer"], later.json()["job_id"])["state"] == "succeeded"


@SQLITE_ONLY
def test_a_rosbag2_zipped_from_inside_its_folder_is_stored_in_its_own(
    live_server, tmp_path, data_dir
):
    base, tokens = live_server
    folder = tmp_path / "bag"
    write_log(simulate_run(3.0, seed=2), folder, "rosbag2")
    archive = zip_of(tmp_path / "inside.zip", {p.name: p for p in folder.iterdir()})

    response = post(base, tokens["labeler"], archive)

    assert response.status_code == 202, response.text
    job = wait(base, tokens["viewer"], response.json()["job_id"])
    assert job["state"] == "succeeded", job
    (entry,) = stored(data_dir)
    assert (data_dir / "logs" / entry / "metadata.yaml").is_file()
    (run,) = job["result"]["runs"]
    assert run["format"] == "rosbag2" and run["source"] == f"logs/{entry}"  # no server path


def test_cleanup_refuses_anything_but_a_staging_folder(tmp_path):
    from api.http.multipart import remove_staging

    logs = tmp_path / "logs"
    (logs / "abc").mkdir(parents=True)
    for victim in (logs, logs / "abc", tmp_path / ".incoming-x"):
        with pytest.raises(ValueError, match="not an upload's staging folder"):
            remove_staging(victim, logs)
    assert (logs / "abc").is_dir()


# --- item 4: auth before the body, limits while it streams ----------------------------------


def stream_post(
    base: str,
    path: str,
    headers: dict[str, str],
    head: bytes,
    total: int,
    while_open: Callable[[], None] = lambda: None,
    tail: bytes = b"",
) -> tuple[int, str, int]:
    """POST ``head``, up to ``total`` filler bytes and ``tail``, chunked, over a raw socket;
    stop sending as soon as the server answers. Returns (status, body, filler bytes sent)."""
    url = urlsplit(base)
    with socket.create_connection((url.hostname, url.port), timeout=30) as sock:
        lines = [f"POST {path} HTTP/1.1", f"Host: {url.netloc}", "Transfer-Encoding: chunked"]
        lines += [f"{k}: {v}" for k, v in headers.items()]
        sock.sendall(("\r\n".join(lines) + "\r\n\r\n").encode())
        sock.sendall(b"%x\r\n%s\r\n" % (len(head), head))
        filler, sent = b"\0" * MiB, 0
        try:
            while sent < total and not select.select([sock], [], [], 0.05)[0]:
                sock.sendall(b"%x\r\n%s\r\n" % (len(filler), filler))
                sent += len(filler)
            while_open()
            if not select.select([sock], [], [], 0)[0]:  # the whole body: now it must answer
                sock.sendall(b"%x\r\n%s\r\n0\r\n\r\n" % (len(tail), tail) if tail else b"0\r\n\r\n")
        except OSError:  # the server answered and closed while we were sending
            pass
        response = http.client.HTTPResponse(sock)
        response.begin()
        return response.status, response.read().decode(), sent


MULTIPART = {"Content-Type": "multipart/form-data; boundary=bnd"}
FILE_HEAD = b'--bnd\r\nContent-Disposition: form-data; name="file"; filename="a.bag"\r\n\r\n'
FORM_END = b"\r\n--bnd--\r\n"


@pytest.fixture
def spool(tmp_path, monkeypatch) -> Callable[[], int]:
    """The server's temp dir moved into tmp_path; returns a probe of the bytes held there.

    Temp files are unlinked as they are made, so they are found through the open descriptors.
    """
    folder = tmp_path / "spool"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))

    def held() -> int:
        total = 0
        for fd in Path("/proc/self/fd").iterdir():
            with contextlib.suppress(OSError):
                if str(fd.readlink()).startswith(str(folder)):
                    total += fd.stat().st_size
        return total + sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())

    return held


def data_bytes(data_dir: Path) -> int:
    return sum(p.stat().st_size for p in (data_dir / "logs").rglob("*") if p.is_file())


@SQLITE_ONLY
@pytest.mark.parametrize(
    ("auth", "reason"),
    [({}, "missing bearer token"), ({"Authorization": "Bearer x"}, "unknown token")],
)
def test_an_upload_without_a_valid_token_is_refused_before_its_body(
    auth, reason, live_server, data_dir, spool
):
    base, _ = live_server
    held: list[int] = []
    status, body, sent = stream_post(
        base,
        "/api/v1/runs",
        MULTIPART | auth,
        FILE_HEAD,
        64 * MiB,
        lambda: held.append(spool() + data_bytes(data_dir)),
        FORM_END,
    )
    assert (status, json.loads(body)["detail"]) == (401, reason)
    assert held == [0]  # nothing of the body on disk while it was coming
    assert sent < 64 * MiB  # answered while the body was still coming
    assert stored(data_dir) == set()


@SQLITE_ONLY
@limits(upload_limit_bytes=2 * MiB)
def test_an_oversized_upload_is_refused_while_it_streams(live_server, data_dir, spool):
    base, tokens = live_server
    auth = {"Authorization": f"Bearer {tokens['labeler']}"}
    held: list[int] = []
    status, body, sent = stream_post(
        base,
        "/api/v1/runs",
        MULTIPART | auth,
        FILE_HEAD,
        64 * MiB,
        lambda: held.append(spool() + data_bytes(data_dir)),
        FORM_END,
    )
    assert (status, json.loads(body)["detail"]) == (413, f"upload exceeds the {2 * MiB} byte limit")
    assert sent < 64 * MiB
    assert held == [0] and stored(data_dir) == set()  # not even while the body was open


@SQLITE_ONLY
@limits(body_limit_bytes=MiB)
def test_a_big_json_body_is_refused_without_being_held(live_server):
    base, tokens = live_server
    server = psutil.Process()  # the server runs in this process, in a thread
    rss_before = server.memory_info().rss
    growth: list[int] = []
    head = b'{"start_ns": 0, "end_ns": 1, "label": "'
    for auth in ({}, {"Authorization": f"Bearer {tokens['labeler']}"}):
        status, body, sent = stream_post(
            base,
            "/api/v1/runs/r/labels",
            {"Content-Type": "application/json"} | auth,
            head,
            64 * MiB,
            lambda: growth.append(server.memory_info().rss - rss_before),
        )
        assert status == 413 and json.loads(body)["detail"] == (
            f"request body exceeds the {MiB} byte limit"
        )
        assert sent < 64 * MiB
    assert max(growth) < 32 * MiB, growth  # far less than the 64 MiB offered
    url = urlsplit(base)
    claimed = http.client.HTTPConnection(url.hostname, url.port, timeout=30)
    claimed.putrequest("POST", "/api/v1/runs/r/labels")
    claimed.putheader("Content-Length", str(1 << 30))  # claimed, never sent
    claimed.endheaders()
    refused = claimed.getresponse()
    assert refused.status == 413 and "byte limit" in json.loads(refused.read())["detail"]
    claimed.close()


# --- item 5: archives that expand past their caps ----------------------------------------------


@SQLITE_ONLY
@limits(upload_limit_bytes=2 * MiB)
def test_a_zip_bomb_is_refused_and_nothing_stays(live_server, tmp_path, data_dir):
    base, tokens = live_server
    folder = tmp_path / "bag"
    write_log(simulate_run(2.0, seed=4), folder, "rosbag2")  # a valid bag, then 64 MiB of zeros
    files: dict[str, bytes | Path] = {f"bag/{p.name}": p for p in folder.iterdir()}
    bomb = zip_of(tmp_path / "bomb.zip", files | {"bag/zeros.bin": bytes(64 * MiB)})
    assert bomb.stat().st_size < 2 * MiB

    response = post(base, tokens["labeler"], bomb)

    assert response.status_code == 413
    assert response.json()["detail"] == f"the archive expands past the {8 * MiB} byte limit"
    assert stored(data_dir) == set()


@SQLITE_ONLY
@limits(archive_max_files=10)
@pytest.mark.parametrize("kind", ["zip", "tar"])
def test_an_archive_of_too_many_entries_is_refused(kind, live_server, tmp_path, data_dir):
    base, tokens = live_server
    archive = tmp_path / f"many.{kind}"
    if kind == "zip":
        zip_of(archive, {f"bag/f{i}": b"" for i in range(11)})
    else:
        with tarfile.open(archive, "w") as tf:
            for i in range(11):
                tf.addfile(tarfile.TarInfo(f"bag/f{i}"))
    response = post(base, tokens["labeler"], archive)
    assert response.status_code == 422
    assert response.json()["detail"] == "the archive holds more than 10 entries"
    assert stored(data_dir) == set()


# --- item 8: identical requests racing each other get one job --------------------------------


def at_once(n: int, call: Callable[[], httpx.Response]) -> list[httpx.Response]:
    barrier = threading.Barrier(n)
    responses: list[httpx.Response] = []
    lock = threading.Lock()

    def run() -> None:
        barrier.wait()
        response = call()
        with lock:
            responses.append(response)

    threads = [threading.Thread(target=run) for _ in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=120)
    assert len(responses) == n
    return responses


def test_identical_archive_uploads_at_once_all_get_the_same_job(live_server, tmp_path, data_dir):
    base, tokens = live_server
    archive = rosbag2_archive(tmp_path, "zip")
    responses = at_once(10, lambda: post(base, tokens["labeler"], archive))
    assert [r.status_code for r in responses] == [202] * 10, [r.text for r in responses]
    assert len({r.json()["job_id"] for r in responses}) == 1
    assert len(stored(data_dir)) == 1  # one folder; no staging left behind
    job = wait(base, tokens["viewer"], responses[0].json()["job_id"])
    assert job["state"] == "succeeded", job


def test_identical_uploads_and_builds_at_once_make_one_job_each(live_server, tmp_path, short_run):
    base, tokens = live_server
    log = write_variant(short_run, tmp_path, "mcap-cdr-zstd")
    responses = at_once(10, lambda: post(base, tokens["labeler"], log))
    assert [r.status_code for r in responses] == [202] * 10, [r.text for r in responses]
    assert len({r.json()["job_id"] for r in responses}) == 1
    job = wait(base, tokens["viewer"], responses[0].json()["job_id"])
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    labeler = {"Authorization": f"Bearer {tokens['labeler']}"}
    for item in short_run.truth:
        made = httpx.post(f"{base}/api/v1/runs/{run_id}/labels", headers=labeler, json=item)
        assert made.status_code == 201, made.text

    admin = {"Authorization": f"Bearer {tokens['admin']}"}
    builds = at_once(
        8,
        lambda: httpx.post(
            f"{base}/api/v1/datasets/panda/versions", headers=admin, json={}, timeout=60
        ),
    )
    assert [r.status_code for r in builds] == [202] * 8, [r.text for r in builds]
    assert len({r.json()["job_id"] for r in builds}) == 1
