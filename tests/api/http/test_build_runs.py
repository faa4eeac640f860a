"""A dataset build naming bad runs is refused at the request, not inside its job."""

from __future__ import annotations

import pytest

from tests.api.http.test_validation import run  # noqa: F401  (the fixture)


@pytest.mark.parametrize(
    ("runs", "loc"),
    [
        ([""], ["body", "runs", 0]),
        (["a" * 2000], ["body", "runs", 0]),
        (["ok", "x\n"], ["body", "runs", 1]),
    ],
)
def test_malformed_run_ids_are_a_422_that_does_not_echo_them(api, runs, loc):
    response = api("POST", "/datasets/panda/versions", json={"runs": runs})
    assert response.status_code == 422, response.text
    (error,) = response.json()["detail"]
    assert error["loc"] == loc
    assert "aaaa" not in response.text and len(response.text) < 400
    assert api("GET", "/jobs").json() == []


def test_unknown_runs_are_a_422_naming_a_few(api, run):  # noqa: F811
    missing = [f"{i:032x}" for i in range(5)]
    response = api("POST", "/datasets/panda/versions", json={"runs": [run["run_id"], *missing]})
    assert response.status_code == 422, response.text
    assert response.json()["detail"] == (
        f"no run {missing[0]}, {missing[1]}, {missing[2]} and 2 more: list the runs with GET /runs"
    )
    assert [j["kind"] for j in api("GET", "/jobs").json()] == ["ingest"]  # no build queued
    fine = api("POST", "/datasets/panda/versions", json={"runs": [run["run_id"]]})
    assert fine.status_code == 202, fine.text
