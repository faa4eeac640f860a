"""``contactlab dataset``: dataset versions."""

from __future__ import annotations

from pathlib import Path

import click

from dataset.export import EXPORT_FORMATS, export_version
from dataset.versions import BuildRequest, get_manifest, list_datasets, list_versions
from dataset.vocabulary import POLICIES, SPLIT_METHODS

from ..services.datasets import build_dataset, manifest_summary
from ..services.workspace import Workspace
from .main import Output, choice, dataset_ref, main, with_workspace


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
    type=choice(SPLIT_METHODS),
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
    with output.fraction_bar(f"building {name}") as progress:
        manifest, created = build_dataset(ws, request, progress)
    summary = manifest_summary(manifest)
    verb = "built" if created else "unchanged inputs, existing"
    output.emit(
        summary | {"created": created},
        f"{verb} {name} v{manifest['version']}: {manifest['windows']} windows "
        f"{manifest['splits']} {manifest['counts']}, "
        f"{manifest['excluded_ambiguous']} ambiguous excluded",
    )


@dataset.command("list")
@with_workspace
def dataset_list(ws: Workspace, output: Output) -> None:
    """List datasets: each one's versions and its latest version's counts."""
    for name in list_datasets(ws.tables):
        versions = list_versions(ws.tables, name)
        latest = versions[-1]
        summary = manifest_summary(latest) | {
            "versions": [m["version"] for m in versions],
            "created_at": latest.get("created_at"),
        }
        output.emit(
            summary,
            f"{name}  v{latest['version']} (of {len(versions)})  {latest['windows']} windows "
            f"{latest['splits']}  {latest.get('created_at', '')}",
        )


@dataset.command("export")
@click.argument("ref", metavar="NAME@V")
@click.option("--format", "fmt", type=choice(EXPORT_FORMATS), required=True)
@click.option(
    "--out",
    type=click.Path(path_type=Path),
    required=True,
    help="New (or empty) folder to write the snapshot into.",
)
@with_workspace
def dataset_export(ws: Workspace, output: Output, ref: str, fmt: str, out: Path) -> None:
    """Write one dataset version as plain Parquet or a Hugging Face datasets folder."""
    name, version = dataset_ref(ref)
    windows = get_manifest(ws.tables, name, version)["windows"]
    with output.count_bar(windows, "window", f"exporting {ref}") as progress:
        result = export_version(ws.tables, name, version, fmt, out, progress)
    output.emit(
        result,
        f"wrote {name} v{result['version']} ({result['windows']} windows) as {fmt} to {out}",
    )
