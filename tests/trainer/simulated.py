"""Simulated source and target datasets in a workspace, shared by the trainer tests' fixtures."""

from __future__ import annotations

from pathlib import Path

from api.services.datasets import build_dataset
from api.services.ingest import ingest_path
from api.services.workspace import Workspace
from dataset.versions import BuildRequest
from ingest.simulate import simulate_run, write_log
from labeling import import_labels


def build_source_and_target(ws: Workspace, root: Path, seconds: float) -> None:
    """``source@1`` from three source-robot runs (seeds 1–3), ``target@1`` from one target run."""
    for robot, seeds in (("source", (1, 2, 3)), ("target", (7,))):
        ids = []
        for seed in seeds:
            sim = simulate_run(seconds, seed=seed, robot=robot)
            path = root / f"{robot}{seed}.bag"
            write_log(sim, path, "rosbag1")
            (outcome,) = ingest_path(ws, path, robot=robot)
            with ws.session() as session:
                import_labels(session, outcome.run.run_id, sim.truth, "truth")
            ids.append(outcome.run.run_id)
        build_dataset(ws, BuildRequest(robot, tuple(ids)))
