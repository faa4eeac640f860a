"""Building a dataset version: windows joined with labels, split, committed atomically.

The build reads one version of the windows table and one revision of the labels; the manifest
it commits names both, with the policy and the split method (its ``inputs``). Building again
from the same inputs returns the existing version.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable, Iterator, Sequence
from datetime import UTC, datetime
from typing import TypedDict

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

from .commits import atomic_write
from .errors import DatasetError
from .manifest import BuildInputs, Manifest
from .schema import LABELS, SCHEMA_VERSION, WindowSpec, describe_table
from .storage import TableStore, in_order, reading
from .versions import MANIFEST_KEY, ORDER, BuildRequest, dataset_schema, list_versions
from .vocabulary import SPLIT_NAMES
from .window_labels import LabelInterval, label_windows
from .windows import WindowsTable

__all__ = ["assign_splits", "build_version", "content_digest"]

Progress = Callable[[float, str], None]
# A request for a slice of a version decodes the row groups that hold it (``read_version``):
# 1,024 windows (3 MB) a group keep a 500-window page to one or two groups. The price, on
# simulated windows: about a fifth more disk than 4,096-row groups (less dictionary reuse).
VERSION_ROW_GROUP_ROWS = 1024


def build_version(
    windows: WindowsTable,
    tables_dir: TableStore,
    request: BuildRequest,
    labels: Sequence[LabelInterval],
    label_revision: int,
    progress: Progress | None = None,
) -> tuple[Manifest, bool]:
    """Build (or find) the version for these inputs; returns (manifest, created).

    ``progress`` hears (fraction done, what): reading, labelling, then writing row by row.
    """
    report = progress or (lambda fraction, what: None)
    request.validate()
    windows_version = windows.version()
    if windows_version is None:
        raise DatasetError("no windows yet: ingest a log first")
    inputs = build_inputs(request, windows_version, label_revision)
    existing = list_versions(tables_dir, request.name)
    for built in existing:
        if built["inputs"] == inputs:
            return built, False

    report(0.0, "reading windows")
    data = _read_windows(windows, windows_version, request.runs)
    report(0.3, "labelling windows")
    data, ambiguous, unlabelled = _labelled(data, labels, request, windows.spec)
    version = (existing[-1]["version"] if existing else 0) + 1
    counts = _counts(data)
    manifest: Manifest = {
        "name": request.name,
        "version": version,
        "delta_version": version - 1,  # the Delta table's version that holds it
        "schema_version": SCHEMA_VERSION,
        "inputs": inputs,
        "window": json.loads(windows.spec.to_json()),
        "windows": data.num_rows,
        "counts": counts["counts"],
        "splits": counts["splits"],
        "counts_by_split": counts["counts_by_split"],
        "runs_by_split": counts["runs_by_split"],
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
        row_group_rows=VERSION_ROW_GROUP_ROWS,
    )
    report(1.0, "committed")
    return manifest, True


def build_inputs(request: BuildRequest, windows_version: int, label_revision: int) -> BuildInputs:
    """What a version is built from: equal inputs give the same version."""
    return {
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


def _read_windows(
    windows: WindowsTable, windows_version: int, runs: tuple[str, ...] | None
) -> pa.Table:
    """The windows of ``runs`` (None: all) at that table version, in ``ORDER``."""
    source = windows.store.table("windows", version=windows_version).to_pyarrow_dataset()
    run_filter = pc.field("run_id").isin(list(runs)) if runs is not None else None
    with reading("windows"):
        data = source.to_table(filter=run_filter)
    present = set(pc.unique(data.column("run_id")).to_pylist())
    if runs is not None and (missing := sorted(set(runs) - present)):
        raise DatasetError(f"no windows for run(s) {', '.join(missing)}")
    return in_order(data, ORDER)


def _labelled(
    data: pa.Table, labels: Sequence[LabelInterval], request: BuildRequest, spec: WindowSpec
) -> tuple[pa.Table, int, int]:
    """The windows that have a label, with their ``label`` and ``split`` columns; and how many
    were left out as ambiguous and as unlabelled."""
    window_labels, ambiguous = label_windows(data, labels, request.policy, spec)
    keep = window_labels != ""
    unlabelled = int((~keep).sum()) - ambiguous
    data = data.filter(pa.array(keep))
    if data.num_rows == 0:
        raise DatasetError(
            f"no window is labelled under the {request.policy} policy ({ambiguous} ambiguous, "
            f"{unlabelled} unlabelled): label some intervals first"
        )
    splits = assign_splits(data.column("run_id").to_numpy(zero_copy_only=False), request)
    data = data.append_column("label", pa.array(window_labels[keep], pa.string()))
    data = data.append_column("split", pa.array(splits, pa.string()))
    return data, ambiguous, unlabelled


class _Counts(TypedDict):
    counts: dict[str, int]
    splits: dict[str, int]
    counts_by_split: dict[str, dict[str, int]]
    runs_by_split: dict[str, list[str]]


def _counts(data: pa.Table) -> _Counts:
    """The manifest's counts: per label, per split name, per both, and each split's runs."""
    labels = data.column("label").to_numpy(zero_copy_only=False)
    splits = data.column("split").to_numpy(zero_copy_only=False)
    run_ids = data.column("run_id").to_numpy(zero_copy_only=False)
    return {
        "counts": {label: int((labels == label).sum()) for label in LABELS},
        "splits": {s: int((splits == s).sum()) for s in SPLIT_NAMES},
        "counts_by_split": {
            s: {label: int(((splits == s) & (labels == label)).sum()) for label in LABELS}
            for s in SPLIT_NAMES
        },
        "runs_by_split": {s: sorted(set(run_ids[splits == s].tolist())) for s in SPLIT_NAMES},
    }


def _reporting(batches: list[pa.RecordBatch], report: Progress) -> Iterator[pa.RecordBatch]:
    total = sum(b.num_rows for b in batches) or 1
    done = 0
    for batch in batches:
        yield batch
        done += batch.num_rows
        report(0.4 + 0.6 * done / total, "writing")


def assign_splits(run_ids: np.ndarray, request: BuildRequest) -> np.ndarray:
    """The split name of each window under the request's split method: whole runs (default)
    or, as in the paper, random windows."""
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
