"""Label suggestions: unlabelled stretches ranked by the champion's uncertainty, per run and
across runs, over HTTP with roles; the predictions they rank are the cached ones."""

from __future__ import annotations

import json
from pathlib import Path

import pyarrow as pa
import pytest

from api.jobs.scoring import SCORE_KINDS
from api.jobs.worker import Worker
from api.services.ingest import ingest_path
from api.services.predictions import SCHEMA
from api.services.settings import Settings
from api.services.suggestions import MIN_STRETCH_NS, ranked, unlabelled_stretches
from api.services.training import train_model
from api.services.workspace import Workspace
from dataset.commits import atomic_write
from dataset.schema import CLASSES_3
from ingest.simulate import simulate_run, write_log
from labeling import Interval, Run
from tests.api.jobs.test_jobs import labelled_dataset
from trainer.train import TrainConfig

S = 1_000_000_000
MODEL = "contact-3class"


def segments(run_id: str, rows: list[tuple[float, float, str, float]], version: int = 1):
    """A predictions cache table of (start s, end s, class, mean top probability) rows."""
    m = len(rows)
    return pa.table(
        {
            "model": [MODEL] * m,
            "version": pa.array([version] * m, pa.int32()),
            "run_id": [run_id] * m,
            "classes": [json.dumps(list(CLASSES_3))] * m,
            "t_start_ns": pa.array([int(a * S) for a, *_ in rows], pa.int64()),
            "t_end_ns": pa.array([int(b * S) for _, b, *_ in rows], pa.int64()),
            "predicted": [c for *_, c, _ in rows],
            "confidence": [p for *_, p in rows],
            "windows": pa.array([10] * m, pa.int32()),
        },
        schema=SCHEMA,
    )


def label(run_id: str, a: float, b: float) -> Interval:
    from datetime import UTC, datetime

    record = {"label_id": "l", "annotator": "me", "revision": 1, "created_at": datetime.now(UTC)}
    return Interval(run_id, int(a * S), int(b * S), "non_contact", **record)


def spans(found: list[dict]) -> list[tuple[float, float]]:
    return [(s["start_ns"] / S, s["end_ns"] / S) for s in found]


def test_unsure_stretches_rank_above_sure_ones_and_labelled_ones_never_appear():
    table = segments(
        "r",
        [
            (0, 4, "non_contact", 0.97),  # sure
            (4, 5, "collision", 0.41),  # unsure: first
            (5, 9, "non_contact", 0.90),
            (9, 10, "intentional", 0.55),  # labelled: never suggested
            (10, 14, "non_contact", 0.60),  # half labelled: the rest remains
        ],
    )
    labels = [label("r", 9, 10), label("r", 12, 20), label("other-run", 0, 20)]
    found = ranked(unlabelled_stretches("r", table, labels), limit=10)
    assert spans(found) == [(4, 5), (10, 12), (5, 9), (0, 4)]
    assert [s["predicted"] for s in found] == ["collision"] + ["non_contact"] * 3
    assert [s["score"] for s in found] == pytest.approx([0.59, 0.40, 0.10, 0.03])
    assert set(found[0]) == {"run_id", "start_ns", "end_ns", "score", "predicted"}
    assert ranked(unlabelled_stretches("r", table, labels), limit=2) == found[:2]


def test_the_list_takes_the_predicted_classes_in_turn_each_most_uncertain_first():
    # By score alone the three unsure collision seconds would fill the top three.
    table = segments(
        "r",
        [
            (0, 1, "collision", 0.40),
            (1, 6, "non_contact", 0.70),
            (6, 7, "collision", 0.45),
            (7, 12, "non_contact", 0.90),
            (12, 13, "collision", 0.50),
            (13, 14, "intentional", 0.80),
        ],
    )
    found = ranked(unlabelled_stretches("r", table, []), limit=10)
    assert [(s["predicted"], s["score"]) for s in found] == [
        ("collision", pytest.approx(0.60)),  # the most uncertain of all leads every turn
        ("non_contact", pytest.approx(0.30)),  # then the other classes by their best stretch
        ("intentional", pytest.approx(0.20)),
        ("collision", pytest.approx(0.55)),  # each class's second
        ("non_contact", pytest.approx(0.10)),
        ("collision", pytest.approx(0.50)),  # the classes left over
    ]
    top = ranked(unlabelled_stretches("r", table, []), limit=3)
    assert {s["predicted"] for s in top} == set(CLASSES_3)  # a top three covers every class


def test_across_runs_the_classes_take_turns_over_every_runs_stretches():
    a = segments("a", [(0, 1, "collision", 0.30), (1, 9, "non_contact", 0.95)])
    b = segments("b", [(0, 1, "collision", 0.35), (1, 9, "non_contact", 0.60)])
    found = ranked(unlabelled_stretches("a", a, []) + unlabelled_stretches("b", b, []), 10)
    assert [(s["run_id"], s["predicted"]) for s in found] == [
        ("a", "collision"),
        ("b", "non_contact"),  # b's non_contact is less sure than a's
        ("b", "collision"),
        ("a", "non_contact"),
    ]


def test_a_segment_cut_by_labels_leaves_its_pieces_but_no_slivers():
    table = segments("r", [(0, 10, "collision", 0.5)])
    edge = MIN_STRETCH_NS / S / 2  # a label that stops just short of the segment's end
    labels = [label("r", 2, 3), label("r", 2.5, 4), label("r", 6.5, 10 - edge)]
    found = ranked(unlabelled_stretches("r", table, labels), limit=10)
    assert spans(found) == [(4, 6.5), (0, 2)]  # longer first among equals; the sliver is gone


def unlabelled_run(ws: Workspace, folder: Path, seed: int, seconds: float = 12.0) -> Run:
    path = folder / f"unlabelled{seed}.bag"
    write_log(simulate_run(seconds, seed=seed), path, "rosbag1")
    (outcome,) = ingest_path(ws, path)
    return outcome.run


def cache(ws: Workspace, table: pa.Table, run_id: str, version: int = 1) -> None:
    """Stores constructed predictions where the service keeps the champion's."""
    parts = ("predictions", MODEL, f"v{version}", run_id)
    atomic_write(ws.tables, parts, table.to_batches(), SCHEMA, mode="overwrite")


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A small champion trained on three labelled runs, three unlabelled runs, an app."""
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    root = tmp_path_factory.mktemp("suggestions")
    settings = Settings(data_dir=root / "data")
    labelled_dataset(settings, root, "source")
    ws = Workspace(settings)
    train_model(ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=1, seed=0))
    runs = [unlabelled_run(ws, root, seed) for seed in (11, 12, 13)]
    tokens = make_tokens(settings)
    with TestClient(create_app(settings, run_worker=False)) as client:
        yield ws, client, tokens, runs
    ws.close()


def as_role(tokens: dict, role: str) -> dict:
    return {"Authorization": f"Bearer {tokens[role]}"}


def test_a_run_ranks_the_cached_predictions_and_a_new_label_takes_its_stretch_away(served):
    ws, client, tokens, runs = served
    run = runs[0]
    t0 = run.t_start_ns / S
    table = segments(
        run.run_id,
        [
            (t0, t0 + 5, "non_contact", 0.99),
            (t0 + 5, t0 + 6, "collision", 0.45),
            (t0 + 6, t0 + 11, "non_contact", 0.8),
        ],
    )
    cache(ws, table, run.run_id)
    url, viewer = f"/api/v1/runs/{run.run_id}/suggestions", as_role(tokens, "viewer")
    found = client.get(url, headers=viewer).json()
    assert [(s["predicted"], s["score"]) for s in found] == [
        ("collision", 0.55),
        ("non_contact", 0.2),
        ("non_contact", 0.01),
    ]
    assert client.get(url, params={"limit": 1}, headers=viewer).json() == found[:1]
    top = found[0]
    body = {"start_ns": top["start_ns"], "end_ns": top["end_ns"], "label": "incidental_link5"}
    labels = f"/api/v1/runs/{run.run_id}/labels"
    made = client.post(labels, json=body, headers=as_role(tokens, "labeler"))
    assert made.status_code == 201
    after = client.get(url, headers=viewer).json()
    assert after == found[1:]


def test_across_runs_ranks_every_scored_run_and_counts_the_unscored(served):
    ws, client, tokens, runs = served
    scored, computed, unscored = runs
    viewer = as_role(tokens, "viewer")
    t0 = scored.t_start_ns / S
    cache(ws, segments(scored.run_id, [(t0, t0 + 2, "intentional", 0.34)]), scored.run_id)
    # The champion's own predictions of the second run, as the worker's scoring computes them
    # when the run view asks for a run not scored yet.
    url = f"/api/v1/runs/{computed.run_id}/predictions"
    assert client.get(url, headers=viewer).status_code == 202
    assert Worker(ws).run_one(SCORE_KINDS)
    assert client.get(url, headers=viewer).status_code == 200
    got = client.get("/api/v1/suggestions", params={"limit": 1000}, headers=viewer)
    assert got.status_code == 200
    found = got.json()
    assert int(got.headers["X-Unscored-Runs"]) >= 1  # the third run (and the labelled ones)
    assert unscored.run_id not in {s["run_id"] for s in found}
    assert computed.run_id in {s["run_id"] for s in found}
    assert found[0]["run_id"] == scored.run_id and found[0]["score"] == 0.66
    for predicted in {s["predicted"] for s in found}:  # by class, most uncertain first
        scores = [s["score"] for s in found if s["predicted"] == predicted]
        assert scores == sorted(scores, reverse=True)
    limited = client.get("/api/v1/suggestions", params={"limit": 2}, headers=viewer)
    assert limited.json() == found[:2]


def test_every_role_may_read_suggestions_and_no_token_may_not(served):
    _, client, tokens, runs = served
    for url in (f"/api/v1/runs/{runs[2].run_id}/suggestions", "/api/v1/suggestions"):
        for role in ("viewer", "labeler", "admin"):
            assert client.get(url, headers=as_role(tokens, role)).status_code == 200, (url, role)
        assert client.get(url).status_code == 401
        assert client.get(url, headers={"Authorization": "Bearer nope"}).status_code == 401


def test_unknown_run_bad_limit_and_no_champion_are_refused_with_a_reason(served, tmp_path):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    _, client, tokens, _ = served
    viewer = as_role(tokens, "viewer")
    got = client.get("/api/v1/runs/nope/suggestions", headers=viewer)
    assert got.status_code == 404 and "nope" in got.json()["detail"]
    assert client.get("/api/v1/suggestions", params={"limit": 0}, headers=viewer).status_code == 422
    got = client.get("/api/v1/suggestions", params={"model": "nope"}, headers=viewer)
    assert got.status_code == 409 and got.json()["detail"].startswith("no champion of nope")

    settings = Settings(data_dir=tmp_path / "data")  # a service with a run and no model at all
    ws = Workspace(settings)
    run = unlabelled_run(ws, tmp_path, 5, seconds=3.0)
    ws.close()
    bare = make_tokens(settings)
    with TestClient(create_app(settings, run_worker=False)) as other:
        got = other.get(f"/api/v1/runs/{run.run_id}/suggestions", headers=as_role(bare, "viewer"))
    assert got.status_code == 409
    assert got.json()["detail"].startswith(f"no champion of {MODEL} to rank suggestions by")
