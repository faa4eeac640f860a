"""The model lifecycle on this data dir: ``trainer.lifecycle`` handed the workspace's table
store and registry, so the CLI, the HTTP jobs and the worker train and score alike."""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Any, NotRequired, TypedDict

from labeling import make_engine, startup_lock

from .settings import Settings
from .workspace import Workspace

if TYPE_CHECKING:  # torch and MLflow load on first use: `contactlab runs` needs neither
    from trainer.fold_models import FoldModels
    from trainer.lifecycle import FitResult
    from trainer.protocol import ModelResult, ProtocolSpec
    from trainer.records import Evaluation, Registration, ReportRow, SummaryRow, SweptModel
    from trainer.registry import Registry
    from trainer.train import TrainConfig

Progress = Callable[[float, str], None]


class TransferDataset(TypedDict):
    dataset: str
    version: int


class ProtocolSummary(TypedDict):
    """``sweep --folds``'s closing record: what was scored, on which folds, and the table."""

    dataset: str
    dataset_version: int
    transfer: TransferDataset | None
    folds: dict[str, int]  # the fold of each source run
    seeds: int
    table: list[ReportRow]
    fold_models: NotRequired[FoldModels]  # with ``register``


def registry_for(settings: Settings) -> Registry:
    """The registry the settings name, opened once per process (``open_registry``)."""
    return _registry(*_where(settings))


def open_registry(settings: Settings) -> Registry:
    """The registry the settings name, opened now; the HTTP app keeps its own (deps)."""
    return _open(*_where(settings))


def _where(settings: Settings) -> tuple[str, Path, str]:
    uri = settings.mlflow_uri or f"sqlite:///{(settings.data_dir / 'mlflow.db').resolve()}"
    return uri, (settings.data_dir / "mlartifacts").resolve(), settings.resolved_database_url


def _open(uri: str, artifact_root: Path, database_url: str) -> Registry:
    """A registry opened under the database's start-up lock: opening MLflow's store runs
    MLflow's own migrations on a fresh store, and processes doing that at once break it for
    good (``table … already exists``). Workers sharing the database share that lock, so one
    initialises the store and the others find it ready; the lock holds up no request (it is
    not the database's write lock)."""
    from trainer.registry import Registry

    engine = make_engine(database_url, pool_size=1)
    try:
        with startup_lock(engine):
            registry = Registry(uri, artifact_root)
            registry.names()  # the model registry's tables too, before any job writes to them
    finally:
        engine.dispose()
    return registry


_registry = cache(_open)  # one per tracking URI and process


def train_model(
    ws: Workspace,
    dataset: str,
    version: int | None,
    config: TrainConfig,
    progress: Progress | None = None,
) -> Registration:
    """Train, score, register, and promote if the champion gate says so."""
    from trainer import lifecycle

    registry = registry_for(ws.settings)
    return lifecycle.train_model(ws.tables, registry, dataset, version, config, progress)


def register(
    ws: Workspace, dataset: str, version: int, fitted: FitResult
) -> dict[str, Any]:  # a job's result, as api/jobs stores it: trainer.records.Registration
    from trainer import lifecycle

    registry = registry_for(ws.settings)
    return dict(lifecycle.register(ws.tables, registry, dataset, version, fitted))


def evaluate_model(
    ws: Workspace, model_ref: str, dataset: str, version: int | None, subset: str = "test"
) -> Evaluation:
    from trainer.evaluate import evaluate_model as evaluate

    registry = registry_for(ws.settings)
    return evaluate(ws.tables, registry, model_ref, dataset, version, subset)


def run_sweep(
    ws: Workspace,
    dataset: str,
    version: int | None,
    configs: list[TrainConfig],
    on_result: Callable[[SweptModel], None] | None = None,
) -> tuple[list[SweptModel], list[SummaryRow]]:
    """The grid, locally or on the Ray cluster the settings name."""
    from trainer import sweep

    registry = registry_for(ws.settings)
    address = ws.settings.ray_address
    return sweep.run_sweep(ws.tables, registry, address, dataset, version, configs, on_result)


def labels_of_version(ws: Workspace, dataset: str, version: int | None) -> dict[str, list[Any]]:
    """The label intervals a dataset version was built from, per run (events for scoring)."""
    from dataset.versions import get_manifest
    from labeling import current_labels

    manifest = get_manifest(ws.tables, dataset, version)
    out: dict[str, list[Any]] = {}
    with ws.session() as session:
        for i in current_labels(session, at_revision=manifest["inputs"]["label_revision"]):
            out.setdefault(i.run_id, []).append(i)
    return out


def run_protocol(
    ws: Workspace,
    dataset: str,
    version: int | None,
    recipes: list[tuple[str, str]],
    spec: ProtocolSpec,
    transfer: tuple[str, int | None] | None = None,
    on_result: Callable[[ModelResult], None] | None = None,
    reduced: dict[tuple[str, str], Any] | None = None,
    register: bool = False,
) -> ProtocolSummary:
    """``sweep --folds``: every recipe on the same leave-runs-out folds and seeds, scored per
    window and per event, optionally on a transfer dataset too; the folds, models and table.
    On the Ray cluster the settings name, each (recipe, fold, seed) is a task. ``register``
    logs the fold models to their own MLflow experiment (``trainer.fold_models``)."""
    from dataset.versions import get_manifest
    from trainer import protocol, report
    from trainer.data import classes_for
    from trainer.protocol_ray import CorpusRef, run_protocol_on_ray

    def ref(name: str, v: int | None) -> CorpusRef:
        found = get_manifest(ws.tables, name, v)["version"]
        labels = labels_of_version(ws, name, found) if spec.events else None
        return CorpusRef(ws.tables, name, found, labels)

    source = ref(dataset, version)
    other = ref(*transfer) if transfer else None
    address = ws.settings.ray_address
    if address:
        folds, results, _ = run_protocol_on_ray(
            address, source, recipes, spec, other, on_result, reduced, keep_models=register
        )
    else:
        other_corpus = None if other is None else other.load(spec.target)
        folds, results = protocol.run_protocol(
            source.load(spec.target), recipes, spec, other_corpus, on_result, reduced,
            keep_models=register,
        )  # fmt: skip
    summary: ProtocolSummary = {
        "dataset": source.name,
        "dataset_version": source.version,
        "transfer": None if other is None else {"dataset": other.name, "version": other.version},
        "folds": folds,
        "seeds": spec.seeds,
        "table": report.table(results, classes_for(spec.target)),
    }
    if register:
        from trainer.fold_models import log_fold_models

        registry = registry_for(ws.settings)
        summary["fold_models"] = log_fold_models(
            registry, ws.tables, source.name, source.version, results, classes_for(spec.target)
        )
    return summary
