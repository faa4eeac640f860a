"""``contactlab dataset``: dataset versions."""

from __future__ import annotations

import click

from dataset.versions import POLICIES, SPLITS, BuildRequest

from ..services.datasets import build_dataset, manifest_summary
from ..services.workspace import Workspace
from .main import Output, choice, main, with_workspace


@main.group()
def dataset() -> None:
    """Dataset versions."""


@dataset.command("build")
@click.argument("name")
@click.option("--runs", default=None, help="Comma-separated run ids (default: all runs).")
@click.option("--policy", type=choice(POLICIES), default="majority", show_default=True)
@click.option(
    "--split",
    "split_method",
    type=choice(SPLITS),
    default="run",
    show_default=True,
    help="Split whole runs, or random windows as in the paper.",
)
@click.option("--test-fraction", type=float, default=0.2, show_default=True)
@click.option("--seed", type=int, default=0, show_default=True)
@with_workspace
def dataset_build(
    ws: Workspace,
    output: Output,
    name: str,
    runs: str | None,
    policy: str,
    split_method: str,
    test_fraction: float,
    seed: int,
) -> None:
    """Build the next version of dataset NAME from all (or the given) runs."""
    run_ids = tuple(r for r in runs.split(",") if r) if runs else None
    request = BuildRequest(name, run_ids, policy, split_method, test_fraction, seed)
    manifest, created = build_dataset(ws, request)
    summary = manifest_summary(manifest)
    verb = "built" if created else "unchanged inputs, existing"
    output.emit(
        summary | {"created": created},
        f"{verb} {name} v{manifest['version']}: {manifest['windows']} windows "
        f"{manifest['splits']} {manifest['counts']}, "
        f"{manifest['excluded_ambiguous']} ambiguous excluded",
    )
