"""A data dir with three labelled simulated runs, ingested at stride 1, and a small model."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from api.services.datasets import build_dataset
from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.training import train_model
from api.services.workspace import Workspace
from dataset import WindowSpec
from dataset.versions import BuildRequest
from ingest.simulate import SimulatedRun, simulate_run, write_log
from labeling import import_labels
from trainer.train import TrainConfig

MODEL = "contact-3class@1"


@dataclass
class Served:
    settings: Settings
    logs: dict[str, Path]  # run id → its log
    sims: dict[str, SimulatedRun]


@pytest.fixture(scope="session")
def served(tmp_path_factory) -> Served:
    """Every stride-1 window stored, so the protocol scores exactly the windows a detector
    decides; one run of three is the test split, the others train the model (2 epochs)."""
    root = tmp_path_factory.mktemp("detect")
    settings = Settings(data_dir=root / "data")
    ws = Workspace(settings)
    logs, sims = {}, {}
    for seed in (1, 2, 3):
        sim = simulate_run(12.0, seed=seed)
        path = root / f"run{seed}.bag"
        write_log(sim, path, "rosbag1")
        (outcome,) = ingest_path(ws, path, spec=WindowSpec(stride=1))
        with ws.session() as session:
            import_labels(session, outcome.run.run_id, sim.truth, "truth")
        logs[outcome.run.run_id], sims[outcome.run.run_id] = path, sim
    build_dataset(ws, BuildRequest("source", tuple(logs)))
    train_model(ws, "source", None, TrainConfig(arch="facenet", objective="ce", epochs=2, seed=0))
    ws.close()
    return Served(settings, logs, sims)


@pytest.fixture
def served_ws(served: Served):
    ws = Workspace(served.settings)
    yield ws
    ws.close()


@pytest.fixture(scope="session")
def live(served: Served):
    """The app on the served data dir under uvicorn on 127.0.0.1: (ws base URL, tokens)."""
    from api.http.app import create_app
    from tests.conftest import make_tokens, serving

    tokens = make_tokens(served.settings)
    with serving(create_app(served.settings, run_worker=False)) as port:
        yield f"ws://127.0.0.1:{port}/api/v1", tokens
