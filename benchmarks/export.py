"""Peak memory and time of ``contactlab dataset export`` at three dataset sizes.

Each size is a dataset version of random windows (written once, like a build would); each
export runs as a fresh ``contactlab`` process measured by /usr/bin/time, beside the baseline
measured in the same run: a process that reads the whole version into memory with
``read_version`` (what an export holding the version at once would need before writing).

    python benchmarks/export.py [--sizes 5000,20000,80000]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

# This folder's api.py would shadow the api package.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402

from api.services.settings import Settings  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.commits import atomic_write  # noqa: E402
from dataset.schema import LABELS, WindowSpec  # noqa: E402
from dataset.storage import TableStore  # noqa: E402
from dataset.versions import MANIFEST_KEY, dataset_schema  # noqa: E402

# The baseline: the whole version in memory at once.
READ_ALL = """
import sys
from pathlib import Path
from dataset.storage import TableStore
from dataset.versions import read_version
print(read_version(TableStore.local(Path(sys.argv[1])), sys.argv[2], 1).num_rows)
"""

BATCH = 4096
RUN_WINDOWS = 1000  # windows per synthetic run


def peak_rss_mb(command: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """benchmarks/train.py's measure (a child's peak RSS by /usr/bin/time), not a copy."""
    spec = importlib.util.spec_from_file_location(
        "bench_train", Path(__file__).with_name("train.py")
    )
    assert spec and spec.loader
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    result: tuple[float, float, int] = module.peak_rss_mb(command, env)
    return result


def synthetic_version(tables: TableStore, name: str, windows: int) -> None:
    """Version 1 of ``name``: ``windows`` random windows, runs of 1,000, a fifth as test."""
    spec = WindowSpec()
    schema = dataset_schema(spec, fixed_size=False)
    rng = np.random.default_rng(windows)
    runs = -(-windows // RUN_WINDOWS)

    def batches():
        for start in range(0, windows, BATCH):
            n = min(BATCH, windows - start)
            index = np.arange(start, start + n)
            run = index // RUN_WINDOWS
            features = rng.normal(size=(n, 784)).astype(np.float32)
            yield pa.record_batch(
                {
                    "run_id": pa.array([f"run{r:04d}" for r in run]),
                    "segment": pa.array(np.zeros(n, np.int32)),
                    "t_start_ns": pa.array(index * spec.stride * spec.period_ns),
                    "t_end_ns": pa.array(index * spec.stride * spec.period_ns + spec.duration_ns),
                    "features": pa.array(list(features), pa.list_(pa.float32())),
                    "label": pa.array([LABELS[i % 5] for i in index]),
                    "split": pa.array(
                        ["test" if r >= runs - max(1, runs // 5) else "train" for r in run]
                    ),
                },
                schema=schema,
            )

    manifest = {
        "name": name,
        "version": 1,
        "window": json.loads(spec.to_json()),
        "windows": windows,
        "inputs": {},
    }
    atomic_write(
        tables,
        ("datasets", name),
        batches(),
        schema,
        mode="overwrite",
        metadata={MANIFEST_KEY: json.dumps(manifest)},
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="5000,20000,80000")
    sizes = [int(n) for n in parser.parse_args().sizes.split(",")]
    root = Path(tempfile.mkdtemp(prefix="contactlab-export-bench-"))
    data = root / "data"
    Workspace(Settings(data_dir=data)).close()  # a data dir with its database, as after ingest
    tables = TableStore.local(data / "tables")
    env = os.environ | {"OMP_NUM_THREADS": "1"}
    contactlab = str(Path(sys.executable).with_name("contactlab"))
    print(
        f"{'windows':>8s} {'parquet MB / s':>16s} {'hf MB / s':>16s} {'read_version MB / s':>20s}"
    )
    try:
        for n in sizes:
            synthetic_version(tables, f"mem-{n}", n)
            figures = []
            for fmt in ("parquet", "hf"):
                command = [
                    contactlab, "dataset", "export", f"mem-{n}@1", "--format", fmt,
                    "--out", str(root / f"{fmt}-{n}"), "--data-dir", str(data), "--json",
                ]  # fmt: skip
                figures.append(peak_rss_mb(command, env))
            figures.append(
                peak_rss_mb([sys.executable, "-c", READ_ALL, str(data / "tables"), f"mem-{n}"], env)
            )
            cells = [
                f"{rss:7.0f} / {s:5.1f}" + ("" if status == 0 else f" (exit {status})")
                for rss, s, status in figures
            ]
            print(f"{n:8d} {cells[0]:>16s} {cells[1]:>16s} {cells[2]:>20s}", flush=True)
            for fmt in ("parquet", "hf"):
                shutil.rmtree(root / f"{fmt}-{n}", ignore_errors=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
