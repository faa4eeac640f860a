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
