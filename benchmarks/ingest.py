"""Ingest throughput and memory against rosbags' per-message deserializer, on the same files.

Simulates a 10-minute 1 kHz Panda log (600,000 messages), writes it in each format, and
measures, in this one run:
  * contactlab ingest end to end (``contactlab ingest`` in a subprocess: file → committed
    Delta windows, including the sha256 fingerprint and the run record), with its peak RSS;
  * rosbags' per-message loop: read every message and ``deserialize_ros1/cdr`` it (the
    baseline the bulk decoder replaces);
  * raw record iteration without decoding (the I/O floor of the same reader).
A 2-minute log is ingested too, to show how peak memory grows with log length.

    python benchmarks/ingest.py [--minutes 10] [--workdir /tmp/contactlab-bench]
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

# This file is named like the package it measures; keep its folder off the import path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from ingest.shapes import bundled_typestore  # noqa: E402
from ingest.simulate import simulate_run, write_log  # noqa: E402

VARIANTS = {  # name: (format, writer options, suffix)
    "rosbag1": ("rosbag1", {}, ".bag"),
    "rosbag2-sqlite3": ("rosbag2", {"storage": "sqlite3"}, ""),
    "rosbag2-mcap": ("rosbag2", {"storage": "mcap"}, ""),
    "mcap-cdr-zstd": ("mcap", {"compression": "zstd"}, ".mcap"),
}


def iterate(path: Path, decode: bool) -> int:
    """Messages read (and, with ``decode``, deserialized by rosbags) from ``path``."""
    count = 0
    if path.suffix == ".mcap":
        from mcap.reader import make_reader

        store = bundled_typestore(2)
        with path.open("rb") as f:
            for schema, _channel, message in make_reader(f).iter_messages(log_time_order=False):
                if decode:
                    store.deserialize_cdr(message.data, schema.name)
                count += 1
        return count
    if path.is_dir():
        from rosbags.rosbag2 import Reader

        store, deserialize = bundled_typestore(2), "deserialize_cdr"
    else:
        from rosbags.rosbag1 import Reader

        store, deserialize = bundled_typestore(1), "deserialize_ros1"
    fn = getattr(store, deserialize)
    with Reader(path) as reader:
        for conn, _t, raw in reader.messages():
            if decode:
                fn(raw, conn.msgtype)
            count += 1
    return count


# Runs the CLI and reports its own high-water mark. getrusage would also count the benchmark
# process's pages, which a forked child maps until exec; VmHWM belongs to the exec'd image.
CHILD = """
import sys
from api.cli.main import main
try:
    main()
finally:
    status = open("/proc/self/status").read()
    peak = status.split("VmHWM:")[1].split()[0]
    sys.stderr.write(f"peak_rss_kib={peak}\\n")
"""


def ingest_subprocess(path: Path, data_dir: Path) -> tuple[float, float, dict]:
    """(seconds, peak RSS MiB, run summary) of ``contactlab ingest`` in a fresh process."""
    shutil.rmtree(data_dir, ignore_errors=True)
    cmd = [sys.executable, "-c", CHILD, "ingest", str(path), "--data-dir", str(data_dir), "--json"]
    start = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"ingest failed: {proc.stderr}")
    peak_kib = int(proc.stderr.rsplit("peak_rss_kib=", 1)[1].split()[0])
    return seconds, peak_kib / 1024, json.loads(proc.stdout.splitlines()[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--workdir", type=Path, default=Path("/tmp/contactlab-bench"))
    parser.add_argument("--formats", default=",".join(VARIANTS))
    args = parser.parse_args()
    shutil.rmtree(args.workdir, ignore_errors=True)
    args.workdir.mkdir(parents=True)

    print(f"simulating {args.minutes:g} min at 1 kHz ...", flush=True)
    long_run = simulate_run(args.minutes * 60, seed=1)
    short_run = simulate_run(120.0, seed=1)
    rows = []
    for name in args.formats.split(","):
        fmt, options, suffix = VARIANTS[name]
        path = args.workdir / f"{name}{suffix}"
        write_log(long_run, path, fmt, **options)
        short = args.workdir / f"{name}-2min{suffix}"
        write_log(short_run, short, fmt, **options)
        size = sum(p.stat().st_size for p in ([*path.iterdir()] if path.is_dir() else [path]))

        seconds, rss, summary = ingest_subprocess(path, args.workdir / "data")
        _, rss_short, _ = ingest_subprocess(short, args.workdir / "data")
        n = len(long_run.stamp_ns)
        t0 = time.perf_counter()
        assert iterate(path, decode=False) == n
        raw_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        assert iterate(path, decode=True) == n
        deser_s = time.perf_counter() - t0
        row = {
            "format": name,
            "messages": n,
            "file_mb": size / 2**20,
            "windows": summary["windows"],
            "ingest_msg_s": n / seconds,
            "rosbags_deserialize_msg_s": n / deser_s,
            "raw_iteration_msg_s": n / raw_s,
            "speedup_vs_deserialize": deser_s / seconds,
            "peak_rss_mb": rss,
            "peak_rss_2min_mb": rss_short,
        }
        rows.append(row)
        print(
            json.dumps({k: round(v, 1) if isinstance(v, float) else v for k, v in row.items()}),
            flush=True,
        )
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink()

    print()
    print(
        f"{'format':16s} {'ingest':>10s} {'rosbags':>10s} {'raw iter':>10s} {'speedup':>8s} "
        f"{'peak RSS':>9s} {'(2 min)':>8s}   (messages/s, MiB)"
    )
    for r in rows:
        print(
            f"{r['format']:16s} {r['ingest_msg_s']:10,.0f} {r['rosbags_deserialize_msg_s']:10,.0f} "
            f"{r['raw_iteration_msg_s']:10,.0f} {r['speedup_vs_deserialize']:7.1f}x "
            f"{r['peak_rss_mb']:9.0f} {r['peak_rss_2min_mb']:8.0f}"
        )


if __name__ == "__main__":
    main()
