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
from dataclasses import dataclass
from typing import Any

import pyarrow as pa
import pyarrow.compute as pc
from deltalake.exceptions import TableNotFoundError

from .errors import DatasetError, UnknownDatasetError, did_you_mean
from .manifest import Manifest
from .schema import WindowSpec, label_field, window_schema
from .storage import TableStore, in_order, reading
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
    """The labelled windows of one version, in a stable order, with fixed-size features."""
    manifest = get_manifest(tables_dir, name, version)
    table = tables_dir.table("datasets", name, version=delta_version(manifest))
    with reading(f"datasets/{name}"):
        data = table.to_pyarrow_dataset()
        data = data.to_table(filter=pc.field("split") == split) if split else data.to_table()
    data = in_order(data, ORDER)
    end = None if limit is None else offset + limit
    data = data.slice(offset, None if end is None else max(end - offset, 0))
    schema = dataset_schema()
    return data.select(schema.names).cast(schema)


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
