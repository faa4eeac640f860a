"""The registry as MLflow's own clients see it: run names, inputs, pyfunc, evaluate runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import mlflow
import numpy as np
import pytest
import torch
from deltalake import DeltaTable

from api.services.training import evaluate_model, registry_for
from dataset.versions import dataset_path, get_manifest
from trainer.data import classes_for, load_windows
from trainer.export import load

CLASSES = list(classes_for("3class"))


def test_training_run_is_named_for_what_it_trained(registered):
    ws, trained = registered
    registry = registry_for(ws.settings)
    run_id = registry.versions(trained["model"])[0]["run_id"]
    assert registry.client.get_run(run_id).info.run_name == "conv1d-triplet-3class-source@1-seed0"


def test_dataset_input_has_window_schema_and_delta_version(registered):
    ws, trained = registered
    registry = registry_for(ws.settings)
    run = registry.client.get_run(registry.versions(trained["model"])[0]["run_id"])
    (dataset_input,) = run.inputs.dataset_inputs
    schema = {
        column["name"]: column["tensor-spec"]
        for column in json.loads(dataset_input.dataset.schema)["mlflow_colspec"]
    }
    assert schema["features"] == {"dtype": "float32", "shape": [-1, 784]}
    assert schema["t_start_ns"] == {"dtype": "int64", "shape": [-1]}
    assert {"run_id", "label", "split"} <= set(schema)
    source = json.loads(dataset_input.dataset.source)
    # Dataset version 1 is the Delta table's first commit, version 0 (MLflow used to drop a 0).
    path = dataset_path(ws.tables, "source")
    assert source["delta_table_version"] == 0 == DeltaTable(path).version()
    tags = {t.key: t.value for t in dataset_input.tags}
    assert tags["delta_version"] == "0"
    assert tags["digest"] == get_manifest(ws.tables, "source", 1)["digest"]
    assert tags["mlflow.data.context"] == "training"


PYFUNC = """
import json, sys, mlflow, numpy as np
model = mlflow.pyfunc.load_model("models:/contact-3class@champion")
frame = model.predict(np.load(sys.argv[1]))
print(json.dumps({"columns": list(frame.columns), "rows": frame.to_dict(orient="split")["data"],
                  "classes": model.metadata.metadata["classes"]}))
"""


def test_pyfunc_takes_http_windows_and_names_the_classes(registered, tmp_path):
    ws, trained = registered
    registry = registry_for(ws.settings)
    x = load_windows(ws.tables, "source", 1, "test", "3class").x[:37]
    np.save(tmp_path / "x.npy", x.reshape(37, 784))  # what POST /predict takes
    env = os.environ | {"MLFLOW_TRACKING_URI": registry.uri}
    out = subprocess.run(
        [sys.executable, "-I", "-c", PYFUNC, str(tmp_path / "x.npy")],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    result = json.loads(out.strip().splitlines()[-1])
    assert result["columns"] == [*CLASSES, "predicted"]
    assert result["classes"] == CLASSES
    module, _ = load(registry.artifact(trained["model"], trained["version"]))
    with torch.no_grad():
        expected = module(torch.from_numpy(x)).numpy()
    probs = np.array([row[:3] for row in result["rows"]], dtype=np.float32)
    np.testing.assert_allclose(probs, expected, rtol=0, atol=1e-6)
    assert [row[3] for row in result["rows"]] == [CLASSES[i] for i in expected.argmax(axis=1)]


def test_pyfunc_signature_says_n_by_784(registered):
    ws, _ = registered
    registry = registry_for(ws.settings)
    registry._use()
    model = mlflow.pyfunc.load_model("models:/contact-3class@champion")
    (spec,) = model.metadata.signature.inputs.to_dict()
    assert spec["tensor-spec"] == {"dtype": "float32", "shape": (-1, 784)}
    assert model.metadata.signature.outputs.input_names() == [*CLASSES, "predicted"]
    with pytest.raises(mlflow.exceptions.MlflowException, match="does not match expected shape"):
        model.predict(np.zeros((2, 28, 28), dtype=np.float32))


def test_evaluate_is_logged_as_a_run_with_its_dataset(registered):
    ws, trained = registered
    result = evaluate_model(ws, "contact-3class@champion", "target", None, subset="all")
    registry = registry_for(ws.settings)
    run = registry.client.get_run(result["run_id"])
    experiment = registry.client.get_experiment(run.info.experiment_id)
    assert experiment.name == "evaluations"
    assert run.info.run_name == "contact-3class@1-on-target@1-all"
    assert run.data.tags["model"] == "contact-3class" and run.data.tags["model_version"] == "1"
    assert run.data.tags["dataset"] == "target@1" and run.data.tags["split"] == "all"
    assert run.data.metrics["all_accuracy"] == pytest.approx(result["metrics"]["accuracy"])
    assert run.data.metrics["all_collision.recall"] == pytest.approx(
        result["metrics"]["per_class"]["collision"]["recall"]
    )
    (dataset_input,) = run.inputs.dataset_inputs
    assert dataset_input.dataset.name == "target@1"
    assert {t.key: t.value for t in dataset_input.tags}["mlflow.data.context"] == "evaluation"
    logged = json.loads(
        registry.mlflow.artifacts.load_text(f"runs:/{run.info.run_id}/metrics.json")
    )
    assert logged["confusion_matrix"] == result["metrics"]["confusion_matrix"]
    # MLflow's own link: the metrics sit on the version's logged model, by dataset.
    mv = registry.client.get_model_version("contact-3class", str(result["version"]))
    on_model = registry.client.get_logged_model(mv.source.removeprefix("models:/")).metrics
    (accuracy,) = [m for m in on_model if m.key == "all_accuracy"]
    assert accuracy.dataset_name == "target@1" and accuracy.run_id == result["run_id"]
    assert trained["version"] == result["version"]
