"""A damaged table is reported as such (503 with the reason, no server path), and data files a
killed writer left behind are removed by the next write to that table."""

from __future__ import annotations

import shutil
import uuid
from pathlib import Path

import pytest
from deltalake import DeltaTable

from dataset.commits import remove_orphans


@pytest.fixture
def run(api, log_file, short_run) -> dict:
    with log_file.open("rb") as f:
        response = api("POST", "/runs", role="labeler", files={"file": (log_file.name, f)})
    job = api.wait(response.json()["job_id"])
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    for item in short_run.truth:
        assert api("POST", f"/runs/{run_id}/labels", role="labeler", json=item).status_code == 201
    return api("GET", f"/runs/{run_id}", role="viewer").json()


def committed_files(table: Path) -> list[Path]:
    return [Path(uri.removeprefix("file://")) for uri in DeltaTable(str(table)).file_uris()]


def assert_damage_reported(response, reason: str, data_dir: Path) -> None:
    assert response.status_code == 503, response.text
    detail = response.json()["detail"]
    assert detail.startswith(f"the {reason}"), detail
    assert detail.endswith("restore it from a backup"), detail
    assert str(data_dir) not in detail and "/tmp" not in detail, detail


@pytest.mark.parametrize(
    ("table", "route"), [("windows", "windows"), ("signals/{run_id}", "signals")]
)
def test_a_deleted_data_file_is_a_503_naming_the_file(api, run, data_dir, table, route):
    parts = committed_files(data_dir / "tables" / table.format(run_id=run["run_id"]))
    parts[0].unlink()
    response = api("GET", f"/runs/{run['run_id']}/{route}", role="viewer")
    assert_damage_reported(response, f"{route} table is damaged: a data file", data_dir)
    assert parts[0].name in response.json()["detail"]


def test_a_corrupt_delta_log_is_a_503(api, run, data_dir):
    assert build(api)["state"] == "succeeded"
    log = data_dir / "tables" / "datasets" / "panda" / "_delta_log"
    (last,) = sorted(log.glob("*.json"))
    last.write_text("{not json")
    response = api("GET", "/datasets", role="viewer")
    assert_damage_reported(
        response, "datasets/panda table is damaged: its transaction log cannot be read", data_dir
    )
    assert "Json error" in response.json()["detail"]
    windows_log = data_dir / "tables" / "windows" / "_delta_log"
    sorted(windows_log.glob("*.json"))[-1].write_text("garbage")
    response = api("GET", f"/runs/{run['run_id']}/windows", role="viewer")
    assert_damage_reported(response, "windows table is damaged", data_dir)


def build(api, **body) -> dict:
    response = api("POST", "/datasets/panda/versions", json=body)
    assert response.status_code == 202, response.text
    return api.wait(response.json()["job_id"])


def test_files_a_killed_build_left_are_removed_by_the_next_build(api, run, data_dir):
    assert build(api)["state"] == "succeeded"
    table = data_dir / "tables" / "datasets" / "panda"
    (committed,) = committed_files(table)
    # What a build killed between writing its data file and committing leaves behind.
    orphan = table / f"part-00000-{uuid.uuid4()}-c000.snappy.parquet"
    shutil.copyfile(committed, orphan)
    assert build(api, seed=7)["state"] == "succeeded"
    assert not orphan.exists()
    assert committed.exists()  # version 1's file: time travel still reads it
    old = api("GET", "/datasets/panda/versions/1/windows?format=json", role="viewer")
    assert old.status_code == 200 and len(old.json()) > 0


def test_orphan_removal_keeps_every_committed_version(api, run, data_dir):
    assert build(api)["state"] == "succeeded"
    assert build(api, seed=7)["state"] == "succeeded"
    table = data_dir / "tables" / "datasets" / "panda"
    files = set(table.glob("*.parquet"))
    assert len(files) == 2  # each version (an overwrite) has its own file
    assert remove_orphans(table) == []
    assert set(table.glob("*.parquet")) == files
