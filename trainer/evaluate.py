"""Scores on a test split (the paper's Tables II and III) and the plots people look at; a
registered model scored as it is on any dataset version (``evaluate_model``)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from .records import ClassMetrics, Evaluation, Metrics

if TYPE_CHECKING:
    from dataset.storage import TableStore

    from .export import Deployable
    from .registry import Registry

BATCH = 4096


def predict(
    model: Deployable | torch.jit.ScriptModule, x: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(probabilities (n, classes), embeddings (n, 64)) from a Deployable or its TorchScript."""
    probs, embs = [], []
    with torch.no_grad():
        for i in range(0, len(x), BATCH):
            batch = torch.from_numpy(np.array(x[i : i + BATCH], dtype=np.float32))
            probs.append(model(batch).numpy())
            embs.append(model.embed(batch).numpy())
    return np.concatenate(probs), np.concatenate(embs)


def macro_f1(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    """Mean F1 over the classes that occur in either labels or predictions: the selection
    score, blind to class imbalance. A class absent from both (a fold without collisions)
    counts for nothing, a class only predicted scores 0, and no classes at all score 0.

    It is scikit-learn's ``f1_score(average="macro", labels=<those classes>,
    zero_division=0)``, and a test holds it to that. It is counted here because importing
    ``sklearn.metrics`` costs about a second (scipy with it). The selection rule scores
    every epoch, so a training command paid that second inside its first epoch.
    """
    y_true, y_pred = np.ravel(y_true), np.ravel(y_pred)
    if len(y_true) != len(y_pred):
        raise ValueError(f"{len(y_true)} labels against {len(y_pred)} predictions")
    present, codes = np.unique(np.concatenate([y_true, y_pred]), return_inverse=True)
    if not len(present):
        return 0.0
    true_codes, pred_codes = codes[: len(y_true)], codes[len(y_true) :]
    hits = np.bincount(true_codes[true_codes == pred_codes], minlength=len(present))
    # F1 = 2·tp / (true + predicted); every class here occurs, so no denominator is 0.
    counts = np.bincount(true_codes, minlength=len(present))
    counts += np.bincount(pred_codes, minlength=len(present))
    return float(np.mean(2 * hits / counts))


def knn_predict(
    reference: torch.Tensor,
    reference_y: torch.Tensor,
    query: torch.Tensor,
    n_classes: int,
    k: int = 5,
    batch: int = 1024,
) -> torch.Tensor:
    """Majority vote of the k nearest reference embeddings (Euclidean), at most ``batch``
    queries at a time and never a distance block over 2**24 entries (64 MB), so memory stays
    flat however many queries and references there are. Ties go to the lower class index."""
    k = min(k, len(reference))
    batch = max(1, min(batch, 2**24 // max(len(reference), 1)))
    out = []
    for i in range(0, len(query), batch):
        distances = torch.cdist(query[i : i + batch], reference)
        nearest = distances.topk(k, dim=1, largest=False).indices
        votes = torch.nn.functional.one_hot(reference_y[nearest], n_classes).sum(dim=1)
        out.append(votes.argmax(dim=1))
    return torch.cat(out) if out else reference_y[:0]


def metrics(y_true: np.ndarray, y_pred: np.ndarray, classes: tuple[str, ...]) -> Metrics:
    """Accuracy, contact-vs-no-contact accuracy, per-class precision/recall, detection
    failures (missed) and false alarms per class, and the confusion matrix (rows: true)."""
    k = len(classes)
    matrix = np.zeros((k, k), dtype=int)
    np.add.at(matrix, (y_true, y_pred), 1)
    per_class: dict[str, ClassMetrics] = {}
    for i, name in enumerate(classes):
        tp = int(matrix[i, i])
        support = int(matrix[i].sum())
        predicted = int(matrix[:, i].sum())
        per_class[name] = {
            "support": support,
            "precision": tp / predicted if predicted else 0.0,
            "recall": tp / support if support else 0.0,
            "detection_failures": support - tp,
            "false_alarms": predicted - tp,
        }
    contact_true, contact_pred = y_true != 0, y_pred != 0  # class 0 is non_contact
    n = max(len(y_true), 1)
    return {
        "accuracy": float((y_true == y_pred).sum() / n),
        "contact_accuracy": float((contact_true == contact_pred).sum() / n),
        "classes": list(classes),
        "confusion_matrix": matrix.tolist(),
        "per_class": per_class,
        "windows": len(y_true),
    }


def plot_confusion(result: Metrics, path: Path, title: str) -> Path:
    from matplotlib.figure import Figure  # not pyplot: no GUI state, and quicker to import

    matrix = np.array(result["confusion_matrix"])
    fig = Figure(figsize=(4.8, 4.2))
    ax = fig.subplots()
    ax.imshow(matrix, cmap="Blues")
    ax.set_xticks(range(len(result["classes"])), result["classes"], rotation=35, ha="right")
    ax.set_yticks(range(len(result["classes"])), result["classes"])
    ax.set_xlabel("predicted")
    ax.set_ylabel("true")
    for (i, j), v in np.ndenumerate(matrix):
        ax.text(
            j,
            i,
            str(v),
            ha="center",
            va="center",
            color="white" if v > matrix.max() / 2 else "black",
        )
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_embedding(
    embeddings: np.ndarray, y: np.ndarray, classes: tuple[str, ...], path: Path, title: str
) -> Path:
    """PCA of the test embeddings coloured by class (the paper's Fig. 5)."""
    from matplotlib.figure import Figure  # not pyplot: no GUI state, and quicker to import

    centred = embeddings - embeddings.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=False)
    xy = centred @ vt[:2].T
    fig = Figure(figsize=(5, 4.2))
    ax = fig.subplots()
    for i, name in enumerate(classes):
        sel = y == i
        if sel.any():
            ax.scatter(xy[sel, 0], xy[sel, 1], s=6, alpha=0.6, label=name)
    ax.set_xlabel("PC 1")
    ax.set_ylabel("PC 2")
    ax.legend(fontsize=7, markerscale=2)
    ax.set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def plot_curves(history: dict[str, list[float]], path: Path, title: str) -> Path:
    from matplotlib.figure import Figure  # not pyplot: no GUI state, and quicker to import

    fig = Figure(figsize=(8, 3.2))
    left, right = fig.subplots(1, 2)
    left.plot(history.get("train_loss", []), label="train")
    left.plot(history.get("val_loss", []), label="validation")
    left.set_xlabel("epoch")
    left.set_ylabel("objective")
    left.legend()
    right.plot(history.get("val_f1", []), label="network")
    right.plot(history.get("classifier_val_f1", []), label="classifier")
    right.plot(history.get("finetune_val_f1", []), label="fine-tuned")
    right.set_xlabel("epoch")
    right.set_ylabel("validation macro-F1 (selection)")
    right.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return path


def classify(model: Deployable | torch.jit.ScriptModule, x: np.ndarray) -> np.ndarray:
    """The predicted class of each window, a batch at a time (no embeddings kept)."""
    out = []
    with torch.no_grad():
        for i in range(0, len(x), BATCH):
            batch = torch.from_numpy(np.array(x[i : i + BATCH], dtype=np.float32))
            out.append(model(batch).argmax(dim=1).numpy())
    return np.concatenate(out) if out else np.empty(0, dtype=np.int64)


def evaluate_model(
    tables: TableStore,
    registry: Registry,
    model_ref: str,
    dataset: str,
    version: int | None,
    subset: str = "test",
) -> Evaluation:
    """Score a registered model on any dataset version (e.g. another robot's) as it is:
    on one of its split names, or ``all`` of it (``EVALUATION_SUBSETS``)."""
    from dataset.versions import dataset_path, get_manifest
    from dataset.vocabulary import EVALUATION_SUBSETS

    from .data import load_windows
    from .errors import TrainerError
    from .export import load
    from .model_ref import ModelRef

    if subset not in EVALUATION_SUBSETS:
        raise TrainerError(f"unknown split {subset!r}; choose {', '.join(EVALUATION_SUBSETS)}")
    ref = ModelRef.parse(model_ref)
    number, _ = registry.version(ref)
    module, meta = load(registry.artifact(ref.name, number))
    manifest = get_manifest(tables, dataset, version)
    windows = load_windows(
        tables, dataset, manifest["version"], None if subset == "all" else subset, meta["target"]
    )
    if len(windows) == 0:
        raise TrainerError(f"{dataset}@{manifest['version']} has no {subset} windows")
    probs, _ = predict(module, windows.x)
    result: Evaluation = {
        "model": ref.name,
        "version": number,
        "dataset": dataset,
        "dataset_version": manifest["version"],
        "split": subset,
        "metrics": metrics(windows.y, probs.argmax(axis=1), tuple(meta["classes"])),
    }
    path = dataset_path(tables, dataset)
    result["run_id"] = registry.log_evaluation(result, manifest, path)
    return result
