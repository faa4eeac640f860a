"""The HTTP API end to end (in-process), on SQLite and PostgreSQL."""

from __future__ import annotations

import io
import json
import tarfile
import zipfile
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ingest.simulate import simulate_run, write_log


def upload(api, path: Path, role="labeler", **form):
    with path.open("rb") as f:
        return api("POST", "/runs", role=role, files={"file": (path.name, f)}, data=form)


def ingest(api, path: Path) -> dict:
    response = upload(api, path)
    assert response.status_code == 202, response.text
    job = api.wait(response.json()["job_id"])
    assert job["state"] == "succeeded", job
    (run_id,) = job["result"]["run_ids"]
    return api("GET", f"/runs/{run_id}", role="viewer").json()


def test_tokens_and_roles(api, log_file):
    assert api("GET", "/health", role=None).status_code == 200
    assert api("GET", "/runs", role=None).status_code == 401
    bad = api("GET", "/runs", role=None, headers={"Authorization": "Bearer nope"})
    assert bad.status_code == 401 and bad.json()["detail"] == "unknown token"
    refused = upload(api, log_file, role="viewer")
    assert refused.status_code == 403 and "labeler" in refused.json()["detail"]
    assert api("POST", "/tokens", role="labeler", json={"role": "admin"}).status_code == 403
    made = api("POST", "/tokens", role="admin", json={"role": "viewer", "name": "x"})
    assert made.status_code == 201
    other = api(
        "GET", "/runs", role=None, headers={"Authorization": f"Bearer {made.json()['token']}"}
    )
    assert other.status_code == 200


def test_upload_ingests_in_a_job_and_deduplicates(api, log_file, data_dir):
    first = upload(api, log_file).json()["job_id"]
    job = api.wait(first)
    assert job["state"] == "succeeded" and job["progress"] == 1.0
    assert upload(api, log_file).json()["job_id"] == first  # same bytes: same job
    stored = list((data_dir / "logs").iterdir())
    assert len(stored) == 1 and stored[0].name.endswith(".bag")
    (run,) = api("GET", "/runs", role="viewer").json()
    assert run["run_id"] == job["result"]["run_ids"][0]
    assert run["windows"] > 0 and run["quality"]["messages"] > 0


def rosbag2_archive(tmp_path: Path, kind: str, *, evil: bool = False) -> Path:
    folder = tmp_path / "bag2"
    if not folder.exists():
        write_log(simulate_run(3.0, seed=2), folder, "rosbag2")
    out = tmp_path / f"bag2-{evil}.{kind}"
    if kind == "zip":
        with zipfile.ZipFile(out, "w") as zf:
            for file in folder.iterdir():
                zf.write(file, f"bag2/{file.name}")
            if evil:
                zf.writestr("../../escape.txt", "gotcha")
    else:
        with tarfile.open(out, "w") as tf:
            tf.add(folder, arcname="bag2")
            if evil:
                info = tarfile.TarInfo("bag2/../../escape.txt")
                info.size = 6
                tf.addfile(info, io.BytesIO(b"gotcha"))
    return out


@pytest.mark.parametrize("kind", ["zip", "tar"])
def test_rosbag2_folder_as_archive(kind, api, tmp_path):
    run = ingest(api, rosbag2_archive(tmp_path, kind))
    assert run["format"] == "rosbag2" and run["windows"] > 0


@pytest.mark.parametrize("kind", ["zip", "tar"])
def test_archive_entries_escaping_their_folder_are_refused(kind, api, tmp_path, data_dir):
    response = upload(api, rosbag2_archive(tmp_path, kind, evil=True))
    assert response.status_code == 422
    assert "would escape its folder" in response.json()["detail"]
    assert not any((data_dir / "logs").iterdir())
    assert not (tmp_path / "escape.txt").exists() and not (data_dir / "escape.txt").exists()


def test_bad_uploads_get_4xx_and_nothing_is_kept(api, tmp_path, log_file, data_dir):
    garbage = tmp_path / "x.bag"
    garbage.write_bytes(b"definitely not a bag" * 100)
    response = upload(api, garbage)
    assert response.status_code == 422 and "not a ROS1 bag" in response.json()["detail"]
    truncated = tmp_path / "t.bag"
    truncated.write_bytes(log_file.read_bytes()[:50_000])
    response = upload(api, truncated)
    assert response.status_code == 422 and "not a readable ROS1 bag" in response.json()["detail"]
    assert not any((data_dir / "logs").iterdir())
    assert api("GET", "/runs", role="viewer").json() == []


def test_oversized_upload_is_refused_with_413(api_settings, tmp_path, log_file):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import Api, make_tokens

    small = api_settings.model_copy(update={"upload_limit_bytes": 10_000})
    with TestClient(create_app(small)) as client:
        api = Api(client, make_tokens(small), small)
        response = upload(api, log_file)
    assert response.status_code == 413 and "limit" in response.json()["detail"]
    assert not any((small.layout.logs_dir).iterdir())


def test_label_lifecycle_with_history(api, log_file):
    run = ingest(api, log_file)
    rid, t0 = run["run_id"], run["t_start_ns"]
    body = {"start_ns": t0 + 10**9, "end_ns": t0 + 2 * 10**9, "label": "intentional_link5"}
    created = api("POST", f"/runs/{rid}/labels", role="labeler", json=body)
    assert created.status_code == 201
    label = created.json()
    assert label["annotator"] == "labeler-user"
    again = api("POST", f"/runs/{rid}/labels", role="labeler", json=body)
    assert again.json()["label_id"] == label["label_id"]  # a retry changes nothing
    edited = api(
        "PATCH",
        f"/runs/{rid}/labels/{label['label_id']}",
        role="labeler",
        json={"label": "incidental_link6"},
    )
    assert edited.status_code == 200 and edited.json()["label"] == "incidental_link6"
    assert (
        api("DELETE", f"/runs/{rid}/labels/{label['label_id']}", role="labeler").status_code == 204
    )
    assert api("GET", f"/runs/{rid}/labels", role="viewer").json() == []
    history = api("GET", f"/runs/{rid}/labels/{label['label_id']}/history", role="viewer").json()
    assert [h["action"] for h in history] == ["create", "update", "delete"]
    assert [h["label"] for h in history] == [
        "intentional_link5",
        "incidental_link6",
        "incidental_link6",
    ]


def test_label_validation(api, log_file):
    run = ingest(api, log_file)
    rid, t0, t1 = run["run_id"], run["t_start_ns"], run["t_end_ns"]

    def post(start, end, label="non_contact"):
        return api(
            "POST",
            f"/runs/{rid}/labels",
            role="labeler",
            json={"start_ns": start, "end_ns": end, "label": label},
        )

    assert post(t0, t0 + 10**9, "bumped").status_code == 422
    empty = post(t0 + 10**9, t0 + 10**9)
    assert empty.status_code == 422 and "empty interval" in empty.json()["detail"]
    outside = post(t1 + 10**9, t1 + 2 * 10**9)
    assert outside.status_code == 422 and "outside run" in outside.json()["detail"]
    assert post(t0 + 10**9, t0 + 2 * 10**9).status_code == 201
    overlap = post(t0 + 15 * 10**8, t0 + 3 * 10**9, "incidental_link5")
    assert overlap.status_code == 409 and "overlaps label" in overlap.json()["detail"]
    same = post(t0 + 15 * 10**8, t0 + 3 * 10**9)
    assert same.status_code == 409 and "same label" in same.json()["detail"]
    assert post(t0 + 2 * 10**9, t0 + 3 * 10**9, "incidental_link5").status_code == 201  # touching
    assert (
        api(
            "POST",
            "/runs/nope/labels",
            role="labeler",
            json={"start_ns": 0, "end_ns": 1, "label": "non_contact"},
        ).status_code
        == 404
    )


def import_truth(api, run: dict, truth_path: Path) -> None:
    for item in json.loads(truth_path.read_text()):
        response = api("POST", f"/runs/{run['run_id']}/labels", role="labeler", json=item)
        assert response.status_code == 201, response.text


def test_dataset_versions_over_http(api, tmp_path):
    runs = []
    for seed in (1, 2, 3):
        path = tmp_path / f"r{seed}.bag"
        sim = simulate_run(12.0, seed=seed)
        write_log(sim, path, "rosbag1")
        run = ingest(api, path)
        for item in sim.truth:
            assert (
                api("POST", f"/runs/{run['run_id']}/labels", role="labeler", json=item).status_code
                == 201
            )
        runs.append(run)

    job_ids = []

    def build():
        response = api("POST", "/datasets/panda/versions", json={"seed": 4})
        assert response.status_code == 202, response.text
        job_ids.append(response.json()["job_id"])
        job = api.wait(job_ids[-1])
        assert job["state"] == "succeeded", job
        return job["result"]

    first = build()
    assert first["version"] == 1 and first["created"]
    assert api("POST", "/datasets/panda/versions", role="labeler", json={}).status_code == 403
    manifest = api("GET", "/datasets/panda/versions/1", role="viewer").json()
    assert manifest["inputs"]["label_revision"] > 0 and manifest["digest"] == first["digest"]
    test_runs, train_runs = manifest["runs_by_split"]["test"], manifest["runs_by_split"]["train"]
    assert len(test_runs) == 1 and not set(test_runs) & set(train_runs)  # split by run

    response = api(
        "GET", "/datasets/panda/versions/1/windows?split=test&format=arrow", role="viewer"
    )
    assert response.headers["content-type"] == "application/vnd.apache.arrow.stream"
    table = pa.ipc.open_stream(response.content).read_all()
    assert table.num_rows == manifest["splits"]["test"]
    assert set(table.column("run_id").to_pylist()) == set(test_runs)
    assert table.schema.field("features").type.list_size == 784
    page = api(
        "GET", "/datasets/panda/versions/1/windows?format=json&offset=5&limit=3", role="viewer"
    ).json()
    full = pq.read_table(
        io.BytesIO(
            api("GET", "/datasets/panda/versions/1/windows?format=parquet", role="viewer").content
        )
    )
    assert [r["t_start_ns"] for r in page] == full.column("t_start_ns").to_pylist()[5:8]
    np.testing.assert_allclose(page[0]["features"], full.column("features")[5].as_py())

    assert build() == first and job_ids[0] == job_ids[1]  # nothing changed: the same job
    from api.services.datasets import build_dataset
    from api.services.workspace import Workspace
    from dataset.versions import BuildRequest

    ws = Workspace(api.settings)
    again, created = build_dataset(ws, BuildRequest("panda", seed=4))
    ws.close()
    assert (again["version"], again["digest"], created) == (1, first["digest"], False)
    run = runs[0]
    extra = api("GET", f"/runs/{run['run_id']}/labels", role="viewer").json()[0]
    deleted = api("DELETE", f"/runs/{run['run_id']}/labels/{extra['label_id']}", role="labeler")
    assert deleted.status_code == 204, deleted.text
    second = build()
    assert second["version"] == 2 and second["digest"] != first["digest"], (second, first)
    old = api("GET", "/datasets/panda/versions/1", role="viewer").json()
    assert old["digest"] == first["digest"]  # old versions stay readable
    old_rows = pa.ipc.open_stream(
        api("GET", "/datasets/panda/versions/1/windows", role="viewer").content
    )
    assert old_rows.read_all().num_rows == manifest["windows"]
    assert [v["version"] for v in api("GET", "/datasets/panda/versions", role="viewer").json()] == [
        1,
        2,
    ]
    assert api("GET", "/datasets/nope/versions", role="viewer").status_code == 404
    assert api("GET", "/datasets/panda/versions/9", role="viewer").status_code == 404


def test_signals_downsample_but_keep_peaks(api, tmp_path):
    sim = simulate_run(20.0, seed=6)
    path = tmp_path / "s.bag"
    write_log(sim, path, "rosbag1")
    run = ingest(api, path)
    full = api("GET", f"/runs/{run['run_id']}/signals?max_points=100000", role="viewer").json()
    small = api("GET", f"/runs/{run['run_id']}/signals?max_points=200", role="viewer").json()
    assert not full["downsampled"] and small["downsampled"]
    covered = (run["windows"] - 1) * 14 + 28  # one segment: samples inside some window
    assert len(small["t_ns"]) <= 200 and len(full["t_ns"]) == covered
    assert np.all(np.diff(full["t_ns"]) == 5_000_000)
    for name in ("tau_ext_3", "e_2"):  # a contact's peak survives a 40x reduction
        assert max(small["channels"][name]) == pytest.approx(max(full["channels"][name]))
        assert min(small["channels"][name]) == pytest.approx(min(full["channels"][name]))
    start, end = run["t_start_ns"] + 10**9, run["t_start_ns"] + 2 * 10**9
    window = api(
        "GET", f"/runs/{run['run_id']}/signals?start_ns={start}&end_ns={end}", role="viewer"
    ).json()
    assert min(window["t_ns"]) >= start and max(window["t_ns"]) < end and len(window["t_ns"]) == 200


def test_run_windows_formats(api, log_file):
    run = ingest(api, log_file)
    arrow = pa.ipc.open_stream(
        api("GET", f"/runs/{run['run_id']}/windows", role="viewer").content
    ).read_all()
    parquet = pq.read_table(
        io.BytesIO(
            api("GET", f"/runs/{run['run_id']}/windows?format=parquet", role="viewer").content
        )
    )
    assert arrow.num_rows == parquet.num_rows == run["windows"]
    assert arrow.column("t_start_ns").to_pylist() == parquet.column("t_start_ns").to_pylist()


def test_start_up_fails_jobs_whose_lease_ran_out_and_leaves_live_ones(api_settings):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from api.jobs import queue
    from api.services.workspace import Workspace

    ws = Workspace(api_settings)
    with ws.session() as session:
        dead = queue.submit(session, "dataset_build", "k", {"name": "x"})
        live = queue.submit(session, "dataset_build", "k2", {"name": "y"})
        assert queue.claim_next(session, "dead-worker", lease_s=0).job_id == dead.id
        assert queue.claim_next(session, "live-worker", lease_s=600).job_id == live.id
    ws.close()
    tokens = make_tokens_for(api_settings)
    with TestClient(create_app(api_settings, run_worker=False)) as client:
        states = {
            job.id: client.get(
                f"/api/v1/jobs/{job.id}", headers={"Authorization": f"Bearer {tokens}"}
            ).json()
            for job in (dead, live)
        }
    assert states[dead.id]["state"] == "failed"
    assert "dead-worker stopped renewing its lease" in states[dead.id]["error"]
    assert (states[live.id]["state"], states[live.id]["error"]) == ("running", None)


def make_tokens_for(settings) -> str:
    from tests.conftest import make_tokens

    return make_tokens(settings)["viewer"]
