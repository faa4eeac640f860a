"""``python benchmarks/train.py --ray``: one small grid of the protocol in this process and
as Ray tasks on a loopback head (``--num-cpus`` workers), in the same run, and the scaling that
follows for N such nodes.

Both runs fit the same cells at the same thread count (``--threads``, default 1: a Ray task
holds one CPU), so their tables are the same; the benchmark checks it. The projection for N
nodes schedules the cells' in-process times (longest first) on N × CPUs workers and adds what
the Ray run cost beyond its own schedule (connecting, starting workers, each worker loading the
datasets once): a model of the wall time, not a measurement of a cluster.
"""

from __future__ import annotations

import heapq
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from api.services.settings import Settings
from api.services.training import run_protocol
from api.services.workspace import Workspace
from trainer.protocol import ModelResult, ProtocolSpec

TIMINGS = ("train_seconds_mean", "score_seconds_mean")


def start_head(temp: Path, cpus: int) -> tuple[subprocess.Popen[bytes], str]:
    """A loopback-only, token-authenticated Ray head in its own process group (stopped by
    that group's id, never ``ray stop``, which would stop every Ray on the machine)."""
    token = temp / "token"
    token.write_text(secrets.token_hex(32))
    os.environ.update(
        RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
        RAY_USAGE_STATS_ENABLED="0",
        RAY_AUTH_TOKEN_PATH=str(token),
    )
    with socket.socket() as probe:  # a free port on loopback
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    ray = str(Path(sys.executable).with_name("ray"))
    head = subprocess.Popen(
        [ray, "start", "--head", "--block", f"--port={port}", f"--num-cpus={cpus}",
         "--include-dashboard=false", f"--temp-dir={temp / 'ray'}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    return head, f"127.0.0.1:{port}"


def stop_head(head: subprocess.Popen[bytes]) -> None:
    import ray

    ray.shutdown()
    os.killpg(head.pid, signal.SIGTERM)
    head.wait(timeout=60)


def makespan(seconds: list[float], workers: int) -> float:
    """Wall time of the cells on ``workers`` workers, longest first to the least loaded."""
    loads = [0.0] * workers
    for s in sorted(seconds, reverse=True):
        heapq.heapreplace(loads, loads[0] + s)
    return max(loads)


def timed_protocol(
    settings: Settings, recipes: list[tuple[str, str]], spec: ProtocolSpec
) -> tuple[float, dict[str, Any], list[float]]:
    """(wall seconds, summary, each cell's fit + score seconds) of ``sweep --folds``."""
    cells: list[float] = []

    def timed(result: ModelResult) -> None:
        cells.append(result.train_seconds + result.score_seconds)

    ws = Workspace(settings)
    try:
        started = time.perf_counter()
        summary = run_protocol(ws, "source", None, recipes, spec, ("target", None), timed)
        return time.perf_counter() - started, summary, cells
    finally:
        ws.close()


def report(data_dir: Path, temp: Path, recipes: list[tuple[str, str]], spec: ProtocolSpec,
           cpus: int) -> None:  # fmt: skip
    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    print(f"grid: {recipes}, {spec}; load average {load}", flush=True)
    in_process, here, alone = timed_protocol(Settings(data_dir=data_dir), recipes, spec)
    print(f"in process: {in_process:.1f} s", flush=True)
    head, address = start_head(temp, cpus)
    try:
        settings = Settings(data_dir=data_dir, ray_address=address)
        on_ray, there, cells = timed_protocol(settings, recipes, spec)
    finally:
        stop_head(head)

    def strip(rows: list[dict]) -> list[dict]:
        return [{k: v for k, v in r.items() if k not in TIMINGS} for r in rows]

    same = strip(here["table"]) == strip(there["table"])
    print(f"\n{len(cells)} cells; tables identical: {same}")
    print(f"in process: {in_process:7.1f} s")
    print(f"Ray, one loopback node of {cpus} CPUs: {on_ray:7.1f} s "
          f"(in process ÷ Ray {in_process / on_ray:.2f}×)")  # fmt: skip
    overhead = max(0.0, on_ray - makespan(cells, cpus))
    print(f"cells on Ray: sum {sum(cells):.1f} s, longest {max(cells):.1f} s; in process: sum "
          f"{sum(alone):.1f} s, longest {max(alone):.1f} s; Ray's cost beyond its schedule "
          f"{overhead:.1f} s\n")  # fmt: skip
    # A node of a cluster fits its cells at the speed of one cell alone (the in-process times).
    print(f"{'nodes':>5s} {'workers':>8s} {'projected wall s':>17s} {'÷ in process':>13s}")
    for nodes in (1, 2, 4, 8, 16):
        wall = overhead + makespan(alone, nodes * cpus)
        print(f"{nodes:5d} {nodes * cpus:8d} {wall:17.1f} {in_process / wall:12.2f}×")
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
