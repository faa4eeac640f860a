"""The evaluation protocol of ``contactlab sweep --folds K``: leave-runs-out folds × seeds.

Every recipe — each network × objective, and the two baselines — is fitted on the same folds
(``folds.assign_folds``) with the same seeds, and scored on its fold's test runs of the
``corpus``: per window
(accuracy, contact-vs-none accuracy, confusion counts, non-contact false alarms) and, run
causally at stride 1 over the test runs' own samples, per event (``events``). With a transfer
dataset (another robot's), every fold model is also scored on all of it without retraining.
Fold models are evaluation instruments, never promoted (``--register`` logs them apart:
``fold_models``); ``protocol_ray`` runs the cells as Ray tasks. ``report`` turns the scores
into the tables, with intervals from ``stats``.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from .baselines import BASELINES
from .corpus import Corpus
from .data import Windows, classes_for
from .errors import TrainerError
from .events import EventCounts, score_stream
from .folds import assign_folds, fold_runs
from .records import LineScores, ResultLine
from .vocabulary import DEFAULT_INPUTS

if TYPE_CHECKING:
    from .export import Deployable

Recipe = tuple[str, str]  # (arch, loss), or ("baseline", "threshold" | "trees")
Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Fitted:
    """A fitted recipe: classes of windows, and of a stream's stride-1 windows (``stride_one``)."""

    windows: Predictor
    stream: Predictor
    contact_only: bool
    model: Deployable | None = None  # a network's (baselines: None)


@dataclass(frozen=True)
class ProtocolSpec:
    folds: int = 5
    seeds: int = 3
    target: str = "3class"
    epochs: int = 30
    events: bool = True  # score the test runs at stride 1, per event
    transfer_event_seeds: int = 1  # seeds whose models are also scored so on the transfer set
    transfer_event_folds: int | None = None  # and folds (None: all)
    threads: int | None = None  # torch threads per training (None: the recipe's default)
    finetune_epochs: int | None = None  # DML head fine-tuning (None: the recipe's default)
    inputs: str = DEFAULT_INPUTS  # the networks' input representation (trainer.inputs)


@dataclass
class Scores:
    """One model on some runs of a corpus."""

    runs: list[str]
    hits: list[int]  # right windows per run (3-class; contact-only detectors: contact)
    contact_hits: list[int]
    counts: list[int]
    confusion: list[list[int]]
    quiet: int  # windows labelled non-contact
    false_alarms: int  # of those, called contact
    events: EventCounts | None = None
    contact_only: bool = False

    def line(self) -> LineScores:
        n = max(sum(self.counts), 1)
        return {
            "accuracy": None if self.contact_only else sum(self.hits) / n,
            "contact_accuracy": sum(self.contact_hits) / n,
            "windows": sum(self.counts),
            "false_alarms": f"{self.false_alarms}/{self.quiet}",
        }


def score(fitted: Fitted, corpus: Corpus, runs: list[str], events: bool) -> Scores:
    contact_only = fitted.contact_only
    mask = np.isin(corpus.windows.run_ids.astype(str), runs)
    data = corpus.windows.subset(mask)
    predicted = fitted.windows(data.x)
    y = (data.y != 0).astype(np.int64) if contact_only else data.y
    k = 2 if contact_only else len(corpus.classes)
    confusion = np.zeros((k, k), dtype=int)
    np.add.at(confusion, (y, predicted), 1)
    at = {r: i for i, r in enumerate(runs)}
    run_index = np.array([at[r] for r in data.run_ids.tolist()], dtype=np.int64)
    count = np.bincount(run_index, minlength=len(runs))
    hits = np.bincount(run_index, weights=y == predicted, minlength=len(runs))
    contact = (data.y != 0) == (predicted != 0)
    contact_hits = np.bincount(run_index, weights=contact, minlength=len(runs))
    quiet = data.y == 0
    scores = Scores(
        runs, hits.astype(int).tolist(), contact_hits.astype(int).tolist(),
        count.tolist(), confusion.tolist(), int(quiet.sum()),
        int((quiet & (predicted != 0)).sum()), contact_only=contact_only,
    )  # fmt: skip
    if events:
        scores.events = EventCounts()
        for run in runs:
            for stream in corpus.streams.get(run, []):
                counted = score_stream(
                    stream, fitted.stream(stream.x), corpus.intervals.get(run, []),
                    corpus.period_ns, contact_only=contact_only,
                )  # fmt: skip
                scores.events.add(counted)
    return scores


def fit(recipe: Recipe, data: Windows, seed: int, spec: ProtocolSpec) -> Fitted:
    """One recipe fitted on ``data`` with ``seed``."""
    kind, name = recipe
    if kind == "baseline":
        baseline = BASELINES[name]().fit(data, seed)
        return Fitted(baseline.predict, baseline.predict, baseline.contact_only)
    from .evaluate import classify
    from .stride_one import stream_classes
    from .train import TrainConfig, train

    config = TrainConfig(
        arch=kind, objective=name, target=spec.target, epochs=spec.epochs, seed=seed,
        inputs=spec.inputs,
    )  # fmt: skip
    if spec.threads is not None:  # else the recipe's defaults
        config = replace(config, threads=spec.threads)
    if spec.finetune_epochs is not None:
        config = replace(config, finetune_epochs=spec.finetune_epochs)
    model = train(config, data, classes_for(spec.target)).model
    return Fitted(lambda x: classify(model, x), lambda x: stream_classes(model, x), False, model)


@dataclass(frozen=True)
class Reduced:
    """A cheaper row: only the first ``folds`` folds and ``seeds`` seeds."""

    folds: int
    seeds: int
    transfer_events: bool = True


@dataclass
class ModelResult:
    recipe: Recipe
    fold: int
    seed: int
    train_seconds: float
    test: Scores
    transfer: Scores | None = None
    score_seconds: float = 0.0
    model: Deployable | None = None  # the fitted network, when asked to keep it

    def line(self) -> ResultLine:
        """A one-line JSON summary (the sweep prints one per fitted model)."""
        out: ResultLine = {
            "arch": self.recipe[0], "loss": self.recipe[1], "fold": self.fold,
            "seed": self.seed, "test_runs": self.test.runs,
            "train_seconds": round(self.train_seconds, 2),
            "score_seconds": round(self.score_seconds, 2),
            "test": self.test.line(),
        }  # fmt: skip
        if self.transfer is not None:
            out["transfer"] = self.transfer.line()
        return out


@dataclass(frozen=True)
class Cell:
    """One fit of the protocol: a recipe on one fold with one seed."""

    recipe: Recipe
    fold: int
    seed: int
    transfer_events: bool  # also score the transfer dataset per event


def plan(
    runs: list[str],
    recipes: list[Recipe],
    spec: ProtocolSpec,
    reduced: Mapping[Recipe, Reduced] | None = None,
) -> tuple[dict[str, int], list[Cell]]:
    """The folds of ``runs`` and every cell to fit, fold-major. ``reduced`` fits a recipe on
    only its first folds and seeds (the folds stay those of ``spec.folds``), maybe without
    event scoring on the transfer set. Baselines are deterministic: once per fold."""
    if spec.seeds < 1:
        raise TrainerError(f"--seeds must be at least 1, not {spec.seeds}")
    folds = assign_folds(runs, spec.folds)
    full = Reduced(spec.folds, spec.seeds)
    limits = {r: (reduced or {}).get(r, full) for r in recipes}
    for recipe in recipes:
        if recipe[0] == "baseline":
            limits[recipe] = Reduced(limits[recipe].folds, 1, limits[recipe].transfer_events)
    last = spec.folds if spec.transfer_event_folds is None else spec.transfer_event_folds
    cells = []
    for fold in range(spec.folds):
        for seed in range(spec.seeds):
            for recipe in recipes:
                limit = limits[recipe]
                if fold >= limit.folds or seed >= limit.seeds:
                    continue
                seeded = seed < spec.transfer_event_seeds and fold < last
                events = spec.events and limit.transfer_events and seeded
                cells.append(Cell(recipe, fold, seed, events))
    return folds, cells


def run_cell(
    cell: Cell,
    folds: dict[str, int],
    source: Corpus,
    transfer: Corpus | None,
    spec: ProtocolSpec,
    keep_model: bool = False,
) -> ModelResult:
    """One cell fitted on its fold's training runs, scored on its test runs (and the transfer
    dataset); with ``keep_model``, the result holds the fitted network."""
    train_runs, test_runs = fold_runs(folds, cell.fold)
    train_data = source.windows.subset(np.isin(source.windows.run_ids.astype(str), train_runs))
    started = time.perf_counter()
    fitted = fit(cell.recipe, train_data, cell.seed, spec)
    seconds = time.perf_counter() - started
    test = score(fitted, source, test_runs, spec.events)
    other = None
    if transfer is not None:
        other = score(fitted, transfer, transfer.runs, cell.transfer_events)
    result = ModelResult(cell.recipe, cell.fold, cell.seed, seconds, test, other)
    result.score_seconds = time.perf_counter() - started - seconds
    result.model = fitted.model if keep_model else None
    return result


def run_protocol(
    source: Corpus,
    recipes: list[Recipe],
    spec: ProtocolSpec,
    transfer: Corpus | None = None,
    on_result: Callable[[ModelResult], None] | None = None,
    reduced: Mapping[Recipe, Reduced] | None = None,
    keep_models: bool = False,
) -> tuple[dict[str, int], list[ModelResult]]:
    """Fit every recipe on every fold × seed in this process (``plan``); returns (the folds,
    every model's scores, in plan order)."""
    folds, cells = plan(source.runs, recipes, spec, reduced)
    results = []
    for cell in cells:
        result = run_cell(cell, folds, source, transfer, spec, keep_models)
        results.append(result)
        if on_result:
            on_result(result)
    return folds, results
