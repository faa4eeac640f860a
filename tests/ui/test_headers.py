"""Security headers on every response, and /docs from this server's own files (no browser)."""

from __future__ import annotations

import re

import pytest


@pytest.mark.parametrize(
    ("path", "status"),
    [
        ("/", 200),
        ("/docs", 200),
        ("/static/app.js", 200),
        ("/static/nope.js", 404),
        ("/openapi.json", 200),
        ("/api/v1/health", 200),
        ("/api/v1/runs", 401),
    ],
)
def test_every_response_carries_the_security_headers(api, path, status):
    response = api.client.get(path)
    assert response.status_code == status
    policy = response.headers["content-security-policy"]
    assert "default-src 'self'" in policy and "frame-ancestors 'none'" in policy
    assert "script-src 'self';" in policy  # no 'unsafe-inline', no 'unsafe-eval'
    assert "unsafe" not in policy
    assert response.headers["x-content-type-options"] == "nosniff"
    assert response.headers["x-frame-options"] == "DENY"
    assert response.headers["referrer-policy"] == "no-referrer"


def test_docs_load_nothing_from_elsewhere(api):
    page = api.client.get("/docs").text
    assert not re.search(r"https?://", page)
    assert "<script>" not in page  # only <script src=...>: the CSP allows no inline script
    for asset in re.findall(r'(?:src|href)="([^"]+)"', page):
        assert api.client.get(asset).status_code == 200, asset


HEADERS = (
    "content-security-policy",
    "x-content-type-options",
    "x-frame-options",
    "referrer-policy",
)


def _carries_them(response) -> bool:
    return all(response.headers.get(h) for h in HEADERS)


def test_a_body_declared_over_the_limit_is_refused_with_the_security_headers(api):
    """BodyLimit answers 413 before any route: the headers are added outside it."""
    limit = api.settings.body_limit_bytes
    response = api(
        "POST",
        "/tokens",
        content=b"{}",
        headers={"Content-Length": str(limit + 1), "Content-Type": "application/json"},
    )
    assert response.status_code == 413
    assert response.json() == {"detail": f"request body exceeds the {limit} byte limit"}
    assert _carries_them(response)


def test_a_crash_is_a_json_500_with_the_security_headers(api_settings):
    """A bug in a route (here one added for the test) is still answered with the headers,
    as JSON, and says nothing of the error itself."""
    from fastapi.testclient import TestClient

    from api.http.app import create_app

    app = create_app(api_settings, run_worker=False)

    def crash() -> None:
        raise FileNotFoundError("/srv/secret/path/body")

    app.add_api_route("/crash", crash)
    with TestClient(app, raise_server_exceptions=False) as client:
        response = client.get("/crash")
    assert response.status_code == 500
    assert response.json() == {"detail": "internal server error"}
    assert _carries_them(response)
