"""The windows Delta table: every ingested window, appended one commit per run."""

from __future__ import annotations

from collections.abc import Iterable

import pyarrow as pa
import pyarrow.compute as pc
from deltalake import DeltaTable
from deltalake.exceptions import TableNotFoundError

from .commits import atomic_write, write_lock
from .schema import SCHEMA_VERSION, WindowSpec, describe_table, window_schema
from .storage import TableStore, in_order, reading

__all__ = ["WindowsTable"]


class WindowsTable:
    """The Delta table holding every ingested window.

    Writers take an exclusive lock on the table directory, so a failed append can delete the
    data files it wrote before they were committed without touching another writer's files.
    """

    def __init__(self, store: TableStore, spec: WindowSpec = WindowSpec()) -> None:
        self.store = store
        self.uri = store.uri("windows")
        self.spec = spec

    def _table(self) -> DeltaTable | None:
        try:
            return self.store.table("windows")
        except TableNotFoundError:
            return None

    def version(self) -> int | None:
        """The current table version, or None before the first ingest."""
        table = self._table()
        return None if table is None else table.version()

    def append(
        self, batches: Iterable[pa.RecordBatch], *, run_id: str, spec: WindowSpec | None = None
    ) -> int:
        """Append windows in one commit and return the new version.

        ``batches`` may be a lazy generator (the ingest pipeline streams through here); if it
        raises, nothing is committed and the files written so far are removed. The commit
        records the run and the spec its windows were cut with (``spec``, default the
        table's): the stride may differ between runs.
        """
        cut = spec or self.spec
        return atomic_write(
            self.store,
            ("windows",),
            batches,
            window_schema(self.spec, fixed_size=False),
            mode="append",
            description=describe_table("windows", self.spec, labelled=False),
            metadata={
                "contactlab.schema_version": str(SCHEMA_VERSION),
                "contactlab.run_id": run_id,
                "contactlab.window": cut.to_json(),
            },
        )

    def delete_run(self, run_id: str) -> None:
        """Remove a run's windows (a compensating commit after a failed run record)."""
        table = self._table()
        if table is not None:
            with write_lock(self.store.lock_path("windows")):
                table.delete(f"run_id = '{_quote(run_id)}'")

    def run_window_count(self, run_id: str) -> int:
        table = self._table()
        if table is None:
            return 0
        with reading("windows"):
            rows: int = table.to_pyarrow_dataset().count_rows(filter=pc.field("run_id") == run_id)
            return rows

    def read_range(self, run_id: str, start_ns: int, end_ns: int) -> pa.Table:
        """Windows of a run with any sample in [start_ns, end_ns), by time."""
        table = self._table()
        schema = window_schema(self.spec)
        if table is None:
            return schema.empty_table()
        where = (
            (pc.field("run_id") == run_id)
            & (pc.field("t_end_ns") > start_ns)
            & (pc.field("t_start_ns") < end_ns)
        )
        with reading("windows"):
            data = table.to_pyarrow_dataset().to_table(filter=where)
        return in_order(data, ["t_start_ns"]).select(schema.names).cast(schema)

    def read_run(self, run_id: str, *, version: int | None = None) -> pa.Table:
        """A run's windows sorted by time, with fixed-size features and the schema metadata."""
        table = self._table()
        schema = window_schema(self.spec)
        if table is None:
            return schema.empty_table()
        with reading("windows"):
            if version is not None:
                table.load_as_version(version)
            data = table.to_pyarrow_dataset().to_table(filter=pc.field("run_id") == run_id)
        data = in_order(data, ["segment", "t_start_ns"])
        return data.select(schema.names).cast(schema)


def _quote(value: str) -> str:
    return value.replace("'", "''")
