"""``contactlab demo``: the main job end to end on the embedded default."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import click

from labeling import import_labels

from ..services.datasets import build_dataset, manifest_summary
from ..services.ingest import ingest_path, run_summary
from ..services.workspace import Workspace
from .main import Output, main, with_workspace

# (robot, log format, simulation seeds): three source runs to train on, one target run.
CAMPAIGN = (("source", "rosbag1", (1, 2, 3)), ("target", "mcap", (4,)))
RUN_SECONDS = 120.0


@main.command()
@click.option("--epochs", type=click.IntRange(min=1), default=15, show_default=True)
@with_workspace
def demo(ws: Workspace, output: Output, epochs: int) -> None:
    """The main job on the embedded default: simulate source- and target-robot logs, ingest
    and label them, build datasets, train Conv1DNet + triplet, evaluate source → target."""
    from dataset.versions import BuildRequest
    from trainer.train import TrainConfig

    from ..services.training import evaluate_model, registry_for, train_model

    logs = ws.settings.data_dir / "demo-logs"
    logs.mkdir(parents=True, exist_ok=True)
    for robot, fmt, seeds in CAMPAIGN:
        run_ids = [_ingest_and_label(ws, output, logs, robot, fmt, seed) for seed in seeds]
        with output.fraction_bar(f"building demo-{robot}") as progress:
            request = BuildRequest(f"demo-{robot}", tuple(run_ids))
            manifest, _ = build_dataset(ws, request, progress)
        summary = manifest_summary(manifest)
        output.emit(
            summary,
            f"dataset demo-{robot} v{summary['version']}: {summary['windows']} "
            f"windows {summary['splits']}, {summary['excluded_ambiguous']} ambiguous; "
            f"counts {summary['counts']}",
        )

    config = TrainConfig(arch="conv1d", loss="triplet", target="3class", epochs=epochs)
    with output.fraction_bar("training conv1d + triplet") as progress:
        trained = train_model(ws, "demo-source", None, config, progress)
    model, version = trained["model"], trained["version"]
    target = evaluate_model(ws, f"{model}@{version}", "demo-target", None, split="all")
    for where, result in (("source test split", trained), ("target robot, all windows", target)):
        m = result["metrics"]
        output.emit(
            result,
            f"{model} v{version} on {where}: accuracy {m['accuracy']:.4f}, "
            f"contact accuracy {m['contact_accuracy']:.4f}\n" + confusion_text(m),
        )
    if not output.as_json:
        registry = registry_for(ws.settings)
        artifacts = registry.artifact_uri(model, version)
        click.echo(f"champion: {model} v{registry.champion(model)} ({trained['champion_reason']})")
        click.echo(f"plots and artifact: {artifacts}/plots, {artifacts}/deploy/model.pt")
        click.echo(f"open the service: contactlab serve --data-dir {ws.settings.data_dir}")


def _ingest_and_label(
    ws: Workspace, output: Output, logs: Path, robot: str, fmt: str, seed: int
) -> str:
    """Simulate one log (once), ingest it and import its ground truth as labels: its run id."""
    from ingest.simulate import simulate_run, write_log, write_truth

    path = logs / f"{robot}-{seed}.{'bag' if fmt == 'rosbag1' else 'mcap'}"
    truth = path.with_name(path.name + ".truth.json")
    if not path.exists():
        run = simulate_run(RUN_SECONDS, seed=seed, robot=robot)
        with output.count_bar(len(run.stamp_ns), "msg", f"writing {path.name}") as progress:
            write_log(run, path, fmt, progress=progress)
        write_truth(run, truth)
    (outcome,) = ingest_path(ws, path, robot=robot, progress=output.ingest_bar)
    row = outcome.run
    with ws.session() as session:
        added = import_labels(session, row.run_id, json.loads(truth.read_text()), "demo")
    q = row.quality
    output.emit(
        run_summary(row) | {"labels_added": len(added)},
        f"{robot:6s} {path.name:14s} run {row.run_id}: {row.windows} windows, "
        f"{q['source_rate_hz']:.0f} Hz, jitter {q['jitter_us']:.0f} µs, "
        f"{q['dropouts']} dropped, {len(added)} labels imported",
    )
    return row.run_id


def confusion_text(metrics: dict[str, Any]) -> str:
    """A confusion matrix as aligned text: rows true, columns predicted."""
    classes = metrics["classes"]
    lines = ["    true \\ predicted " + " ".join(f"{c[:11]:>11s}" for c in classes)]
    for name, row in zip(classes, metrics["confusion_matrix"], strict=True):
        lines.append(f"    {name[:18]:18s} " + " ".join(f"{v:11d}" for v in row))
    return "\n".join(lines)
