"""A slice of a dataset version, read from its row groups, is exactly the slice of the whole.

``read_version(offset=, limit=)`` decodes only the row groups that hold the slice; each test
compares it with the obvious way: every row read, filtered by split, sorted in Python by the
keys, then sliced.
"""

from __future__ import annotations

from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
from deltalake import DeltaTable, write_deltalake

import dataset.build
from dataset.build import build_version
from dataset.storage import TableStore
from dataset.versions import ORDER, BuildRequest, dataset_schema, read_slice, read_version
from dataset.windows import WindowsTable

from .test_tables import RUNS, ingest, labels_for

SLICES = [(0, 1), (0, 7), (3, 7), (5, 20), (13, 50), (60, 10), (85, 10), (89, 1), (89, 5)]
PAST_THE_END = [(90, 1), (200, 10), (10**12, 3)]


def obvious(store: TableStore, name: str, version: int, split: str | None) -> pa.Table:
    """Every row of the version, of ``split``, sorted in Python by ``ORDER``."""
    delta = DeltaTable(store.uri("datasets", name), version=version - 1)
    rows = delta.to_pyarrow_dataset().to_table().to_pylist()
    rows = [r for r in rows if split is None or r["split"] == split]
    rows.sort(key=lambda r: tuple(r[k] for k in ORDER))
    schema = dataset_schema()
    return pa.Table.from_pylist(rows, schema=schema)


@pytest.fixture
def store(tmp_path: Path) -> TableStore:
    return TableStore.local(tmp_path / "tables")


@pytest.fixture
def small_groups(store: TableStore, monkeypatch: pytest.MonkeyPatch) -> TableStore:
    """Dataset ``panda`` v1: three runs of 30 windows, in row groups of 7 windows."""
    monkeypatch.setattr(dataset.build, "VERSION_ROW_GROUP_ROWS", 7)
    windows = WindowsTable(store)
    ingest(windows, RUNS)
    build_version(windows, store, BuildRequest("panda"), labels_for(RUNS), 1)
    return store


def parquet_files(store: TableStore, name: str) -> list[pq.ParquetFile]:
    data = DeltaTable(store.uri("datasets", name)).to_pyarrow_dataset()
    return [pq.ParquetFile(data.filesystem.open_input_file(f)) for f in data.files]


@pytest.mark.parametrize("split", [None, "train", "test"])
def test_a_slice_read_by_row_groups_equals_the_slice_of_the_whole_version(
    small_groups: TableStore, split: str | None
) -> None:
    files = parquet_files(small_groups, "panda")
    assert sum(f.metadata.num_row_groups for f in files) == 13  # 90 windows, 7 a group
    whole = obvious(small_groups, "panda", 1, split)
    assert 0 < whole.num_rows <= 90
    for offset, limit in [*SLICES, *PAST_THE_END, (4, None), (0, None)]:
        got = read_version(small_groups, "panda", 1, split=split, offset=offset, limit=limit)
        end = whole.num_rows if limit is None else offset + limit
        want = whole.slice(offset, max(min(end, whole.num_rows) - offset, 0))
        assert got.schema.equals(dataset_schema()), (offset, limit)
        assert got.equals(want), (split, offset, limit, got.num_rows, want.num_rows)


def test_a_slice_past_the_end_is_empty_with_the_versions_schema(small_groups) -> None:
    for offset, limit in PAST_THE_END:
        got = read_version(small_groups, "panda", 1, offset=offset, limit=limit)
        assert got.num_rows == 0
        assert got.schema.equals(dataset_schema())


def test_the_row_group_path_is_taken_for_a_version_in_order(small_groups) -> None:
    delta = DeltaTable(small_groups.uri("datasets", "panda"))
    names = dataset_schema().names
    got = read_slice(delta.to_pyarrow_dataset(), names, split="train", offset=2, limit=9)
    assert got is not None
    want = obvious(small_groups, "panda", 1, "train").slice(2, 9)
    assert got.cast(dataset_schema()).equals(want)


def test_a_table_out_of_order_is_left_to_the_full_read(
    small_groups: TableStore,
) -> None:
    """A table written by another tool, rows reversed over two files: the slice path sees the
    keys out of order and leaves the table to the full read, which sorts it."""
    whole = DeltaTable(small_groups.uri("datasets", "panda")).to_pyarrow_dataset().to_table()
    reversed_rows = whole.take(pa.array(range(whole.num_rows - 1, -1, -1)))
    other = small_groups.uri("datasets", "shuffled")
    write_deltalake(other, reversed_rows.slice(0, 40))
    write_deltalake(other, reversed_rows.slice(40), mode="append")
    data = DeltaTable(other).to_pyarrow_dataset()
    assert len(list(data.get_fragments())) == 2
    assert read_slice(data, dataset_schema().names, split=None, offset=0, limit=5) is None


def test_a_version_in_order_over_several_files_slices_across_them(store: TableStore) -> None:
    """Two files, each in order and the second after the first: one slice spans both."""
    windows = WindowsTable(store)
    ingest(windows, RUNS)
    build_version(windows, store, BuildRequest("panda"), labels_for(RUNS), 1)
    whole = read_version(store, "panda", 1)
    other = store.uri("datasets", "split-files")
    write_deltalake(other, whole.slice(0, 45).cast(dataset_schema(fixed_size=False)))
    write_deltalake(other, whole.slice(45).cast(dataset_schema(fixed_size=False)), mode="append")
    data = DeltaTable(other).to_pyarrow_dataset()
    assert len(list(data.get_fragments())) == 2
    names = dataset_schema().names
    for offset, limit in [(40, 10), (0, 90), (44, 2), (45, 1), (89, 10)]:
        got = read_slice(data, names, split=None, offset=offset, limit=limit)
        assert got is not None
        assert got.cast(dataset_schema()).equals(whole.slice(offset, limit)), (offset, limit)
