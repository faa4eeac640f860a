"""``contactlab models``: the registry; ``contactlab calibrate``: a version for a new robot."""

from __future__ import annotations

import click

from trainer.vocabulary import CALIBRATION_STRETCH_S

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


@main.command()
@click.option("--model", "model_ref", required=True, help="NAME@VERSION (or NAME: the champion).")
@click.option("--run", "run_id", required=True, help="A run of the new robot.")
@click.option("--start-s", type=float, default=CALIBRATION_STRETCH_S[0], show_default=True)
@click.option("--end-s", type=float, default=CALIBRATION_STRETCH_S[1], show_default=True)
@with_workspace
def calibrate(
    ws: Workspace, output: Output, model_ref: str, run_id: str, start_s: float, end_s: float
) -> None:
    """Fit a model's input offsets to a new robot from a contact-free stretch of one of its
    runs (default: its first 5 s) and register the result as a new version (not promoted)."""
    from trainer.model_ref import ModelRef

    from ..services.models import calibrate_model

    ref = ModelRef.parse(model_ref)
    with output.fraction_bar(f"calibrating {model_ref} on {run_id}") as progress:
        progress(0.0, f"fitting on {start_s:g}-{end_s:g} s")  # one step: the bar shows time
        result = calibrate_model(ws, ref.name, ref.version, run_id, start_s, end_s)
    output.emit(
        result,
        f"registered {result['model']} v{result['version']}: v{result['calibrated_from']} "
        f"calibrated on run {result['calibrated_on']} ({start_s:g}-{end_s:g} s)",
    )
