"""Dataset versions: what a build is asked for, and reading the versions built.

A dataset is a Delta table under ``tables/datasets/<name>``; each build (``dataset.build``)
overwrites it in one commit, so dataset version N is Delta version N - 1 and every old version
stays readable by time travel. The manifest rides in that same commit's metadata: it names the
windows table version and the label revision the build read, the policy, the split method,
the counts and a content digest.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator, Mapping
from contextlib import ExitStack
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.dataset as ds
import pyarrow.parquet as pq
from deltalake.exceptions import TableNotFoundError

from .errors import DatasetError, UnknownDatasetError, did_you_mean
from .manifest import Manifest
from .schema import WindowSpec, label_field, window_schema
from .storage import TableStore, in_order, is_in_order, reading
from .vocabulary import POLICIES, SPLIT_METHODS, SPLIT_NAMES

MANIFEST_KEY = "contactlab.manifest"
ORDER = ["run_id", "segment", "t_start_ns"]  # the row order of every dataset version
NAME_PATTERN = re.compile(r"[a-z0-9][a-z0-9._-]{0,63}")  # of the whole name: fullmatch


@dataclass(frozen=True)
class BuildRequest:
    name: str
    runs: tuple[str, ...] | None = None  # None: every run in the windows table
    policy: str = "majority"
    split_method: str = "run"
    test_fraction: float = 0.2
    seed: int = 0

    def params(self) -> dict[str, object]:
        """The request as jobs store it and the HTTP body spells it (``split``: the method)."""
        return {
            "name": self.name,
            "runs": self.runs,
            "policy": self.policy,
            "split": self.split_method,
            "test_fraction": self.test_fraction,
            "seed": self.seed,
        }

    @classmethod
    def from_params(cls, params: Mapping[str, Any]) -> BuildRequest:
        """The request ``params`` stored (runs come back from JSON as a list)."""
        fields = dict(params)
        runs = fields.pop("runs", None)
        method = fields.pop("split", "run")
        return cls(**fields, runs=tuple(runs) if runs is not None else None, split_method=method)

    def validate(self) -> None:
        if not NAME_PATTERN.fullmatch(self.name):
            raise DatasetError(
                f"bad dataset name {self.name!r}: lowercase letters, digits, '.', '_', '-'"
            )
        if self.policy not in POLICIES:
            raise DatasetError(
                f"unknown label policy {self.policy!r}; choose {', '.join(POLICIES)}"
            )
        if self.split_method not in SPLIT_METHODS:
            raise DatasetError(
                f"unknown split {self.split_method!r}; choose {', '.join(SPLIT_METHODS)}"
            )
        if self.runs is not None and not self.runs:
            raise DatasetError("no runs named: name at least one, or leave runs out for all")
        if not 0.0 < self.test_fraction < 1.0:
            raise DatasetError(f"test fraction must lie in (0, 1), got {self.test_fraction}")


def dataset_path(tables_dir: TableStore, name: str) -> str:
    return tables_dir.uri("datasets", name)


def dataset_schema(spec: WindowSpec = WindowSpec(), *, fixed_size: bool = True) -> pa.Schema:
    """The windows' schema plus ``label`` (with its vocabulary) and ``split``."""
    split = pa.field(
        "split",
        pa.string(),
        nullable=False,
        metadata={"contactlab.splits": json.dumps(list(SPLIT_NAMES))},
    )
    return window_schema(spec, fixed_size=fixed_size).append(label_field()).append(split)


def list_versions(tables_dir: TableStore, name: str) -> list[Manifest]:
    """Manifests of every version of dataset ``name``, oldest first."""
    try:
        table = tables_dir.table("datasets", name)
    except TableNotFoundError:
        return []
    with reading(f"datasets/{name}"):
        history = table.history()
    manifests: list[Manifest] = [json.loads(h[MANIFEST_KEY]) for h in history if MANIFEST_KEY in h]
    return sorted(manifests, key=lambda m: m["version"])


def list_datasets(tables_dir: TableStore) -> list[str]:
    return tables_dir.list_tables("datasets")


def get_manifest(tables_dir: TableStore, name: str, version: int | None = None) -> Manifest:
    versions = list_versions(tables_dir, name)
    if not versions:
        raise UnknownDatasetError(
            f"no dataset {name}{did_you_mean(name, list_datasets(tables_dir))}"
        )
    if version is None:
        return versions[-1]
    for manifest in versions:
        if manifest["version"] == version:
            return manifest
    raise UnknownDatasetError(
        f"dataset {name} has no version {version} (latest is {versions[-1]['version']})"
    )


def delta_version(manifest: Manifest) -> int:
    """The Delta version holding a dataset version (recorded since schema 2; before, v - 1)."""
    return int(manifest.get("delta_version", manifest["version"] - 1))


def read_version(
    tables_dir: TableStore,
    name: str,
    version: int,
    *,
    split: str | None = None,
    offset: int = 0,
    limit: int | None = None,
) -> pa.Table:
    """The labelled windows of one version, in a stable order, with fixed-size features.

    A slice (``offset``, ``limit``) of a version stored in order decodes only the row groups
    that hold it: the key and split columns of every row, then the windows of a few groups,
    instead of every window of the version (``read_slice``).
    """
    manifest = get_manifest(tables_dir, name, version)
    table = tables_dir.table("datasets", name, version=delta_version(manifest))
    schema = dataset_schema()
    with reading(f"datasets/{name}"):
        data = table.to_pyarrow_dataset()
        if offset or limit is not None:
            sliced = read_slice(data, schema.names, split=split, offset=offset, limit=limit)
            if sliced is not None:
                return sliced.cast(schema)
        data = data.to_table(filter=pc.field("split") == split) if split else data.to_table()
    data = in_order(data, ORDER)
    end = None if limit is None else offset + limit
    data = data.slice(offset, None if end is None else max(end - offset, 0))
    return data.select(schema.names).cast(schema)


def read_slice(
    data: ds.Dataset,
    columns: list[str],
    *,
    split: str | None,
    offset: int,
    limit: int | None,
) -> pa.Table | None:
    """Rows ``offset`` to ``offset + limit`` of ``data`` (those of ``split``, if given) in
    ``ORDER``, read from the row groups that hold them; None when the stored rows are not in
    ``ORDER`` (a table written otherwise: the caller sorts the whole of it).

    The same rows as filtering, sorting and slicing the whole table: the stored order is
    checked on the keys, and a filter keeps the order of the rows it keeps. The files are
    read as Parquet files, in the dataset's order, without its scanner's per-batch overhead.
    """
    fragments = list(data.get_fragments())
    if not fragments or any(not isinstance(f, ds.ParquetFileFragment) for f in fragments):
        return None
    with ExitStack() as stack:
        # A ParquetFile leaves the file it was handed open: the stack closes each.
        sources = [stack.enter_context(data.filesystem.open_input_file(f.path)) for f in fragments]
        files = [pq.ParquetFile(source) for source in sources]
        return _slice_of(files, columns, split, offset, limit)


def _slice_of(
    files: list[pq.ParquetFile],
    columns: list[str],
    split: str | None,
    offset: int,
    limit: int | None,
) -> pa.Table | None:
    wanted = {*columns, *ORDER, "split"}
    schema = files[0].schema_arrow
    if not wanted <= set(schema.names) or any(not f.schema_arrow.equals(schema) for f in files):
        return None  # partitioned (partition columns are in no file), or its schema evolved
    # Files in the order of their first keys (a table's log need not list them so), then
    # the keys of all of them, in that order, must be in ORDER.
    keyed = [(f, f.read(columns=[*ORDER, "split"], use_threads=False)) for f in files]
    keyed = sorted(
        ((f, k) for f, k in keyed if k.num_rows),
        key=lambda fk: [fk[1][c][0].as_py() for c in ORDER],
    )
    if not keyed:
        return schema.empty_table().select(columns)
    files = [f for f, _ in keyed]
    keys = pa.concat_tables(k for _, k in keyed)
    if not is_in_order(keys, ORDER):
        return None
    chosen = np.arange(keys.num_rows)
    if split:
        chosen = chosen[pc.equal(keys.column("split"), split).to_numpy(zero_copy_only=False)]
    chosen = chosen[offset : None if limit is None else offset + limit]
    # Each wanted row as (file, row group, row in it), from the groups' row counts.
    groups = [(f, g) for f in files for g in range(f.metadata.num_row_groups)]
    sizes = [f.metadata.row_group(g).num_rows for f, g in groups]
    starts = np.cumsum([0, *sizes])
    group_of = np.searchsorted(starts, chosen, side="right") - 1
    parts = []
    for k in np.unique(group_of):
        file, g = groups[k]
        # One thread: a server reads many slices at once, and has no cores to spare for one.
        rows = file.read_row_group(int(g), columns=columns, use_threads=False)
        parts.append(rows.take(pa.array(chosen[group_of == k] - starts[k])))
    if not parts:
        return schema.empty_table().select(columns)
    return pa.concat_tables(parts)


def version_batches(
    tables_dir: TableStore,
    name: str,
    version: int,
    *,
    split: str | None = None,
    columns: list[str] | None = None,
) -> Iterator[pa.RecordBatch]:
    """The rows of one version as stored, a record batch at a time: memory is one batch.

    Builds write every version in ``ORDER``, so the stored order is normally ``read_version``'s;
    a reader that needs that order checks the keys (see ``trainer.data.load_windows``).
    """
    manifest = get_manifest(tables_dir, name, version)
    table = tables_dir.table("datasets", name, version=delta_version(manifest))
    with reading(f"datasets/{name}"):
        data = table.to_pyarrow_dataset()
        where = pc.field("split") == split if split else None
        # No read-ahead: memory is one batch, not the scanner's queue of them.
        yield from data.to_batches(
            columns=columns,
            filter=where,
            use_threads=False,
            batch_readahead=0,
            fragment_readahead=0,
        )
