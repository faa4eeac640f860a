"""The trainer's records: what it stores in model files and hands out, each with its shape.

They are TypedDicts, so they stay the plain JSON-ready dicts the CLI prints, the HTTP API
returns and MLflow stores, while mypy checks every key. (``lifecycle.FitResult``, which never
leaves Python, is a dataclass.)
"""

from __future__ import annotations

from typing import NotRequired, TypedDict

__all__ = [
    "CalibratedMetadata",
    "Calibration",
    "CalibrationResult",
    "ClassEvents",
    "ClassMetrics",
    "ComparisonRecord",
    "Estimate",
    "Evaluation",
    "EventSummary",
    "LineScores",
    "Metrics",
    "ModelMetadata",
    "Percentiles",
    "Recipe",
    "Registration",
    "ReportRow",
    "ResultLine",
    "RunParams",
    "Side",
    "SummaryRow",
    "SweptModel",
    "VersionRecord",
]


class Recipe(TypedDict):
    """``TrainConfig.params()``: the recipe as MLflow, jobs and model files record it."""

    arch: str
    loss: str  # the objective, under the name users give it
    target: str
    epochs: int
    seed: int
    batch_size: int
    lr: float
    patience: int
    min_epochs: int
    classifier_epochs: int
    head: str
    finetune_lr: float
    finetune_epochs: int
    margin: float
    squared: bool
    threads: int
    inputs: str


class RunParams(Recipe):
    """A training run's MLflow parameters: the recipe, the window and the training's time."""

    window: str  # the WindowSpec's fields, as text
    train_seconds: float


class ModelMetadata(Recipe):
    """What a model file says about itself (its ``contactlab.json``): the recipe and more.

    Files from before a field existed lack it: ``inputs`` and ``quiet_level`` are read with
    ``.get``."""

    classes: list[str]
    dataset: str
    dataset_version: int
    window: dict[str, int]  # the WindowSpec's fields
    quiet_level: list[float]  # per channel: where calibration brings a quiet τ_ext


class Calibration(TypedDict):
    run_id: str
    start_s: float
    end_s: float
    offsets: dict[str, float]  # by channel name


class CalibratedMetadata(ModelMetadata):
    calibration: Calibration
    calibrated_from: int  # the version it was calibrated from


class CalibrationResult(TypedDict):
    model: str
    version: int
    calibrated_on: str  # the run
    calibrated_from: int


class ClassMetrics(TypedDict):
    support: int
    precision: float
    recall: float
    detection_failures: int  # windows of the class called something else
    false_alarms: int  # windows of other classes called this one


class Metrics(TypedDict):
    accuracy: float
    contact_accuracy: float  # contact vs no contact
    classes: list[str]
    confusion_matrix: list[list[int]]  # rows: true class, columns: predicted
    per_class: dict[str, ClassMetrics]
    windows: int


class ComparisonRecord(TypedDict):
    """``gate.Comparison`` as stored on a version, with the reason the lifecycle gives."""

    champion_version: int
    windows: int
    accuracy: float
    champion_accuracy: float
    new_only_correct: int
    champion_only_correct: int
    p_value: float
    false_alarms: int
    champion_false_alarms: int
    promote: bool
    reason: str


class Registration(TypedDict):
    """A registered version (``contactlab train --json``)."""

    model: str
    version: int
    metrics: Metrics
    dataset: str
    dataset_version: int
    champion: bool  # promoted
    champion_reason: str
    comparison: ComparisonRecord | None  # None: there was no champion
    train_seconds: float
    epoch_seconds: list[float]
    recipe: Recipe


class VersionRecord(TypedDict):
    """A registered version as the registry lists it (``Registry.versions``)."""

    name: str
    version: int
    run_id: str | None
    champion: bool
    tags: dict[str, str]
    recipe: dict[str, str]  # the run's parameters, as MLflow holds them: text
    metrics: Metrics
    comparison: ComparisonRecord | None  # the champion gate's verdict, if it ran


class SweptModel(Registration):
    worker_pid: int  # the process (or Ray worker) that fitted it


class SummaryRow(TypedDict):
    """One (arch, loss) of a sweep over seeds, like the paper's Table I."""

    arch: str
    loss: str
    seeds: int
    accuracy_mean: float
    accuracy_std: float
    contact_accuracy_mean: float
    train_seconds_mean: float
    versions: list[int]


class Evaluation(TypedDict):
    """A registered model scored on a dataset version (``contactlab evaluate --json``)."""

    model: str
    version: int
    dataset: str
    dataset_version: int
    split: str  # the evaluation subset
    metrics: Metrics
    run_id: NotRequired[str]  # the MLflow run that records it


class Percentiles(TypedDict):
    p50: float | None  # None: nothing to take them of
    p95: float | None


class ClassEvents(TypedDict):
    events: int
    failures: int
    delay_ms: Percentiles


class EventSummary(TypedDict):
    """Event-level figures at stride 1 (``events.summary``)."""

    classes: dict[str, ClassEvents]  # contact classes by name
    delay_ms: Percentiles
    quiet_windows: int
    alarm_windows: int
    alarm_episodes: int
    quiet_minutes: float
    alarms_per_minute: float
    models: NotRequired[int]  # in a report: how many models were summed


class Estimate(TypedDict):
    """A mean with its 95 % interval (``stats.ConfidenceInterval``)."""

    mean: float
    low: float
    high: float


class Side(TypedDict):
    """A recipe's scores on one side of the protocol: the source's test runs, or the
    transfer dataset."""

    accuracy: Estimate | None  # None for contact-only detectors
    contact_accuracy: Estimate
    runs: int
    replicates: int
    false_alarms: int
    quiet_windows: int
    events: EventSummary | None


class ReportRow(TypedDict):
    """One recipe of the protocol's table (``report.table``)."""

    arch: str
    loss: str
    models: int
    seeds: int
    folds: int
    train_seconds_mean: float
    score_seconds_mean: float
    confusion_first_seed: list[list[int]]
    test: Side
    vs_ce: Estimate | None  # paired difference from the same network's cross-entropy
    contact_vs_ce: Estimate | None
    transfer: Side | None


class LineScores(TypedDict):
    accuracy: float | None
    contact_accuracy: float
    windows: int
    false_alarms: str  # "k/n" of the non-contact windows


class ResultLine(TypedDict):
    """``ModelResult.line()``: one fitted model of the protocol, as the sweep prints it."""

    arch: str
    loss: str
    fold: int
    seed: int
    test_runs: list[str]
    train_seconds: float
    score_seconds: float
    test: LineScores
    transfer: NotRequired[LineScores]
