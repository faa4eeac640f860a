"""Training one recipe: embedding network + objective, then (for DML) the classifier.

DML objectives train the embedding first, with early stopping on the validation split's
objective loss; the classifier is then trained on the frozen embeddings ("after", as in the
paper's two-step pipeline). The cross-entropy baseline trains network and classifier jointly.
Batches are class-balanced (pytorch-metric-learning's MPerClassSampler); every source of
randomness is seeded.
"""

from __future__ import annotations

import copy
import random
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import numpy as np
import torch
from pytorch_metric_learning.samplers import MPerClassSampler
from torch import nn

from .data import Normalizer, Windows, carve_validation
from .errors import TrainerError
from .export import Deployable
from .networks import NETWORKS, Classifier
from .objectives import LOSSES, make_objective

Progress = Callable[[float, str], None]  # fraction done, what is happening


@dataclass(frozen=True)
class TrainConfig:
    arch: str = "conv1d"
    loss: str = "triplet"
    target: str = "3class"
    epochs: int = 30
    seed: int = 0
    batch_size: int = 64
    lr: float = 1e-3
    patience: int = 8
    min_epochs: int = 10  # validation scores are noisy early on: never stop before this
    classifier_epochs: int = 40

    def validate(self) -> None:
        if self.arch not in NETWORKS:
            raise TrainerError(f"unknown arch {self.arch!r}; choose {', '.join(NETWORKS)}")
        if self.loss not in LOSSES:
            raise TrainerError(f"unknown loss {self.loss!r}; choose {', '.join(LOSSES)}")
        if self.epochs < 1 or self.batch_size < 4:
            raise TrainerError("epochs must be at least 1 and batch size at least 4")

    def params(self) -> dict:
        return asdict(self)


@dataclass
class TrainedModel:
    model: Deployable
    classes: tuple[str, ...]
    config: TrainConfig
    history: dict[str, list[float]] = field(default_factory=dict)


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def _batches(y: np.ndarray, batch_size: int, n_classes: int, seed: int):
    present = len(np.unique(y))
    per_class = max(2, batch_size // max(present, 1))
    torch.manual_seed(seed)
    sampler = MPerClassSampler(
        y,
        m=per_class,
        batch_size=per_class * present,
        length_before_new_iter=max(len(y), per_class * present),
    )
    indices = list(iter(sampler))
    size = per_class * present
    return [indices[i : i + size] for i in range(0, len(indices) - size + 1, size)]


def train(
    config: TrainConfig, data: Windows, classes: tuple[str, ...], progress: Progress | None = None
) -> TrainedModel:
    config.validate()
    if len(np.unique(data.y)) < 2:
        raise TrainerError("the training split holds fewer than two classes")
    seed_everything(config.seed)
    dev = device()
    fit, val = carve_validation(data, config.seed)
    norm = Normalizer.fit(fit.x)
    x_fit = torch.from_numpy(norm.apply(fit.x)).to(dev)
    y_fit = torch.from_numpy(fit.y).to(dev)
    x_val = torch.from_numpy(norm.apply(val.x)).to(dev)
    y_val = torch.from_numpy(val.y).to(dev)

    embedder = NETWORKS[config.arch]().to(dev)
    classifier = Classifier(len(classes)).to(dev)
    objective = make_objective(config.loss, len(classes), config.seed).to(dev)
    history: dict[str, list[float]] = {"train_loss": [], "val_loss": [], "val_accuracy": []}

    def scores(x: torch.Tensor) -> torch.Tensor:
        emb = embedder(x)
        return classifier(emb) if objective.joint_classifier else emb

    params = [*embedder.parameters(), *objective.parameters()]
    if objective.joint_classifier:
        params += list(classifier.parameters())
    optimizer = torch.optim.Adam(params, lr=config.lr)
    best, best_loss, waited = None, float("inf"), 0
    for epoch in range(config.epochs):
        embedder.train()
        if hasattr(objective, "centres"):
            with torch.no_grad():
                objective.refresh(embedder.eval()(x_fit), y_fit)
            embedder.train()
        losses = []
        for batch in _batches(fit.y, config.batch_size, len(classes), config.seed + epoch):
            loss = objective(scores(x_fit[batch]), y_fit[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        embedder.eval()
        with torch.no_grad():
            val_loss = objective(scores(x_val), y_val).item()
        history["train_loss"].append(float(np.mean(losses)) if losses else float("nan"))
        history["val_loss"].append(val_loss)
        if objective.joint_classifier:
            history["val_accuracy"].append(_accuracy(classifier, embedder, x_val, y_val))
        if progress:
            progress(
                (epoch + 1) / config.epochs * (1.0 if objective.joint_classifier else 0.8),
                f"epoch {epoch + 1}: val loss {val_loss:.4f}",
            )
        # The baseline stops on validation accuracy: its cross-entropy on the imbalanced
        # validation split rises as balanced batches shift its priors, long before it is done.
        score = -history["val_accuracy"][-1] if objective.joint_classifier else val_loss
        if score < best_loss - 1e-6:
            best_loss, waited = score, 0
            best = copy.deepcopy((embedder.state_dict(), classifier.state_dict()))
        else:
            waited += 1
            if waited >= config.patience and epoch + 1 >= config.min_epochs:
                break
    if best is not None:
        embedder.load_state_dict(best[0])
        classifier.load_state_dict(best[1])
    if not objective.joint_classifier:
        _train_classifier(embedder, classifier, x_fit, y_fit, x_val, y_val, config, history)
    if progress:
        progress(1.0, "trained")
    model = Deployable(embedder.eval(), classifier.eval(), norm.mean, norm.std)
    return TrainedModel(model, classes, config, history)


def _accuracy(
    classifier: nn.Module, embedder: nn.Module, x: torch.Tensor, y: torch.Tensor
) -> float:
    with torch.no_grad():
        return float((classifier(embedder(x)).argmax(1) == y).float().mean())


def _train_classifier(embedder, classifier, x_fit, y_fit, x_val, y_val, config, history) -> None:
    """The dense classifier on frozen embeddings, early-stopped on validation accuracy."""
    with torch.no_grad():
        e_fit, e_val = embedder.eval()(x_fit), embedder(x_val)
    counts = torch.bincount(y_fit, minlength=classifier.layers[-1].out_features).float()
    weight = (counts.sum() / counts.clamp(min=1)) * (counts > 0)  # balance rare classes
    loss_fn = nn.CrossEntropyLoss(weight=weight / weight.sum() * (counts > 0).sum())
    optimizer = torch.optim.Adam(classifier.parameters(), lr=3e-3)
    generator = torch.Generator().manual_seed(config.seed)
    best, best_acc, waited = None, -1.0, 0
    for _ in range(config.classifier_epochs):
        classifier.train()
        order = torch.randperm(len(y_fit), generator=generator).to(y_fit.device)
        for i in range(0, len(order), config.batch_size):
            batch = order[i : i + config.batch_size]
            loss = loss_fn(classifier(e_fit[batch]), y_fit[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        classifier.eval()
        with torch.no_grad():
            acc = float((classifier(e_val).argmax(1) == y_val).float().mean())
        history["val_accuracy"].append(acc)
        if acc > best_acc:
            best_acc, waited, best = acc, 0, copy.deepcopy(classifier.state_dict())
        else:
            waited += 1
            if waited >= 2 * config.patience:
                break
    if best is not None:
        classifier.load_state_dict(best)
