"""The run view's server side: the pyramid written with the run, built on first use for a run
ingested before it, and never a run without one."""

from __future__ import annotations

from pathlib import Path

import pytest

from api.services.ingest import ingest_path
from api.services.workspace import Workspace
from dataset.pyramid import SignalPyramid
from dataset.signals import signals_from_windows
from labeling import list_runs

pytestmark = pytest.mark.parametrize("database_url", ["sqlite"], indirect=True)


def signals(api, run_id: str, **params) -> dict:
    got = api("GET", f"/runs/{run_id}/signals", role="viewer", params=params)
    assert got.status_code == 200, got.text
    return got.json()


def test_ingest_writes_the_pyramid_with_the_run(api, log_file: Path) -> None:
    ws = Workspace(api.settings)
    (outcome,) = ingest_path(ws, log_file)
    run = outcome.run
    assert SignalPyramid(ws.tables).has_run(run.run_id)
    whole = signals(api, run.run_id, max_points=100_000)
    reference = signals_from_windows(
        ws.windows, run.run_id, run.t_start_ns, run.t_end_ns + 1, 10**6
    )
    assert whole["level"] == 0 and whole["downsampled"] is False
    assert whole["t_ns"] == reference["t_ns"] and whole["channels"] == reference["channels"]
    zoomed_out = signals(api, run.run_id, max_points=50)
    assert zoomed_out["downsampled"] is True and len(zoomed_out["t_ns"]) <= 50
    for name, values in reference["channels"].items():  # every extreme survives
        assert max(zoomed_out["channels"][name]) == max(values)
        assert min(zoomed_out["channels"][name]) == min(values)
    ws.close()


def test_a_run_from_before_the_pyramid_gets_one_on_first_use(api, log_file: Path) -> None:
    ws = Workspace(api.settings)
    (outcome,) = ingest_path(ws, log_file)
    run_id = outcome.run.run_id
    before = [signals(api, run_id, max_points=m) for m in (60, 100_000)]
    pyramid = SignalPyramid(ws.tables)
    pyramid.delete_run(run_id)  # as a run ingested before the pyramid existed
    assert not pyramid.has_run(run_id)
    assert signals(api, run_id, max_points=60) == before[0]
    assert pyramid.has_run(run_id)
    assert signals(api, run_id, max_points=100_000) == before[1]
    assert pyramid.build_from_windows(ws.windows, run_id) is False  # built once, not again
    ws.close()


def test_a_failed_pyramid_write_leaves_no_run(api, log_file: Path) -> None:
    ws = Workspace(api.settings)
    blocker = Path(ws.tables.uri("signals"))
    blocker.parent.mkdir(parents=True, exist_ok=True)
    blocker.write_text("not a table")  # the pyramid's folder cannot be made
    with pytest.raises(Exception):  # noqa: B017 - whatever the store raises, nothing is kept
        ingest_path(ws, log_file)
    with ws.reader() as session:
        assert list_runs(session) == []
    windows = ws.tables.table("windows").to_pyarrow_dataset()
    assert windows.count_rows() == 0  # appended, then removed again
    blocker.unlink()
    (outcome,) = ingest_path(ws, log_file)  # and once it can be written, the run goes in
    assert outcome.created and SignalPyramid(ws.tables).has_run(outcome.run.run_id)
    ws.close()
