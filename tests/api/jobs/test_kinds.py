"""Job kinds and states: each kind has a request type, a handler and a lane; the jobs table
holds the enums' plain values and refuses, with what it holds, a kind or state it does not
know. On SQLite and, where configured, PostgreSQL."""

from __future__ import annotations

import threading

import pytest
import sqlalchemy as sa
from sqlalchemy.exc import StatementError

from api.jobs import queue
from api.jobs.dispatch import Dispatch
from api.jobs.models import Job, JobKind, JobState, UnknownValueError
from api.jobs.requests import REQUESTS, TrainJob, job_request
from api.jobs.scheduler import REQUEST_KINDS, RETRAIN_KINDS
from api.jobs.scoring import SCORE_KINDS
from api.services.workspace import Workspace


def test_every_kind_has_its_request_type_a_handler_and_one_lane():
    assert {kind: cls.kind for kind, cls in REQUESTS.items()} == {k: k for k in JobKind}
    # The constructor only keeps its arguments; the handlers are its bound methods.
    dispatch = Dispatch(object(), object(), threading.Event(), 0.1)  # type: ignore[arg-type]
    assert set(dispatch.handlers) == set(JobKind)
    lanes = [*REQUEST_KINDS, *RETRAIN_KINDS, *SCORE_KINDS]
    assert sorted(lanes) == sorted(JobKind)  # each kind in exactly one lane


def test_a_stored_job_holds_plain_strings_and_reads_back_as_enums(api_settings):
    ws = Workspace(api_settings)
    request = TrainJob("d", 1, {"epochs": 2})
    with ws.session() as session:
        job_id = queue.enqueue(session, request).id
    with ws.session() as session:
        stored = session.execute(sa.text("SELECT kind, state FROM jobs")).one()
        job = queue.require_job(session, job_id)
        assert (type(stored.kind), type(stored.state)) == (str, str)
        assert (stored.kind, stored.state) == ("train", "queued")
        assert (job.kind, job.state) == (JobKind.TRAIN, JobState.QUEUED)
        assert job_request(job.kind, job.params) == request
        assert queue.list_jobs(session, kind="no-such-kind") == []  # a free-text filter
        assert [j.id for j in queue.list_jobs(session, state="queued", kind="train")] == [job_id]
    ws.close()


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        (
            "state",
            "paused",
            r"unknown JobState 'paused' \(known: queued, running, succeeded, failed\)",
        ),
        ("kind", "rewind", r"unknown JobKind 'rewind' \(known: ingest, dataset_build, train,"),
    ],
)
def test_an_unknown_stored_kind_or_state_is_refused_with_what_it_holds(
    api_settings, column, value, message
):
    ws = Workspace(api_settings)
    row = {"kind": "train", "state": "queued"} | {column: value}
    with ws.session() as session:
        session.execute(
            sa.text(
                "INSERT INTO jobs (id, kind, key, state, progress, params, created_at, updated_at)"
                " VALUES ('j1', :kind, 'k', :state, 0, '{}', CURRENT_TIMESTAMP, CURRENT_TIMESTAMP)"
            ),
            row,
        )
    with ws.reader() as session, pytest.raises(UnknownValueError, match=message):
        session.get(Job, "j1")
    with ws.session() as session, pytest.raises(StatementError, match=message):
        session.add(
            Job(
                id="j2",
                key="k2",
                params={},
                **({"kind": "train", "state": "queued"} | {column: value}),
            )
        )
        session.flush()
    ws.close()
