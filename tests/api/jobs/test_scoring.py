"""Predictions ready before they are asked for: the worker scores new runs and every run again
for a new champion, in its own lane; a run not scored yet answers 202 with the job."""

from __future__ import annotations

from pathlib import Path

import pytest

from api.cli.main import main
from api.jobs import cancellation, queue
from api.jobs.scoring import SCORE_KINDS, score_runs
from api.jobs.worker import Worker
from api.services.predictions import cached_segments, scored_runs
from api.services.settings import Settings
from api.services.training import registry_for, train_model
from api.services.workspace import Workspace
from ingest.simulate import simulate_run, write_log
from labeling import list_runs
from tests.api.jobs.test_jobs import client, labelled_dataset, wait_for
from trainer.train import TrainConfig

pytest.importorskip("torch")
MODEL = "contact-3class"
RECIPE = TrainConfig(arch="facenet", objective="ce", epochs=1, seed=0)


def champion(settings: Settings, tmp_path: Path) -> list[str]:
    """Three labelled runs and a champion trained on them (v1): the runs' ids."""
    labelled_dataset(settings, tmp_path, "source")
    ws = Workspace(settings)
    try:
        assert train_model(ws, "source", None, RECIPE)["champion"]
        with ws.reader() as session:
            return [r.run_id for r in list_runs(session)]
    finally:
        ws.close()


def score_jobs(ws: Workspace) -> list:
    with ws.reader() as session:
        return queue.list_jobs(session, kind="score")


def new_log(tmp_path: Path, seed: int) -> Path:
    path = tmp_path / f"new{seed}.mcap"
    write_log(simulate_run(8.0, seed=seed), path, "mcap")
    return path


def test_a_run_not_scored_yet_answers_202_with_one_job_until_a_worker_scores_it(
    api_settings, tmp_path
):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    run_id = champion(api_settings, tmp_path)[0]
    tokens = make_tokens(api_settings)
    viewer = {"Authorization": f"Bearer {tokens['viewer']}"}
    url = f"/api/v1/runs/{run_id}/predictions"
    with TestClient(create_app(api_settings, run_worker=False)) as http:
        first = http.get(url, headers=viewer)
        assert first.status_code == 202 and first.headers["Retry-After"] == "1"
        body = first.json()
        assert body | {"job_id": None} == {
            "model": MODEL,
            "version": 1,
            "run_id": run_id,
            "status": "scoring",
            "job_id": None,
            "state": "queued",
            "progress": 0.0,
        }
        assert http.get(url, headers=viewer).json()["job_id"] == body["job_id"]  # no second job
        listed = http.get("/api/v1/jobs", headers=viewer, params={"kind": "score"}).json()
        assert [j["id"] for j in listed] == [body["job_id"]]

        ws = http.app.state.workspace
        assert Worker(ws).run_one(SCORE_KINDS)  # the scoring lane's work, run here
        job = http.get(f"/api/v1/jobs/{body['job_id']}", headers=viewer).json()
        assert job["state"] == "succeeded", job
        assert job["result"] == {
            "model": MODEL,
            "version": 1,
            "runs": 1,
            "scored": 1,
            "already_scored": 0,
        }
        ready = http.get(url, headers=viewer)
        assert ready.status_code == 200 and ready.json()["version"] == 1
        assert ready.json()["segments"]
        assert http.get(url, headers=viewer).json() == ready.json()
        assert len(score_jobs(ws)) == 1  # served from the cache: nothing queued again
        assert http.get("/api/v1/runs/nope/predictions", headers=viewer).status_code == 404


def test_a_worker_start_queues_the_missing_scores_once(api_settings, tmp_path, cli):
    ids = champion(api_settings, tmp_path)
    # One more run, ingested from the command line while no server runs.
    env = (
        {"CONTACTLAB_DATABASE_URL": api_settings.database_url} if api_settings.database_url else {}
    )
    args = ["ingest", str(new_log(tmp_path, 40)), "--data-dir", str(api_settings.data_dir)]
    assert cli.runner.invoke(main, args, env=env, catch_exceptions=False).exit_code == 0
    ws = Workspace(api_settings)
    try:
        with ws.reader() as session:
            ids = [r.run_id for r in list_runs(session)]
        assert len(ids) == 4
        first, second = Worker(ws), Worker(ws)
        (job,) = first.scores.sweep()
        assert sorted(job.params["run_ids"]) == sorted(ids) and job.state == "queued"
        assert second.scores.sweep() == []  # a second worker: the runs are in that job
        with ws.session() as session:
            cancellation.cancel(session, queue.require_job(session, job.id), "the test")
        assert first.scores.sweep() == []  # its own job failed: not again on every look
        (again,) = second.scores.sweep()  # held no more: queued again, once
        assert again.id != job.id and second.scores.sweep() == []
        assert Worker(ws).run_one(SCORE_KINDS)
        assert scored_runs(ws.tables, MODEL, 1) == set(ids)
        assert Worker(ws).scores.sweep() == []  # a third: all are scored
        jobs = {j.id: (j.state, (j.result or {}).get("scored")) for j in score_jobs(ws)}
        assert jobs == {job.id: ("failed", None), again.id: ("succeeded", 4)}
    finally:
        ws.close()


def test_a_real_worker_scores_a_new_run_and_serves_it_from_the_cache(
    api_settings, tmp_path, live_server
):
    from tests.ui.browser import upload

    champion(api_settings, tmp_path)
    base, tokens = live_server
    ws = Workspace(api_settings)
    try:
        run_id = upload(base, tokens["labeler"], new_log(tmp_path, 41))

        # Nobody asks for its predictions: the worker scores the run by itself.
        def scored() -> bool:  # by a job that has finished (it writes, then records)
            stored = run_id in scored_runs(ws.tables, MODEL, 1)
            return stored and all(j.state == "succeeded" for j in score_jobs(ws))

        wait_for(scored, timeout=300)
        cache = ("predictions", MODEL, "v1", run_id)
        written = ws.tables.table(*cache).version()
        jobs = len(score_jobs(ws))
        api = client(base, tokens["viewer"])
        first = api.get(f"/runs/{run_id}/predictions")
        assert first.status_code == 200, first.text  # at its first request
        assert first.json()["version"] == 1 and first.json()["segments"]
        assert api.get(f"/runs/{run_id}/predictions").json() == first.json()
        assert ws.tables.table(*cache).version() == written  # read, not scored again
        assert len(score_jobs(ws)) == jobs
        listed = api.get("/jobs", params={"kind": "score"}).json()
        assert listed and all(j["state"] == "succeeded" and j["progress"] == 1.0 for j in listed)
    finally:
        ws.close()


def test_a_new_champion_queues_rescoring_and_the_old_versions_job_stops(
    api_settings, tmp_path, live_server
):
    ids = champion(api_settings, tmp_path)
    base, tokens = live_server
    ws = Workspace(api_settings)
    try:
        wait_for(lambda: scored_runs(ws.tables, MODEL, 1) == set(ids), timeout=300)
        registry = registry_for(api_settings)
        second = train_model(
            ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=1, seed=1)
        )
        if not second["champion"]:  # the gate kept v1: promote by hand, as an admin may
            registry.promote(MODEL, 2, "by hand, for the test")
        wait_for(lambda: scored_runs(ws.tables, MODEL, 2) == set(ids), timeout=300)
        rescored = [j for j in score_jobs(ws) if j.params["version"] == 2]
        assert len(rescored) == 1 and sorted(rescored[0].params["run_ids"]) == sorted(ids)
        api = client(base, tokens["viewer"])
        answer = api.get(f"/runs/{ids[0]}/predictions")
        assert answer.status_code == 200 and answer.json()["version"] == 2
        # A job for v1 that comes to its runs after v2 was promoted scores none of them.
        from api.jobs.requests import ScoreJob

        stale = ScoreJob(MODEL, 1, tuple(ids), attempt=9)
        result = score_runs(ws, stale, lambda *_: None, lambda: None)
        assert result == {
            "model": MODEL,
            "version": 1,
            "runs": 3,
            "superseded_by": 2,
            "scored": 0,
            "already_scored": 0,
        }
        assert cached_segments(ws.tables, MODEL, 2, ids[0]) is not None
    finally:
        ws.close()
