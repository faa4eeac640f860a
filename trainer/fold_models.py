"""Fold models of ``sweep --folds --register``: evaluation instruments, kept for inspection.

Each network fitted by the protocol is logged as a run of its own MLflow experiment
(``FOLD_EXPERIMENT``), with its recipe, fold, seed, test runs, test scores and TorchScript
file. None becomes a version of a registered model, so none can be promoted or serve: the
champion moves only on models trained on a dataset's own split (``lifecycle``).
"""

from __future__ import annotations

import tempfile
from pathlib import Path
from typing import TypedDict

from dataset.storage import TableStore
from dataset.versions import get_manifest

from .export import export
from .protocol import ModelResult
from .registry import Registry

FOLD_EXPERIMENT = "contactlab-fold-models"


class FoldModels(TypedDict):
    experiment: str  # the MLflow experiment
    runs: list[str]  # a run id per fold model


def log_fold_models(
    registry: Registry,
    tables: TableStore,
    dataset: str,
    version: int,
    results: list[ModelResult],
    classes: tuple[str, ...],
) -> FoldModels:
    """Log every result that holds a network; returns the experiment and the run ids."""
    mlflow = registry.mlflow
    experiment_id = registry.experiment(FOLD_EXPERIMENT)
    manifest = get_manifest(tables, dataset, version)
    run_ids = []
    for result in results:
        if result.model is None:  # a baseline
            continue
        arch, loss = result.recipe
        line = result.line()
        params = {
            "arch": arch, "loss": loss, "fold": result.fold, "seed": result.seed,
            "dataset": dataset, "dataset_version": version,
            "test_runs": ",".join(result.test.runs),
        }  # fmt: skip
        metrics = {
            f"test_{key}": value
            for key, value in line["test"].items()
            if isinstance(value, float | int) and not isinstance(value, bool)
        }
        name = f"{arch}-{loss}-{dataset}@{version}-fold{result.fold}-seed{result.seed}"
        with (
            tempfile.TemporaryDirectory(prefix="contactlab-fold-") as tmp,
            mlflow.start_run(experiment_id=experiment_id, run_name=name) as run,
        ):
            mlflow.log_params(params)
            mlflow.log_metrics(metrics | {"train_seconds": result.train_seconds})
            mlflow.set_tag("contactlab.fold_model", "true")
            metadata = {"classes": list(classes), "window": manifest["window"]}
            artifact = export(result.model, Path(tmp) / "model.pt", metadata | params)
            mlflow.log_artifact(str(artifact), "deploy")
        run_ids.append(str(run.info.run_id))
    return {"experiment": FOLD_EXPERIMENT, "runs": run_ids}
