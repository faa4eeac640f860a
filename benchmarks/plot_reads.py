"""A plot's read of the signal pyramid: ``SignalPyramid.read`` against the dataset scanner.

Every ``GET /runs/{id}/signals`` (the run view's plot, a third of the load benchmark's mix)
reads one level's range of a run's pyramid. This builds pyramids of simulated-noise runs of
three lengths and times, in this one process, CPU ms per read of
  * a 10 s view at full resolution (level 0, what a labeller zoomed in asks for), and
  * the whole run at the level ``/signals`` reads for 2,000 points (the first open),
by this tree's ``SignalPyramid.read`` (the row groups that the footer's statistics allow,
read as Parquet files) and by the baseline: deltalake's ``to_pyarrow_dataset()`` filtered
by pyarrow's scanner, as before. Both must return the same rows.

    python benchmarks/plot_reads.py [--minutes 2,10,60] [--reads 50]
"""

from __future__ import annotations

import argparse
import random
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from dataset.pyramid import BUCKET_GROWTH, PyramidBuilder, SignalPyramid  # noqa: E402
from dataset.schema import CHANNELS, N_CHANNELS, WindowSpec  # noqa: E402
from dataset.signals import choose_level  # noqa: E402
from dataset.storage import TableStore  # noqa: E402

SPEC = WindowSpec()
T0 = 1_700_000_000_000_000_000


def build(store: TableStore, run_id: str, minutes: float) -> int:
    n = int(minutes * 60 * 1e9 / SPEC.period_ns)
    builder = PyramidBuilder(store.lock_dir, SPEC)
    rng = np.random.default_rng(0)
    try:
        for lo in range(0, n, 100_000):
            m = min(100_000, n - lo)
            t = T0 + (lo + np.arange(m, dtype=np.int64)) * SPEC.period_ns
            builder.add_samples(t, rng.normal(size=(m, N_CHANNELS)).astype(np.float32))
        SignalPyramid(store, SPEC).write(run_id, builder.batches(run_id))
    finally:
        builder.close()
    return n


def scanner_read(store: TableStore, run_id: str, level: int, start: int, end: int) -> pa.Table:
    """The read as it was: the table's dataset, filtered by pyarrow's scanner."""
    pad = (BUCKET_GROWTH**level - 1) * SPEC.period_ns if level else 0
    where = (pc.field("level") == level) & (pc.field("t_ns") >= start - pad)
    where = where & (pc.field("t_ns") < end + pad)
    data = store.table("signals", run_id).to_pyarrow_dataset()
    return data.to_table(filter=where, columns=["t_ns", *CHANNELS]).sort_by("t_ns")


def cpu_ms(read: Callable[[int, int], pa.Table], ranges: list[tuple[int, int]]) -> float:
    read(*ranges[0])
    began = time.process_time()
    for start, end in ranges:
        read(start, end)
    return 1000 * (time.process_time() - began) / len(ranges)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", default="2,10,60", help="run lengths, comma-separated")
    parser.add_argument("--reads", type=int, default=50, help="reads timed per figure")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="contactlab-plot-reads-"))
    try:
        store = TableStore.local(tmp / "tables")
        pyramid = SignalPyramid(store, SPEC)
        print("| run | view | read (this tree) | dataset scanner (baseline) | ratio |")
        print("| --- | --- | ---: | ---: | ---: |")
        for minutes in (float(m) for m in args.minutes.split(",")):
            run_id = f"run-{minutes:g}min"
            n = build(store, run_id, minutes)
            end_ns = T0 + n * SPEC.period_ns
            rng = random.Random(1)
            ten_s = 10 * 10**9
            starts = [rng.randrange(T0, end_ns - ten_s) for _ in range(args.reads)]
            overview = choose_level(n, 2000)  # what /signals reads for the whole run
            views = {
                "10 s, level 0": (0, [(s, s + ten_s) for s in starts]),
                f"whole run, level {overview}": (overview, [(T0, end_ns)] * args.reads),
            }
            for view, (level, ranges) in views.items():
                mine = pyramid.read(run_id, level, *ranges[0])
                assert mine.equals(scanner_read(store, run_id, level, *ranges[0])), view
                new = cpu_ms(partial(pyramid.read, run_id, level), ranges)
                old = cpu_ms(partial(scanner_read, store, run_id, level), ranges)
                print(
                    f"| {minutes:g} min ({n:,} samples) | {view} ({mine.num_rows:,} rows) "
                    f"| {new:.1f} ms | {old:.1f} ms | {old / new:.1f}× |",
                    flush=True,
                )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
