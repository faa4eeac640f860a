"""``contactlab demo``: the main job end to end on the embedded default."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import click

from labeling import import_labels

from ..services.datasets import build_dataset, manifest_summary
from ..services.ingest import ingest_path, run_summary
from ..services.workspace import Workspace
from .main import Output, main, with_workspace

if TYPE_CHECKING:
    from dataset.versions import BuildRequest
    from trainer.records import Evaluation, Metrics, Registration

# (dataset, [(robot, log format, simulation seeds, seconds)]): the training set holds three
# source-robot runs and three short runs of randomised arms (Table IV's best training
# simulation); one target-robot run is scored without retraining.
CAMPAIGN = (
    (
        "source",
        [("source", "rosbag1", (1, 2, 3), 120.0), ("random", "rosbag1", (11, 12), 30.0)],
    ),
    ("target", [("target", "mcap", (4,), 120.0)]),
)
# The target robot's calibration run: 6 s held still and untouched, then its task; unlabelled.
CALIBRATION_RUN = ("target", "mcap", 5, 10.0, 6.0)  # robot, format, seed, seconds, quiet s
# The real sample (two of the paper's authors' recordings), read only where it is present:
# beside the checkout (../shared/real-sample), as on the project's machines and in CI.
REAL_SAMPLE = Path(__file__).resolve().parents[3] / "shared" / "real-sample"


@main.command()
@click.option("--epochs", type=click.IntRange(min=1), default=15, show_default=True)
@click.option(
    "--real-sample",
    type=click.Path(file_okay=False, path_type=Path),
    default=REAL_SAMPLE,
    show_default=True,
    help="Real recordings (the authors' CSV layout) to score the champion on, if present.",
)
@with_workspace
def demo(ws: Workspace, output: Output, epochs: int, real_sample: Path) -> None:
    """The main job on the embedded default: simulate source- and target-robot logs, ingest
    and label them, build datasets, train Conv1DNet + triplet, evaluate source → target,
    calibrate for the target robot on 5 still seconds of its own, evaluate again, and score
    the real sample when it is present."""
    from dataset.versions import BuildRequest
    from trainer.train import TrainConfig

    from ..services.training import evaluate_model, registry_for, train_model

    logs = ws.settings.data_dir / "demo-logs"
    logs.mkdir(parents=True, exist_ok=True)
    for dataset, logs_of in CAMPAIGN:
        robots = {
            _ingest(ws, output, logs, robot, fmt, seed, seconds): robot
            for robot, fmt, seeds, seconds in logs_of
            for seed in seeds
        }
        request = _held_out_on(dataset, BuildRequest(f"demo-{dataset}", tuple(robots)), robots)
        with output.fraction_bar(f"building demo-{dataset}") as progress:
            manifest, _ = build_dataset(ws, request, progress)
        summary = manifest_summary(manifest)
        output.emit(
            summary,
            f"dataset demo-{dataset} v{summary['version']}: {summary['windows']} "
            f"windows {summary['splits']}, {summary['excluded_ambiguous']} ambiguous; "
            f"counts {summary['counts']}",
        )

    config = TrainConfig(arch="conv1d", objective="triplet", target="3class", epochs=epochs)
    with output.fraction_bar(f"training conv1d + triplet ({config.inputs} inputs)") as progress:
        trained = train_model(ws, "demo-source", None, config, progress)
    model, version = trained["model"], trained["version"]
    target = evaluate_model(ws, f"{model}@{version}", "demo-target", None, subset="all")
    scored: list[tuple[str, Registration | Evaluation]] = [
        ("source test split", trained),
        ("target robot, all windows", target),
    ]
    calibrated = _calibrate_for_target(ws, output, logs, model, version)
    if calibrated is not None:
        scored.append((f"target robot after calibration (v{calibrated['version']})", calibrated))
    real = _real_sample(ws, output, real_sample, f"{model}@{version}")
    if real is not None:
        scored.append(("the real sample (the authors' recordings)", real))
    for where, result in scored:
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


def _held_out_on(robot: str, request: BuildRequest, robots: dict[str, str]) -> BuildRequest:
    """The request with the first split seed whose test runs are all ``robot``'s: the source
    figure must be the source robot's, not a randomised arm's that the split happened to hold
    out (with one test run in five, seed 0 holds out a randomised one)."""
    import numpy as np

    from dataset.build import assign_splits

    ids = np.array(list(robots))
    for seed in range(64):
        candidate = replace(request, seed=seed)
        held_out = ids[assign_splits(ids, candidate) == "test"]
        if all(robots[run] == robot for run in held_out.tolist()):
            return candidate
    return request


def _calibrate_for_target(
    ws: Workspace, output: Output, logs: Path, model: str, version: int
) -> Evaluation | None:
    """Calibrate the new version on the target's still first 5 s (no target label used) and
    score the calibrated version on the target; None where its inputs keep nothing to fit."""
    from trainer.calibration import calibrated_channels
    from trainer.export import load

    from ..services.models import calibrate_model
    from ..services.training import evaluate_model, registry_for

    _, meta = load(registry_for(ws.settings).artifact(model, version))
    if len(calibrated_channels(meta["inputs"])) == 0:
        output.emit({}, f"{meta['inputs']} inputs keep no τ_ext level: no calibration needed")
        return None
    robot, fmt, seed, seconds, quiet = CALIBRATION_RUN
    run_id = _ingest(ws, output, logs, robot, fmt, seed, seconds, quiet, label=False)
    done = calibrate_model(ws, model, version, run_id, 0.0, 5.0)
    output.emit(done, f"calibrated {model} v{version} on run {run_id}: v{done['version']}")
    return evaluate_model(ws, f"{model}@{done['version']}", "demo-target", None, subset="all")


def _real_sample(ws: Workspace, output: Output, folder: Path, ref: str) -> Evaluation | None:
    """The model on the real sample's windows, or None (said so) where the folder is absent."""
    from dataset.versions import BuildRequest

    from ..services.training import evaluate_model

    files = sorted(folder.glob("*.csv")) if folder.is_dir() else []
    if not files:
        output.emit({}, f"no real sample at {folder}: skipped")
        return None
    run_ids = []
    for csv in files:  # each file's 1s are touches on the link its name says
        link = "link6" if "link6" in csv.name else "link5"
        (outcome,) = ingest_path(ws, csv, robot="panda", contact_label=f"intentional_{link}")
        run_ids.append(outcome.run.run_id)
    build_dataset(ws, BuildRequest("demo-real", tuple(run_ids)))
    return evaluate_model(ws, ref, "demo-real", None, subset="all")


def _ingest(
    ws: Workspace,
    output: Output,
    logs: Path,
    robot: str,
    fmt: str,
    seed: int,
    seconds: float,
    quiet_s: float = 0.0,
    label: bool = True,
) -> str:
    """Simulate one log (once), ingest it and (``label``) import its ground truth as labels:
    its run id."""
    from ingest.simulate import simulate_run, write_log, write_truth

    path = logs / f"{robot}-{seed}.{'bag' if fmt == 'rosbag1' else 'mcap'}"
    truth = path.with_name(path.name + ".truth.json")
    if not path.exists():
        run = simulate_run(seconds, seed=seed, robot=robot, quiet_s=quiet_s)
        with output.count_bar(len(run.stamp_ns), "msg", f"writing {path.name}") as progress:
            write_log(run, path, fmt, progress=progress)
        write_truth(run, truth)
    (outcome,) = ingest_path(ws, path, robot=robot, progress=output.ingest_bar)
    row = outcome.run
    added = []
    if label:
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


def confusion_text(metrics: Metrics) -> str:
    """A confusion matrix as aligned text: rows true, columns predicted."""
    classes = metrics["classes"]
    lines = ["    true \\ predicted " + " ".join(f"{c[:11]:>11s}" for c in classes)]
    for name, row in zip(classes, metrics["confusion_matrix"], strict=True):
        lines.append(f"    {name[:18]:18s} " + " ".join(f"{v:11d}" for v in row))
    return "\n".join(lines)
