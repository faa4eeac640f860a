"""One dataset version as a clean snapshot for other tools: plain Parquet, or Hugging Face.

A dataset's Delta folder holds the files of every version (a ``*.parquet`` glob over it mixes
them); an export holds exactly one version. Rows stream through a batch at a time, in the
version's stored order, so memory stays near one batch whatever the version's size.
"""

from __future__ import annotations

import json
import shutil
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TypedDict

import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from .errors import DatasetError
from .manifest import Manifest
from .schema import LABELS, N_CHANNELS, WindowSpec, describe_table
from .storage import TableStore
from .versions import MANIFEST_KEY, dataset_schema, get_manifest, version_batches
from .vocabulary import SPLIT_NAMES

__all__ = ["EXPORT_FORMATS", "Export", "export_version"]

EXPORT_FORMATS = ("parquet", "hf")


class Export(TypedDict):
    """What an export wrote (``contactlab dataset export --json`` prints it)."""

    name: str
    version: int
    format: str
    path: str
    windows: int
    files: list[str]


def export_version(
    tables: TableStore,
    name: str,
    version: int | None,
    fmt: str,
    out: Path,
    progress: Callable[[int], None] | None = None,
) -> Export:
    """Write version ``version`` (None: the latest) of ``name`` to the new folder ``out``.

    ``out`` must not exist or be an empty folder; it appears whole or not at all (everything
    is written into a hidden sibling first, then renamed). ``progress`` hears the rows read.
    """
    if fmt not in EXPORT_FORMATS:
        raise DatasetError(f"unknown export format {fmt!r}; choose {', '.join(EXPORT_FORMATS)}")
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise DatasetError(f"{out} exists and is not an empty folder; not overwriting")
    manifest = get_manifest(tables, name, version)
    spec = WindowSpec(**manifest["window"])
    partial = out.with_name(f".{out.name}.partial-{uuid.uuid4().hex}")
    partial.mkdir(parents=True)
    try:
        batches = _counted(version_batches(tables, name, manifest["version"]), progress)
        if fmt == "parquet":
            files = [_write_parquet(batches, manifest, spec, partial)]
        else:
            files = _write_hf(batches, manifest, spec, partial)
        if out.exists():
            out.rmdir()
        partial.rename(out)
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return {
        "name": name,
        "version": manifest["version"],
        "format": fmt,
        "path": str(out),
        "windows": manifest["windows"],
        "files": [str(out / f) for f in files],
    }


def snapshot_schema(manifest: Manifest, spec: WindowSpec) -> pa.Schema:
    """The dataset schema with fixed-size features, the manifest and the table description."""
    schema = dataset_schema(spec)
    about = describe_table(f"dataset {manifest['name']}", spec, labelled=True)
    extra = {MANIFEST_KEY: json.dumps(manifest, sort_keys=True), "contactlab.table": about}
    return schema.with_metadata(schema.metadata | extra)


def _write_parquet(
    batches: Iterator[pa.RecordBatch], manifest: Manifest, spec: WindowSpec, folder: Path
) -> str:
    schema = snapshot_schema(manifest, spec)
    file = f"{manifest['name']}-v{manifest['version']}.parquet"
    with pq.ParquetWriter(folder / file, schema) as writer:
        for batch in batches:
            writer.write_batch(batch.select(schema.names).cast(schema))
    return file


def _write_hf(
    batches: Iterator[pa.RecordBatch], manifest: Manifest, spec: WindowSpec, folder: Path
) -> list[str]:
    """A ``datasets.DatasetDict`` folder, one split each: ``features`` as ``Array2D`` (time,
    channel), ``label`` as ``ClassLabel`` with the five names; the manifest in its info."""
    import datasets

    features = datasets.Features(
        {
            "run_id": datasets.Value("string"),
            "segment": datasets.Value("int32"),
            "t_start_ns": datasets.Value("int64"),
            "t_end_ns": datasets.Value("int64"),
            "features": datasets.Array2D(shape=(spec.samples, N_CHANNELS), dtype="float32"),
            "label": datasets.ClassLabel(names=list(LABELS)),
        }
    )
    # The splits go to Parquet first (streamed, nested to (time, channel), labels as indices),
    # and datasets reads those into its own Arrow files batch by batch.
    staging = folder / ".staging"
    staging.mkdir()
    plain = pa.schema([f.with_metadata(None) for f in features.arrow_schema])
    writers = {s: pq.ParquetWriter(staging / f"{s}.parquet", plain) for s in SPLIT_NAMES}
    rows_in = dict.fromkeys(SPLIT_NAMES, 0)
    try:
        for batch in batches:
            for split, writer in writers.items():
                rows = batch.filter(pc.equal(batch.column("split"), split))
                if rows.num_rows:
                    writer.write_batch(_hf_rows(rows, spec, plain))
                    rows_in[split] += rows.num_rows
    finally:
        for writer in writers.values():
            writer.close()
    datasets.disable_progress_bars()  # the CLI draws its own; none when piped or --json
    description = describe_table(f"dataset {manifest['name']}", spec, labelled=True)
    splits = {
        split: datasets.Dataset.from_parquet(
            str(staging / f"{split}.parquet"),
            features=features,
            cache_dir=str(staging / "cache"),
        )
        for split in SPLIT_NAMES
        if rows_in[split]  # datasets cannot load an empty split (one run: no test split)
    }
    for split in splits.values():
        split.info.description = description
        split.info.version = datasets.Version(f"{manifest['version']}.0.0")
    datasets.DatasetDict(splits).save_to_disk(str(folder))
    del splits  # they map files in the staging cache
    shutil.rmtree(staging)
    (folder / "contactlab-manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))
    return sorted(p.name for p in folder.iterdir())


def _hf_rows(rows: pa.RecordBatch, spec: WindowSpec, schema: pa.Schema) -> pa.RecordBatch:
    values = rows.column("features").flatten()
    by_time = pa.FixedSizeListArray.from_arrays(values, N_CHANNELS)
    nested = pa.FixedSizeListArray.from_arrays(by_time, spec.samples)
    label = pc.index_in(rows.column("label"), value_set=pa.array(LABELS))
    columns = [rows.column(n) for n in ("run_id", "segment", "t_start_ns", "t_end_ns")]
    return pa.RecordBatch.from_arrays([*columns, nested, label], schema=schema).cast(schema)


def _counted(
    batches: Iterator[pa.RecordBatch], progress: Callable[[int], None] | None
) -> Iterator[pa.RecordBatch]:
    for batch in batches:
        yield batch
        if progress:
            progress(batch.num_rows)
