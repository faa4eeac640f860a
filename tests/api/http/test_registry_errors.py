"""An MLflow that cannot be reached is a 503 with its reason, over HTTP and in the CLI, never
an empty registry ("no model", 404). Against a real tracking URI on a port nothing listens on;
MLflow's own retries run (bounded by contactlab's defaults), so each refusal takes seconds."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from api.http.app import create_app
from api.services.settings import Settings
from tests.conftest import Cli, free_port, make_tokens


@pytest.fixture
def unreachable(data_dir):
    port = free_port()  # bound and closed again: refused from now on
    settings = Settings(data_dir=data_dir, mlflow_uri=f"http://127.0.0.1:{port}")
    reason = f"the model registry (http://127.0.0.1:{port}) is unavailable: "
    return settings, reason + "[Errno 111] Connection refused"


def test_the_http_api_answers_503_with_the_reason(unreachable):
    settings, reason = unreachable
    tokens = make_tokens(settings)
    viewer = {"Authorization": f"Bearer {tokens['viewer']}"}
    with TestClient(create_app(settings, run_worker=False)) as client:
        for method, path, body in (
            ("GET", "/models", None),
            ("GET", "/models/contact-3class/versions", None),  # was a 404 "no model"
            ("POST", "/models/contact-3class/predict", {"windows": [[0.0] * 784]}),
        ):
            response = client.request(method, f"/api/v1{path}", headers=viewer, json=body)
            assert (response.status_code, response.json()) == (503, {"detail": reason}), path
        # The token is checked before the registry is opened: a bad one is still a 401.
        anonymous = client.get("/api/v1/models")
        assert anonymous.status_code == 401
        assert anonymous.headers["www-authenticate"] == "Bearer"


def test_the_cli_fails_with_the_reason(unreachable, data_dir, monkeypatch):
    settings, reason = unreachable
    monkeypatch.setenv("CONTACTLAB_MLFLOW_URI", str(settings.mlflow_uri))
    result = Cli(data_dir)("models", "list")
    assert result.exit_code == 1  # not the caller's input: exit 1, as a database that is down
    assert result.stderr.strip() == f"contactlab: failed: RegistryUnavailableError: {reason}"


def test_a_model_version_past_what_the_registry_stores_is_a_422_not_a_503(data_dir):
    # MLflow's version column is 32-bit on PostgreSQL, 64-bit on SQLite: a number past SQLite's
    # once overflowed ("Python int too large to convert to SQLite INTEGER") and was reported as a
    # registry outage. Past 2**31 - 1 no registry holds the version: the request is refused.
    settings = Settings(data_dir=data_dir)
    viewer = {"Authorization": f"Bearer {make_tokens(settings)['viewer']}"}
    too_big = 2**31
    with TestClient(create_app(settings, run_worker=False)) as client:
        for method, path, body in (
            ("GET", f"/models/m/versions/{too_big}/artifact", None),
            ("GET", f"/models/m/versions/{too_big}/plots/confusion", None),
            ("POST", "/models/m/predict", {"windows": [[0.0] * 784], "version": too_big}),
            ("POST", f"/models/m/predict?version={too_big}", {"windows": [[0.0] * 784]}),
        ):
            response = client.request(method, f"/api/v1{path}", headers=viewer, json=body)
            assert response.status_code == 422, (path, response.text)
        # The largest storable number is a well-formed request: no such version, a 404.
        largest = client.get(f"/api/v1/models/m/versions/{too_big - 1}/artifact", headers=viewer)
        assert largest.status_code == 404, largest.text
