"""A small registered model, trained once for the registry tests (seconds, not minutes)."""

from __future__ import annotations

import pytest

from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.training import train_model
from api.services.workspace import Workspace
from trainer.train import TrainConfig

from .simulated import build_source_and_target


@pytest.fixture(scope="session")
def registered(tmp_path_factory):
    """(workspace, training result): ``contact-3class`` v1, the champion, trained on source@1
    (three simulated runs of the source robot); ``target@1`` holds one target-robot run."""
    root = tmp_path_factory.mktemp("registered")
    ws = Workspace(Settings(data_dir=root / "data"))
    build_source_and_target(ws, root, 20.0)
    config = TrainConfig(arch="conv1d", objective="triplet", epochs=2, seed=0, classifier_epochs=5)
    yield ws, train_model(ws, "source", None, config)
    ws.close()


@pytest.fixture(scope="session")
def calibratable(tmp_path_factory):
    """(workspace, training result, quiet run id): a ``delta_ext`` model trained on source@1,
    and one target-robot run whose first 6 s the arm holds its pose untouched."""
    from ingest.simulate import simulate_run, write_log

    root = tmp_path_factory.mktemp("calibratable")
    ws = Workspace(Settings(data_dir=root / "data"))
    build_source_and_target(ws, root, 20.0)
    sim = simulate_run(16.0, seed=11, robot="target", quiet_s=6.0)
    write_log(sim, root / "quiet.bag", "rosbag1")
    (outcome,) = ingest_path(ws, root / "quiet.bag", robot="target")
    config = TrainConfig(epochs=1, seed=0, classifier_epochs=2, inputs="delta_ext")
    yield ws, train_model(ws, "source", None, config), outcome.run.run_id
    ws.close()
