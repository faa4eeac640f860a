"""Input the schemas must refuse with a 422 (not a 500), on SQLite and PostgreSQL.

Non-finite numbers, lone surrogates, NUL characters, integers past 64 bits, an empty run list:
each once made the service answer 500, or store what it could not read back.
"""

from __future__ import annotations

import json

import pytest

INT64_MAX = 2**63 - 1


@pytest.fixture
def run(api, log_file, short_run) -> dict:
    with log_file.open("rb") as f:
        response = api("POST", "/runs", role="labeler", files={"file": (log_file.name, f)})
    assert response.status_code == 202, response.text
    job = api.wait(response.json()["job_id"])
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    return api("GET", f"/runs/{run_id}", role="viewer").json()


def post_raw(api, path: str, text: str, method: str = "POST", role: str = "admin"):
    return api(method, path, role=role, content=text, headers={"Content-Type": "application/json"})


def first_error(response) -> dict:
    assert response.status_code == 422, response.text
    return response.json()["detail"][0]


@pytest.mark.parametrize("number", ["NaN", "Infinity", "-Infinity"])
def test_non_finite_numbers_in_a_label_are_refused(api, run, number):
    body = f'{{"start_ns": {number}, "end_ns": 1, "label": "intentional_link5"}}'
    error = first_error(post_raw(api, f"/runs/{run['run_id']}/labels", body, role="labeler"))
    assert error["loc"] == ["body", "start_ns"]
    assert error["msg"] == "Input should be a valid integer"  # strict: no float for an integer


def test_a_lone_surrogate_is_refused(api, run):
    body = '{"start_ns": 0, "end_ns": 1, "label": "\\ud800"}'
    error = first_error(post_raw(api, f"/runs/{run['run_id']}/labels", body, role="labeler"))
    assert error["loc"] == ["body", "label"]
    assert "unable to parse raw data as a unicode string" in error["msg"]
    error = first_error(post_raw(api, "/tokens", '{"role": "viewer", "name": "\\ud800"}'))
    assert error["loc"] == ["body", "name"]
    assert "unable to parse raw data as a unicode string" in error["msg"]


def test_nul_characters_are_refused_before_the_database(api, run):
    error = first_error(post_raw(api, "/tokens", '{"role": "viewer", "name": "a\\u0000b"}'))
    assert error["msg"] == "Value error, text must not contain NUL characters"
    error = first_error(post_raw(api, "/datasets/panda/versions", '{"runs": ["\\u0000"]}'))
    assert error["loc"] == ["body", "runs", 0]  # not a run id (tests/api/http/test_build_runs.py)
    assert error["msg"].startswith("String should match pattern")


@pytest.mark.parametrize(
    ("name", "value", "message"),
    [
        ("start_ns", 2**63, "less than or equal to 9223372036854775807"),
        ("end_ns", 2**64, "less than or equal to 9223372036854775807"),
        ("start_ns", -(2**63) - 1, "greater than or equal to -9223372036854775808"),
    ],
)
def test_signal_times_past_64_bits_are_refused(api, run, name, value, message):
    response = api("GET", f"/runs/{run['run_id']}/signals?{name}={value}", role="viewer")
    assert message in first_error(response)["msg"]


def test_signal_times_at_the_64_bit_bounds_cover_the_whole_run(api, run):
    query = f"start_ns={-(2**63)}&end_ns={INT64_MAX}&max_points=100000"
    whole = api("GET", f"/runs/{run['run_id']}/signals?{query}", role="viewer")
    assert whole.status_code == 200, whole.text
    default = api("GET", f"/runs/{run['run_id']}/signals?max_points=100000", role="viewer").json()
    assert whole.json()["t_ns"] == default["t_ns"] and len(default["t_ns"]) > 1000


def test_label_times_past_64_bits_are_refused(api, run):
    body = {"start_ns": 2**63, "end_ns": 2**63 + 10, "label": "intentional_link5"}
    response = api("POST", f"/runs/{run['run_id']}/labels", role="labeler", json=body)
    assert first_error(response)["loc"] == ["body", "start_ns"]


def label_and_build(api, run: dict, short_run) -> dict:
    for item in short_run.truth:
        response = api("POST", f"/runs/{run['run_id']}/labels", role="labeler", json=item)
        assert response.status_code == 201, response.text
    response = api("POST", "/datasets/panda/versions", json={})
    assert response.status_code == 202, response.text
    return api.wait(response.json()["job_id"])


def test_dataset_window_limits_past_64_bits_are_refused(api, run, short_run):
    assert label_and_build(api, run, short_run)["state"] == "succeeded"
    response = api("GET", f"/datasets/panda/versions/1/windows?limit={2**63}", role="viewer")
    assert "less than or equal to 9223372036854775807" in first_error(response)["msg"]
    response = api("GET", f"/datasets/panda/versions/1/windows?limit={INT64_MAX}&format=json")
    assert response.status_code == 200, response.text


def test_dataset_build_options_are_validated(api, run):
    error = first_error(post_raw(api, "/datasets/panda/versions", '{"test_fraction": NaN}'))
    assert error["loc"] == ["body", "test_fraction"]
    assert error["msg"] == "Input should be a finite number"
    error = first_error(api("POST", "/datasets/panda/versions", json={"runs": []}))
    assert error["msg"] == "List should have at least 1 item after validation, not 0"
    error = first_error(api("POST", "/datasets/panda/versions", json={"seed": -1}))
    assert error["msg"] == "Input should be greater than or equal to 0"
    error = first_error(api("POST", "/datasets/panda/versions", json={"seed": False}))
    assert error["msg"] == "Input should be a valid integer"


def test_a_build_where_no_window_is_labelled_fails_with_the_reason(api, run):
    response = api("POST", "/datasets/panda/versions", json={"runs": [run["run_id"]]})
    assert response.status_code == 202, response.text
    job = api.wait(response.json()["job_id"])
    assert job["state"] == "failed"
    assert job["error"].startswith("no window is labelled under the majority policy (0 ambiguous")


def test_retrain_policy_numbers_are_finite_and_bounded(api):
    before = api("GET", "/retrain/policy", role="viewer").json()
    for text, field, message in [
        ('{"debounce_minutes": Infinity}', "debounce_minutes", "Input should be a finite number"),
        ('{"check_every_s": 1e308}', "check_every_s", "less than or equal to 3600"),
        ('{"check_every_s": NaN}', "check_every_s", "Input should be a finite number"),
        ('{"debounce_minutes": false}', "debounce_minutes", "Input should be a valid number"),
    ]:
        error = first_error(post_raw(api, "/retrain/policy", text, method="PUT"))
        assert error["loc"] == ["body", field] and message in error["msg"], error
    after = api("GET", "/retrain/policy", role="viewer")
    assert after.status_code == 200 and after.json() == before
    assert json.loads(after.text)["check_every_s"] == before["check_every_s"]


def test_a_body_that_is_not_utf8_is_invalid_input(api):
    response = api(
        "POST", "/tokens", content=b"\xff\xfe{", headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 422, response.text
    assert response.json()["detail"] == "the request body cannot be parsed"


def test_an_unsupported_method_lists_every_allowed_one(api, run):
    response = api("OPTIONS", f"/runs/{run['run_id']}/labels")
    assert response.status_code == 405
    assert response.headers["allow"] == "GET, POST"
    response = api("OPTIONS", "/retrain/policy")
    assert response.headers["allow"] == "GET, PUT"


def test_times_in_responses_carry_their_zone(api, run):
    body = {
        "start_ns": run["t_start_ns"],
        "end_ns": run["t_start_ns"] + 10**9,
        "label": "intentional_link5",
    }
    label = api("POST", f"/runs/{run['run_id']}/labels", role="labeler", json=body).json()
    assert label["created_at"].endswith(("Z", "+00:00")), label
    job = api("POST", "/datasets/panda/versions", json={}).json()
    record = api("GET", f"/jobs/{job['job_id']}", role="viewer").json()
    assert record["created_at"].endswith(("Z", "+00:00")), record
