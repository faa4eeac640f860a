"""The streaming detector's speed and its delay per class, before and after the decision policy.

Makes (or reuses, in ``--work``) a simulated source campaign, ingests and labels it, builds a
dataset split by run, trains the default recipe (Conv1DNet + triplet) and chooses its decision
policy on the training runs (``contactlab models choose-policy``), all through the CLI. Then:

1. step latency: a test run's log replayed through the detector on one thread (as
   ``contactlab detect`` does), beside the artifact's forward pass alone on one window;
2. end to end over a loopback WebSocket (``contactlab serve`` in a child process): one 200 Hz
   stream, a sample per frame, from frame sent to its decision received;
3. concurrent 200 Hz streams: N clients at once (one asyncio process) for ``--seconds`` each,
   N stepping up while p99 ≤ 5 ms with no drops;
4. per class on the test runs, the protocol's event figures: failures, delay p50/p95 and
   false-alarm episodes per minute, for argmax and for the chosen policy.

    python benchmarks/detect.py [--work DIR] [--runs 6] [--duration 60] [--epochs 8]
                                [--streams 1,10,25,50,75,100] [--seconds 10]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from api.services.detect import Detector, load_model  # noqa: E402
from api.services.detect_stream import encode_binary  # noqa: E402
from api.services.replay import LogSamples, replay  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.training import labels_of_version  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from trainer.corpus import load_corpus  # noqa: E402
from trainer.data import load_windows  # noqa: E402
from trainer.decision import Policy, figures  # noqa: E402

MODEL = "contact-3class@1"
GOAL_P99_MS = 5.0


def cli(data: Path, *args: str) -> list[dict[str, Any]]:
    out = subprocess.run(
        ["contactlab", *args, "--data-dir", str(data), "--json"],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return [json.loads(line) for line in out.stdout.splitlines() if line.strip()]


def prepare(work: Path, runs: int, duration: float, epochs: int) -> Path:
    data = work / "data"
    if (data / "mlflow.db").exists():
        return data
    campaign = work / "campaign"
    subprocess.run(
        ["contactlab", "simulate-campaign", str(campaign), "--robot", "source", "--runs",
         str(runs), "--duration", str(duration)], check=True, capture_output=True,
    )  # fmt: skip
    ids = []
    for log in sorted(campaign.glob("*.bag")):
        (run,) = cli(data, "ingest", str(log))
        cli(data, "label", "import", run["run_id"], str(log) + ".truth.json")
        ids.append(run["run_id"])
    cli(data, "dataset", "build", "source", "--runs", ",".join(ids))
    cli(data, "train", "--dataset", "source", "--arch", "conv1d", "--loss", "triplet",
        "--epochs", str(epochs))  # fmt: skip
    cli(data, "models", "choose-policy", MODEL)
    return data


def percentiles(values: list[float]) -> dict[str, float | None]:
    if not values:
        return {"p50": None, "p99": None, "n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {"p50": round(float(p50), 3), "p99": round(float(p99), 3), "n": len(values)}


def test_logs(ws: Workspace, work: Path) -> list[Path]:
    test = set(load_windows(ws.tables, "source", 1, "test", "3class").run_ids.tolist())
    with ws.reader() as session:
        from labeling import list_runs

        return [Path(r.source) for r in list_runs(session) if r.run_id in test]


def step_latency(ws: Workspace, log: Path) -> dict[str, Any]:
    torch.set_num_threads(1)
    model = load_model(ws, MODEL)
    result = replay(Detector(model), LogSamples(log))
    window = np.zeros((1, 784), np.float32)
    forward = []
    for _ in range(2000):
        started = time.perf_counter()
        model.probabilities(window)
        forward.append((time.perf_counter() - started) * 1e3)
    return {
        "detector_step_ms": percentiles([s * 1e3 for s in result.step_s]),
        "forward_alone_ms": percentiles(forward),
    }


def stream_200hz(log: Path, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """The log's samples at 200 Hz (every fifth of a 1 kHz source), ``seconds`` of them."""
    t, x = zip(*LogSamples(log), strict=True)
    t, x = np.concatenate(t)[::5], np.concatenate(x)[::5]
    keep = t < t[0] + int(seconds * 1e9)
    return t[keep], x[keep]


async def one_stream(
    url: str, token: str, t: np.ndarray, x: np.ndarray, offset_s: float
) -> tuple[list[float], int]:
    from websockets.asyncio.client import connect

    latencies: list[float] = []
    sent: dict[int, float] = {}
    async with connect(url, additional_headers={"Authorization": f"Bearer {token}"}) as ws:
        await ws.recv()

        async def read() -> int:
            async for text in ws:
                m = json.loads(text)
                if m["type"] == "decisions":
                    now = time.perf_counter()
                    for frame in [f for f in sent if f <= m["frame"]]:  # cut together
                        latencies.append((now - sent.pop(frame)) * 1e3)
                elif m["type"] == "summary":
                    return int(m["dropped_samples"])
            return -1

        reader = asyncio.create_task(read())
        await asyncio.sleep(offset_s)
        start = time.perf_counter()
        for i in range(len(t)):
            due = start + (t[i] - t[0]) / 1e9
            if (wait := due - time.perf_counter()) > 0:
                await asyncio.sleep(wait)
            sent[i + 1] = time.perf_counter()
            await ws.send(encode_binary(t[i : i + 1], x[i : i + 1]))
        await ws.send(json.dumps({"type": "finish"}))
        dropped = await reader
    return latencies[200:], dropped  # the first second warms up (period probe, first window)


async def streams_at_once(url: str, token: str, n: int, t: np.ndarray, x: np.ndarray) -> Any:
    runs = [one_stream(url, token, t, x, 0.005 * i / n) for i in range(n)]
    return await asyncio.gather(*runs)


def serve(data: Path, port: int) -> subprocess.Popen[bytes]:
    server = subprocess.Popen(
        ["contactlab", "serve", "--no-worker", "--port", str(port), "--data-dir", str(data)],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    import httpx

    for _ in range(300):
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health").status_code == 200:
                return server
        except httpx.TransportError:
            time.sleep(0.1)
    server.kill()
    raise RuntimeError("the server did not start")


def over_websocket(data: Path, log: Path, counts: list[int], seconds: float) -> dict[str, Any]:
    token = cli(data, "token", "create", "--role", "viewer")[0]["token"]
    port = 8700 + os.getpid() % 1000
    server = serve(data, port)
    url = f"ws://127.0.0.1:{port}/api/v1/models/contact-3class/detect?version=1"
    t, x = stream_200hz(log, seconds)
    rows = []
    try:
        asyncio.run(streams_at_once(url, token, 1, t[:400], x[:400]))  # the server warms up
        for n in counts:
            results = asyncio.run(streams_at_once(url, token, n, t, x))
            latencies = [v for lat, _ in results for v in lat]
            dropped = sum(d for _, d in results)
            row = {"streams": n, "latency_ms": percentiles(latencies), "dropped_samples": dropped}
            p99 = row["latency_ms"]["p99"]
            row["sustained"] = p99 is not None and p99 <= GOAL_P99_MS and dropped == 0
            rows.append(row)
            print(json.dumps(row), flush=True)
    finally:
        server.terminate()
        server.wait(timeout=30)
    sustained = [r["streams"] for r in rows if r["sustained"]]
    return {"end_to_end_one_stream": rows[0], "concurrency": rows,
            "max_streams_sustained": max(sustained, default=0)}  # fmt: skip


def delays(ws: Workspace) -> dict[str, Any]:
    """The protocol's event figures on the test runs: argmax and the chosen policy."""
    model = load_model(ws, MODEL)
    corpus = load_corpus(ws.tables, "source", 1, "3class", labels_of_version(ws, "source", 1))
    test = set(load_windows(ws.tables, "source", 1, "test", "3class").run_ids.tolist())
    scored = [
        (s, model.probabilities(s.x).argmax(axis=1), corpus.intervals[run])
        for run in sorted(test)
        for s in corpus.streams.get(run, [])
    ]
    out = {}
    for policy in (Policy(), model.policy):
        f = figures(policy, scored, corpus.period_ns, corpus.classes)
        out[str(policy)] = {"classes": f["classes"], "alarm_episodes": f["alarm_episodes"],
                            "quiet_minutes": round(f["quiet_minutes"], 2),
                            "alarms_per_minute": round(f["alarms_per_minute"], 3)}  # fmt: skip
    return {"chosen": str(model.policy), "test_runs": len(test), "figures": out}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--work", type=Path, default=Path("/tmp/contactlab-detect-bench"))
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--epochs", type=int, default=8)
    parser.add_argument("--streams", default="1,10,25,50,75,100")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--parts", default="step,delays,websocket")
    args = parser.parse_args()
    parts = args.parts.split(",")
    data = prepare(args.work, args.runs, args.duration, args.epochs)
    ws = Workspace(Settings(data_dir=data))
    log = test_logs(ws, args.work)[0]
    report: dict[str, Any] = {"uptime": os.getloadavg(), "cpus": os.cpu_count()}
    if "step" in parts:
        report["step"] = step_latency(ws, log)
        print(json.dumps(report["step"]), flush=True)
    if "delays" in parts:
        report["delays"] = delays(ws)
        print(json.dumps(report["delays"]), flush=True)
    if "websocket" in parts:
        counts = [int(n) for n in args.streams.split(",")]
        report["websocket"] = over_websocket(data, log, counts, args.seconds)
    report["load_after"] = os.getloadavg()
    ws.close()
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
