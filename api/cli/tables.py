"""``contactlab tables``: maintenance of the Delta tables (windows, dataset versions)."""

from __future__ import annotations

import click

from dataset.vacuum import table_parts, vacuum

from ..services.settings import Settings
from .main import Output, common, main


@main.group("tables")
def tables_group() -> None:
    """The Delta tables, local or on S3."""


@tables_group.command("vacuum")
@click.option(
    "--retention-hours",
    type=click.FloatRange(min=0),
    default=168.0,
    show_default=True,
    help="Only files older than this: longer than any write in progress takes.",
)
@click.option("--dry-run", is_flag=True, help="List what would be deleted; delete nothing.")
@common
def tables_vacuum(
    settings: Settings, output: Output, retention_hours: float, dry_run: bool
) -> None:
    """Delete data files that no commit names (left by failed writes), per table.

    Files of old versions are kept: every dataset version and table version stays readable.
    """
    store = settings.table_store()
    for parts in table_parts(store):
        done = vacuum(store, parts, retention_hours, dry_run=dry_run)
        verb = "would delete" if dry_run else "deleted"
        output.emit(
            {
                "table": done.table,
                "files": done.files,
                "bytes": done.bytes,
                "deleted": done.deleted,
            },
            f"{done.table}: {verb} {len(done.files)} unreferenced file(s), {done.bytes} bytes",
        )
