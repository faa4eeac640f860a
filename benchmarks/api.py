"""HTTP API speed: windows download against a local Parquet read, label POST latency.

Starts ``contactlab serve`` (uvicorn) on 127.0.0.1 and measures, in this one run:
  * Arrow IPC download of a dataset version's windows from
    ``GET /datasets/{name}/versions/{v}/windows`` (MB/s), next to ``pyarrow.parquet`` reading
    the same windows from a local file (the disk floor);
  * ``POST /runs/{id}/labels`` latency, p50 and p99, with 20 concurrent clients, on SQLite and,
    when ``--postgres URL`` is given, PostgreSQL.

    python benchmarks/api.py [--minutes 2] [--runs 6] [--postgres postgresql+psycopg://...]
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import pyarrow as pa
import pyarrow.parquet as pq

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from ingest.simulate import simulate_run, write_log  # noqa: E402

CLIENTS = 20
POSTS_PER_CLIENT = 50


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def contactlab(*args: str, env: dict) -> str:
    return subprocess.run(
        [sys.executable, "-m", "api", *args], env=env, check=True, capture_output=True, text=True
    ).stdout


def serve(
    data_dir: Path, env: dict, extra: tuple[str, ...] = (), cwd: Path | None = None
) -> tuple[subprocess.Popen, str]:
    """``contactlab serve`` (with ``extra`` flags, from ``cwd``) on a free port, once it
    answers /health; killed if it does not within 60 s."""
    port = free_port()
    command = [sys.executable, "-m", "api", "serve", "--data-dir", str(data_dir)]
    proc = subprocess.Popen(
        [*command, "--port", str(port), *extra],
        env=env,
        cwd=cwd,  # ``-m`` puts the working directory first on sys.path
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    base = f"http://127.0.0.1:{port}/api/v1"
    for _ in range(1200):
        try:
            httpx.get(f"{base}/health")
            return proc, base
        except httpx.TransportError:
            time.sleep(0.05)
    proc.kill()
    raise SystemExit("server did not start")


def setup(data_dir: Path, env: dict, minutes: float, runs: int) -> tuple[str, list[str]]:
    import json

    logs = data_dir.parent / "logs"
    logs.mkdir(exist_ok=True)
    run_ids = []
    for seed in range(runs):
        path = logs / f"run{seed}.bag"
        sim = simulate_run(minutes * 60, seed=seed)
        write_log(sim, path, "rosbag1")
        (path.with_name(path.name + ".truth.json")).write_text(json.dumps(sim.truth))
        out = json.loads(
            contactlab("ingest", str(path), "--data-dir", str(data_dir), "--json", env=env)
        )
        run_ids.append(out["run_id"])
        contactlab(
            "label",
            "import",
            out["run_id"],
            str(path) + ".truth.json",
            "--data-dir",
            str(data_dir),
            env=env,
        )
    contactlab("dataset", "build", "bench", "--data-dir", str(data_dir), env=env)
    token = json.loads(
        contactlab(
            "token", "create", "--role", "admin", "--data-dir", str(data_dir), "--json", env=env
        )
    )["token"]
    return token, run_ids


def download(base: str, token: str, tmp: Path) -> dict[str, float]:
    headers = {"Authorization": f"Bearer {token}"}
    url = f"{base}/datasets/bench/versions/1/windows?format=arrow"
    best_http = best_disk = float("inf")
    for _ in range(3):
        start = time.perf_counter()
        with httpx.stream("GET", url, headers=headers, timeout=120) as response:
            body = b"".join(response.iter_bytes())
        best_http = min(best_http, time.perf_counter() - start)
    table = pa.ipc.open_stream(body).read_all()
    local = tmp / "bench.parquet"
    pq.write_table(table, local)
    for _ in range(3):
        start = time.perf_counter()
        pq.read_table(local)
        best_disk = min(best_disk, time.perf_counter() - start)
    mb = table.nbytes / 1e6
    return {
        "rows": table.num_rows,
        "mb": mb,
        "http_mb_s": mb / best_http,
        "disk_mb_s": mb / best_disk,
    }


def label_latency(
    base: str, token: str, run_ids: list[str], t0: dict[str, int]
) -> dict[str, float]:
    headers = {"Authorization": f"Bearer {token}"}
    latencies: list[float] = []
    failures: list[int] = []
    lock = threading.Lock()

    def client(k: int) -> None:
        run_id = run_ids[k % len(run_ids)]
        with httpx.Client(headers=headers, timeout=60) as http:
            for i in range(POSTS_PER_CLIENT):
                # Disjoint 1 ms intervals inside a stretch no label covers yet.
                start = t0[run_id] + (k * POSTS_PER_CLIENT + i) * 2_000_000
                body = {"start_ns": start, "end_ns": start + 1_000_000, "label": "non_contact"}
                began = time.perf_counter()
                response = http.post(f"{base}/runs/{run_id}/labels", json=body)
                elapsed = time.perf_counter() - began
                with lock:
                    latencies.append(elapsed)
                    if response.status_code != 201:
                        failures.append(response.status_code)

    threads = [threading.Thread(target=client, args=(k,)) for k in range(CLIENTS)]
    wall = time.perf_counter()
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    wall = time.perf_counter() - wall
    latencies.sort()
    return {
        "posts": len(latencies),
        "non_201": len(failures),
        "p50_ms": 1000 * statistics.median(latencies),
        "p99_ms": 1000 * latencies[int(0.99 * (len(latencies) - 1))],
        "posts_per_s": len(latencies) / wall,
    }


def server_env(database_url: str | None) -> dict[str, str]:
    """This process's environment, with the database to benchmark (None: SQLite)."""
    env = dict(os.environ)
    env.pop("CONTACTLAB_DATABASE_URL", None)
    if database_url:
        env["CONTACTLAB_DATABASE_URL"] = database_url
    return env


def clear_labels(base: str, token: str, run_ids: list[str]) -> dict[str, int]:
    """Delete the imported truth (it covers every run) to make room for new labels; each
    run's start time."""
    with httpx.Client(headers={"Authorization": f"Bearer {token}"}, timeout=60) as http:
        for run_id in run_ids:
            for label in http.get(f"{base}/runs/{run_id}/labels").json():
                http.delete(f"{base}/runs/{run_id}/labels/{label['label_id']}")
        return {r: http.get(f"{base}/runs/{r}").json()["t_start_ns"] for r in run_ids}


@contextmanager
def postgres_schema(url: str) -> Iterator[str]:
    """A fresh schema on the PostgreSQL server at ``url``, dropped afterwards: its URL."""
    import sqlalchemy as sa

    schema = f"bench{os.getpid()}"
    engine = sa.create_engine(url)
    with engine.begin() as conn:
        conn.execute(sa.text(f"CREATE SCHEMA {schema}"))
    try:
        scoped = sa.make_url(url).update_query_dict({"options": f"-csearch_path={schema}"})
        yield scoped.render_as_string(hide_password=False)
    finally:
        with engine.begin() as conn:
            conn.execute(sa.text(f"DROP SCHEMA {schema} CASCADE"))
        engine.dispose()


def bench_database(
    name: str, database_url: str | None, args: argparse.Namespace, tmp: Path
) -> None:
    env = server_env(database_url)
    data_dir = tmp / name / "data"
    data_dir.mkdir(parents=True)
    token, run_ids = setup(data_dir, env, args.minutes, args.runs)
    proc, base = serve(data_dir, env)
    try:
        t0 = clear_labels(base, token, run_ids)
        if name == "sqlite":
            d = download(base, token, tmp)
            print(
                f"windows download: {d['rows']} windows, {d['mb']:.0f} MB: Arrow over HTTP "
                f"{d['http_mb_s']:.0f} MB/s, pyarrow Parquet from disk {d['disk_mb_s']:.0f} MB/s "
                f"({d['http_mb_s'] / d['disk_mb_s']:.2f} of the disk rate)",
                flush=True,
            )
        lat = label_latency(base, token, run_ids, t0)
        print(
            f"label POST, {CLIENTS} clients, {name}: p50 {lat['p50_ms']:.1f} ms, p99 "
            f"{lat['p99_ms']:.1f} ms, {lat['posts_per_s']:.0f} posts/s "
            f"({lat['posts']} posts, {lat['non_201']} not 201)",
            flush=True,
        )
    finally:
        proc.terminate()
        proc.wait()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=2.0, help="length of each simulated run")
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--postgres", default=None, help="PostgreSQL URL for the second database")
    args = parser.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="contactlab-api-bench-"))
    try:
        bench_database("sqlite", None, args, tmp)
        if args.postgres:
            with postgres_schema(args.postgres) as url:
                bench_database("postgresql", url, args, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
