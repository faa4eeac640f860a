"""Training, evaluation and the champion rule, shared by the CLI, HTTP jobs and the worker."""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from functools import cache
from pathlib import Path

from dataset.versions import dataset_path, get_manifest

from ..settings import Settings
from ..workspace import Workspace


def registry_for(settings: Settings):  # type: ignore[no-untyped-def]
    uri = settings.mlflow_uri or f"sqlite:///{(settings.data_dir / 'mlflow.db').resolve()}"
    return _registry(uri, (settings.data_dir / "mlartifacts").resolve())


@cache
def _registry(uri: str, artifact_root: Path):  # type: ignore[no-untyped-def]
    """One registry per tracking URI: opening MLflow's store checks its schema, which is slow."""
    from trainer.registry import Registry

    return Registry(uri, artifact_root)


def fit_and_score(
    tables_dir: Path,
    dataset: str,
    version: int,
    config,
    progress: Callable[[float, str], None] | None = None,
    champion: tuple[int, Path] | None = None,
) -> dict:
    """Train one recipe and score it on the test split: pure computation, no registry, so it
    can run anywhere the dataset is readable (a local process, the worker's child, a Ray task).

    Returns the metrics, the training history, the TorchScript file and the plots as bytes, and
    the test predictions; with ``champion`` (its version and TorchScript file), the champion's
    predictions on the same test windows too, for the gate.
    """
    from trainer.data import classes_for, load_windows
    from trainer.errors import TrainerError
    from trainer.evaluate import metrics, plot_confusion, plot_curves, plot_embedding, predict
    from trainer.export import export
    from trainer.train import train

    config.validate()
    manifest = get_manifest(tables_dir, dataset, version)
    classes = classes_for(config.target)
    train_windows = load_windows(tables_dir, dataset, version, "train", config.target)
    test_windows = load_windows(tables_dir, dataset, version, "test", config.target)
    if len(test_windows) == 0:
        raise TrainerError(
            f"{dataset}@{version} has no test windows: build it from more runs "
            "(or with the random split)"
        )
    started = time.perf_counter()
    trained = train(config, train_windows, classes, progress)
    seconds = time.perf_counter() - started
    probs, embeddings = predict(trained.model, test_windows.x)
    predicted = probs.argmax(axis=1)
    scores = metrics(test_windows.y, predicted, classes)
    champion_predicted = None
    if champion is not None:
        champion_predicted = _predictions(champion[1], test_windows.x, classes)
    recipe = f"{config.arch} + {config.loss}, {config.target}"
    with tempfile.TemporaryDirectory(prefix="contactlab-train-") as tmp:
        work = Path(tmp)
        metadata = {
            "classes": list(classes),
            "dataset": dataset,
            "dataset_version": version,
            "window": manifest["window"],
            **config.params(),
        }
        artifact = export(trained.model, work / "model.pt", metadata)
        plots = [
            plot_confusion(scores, work / "confusion_matrix.png", f"{recipe}: test"),
            plot_embedding(
                embeddings,
                test_windows.y,
                classes,
                work / "embedding_pca.png",
                f"{recipe}: test embeddings (PCA)",
            ),
            plot_curves(trained.history, work / "training_curves.png", recipe),
        ]
        return {
            "config": config.params(),
            "metrics": scores,
            "history": trained.history,
            "train_seconds": seconds,
            "artifact": artifact.read_bytes(),
            "plots": {p.name: p.read_bytes() for p in plots},
            "pid": os.getpid(),
            "test_labels": test_windows.y,
            "test_predictions": predicted,
            "champion_version": None if champion is None else champion[0],
            "champion_predictions": champion_predicted,
        }


def _predictions(artifact: Path, x, classes: tuple[str, ...]):  # type: ignore[no-untyped-def]
    """A registered model's classes for windows ``x``; it must have the same classes."""
    from trainer.errors import TrainerError
    from trainer.evaluate import predict
    from trainer.export import load

    module, meta = load(artifact)
    if tuple(meta["classes"]) != tuple(classes):
        raise TrainerError(f"the champion's classes {meta['classes']} are not {list(classes)}")
    return predict(module, x)[0].argmax(axis=1)


def champion_for(ws: Workspace, target: str) -> tuple[int, Path] | None:
    """The current champion of ``target``'s model: (version, local TorchScript file)."""
    from trainer.registry import model_name

    registry = registry_for(ws.settings)
    name = model_name(target)
    version = registry.champion(name)
    return None if version is None else (version, registry.artifact(name, version))


def register(ws: Workspace, dataset: str, version: int, fitted: dict) -> dict:
    """Log a fitted model to the registry, with the champion gate's verdict on the same test
    windows stored on the version; move ``champion`` to it if the gate says so.

    ``fitted`` holds the champion's test predictions when the champion was known at fitting
    time (the worker's child computes them, so no evaluation runs in the worker itself); if
    the champion has changed since (another job promoted one), it is re-scored here.
    """
    from trainer.data import load_windows
    from trainer.gate import compare
    from trainer.registry import model_name
    from trainer.train import TrainConfig

    config = TrainConfig(**fitted["config"])
    tables = ws.tables
    manifest = get_manifest(tables, dataset, version)
    scores = fitted["metrics"]
    registry = registry_for(ws.settings)
    name = model_name(config.target)
    champion = registry.champion(name)
    if champion is None:
        promoted, reason, comparison = True, "first version", None
    else:
        champion_predicted = fitted.get("champion_predictions")
        if fitted.get("champion_version") != champion or champion_predicted is None:
            test = load_windows(tables, dataset, version, "test", config.target)
            champion_predicted = _predictions(
                registry.artifact(name, champion), test.x, tuple(scores["classes"])
            )
        verdict = compare(
            fitted["test_labels"], fitted["test_predictions"], champion_predicted, champion
        )
        promoted, reason = verdict.promote, f"{verdict.reason} on {dataset}@{version}"
        comparison = verdict.as_dict() | {"reason": reason}
    with tempfile.TemporaryDirectory(prefix="contactlab-register-") as tmp:
        work = Path(tmp)
        artifact = work / "model.pt"
        artifact.write_bytes(fitted["artifact"])
        plots = []
        for plot_name, data in fitted["plots"].items():
            (work / plot_name).write_bytes(data)
            plots.append(work / plot_name)
        params = config.params() | {
            "window": str(manifest["window"]),
            "train_seconds": round(fitted["train_seconds"], 2),
        }
        name, model_version, _run = registry.log(
            params=params,
            metrics=scores,
            manifest=manifest,
            dataset_path=dataset_path(tables, dataset),
            artifact=artifact,
            plots=plots,
            history=fitted["history"],
            target=config.target,
            comparison=comparison,
        )
    if promoted:
        registry.promote(name, model_version, reason)
    return {
        "model": name,
        "version": model_version,
        "metrics": scores,
        "dataset": dataset,
        "dataset_version": version,
        "champion": promoted,
        "champion_reason": reason,
        "comparison": comparison,
        "train_seconds": round(fitted["train_seconds"], 2),
        "recipe": fitted["config"],
    }


def train_model(
    ws: Workspace,
    dataset: str,
    version: int | None,
    config,  # trainer.train.TrainConfig
    progress: Callable[[float, str], None] | None = None,
) -> dict:
    """Train on ``dataset@version``'s train split, score its test split, register the model,
    and move ``champion`` to it if the gate finds it better on that same test split."""
    config.validate()
    tables = ws.tables
    v = get_manifest(tables, dataset, version)["version"]
    fitted = fit_and_score(tables, dataset, v, config, progress, champion_for(ws, config.target))
    return register(ws, dataset, v, fitted)


def evaluate_model(
    ws: Workspace, model_ref: str, dataset: str, version: int | None, split: str = "test"
) -> dict:
    """Score a registered model on any dataset version (e.g. another robot's) as it is."""
    from trainer.data import load_windows
    from trainer.errors import TrainerError
    from trainer.evaluate import metrics, predict
    from trainer.export import load
    from trainer.registry import ModelRef

    if split not in ("test", "all", "train"):
        raise TrainerError(f"unknown split {split!r}; choose test, train or all")
    ref = ModelRef.parse(model_ref)
    registry = registry_for(ws.settings)
    number, _ = registry.version(ref)
    module, meta = load(registry.artifact(ref.name, number))
    tables = ws.tables
    manifest = get_manifest(tables, dataset, version)
    windows = load_windows(
        tables, dataset, manifest["version"], None if split == "all" else split, meta["target"]
    )
    if len(windows) == 0:
        raise TrainerError(f"{dataset}@{manifest['version']} has no {split} windows")
    probs, _ = predict(module, windows.x)
    result = {
        "model": ref.name,
        "version": number,
        "dataset": dataset,
        "dataset_version": manifest["version"],
        "split": split,
        "metrics": metrics(windows.y, probs.argmax(axis=1), tuple(meta["classes"])),
    }
    result["run_id"] = registry.log_evaluation(result, manifest, dataset_path(tables, dataset))
    return result
