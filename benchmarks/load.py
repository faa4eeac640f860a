"""Service under load: 10 to 200 concurrent clients mixing signals, Arrow windows and label POSTs.

Starts ``contactlab serve`` (uvicorn, in a subprocess) on 127.0.0.1, on SQLite and, when
``--postgres URL`` is given, PostgreSQL, and for each client count runs for ``--duration``
seconds a mix of the three requests the labelling UI and the trainer make:
  * ``GET /runs/{id}/signals`` over a random 10 s stretch (the plot);
  * ``GET /datasets/bench/versions/1/windows?format=arrow`` 500 windows at a random offset;
  * ``POST /runs/{id}/labels`` of a new, disjoint interval.
It records throughput, p50/p99 per request kind (and of a label POST, the app's own figures
from its ``Server-Timing`` header: its time in the app, and of that its wait for a write turn,
its work in the turn and its token check; what the client waited beyond the app's time was
the network, the server's accept queue and this process's own queue for the CPU), timeouts
(a request unanswered after ``--timeout`` seconds: a hang), 5xx other than 503, deliberate
503s (a client honours Retry-After, up to 1 s), and reads back every acknowledged label: lost
writes must be 0.
After the last level the server must stop on SIGTERM.

``--workers N`` serves with ``contactlab serve --workers N`` (``--workers 1,2``: one server
of each). ``--baseline DIR`` also serves
the same data from the source tree DIR (another checkout, e.g. ``git worktree add /tmp/base
main``): both servers run at once and are measured in turn at each client count (the order
swapped from one count to the next), so both see the same machine load; its rows are marked
"(baseline)". "Server CPU ms / request" is the CPU time of the server's processes over the
requests it answered: on a machine shared with other work it moves much less than latency.
The retrain policy is off (``CONTACTLAB_RETRAIN_ENABLED=false``): a training run started by the
set-up's labels would otherwise land on one of the servers mid-measurement.

    python benchmarks/load.py [--duration 60] [--clients 10,20,50,200] [--postgres URL]
        [--workers N[,M...]] [--baseline DIR] [--warmup S]
"""

from __future__ import annotations

import argparse
import importlib.util
import itertools
import os
import random
import shutil
import signal
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

HERE = Path(__file__).resolve().parent
# benchmarks/api.py is named like the package it measures: load it under another name.
_spec = importlib.util.spec_from_file_location("api_benchmark", HERE / "api.py")
assert _spec and _spec.loader
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)

KINDS = ("signals", "windows", "label")
IN_APP = ("app", "turn", "work", "auth")  # the names api/http/server_timing.py gives
SLOT_NS = 200_000  # each label POST gets its own 100 µs interval, 200 µs apart


@dataclass
class Level:
    clients: int
    latencies: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in KINDS})
    # a label POST's Server-Timing figures (app, turn, work, auth), seconds
    label_in_app: dict[str, list[float]] = field(default_factory=lambda: {k: [] for k in IN_APP})
    timeouts: int = 0
    errors_5xx: int = 0
    refused_503: int = 0
    other: dict[int, int] = field(default_factory=dict)
    acknowledged: dict[str, str] = field(default_factory=dict)  # label_id -> run_id
    wall_s: float = 0.0
    lost: int = 0
    health_ok: bool = False
    load_1min: float = 0.0  # the machine's load average as the level ends
    cpu_s: float = 0.0  # CPU seconds the server's processes spent during the level


def server_cpu_s(pid: int) -> float:
    """CPU seconds (user + system) of process ``pid`` and its live descendants (Linux /proc):
    a figure the machine's other load changes far less than wall-clock latency."""
    tick = os.sysconf("SC_CLK_TCK")
    parents: dict[int, int] = {}
    times: dict[int, float] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(entry.name)] = int(fields[1])
        times[int(entry.name)] = (int(fields[11]) + int(fields[12])) / tick
    tree, frontier = {pid}, [pid]
    while frontier:
        parent = frontier.pop()
        kids = [p for p, pp in parents.items() if pp == parent and p not in tree]
        tree.update(kids)
        frontier += kids
    return sum(times.get(p, 0.0) for p in tree)


def in_app_s(response: httpx.Response) -> dict[str, float]:
    """The app's figures for a response, from ``Server-Timing: name;dur=<ms>, ...``, in
    seconds (none from a baseline tree from before the header)."""
    figures = {}
    for entry in response.headers.get("Server-Timing", "").split(","):
        name, _, duration = entry.strip().partition(";dur=")
        if duration:
            figures[name] = float(duration) / 1000
    return figures


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(int(q * len(ordered)), len(ordered) - 1)] if ordered else float("nan")


def run_level(
    base: str, token: str, t0: dict[str, int], clients: int, args, slots, pid: int
) -> Level:
    level = Level(clients)
    lock = threading.Lock()
    run_ids = list(t0)
    deadline = time.monotonic() + args.duration
    headers = {"Authorization": f"Bearer {token}"}

    def request(http: httpx.Client, kind: str, rng: random.Random) -> httpx.Response:
        run_id = rng.choice(run_ids)
        if kind == "signals":
            start = t0[run_id] + rng.randrange(0, (args.minutes * 60 - 10) * 10**9)
            params = {"start_ns": start, "end_ns": start + 10 * 10**9, "max_points": 2000}
            return http.get(f"{base}/runs/{run_id}/signals", params=params)
        if kind == "windows":
            params = {"format": "arrow", "offset": rng.randrange(0, 2000), "limit": 500}
            return http.get(f"{base}/datasets/bench/versions/1/windows", params=params)
        start = t0[run_id] + next(slots) * SLOT_NS
        body = {"start_ns": start, "end_ns": start + SLOT_NS // 2, "label": "non_contact"}
        return http.post(f"{base}/runs/{run_id}/labels", json=body)

    def client(k: int) -> None:
        rng = random.Random(k)
        with httpx.Client(headers=headers, timeout=args.timeout) as http:
            for i in itertools.count():
                if time.monotonic() >= deadline:
                    return
                kind = KINDS[(k + i) % len(KINDS)]
                began = time.perf_counter()
                try:
                    response = request(http, kind, rng)
                except httpx.TimeoutException:
                    with lock:
                        level.timeouts += 1
                    continue
                elapsed = time.perf_counter() - began
                with lock:
                    if response.status_code == 503:
                        level.refused_503 += 1
                    elif response.status_code >= 500:
                        level.errors_5xx += 1
                    elif response.status_code in (200, 201):
                        level.latencies[kind].append(elapsed)
                        if kind == "label":
                            for name, seconds in in_app_s(response).items():
                                level.label_in_app.setdefault(name, []).append(seconds)
                            level.acknowledged[response.json()["label_id"]] = response.json()[
                                "run_id"
                            ]
                    else:
                        level.other[response.status_code] = (
                            level.other.get(response.status_code, 0) + 1
                        )
                if response.status_code == 503:
                    time.sleep(min(float(response.headers.get("Retry-After", 1)), 1.0))

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    began, cpu = time.perf_counter(), server_cpu_s(pid)
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    level.wall_s = time.perf_counter() - began
    level.cpu_s = server_cpu_s(pid) - cpu
    level.load_1min = os.getloadavg()[0]
    try:
        level.health_ok = httpx.get(f"{base}/health", timeout=5).status_code == 200
    except httpx.TransportError:
        level.health_ok = False
    stored: set[str] = set()
    for run_id in run_ids:
        labels = httpx.get(f"{base}/runs/{run_id}/labels", headers=headers, timeout=120).json()
        stored |= {lab["label_id"] for lab in labels}
    level.lost = len(set(level.acknowledged) - stored)
    return level


def report(name: str, level: Level) -> str:
    done = sum(len(v) for v in level.latencies.values())
    cells = [name, str(level.clients), f"{done / level.wall_s:.0f}"]
    cells.append(f"{1000 * level.cpu_s / max(done, 1):.1f}")
    for kind in KINDS:
        lat = level.latencies[kind]
        cells.append(f"{1000 * quantile(lat, 0.5):.0f} / {1000 * quantile(lat, 0.99):.0f}")
    app = level.label_in_app
    cells.append(
        f"{1000 * quantile(app['app'], 0.5):.0f} / {1000 * quantile(app['app'], 0.99):.0f}"
    )
    cells.append(" / ".join(f"{1000 * quantile(app[k], 0.99):.0f}" for k in IN_APP[1:]))
    cells += [str(level.timeouts), str(level.errors_5xx), str(level.refused_503)]
    cells += [f"{len(level.acknowledged)} / {level.lost}", "yes" if level.health_ok else "NO"]
    cells.append(f"{level.load_1min:.1f}")
    return "| " + " | ".join(cells) + " |"


def serve(data_dir: Path, env: dict, source: Path | None, workers: int):
    """``contactlab serve`` from this tree or from ``source``, on a free port."""
    if source is not None:
        env = env | {"PYTHONPATH": os.pathsep.join([str(source), env.get("PYTHONPATH", "")])}
    extra = ("--workers", str(workers)) if workers > 1 else ()
    return bench.serve(data_dir, env, extra, cwd=source)


def stop(proc: subprocess.Popen) -> bool:
    """SIGTERM; whether the server stopped within 30 s."""
    proc.send_signal(signal.SIGTERM)
    try:
        proc.wait(timeout=30)
        return True
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return False


def bench_database(name: str, database_url: str | None, args, tmp: Path) -> bool:
    # The retrain policy off: the set-up's labels would start a training run in whichever
    # server's worker claims it, and its CPU would dwarf what is measured.
    env = bench.server_env(database_url) | {"CONTACTLAB_RETRAIN_ENABLED": "false"}
    data_dir = tmp / name / "data"
    data_dir.mkdir(parents=True)
    token, run_ids = bench.setup(data_dir, env, args.minutes, args.runs)
    slots = itertools.count()  # thread-safe enough: next() on a count is atomic in CPython
    servers: list[tuple[str, Path | None, int]] = []
    if args.baseline:
        servers.append((f"{name} (baseline)", args.baseline, 1))
    for workers in args.workers:
        servers.append((name if workers == 1 else f"{name}, {workers} workers", None, workers))
    # All servers up at once, on one data dir (several servers may share one), measured in
    # turn, the order swapped at each level: drift in the machine's load falls on both.
    running = []
    try:
        for row, source, workers in servers:
            running.append((row, *serve(data_dir, env, source, workers)))
        time.sleep(args.warmup)  # start-up work (the worker's first registry open) settles
        t0 = bench.clear_labels(running[0][2], token, run_ids)
        for i, clients in enumerate(args.clients):
            for row, proc, base in running if i % 2 == 0 else running[::-1]:
                level = run_level(base, token, t0, clients, args, slots, proc.pid)
                print(report(row, level), flush=True)
    finally:
        stopped_all = True
        for row, proc, _base in running:
            stopped = stop(proc)
            print(f"{row}: server stopped on SIGTERM: {'yes' if stopped else 'NO'}", flush=True)
            stopped_all &= stopped
    return stopped_all


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=60.0, help="seconds per client count")
    parser.add_argument(
        "--clients", type=lambda s: [int(n) for n in s.split(",")], default=[10, 20, 50, 200]
    )
    parser.add_argument("--timeout", type=float, default=30.0, help="a request this slow hangs")
    parser.add_argument("--minutes", type=int, default=2, help="length of each simulated run")
    parser.add_argument("--runs", type=int, default=2)
    parser.add_argument("--postgres", default=None, help="PostgreSQL URL for the second database")
    parser.add_argument(
        "--workers",
        type=lambda s: [int(n) for n in s.split(",")],
        default=[1],
        help="contactlab serve --workers N; a list (1,2) serves and measures each",
    )
    parser.add_argument("--warmup", type=float, default=15.0, help="seconds before measuring")
    parser.add_argument(
        "--baseline", type=Path, default=None, help="also serve from this source tree"
    )
    args = parser.parse_args()
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)
    print(
        "| database | clients | requests/s | server CPU ms / request | signals p50 / p99 ms"
        " | Arrow windows p50 / p99 ms"
        " | label POST p50 / p99 ms | of it in the app p50 / p99 ms"
        " | in the app p99 ms: turn / work / auth"
        " | timeouts | 5xx (not 503) | 503 | labels acked / lost"
        " | /health after | load avg |"
    )
    print("| --- " * 15 + "|")
    tmp = Path(tempfile.mkdtemp(prefix="contactlab-load-"))
    try:
        bench_database("SQLite", None, args, tmp)
        if args.postgres:
            with bench.postgres_schema(args.postgres) as url:
                bench_database("PostgreSQL", url, args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}", flush=True)


if __name__ == "__main__":
    main()
