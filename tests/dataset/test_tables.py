"""The tables describe themselves, read in the ecosystem's own clients, and export cleanly.

Tables are written by the real code (WindowsTable, build_version) into tmp_path; the readers
are polars, deltalake, pandas, DuckDB (over deltalake's pyarrow dataset) and Hugging Face
``datasets``, each as a user would call it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq
import pytest
from deltalake import DeltaTable, write_deltalake

from dataset.build import build_version
from dataset.errors import DatasetError, UnknownDatasetError
from dataset.export import export_version
from dataset.schema import CHANNELS, LABELS, WindowSpec
from dataset.storage import TableStore
from dataset.versions import (
    MANIFEST_KEY,
    BuildRequest,
    get_manifest,
    read_version,
)
from dataset.window_labels import LabelInterval
from dataset.windows import WindowsTable

SPEC = WindowSpec()
N = 30  # windows per run
RUNS = ("run-a", "run-b", "run-c")


def run_windows(run_id: str, seed: int) -> pa.Table:
    """N windows of one run, stride apart, whose features say where they come from."""
    rng = np.random.default_rng(seed)
    step = SPEC.stride * SPEC.period_ns
    starts = np.arange(N, dtype=np.int64) * step + 1_000_000_000
    features = rng.normal(size=(N, SPEC.samples * len(CHANNELS))).astype(np.float32)
    return pa.table(
        {
            "run_id": [run_id] * N,
            "segment": pa.array(np.zeros(N, np.int32)),
            "t_start_ns": pa.array(starts),
            "t_end_ns": pa.array(starts + SPEC.duration_ns),
            "features": pa.array(list(features), pa.list_(pa.float32(), 784)),
        }
    )


def labels_for(run_ids: tuple[str, ...]) -> list[LabelInterval]:
    """Each run: non-contact, then intentional contact on link 5, half and half."""
    mid = 1_000_000_000 + N // 2 * SPEC.stride * SPEC.period_ns
    end = 1_000_000_000 + (N + 2) * SPEC.stride * SPEC.period_ns
    return [
        interval
        for run in run_ids
        for interval in (
            LabelInterval(run, 0, mid, "non_contact"),
            LabelInterval(run, mid, end, "intentional_link5"),
        )
    ]


@pytest.fixture
def store(tmp_path: Path) -> TableStore:
    return TableStore.local(tmp_path / "tables")


def ingest(windows: WindowsTable, runs: tuple[str, ...]) -> None:
    for i, run in enumerate(runs):
        windows.append(run_windows(run, i).to_batches(), run_id=run)


@pytest.fixture
def built(store: TableStore) -> tuple[WindowsTable, dict]:
    """A windows table of three runs and dataset ``panda`` v1 (two runs) and v2 (all three)."""
    windows = WindowsTable(store)
    ingest(windows, RUNS[:2])
    build_version(windows, store, BuildRequest("panda"), labels_for(RUNS[:2]), 1)
    ingest(windows, RUNS[2:])
    manifest, _ = build_version(windows, store, BuildRequest("panda"), labels_for(RUNS), 2)
    return windows, manifest


def test_delta_tables_carry_the_window_spec_channels_units_and_labels(built, store) -> None:
    windows, manifest = built
    table = DeltaTable(windows.uri)
    features = next(f for f in table.schema().fields if f.name == "features")
    assert json.loads(features.metadata["contactlab.channels"]) == list(CHANNELS)
    units = json.loads(features.metadata["contactlab.units"])
    assert units[0] == "N*m" and units[14] == "rad" and units[27] == "rad/s"
    assert json.loads(features.metadata["contactlab.shape"]) == [28, 28]
    assert features.metadata["contactlab.rate_hz"] == "200"
    assert features.metadata["contactlab.schema_version"] == "2"
    about = json.loads(table.metadata().description)
    assert about["window"] == {"rate_hz": 200, "samples": 28, "stride": 14}
    assert about["contactlab_schema_version"] == 2
    # every append says which run and which spec it holds
    commits = [h for h in table.history() if "contactlab.run_id" in h]
    assert sorted(h["contactlab.run_id"] for h in commits) == sorted(RUNS)
    assert json.loads(commits[0]["contactlab.window"])["stride"] == 14

    data = DeltaTable(store.uri("datasets", "panda"))
    label = next(f for f in data.schema().fields if f.name == "label")
    assert json.loads(label.metadata["contactlab.labels"]) == list(LABELS)
    assert json.loads(data.metadata().description)["labels"] == list(LABELS)
    # dataset v2 is the Delta version the manifest names, and its windows version too
    assert manifest["version"] == 2 and manifest["delta_version"] == data.version() == 1
    assert manifest["inputs"]["windows_table_version"] == windows.version() == 2


def test_contactlab_readers_hand_out_fixed_size_features(built, store) -> None:
    windows, _ = built
    run = windows.read_run("run-a")
    assert run.schema.field("features").type == pa.list_(pa.float32(), 784)
    assert run.schema.field("features").metadata[b"contactlab.shape"] == b"[28, 28]"
    data = read_version(store, "panda", 2)
    assert data.schema.field("features").type == pa.list_(pa.float32(), 784)
    expected = run_windows("run-a", 0).column("features").to_pylist()
    assert run.column("features").to_pylist() == expected


def test_polars_deltalake_pandas_duckdb_and_datasets_read_a_version(built, store) -> None:
    import datasets
    import duckdb
    import polars as pl

    path = store.uri("datasets", "panda")
    v1 = read_version(store, "panda", 1)
    assert v1.num_rows == get_manifest(store, "panda", 1)["windows"] > N  # two runs
    order = ["run_id", "t_start_ns"]

    frame = pl.read_delta(path, version=0).sort(order)  # dataset v1 is Delta version 0
    assert frame.height == v1.num_rows
    as_array = frame["features"].cast(pl.Array(pl.Float32, 784))
    assert as_array.to_numpy().shape == (v1.num_rows, 784)
    assert np.array_equal(as_array.to_numpy()[0], v1.column("features")[0].values.to_numpy())
    v2 = get_manifest(store, "panda", 2)
    assert pl.scan_delta(path).select(pl.len()).collect().item() == v2["windows"]

    table = DeltaTable(path, version=0)
    assert table.to_pyarrow_table().num_rows == v1.num_rows
    pandas = table.to_pandas().sort_values(order)
    v1_counts = get_manifest(store, "panda", 1)["counts"]
    assert pandas["label"].value_counts().to_dict() == {k: n for k, n in v1_counts.items() if n}
    assert np.array_equal(pandas["features"].iloc[0], v1.column("features")[0].values.to_numpy())

    db = duckdb.connect()  # as the README tells DuckDB users: no delta extension needed
    db.register("panda", DeltaTable(path).to_pyarrow_dataset())
    counts = db.sql("select label, count(*) from panda group by label").fetchall()
    assert dict(counts) == {k: n for k, n in v2["counts"].items() if n}

    hf = datasets.Dataset.from_parquet(table.file_uris(), cache_dir=str(Path(path).parent))
    assert hf.num_rows == v1.num_rows
    assert sorted(set(hf["run_id"])) == ["run-a", "run-b"]


def test_a_parquet_glob_mixes_versions_and_the_export_does_not(built, store, tmp_path) -> None:
    folder = Path(store.uri("datasets", "panda"))
    mixed = pads.dataset(sorted(folder.glob("*.parquet"))).count_rows()
    v1, v2 = (get_manifest(store, "panda", v)["windows"] for v in (1, 2))
    assert mixed == v1 + v2  # v1's files stay for time travel
    result = export_version(store, "panda", 2, "parquet", tmp_path / "out")
    (file,) = (tmp_path / "out").iterdir()
    assert result["files"] == [str(file)]
    exported = pq.read_table(file)
    assert exported.num_rows == v2
    assert exported.schema.field("features").type == pa.list_(pa.float32(), 784)
    meta = exported.schema.metadata
    assert json.loads(meta[MANIFEST_KEY.encode()])["version"] == 2
    assert json.loads(meta[b"contactlab.channels"]) == list(CHANNELS)
    label = exported.schema.field("label").metadata
    assert json.loads(label[b"contactlab.labels"]) == list(LABELS)
    assert exported.equals(read_version(store, "panda", 2).select(exported.schema.names))


def test_the_hugging_face_export_loads_with_class_labels_and_2d_features(
    built, store, tmp_path
) -> None:
    import datasets

    export_version(store, "panda", 2, "hf", tmp_path / "hf")
    loaded = datasets.load_from_disk(str(tmp_path / "hf"))
    manifest = get_manifest(store, "panda", 2)
    assert {s: loaded[s].num_rows for s in loaded} == manifest["splits"]
    train = loaded["train"]
    assert train.features["label"].names == list(LABELS)
    assert train.features["features"] == datasets.Array2D(shape=(28, 28), dtype="float32")
    window = np.asarray(train.with_format("numpy")[0]["features"])
    source = read_version(store, "panda", 2, split="train")
    first = source.column("features")[0].values.to_numpy().reshape(28, 28)
    assert np.array_equal(window, first)  # row-major (time, channel), as in the table
    assert train.features["label"].int2str(train[0]["label"]) == source.column("label")[0].as_py()
    assert json.loads(train.info.description)["labels"] == list(LABELS)


def test_a_one_run_dataset_exports_its_train_split_alone(store, tmp_path) -> None:
    import datasets

    windows = WindowsTable(store)
    ingest(windows, RUNS[:1])
    build_version(windows, store, BuildRequest("one"), labels_for(RUNS[:1]), 1)
    export_version(store, "one", None, "hf", tmp_path / "hf")
    loaded = datasets.load_from_disk(str(tmp_path / "hf"))
    assert list(loaded) == ["train"]
    assert loaded["train"].num_rows == get_manifest(store, "one")["windows"]


def test_export_refuses_a_used_folder_and_an_unknown_name_and_leaves_nothing(
    built, store, tmp_path
) -> None:
    used = tmp_path / "used"
    used.mkdir()
    (used / "keep.txt").write_text("mine")
    with pytest.raises(DatasetError, match="exists and is not an empty folder"):
        export_version(store, "panda", 2, "parquet", used)
    assert [p.name for p in used.iterdir()] == ["keep.txt"]
    with pytest.raises(UnknownDatasetError, match=r"no dataset pandas; did you mean 'panda'\?"):
        export_version(store, "pandas", 1, "parquet", tmp_path / "new")
    assert not (tmp_path / "new").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def old_schema() -> pa.Schema:
    """The windows table as written before schema version 2: no field metadata."""
    fields = [
        pa.field("run_id", pa.string(), nullable=False),
        pa.field("segment", pa.int32(), nullable=False),
        pa.field("t_start_ns", pa.int64(), nullable=False),
        pa.field("t_end_ns", pa.int64(), nullable=False),
        pa.field("features", pa.list_(pa.float32()), nullable=False),
    ]
    return pa.schema(fields)


def test_tables_written_before_schema_2_still_read_append_build_and_export(store, tmp_path) -> None:
    """A data dir of the previous release: its windows table and a dataset version."""
    windows = WindowsTable(store)
    old = run_windows("run-a", 0).cast(old_schema())
    write_deltalake(
        windows.uri, old, description=json.dumps({"window": json.loads(SPEC.to_json())})
    )
    labelled = old.append_column("label", pa.array(["non_contact"] * N)).append_column(
        "split", pa.array(["train"] * N)
    )
    v1 = {"name": "old", "version": 1, "window": json.loads(SPEC.to_json()), "windows": N}
    v1 |= {"inputs": {}, "counts": {}, "splits": {"train": N, "test": 0}}
    from deltalake import CommitProperties

    write_deltalake(
        store.uri("datasets", "old"),
        labelled,
        commit_properties=CommitProperties(custom_metadata={MANIFEST_KEY: json.dumps(v1)}),
    )

    run = windows.read_run("run-a")
    assert run.schema.field("features").type == pa.list_(pa.float32(), 784)
    assert read_version(store, "old", 1).column("label").to_pylist() == ["non_contact"] * N
    ingest(windows, RUNS[1:2])  # a new append to the old table
    assert windows.read_run("run-b").num_rows == N
    manifest, created = build_version(windows, store, BuildRequest("old"), labels_for(RUNS[:2]), 1)
    assert created and manifest["version"] == 2 and manifest["delta_version"] == 1
    assert read_version(store, "old", 2).num_rows == manifest["windows"] > N
    export_version(store, "old", 1, "parquet", tmp_path / "old-v1")
    assert pq.read_table(tmp_path / "old-v1" / "old-v1.parquet").num_rows == N
