"""``contactlab label``: label intervals from and to files (JSON or CSV)."""

from __future__ import annotations

from pathlib import Path

import click

from labeling import current_labels, import_labels, require_run

from ..services.label_files import LabelFileError, label_rows, read_labels, write_labels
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
    """Add the intervals of a truth/label file, JSON or CSV, to a run (all or none)."""
    try:
        text = file.read_text()
    except UnicodeDecodeError as err:
        raise LabelFileError(f"{file.name}: not a text file: {err}") from err
    intervals = read_labels(text, file.name)
    with ws.session() as session:
        require_run(session, run_id)
        added = import_labels(session, run_id, intervals, annotator)
    output.emit(
        {"run_id": run_id, "added": len(added)}, f"added {len(added)} intervals to run {run_id}"
    )


@label.command("export")
@click.argument("run_id")
@click.option("--format", "fmt", type=click.Choice(["json", "csv"]), default="json")
@click.option("--out", type=click.Path(path_type=Path, dir_okay=False), help="Write to FILE.")
@with_workspace
def label_export(ws: Workspace, output: Output, run_id: str, fmt: str, out: Path | None) -> None:
    """A run's labels in the file shape ``label import`` reads: to stdout, or to --out FILE."""
    with ws.reader() as session:
        require_run(session, run_id)
        rows = label_rows(current_labels(session, run_id))
    text = write_labels(rows, "csv" if fmt == "csv" else "json")
    if out is not None:
        out.write_text(text)
        summary = {"run_id": run_id, "path": str(out), "labels": len(rows), "format": fmt}
        output.emit(summary, f"wrote {len(rows)} labels of run {run_id} to {out}")
    elif output.as_json:
        output.emit({"run_id": run_id, "labels": rows}, "")
    else:
        click.echo(text, nl=False)
