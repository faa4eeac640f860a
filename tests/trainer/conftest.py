"""A small registered model, trained once for the registry tests (seconds, not minutes)."""

from __future__ import annotations

import pytest

from api.services.datasets import build_dataset
from api.services.ingest import ingest_path
from api.services.settings import Settings
from api.services.training import train_model
from api.services.workspace import Workspace
from dataset.versions import BuildRequest
from ingest.simulate import simulate_run, write_log
from labeling import import_labels
from trainer.train import TrainConfig


@pytest.fixture(scope="session")
def registered(tmp_path_factory):
    """(workspace, training result): ``contact-3class`` v1, the champion, trained on source@1
    (three simulated runs of the source robot); ``target@1`` holds one target-robot run."""
    root = tmp_path_factory.mktemp("registered")
    ws = Workspace(Settings(data_dir=root / "data"))
    for robot, seeds in (("source", (1, 2, 3)), ("target", (7,))):
        ids = []
        for seed in seeds:
            sim = simulate_run(20.0, seed=seed, robot=robot)
            path = root / f"{robot}{seed}.bag"
            write_log(sim, path, "rosbag1")
            (outcome,) = ingest_path(ws, path, robot=robot)
            with ws.session() as session:
                import_labels(session, outcome.run.run_id, sim.truth, "truth")
            ids.append(outcome.run.run_id)
        build_dataset(ws, BuildRequest(robot, tuple(ids)))
    config = TrainConfig(arch="conv1d", loss="triplet", epochs=2, seed=0, classifier_epochs=5)
    yield ws, train_model(ws, "source", None, config)
    ws.close()
