"""The signal pyramid: each run's samples at several resolutions, for plots of any length.

Level 0 holds the run's samples (its 200 Hz grid, each sample once); level k (1…LEVELS) holds
two points per bucket of 16**k samples: per channel the bucket's minimum and maximum, in the
order they occur, at the bucket's first and last sample time (the shape ``/signals`` answers
with). So an impact a few samples long is the extreme of its bucket at every level and stays
in the plot however far out it is zoomed.

Each run has its own Delta table, ``tables/signals/<run_id>`` (rows: run id, level, time, one
float32 column per channel), written in one commit. Ingest writes it from the windows as they stream
past (``PyramidBuilder.tap``); a run ingested before the pyramid existed gets one built from
its windows on first use (``SignalPyramid.ensure``).
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterable, Iterator
from contextlib import ExitStack
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
from deltalake import DeltaTable
from deltalake.exceptions import TableNotFoundError

from .commits import atomic_write, write_lock
from .errors import DatasetError
from .schema import CHANNELS, N_CHANNELS, WindowSpec
from .storage import TableStore, open_parquet, reading, table_filesystem
from .windows import WindowsTable

__all__ = ["BUCKET_GROWTH", "LEVELS", "PyramidBuilder", "SignalPyramid", "pyramid_schema"]

BUCKET_GROWTH = 16  # a level-k bucket holds 16**k samples: 80 ms, 1.3 s, 20 s, 5.5 min at 200 Hz
LEVELS = 4
TABLE = "signals"
_RUN_ID = re.compile(r"[A-Za-z0-9_-]{1,64}")  # a table's folder name: nothing that leaves it


def pyramid_schema() -> pa.Schema:
    fields = [
        pa.field("run_id", pa.string(), nullable=False),
        pa.field("level", pa.int8(), nullable=False),
        pa.field("t_ns", pa.int64(), nullable=False),
    ]
    fields += [pa.field(name, pa.float32(), nullable=False) for name in CHANNELS]
    return pa.schema(fields)


def min_max_pairs(t: np.ndarray, x: np.ndarray, group: int) -> tuple[np.ndarray, np.ndarray]:
    """Points (``len(t)`` a multiple of ``group``) to two per group of ``group``: per channel its
    minimum and maximum in the order they occur, at the group's first and last time."""
    m = len(t) // group
    xs = x.reshape(m, group, x.shape[1])
    i_min, i_max = xs.argmin(axis=1), xs.argmax(axis=1)
    rows, cols = np.arange(m)[:, None], np.arange(x.shape[1])[None, :]
    out = np.empty((m, 2, x.shape[1]), x.dtype)
    out[:, 0] = xs[rows, np.minimum(i_min, i_max), cols]
    out[:, 1] = xs[rows, np.maximum(i_min, i_max), cols]
    ts = t.reshape(m, group)
    out_t = np.stack([ts[:, 0], ts[:, -1]], axis=1)
    return out_t.reshape(-1), out.reshape(-1, x.shape[1])


class PyramidBuilder:
    """Builds one run's pyramid from its windows, fed in time order, in bounded memory.

    Level 0 (as large as the run) is spilled to an Arrow file in ``spill_dir`` as it comes;
    the coarser levels, at most 1/8 of it together, stay in memory. ``close`` removes the file.
    """

    def __init__(self, spill_dir: Path, spec: WindowSpec = WindowSpec()) -> None:
        self.spec = spec
        spill_dir.mkdir(parents=True, exist_ok=True)
        self._spill = spill_dir / f".pyramid-{uuid.uuid4().hex}.arrow"
        self._writer: pa.RecordBatchFileWriter | None = None
        self._spill_closed = False
        self._schema = pyramid_schema().remove(0)  # the run id is added when written
        self._last_t: int | None = None  # the newest sample so far: overlapping windows repeat it
        # Per level 1…LEVELS: the points of the level below still waiting for a full bucket.
        self._waiting: list[tuple[np.ndarray, np.ndarray]] = [
            (np.empty(0, np.int64), np.empty((0, N_CHANNELS), np.float32))
        ] * LEVELS
        self._levels: list[list[tuple[np.ndarray, np.ndarray]]] = [[] for _ in range(LEVELS)]
        self.samples = 0

    def tap(self, batches: Iterable[pa.RecordBatch]) -> Iterator[pa.RecordBatch]:
        """Pass window batches through unchanged, feeding their samples to the pyramid."""
        for batch in batches:
            self.add_windows(batch)
            yield batch

    def add_windows(self, batch: pa.RecordBatch | pa.Table) -> None:
        if batch.num_rows == 0:
            return
        spec, p = self.spec, self.spec.period_ns
        starts = batch.column("t_start_ns").to_numpy()
        features = batch.column("features")
        if isinstance(features, pa.ChunkedArray):
            features = features.combine_chunks()
        values = features.flatten().to_numpy().reshape(len(starts), spec.samples, N_CHANNELS)
        times = starts[:, None] + np.arange(spec.samples)[None, :] * p
        # Windows come sorted and equally long, so what window i holds anew is what lies past
        # the end of window i - 1 (or past the last sample seen, for the first).
        before = np.empty(len(starts), np.int64)
        before[0] = np.iinfo(np.int64).min if self._last_t is None else self._last_t
        before[1:] = times[:-1, -1]
        new = times > before[:, None]
        self._last_t = max(int(times[-1, -1]), before[0])
        self.add_samples(times[new], values[new])

    def add_samples(self, t: np.ndarray, x: np.ndarray) -> None:
        if len(t) == 0:
            return
        t, x = t.astype(np.int64, copy=False), x.astype(np.float32, copy=False)
        if self._writer is None:
            self._writer = pa.ipc.new_file(str(self._spill), self._schema)
        self._writer.write_batch(self._rows(0, t, x))
        self.samples += len(t)
        self._push(0, t, x, final=False)

    def _push(self, level: int, t: np.ndarray, x: np.ndarray, *, final: bool) -> None:
        """Points of ``level`` into the buckets of ``level + 1``, and on up; ``final`` closes
        every level's last, shorter bucket."""
        if level == LEVELS:
            return
        waiting_t, waiting_x = self._waiting[level]
        t, x = np.concatenate([waiting_t, t]), np.concatenate([waiting_x, x])
        group = BUCKET_GROWTH if level == 0 else 2 * BUCKET_GROWTH  # level >= 1: two per bucket
        whole = len(t) - len(t) % group
        out_t, out_x = min_max_pairs(t[:whole], x[:whole], group)
        if final and whole < len(t):
            tail_t, tail_x = min_max_pairs(t[whole:], x[whole:], len(t) - whole)
            out_t, out_x = np.concatenate([out_t, tail_t]), np.concatenate([out_x, tail_x])
            whole = len(t)
        self._waiting[level] = (t[whole:], x[whole:])
        if len(out_t):
            self._levels[level].append((out_t, out_x))
        if len(out_t) or final:
            self._push(level + 1, out_t, out_x, final=final)

    def _rows(self, level: int, t: np.ndarray, x: np.ndarray) -> pa.RecordBatch:
        columns = [pa.array(np.full(len(t), level, np.int8)), pa.array(t, pa.int64())]
        columns += [pa.array(x[:, i]) for i in range(N_CHANNELS)]
        return pa.RecordBatch.from_arrays(columns, schema=self._schema)

    def batches(self, run_id: str) -> Iterator[pa.RecordBatch]:
        """The finished pyramid's rows, level by level (level 0 read back from the spill)."""
        self._push(0, np.empty(0, np.int64), np.empty((0, N_CHANNELS), np.float32), final=True)
        if self._writer is not None:
            self._close_writer()
            with pa.memory_map(str(self._spill)) as source:
                reader = pa.ipc.open_file(source)
                for i in range(reader.num_record_batches):
                    yield _with_run_id(reader.get_batch(i), run_id)
        for level, parts in enumerate(self._levels, start=1):
            for t, x in parts:
                yield _with_run_id(self._rows(level, t, x), run_id)

    def _close_writer(self) -> None:
        if self._writer is not None and not self._spill_closed:
            self._writer.close()
            self._spill_closed = True

    def close(self) -> None:
        self._close_writer()
        self._spill.unlink(missing_ok=True)


def _with_run_id(batch: pa.RecordBatch, run_id: str) -> pa.RecordBatch:
    column = pa.array([run_id] * batch.num_rows, pa.string())
    return batch.add_column(0, pa.field("run_id", pa.string(), nullable=False), column)


class SignalPyramid:
    """Every run's pyramid, a small Delta table each (``tables/signals/<run_id>``), so that a
    read opens one run's table whatever the number of runs, and reads one level's range."""

    def __init__(self, store: TableStore, spec: WindowSpec = WindowSpec()) -> None:
        self.store = store
        self.spec = spec

    def _parts(self, run_id: str) -> tuple[str, str]:
        if not _RUN_ID.fullmatch(run_id):
            raise DatasetError(f"not a run id: {run_id[:64]!r}")
        return TABLE, run_id

    def _table(self, run_id: str) -> DeltaTable | None:
        try:
            return self.store.table(*self._parts(run_id))
        except TableNotFoundError:
            return None

    def has_run(self, run_id: str) -> bool:
        table = self._table(run_id)
        if table is None:
            return False
        with reading(TABLE):
            found: int = table.to_pyarrow_dataset().count_rows(filter=pc.field("level") == LEVELS)
        return found > 0

    def write(self, run_id: str, batches: Iterable[pa.RecordBatch]) -> int:
        """A run's whole pyramid in one commit, replacing whatever the run had; on any error
        nothing is committed."""
        parts = self._parts(run_id)
        return atomic_write(self.store, parts, batches, pyramid_schema(), mode="overwrite")

    def delete_run(self, run_id: str) -> None:
        table = self._table(run_id)
        if table is not None:
            with write_lock(self.store.lock_path(*self._parts(run_id))):
                table.delete()

    def build_from_windows(self, windows: WindowsTable, run_id: str) -> bool:
        """Give a run ingested before the pyramid existed its pyramid; False if it had one.

        Builders of one run take turns on a lock of their own, so two first uses build once.
        """
        with write_lock(self.store.lock_path(*self._parts(run_id), "build")):
            if self.has_run(run_id):
                return False
            builder = PyramidBuilder(self.store.lock_dir, windows.spec)
            try:
                for batch in windows.read_run(run_id).to_batches(max_chunksize=4096):
                    builder.add_windows(batch)
                if builder.samples == 0:
                    return False
                self.write(run_id, builder.batches(run_id))
            except Exception:
                # On S3 the lock is no lock: a concurrent first use may have committed first.
                if self.has_run(run_id):
                    return False
                raise
            finally:
                builder.close()
            return True

    def read(self, run_id: str, level: int, start_ns: int, end_ns: int) -> pa.Table:
        """One level's points of a run in [start_ns, end_ns), by time."""
        table = self._table(run_id)
        if table is None:
            return pyramid_schema().empty_table()
        # A bucket's two points are stamped with its first and last sample's times: widen the
        # range to whole buckets, or one straddling an edge loses the extreme in its other half.
        pad = (BUCKET_GROWTH**level - 1) * self.spec.period_ns if level else 0
        lo, hi = max(start_ns - pad, -(2**63)), min(end_ns + pad, 2**63 - 1)  # int64 times
        where = (pc.field("level") == level) & (pc.field("t_ns") >= lo)
        where = where & (pc.field("t_ns") < hi)
        columns = ["level", "t_ns", *CHANNELS]
        # The table's files read as Parquet files: deltalake's to_pyarrow_dataset alone costs
        # 5-7 ms a call, more than reading a view's row groups.
        with reading(TABLE), ExitStack() as files:
            filesystem, _ = table_filesystem(self.store, *self._parts(run_id))
            parts = []
            for uri in table.file_uris():
                file = files.enter_context(open_parquet(filesystem, uri.removeprefix("s3://")))
                groups = _groups_holding(file.metadata, level, lo, hi)
                rows = file.read_row_groups(groups, columns=columns, use_threads=False)
                parts.append(rows.filter(where))
        if not parts:
            return pyramid_schema().empty_table().select(columns[1:])
        return pa.concat_tables(parts).select(columns[1:]).sort_by("t_ns")


def _groups_holding(metadata: pq.FileMetaData, level: int, lo: int, hi: int) -> list[int]:
    """The row groups of a pyramid file that may hold ``level``'s points in [lo, hi), by the
    footer's min/max statistics. A plot's read is one level's short range of a run: it decodes
    one or two 4,096-row groups instead of the file, and without the dataset scanner, whose
    own overhead was most of a read (11-16 ms against 3 ms, a 10 s view of a 2-minute run).
    """
    names = metadata.schema.names
    level_at, t_at = names.index("level"), names.index("t_ns")
    groups = []
    for g in range(metadata.num_row_groups):
        levels = metadata.row_group(g).column(level_at).statistics
        times = metadata.row_group(g).column(t_at).statistics
        stats = (levels, times)
        known = all(s is not None and s.has_min_max for s in stats)
        if not known or (levels.min <= level <= levels.max and times.min < hi and times.max >= lo):
            groups.append(g)
    return groups
