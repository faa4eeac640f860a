"""``contactlab models``: the model registry."""

from __future__ import annotations

import click

from ..services.workspace import Workspace
from .main import Output, main, with_workspace


@main.group()
def models() -> None:
    """Registered models."""


@models.command("list")
@with_workspace
def models_list(ws: Workspace, output: Output) -> None:
    """Every registered version of every model, oldest first; the champion marked."""
    from ..services.training import registry_for

    registry = registry_for(ws.settings)
    for name in registry.names():
        for row in registry.versions(name):
            tags, metrics = row["tags"], row["metrics"]
            summary = {
                "model": name,
                "version": row["version"],
                "champion": row["champion"],
                "dataset": tags.get("dataset"),
                "dataset_version": int(tags["dataset_version"])
                if "dataset_version" in tags
                else None,
                "accuracy": metrics.get("accuracy"),
                "contact_accuracy": metrics.get("contact_accuracy"),
                "run_id": row["run_id"],
            }
            mark = "champion" if row["champion"] else ""
            output.emit(
                summary,
                f"{name} v{row['version']:<3d} {mark:8s} {summary['dataset']}@"
                f"{summary['dataset_version']}  accuracy "
                + ("-" if summary["accuracy"] is None else f"{summary['accuracy']:.4f}"),
            )


@models.command("choose-policy")
@click.argument("model_ref", metavar="NAME@VERSION")
@with_workspace
def models_choose_policy(ws: Workspace, output: Output, model_ref: str) -> None:
    """Choose the version's decision policy on its training runs and record it with it."""
    from ..services.detect_policy import choose_policy

    chosen = choose_policy(ws, model_ref)
    output.emit(
        {k: chosen[k] for k in ("model", "version", "policy", "chosen_on", "runs")},
        f"{chosen['model']} v{chosen['version']}: {chosen['policy']}, chosen on "
        f"{chosen['runs']} training runs of {chosen['chosen_on']['dataset']}@"
        f"{chosen['chosen_on']['version']}",
    )
