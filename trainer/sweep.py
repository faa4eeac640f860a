"""The paper's grid (networks × objectives × seeds), locally or as Ray tasks.

Each cell is trained and scored by ``fit_and_score`` — in this process, or as a Ray task when
``CONTACTLAB_RAY_ADDRESS`` names a cluster — and the driver registers the results one by one,
so the registry sees a single writer.
"""

from __future__ import annotations

import statistics
from collections.abc import Callable, Iterator, Sequence

from dataset.storage import TableStore
from dataset.versions import get_manifest

from .lifecycle import FitResult, fit_and_score, register
from .records import Registration, SummaryRow, SweptModel
from .registry import Registry
from .train import TrainConfig
from .vocabulary import DEFAULT_INPUTS


def grid(
    archs: list[str],
    objectives: list[str],
    seeds: int,
    target: str,
    epochs: int,
    inputs: str = DEFAULT_INPUTS,
) -> list[TrainConfig]:
    return [
        TrainConfig(
            arch=arch, objective=objective, target=target, epochs=epochs, seed=seed, inputs=inputs
        )
        for arch in archs
        for objective in objectives
        for seed in range(seeds)
    ]


def run_sweep(
    tables: TableStore,
    registry: Registry,
    ray_address: str | None,
    dataset: str,
    version: int | None,
    configs: list[TrainConfig],
    on_result: Callable[[SweptModel], None] | None = None,
) -> tuple[list[SweptModel], list[SummaryRow]]:
    """Train every config; returns (registered results, summary table rows)."""
    for config in configs:
        config.validate()
    v = get_manifest(tables, dataset, version)["version"]
    results = []
    for fitted in _fitted(ray_address, tables, dataset, v, configs):
        result: SweptModel = {
            **register(tables, registry, dataset, v, fitted),
            "worker_pid": fitted.pid,
        }
        results.append(result)
        if on_result:
            on_result(result)
    return results, summarise(results)


def _fitted(
    address: str | None, tables: TableStore, dataset: str, version: int, configs: list[TrainConfig]
) -> Iterator[FitResult]:
    if not address:
        for config in configs:
            yield fit_and_score(tables, dataset, version, config)
        return
    import ray

    ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
    remote = ray.remote(num_cpus=1)(fit_and_score)
    pending = [remote.remote(tables, dataset, version, config) for config in configs]
    while pending:  # register in completion order
        done, pending = ray.wait(pending, num_returns=1)
        yield ray.get(done[0])


def summarise(results: Sequence[Registration]) -> list[SummaryRow]:
    """Mean ± std of test accuracy per (arch, loss), like the paper's Table I."""
    cells: dict[tuple[str, str], list[Registration]] = {}
    for r in results:
        cells.setdefault((r["recipe"]["arch"], r["recipe"]["loss"]), []).append(r)
    table: list[SummaryRow] = []
    for (arch, loss), rows in sorted(cells.items()):
        acc = [r["metrics"]["accuracy"] for r in rows]
        contact = [r["metrics"]["contact_accuracy"] for r in rows]
        table.append(
            {
                "arch": arch,
                "loss": loss,
                "seeds": len(rows),
                "accuracy_mean": statistics.fmean(acc),
                "accuracy_std": statistics.stdev(acc) if len(acc) > 1 else 0.0,
                "contact_accuracy_mean": statistics.fmean(contact),
                "train_seconds_mean": statistics.fmean(r["train_seconds"] for r in rows),
                "versions": [r["version"] for r in rows],
            }
        )
    return table
