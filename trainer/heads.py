"""The classifier head of a deep-metric-learning recipe, after its embedding has trained.

The dense classifier first trains on the frozen embeddings ("after", as in the paper's
two-step pipeline); with ``head="finetune"``, network and classifier then train jointly at a
small learning rate. Both keep the epoch with the best validation macro-F1 of the head.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import TYPE_CHECKING, cast

import torch
from torch import nn

from .batches import Tensors, embed
from .evaluate import macro_f1
from .networks import Classifier

if TYPE_CHECKING:
    from .train import TrainConfig

__all__ = ["finetune", "train_classifier"]


def _head_f1(
    embedder: nn.Module,
    classifier: Classifier,
    x_or_e: torch.Tensor,
    y: torch.Tensor,
    on_embeddings: bool,
) -> float:
    net = classifier if on_embeddings else nn.Sequential(embedder, classifier)
    predicted = embed(net, x_or_e).argmax(1)
    return macro_f1(y.cpu().numpy(), predicted.cpu().numpy())


def _fit_keeping_best(
    module: nn.Module,
    inputs: torch.Tensor,
    targets: torch.Tensor,
    loss_fn: nn.Module,
    optimizer: torch.optim.Optimizer,
    generator: torch.Generator,
    config: TrainConfig,
    *,
    epochs: int,
    patience: int,
    score: Callable[[], float],
    curve: list[float],
    best: tuple[float, dict[str, torch.Tensor] | None],
) -> dict[str, torch.Tensor] | None:
    """Train ``module`` on shuffled batches, scoring each epoch; the state of the best score
    (or the ``best`` it started from), early-stopped after ``patience`` epochs without gain."""
    best_f1, best_state = best
    waited = 0
    for _ in range(epochs):
        module.train()
        order = torch.randperm(len(targets), generator=generator).to(targets.device)
        for i in range(0, len(order), config.batch_size):
            batch = order[i : i + config.batch_size]
            loss = loss_fn(module(inputs[batch]), targets[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        f1 = score()
        curve.append(f1)
        if f1 > best_f1:
            best_f1, waited, best_state = f1, 0, copy.deepcopy(module.state_dict())
        else:
            waited += 1
            if waited >= patience:
                break
    return best_state


def _class_weighted_ce(y_fit: torch.Tensor, n_classes: int) -> nn.CrossEntropyLoss:
    counts = torch.bincount(y_fit, minlength=n_classes).float()
    weight = (counts.sum() / counts.clamp(min=1)) * (counts > 0)  # balance rare classes
    return nn.CrossEntropyLoss(weight=weight / weight.sum() * (counts > 0).sum())


def train_classifier(
    embedder: nn.Module,
    classifier: Classifier,
    data: Tensors,
    config: TrainConfig,
    history: dict[str, list[float]],
) -> None:
    """The dense classifier on frozen embeddings, selected by validation macro-F1."""
    x_fit, y_fit, x_val, y_val = data.x_fit, data.y_fit, data.x_val, data.y_val
    e_fit, e_val = embed(embedder, x_fit), embed(embedder, x_val)
    loss_fn = _class_weighted_ce(y_fit, cast(nn.Linear, classifier.layers[-1]).out_features)
    history["classifier_val_f1"] = []
    best = _fit_keeping_best(
        classifier,
        e_fit,
        y_fit,
        loss_fn,
        torch.optim.Adam(classifier.parameters(), lr=3e-3),
        torch.Generator().manual_seed(config.seed),
        config,
        epochs=config.classifier_epochs,
        patience=2 * config.patience,
        score=lambda: _head_f1(embedder, classifier, e_val, y_val, on_embeddings=True),
        curve=history["classifier_val_f1"],
        best=(-1.0, None),
    )
    # classifier_epochs ≥ 1 (not validated: 0 fails here as it always did); F1 ≥ 0 beats -1.
    assert best is not None
    classifier.load_state_dict(best)


def finetune(
    embedder: nn.Module,
    classifier: Classifier,
    data: Tensors,
    config: TrainConfig,
    history: dict[str, list[float]],
) -> None:
    """Network and classifier trained jointly with cross-entropy at a small learning rate,
    starting from the frozen result and keeping it unless validation macro-F1 improves."""
    x_fit, y_fit, x_val, y_val = data.x_fit, data.y_fit, data.x_val, data.y_val
    net = nn.Sequential(embedder, classifier)
    loss_fn = _class_weighted_ce(y_fit, cast(nn.Linear, classifier.layers[-1]).out_features)
    history["finetune_val_f1"] = []
    best = _fit_keeping_best(
        net,
        x_fit,
        y_fit,
        loss_fn,
        torch.optim.Adam(net.parameters(), lr=config.finetune_lr),
        torch.Generator().manual_seed(config.seed + 1),
        config,
        epochs=config.finetune_epochs,
        patience=config.patience,
        score=lambda: _head_f1(embedder, classifier, x_val, y_val, on_embeddings=False),
        curve=history["finetune_val_f1"],
        best=(max(history["classifier_val_f1"]), copy.deepcopy(net.state_dict())),
    )
    assert best is not None  # it starts from the frozen result
    net.load_state_dict(best)
