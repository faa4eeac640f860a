"""The run view's server time: ``/signals`` and ``/predictions`` on runs of three lengths.

Simulates 1 kHz ROS1 bags of 5, 20 and 60 minutes (``contactlab simulate``, streaming),
ingests them (windows and signal pyramid), trains a small ``contact-3class`` champion on two
short labelled runs, and then, per run and per range (the whole run, 20 s, 1 s, in its
middle), measures in this one process:

  * signals, now: ``dataset.signals.run_signals`` on the pyramid, plus JSON encoding;
  * signals, before (baseline): ``signals_from_windows``, the samples rebuilt from the windows;
  * predictions, now: the cached segments (``api.services.predictions``), plus JSON; and the
    first request, which scores the run and fills the cache (once per run);
  * predictions, before (baseline): every window in the range through the champion, one
    prediction per window, as the route did;
  * over HTTP: the same two requests to ``contactlab serve`` on 127.0.0.1 (what a browser
    waits for, loopback included).

Each figure is the median of ``--repeat`` calls (the baselines over a whole run: one call).
Responses are encoded as the server encodes them (pydantic-core's JSON).
The browser's timings (Playwright) are measured by their own functions, added beside these.

    python benchmarks/ui.py [--minutes 5,20,60] [--data-dir DIR (kept, reused)] [--repeat 7]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pydantic_core

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

from api.services.predictions import run_predictions  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.training import registry_for  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.pyramid import SignalPyramid  # noqa: E402
from dataset.signals import run_signals, signals_from_windows  # noqa: E402
from labeling import Run, list_runs  # noqa: E402

MAX_POINTS = 1500  # what the run view asks for
RANGES = {"whole run": None, "20 s": 20, "1 s": 1}
SECOND = 1_000_000_000


# ---- setup ---------------------------------------------------------------------------------
def contactlab(*args: str) -> str:
    done = subprocess.run(
        [sys.executable, "-m", "api", *args], check=True, capture_output=True, text=True
    )
    return done.stdout


def make_runs(data_dir: Path, minutes: list[int]) -> dict[int, str]:
    """One simulated 1 kHz log per length, ingested; the log is deleted once in (9 GB/h)."""
    logs = data_dir.parent / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    done = data_dir / "bench-runs.json"
    runs: dict[int, str] = json.loads(done.read_text()) if done.exists() else {}
    runs = {int(k): v for k, v in runs.items()}
    for m in minutes:
        if m in runs:
            continue
        path = logs / f"run{m}min.bag"
        start = time.perf_counter()
        contactlab("simulate", str(path), "--format", "rosbag1", "--duration", str(m * 60),
                   "--seed", str(m))  # fmt: skip
        simulated = time.perf_counter() - start
        size = path.stat().st_size
        start = time.perf_counter()
        out = json.loads(contactlab("ingest", str(path), "--data-dir", str(data_dir), "--json"))
        took = time.perf_counter() - start
        print(f"  {m} min: simulated in {simulated:.0f} s ({size / 1e9:.2f} GB), ingested "
              f"(windows + pyramid) in {took:.1f} s", flush=True)  # fmt: skip
        runs[m] = out["run_id"]
        path.unlink()
        Path(f"{path}.truth.json").unlink(missing_ok=True)
        data_dir.mkdir(parents=True, exist_ok=True)
        done.write_text(json.dumps(runs))
    return runs


def train_champion(data_dir: Path) -> None:
    """contact-3class v1 (Conv1DNet, cross-entropy, one epoch) on two labelled 1-minute runs."""
    ws = Workspace(Settings(data_dir=data_dir))
    try:
        if registry_for(ws.settings).champion("contact-3class") is not None:
            return
    finally:
        ws.close()
    logs = data_dir.parent / "logs"
    ids = []
    for seed in (101, 102, 103):
        path = logs / f"train{seed}.bag"
        contactlab("simulate", str(path), "--format", "rosbag1", "--duration", "60",
                   "--seed", str(seed))  # fmt: skip
        out = json.loads(contactlab("ingest", str(path), "--data-dir", str(data_dir), "--json"))
        contactlab("label", "import", out["run_id"], f"{path}.truth.json", "--data-dir",
                   str(data_dir))  # fmt: skip
        ids.append(out["run_id"])
    contactlab("dataset", "build", "bench-train", "--runs", ",".join(ids), "--data-dir",
               str(data_dir))  # fmt: skip
    contactlab("train", "--dataset", "bench-train", "--arch", "conv1d", "--loss", "ce",
               "--epochs", "1", "--data-dir", str(data_dir))  # fmt: skip


# ---- measurements --------------------------------------------------------------------------
def median_ms(call: Callable[..., Any], repeat: int, *args: Any, **kwargs: Any) -> float:
    return timed_ms(call, repeat, *args, **kwargs)[0]


def timed_ms(
    call: Callable[..., Any], repeat: int, *args: Any, **kwargs: Any
) -> tuple[float, float]:
    """(median, fastest) of ``repeat`` calls, in ms: the fastest is the floor on a quiet
    machine; the median what a shared one gives."""
    times = []
    for _ in range(repeat):
        start = time.perf_counter()
        call(*args, **kwargs)
        times.append(time.perf_counter() - start)
    return 1000 * statistics.median(times), 1000 * min(times)


def span(run: Run, seconds: int | None) -> tuple[int, int]:
    if seconds is None:
        return run.t_start_ns, run.t_end_ns + 1
    middle = (run.t_start_ns + run.t_end_ns) // 2
    return middle, middle + seconds * SECOND


def to_json(obj: Any) -> bytes:
    """As the server encodes a response: pydantic-core's JSON (Rust)."""
    return pydantic_core.to_json(obj)


def signals_now(ws: Workspace, run: Run, lo: int, hi: int) -> bytes:
    pyramid = SignalPyramid(ws.tables, ws.windows.spec)
    out = run_signals(pyramid, run.run_id, lo, hi, MAX_POINTS, span=(run.t_start_ns, run.t_end_ns))
    return to_json(out)


def signals_before(ws: Workspace, run: Run, lo: int, hi: int) -> bytes:
    return to_json(signals_from_windows(ws.windows, run.run_id, lo, hi, MAX_POINTS))


def predictions_now(ws: Workspace, run: Run, lo: int, hi: int) -> bytes:
    return to_json(run_predictions(ws, run, "contact-3class", lo, hi))


def predictions_before(ws: Workspace, run: Run, lo: int, hi: int) -> bytes:
    """The route before issue 13: every window in the range through the champion."""
    from trainer.evaluate import predict
    from trainer.export import load
    from trainer.model_ref import ModelRef

    registry = registry_for(ws.settings)
    number, _ = registry.version(ModelRef("contact-3class", None, "champion"))
    module, meta = load(registry.artifact("contact-3class", number))
    table = ws.windows.read_range(run.run_id, lo, hi)
    x = table.column("features").combine_chunks().flatten().to_numpy().reshape(-1, 28, 28)
    probs, _ = predict(module, x)
    rows = [
        {"t_start_ns": s, "t_end_ns": e, "predicted": meta["classes"][i], "probability": float(p)}
        for s, e, i, p in zip(
            table.column("t_start_ns").to_pylist(),
            table.column("t_end_ns").to_pylist(),
            probs.argmax(axis=1),
            probs.max(axis=1),
            strict=True,
        )
    ]
    return to_json(rows)


def first_prediction_ms(ws: Workspace, run: Run) -> float:
    """The first request for a run: scores every window and fills the cache."""
    from deltalake.exceptions import TableNotFoundError

    version = registry_for(ws.settings).champion("contact-3class")
    with contextlib.suppress(TableNotFoundError):  # start cold: empty this run's cache
        ws.tables.table("predictions", "contact-3class", f"v{version}", run.run_id).delete()
    return median_ms(predictions_now, 1, ws, run, *span(run, None))


def pyramid_build_s(ws: Workspace, run: Run) -> float:
    """What the pyramid costs a run: building it from its windows (the first-use path, which
    also reads the windows, so an upper bound of what ingest spends on it) and writing it."""
    pyramid = SignalPyramid(ws.tables, ws.windows.spec)
    pyramid.delete_run(run.run_id)
    return median_ms(pyramid.build_from_windows, 1, ws.windows, run.run_id) / 1000


def in_process(ws: Workspace, run: Run, repeat: int) -> list[dict[str, Any]]:
    rows = []
    for name, seconds in RANGES.items():
        call = (ws, run, *span(run, seconds))
        slow = 1 if seconds is None else repeat  # the old path over a whole hour: a minute
        rows.append(
            {
                "range": name,
                "signals_now_ms": median_ms(signals_now, repeat, *call),
                "signals_before_ms": median_ms(signals_before, slow, *call),
                "predictions_now_ms": median_ms(predictions_now, repeat, *call),
                "predictions_before_ms": median_ms(predictions_before, slow, *call),
                "signals_kib": len(signals_now(*call)) / 1024,
                "segments": len(json.loads(predictions_now(*call))["segments"]),
            }
        )
    return rows


def over_http(
    base: str, token: str, run: Run, repeat: int
) -> dict[str, dict[str, tuple[float, float]]]:
    headers = {"Authorization": f"Bearer {token}"}
    out: dict[str, dict[str, tuple[float, float]]] = {}
    with httpx.Client(base_url=base, headers=headers, timeout=120) as client:

        def get(path: str, params: dict[str, int]) -> None:
            client.get(f"/runs/{run.run_id}/{path}", params=params).raise_for_status()

        get("signals", {"max_points": MAX_POINTS})  # warm: imports and first opens
        get("predictions", {})
        for name, seconds in RANGES.items():
            lo, hi = span(run, seconds)
            query = {"start_ns": lo, "end_ns": hi}
            signals = timed_ms(get, repeat, "signals", query | {"max_points": MAX_POINTS})
            predictions = timed_ms(get, repeat, "predictions", query)
            out[name] = {"signals": signals, "predictions": predictions}
    return out


def serve(data_dir: Path) -> tuple[subprocess.Popen[bytes], str]:
    """``contactlab serve`` on a free port, as benchmarks/api.py starts it."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("bench_api", Path(__file__).with_name("api.py"))
    assert spec is not None and spec.loader is not None
    bench_api = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench_api)
    return bench_api.serve(data_dir, dict(os.environ))


def table_mib(ws: Workspace, name: str) -> float:
    """Disk size of the current version of a table, or of every table under a folder."""
    from deltalake import DeltaTable

    folder = Path(ws.tables.uri(name))
    logs = [folder] if (folder / "_delta_log").is_dir() else folder.glob("*/_delta_log/..")
    files = [Path(uri.removeprefix("file://")) for t in logs for uri in DeltaTable(t).file_uris()]
    return sum(f.stat().st_size for f in files) / 2**20


# ---- report --------------------------------------------------------------------------------
def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", default="5,20,60")
    parser.add_argument("--data-dir", type=Path, help="kept, and reused by a later run")
    parser.add_argument("--repeat", type=int, default=7)
    args = parser.parse_args()
    minutes = [int(m) for m in args.minutes.split(",")]
    root = args.data_dir or Path(tempfile.mkdtemp(prefix="contactlab-ui-")) / "data"
    print(f"data dir {root}; machine: {os.cpu_count()} cores", flush=True)
    runs = make_runs(root, minutes)
    train_champion(root)
    token = json.loads(
        contactlab("token", "create", "--role", "viewer", "--data-dir", str(root), "--json")
    )["token"]
    ws = Workspace(Settings(data_dir=root))
    with ws.reader() as session:
        by_id = {r.run_id: r for r in list_runs(session)}
    print(f"windows table {table_mib(ws, 'windows'):.0f} MiB, signal pyramid "
          f"{table_mib(ws, 'signals'):.0f} MiB", flush=True)  # fmt: skip
    results: dict[int, Any] = {}
    for m in minutes:
        run = by_id[runs[m]]
        first = first_prediction_ms(ws, run)
        results[m] = {"windows": run.windows, "first_predictions_ms": first}
        results[m]["pyramid_build_s"] = pyramid_build_s(ws, run)
        results[m]["in_process"] = in_process(ws, run, args.repeat)
    proc, base = serve(root)
    try:
        for m in minutes:
            results[m]["http"] = over_http(base, token, by_id[runs[m]], args.repeat)
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    ws.close()
    report(results)


def report(results: dict[int, Any]) -> None:
    print("\n| run | range | /signals now | /signals before | /predictions now | "
          "/predictions before | HTTP /signals (fastest) | HTTP /predictions (fastest) "
          "| JSON KiB | segments |")  # fmt: skip
    print("| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for m, res in results.items():
        for row in res["in_process"]:
            http = res["http"][row["range"]]
            print(
                f"| {m} min ({res['windows']:,} windows) | {row['range']} "
                f"| {row['signals_now_ms']:.0f} ms | {row['signals_before_ms']:.0f} ms "
                f"| {row['predictions_now_ms']:.0f} ms | {row['predictions_before_ms']:.0f} ms "
                f"| {http['signals'][0]:.0f} ({http['signals'][1]:.0f}) ms "
                f"| {http['predictions'][0]:.0f} ({http['predictions'][1]:.0f}) ms "
                f"| {row['signals_kib']:.0f} | {row['segments']:,} |"
            )
    print()
    for m, res in results.items():
        print(f"{m} min: first /predictions (scores the run, fills the cache): "
              f"{res['first_predictions_ms'] / 1000:.1f} s; pyramid built from the windows "
              f"and written: {res['pyramid_build_s']:.1f} s")  # fmt: skip


if __name__ == "__main__":
    main()
