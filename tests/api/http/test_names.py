"""Every route that takes a name or an id refuses a trailing newline, a NUL and a slash."""

from __future__ import annotations

import re
from pathlib import Path
from urllib.parse import quote

import pytest

BAD = ["panda\n", "pan\x00da", "pan/da"]
GOOD = {"version": "1"}  # the one path parameter that is a number, not a name


def _snapshot(data_dir: Path) -> set[str]:
    return {str(p.relative_to(data_dir)) for p in data_dir.rglob("*") if p.is_dir()}


def _named_routes(app) -> list[tuple[str, str, list[str]]]:
    """(method, path template, its parameters) of every documented route with a parameter in
    its path, and the UI's static files."""
    out = [("GET", "/static/{name}", ["name"])]
    for template, operations in app.openapi()["paths"].items():
        params = re.findall(r"\{(\w+)\}", template)
        if params:
            out += [(m.upper(), template, params) for m in operations if m != "parameters"]
    return out


def test_every_name_taking_route_refuses_a_newline_a_nul_and_a_slash(api):
    app = api.client.app
    routes = _named_routes(app)
    assert len(routes) >= 15  # every path with a name or id in it, each method
    before, jobs_before = _snapshot(api.settings.data_dir), api("GET", "/jobs").json()
    sent = 0
    for method, template, params in routes:
        for param in params:
            if param in GOOD:
                continue
            for bad in BAD:
                values = {p: GOOD.get(p, "abc") for p in params} | {param: quote(bad, safe="")}
                path = template.format(**values)
                kwargs = {"json": {}} if method in ("POST", "PATCH", "PUT") else {}
                headers = {"Tus-Resumable": "1.0.0"}
                response = api.client.request(
                    method,
                    path,
                    headers=headers | {"Authorization": f"Bearer {api.tokens['admin']}"},
                    **kwargs,
                )
                sent += 1
                assert response.status_code in (404, 405, 409, 412, 415, 422), (
                    method,
                    path,
                    response.status_code,
                    response.text,
                )
                if method != "HEAD":  # a HEAD answer has no body
                    assert "detail" in response.json(), (method, path)
    assert sent >= 3 * 15
    assert _snapshot(api.settings.data_dir) == before  # no folder made for a refused name
    assert api("GET", "/jobs").json() == jobs_before


@pytest.mark.parametrize("bad", BAD)
def test_bodies_naming_a_dataset_refuse_a_newline_a_nul_and_a_slash(api, bad):
    before = _snapshot(api.settings.data_dir)
    for method, path, body in (
        ("POST", "/training-jobs", {"dataset": bad}),
        ("PUT", "/retrain/policy", {"dataset": bad}),
        ("POST", f"/datasets/{quote(bad, safe='')}/versions", {}),
    ):
        response = api(method, path, json=body)
        # A slash in a path is another path: no route has it (404).
        expected = 404 if "%2F" in path else 422
        assert response.status_code == expected, (path, response.text)
    assert _snapshot(api.settings.data_dir) == before
    assert api("GET", "/jobs").json() == []


@pytest.mark.parametrize("bad", ["a\x00b", "a\nb"])
def test_a_token_name_refuses_control_characters(api, bad):
    response = api("POST", "/tokens", json={"role": "viewer", "name": bad})
    assert response.status_code == 422, response.text
