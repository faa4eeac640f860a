"""``sweep --folds`` on Ray: each (recipe, fold, seed) a task, tables on S3, same table."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from api.services.settings import Settings
from api.services.training import labels_of_version
from api.services.workspace import Workspace
from tests.api.storage.test_s3 import BUCKET, s3_server  # noqa: F401  (the moto server fixture)
from tests.conftest import Cli
from trainer.corpus import load_corpus
from trainer.data import classes_for
from trainer.protocol import ProtocolSpec, run_protocol
from trainer.protocol_ray import CorpusRef, dataset_runs, run_protocol_on_ray
from trainer.report import table

from .simulated import build_source_and_target

RECIPES = [("conv1d", "ce"), ("baseline", "threshold")]
TIMINGS = ("train_seconds_mean", "score_seconds_mean")


@pytest.fixture
def s3_datasets(s3_server, tmp_path, monkeypatch):  # noqa: F811
    """``source@1`` (three runs) and ``target@1`` (one run), their tables on S3 (moto)."""
    monkeypatch.setenv("CONTACTLAB_STORAGE_URL", f"s3://{BUCKET}/protocol")
    ws = Workspace(Settings(data_dir=tmp_path / "data"))
    build_source_and_target(ws, tmp_path, 12.0)
    yield ws
    ws.close()


def _without_timings(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in row.items() if k not in TIMINGS} for row in rows]


def test_the_protocol_on_ray_gives_the_in_process_table_and_weights(ray_cluster, s3_datasets):
    ws = s3_datasets
    assert ws.tables.root.startswith("s3://")
    assert not any((ws.settings.data_dir / "tables").rglob("*"))  # nothing local
    spec = ProtocolSpec(folds=3, seeds=1, epochs=1)
    labels = {name: labels_of_version(ws, name, 1) for name in ("source", "target")}
    source = load_corpus(ws.tables, "source", 1, spec.target, labels["source"])
    target = load_corpus(ws.tables, "target", 1, spec.target, labels["target"])
    folds, here = run_protocol(source, RECIPES, spec, target, keep_models=True)

    refs = [CorpusRef(ws.tables, name, 1, labels[name]) for name in ("source", "target")]
    runs = dataset_runs(ws.tables, "source", 1)
    assert runs == source.runs
    arrived = []
    ray_folds, there, workers = run_protocol_on_ray(
        ray_cluster, refs[0], RECIPES, spec, refs[1], arrived.append, keep_models=True
    )
    assert os.getpid() not in workers  # fitted in the cluster's worker processes
    assert ray_folds == folds and len(arrived) == len(there) == len(here) == 6
    assert [(r.recipe, r.fold, r.seed) for r in there] == [(r.recipe, r.fold, r.seed) for r in here]
    classes = classes_for(spec.target)
    assert _without_timings(table(there, classes)) == _without_timings(table(here, classes))
    networks = [(a, b) for a, b in zip(here, there, strict=True) if a.recipe[0] != "baseline"]
    assert len(networks) == 3
    for a, b in networks:  # bit-identical weights, fold by fold
        assert a.model is not None and b.model is not None
        mine, theirs = a.model.state_dict(), b.model.state_dict()
        assert mine.keys() == theirs.keys()
        assert all(torch.equal(mine[k], theirs[k]) for k in mine)
        assert a.test.events == b.test.events and a.transfer.events == b.transfer.events


def test_sweep_folds_on_ray_registers_fold_models_apart(ray_cluster, s3_datasets, monkeypatch):
    import mlflow

    from api.services.training import registry_for
    from trainer.fold_models import FOLD_EXPERIMENT

    ws = s3_datasets
    monkeypatch.setenv("CONTACTLAB_RAY_ADDRESS", ray_cluster)
    cli = Cli(ws.settings.data_dir)
    lines = cli.json(
        "sweep", "--dataset", "source", "--arch", "conv1d", "--loss", "ce", "--epochs", "1",
        "--seeds", "1", "--folds", "3", "--no-baselines", "--threads", "1", "--register",
    )  # fmt: skip
    models, summary = lines[:-1], lines[-1]
    assert sorted(m["fold"] for m in models) == [0, 1, 2]
    logged = summary["fold_models"]
    assert logged["experiment"] == FOLD_EXPERIMENT and len(logged["runs"]) == 3
    registry = registry_for(ws.settings)
    runs = registry.client.search_runs([registry.experiment(FOLD_EXPERIMENT)])
    assert sorted(r.info.run_id for r in runs) == sorted(logged["runs"])
    assert sorted(int(r.data.params["fold"]) for r in runs) == [0, 1, 2]
    assert all(r.data.tags["contactlab.fold_model"] == "true" for r in runs)
    # Never versions of a registered model, so never a champion.
    assert registry.names() == [] and registry.champion("contact-3class") is None
    local = mlflow.artifacts.download_artifacts(run_id=runs[0].info.run_id, artifact_path="deploy")
    module = torch.jit.load(str(Path(local) / "model.pt"))
    assert module(torch.zeros(2, 28, 28)).shape == (2, 3)

    refused = cli("sweep", "--dataset", "source", "--register")
    assert refused.exit_code == 2 and "--register need --folds" in refused.stderr
