"""Table writers on S3 with no shared folder: conditional commits, concurrent first starts,
failed writes' files left for ``contactlab tables vacuum``. Against moto's S3 server."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import pyarrow as pa
import pyarrow.parquet as pq
import pytest
import sqlalchemy as sa

from api.services.settings import Settings
from dataset.commits import atomic_write
from dataset.errors import StorageError
from dataset.schema import WindowSpec, window_schema
from dataset.storage import s3_options_from_env
from ingest.simulate import simulate_run, write_log
from tests.api.storage.test_s3 import BUCKET, s3_server  # noqa: F401  (the moto server fixture)

PREFIX = f"s3://{BUCKET}/shared"


def test_no_unsafe_rename_and_no_lock_on_s3():
    options = s3_options_from_env({"AWS_ENDPOINT_URL": "http://127.0.0.1:1"})
    assert "AWS_S3_ALLOW_UNSAFE_RENAME" not in options
    store = Settings(data_dir=Path("d"), storage_url=PREFIX).table_store()
    assert store.lock_path("windows") is None


@pytest.fixture
def fresh_database(postgres_url):
    """A PostgreSQL database of its own: first starts race on an empty schema."""
    name = f"cl_s3_{uuid.uuid4().hex[:10]}"
    admin = sa.create_engine(postgres_url, isolation_level="AUTOCOMMIT")
    with admin.connect() as conn:
        conn.execute(sa.text(f"CREATE DATABASE {name}"))
    yield sa.make_url(postgres_url).set(database=name).render_as_string(hide_password=False)
    with admin.connect() as conn:
        conn.execute(sa.text(f"DROP DATABASE IF EXISTS {name} WITH (FORCE)"))
    admin.dispose()


def contactlab(data_dir: Path, database_url: str, *args: str) -> subprocess.Popen:
    env = dict(os.environ, CONTACTLAB_DATABASE_URL=database_url, CONTACTLAB_STORAGE_URL=PREFIX)
    return subprocess.Popen(
        [sys.executable, "-m", "api", *args, "--data-dir", str(data_dir), "--json"],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )


def finished(proc: subprocess.Popen) -> list[dict]:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err.decode()[-3000:]
    return [json.loads(line) for line in out.decode().splitlines()]


def test_three_data_dirs_sharing_only_postgres_and_s3(s3_server, fresh_database, tmp_path):  # noqa: F811
    logs = []
    for seed in range(6):
        path = tmp_path / f"run{seed}.bag"
        write_log(simulate_run(6.0, seed=seed), path, "rosbag1")
        logs.append(path)
    dirs = [tmp_path / f"machine{i}" for i in range(4)]
    # First start on a fresh database and bucket, all three at once, then more appends at once.
    first = [contactlab(dirs[i], fresh_database, "ingest", str(logs[i])) for i in range(3)]
    ingested = [row for proc in first for row in finished(proc)]
    again = [contactlab(dirs[i], fresh_database, "ingest", str(logs[i + 3])) for i in range(3)]
    ingested += [row for proc in again for row in finished(proc)]
    assert len({row["run_id"] for row in ingested}) == 6

    # A fourth machine, sharing only the database and the bucket, reads every run's windows.
    runs = finished(contactlab(dirs[3], fresh_database, "runs"))
    assert sorted(r["run_id"] for r in runs) == sorted(r["run_id"] for r in ingested)
    expected = {row["run_id"]: row["windows"] for row in ingested}
    for run in runs:
        out = tmp_path / f"{run['run_id']}.parquet"
        (row,) = finished(
            contactlab(dirs[3], fresh_database, "windows", run["run_id"], "--out", str(out))
        )
        assert row["windows"] == pq.read_metadata(out).num_rows == expected[run["run_id"]] > 0
    for machine in dirs:  # nothing of the tables (and no lock file) on any machine
        assert not any((machine / "tables").rglob("*")), list((machine / "tables").rglob("*"))
    # One commit per run, none lost; the rest create the table. (delta-rs may record a create
    # twice when creators race, both with the same schema: readers see one table either way.)
    operations = []
    listing = s3_server.list_objects_v2(Bucket=BUCKET, Prefix="shared/tables/windows/_delta_log/")
    for key in sorted(o["Key"] for o in listing["Contents"] if o["Key"].endswith(".json")):
        body = s3_server.get_object(Bucket=BUCKET, Key=key)["Body"].read().decode()
        (info,) = [json.loads(x)["commitInfo"] for x in body.splitlines() if "commitInfo" in x]
        operations.append(info["operation"])
    assert operations.count("WRITE") == 6
    assert set(operations) == {"CREATE TABLE", "WRITE"}


def window_batches(n: int, fail_after: int | None = None):
    spec = WindowSpec()
    schema = window_schema(spec, fixed_size=False)
    for i in range(n):
        if fail_after is not None and i == fail_after:
            raise RuntimeError("the log ended early")
        yield pa.record_batch(
            {
                "run_id": pa.array(["r"] * 4),
                "segment": pa.array([0] * 4, pa.int32()),
                "t_start_ns": pa.array([i * 10 + k for k in range(4)], pa.int64()),
                "t_end_ns": pa.array([i * 10 + k + 1 for k in range(4)], pa.int64()),
                "features": pa.array([[0.0] * 784] * 4, pa.list_(pa.float32())),
            }
        ).cast(schema)


def gated(run_id: str, n: int, barrier: threading.Barrier) -> Iterator[pa.RecordBatch]:
    """``n`` batches of ``run_id``'s windows, the last held until every writer has begun: each
    has read the table's version by then, so all of them commit on the same one."""
    for i, batch in enumerate(window_batches(n)):
        if i == n - 1:
            barrier.wait(timeout=120)
        ids = pa.array([run_id] * batch.num_rows)
        yield pa.RecordBatch.from_arrays([ids, *batch.columns[1:]], schema=batch.schema)


def at_once(*writes: Callable[[], int]) -> list[int | Exception]:
    """Run the writes in threads of their own; what each returned, or raised."""
    outcomes: list[int | Exception] = [RuntimeError("did not finish")] * len(writes)

    def run(i: int) -> None:
        try:
            outcomes[i] = writes[i]()
        except Exception as err:
            outcomes[i] = err

    threads = [threading.Thread(target=run, args=(i,)) for i in range(len(writes))]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join(timeout=300)
    return outcomes


def test_appends_racing_for_one_s3_version_are_both_kept(s3_server, tmp_path):  # noqa: F811
    """Two writers append on the same version with no lock: one commits it, the other's
    conditional put is refused and it commits the next. Neither append is lost."""
    store = Settings(data_dir=tmp_path / "data", storage_url=PREFIX).table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    assert atomic_write(store, ("windows",), window_batches(1), schema, mode="append") == 1
    barrier = threading.Barrier(2)
    outcomes = at_once(
        *(
            lambda run=run: atomic_write(
                store,
                ("windows",),
                gated(run, 3, barrier),
                schema,
                mode="append",
                metadata={"contactlab.run_id": run},
            )
            for run in ("a", "b")
        )
    )
    assert all(isinstance(o, int) for o in outcomes), outcomes
    table = store.table("windows")
    assert table.version() == 3  # a commit each, on top of version 1
    commits = {c["version"]: c.get("contactlab.run_id") for c in table.history()}
    assert {commits[2], commits[3]} == {"a", "b"}
    runs = table.to_pyarrow_dataset().to_table(columns=["run_id"])["run_id"].to_pylist()
    assert {run: runs.count(run) for run in set(runs)} == {"r": 4, "a": 12, "b": 12}


def test_numbered_commits_racing_for_one_s3_version_keep_one_and_refuse_the_other(
    s3_server,  # noqa: F811
    tmp_path,
):
    """Two builds of dataset version 2 (Delta version 1) at once: one lands, the other is
    refused with the reason, not committed as version 3 under a manifest saying 2."""
    store = Settings(data_dir=tmp_path / "data", storage_url=PREFIX).table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    parts = ("datasets", "race")
    first = atomic_write(store, parts, window_batches(1), schema, mode="overwrite", as_version=0)
    assert first == 0
    barrier = threading.Barrier(2)
    outcomes = at_once(
        *(
            lambda run=run: atomic_write(
                store, parts, gated(run, 2, barrier), schema, mode="overwrite", as_version=1
            )
            for run in ("a", "b")
        )
    )
    (refused,) = [o for o in outcomes if isinstance(o, Exception)]
    assert [o for o in outcomes if not isinstance(o, Exception)] == [1]
    assert isinstance(refused, StorageError), refused
    assert str(refused) == (
        "another writer committed to datasets/race first (version 1 is taken): build again"
    )
    winner = "ab"[outcomes.index(1)]
    table = store.table(*parts)
    assert table.version() == 1
    runs = table.to_pyarrow_dataset().to_table(columns=["run_id"])["run_id"].to_pylist()
    assert runs == [winner] * 8


def test_a_failed_s3_append_commits_nothing_and_vacuum_removes_only_unnamed_files(
    s3_server,  # noqa: F811
    tmp_path,
):
    settings = Settings(data_dir=tmp_path / "data", storage_url=PREFIX)
    store = settings.table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    for _ in range(2):
        atomic_write(store, ("windows",), window_batches(2), schema, mode="append")
    with pytest.raises(RuntimeError, match="the log ended early"):
        atomic_write(store, ("windows",), window_batches(3, fail_after=1), schema, mode="append")
    table = store.table("windows")
    assert table.version() == 2 and table.to_pyarrow_dataset().count_rows() == 16
    # What a writer killed mid-write leaves: a data file that no commit names.
    leftover = "part-00000-killed-writer-c000.snappy.parquet"
    s3_server.put_object(Bucket=BUCKET, Key=f"shared/tables/windows/{leftover}", Body=b"PAR1")

    def vacuum(*flags: str) -> dict:
        command = [sys.executable, "-m", "api", "tables", "vacuum", *flags, "--json"]
        proc = subprocess.run(
            [*command, "--data-dir", str(settings.data_dir)],
            env=dict(os.environ, CONTACTLAB_STORAGE_URL=PREFIX),
            capture_output=True,
            check=True,
        )
        (row,) = [json.loads(line) for line in proc.stdout.decode().splitlines()]
        return row

    assert vacuum("--dry-run", "--retention-hours", "1")["files"] == []  # too new yet
    dry = vacuum("--dry-run", "--retention-hours", "0")
    assert leftover in dry["files"] and dry["deleted"] is False
    assert vacuum("--retention-hours", "0")["files"] == dry["files"]
    assert vacuum("--dry-run", "--retention-hours", "0")["files"] == []
    for version in range(3):  # every version still reads whole
        table = store.table("windows", version=version)
        assert table.to_pyarrow_dataset().count_rows() == 8 * version


def test_vacuum_keeps_old_versions_of_a_local_table(tmp_path):
    settings = Settings(data_dir=tmp_path / "data")
    settings.layout.ensure()
    store = settings.table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    for mode in ("append", "overwrite"):  # version 1 removes version 0's file
        atomic_write(store, ("windows",), window_batches(1), schema, mode=mode)
    orphan = settings.layout.windows_table / "part-00000-orphan-c000.snappy.parquet"
    orphan.write_bytes(b"PAR1")
    hour_ago = time.time() - 7200
    os.utime(orphan, (hour_ago, hour_ago))
    from dataset.vacuum import vacuum

    done = vacuum(store, ("windows",), 1.0, dry_run=False)
    assert done.files == [orphan.name] and not orphan.exists()
    assert store.table("windows", version=0).to_pyarrow_dataset().count_rows() == 4
    assert store.table("windows").to_pyarrow_dataset().count_rows() == 4


@pytest.mark.parametrize("where", ["local", "s3"])
def test_a_numbered_commit_fails_when_another_writer_took_its_version(where, tmp_path, request):
    """Dataset version N is Delta version N - 1: a build whose number another build took
    fails, saying so, instead of landing as the next Delta version under a wrong number."""
    storage = None
    if where == "s3":
        request.getfixturevalue("s3_server")
        storage = f"{PREFIX}-{uuid.uuid4().hex[:6]}"
    settings = Settings(data_dir=tmp_path / "data", storage_url=storage)
    settings.layout.ensure()
    store = settings.table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    parts = ("datasets", "race")
    assert (
        atomic_write(store, parts, window_batches(1), schema, mode="overwrite", as_version=0) == 0
    )
    with pytest.raises(StorageError, match=r"datasets/race first \(version 0 is taken\)"):
        atomic_write(store, parts, window_batches(2), schema, mode="overwrite", as_version=0)
    assert store.table(*parts).version() == 0
    assert (
        atomic_write(store, parts, window_batches(2), schema, mode="overwrite", as_version=1) == 1
    )


def test_vacuum_keeps_live_files_named_only_by_a_checkpoint(tmp_path):
    """Once a checkpoint holds the early commits and their JSON files are cleaned up, a live
    data file is named by no JSON commit: vacuum must still keep it."""
    settings = Settings(data_dir=tmp_path / "data")
    settings.layout.ensure()
    store = settings.table_store()
    schema = window_schema(WindowSpec(), fixed_size=False)
    for _ in range(2):
        atomic_write(store, ("windows",), window_batches(1), schema, mode="append")
    store.table("windows").create_checkpoint()
    log = settings.layout.windows_table / "_delta_log"
    (log / f"{0:020d}.json").unlink()  # what log-retention cleanup does after a checkpoint
    hour_ago = time.time() - 7200
    for part in settings.layout.windows_table.glob("*.parquet"):
        os.utime(part, (hour_ago, hour_ago))
    from dataset.vacuum import vacuum

    assert vacuum(store, ("windows",), 1.0, dry_run=False).files == []
    assert store.table("windows").to_pyarrow_dataset().count_rows() == 8
