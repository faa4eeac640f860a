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

from .data import Normalizer, Windows, carve_validation
from .errors import TrainerError
from .evaluate import knn_predict, macro_f1
from .export import Deployable
from .inputs import InputTransform, relative_mask, represent
from .networks import NETWORKS, Classifier
from .objectives import Objective, make_objective
from .vocabulary import ARCHITECTURES, DEFAULT_INPUTS, HEADS, OBJECTIVES

Progress = Callable[[float, str], None]  # fraction done, what is happening

EVAL_BATCH = 1024  # windows per forward pass when scoring: bounds memory, not the result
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

    def params(self) -> dict[str, Any]:
        """The recipe as recorded (MLflow params, job requests, fitted results): the objective
        under ``loss``, the name users give it."""
        return {("loss" if k == "objective" else k): v for k, v in asdict(self).items()}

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


def balanced_batches(
    y: np.ndarray, batch_size: int, rng: np.random.Generator
) -> list[torch.Tensor]:
    """About one pass over ``y`` in batches holding m windows of every class present (as
    pytorch-metric-learning's MPerClassSampler, but drawn from ``rng``, not numpy's global
    state, so a concurrent caller cannot change the order)."""
    present = np.unique(y)
    m = max(2, batch_size // len(present))
    pools = {c: rng.permutation(np.flatnonzero(y == c)) for c in present}
    cursor = dict.fromkeys(present, 0)
    batches = []
    for _ in range(max(1, len(y) // (m * len(present)))):
        batch = []
        for c in present:
            pool = pools[c]
            take = np.take(pool, range(cursor[c], cursor[c] + m), mode="wrap")
            cursor[c] += m
            if cursor[c] >= len(pool):  # a class used up: reshuffle it
                pools[c], cursor[c] = rng.permutation(pool), 0
            batch.append(take)
        batches.append(torch.from_numpy(rng.permutation(np.concatenate(batch))))
    return batches


def embed(network: nn.Module, x: torch.Tensor, batch: int | None = None) -> torch.Tensor:
    """``network(x)`` in eval mode, ``batch`` windows at a time, without gradients."""
    batch = batch or EVAL_BATCH
    network.eval()
    with torch.no_grad():
        return torch.cat([network(x[i : i + batch]) for i in range(0, len(x), batch)])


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
    x_fit = torch.from_numpy(norm.apply(fit.x, out=fit.x)).to(dev)
    y_fit = torch.from_numpy(fit.y).to(dev)
    x_val = torch.from_numpy(norm.apply(val.x, out=val.x)).to(dev)
    y_val = torch.from_numpy(val.y).to(dev)
    n_classes = len(classes)

    embedder = NETWORKS[config.arch]().to(dev)
    classifier = Classifier(n_classes).to(dev)
    objective = make_objective(
        config.objective, n_classes, config.seed, margin=config.margin, squared=config.squared
    ).to(dev)
    joint = objective.joint_classifier
    keys = ("train_loss", "val_loss", "val_f1", "epoch_seconds")
    history: dict[str, list[float]] = {key: [] for key in keys}
    scorer = nn.Sequential(embedder, classifier) if joint else embedder

    params = [*embedder.parameters(), *objective.parameters()]
    if joint:
        params += list(classifier.parameters())
    optimizer = torch.optim.Adam(params, lr=config.lr)
    rng = np.random.default_rng(config.seed)
    best, best_f1, waited = None, -1.0, 0
    for epoch in range(config.epochs):
        started = time.perf_counter()
        if objective.needs_refresh:
            objective.refresh(embed(embedder, x_fit), y_fit)
        scorer.train()
        losses = []
        for batch in balanced_batches(fit.y, config.batch_size, rng):
            batch = batch.to(dev)
            loss = objective(scorer(x_fit[batch]), y_fit[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(loss.item())
        val_out = embed(scorer, x_val)
        if joint:
            f1 = macro_f1(y_val.cpu().numpy(), val_out.argmax(1).cpu().numpy())
        else:
            f1 = knn_f1(embed(embedder, x_fit), y_fit, val_out, y_val, n_classes)
        history["train_loss"].append(float(np.mean(losses)) if losses else float("nan"))
        history["val_loss"].append(_batched_objective(objective, val_out, y_val, config))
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
    if not joint:
        _train_classifier(embedder, classifier, x_fit, y_fit, x_val, y_val, config, history)
        if config.head == "finetune":
            _finetune(embedder, classifier, x_fit, y_fit, x_val, y_val, config, history)
    if progress:
        progress(1.0, "trained")
    inputs = InputTransform(config.inputs)
    model = Deployable(embedder.eval(), classifier.eval(), norm.mean, norm.std, inputs)
    runs = tuple(sorted(set(val.run_ids.tolist())))
    return TrainedModel(model, classes, config, history, runs)


def knn_f1(
    e_fit: torch.Tensor,
    y_fit: torch.Tensor,
    e_val: torch.Tensor,
    y_val: torch.Tensor,
    n_classes: int,
    batch: int | None = None,
) -> float:
    """Validation macro-F1 of a k-NN vote of validation embeddings among the fit embeddings."""
    predicted = knn_predict(e_fit, y_fit, e_val, n_classes, NEIGHBOURS, batch or EVAL_BATCH)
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
    best: tuple[float, dict[str, Any] | None],
) -> dict[str, Any] | None:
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


def _train_classifier(
    embedder: nn.Module,
    classifier: Classifier,
    x_fit: torch.Tensor,
    y_fit: torch.Tensor,
    x_val: torch.Tensor,
    y_val: torch.Tensor,
    config: TrainConfig,
    history: dict[str, list[float]],
) -> None:
    """The dense classifier on frozen embeddings, selected by validation macro-F1."""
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


def _finetune(
    embedder: nn.Module,
    classifier: Classifier,
    x_fit: torch.Tensor,
    y_fit: torch.Tensor,
    x_val: torch.Tensor,
    y_val: torch.Tensor,
    config: TrainConfig,
    history: dict[str, list[float]],
) -> None:
    """Network and classifier trained jointly with cross-entropy at a small learning rate,
    starting from the frozen result and keeping it unless validation macro-F1 improves."""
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
