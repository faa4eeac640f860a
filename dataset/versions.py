"""Dataset versions: windows joined with labels, split by run, committed atomically.

A dataset is a Delta table under ``tables/datasets/<name>``; each build overwrites it in one
commit, so dataset version N is Delta version N - 1 and every old version stays readable by
time travel. The manifest rides in that same commit's metadata: it names the windows table
version and the label revision the build read, the policy, the split, the counts and a
content digest. Building again from the same inputs returns the existing version.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from deltalake.exceptions import TableNotFoundError

from .commits import atomic_write
from .errors import DatasetError, UnknownDatasetError, did_you_mean
from .schema import LABELS, SCHEMA_VERSION, WindowSpec, describe_table, label_field, window_schema
from .storage import TableStore, in_order, reading
from .vocabulary import POLICIES, SPLIT_METHODS, SPLIT_NAMES
from .window_labels import LabelInterval, label_windows
from .windows import WindowsTable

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


def list_versions(tables_dir: TableStore, name: str) -> list[dict[str, Any]]:
    """Manifests of every version of dataset ``name``, oldest first."""
    try:
        table = tables_dir.table("datasets", name)
    except TableNotFoundError:
        return []
    with reading(f"datasets/{name}"):
        history = table.history()
    manifests = [json.loads(h[MANIFEST_KEY]) for h in history if MANIFEST_KEY in h]
    return sorted(manifests, key=lambda m: m["version"])


def list_datasets(tables_dir: TableStore) -> list[str]:
    return tables_dir.list_tables("datasets")


def get_manifest(tables_dir: TableStore, name: str, version: int | None = None) -> dict[str, Any]:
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


def delta_version(manifest: dict[str, Any]) -> int:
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


def build_version(
    windows: WindowsTable,
    tables_dir: TableStore,
    request: BuildRequest,
    labels: Sequence[LabelInterval],
    label_revision: int,
    progress: Callable[[float, str], None] | None = None,
) -> tuple[dict[str, Any], bool]:
    """Build (or find) the version for these inputs; returns (manifest, created).

    ``progress`` hears (fraction done, what): reading, labelling, then writing row by row.
    """
    report = progress or (lambda fraction, what: None)
    request.validate()
    windows_version = windows.version()
    if windows_version is None:
        raise DatasetError("no windows yet: ingest a log first")
    inputs = {
        "windows_table_version": windows_version,
        "label_revision": label_revision,
        "runs": sorted(request.runs) if request.runs is not None else None,
        "policy": request.policy,
        "split": {
            "method": request.split_method,
            "test_fraction": request.test_fraction,
            "seed": request.seed,
        },
    }
    existing = list_versions(tables_dir, request.name)
    for manifest in existing:
        if manifest["inputs"] == inputs:
            return manifest, False

    report(0.0, "reading windows")
    source = windows.store.table("windows", version=windows_version).to_pyarrow_dataset()
    run_filter = pc.field("run_id").isin(list(request.runs)) if request.runs is not None else None
    with reading("windows"):
        data = source.to_table(filter=run_filter)
    present = set(pc.unique(data.column("run_id")).to_pylist())
    if request.runs is not None and (missing := sorted(set(request.runs) - present)):
        raise DatasetError(f"no windows for run(s) {', '.join(missing)}")
    data = in_order(data, ORDER)

    report(0.3, "labelling windows")
    window_labels, ambiguous = label_windows(data, labels, request.policy, windows.spec)
    keep = window_labels != ""
    unlabelled = int((~keep).sum()) - ambiguous
    data = data.filter(pa.array(keep))
    window_labels = window_labels[keep]
    if data.num_rows == 0:
        raise DatasetError(
            f"no window is labelled under the {request.policy} policy ({ambiguous} ambiguous, "
            f"{unlabelled} unlabelled): label some intervals first"
        )
    splits = assign_splits(data.column("run_id").to_numpy(zero_copy_only=False), request)
    data = data.append_column("label", pa.array(window_labels, pa.string()))
    data = data.append_column("split", pa.array(splits, pa.string()))

    version = (existing[-1]["version"] if existing else 0) + 1
    counts = {label: int((window_labels == label).sum()) for label in LABELS}
    manifest = {
        "name": request.name,
        "version": version,
        "delta_version": version - 1,  # the Delta table's version that holds it
        "schema_version": SCHEMA_VERSION,
        "inputs": inputs,
        "window": json.loads(windows.spec.to_json()),
        "windows": data.num_rows,
        "counts": counts,
        "splits": {s: int((splits == s).sum()) for s in SPLIT_NAMES},
        "counts_by_split": {
            s: {label: int(((splits == s) & (window_labels == label)).sum()) for label in LABELS}
            for s in SPLIT_NAMES
        },
        "runs_by_split": {
            s: sorted(
                set(data.column("run_id").to_numpy(zero_copy_only=False)[splits == s].tolist())
            )
            for s in SPLIT_NAMES
        },
        "excluded_ambiguous": ambiguous,
        "excluded_unlabelled": unlabelled,
        "digest": content_digest(data),
        "created_at": datetime.now(UTC).isoformat(),
    }
    schema = dataset_schema(windows.spec, fixed_size=False)
    atomic_write(
        tables_dir,
        ("datasets", request.name),
        _reporting(data.select(schema.names).cast(schema).to_batches(), report),
        schema,
        mode="overwrite",
        description=describe_table(f"dataset {request.name}", windows.spec, labelled=True),
        metadata={MANIFEST_KEY: json.dumps(manifest, sort_keys=True)},
        as_version=version - 1,  # dataset version N is Delta version N - 1, or nothing is
    )
    report(1.0, "committed")
    return manifest, True


def _reporting(
    batches: list[pa.RecordBatch], report: Callable[[float, str], None]
) -> Iterator[pa.RecordBatch]:
    total = sum(b.num_rows for b in batches) or 1
    done = 0
    for batch in batches:
        yield batch
        done += batch.num_rows
        report(0.4 + 0.6 * done / total, "writing")


def assign_splits(run_ids: np.ndarray, request: BuildRequest) -> np.ndarray:
    """ "train"/"test" per window: whole runs (default) or, as in the paper, random windows."""
    if request.split_method == "random":
        rng = np.random.default_rng(request.seed)
        test = rng.uniform(size=len(run_ids)) < request.test_fraction
        return np.where(test, "test", "train")
    runs = sorted(
        set(run_ids.tolist()),
        key=lambda r: hashlib.sha256(f"{request.seed}:{r}".encode()).hexdigest(),
    )
    n_test = round(len(runs) * request.test_fraction) if len(runs) > 1 else 0
    n_test = max(n_test, 1) if len(runs) > 1 else 0
    test_runs = set(runs[:n_test])
    return np.array(["test" if r in test_runs else "train" for r in run_ids.tolist()])


def content_digest(data: pa.Table) -> str:
    """sha256 over the rows in order: ids, times, labels, splits and every feature value."""
    digest = hashlib.sha256()
    for name in ("run_id", "label", "split"):
        digest.update("\0".join(data.column(name).to_pylist()).encode() + b"\1")
    for name in ("segment", "t_start_ns"):
        digest.update(data.column(name).to_numpy().tobytes())
    features = data.column("features").combine_chunks()
    digest.update(features.flatten().to_numpy(zero_copy_only=False).astype("<f4").tobytes())
    return digest.hexdigest()
