"""Training one recipe: embedding network + objective, then (for DML) the classifier.

DML objectives train the embedding first; the classifier is then trained on the frozen
embeddings ("after", as in the paper's two-step pipeline) and, with ``head="finetune"``,
network and classifier are then trained jointly at a small learning rate. The cross-entropy
baseline trains network and classifier jointly from the start.

One selection rule for every objective and phase: keep the epoch with the best validation
macro-F1 of the downstream decision — a k-nearest-neighbour vote of the validation embeddings
against the fit embeddings while the embedding trains, the classifier head otherwise. All
scoring runs in batches, so memory grows with the data (its windows and 64-d embeddings), never
with its square. Batches are class-balanced, drawn from a generator seeded by the recipe;
deterministic algorithms and a recorded thread count make a recipe reproducible on CPU.
(``heads`` trains the DML classifier head; ``batches`` walks the data.)
"""

from __future__ import annotations

import copy
import random
import sys
import time
from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from typing import Any, cast

import numpy as np
import torch
from torch import nn

from . import batches
from .batches import Tensors, balanced_batches, embed
from .data import Normalizer, Windows, carve_validation
from .errors import TrainerError
from .evaluate import knn_predict, macro_f1
from .export import Deployable
from .heads import finetune, train_classifier
from .inputs import InputTransform, relative_mask, represent
from .networks import NETWORKS, Classifier
from .objectives import Objective, make_objective
from .records import Recipe
from .vocabulary import ARCHITECTURES, DEFAULT_INPUTS, HEADS, OBJECTIVES

Progress = Callable[[float, str], None]  # fraction done, what is happening

NEIGHBOURS = 5


@dataclass(frozen=True)
class TrainConfig:
    arch: str = "conv1d"
    objective: str = "triplet"  # recorded as ``loss``, the CLI's and the HTTP body's name
    target: str = "3class"
    epochs: int = 30
    seed: int = 0
    batch_size: int = 64
    lr: float = 1e-3
    patience: int = 8
    min_epochs: int = 10  # validation scores are noisy early on: never stop before this
    classifier_epochs: int = 40
    # DML only: classifier on frozen embeddings, or then fine-tuned jointly. Fine-tuned is the
    # default: its validation macro-F1 was higher on the demo-size data (README, "Heads").
    head: str = "finetune"
    finetune_lr: float = 1e-4
    finetune_epochs: int = 10
    margin: float = 1.0  # triplet: TF's TripletSemiHardLoss default
    squared: bool = False  # triplet: squared instead of plain Euclidean distances
    # Float sums depend on how work is split across threads: part of the recipe, recorded.
    threads: int = field(default_factory=torch.get_num_threads)
    inputs: str = DEFAULT_INPUTS  # the representation (trainer.inputs), applied inside the model

    def validate(self) -> None:
        if self.arch not in ARCHITECTURES:
            raise TrainerError(f"unknown arch {self.arch!r}; choose {', '.join(ARCHITECTURES)}")
        if self.objective not in OBJECTIVES:
            raise TrainerError(f"unknown loss {self.objective!r}; choose {', '.join(OBJECTIVES)}")
        if self.head not in HEADS:
            raise TrainerError(f"unknown head {self.head!r}; choose {', '.join(HEADS)}")
        if self.epochs < 1 or self.batch_size < 4:
            raise TrainerError("epochs must be at least 1 and batch size at least 4")
        if self.threads < 1:
            raise TrainerError("threads must be at least 1")
        relative_mask(self.inputs)  # TrainerError naming the choices if unknown

    def params(self) -> Recipe:
        """The recipe as recorded (MLflow params, job requests, fitted results): the objective
        under ``loss``, the name users give it. (A test keeps ``Recipe`` to these fields.)"""
        return cast(
            Recipe, {("loss" if k == "objective" else k): v for k, v in asdict(self).items()}
        )

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> TrainConfig:
        """The config a recorded recipe (``params()``, or part of one) stands for."""
        fields = dict(params)
        if "loss" in fields:
            fields["objective"] = fields.pop("loss")
        return cls(**fields)


@dataclass
class TrainedModel:
    model: Deployable
    classes: tuple[str, ...]
    config: TrainConfig
    history: dict[str, list[float]] = field(default_factory=dict)
    validation_runs: tuple[str, ...] = ()


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def device() -> torch.device:
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


@contextmanager
def deterministic(threads: int, dev: torch.device) -> Iterator[None]:
    """Deterministic kernels on ``threads`` threads for the block; the caller's settings after."""
    before = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    torch.set_num_threads(threads)
    # CUDA's deterministic cuBLAS needs an environment variable set before start-up: warn there.
    _use_deterministic(True, warn_only=dev.type != "cpu")
    try:
        yield
    finally:
        torch.set_num_threads(before[0])
        _use_deterministic(before[1], warn_only=False)


def _use_deterministic(mode: bool, warn_only: bool) -> None:
    """``torch.use_deterministic_algorithms``, which first imports TorchInductor to set its
    flag too (2-4 s of every training command here). Nothing compiles with Inductor in this
    process unless it is loaded, so until then the kernel flag alone is set."""
    if "torch._inductor.config" in sys.modules:
        torch.use_deterministic_algorithms(mode, warn_only=warn_only)
    else:
        torch._C._set_deterministic_algorithms(mode, warn_only=warn_only)


def train(
    config: TrainConfig, data: Windows, classes: tuple[str, ...], progress: Progress | None = None
) -> TrainedModel:
    config.validate()
    if len(np.unique(data.y)) < 2:
        raise TrainerError("the training split holds fewer than two classes")
    dev = device()
    with deterministic(config.threads, dev):
        return _train(config, data, classes, progress, dev)


def _train(
    config: TrainConfig,
    data: Windows,
    classes: tuple[str, ...],
    progress: Progress | None,
    dev: torch.device,
) -> TrainedModel:
    seed_everything(config.seed)
    fit, val = carve_validation(data)
    for part in (fit, val):  # copies of the caller's windows: represented in place
        represent(config.inputs, part.x, out=part.x)
    norm = Normalizer.fit(fit.x)
    # The split made copies of the caller's windows: standardise those in place.
    tensors = Tensors.of(fit, val, norm, dev)
    n_classes = len(classes)

    embedder = NETWORKS[config.arch]().to(dev)
    classifier = Classifier(n_classes).to(dev)
    objective = make_objective(
        config.objective, n_classes, config.seed, margin=config.margin, squared=config.squared
    ).to(dev)
    keys = ("train_loss", "val_loss", "val_f1", "epoch_seconds")
    history: dict[str, list[float]] = {key: [] for key in keys}
    modules = (embedder, classifier, objective)
    _train_embedding(config, modules, tensors, fit.y, n_classes, history, progress)
    if not objective.joint_classifier:
        train_classifier(embedder, classifier, tensors, config, history)
        if config.head == "finetune":
            finetune(embedder, classifier, tensors, config, history)
    if progress:
        progress(1.0, "trained")
    inputs = InputTransform(config.inputs)
    model = Deployable(embedder.eval(), classifier.eval(), norm.mean, norm.std, inputs)
    runs = tuple(sorted(set(val.run_ids.tolist())))
    return TrainedModel(model, classes, config, history, runs)


def _train_embedding(
    config: TrainConfig,
    modules: tuple[nn.Module, Classifier, Objective],
    data: Tensors,
    fit_y: np.ndarray,
    n_classes: int,
    history: dict[str, list[float]],
    progress: Progress | None,
) -> None:
    """The network (with cross-entropy, and its classifier) epoch by epoch, selected by
    validation macro-F1 and early-stopped; the best epoch's weights are loaded at the end."""
    embedder, classifier, objective = modules
    joint = objective.joint_classifier
    scorer = nn.Sequential(embedder, classifier) if joint else embedder
    params = [*embedder.parameters(), *objective.parameters()]
    if joint:
        params += list(classifier.parameters())
    optimizer = torch.optim.Adam(params, lr=config.lr)
    rng = np.random.default_rng(config.seed)
    best, best_f1, waited = None, -1.0, 0
    for epoch in range(config.epochs):
        started = time.perf_counter()
        losses = _epoch(objective, embedder, scorer, optimizer, data, fit_y, config, rng)
        val_out = embed(scorer, data.x_val)
        if joint:
            f1 = macro_f1(data.y_val.cpu().numpy(), val_out.argmax(1).cpu().numpy())
        else:
            e_fit = embed(embedder, data.x_fit)
            f1 = knn_f1(e_fit, data.y_fit, val_out, data.y_val, n_classes)
        history["train_loss"].append(float(np.mean(losses)) if losses else float("nan"))
        history["val_loss"].append(_batched_objective(objective, val_out, data.y_val, config))
        history["val_f1"].append(f1)
        history["epoch_seconds"].append(time.perf_counter() - started)
        if progress:
            progress(
                (epoch + 1) / config.epochs * (1.0 if joint else 0.8),
                f"epoch {epoch + 1}: validation macro-F1 {f1:.4f}",
            )
        if f1 > best_f1:  # ties keep the earlier epoch
            best_f1, waited = f1, 0
            best = copy.deepcopy((embedder.state_dict(), classifier.state_dict()))
        else:
            waited += 1
            if waited >= config.patience and epoch + 1 >= config.min_epochs:
                break
    assert best is not None  # epochs ≥ 1 (validated), and the first F1 (≥ 0) beats -1
    embedder.load_state_dict(best[0])
    classifier.load_state_dict(best[1])


def _epoch(
    objective: Objective,
    embedder: nn.Module,
    scorer: nn.Module,
    optimizer: torch.optim.Optimizer,
    data: Tensors,
    fit_y: np.ndarray,
    config: TrainConfig,
    rng: np.random.Generator,
) -> list[float]:
    """One pass of class-balanced batches; the batches' losses."""
    if objective.needs_refresh:
        objective.refresh(embed(embedder, data.x_fit), data.y_fit)
    scorer.train()
    losses = []
    dev = data.x_fit.device
    for batch in balanced_batches(fit_y, config.batch_size, rng):
        batch = batch.to(dev)
        loss = objective(scorer(data.x_fit[batch]), data.y_fit[batch])
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
        losses.append(loss.item())
    return losses


def knn_f1(
    e_fit: torch.Tensor,
    y_fit: torch.Tensor,
    e_val: torch.Tensor,
    y_val: torch.Tensor,
    n_classes: int,
    batch: int | None = None,
) -> float:
    """Validation macro-F1 of a k-NN vote of validation embeddings among the fit embeddings."""
    predicted = knn_predict(e_fit, y_fit, e_val, n_classes, NEIGHBOURS, batch or batches.EVAL_BATCH)
    return macro_f1(y_val.cpu().numpy(), predicted.cpu().numpy())


def _batched_objective(
    objective: Objective, out: torch.Tensor, y: torch.Tensor, config: TrainConfig
) -> float:
    """The objective on validation batches, for the training curves only (not selection)."""
    with torch.no_grad():
        values = [
            objective(out[i : i + config.batch_size], y[i : i + config.batch_size]).item()
            for i in range(0, len(y), config.batch_size)
        ]
    return float(np.mean(values)) if values else float("nan")
