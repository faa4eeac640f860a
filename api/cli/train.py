"""Models: ``train``, ``evaluate`` and ``sweep``."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import click

from dataset.schema import TARGETS
from dataset.vocabulary import EVALUATION_SUBSETS
from trainer.vocabulary import (
    ARCHITECTURES,
    BASELINES,
    DEFAULT_INPUTS,
    HEADS,
    INPUTS,
    OBJECTIVES,
)

from ..services.workspace import Workspace
from .main import Output, choice, main, with_workspace
from .main import dataset_ref as parse_dataset_ref

if TYPE_CHECKING:  # torch loads on first use
    from trainer.records import SummaryRow, SweptModel
    from trainer.train import TrainConfig

DATASET = click.option("--dataset", "dataset_ref", required=True, help="NAME or NAME@VERSION.")
TARGET = click.option("--target", type=choice(TARGETS), default="3class", show_default=True)
EPOCHS = click.option("--epochs", type=click.IntRange(min=1), default=30, show_default=True)
INPUTS_OPTION = click.option(
    "--inputs",
    type=choice(INPUTS),
    default=DEFAULT_INPUTS,
    show_default=True,
    help="What the network sees of a window: raw, or less what a pose or offset adds "
    "(applied inside the model).",
)


@main.command()
@DATASET
@click.option("--arch", type=choice(ARCHITECTURES), default="conv1d", show_default=True)
@click.option("--loss", type=choice(OBJECTIVES), default="triplet", show_default=True)
@TARGET
@EPOCHS
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True)
@click.option(
    "--head",
    type=choice(HEADS),
    default="finetune",
    show_default=True,
    help="DML: classifier on frozen embeddings, or then fine-tuned jointly.",
)
@click.option(
    "--batch-size",
    type=click.IntRange(min=4),
    default=64,
    show_default=True,
    help="Windows per training batch (part of the recipe).",
)
@INPUTS_OPTION
@with_workspace
def train(
    ws: Workspace,
    output: Output,
    dataset_ref: str,
    arch: str,
    loss: str,
    target: str,
    epochs: int,
    seed: int,
    head: str,
    batch_size: int,
    inputs: str,
) -> None:
    """Train on a dataset version, evaluate on its test split, register the model."""
    from trainer.train import TrainConfig

    from ..services.training import train_model

    name, version = parse_dataset_ref(dataset_ref)
    config = TrainConfig(
        arch=arch, objective=loss, target=target, epochs=epochs, seed=seed, head=head,
        batch_size=batch_size, inputs=inputs,
    )  # fmt: skip
    with output.fraction_bar(f"training {arch} + {loss}") as progress:
        result = train_model(ws, name, version, config, progress)
    m = result["metrics"]
    output.emit(
        result,
        f"registered {result['model']} v{result['version']} "
        f"(champion: {result['champion']}; {result['champion_reason']}): accuracy "
        f"{m['accuracy']:.4f}, contact accuracy {m['contact_accuracy']:.4f}, "
        f"confusion {m['confusion_matrix']}",
    )


@main.command()
@click.option("--model", "model_ref", required=True, help="NAME, NAME@VERSION or NAME@champion.")
@DATASET
@click.option("--split", type=choice(EVALUATION_SUBSETS), default="test", show_default=True)
@with_workspace
def evaluate(ws: Workspace, output: Output, model_ref: str, dataset_ref: str, split: str) -> None:
    """Score a registered model on a dataset version without retraining."""
    from ..services.training import evaluate_model

    name, version = parse_dataset_ref(dataset_ref)
    with output.fraction_bar(f"evaluating {model_ref}") as progress:
        progress(0.0, f"scoring {dataset_ref} ({split})")  # one step: the bar shows time spent
        result = evaluate_model(ws, model_ref, name, version, split)
    m = result["metrics"]
    output.emit(
        result,
        f"{result['model']} v{result['version']} on {name}@{result['dataset_version']} "
        f"({split}): accuracy {m['accuracy']:.4f}, contact accuracy "
        f"{m['contact_accuracy']:.4f}, confusion {m['confusion_matrix']}",
    )


@main.command()
@DATASET
@click.option("--arch", "archs", default=",".join(ARCHITECTURES), show_default=True)
@click.option("--loss", "losses", default=",".join(OBJECTIVES), show_default=True)
@click.option("--seeds", type=click.IntRange(min=1), default=3, show_default=True)
@TARGET
@EPOCHS
@click.option(
    "--folds",
    type=click.IntRange(min=2),
    default=None,
    help="Leave-runs-out folds: each run tested once; intervals, baselines, events. "
    "Without it: one registered model per cell on the dataset's own split.",
)
@click.option(
    "--transfer",
    "transfer_ref",
    default=None,
    help="With --folds: also score every "
    "fold model on all of this dataset (NAME[@VERSION]), without retraining.",
)
@click.option(
    "--baselines/--no-baselines",
    default=True,
    show_default=True,
    help="With --folds: the threshold and gradient-boosted-tree rows.",
)
@click.option(
    "--events/--no-events",
    default=True,
    show_default=True,
    help="With --folds: score test runs causally at stride 1, per event.",
)
@click.option(
    "--threads",
    type=click.IntRange(min=1),
    default=None,
    help="With --folds: torch threads per fit (part of the recipe; default: this machine's). "
    "On Ray, 1 lets each CPU fit a model.",
)
@click.option(
    "--register",
    is_flag=True,
    help="With --folds: log the fold models to their own MLflow experiment (never promoted).",
)
@INPUTS_OPTION
@with_workspace
def sweep(
    ws: Workspace,
    output: Output,
    dataset_ref: str,
    archs: str,
    losses: str,
    seeds: int,
    target: str,
    epochs: int,
    folds: int | None,
    transfer_ref: str | None,
    baselines: bool,
    events: bool,
    threads: int | None,
    register: bool,
    inputs: str,
) -> None:
    """Train the grid of architectures × objectives × seeds (on Ray when configured), or with
    --folds evaluate it by leave-runs-out folds beside the two baselines."""
    name, version = parse_dataset_ref(dataset_ref)
    arch_names, loss_names = _names(archs, ARCHITECTURES), _names(losses, OBJECTIVES)
    if folds is None and (transfer_ref or not baselines or not events or register or threads):
        raise click.BadParameter(
            "--transfer, --no-baselines, --no-events, --threads and --register need --folds"
        )
    if folds is not None:
        from trainer.protocol import ProtocolSpec

        recipes = [(a, loss) for a in arch_names for loss in loss_names]
        recipes += [("baseline", b) for b in BASELINES] if baselines else []
        transfer = parse_dataset_ref(transfer_ref) if transfer_ref else None
        spec = ProtocolSpec(folds, seeds, target, epochs, events, threads=threads, inputs=inputs)
        _protocol(ws, output, name, version, recipes, spec, transfer, register)
        return
    from trainer.sweep import grid

    configs = grid(arch_names, loss_names, seeds, target, epochs, inputs)
    table = _train_grid(ws, output, name, version, configs)
    if output.as_json:
        output.emit({"table": table}, "")
    else:
        _print_summary(table)


def _train_grid(
    ws: Workspace, output: Output, name: str, version: int | None, configs: list[TrainConfig]
) -> list[SummaryRow]:
    """Train every config (a line per model as it lands); the summary rows."""
    from ..services.training import run_sweep

    bar = output.bar(len(configs), "model", "sweep")

    def show(result: SweptModel) -> None:
        bar.update(1)
        r = result["recipe"]
        output.emit(
            result,
            f"{r['arch']:8s} {r['loss']:9s} seed {r['seed']}: v{result['version']} "
            f"accuracy {result['metrics']['accuracy']:.4f} ({result['train_seconds']:.0f} s)",
        )

    try:
        _, table = run_sweep(ws, name, version, configs, show)
    finally:
        bar.close()
    return table


def _print_summary(table: list[SummaryRow]) -> None:
    click.echo(f"{'':18s} {'accuracy (mean ± std)':>24s} {'contact':>8s} {'train s':>8s}")
    for row in table:
        click.echo(
            f"{row['arch']:8s} {row['loss']:9s} {row['accuracy_mean']:15.4f} ± "
            f"{row['accuracy_std']:.4f} {row['contact_accuracy_mean']:8.4f} "
            f"{row['train_seconds_mean']:8.1f}"
        )


def _protocol(
    ws: Workspace,
    output: Output,
    name: str,
    version: int | None,
    recipes: list[tuple[str, str]],
    spec: Any,
    transfer: tuple[str, int | None] | None,
    register: bool,
) -> None:
    from trainer.report import format_table

    from ..services.training import run_protocol

    # Baselines are deterministic: one fit per fold, where a network has one per fold and seed.
    fits = sum(spec.folds * (1 if arch == "baseline" else spec.seeds) for arch, _ in recipes)
    bar = output.bar(fits, "model", "protocol")

    def show(result: Any) -> None:
        bar.update(1)
        line = result.line()
        test = line["test"]
        accuracy = "—" if test["accuracy"] is None else f"{test['accuracy']:.4f}"
        output.emit(
            line,
            f"{line['arch']:8s} {line['loss']:9s} fold {line['fold']} seed {line['seed']}: "
            f"accuracy {accuracy}, contact {test['contact_accuracy']:.4f} "
            f"({line['train_seconds']:.0f} s)",
        )

    try:
        summary = run_protocol(ws, name, version, recipes, spec, transfer, show, register=register)
    finally:
        bar.close()
    output.emit(summary, format_table(summary["table"]))


def _names(text: str, known: tuple[str, ...]) -> list[str]:
    """A comma-separated list of names from ``known``; a bad one is refused by name."""
    names = [n for n in text.split(",") if n]
    if unknown := [n for n in names if n not in known]:
        raise click.BadParameter(f"unknown {', '.join(unknown)}; choose from {', '.join(known)}")
    return names
