"""Training end to end on simulated data: registry lineage, the champion rule, the artifact."""

from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np
import pytest
import torch

from api.services.settings import Settings
from api.services.training import evaluate_model, registry_for, train_model
from api.services.workspace import Workspace
from trainer.data import Normalizer, classes_for, load_windows
from trainer.errors import TrainerError
from trainer.export import load
from trainer.train import TrainConfig

from .simulated import build_source_and_target


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp("train")
    ws = Workspace(Settings(data_dir=root / "data"))
    build_source_and_target(ws, root, 25.0)
    config = TrainConfig(arch="conv1d", objective="triplet", epochs=3, seed=0)
    first = train_model(ws, "source", None, config)
    second = train_model(ws, "source", 1, config)  # same recipe and seed: the same scores
    yield ws, first, second
    ws.close()


def test_metrics_and_registry_lineage(trained):
    ws, first, _ = trained
    m = first["metrics"]
    assert m["classes"] == ["non_contact", "intentional", "collision"]
    matrix = np.array(m["confusion_matrix"])
    assert matrix.sum() == m["windows"] and np.trace(matrix) / matrix.sum() == pytest.approx(
        m["accuracy"]
    )
    # Three epochs on three short runs: the held-out run's intentional contacts are hard, so ask
    # for better than always answering the test split's most common class.
    test_y = load_windows(ws.tables, "source", 1, "test", "3class").y
    assert m["accuracy"] > np.bincount(test_y).max() / len(test_y)
    assert m["contact_accuracy"] >= m["accuracy"]
    registry = registry_for(ws.settings)
    (v1, v2) = registry.versions("contact-3class")
    assert (v1["version"], v2["version"]) == (1, 2)
    run = registry.client.get_run(v1["run_id"])
    assert run.data.params["arch"] == "conv1d" and run.data.params["loss"] == "triplet"
    assert run.data.metrics["accuracy"] == pytest.approx(m["accuracy"])
    (dataset_input,) = run.inputs.dataset_inputs
    manifest = json.loads(
        registry.mlflow.artifacts.load_text(f"runs:/{v1['run_id']}/dataset_manifest.json")
    )
    assert dataset_input.dataset.name == "source@1"
    assert manifest["digest"].startswith(dataset_input.dataset.digest)
    artifacts = {a.path for a in registry.client.list_artifacts(v1["run_id"], "plots")}
    assert artifacts == {
        "plots/confusion_matrix.png",
        "plots/embedding_pca.png",
        "plots/training_curves.png",
    }
    model_info = registry.mlflow.models.get_model_info("models:/contact-3class/1")
    assert tuple(model_info.signature.inputs.to_dict()[0]["tensor-spec"]["shape"]) == (-1, 784)


def test_champion_moves_only_to_a_better_model(trained):
    ws, first, second = trained
    assert first["champion"] and first["champion_reason"] == "first version"
    assert second["metrics"]["accuracy"] == first["metrics"]["accuracy"]  # seeded: identical
    assert not second["champion"]  # a tie keeps the champion
    assert registry_for(ws.settings).champion("contact-3class") == 1


def test_artifact_runs_in_a_fresh_process_without_contactlab(trained, tmp_path):
    ws, first, _ = trained
    path = registry_for(ws.settings).artifact("contact-3class", first["version"])
    windows = load_windows(ws.tables, "source", 1, "test", "3class")
    np.save(tmp_path / "x.npy", windows.x[:64])
    script = f"""
import importlib.util, os, sys
# Hide the project, however it is installed (an editable install adds a finder class; a
# source checkout may be on sys.path): only torch and numpy remain importable.
sys.meta_path = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")]
sys.path = [p for p in sys.path if not os.path.exists(os.path.join(p or ".", "trainer"))]
sys.path_importer_cache.clear()
for name in ("api", "trainer", "dataset", "ingest", "labeling"):
    assert importlib.util.find_spec(name) is None, name
import json, numpy as np, torch
model = torch.jit.load({str(path)!r})
probs = model(torch.from_numpy(np.load({str(tmp_path / "x.npy")!r})))
print(json.dumps({{"sums": probs.sum(dim=1).tolist(), "predicted": probs.argmax(dim=1).tolist()}}))
"""
    out = subprocess.run(
        [sys.executable, "-I", "-c", script],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["sums"] == pytest.approx([1.0] * 64, abs=1e-5)
    module, meta = load(path)
    expected = module(torch.from_numpy(windows.x[:64])).argmax(dim=1).tolist()
    assert result["predicted"] == expected
    assert meta["classes"] == list(classes_for("3class")) and meta["arch"] == "conv1d"


def test_saved_normalisation_is_the_training_splits(trained):
    ws, first, _ = trained
    module, _ = load(registry_for(ws.settings).artifact("contact-3class", first["version"]))
    train = load_windows(ws.tables, "source", 1, "train", "3class")
    # The validation runs are carved out of the training split before fitting.
    from trainer.data import carve_validation

    fit, _ = carve_validation(train)
    norm = Normalizer.fit(fit.x)
    np.testing.assert_allclose(module.mean.numpy(), norm.mean, rtol=1e-6)
    np.testing.assert_allclose(module.std.numpy(), norm.std, rtol=1e-6)
    x = fit.x[:10]
    np.testing.assert_allclose(norm.apply(x) * norm.std + norm.mean, x, rtol=1e-4, atol=1e-4)


def test_evaluate_on_another_robots_dataset(trained):
    ws, first, _ = trained
    result = evaluate_model(ws, "contact-3class@champion", "target", None, subset="all")
    assert result["version"] == first["version"] and result["dataset"] == "target"
    total = np.array(result["metrics"]["confusion_matrix"]).sum()
    assert total == result["metrics"]["windows"] > 0
    with pytest.raises(TrainerError, match="no model contact-3class@9"):
        evaluate_model(ws, "contact-3class@9", "target", None)


def test_bad_training_requests(trained):
    ws, _, _ = trained
    with pytest.raises(TrainerError, match="unknown arch"):
        train_model(ws, "source", None, TrainConfig(arch="resnet"))
    with pytest.raises(TrainerError, match="no test windows"):
        train_model(ws, "target", None, TrainConfig(epochs=1))  # one run: all of it is train


def test_models_over_http(trained):
    from fastapi.testclient import TestClient

    from api.http.app import create_app
    from tests.conftest import make_tokens

    ws, first, _ = trained
    tokens = make_tokens(ws.settings)
    with TestClient(create_app(ws.settings)) as client:
        viewer = {"Authorization": f"Bearer {tokens['viewer']}"}
        admin = {"Authorization": f"Bearer {tokens['admin']}"}
        assert client.get("/api/v1/models", headers=viewer).json() == ["contact-3class"]
        champion = client.get("/api/v1/models/contact-3class/champion", headers=viewer).json()
        assert (
            champion["version"] == 1
            and champion["metrics"]["accuracy"] == first["metrics"]["accuracy"]
        )
        assert champion["tags"]["dataset"] == "source"
        blob = client.get("/api/v1/models/contact-3class/versions/1/artifact", headers=viewer)
        assert blob.status_code == 200 and blob.content[:2] == b"PK"  # TorchScript is a zip
        windows = load_windows(ws.tables, "source", 1, "test", "3class")
        body = {"windows": windows.x[:5].reshape(5, -1).tolist()}
        out = client.post("/api/v1/models/contact-3class/predict", headers=viewer, json=body).json()
        module, _ = load(registry_for(ws.settings).artifact("contact-3class", 1))
        expected = module(torch.from_numpy(windows.x[:5])).detach().numpy()
        np.testing.assert_allclose(out["probabilities"], expected, atol=1e-5)
        png = client.get(
            "/api/v1/models/contact-3class/versions/1/plots/confusion_matrix.png", headers=viewer
        )
        assert png.status_code == 200 and png.content[:4] == b"\x89PNG"
        run_id = windows.run_ids[0]
        url = f"/api/v1/runs/{run_id}/predictions"
        deadline = time.monotonic() + 300
        # The app's worker scores the run in the background: 202 until it has.
        while (answer := client.get(url, headers=viewer)).status_code == 202:
            assert time.monotonic() < deadline, "the worker did not score the run"
            time.sleep(0.2)
        strip = answer.json()
        table = ws.windows.read_run(run_id)
        x = np.stack(table.column("features").to_numpy(zero_copy_only=False)).reshape(-1, 28, 28)
        champion_says = module(torch.from_numpy(x.astype(np.float32))).argmax(dim=1).tolist()
        classes = list(classes_for("3class"))
        # Segments: each window's class is that of the segment holding its start.
        starts = table.column("t_start_ns").to_pylist()
        segments = strip["segments"]
        said = [
            next(s["predicted"] for s in segments if s["t_start_ns"] <= t < s["t_end_ns"])
            for t in starts
        ]
        assert said == [classes[i] for i in champion_says]
        bad = client.post(
            "/api/v1/models/contact-3class/predict", headers=viewer, json={"windows": [[0.0] * 10]}
        )
        assert bad.status_code == 422
        assert client.get("/api/v1/models/nope/versions", headers=viewer).status_code == 404
        refused = client.post("/api/v1/training-jobs", headers=viewer, json={"dataset": "source"})
        assert refused.status_code == 403
        recipe = {"dataset": "source", "epochs": 1, "arch": "facenet", "loss": "ce"}
        recipe["batch_size"] = 16  # as `contactlab train --batch-size`: at least 4
        small = client.post("/api/v1/training-jobs", headers=admin, json=recipe | {"batch_size": 3})
        assert small.status_code == 422 and "batch_size" in small.text
        started = client.post("/api/v1/training-jobs", headers=admin, json=recipe)
        assert started.status_code == 202
        again = client.post("/api/v1/training-jobs", headers=admin, json=recipe)
        assert again.json()["job_id"] == started.json()["job_id"]
        for _ in range(600):
            job = client.get(f"/api/v1/jobs/{started.json()['job_id']}", headers=viewer).json()
            if job["state"] in ("succeeded", "failed"):
                break
            time.sleep(0.1)
        assert job["state"] == "succeeded", job
        assert job["result"]["version"] == 3 and job["result"]["model"] == "contact-3class"
        versions = client.get("/api/v1/models/contact-3class/versions", headers=viewer).json()
        assert versions[2]["recipe"]["batch_size"] == "16"  # trained with it (MLflow's params)


def test_sweep_runs_as_ray_tasks_on_a_local_cluster(trained, ray_cluster):
    import os

    from api.services.training import run_sweep
    from trainer.sweep import grid

    ws, _, _ = trained
    ray_ws = Workspace(ws.settings.model_copy(update={"ray_address": ray_cluster}))
    configs = grid(["facenet"], ["ce", "magnet"], 1, "3class", 1)
    results, table = run_sweep(ray_ws, "source", None, configs)
    ray_ws.close()
    assert sorted(r["recipe"]["loss"] for r in results) == ["ce", "magnet"]
    assert all(r["worker_pid"] != os.getpid() for r in results)  # trained in Ray workers
    assert len({r["version"] for r in results}) == 2  # both registered, by the driver
    assert [(row["arch"], row["loss"], row["seeds"]) for row in table] == [
        ("facenet", "ce", 1),
        ("facenet", "magnet", 1),
    ]


def test_five_class_target_registers_its_own_model(trained):
    from dataset.schema import LABELS

    ws, _, _ = trained
    result = train_model(
        ws, "source", None, TrainConfig(arch="facenet", objective="ce", target="5class", epochs=2)
    )
    assert result["model"] == "contact-5class" and result["version"] == 1 and result["champion"]
    assert result["metrics"]["classes"] == list(LABELS)
    assert np.array(result["metrics"]["confusion_matrix"]).shape == (5, 5)
