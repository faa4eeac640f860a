"""Predictions computed once per (run, model version) as segments, by the worker's scoring;
ragged predict input."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from api.jobs.scoring import SCORE_KINDS
from api.jobs.worker import Worker
from api.services.settings import Settings
from api.services.training import registry_for, train_model
from api.services.workspace import Workspace
from labeling import list_runs
from tests.api.jobs.test_jobs import labelled_dataset
from trainer.export import load
from trainer.train import TrainConfig


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A data dir with three labelled runs and a small champion that the worker's scoring job
    has scored them with, and a client on it."""
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    root = tmp_path_factory.mktemp("predictions")
    settings = Settings(data_dir=root / "data")
    labelled_dataset(settings, root, "source")  # three labelled 12 s runs
    ws = Workspace(settings)
    with ws.reader() as session:
        ids = [r.run_id for r in list_runs(session)]
    train_model(ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=2, seed=0))
    worker = Worker(ws)
    assert worker.scores.sweep() and worker.run_one(SCORE_KINDS)
    tokens = make_tokens(settings)
    with TestClient(create_app(settings, run_worker=False)) as client:
        yield ws, client, {"Authorization": f"Bearer {tokens['viewer']}"}, ids
    ws.close()


def champion_by_hand(ws: Workspace, run_id: str) -> tuple[list[int], list[int], np.ndarray]:
    """Window starts and ends, and the champion's probabilities, one window at a time."""
    module, _ = load(registry_for(ws.settings).artifact("contact-3class", 1))
    table = ws.windows.read_run(run_id)
    x = np.stack(table.column("features").to_numpy(zero_copy_only=False)).astype(np.float32)
    with torch.no_grad():
        probs = np.concatenate([module(torch.from_numpy(w.reshape(1, 28, 28))).numpy() for w in x])
    return table.column("t_start_ns").to_pylist(), table.column("t_end_ns").to_pylist(), probs


def test_segments_hold_every_windows_class_and_mean_confidence(served):
    ws, client, viewer, ids = served
    run_id = ids[0]
    body = client.get(f"/api/v1/runs/{run_id}/predictions", headers=viewer).json()
    assert (body["model"], body["version"]) == ("contact-3class", 1)
    assert body["classes"] == ["non_contact", "intentional", "collision"]
    segments = body["segments"]
    starts, ends, probs = champion_by_hand(ws, run_id)
    # Sorted, never overlapping, and no two neighbours that touch share a class.
    for a, b in itertools.pairwise(segments):
        assert a["t_start_ns"] < a["t_end_ns"] <= b["t_start_ns"]
        assert a["predicted"] != b["predicted"] or a["t_end_ns"] < b["t_start_ns"]
    assert segments[0]["t_start_ns"] == starts[0] and segments[-1]["t_end_ns"] == ends[-1]
    for segment in segments:
        lo, hi = segment["t_start_ns"], segment["t_end_ns"]
        inside = [i for i, t in enumerate(starts) if lo <= t < hi]
        assert inside, segment
        assert {body["classes"][int(probs[i].argmax())] for i in inside} == {segment["predicted"]}
        mean = float(np.mean([probs[i].max() for i in inside]))
        assert segment["confidence"] == pytest.approx(mean, abs=1e-5)
    assert len(starts) > len(segments)  # segments, not one row per window


def test_computed_once_then_read_back_and_clipped(served):
    ws, client, viewer, ids = served
    run_id = ids[1]
    url = f"/api/v1/runs/{run_id}/predictions"
    cache = ("predictions", "contact-3class", "v1", run_id)
    versions_after_first = ws.tables.table(*cache).version()  # the worker's one commit
    first = client.get(url, headers=viewer).json()
    again = client.get(url, headers=viewer).json()
    assert again == first
    assert ws.tables.table(*cache).version() == versions_after_first  # no new commit
    rows = ws.tables.table(*cache).to_pyarrow_dataset().to_table().to_pylist()
    assert {r["run_id"] for r in rows} == {run_id} and len(rows) == len(first["segments"])
    # A range in the middle: the same segments, cut at its edges.
    whole = first["segments"]
    a = whole[0]["t_start_ns"] + 3_000_000_000
    b = a + 2_500_000_000
    part = client.get(url, headers=viewer, params={"start_ns": a, "end_ns": b}).json()
    expected = [
        s | {"t_start_ns": max(s["t_start_ns"], a), "t_end_ns": min(s["t_end_ns"], b)}
        for s in whole
        if s["t_end_ns"] > a and s["t_start_ns"] < b
    ]
    assert part["segments"] == expected
    assert part["segments"][0]["t_start_ns"] == a and part["segments"][-1]["t_end_ns"] == b


def test_unknown_model_is_404(served):
    _, client, viewer, ids = served
    got = client.get(f"/api/v1/runs/{ids[0]}/predictions?model=nope", headers=viewer)
    assert got.status_code == 404 and "no model nope" in got.json()["detail"]


def test_ragged_windows_are_refused_with_a_reason(served):
    _, client, viewer, _ = served
    url = "/api/v1/models/contact-3class/predict"
    ragged = {"windows": [[0.0] * 784, [0.0] * 10]}
    got = client.post(url, headers=viewer, json=ragged)
    assert got.status_code == 422
    assert got.json()["detail"] == (
        "window 1 has 10 values; every window needs 784 (28 × 28, row-major)"
    )
    fine = client.post(url, headers=viewer, json={"windows": [[0.0] * 784] * 2})
    assert fine.status_code == 200 and len(fine.json()["predicted"]) == 2


MAX_WINDOWS = 4096  # the documented limit of one predict request (README)


def _longest_windows(n: int) -> np.ndarray:
    """Windows whose values print as long as float32 values get in JSON (-1.2345678…e-05)."""
    rng = np.random.default_rng(0)
    return (rng.standard_normal((n, 784)) * 1e-5).astype(np.float32)


def _arrow(x: np.ndarray) -> bytes:
    import pyarrow as pa

    features = pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), 784)
    sink = pa.BufferOutputStream()
    table = pa.table({"features": features})
    with pa.ipc.new_stream(sink, table.schema) as writer:
        writer.write_table(table)
    return sink.getvalue().to_pybytes()


def test_the_documented_maximum_of_windows_is_predicted_as_json_and_as_arrow(served):
    import json

    ws, client, viewer, _ = served
    url = "/api/v1/models/contact-3class/predict"
    x = _longest_windows(MAX_WINDOWS)
    body = json.dumps({"windows": x.tolist()}).encode()
    assert len(body) > 16 * ws.settings.body_limit_bytes  # far past the limit of other bodies
    as_json = client.post(url, headers=viewer | {"Content-Type": "application/json"}, content=body)
    assert as_json.status_code == 200, as_json.text[:300]
    as_arrow = client.post(
        url,
        headers=viewer | {"Content-Type": "application/vnd.apache.arrow.stream"},
        content=_arrow(x),
    )
    assert as_arrow.status_code == 200, as_arrow.text[:300]
    assert len(as_json.json()["predicted"]) == MAX_WINDOWS
    assert as_arrow.json() == as_json.json()  # the same windows, either way
    module, _ = load(registry_for(ws.settings).artifact("contact-3class", 1))
    with torch.no_grad():
        by_hand = module(torch.from_numpy(x[:8].reshape(-1, 28, 28))).numpy()
    np.testing.assert_allclose(as_json.json()["probabilities"][:8], by_hand, atol=2e-6)


def test_one_window_past_the_maximum_is_refused_either_way(served):
    _, client, viewer, _ = served
    url = "/api/v1/models/contact-3class/predict"
    x = np.zeros((MAX_WINDOWS + 1, 784), dtype=np.float32)
    as_json = client.post(url, headers=viewer, json={"windows": x.tolist()})
    assert as_json.status_code == 422
    assert as_json.json()["detail"][0]["loc"] == ["body", "windows"]
    as_arrow = client.post(
        url,
        headers=viewer | {"Content-Type": "application/vnd.apache.arrow.stream"},
        content=_arrow(x),
    )
    assert as_arrow.status_code == 422
    assert as_arrow.json()["detail"] == f"at most {MAX_WINDOWS} windows a request; got 4097"
