"""Many logs at once: `contactlab ingest` of N logs as Ray tasks on a loopback cluster, tables on
S3 (moto's server), against one process ingesting the same logs into the same kind of store.

Both runs write to S3 with no lock (conditional commits); the benchmark checks that every run
and window landed in each. N takes three sizes (default 5, 10, 20 logs of 20 s at 1 kHz), and
the one-process baseline is measured at each size in the same run. It starts and stops its own
Ray head, so run it under the Ray lock on shared machines:

    flock /work/wt/ray.lock python benchmarks/ingest_many.py [--counts 5,10,20] [--seconds 20]
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

# This folder holds a file named like the package ``ingest``: keep it off the import path.
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from ingest.simulate import simulate_run, write_log  # noqa: E402

BUCKET = "bench"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def start_moto(env: dict[str, str]) -> subprocess.Popen:
    port = free_port()
    proc = subprocess.Popen(
        [sys.executable, "-m", "moto.server", "-H", "127.0.0.1", "-p", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    import boto3
    import botocore.exceptions

    env.update(
        AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}",
        AWS_ACCESS_KEY_ID="bench",
        AWS_SECRET_ACCESS_KEY="bench-secret",
        AWS_REGION="us-east-1",
    )
    client = boto3.client(
        "s3",
        endpoint_url=env["AWS_ENDPOINT_URL"],
        region_name="us-east-1",
        aws_access_key_id="bench",
        aws_secret_access_key="bench-secret",
    )
    for _ in range(200):
        try:
            client.create_bucket(Bucket=BUCKET)
            return proc
        except botocore.exceptions.EndpointConnectionError:
            time.sleep(0.05)
    raise SystemExit("moto's S3 server did not start")


def start_ray(env: dict[str, str], temp: Path) -> str:
    """A loopback-only, token-authenticated head, as tests/conftest.py's ray_cluster."""
    token = temp / "token"
    token.write_text(secrets.token_hex(32))
    env.update(
        RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER="0",
        RAY_USAGE_STATS_ENABLED="0",
        RAY_AUTH_TOKEN_PATH=str(token),
    )
    port = free_port()
    ray = str(Path(sys.executable).with_name("ray"))
    head = [ray, "start", "--head", f"--port={port}", "--num-cpus=2", "--include-dashboard=false"]
    subprocess.run(
        [*head, f"--temp-dir={temp / 'ray'}"],
        env=env,
        check=True,
        capture_output=True,
    )
    return f"127.0.0.1:{port}"


def ingest(paths: list[Path], data_dir: Path, env: dict[str, str]) -> tuple[float, list[dict]]:
    command = [sys.executable, "-m", "api", "ingest", *map(str, paths), "--json"]
    start = time.perf_counter()
    proc = subprocess.run(
        [*command, "--data-dir", str(data_dir)], env=env, capture_output=True, text=True
    )
    seconds = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"ingest failed: {proc.stderr[-2000:]}")
    return seconds, [json.loads(line) for line in proc.stdout.splitlines()]


def landed(data_dir: Path, env: dict[str, str]) -> dict[str, int]:
    """Run id → windows, as a fresh process reads them back from the database and the table."""
    proc = subprocess.run(
        [sys.executable, "-m", "api", "runs", "--json", "--data-dir", str(data_dir)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return {r["run_id"]: r["windows"] for r in map(json.loads, proc.stdout.splitlines())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--counts", default="5,10,20")
    parser.add_argument("--seconds", type=float, default=20.0)
    args = parser.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    temp = Path(tempfile.mkdtemp(prefix="ingest-many-"))
    env = dict(os.environ)
    moto = start_moto(env)
    ray_bin = str(Path(sys.executable).with_name("ray"))
    try:
        address = start_ray(env, temp)
        print(f"simulating {max(counts)} logs of {args.seconds:g} s ...", flush=True)
        logs = []
        for seed in range(max(counts)):
            path = temp / f"log{seed}.bag"
            write_log(simulate_run(args.seconds, seed=seed), path, "rosbag1")
            logs.append(path)
        messages = int(args.seconds * 1000)
        rows = []
        for n in counts:
            row: dict[str, float | int] = {"logs": n, "messages": n * messages}
            for mode in ("one_process", "ray"):
                run_env = dict(env, CONTACTLAB_STORAGE_URL=f"s3://{BUCKET}/{mode}-{n}")
                if mode == "ray":
                    run_env["CONTACTLAB_RAY_ADDRESS"] = address
                data_dir = temp / f"data-{mode}-{n}"
                seconds, ingested = ingest(logs[:n], data_dir, run_env)
                run_env.pop("CONTACTLAB_RAY_ADDRESS", None)
                read_back = landed(data_dir, run_env)
                assert read_back == {r["run_id"]: r["windows"] for r in ingested}, mode
                assert len(read_back) == n
                row[f"{mode}_s"] = seconds
                row[f"{mode}_logs_per_s"] = n / seconds
            row["ray_speedup"] = float(row["one_process_s"]) / float(row["ray_s"])
            rows.append(row)
            print(json.dumps({k: round(v, 2) for k, v in row.items()}), flush=True)
        print()
        print(f"{'logs':>5s} {'one process':>12s} {'Ray':>8s} {'speed-up':>9s}   (seconds)")
        for r in rows:
            print(
                f"{r['logs']:5d} {r['one_process_s']:12.1f} {r['ray_s']:8.1f} "
                f"{r['ray_speedup']:8.2f}x"
            )
    finally:
        subprocess.run([ray_bin, "stop", "--force"], env=env, capture_output=True)
        moto.terminate()
        moto.wait()
        shutil.rmtree(temp, ignore_errors=True)


if __name__ == "__main__":
    main()
