"""A label PATCH that changes nothing appends nothing."""

from __future__ import annotations

import pytest

from tests.api.http.test_validation import run  # noqa: F401  (the fixture)


@pytest.mark.parametrize(
    "change", [{}, {"label": None}, {"start_ns": None, "end_ns": None}, "same"]
)
def test_a_patch_that_changes_nothing_appends_no_revision(api, run, change):  # noqa: F811
    start = run["t_start_ns"]
    made = api(
        "POST",
        f"/runs/{run['run_id']}/labels",
        role="labeler",
        json={"start_ns": start, "end_ns": start + 10**9, "label": "intentional_link5"},
    )
    assert made.status_code == 201, made.text
    label = made.json()
    if change == "same":
        change = {k: label[k] for k in ("start_ns", "end_ns", "label")}
    path = f"/runs/{run['run_id']}/labels/{label['label_id']}"
    patched = api("PATCH", path, role="labeler", json=change)
    assert patched.status_code == 200, patched.text
    assert patched.json() == label  # the standing interval, its revision unchanged
    history = api("GET", f"{path}/history", role="viewer").json()
    assert [r["action"] for r in history] == ["create"]
    changed = api("PATCH", path, role="labeler", json={"label": "non_contact"})
    assert changed.json()["revision"] == label["revision"] + 1  # a real change still appends
