"""The model lifecycle: fit → score → register → compare with the champion → promote.

Every step is handed what it works on (the table store, the registry), never the application's
workspace, so the CLI, the HTTP jobs, the worker's training process and Ray tasks all run the
same code. ``fit_and_score`` is pure computation (no registry), so it can run anywhere the
dataset is readable; ``register`` is the one writer to the registry.
"""

from __future__ import annotations

import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from dataset.storage import TableStore
from dataset.versions import dataset_path, get_manifest

from .records import ComparisonRecord, Metrics, ModelMetadata, Recipe, Registration, RunParams
from .registry import Registry

if TYPE_CHECKING:
    import numpy as np

    from .data import Windows
    from .train import TrainConfig, TrainedModel


@dataclass(frozen=True, eq=False)  # it holds arrays: == between two would be ambiguous
class FitResult:
    """A recipe fitted and scored on a version's test split, ready to register anywhere (it
    crosses a process pipe or comes back from a Ray task as it is)."""

    config: Recipe
    metrics: Metrics
    history: dict[str, list[float]]  # per epoch: losses, validation macro-F1, seconds
    train_seconds: float
    artifact: bytes  # the TorchScript file
    plots: dict[str, bytes]  # PNG files by name
    pid: int  # the process that fitted it
    test_labels: np.ndarray
    test_predictions: np.ndarray
    champion_version: int | None = None  # the champion it was scored beside, if any
    champion_predictions: np.ndarray | None = None  # that champion's, on the same windows


def fit_and_score(
    tables: TableStore,
    dataset: str,
    version: int,
    config: TrainConfig,
    progress: Callable[[float, str], None] | None = None,
    champion: tuple[int, Path] | None = None,
) -> FitResult:
    """Train one recipe and score it on the test split: pure computation, no registry, so it
    can run anywhere the dataset is readable (a local process, the worker's child, a Ray task).

    Returns the metrics, the training history, the TorchScript file and the plots as bytes, and
    the test predictions; with ``champion`` (its version and TorchScript file), the champion's
    predictions on the same test windows too, for the gate.
    """
    from .calibration import quiet_level
    from .data import classes_for
    from .evaluate import metrics, predict
    from .train import train

    config.validate()
    manifest = get_manifest(tables, dataset, version)
    classes = classes_for(config.target)
    train_windows, test_windows = _train_and_test(tables, dataset, version, config.target)
    started = time.perf_counter()
    trained = train(config, train_windows, classes, progress)
    seconds = time.perf_counter() - started
    probs, embeddings = predict(trained.model, test_windows.x)
    predicted = probs.argmax(axis=1)
    scores = metrics(test_windows.y, predicted, classes)
    champion_predicted = None
    if champion is not None:
        champion_predicted = _predictions(champion[1], test_windows.x, classes)
    metadata: ModelMetadata = {
        **config.params(),
        "classes": list(classes),
        "dataset": dataset,
        "dataset_version": version,
        "window": manifest["window"],
        # the level a calibration brings a new robot's quiet τ_ext to (trainer.calibration)
        "quiet_level": quiet_level(train_windows.x, train_windows.y).tolist(),
    }
    artifact, plots = _files(trained, metadata, scores, embeddings, test_windows.y)
    return FitResult(
        config=config.params(),
        metrics=scores,
        history=trained.history,
        train_seconds=seconds,
        artifact=artifact,
        plots=plots,
        pid=os.getpid(),
        test_labels=test_windows.y,
        test_predictions=predicted,
        champion_version=None if champion is None else champion[0],
        champion_predictions=champion_predicted,
    )


def _train_and_test(
    tables: TableStore, dataset: str, version: int, target: str
) -> tuple[Windows, Windows]:
    """The version's train and test windows; TrainerError if there is nothing to test on."""
    from .data import load_windows
    from .errors import TrainerError

    train_windows = load_windows(tables, dataset, version, "train", target)
    test_windows = load_windows(tables, dataset, version, "test", target)
    if len(test_windows) == 0:
        raise TrainerError(
            f"{dataset}@{version} has no test windows: build it from more runs "
            "(or with the random split)"
        )
    return train_windows, test_windows


def _files(
    trained: TrainedModel,
    metadata: ModelMetadata,
    scores: Metrics,
    embeddings: np.ndarray,
    test_y: np.ndarray,
) -> tuple[bytes, dict[str, bytes]]:
    """The TorchScript file (with ``metadata``) and the plots, as bytes by file name."""
    from .evaluate import plot_confusion, plot_curves, plot_embedding
    from .export import export

    config, classes = trained.config, trained.classes
    recipe = f"{config.arch} + {config.objective}, {config.target}"
    with tempfile.TemporaryDirectory(prefix="contactlab-train-") as tmp:
        work = Path(tmp)
        artifact = export(trained.model, work / "model.pt", metadata)
        plots = [
            plot_confusion(scores, work / "confusion_matrix.png", f"{recipe}: test"),
            plot_embedding(
                embeddings,
                test_y,
                classes,
                work / "embedding_pca.png",
                f"{recipe}: test embeddings (PCA)",
            ),
            plot_curves(trained.history, work / "training_curves.png", recipe),
        ]
        return artifact.read_bytes(), {p.name: p.read_bytes() for p in plots}


def _predictions(artifact: Path, x: np.ndarray, classes: tuple[str, ...]) -> np.ndarray:
    """A registered model's classes for windows ``x``; it must have the same classes."""
    from .errors import TrainerError
    from .evaluate import predict
    from .export import load

    module, meta = load(artifact)
    if tuple(meta["classes"]) != tuple(classes):
        raise TrainerError(f"the champion's classes {meta['classes']} are not {list(classes)}")
    predicted: np.ndarray = predict(module, x)[0].argmax(axis=1)
    return predicted


def champion_for(registry: Registry, target: str) -> tuple[int, Path] | None:
    """The current champion of ``target``'s model: (version, local TorchScript file)."""
    from .model_ref import model_name

    name = model_name(target)
    version = registry.champion(name)
    return None if version is None else (version, registry.artifact(name, version))


def register(
    tables: TableStore, registry: Registry, dataset: str, version: int, fitted: FitResult
) -> Registration:
    """Log a fitted model to the registry, with the champion gate's verdict on the same test
    windows stored on the version; move ``champion`` to it if the gate says so."""
    from .model_ref import model_name
    from .train import TrainConfig

    config = TrainConfig.from_params(fitted.config)
    manifest = get_manifest(tables, dataset, version)
    scores = fitted.metrics
    name = model_name(config.target)
    promoted, reason, comparison = _verdict(tables, registry, name, dataset, version, fitted)
    with tempfile.TemporaryDirectory(prefix="contactlab-register-") as tmp:
        work = Path(tmp)
        artifact = work / "model.pt"
        artifact.write_bytes(fitted.artifact)
        plots = []
        for plot_name, data in fitted.plots.items():
            (work / plot_name).write_bytes(data)
            plots.append(work / plot_name)
        params: RunParams = {
            **config.params(),
            "window": str(manifest["window"]),
            "train_seconds": round(fitted.train_seconds, 2),
        }
        name, model_version, _run = registry.log(
            params=params,
            metrics=scores,
            manifest=manifest,
            dataset_path=dataset_path(tables, dataset),
            artifact=artifact,
            plots=plots,
            history=fitted.history,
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
        "train_seconds": round(fitted.train_seconds, 2),
        # The network's epochs (selection scoring included), for the throughput benchmark.
        "epoch_seconds": [round(s, 3) for s in fitted.history.get("epoch_seconds", [])],
        "recipe": fitted.config,
    }


def _verdict(
    tables: TableStore,
    registry: Registry,
    name: str,
    dataset: str,
    version: int,
    fitted: FitResult,
) -> tuple[bool, str, ComparisonRecord | None]:
    """(promote, why, the comparison) of a fitted model against ``name``'s champion.

    ``fitted`` holds the champion's test predictions when the champion was known at fitting
    time (the worker's child computes them, so no evaluation runs in the worker itself); if
    the champion has changed since (another job promoted one), it is re-scored here.
    """
    from .data import load_windows
    from .gate import compare

    champion = registry.champion(name)
    if champion is None:
        return True, "first version", None
    champion_predicted = fitted.champion_predictions
    if fitted.champion_version != champion or champion_predicted is None:
        test = load_windows(tables, dataset, version, "test", fitted.config["target"])
        champion_predicted = _predictions(
            registry.artifact(name, champion), test.x, tuple(fitted.metrics["classes"])
        )
    verdict = compare(fitted.test_labels, fitted.test_predictions, champion_predicted, champion)
    reason = f"{verdict.reason} on {dataset}@{version}"
    return verdict.promote, reason, verdict.as_dict() | {"reason": reason}


def train_model(
    tables: TableStore,
    registry: Registry,
    dataset: str,
    version: int | None,
    config: TrainConfig,
    progress: Callable[[float, str], None] | None = None,
) -> Registration:
    """Train on ``dataset@version``'s train split, score its test split, register the model,
    and move ``champion`` to it if the gate finds it better on that same test split."""
    config.validate()
    v = get_manifest(tables, dataset, version)["version"]
    champion = champion_for(registry, config.target)
    fitted = fit_and_score(tables, dataset, v, config, progress, champion)
    return register(tables, registry, dataset, v, fitted)


def predict_registered(
    registry: Registry, name: str, version: int | None, x: np.ndarray
) -> tuple[int, tuple[str, ...], np.ndarray]:
    """A registered version's (default: the champion's) class probabilities for windows
    ``x`` of shape (n, 28, 28): (version number, class names, probabilities)."""
    from .evaluate import predict
    from .export import load
    from .model_ref import ModelRef

    number, _ = registry.version(ModelRef(name, version, None if version else "champion"))
    module, meta = load(registry.artifact(name, number))
    probs, _ = predict(module, x)
    return number, tuple(meta["classes"]), probs
