"""The outermost 500: a route that crashes, under a real uvicorn server, is answered with the
same security headers as a 200 and a one-line JSON body that says nothing of the error."""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
import uvicorn

from api.http.app import create_app
from api.services.settings import Settings
from tests.conftest import free_port

SECURITY = (
    "content-security-policy",
    "x-content-type-options",
    "x-frame-options",
    "referrer-policy",
)
SECRET = "/srv/contactlab/secret/body"


def crash_in_thread() -> None:
    raise FileNotFoundError(f"[Errno 2] No such file or directory:\n'{SECRET}'")


async def crash_on_loop() -> None:
    raise RuntimeError(f"a bug\nTraceback-like text {SECRET}")


@pytest.fixture
def server(tmp_path: Path) -> Iterator[str]:
    app = create_app(Settings(data_dir=tmp_path / "data"), run_worker=False)
    app.add_api_route("/crash/sync", crash_in_thread)
    app.add_api_route("/crash/async", crash_on_loop)
    port = free_port()
    config = uvicorn.Config(app, host="127.0.0.1", port=port, log_level="critical")
    running = uvicorn.Server(config)
    thread = threading.Thread(target=running.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not running.started:
        assert time.monotonic() < deadline and thread.is_alive(), "the server did not start"
        time.sleep(0.05)
    yield f"http://127.0.0.1:{port}"
    running.should_exit = True
    thread.join(timeout=20)


@pytest.mark.parametrize("path", ["/crash/sync", "/crash/async"])
def test_a_crash_is_a_one_line_json_500_with_a_200s_security_headers(server: str, path: str):
    fine = httpx.get(f"{server}/api/v1/health")
    assert fine.status_code == 200
    expected = {name: fine.headers.get(name) for name in SECURITY}
    assert all(expected.values()), expected  # a 200 carries all four
    crashed = httpx.get(f"{server}{path}")
    assert crashed.status_code == 500
    assert {name: crashed.headers.get(name) for name in SECURITY} == expected
    assert crashed.headers["content-type"] == "application/json"
    assert crashed.text == '{"detail":"internal server error"}'  # one line, no traceback
