"""``contactlab label``: label intervals from and to files."""

from __future__ import annotations

import json
from pathlib import Path

import click

from labeling import import_labels, require_run

from ..services.workspace import Workspace
from .main import Output, main, with_workspace


@main.group()
def label() -> None:
    """Label intervals."""


@label.command("import")
@click.argument("run_id")
@click.argument("file", type=click.Path(path_type=Path, exists=True, dir_okay=False))
@click.option("--annotator", default="import", show_default=True)
@with_workspace
def label_import(ws: Workspace, output: Output, run_id: str, file: Path, annotator: str) -> None:
    """Add the intervals of a truth/label JSON file to a run (all or none)."""
    try:
        intervals = json.loads(file.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise click.BadParameter(f"{file.name}: not a JSON file: {err}") from err
    if not isinstance(intervals, list):
        raise click.BadParameter(f"{file.name}: expected a JSON list of intervals")
    with ws.session() as session:
        require_run(session, run_id)
        added = import_labels(session, run_id, intervals, annotator)
    output.emit(
        {"run_id": run_id, "added": len(added)}, f"added {len(added)} intervals to run {run_id}"
    )
