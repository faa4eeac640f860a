"""Simulating and writing a 1 kHz Panda log: wall time and peak memory against duration.

Each measurement runs in a fresh process (peak RSS from ``wait4``), in this one run:
  * streaming: ``contactlab simulate`` (plan, then generate and write chunk by chunk);
  * in-memory baseline, at the short durations only: the whole run generated first
    (``Simulation.collect``), then every message handed to rosbags' writer one by one, which
    is how the simulator wrote logs before (the issue measured 2 min 17 s and 5.1 GB for 30 min);
  * with ``--old-tree DIR`` (a checkout of the previous implementation), that implementation's
    own ``contactlab simulate`` at the baseline durations.

    python benchmarks/simulate.py [--minutes 1,5,30] [--baseline-minutes 1,5] [--old-tree DIR]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = "from api.cli import main; main()"
BASELINE = """
import sys
from pathlib import Path
from rosbags.rosbag1 import Writer
from ingest.shapes import bundled_typestore
from ingest.simulate import plan_run
from ingest.simulate.messages import FRANKA_STATE, serialized_messages

run = plan_run(float(sys.argv[1]), seed=1).collect()
with Writer(Path(sys.argv[2])) as writer:
    conn = writer.add_connection(
        FRANKA_STATE.topic, FRANKA_STATE.msgtype, typestore=bundled_typestore(1)
    )
    for log_ns, raw in serialized_messages(FRANKA_STATE, run, "ros1"):
        writer.write(conn, log_ns, raw)
"""


def measure(argv: list[str], tree: str | None = None) -> tuple[float, float]:
    """(wall seconds, peak RSS MB) of one child process (importing from ``tree`` if given)."""
    env = os.environ | ({"PYTHONPATH": tree} if tree else {})
    start = time.perf_counter()
    # In its own folder too: ``python -c`` puts the working directory first on the path.
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, env=env, cwd=tree)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - start
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"failed: {' '.join(argv)}")
    return wall, usage.ru_maxrss / 1024  # KiB on Linux


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", default="1,5,30")
    parser.add_argument("--baseline-minutes", default="1,5")
    parser.add_argument("--format", default="rosbag1", choices=["rosbag1", "rosbag2", "mcap"])
    parser.add_argument("--old-tree", default=None, help="Checkout of the previous simulator.")
    args = parser.parse_args()
    minutes = [float(m) for m in args.minutes.split(",")]
    baseline = {float(m) for m in args.baseline_minutes.split(",") if m}
    work = Path(tempfile.mkdtemp(prefix="contactlab-sim-bench-"))
    suffix = {"rosbag1": ".bag", "rosbag2": "", "mcap": ".mcap"}[args.format]
    print(f"{'minutes':>8} {'method':>10} {'wall s':>8} {'peak RSS MB':>12} {'MB on disk':>11}")
    try:
        for m in minutes:
            cli = [sys.executable, "-c", CLI, "simulate"]
            rows: list[tuple[str, list[str], str | None]] = [("streaming", cli, None)]
            if m in baseline and args.format == "rosbag1":
                rows.append(("in-memory", [sys.executable, "-c", BASELINE], None))
            if m in baseline and args.old_tree:
                rows.append(("previous", cli, str(Path(args.old_tree).resolve())))
            for name, cmd, tree in rows:
                out = work / f"{name}-{m:g}{suffix}"
                if name != "in-memory":
                    cmd = [*cmd, str(out), "--format", args.format, "--duration", str(60 * m)]
                    cmd += ["--seed", "1", "--data-dir", str(work / "data")]
                else:
                    cmd = [*cmd, str(60 * m), str(out)]
                wall, rss = measure(cmd, tree)
                size = sum(p.stat().st_size for p in [out, *out.rglob("*")] if p.is_file())
                print(f"{m:8g} {name:>10} {wall:8.1f} {rss:12.0f} {size / 1e6:11.0f}", flush=True)
                shutil.rmtree(out, ignore_errors=True) if out.is_dir() else out.unlink()
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
