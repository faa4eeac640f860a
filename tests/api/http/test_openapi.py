"""The spec as a generated client sees it: named operations, tags, content types, and per
operation exactly the errors it can return, each one reached here by a real request.

(The other direction, no status outside the spec, is Schemathesis' status-code check in
``test_fuzz.py``.)
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from api.http.app import create_app
from api.http.schemas import PREDICT_BODY_LIMIT_BYTES
from api.services import resumable
from api.services.settings import Settings
from tests.conftest import Api, make_tokens

# What INTERFACE.md and generated clients call each operation.
OPERATIONS = {
    ("get", "/health"): "getHealth",
    ("get", "/labels"): "listLabelNames",
    ("get", "/runs"): "listRuns",
    ("post", "/runs"): "uploadRun",
    ("get", "/runs/{run_id}"): "getRun",
    ("get", "/runs/{run_id}/signals"): "getSignals",
    ("get", "/runs/{run_id}/labels"): "listLabels",
    ("post", "/runs/{run_id}/labels"): "createLabel",
    ("patch", "/runs/{run_id}/labels/{label_id}"): "updateLabel",
    ("delete", "/runs/{run_id}/labels/{label_id}"): "deleteLabel",
    ("get", "/runs/{run_id}/labels/{label_id}/history"): "getLabelHistory",
    ("get", "/runs/{run_id}/windows"): "getRunWindows",
    ("get", "/runs/{run_id}/predictions"): "listRunPredictions",
    ("get", "/runs/{run_id}/suggestions"): "listRunSuggestions",
    ("get", "/suggestions"): "listSuggestions",
    ("get", "/jobs"): "listJobs",
    ("get", "/jobs/{job_id}"): "getJob",
    ("post", "/jobs/{job_id}/cancel"): "cancelJob",
    ("get", "/datasets"): "listDatasets",
    ("post", "/datasets/{name}/versions"): "createDatasetVersion",
    ("get", "/datasets/{name}/versions"): "listDatasetVersions",
    ("get", "/datasets/{name}/versions/{version}"): "getDatasetVersion",
    ("get", "/datasets/{name}/versions/{version}/windows"): "getDatasetWindows",
    ("post", "/training-jobs"): "createTrainingJob",
    ("get", "/models"): "listModels",
    ("get", "/models/{name}/versions"): "listModelVersions",
    ("get", "/models/{name}/champion"): "getChampion",
    ("get", "/models/{name}/versions/{version}/artifact"): "getArtifact",
    ("get", "/models/{name}/versions/{version}/plots/{plot}"): "getPlot",
    ("post", "/models/{name}/predict"): "predict",
    ("post", "/models/{name}/versions/{version}/calibrations"): "createCalibration",
    ("get", "/retrain/policy"): "getRetrainPolicy",
    ("put", "/retrain/policy"): "updateRetrainPolicy",
    ("get", "/retrain/history"): "listRetrains",
    ("get", "/tokens"): "listTokens",
    ("post", "/tokens"): "createToken",
    ("post", "/tokens/{token_id}/revoke"): "revokeToken",
    ("options", "/uploads"): "tusOptions",
    ("post", "/uploads"): "createUpload",
    ("head", "/uploads/{upload_id}"): "uploadOffset",
    ("patch", "/uploads/{upload_id}"): "appendUpload",
    ("get", "/uploads/{upload_id}"): "getUpload",
    ("delete", "/uploads/{upload_id}"): "deleteUpload",
}
BODY_LIMIT = 16 << 10
NOT_A_NAME = "-x"  # a name or id begins with a letter or digit: refused by its pattern
TUS = {"Tus-Resumable": "1.0.0"}
UPLOAD_BYTES = 100  # of the resumable upload the probes append to
WINDOW = [0.0] * 784


@pytest.fixture
def served(tmp_path: Path, log_file: Path):
    """An app with small body and upload limits, one ingested run with two labels, and a
    finished job: (Api, run id, label ids, job id, spec)."""
    settings = Settings(
        data_dir=tmp_path / "data",
        body_limit_bytes=BODY_LIMIT,
        upload_limit_bytes=log_file.stat().st_size + 4096,
    )
    tokens = make_tokens(settings)
    with TestClient(create_app(settings)) as client:
        api = Api(client, tokens, settings)
        job = api("POST", "/runs", files={"file": ("a.bag", log_file.read_bytes())}).json()
        done = api.wait(job["job_id"])
        (run_id,) = done["result"]["run_ids"]
        run = api("GET", f"/runs/{run_id}").json()
        t0 = run["t_start_ns"]
        labels = [
            api("POST", f"/runs/{run_id}/labels", json=interval).json()["label_id"]
            for interval in (
                {"start_ns": t0, "end_ns": t0 + 10**9, "label": "non_contact"},
                {"start_ns": t0 + 2 * 10**9, "end_ns": t0 + 3 * 10**9, "label": "non_contact"},
            )
        ]
        created = api("POST", "/uploads", headers=TUS | {"Upload-Length": str(UPLOAD_BYTES)})
        upload = created.headers["Location"].rsplit("/", 1)[1]
        ids = {"run": run_id, "labels": labels, "job": job["job_id"], "upload": upload}
        yield api, ids, client.get("/openapi.json").json()


def test_every_operation_has_its_name_and_a_tag(served) -> None:
    *_, spec = served
    found = {
        (method, path.removeprefix("/api/v1")): op
        for path, ops in spec["paths"].items()
        for method, op in ops.items()
    }
    assert {key: op["operationId"] for key, op in found.items()} == OPERATIONS
    assert all(op.get("tags") for op in found.values())
    assert all(re.fullmatch(r"[a-z]+(?:[A-Z][a-z]+)*", name) for name in OPERATIONS.values())


def test_png_artifact_and_window_responses_say_their_content_types(served) -> None:
    *_, spec = served
    paths = spec["paths"]
    plot = paths["/api/v1/models/{name}/versions/{version}/plots/{plot}"]["get"]
    assert list(plot["responses"]["200"]["content"]) == ["image/png"]
    artifact = paths["/api/v1/models/{name}/versions/{version}/artifact"]["get"]
    assert list(artifact["responses"]["200"]["content"]) == ["application/octet-stream"]
    formats = {p["name"]: p for p in artifact["parameters"]}["format"]["schema"]
    assert formats["enum"] == ["torchscript", "onnx"]
    windows = paths["/api/v1/runs/{run_id}/windows"]["get"]["responses"]["200"]["content"]
    assert set(windows) == {
        "application/vnd.apache.arrow.stream",
        "application/vnd.apache.parquet",
        "application/json",
    }


def test_a_409_carries_the_conflicting_label(served) -> None:
    api, ids, _ = served
    run_id, (first, _second) = ids["run"], ids["labels"]
    mine = api("GET", f"/runs/{run_id}/labels").json()[0]
    assert mine["label_id"] == first
    overlap = {
        "start_ns": mine["start_ns"] + 1,
        "end_ns": mine["end_ns"] + 1,
        "label": "non_contact",
    }
    response = api("POST", f"/runs/{run_id}/labels", json=overlap, role="labeler")
    assert response.status_code == 409
    body = response.json()
    assert isinstance(body["detail"], str) and first in body["detail"]
    assert body["conflict"] == {
        "label_id": first,
        "start_ns": mine["start_ns"],
        "end_ns": mine["end_ns"],
        "label": "non_contact",
    }


def probes(ids: dict) -> dict[str, dict[int, dict]]:
    """Per operation, a request that must get each domain error (404, 409, 412, 413, 415,
    422): the path's values (any harmless one where left out), headers, query or body."""
    run, (one, two), job, upload = ids["run"], ids["labels"], ids["job"], ids["upload"]
    window = {"windows": [WINDOW]}
    patch = TUS | {"Content-Type": "application/offset+octet-stream", "Upload-Offset": "0"}
    old = {"headers": {"Tus-Resumable": "0.2.2"}}  # another protocol version: 412
    return {
        "createUpload": {
            412: {"headers": {"Tus-Resumable": "0.2.2", "Upload-Length": "10"}},
            413: {"headers": TUS | {"Upload-Length": str(10**15)}},
            422: {"headers": TUS | {"Upload-Length": "ten"}},
        },
        "uploadOffset": {
            404: {"headers": TUS},
            412: {"upload_id": upload} | old,
            422: {"upload_id": NOT_A_NAME, "headers": TUS},
        },
        "appendUpload": {
            404: {"headers": patch, "content": b"x"},
            409: {"upload_id": upload, "headers": patch | {"Upload-Offset": "5"}, "content": b"x"},
            412: {"upload_id": upload} | old,
            413: {"upload_id": upload, "headers": patch, "content": b"x" * (UPLOAD_BYTES + 1)},
            415: {"upload_id": upload, "headers": patch | {"Content-Type": "text/plain"}},
            422: {"upload_id": upload, "headers": patch | {"Upload-Offset": "x"}},
        },
        "getUpload": {404: {}, 422: {"upload_id": NOT_A_NAME}},
        "deleteUpload": {
            404: {"headers": TUS},
            409: {"upload_id": upload, "headers": TUS, "locked": True},
            412: {"upload_id": upload} | old,
            422: {"upload_id": NOT_A_NAME, "headers": TUS},
        },
        "uploadRun": {422: {"files": {"file": ("a.bag", b"not a log")}}},
        "getRun": {404: {"run_id": "nope"}, 422: {"run_id": NOT_A_NAME}},
        "getSignals": {404: {"run_id": "nope"}, 422: {"params": {"max_points": 1}}},
        "listLabels": {404: {"run_id": "nope"}, 422: {"params": {"format": "xml"}}},
        "createLabel": {
            404: {"run_id": "nope", "json": {"start_ns": 0, "end_ns": 1, "label": "non_contact"}},
            409: {"run_id": run, "overlap": one},
            422: {"json": {"start_ns": 0, "end_ns": 1, "label": "bogus"}},
        },
        "updateLabel": {
            404: {"run_id": run, "label_id": "nope", "json": {"label": "non_contact"}},
            409: {"run_id": run, "label_id": two, "overlap": one},
            422: {"json": {"label": "bogus"}},
        },
        "deleteLabel": {404: {"run_id": run, "label_id": "nope"}, 422: {"label_id": NOT_A_NAME}},
        "getLabelHistory": {
            404: {"run_id": run, "label_id": "nope"},
            422: {"label_id": NOT_A_NAME},
        },
        "getRunWindows": {404: {"run_id": "nope"}, 422: {"params": {"format": "csv"}}},
        "listRunPredictions": {404: {"run_id": "nope"}, 422: {"params": {"start_ns": "x"}}},
        "listRunSuggestions": {  # this service has no champion: nothing to rank by
            404: {"run_id": "nope"},
            409: {"run_id": run},
            422: {"params": {"limit": 0}},
        },
        "listSuggestions": {409: {}, 422: {"params": {"limit": 0}}},
        "listJobs": {422: {"params": {"state": "bogus"}}},
        "getJob": {404: {"job_id": "nope"}, 422: {"job_id": NOT_A_NAME}},
        "cancelJob": {
            404: {"job_id": "nope"},
            409: {"job_id": job},
            422: {"job_id": NOT_A_NAME},
        },
        "createDatasetVersion": {422: {"json": {"policy": "vote"}}},
        "listDatasetVersions": {404: {"name": "nope"}, 422: {"name": NOT_A_NAME}},
        "getDatasetVersion": {404: {"name": "nope", "version": 1}, 422: {"version": "x"}},
        "getDatasetWindows": {404: {"name": "nope", "version": 1}, 422: {"version": "x"}},
        "createTrainingJob": {404: {"json": {"dataset": "nope"}}, 422: {"json": {"epochs": 0}}},
        "listModelVersions": {404: {"name": "nope"}, 422: {"name": NOT_A_NAME}},
        "getChampion": {404: {"name": "nope"}, 422: {"name": NOT_A_NAME}},
        "getArtifact": {404: {"name": "nope", "version": 1}, 422: {"version": "x"}},
        "getPlot": {404: {"name": "nope", "version": 1, "plot": "x.png"}, 422: {"version": "x"}},
        "predict": {404: {"name": "nope", "json": window}, 422: {"json": {"windows": []}}},
        "createCalibration": {
            404: {"name": "nope", "json": {"run_id": "nope"}},
            422: {"name": NOT_A_NAME, "json": {"run_id": "nope"}},
        },
        "updateRetrainPolicy": {422: {"json": {"min_new_windows": 0}}},
        "createToken": {422: {"json": {"role": "root"}}},
        "revokeToken": {404: {"token_id": "nope"}, 422: {"token_id": NOT_A_NAME}},
    }


def test_every_documented_error_of_every_operation_is_reached(served) -> None:
    """401 without a token, 403 with a viewer's, 413 past the body limit, and the domain
    errors by the probes; an operation documents exactly those it was shown to reach."""
    api, ids, spec = served
    table = probes(ids)
    standing = {i["label_id"]: i for i in api("GET", f"/runs/{ids['run']}/labels").json()}
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            name = op["operationId"]
            documented = {int(code) for code in op["responses"] if code[0] == "4"}
            reached: dict[int, int] = {}
            secured = bool(op.get("security"))
            if secured:
                reached[401] = call(api, method, path, {}, role=None).status_code
                reached[403] = call(api, method, path, {}, role="viewer").status_code
            if "requestBody" in op:
                reached[413] = call(api, method, path, {"big": True}).status_code
            for status, probe in table.get(name, {}).items():
                if "overlap" in probe:  # a copy of a stored interval, shifted into it
                    other = standing[probe["overlap"]]
                    shifted = {"start_ns": other["start_ns"] + 1, "end_ns": other["end_ns"] + 1}
                    probe = probe | {"json": shifted | {"label": "non_contact"}}
                reached[status] = call(api, method, path, probe).status_code
            hits = {status for status, got in reached.items() if got == status}
            assert hits == documented, (name, reached, sorted(documented))


def call(api: Api, method: str, path: str, probe: dict, role: str | None = "admin"):
    """One request: path values from the probe (else harmless ones), its headers, query and
    body; ``locked``: while another writer holds the upload's lock."""
    values = {"version": 1} | {k: v for k, v in probe.items() if isinstance(v, str | int)}
    url = re.sub(r"\{(\w+)\}", lambda m: str(values.get(m[1], "nope")), path)
    kwargs = {"params": probe.get("params"), "headers": dict(probe.get("headers", {}))}
    if probe.get("locked"):
        found = resumable.find(api.settings.layout.logs_dir, probe["upload_id"])
        with resumable.patching(found):
            return call(api, method, path, probe | {"locked": False}, role)
    if probe.get("big"):
        kwargs["content"] = b'{"x": "' + b"y" * BODY_LIMIT + b'"}'
        kwargs["headers"] |= {"Content-Type": "application/json"}
        if path.endswith("/runs") and method == "post":
            kwargs = {"files": {"file": ("a.bag", b"\0" * (api.settings.upload_limit_bytes + 1))}}
        if path.endswith("/predict"):  # its own limit: 4,096 windows as JSON
            kwargs["content"] = b" " * (PREDICT_BODY_LIMIT_BYTES + 1)
    elif "content" in probe:
        kwargs["content"] = probe["content"]
    elif "files" in probe:
        kwargs["files"] = probe["files"]
    elif "json" in probe:
        kwargs["json"] = probe["json"]
    elif method in ("post", "put", "patch"):
        kwargs["json"] = {}
    return api(method.upper(), url.removeprefix("/api/v1"), role=role, **kwargs)
