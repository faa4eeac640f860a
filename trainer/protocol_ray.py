"""The protocol's cells as Ray tasks (``CONTACTLAB_RAY_ADDRESS``): one per (recipe, fold, seed).

The driver plans the folds and cells (``protocol.plan``) and sends each task only its cell,
the folds, the spec and where the datasets are: a table store (a local folder the workers
share, or S3, reached with the driver's AWS_* variables) and the versions' label intervals,
which live in the driver's database. A worker process loads each dataset once and keeps it
for its next cells. Results arrive in completion order (for progress) and are returned in plan
order, so the table is the in-process one. The thread count is fixed by the driver (a Ray
worker starts with one OpenMP thread), so on CPU the weights are bit-identical to those
fitted in process.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, replace

from dataset.storage import TableStore
from dataset.versions import version_batches
from dataset.window_labels import LabelInterval

from .corpus import Corpus, load_corpus
from .protocol import Cell, ModelResult, ProtocolSpec, Recipe, Reduced, plan, run_cell


@dataclass(frozen=True)
class CorpusRef:
    """A dataset version as a task finds it: its table store, name, version and labels."""

    tables: TableStore
    name: str
    version: int
    labels: Mapping[str, list[LabelInterval]] | None

    def load(self, target: str) -> Corpus:
        return load_corpus(self.tables, self.name, self.version, target, self.labels)


_LOADED: dict[tuple[TableStore, str, int, str, bool], Corpus] = {}


def _corpus(ref: CorpusRef, target: str) -> Corpus:
    """The corpus of ``ref``, loaded once per process (a Ray worker runs many cells)."""
    key = (ref.tables, ref.name, ref.version, target, ref.labels is not None)
    if key not in _LOADED:
        _LOADED[key] = ref.load(target)
    return _LOADED[key]


def dataset_runs(tables: TableStore, name: str, version: int) -> list[str]:
    """The run ids of a dataset version, from its run column alone (the folds need no more)."""
    runs: set[str] = set()
    for batch in version_batches(tables, name, version, columns=["run_id"]):
        runs.update(batch.column("run_id").to_pylist())
    return sorted(runs)


def fit_cell(
    cell: Cell,
    folds: dict[str, int],
    source: CorpusRef,
    transfer: CorpusRef | None,
    spec: ProtocolSpec,
    keep_model: bool,
) -> tuple[ModelResult, int]:
    """One cell, wherever it runs: (its result, the process id that fitted it)."""
    other = None if transfer is None else _corpus(transfer, spec.target)
    result = run_cell(cell, folds, _corpus(source, spec.target), other, spec, keep_model)
    return result, os.getpid()


def run_protocol_on_ray(
    address: str,
    source: CorpusRef,
    recipes: list[Recipe],
    spec: ProtocolSpec,
    transfer: CorpusRef | None = None,
    on_result: Callable[[ModelResult], None] | None = None,
    reduced: Mapping[Recipe, Reduced] | None = None,
    keep_models: bool = False,
) -> tuple[dict[str, int], list[ModelResult], set[int]]:
    """``protocol.run_protocol`` with each cell a Ray task; also the worker process ids."""
    import ray
    import torch

    runs = dataset_runs(source.tables, source.name, source.version)
    folds, cells = plan(runs, recipes, spec, reduced)
    if spec.threads is None:  # the driver's default, as a cell fitted here would use
        spec = replace(spec, threads=torch.get_num_threads())
    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    aws = {k: v for k, v in os.environ.items() if k.startswith("AWS_")}
    task = ray.remote(num_cpus=1, runtime_env={"env_vars": aws})(fit_cell)
    source_ref = ray.put(source)
    transfer_ref = ray.put(transfer)
    pending = {
        task.remote(cell, folds, source_ref, transfer_ref, spec, keep_models): i
        for i, cell in enumerate(cells)
    }
    results: list[ModelResult | None] = [None] * len(cells)
    workers = set()
    while pending:
        (done,), _ = ray.wait(list(pending), num_returns=1)
        result, pid = ray.get(done)
        results[pending.pop(done)] = result
        workers.add(pid)
        if on_result:
            on_result(result)
    return folds, [r for r in results if r is not None], workers
