"""The paper's grid on simulated data of the paper's size, and the artifact's inference speed.

Simulates source-robot runs (about 2,150 labelled windows, the size of the paper's dataset) and
a target-robot run, then, in this one run:
  * trains every network × objective (× seeds) on the source train split (split by run) and
    reports test accuracy next to the paper's Table I, CPU training time per model, and the
    source → target evaluation (accuracy and contact-vs-no-contact accuracy, no retraining);
  * times the Conv1DNet + triplet TorchScript artifact on one CPU thread: one window per call
    (p50, p99 over 10,000 calls) and batch throughput.

    python benchmarks/train.py [--seeds 1] [--epochs 30]

With ``--memory`` it instead reports the peak resident memory of ``contactlab train`` (a child
process, measured by /usr/bin/time) on datasets of 5,000, 20,000 and 80,000 labelled
windows. Those are cheap to make: a few simulated runs are ingested and labelled once, and each
size is a dataset version whose runs repeat those real windows under new run ids.

    python benchmarks/train.py --memory [--sizes 5000,20000,80000] [--epochs 1]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from api.services.datasets import build_dataset  # noqa: E402
from api.services.ingest import ingest_path  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.training import evaluate_model, registry_for, run_sweep  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.versions import BuildRequest, get_manifest  # noqa: E402
from ingest.simulate import simulate_run, write_log  # noqa: E402
from labeling import import_labels  # noqa: E402
from trainer.export import load  # noqa: E402
from trainer.sweep import grid  # noqa: E402

PAPER_TABLE_I = {  # test accuracy, paper Table I (their data, random 80/20 window split)
    ("facenet", "pairwise"): 0.8298,
    ("conv2d", "pairwise"): 0.7879,
    ("conv1d", "pairwise"): 0.9907,
    ("facenet", "magnet"): 0.9464,
    ("conv2d", "magnet"): 0.9534,
    ("conv1d", "magnet"): 0.9674,
    ("facenet", "triplet"): 0.9767,
    ("conv2d", "triplet"): 0.9767,
    ("conv1d", "triplet"): 0.9860,
    ("facenet", "ce"): 0.9487,
    ("conv2d", "ce"): 0.9487,
    ("conv1d", "ce"): 0.9417,
}


def make_datasets(ws: Workspace, root: Path) -> None:
    for robot, seeds, seconds in (("source", (11, 12, 13, 14), 40.0), ("target", (21,), 60.0)):
        ids = []
        for seed in seeds:
            sim = simulate_run(seconds, seed=seed, robot=robot)
            path = root / f"{robot}-{seed}.bag"
            write_log(sim, path, "rosbag1")
            (outcome,) = ingest_path(ws, path, robot=robot)
            with ws.session() as session:
                import_labels(session, outcome.run.run_id, sim.truth, "truth")
            ids.append(outcome.run.run_id)
        manifest, _ = build_dataset(ws, BuildRequest(robot, tuple(ids)))
        print(
            f"dataset {robot}: {manifest['windows']} windows {manifest['splits']} "
            f"{manifest['counts']}",
            flush=True,
        )


def latency(artifact: Path) -> dict[str, float]:
    torch.set_num_threads(1)
    module, _ = load(artifact)
    window = torch.randn(1, 28, 28)
    with torch.no_grad():
        for _ in range(200):  # warm-up
            module(window)
        times = []
        for _ in range(10_000):
            start = time.perf_counter()
            module(window)
            times.append(time.perf_counter() - start)
        batch = torch.randn(1024, 28, 28)
        start = time.perf_counter()
        for _ in range(20):
            module(batch)
        batch_rate = 20 * 1024 / (time.perf_counter() - start)
    times.sort()
    return {
        "p50_ms": 1000 * times[5000],
        "p99_ms": 1000 * times[9900],
        "batch_windows_s": batch_rate,
    }


def tiled_dataset(ws: Workspace, source: str, name: str, windows: int) -> dict:
    """A dataset version of ``windows`` rows: ``source``'s rows repeated under new run ids
    (runs of the source's size), the last fifth of the runs as the test split."""
    import pyarrow as pa

    from dataset.commits import atomic_write
    from dataset.versions import MANIFEST_KEY, content_digest, dataset_schema, read_version

    base = read_version(ws.tables, source, get_manifest(ws.tables, source)["version"])
    copies = -(-windows // base.num_rows)
    tables = []
    for i in range(copies):
        runs = pa.array([f"{r}-copy{i:03d}" for r in base.column("run_id").to_pylist()])
        split = pa.array(["test" if i >= copies - max(1, copies // 5) else "train"] * len(runs))
        tables.append(base.set_column(0, "run_id", runs).set_column(6, "split", split))
    data = pa.concat_tables(tables).slice(0, windows)
    labels = data.column("label").to_pylist()
    splits = data.column("split").to_pylist()
    manifest = get_manifest(ws.tables, source) | {
        "name": name,
        "version": 1,
        "windows": data.num_rows,
        "splits": {s: splits.count(s) for s in ("train", "test")},
        "counts": {label: labels.count(label) for label in sorted(set(labels))},
        "digest": content_digest(data),
    }
    schema = dataset_schema(fixed_size=False)
    atomic_write(
        ws.tables,
        ("datasets", name),
        data.cast(schema).to_batches(),
        schema,
        mode="overwrite",
        metadata={MANIFEST_KEY: json.dumps(manifest, sort_keys=True)},
    )
    return manifest


def peak_rss_mb(command: list[str], env: dict[str, str]) -> tuple[float, float, int]:
    """(peak resident MB, seconds, exit status) of one command, by /usr/bin/time's maximum
    RSS. Not this process's ``wait4``: a child's ``ru_maxrss`` counts the pages it shared with
    this (large) parent between fork and exec."""
    with tempfile.NamedTemporaryFile("r", suffix=".rss") as out:
        started = time.perf_counter()
        status = subprocess.run(
            ["/usr/bin/time", "-f", "%M", "-o", out.name, *command],
            env=env,
            stdout=subprocess.DEVNULL,
        ).returncode
        seconds = time.perf_counter() - started
        kilobytes = int(out.read().split()[-1])
    return kilobytes / 1024, seconds, status


def memory(sizes: list[int], epochs: int) -> None:
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-mem-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
        for n in sizes:
            tiled_dataset(ws, "source", f"mem-{n}", n)
    finally:
        ws.close()
    env = os.environ | {"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    contactlab = str(Path(sys.executable).with_name("contactlab"))  # the installed command
    print(f"\n{'windows':>8s} {'peak RSS MB':>12s} {'MB per 1k windows':>18s} {'seconds':>8s}")
    try:
        for n in sizes:
            command = [
                contactlab, "train", "--data-dir", str(root / "data"),
                "--dataset", f"mem-{n}", "--epochs", str(epochs), "--json",
            ]  # fmt: skip
            rss, seconds, status = peak_rss_mb(command, env)
            note = "" if status == 0 else f"  (exit status {status})"
            print(f"{n:8d} {rss:12.0f} {rss / n * 1000:18.1f} {seconds:8.1f}{note}", flush=True)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--epochs", type=int, help="default: 30, or 1 with --memory")
    parser.add_argument("--memory", action="store_true", help="peak RSS of contactlab train")
    parser.add_argument("--sizes", default="5000,20000,80000")
    args = parser.parse_args()
    if args.memory:
        memory([int(n) for n in args.sizes.split(",")], args.epochs or 1)
        return
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-bench-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
        configs = grid(
            ["conv1d", "conv2d", "facenet"],
            ["triplet", "pairwise", "magnet", "ce"],
            args.seeds,
            "3class",
            args.epochs or 30,
        )
        rows = []

        def on_result(result: dict) -> None:
            target = evaluate_model(
                ws, f"{result['model']}@{result['version']}", "target", None, "all"
            )
            rows.append((result, target))
            r = result["recipe"]
            print(
                json.dumps(
                    {
                        "arch": r["arch"],
                        "loss": r["loss"],
                        "seed": r["seed"],
                        "test_accuracy": round(result["metrics"]["accuracy"], 4),
                        "train_s": result["train_seconds"],
                        "target_accuracy": round(target["metrics"]["accuracy"], 4),
                        "target_contact_accuracy": round(target["metrics"]["contact_accuracy"], 4),
                    }
                ),
                flush=True,
            )

        _, table = run_sweep(ws, "source", None, configs, on_result)
        print()
        print(
            f"{'network':8s} {'loss':9s} {'test acc':>14s} {'paper':>7s} {'train s':>8s} "
            f"{'target acc':>10s} {'target contact':>14s} {'non-contact FA/DF':>18s}"
        )
        for row in table:
            cell = [
                (r, t)
                for r, t in rows
                if (r["recipe"]["arch"], r["recipe"]["loss"]) == (row["arch"], row["loss"])
            ]
            target_acc = statistics.fmean(t["metrics"]["accuracy"] for _, t in cell)
            target_contact = statistics.fmean(t["metrics"]["contact_accuracy"] for _, t in cell)
            nc = [r["metrics"]["per_class"]["non_contact"] for r, _ in cell]
            fa_df = (
                f"{sum(n['false_alarms'] for n in nc)}/{sum(n['detection_failures'] for n in nc)}"
            )
            paper = PAPER_TABLE_I[(row["arch"], row["loss"])]
            accuracy = f"{row['accuracy_mean']:7.4f}±{row['accuracy_std']:.4f}"
            print(
                f"{row['arch']:8s} {row['loss']:9s} {accuracy} {paper:7.4f} "
                f"{row['train_seconds_mean']:8.1f} {target_acc:10.4f} {target_contact:14.4f} "
                f"{fa_df:>18s}"
            )
        champion = registry_for(ws.settings)
        conv1d_triplet = next(
            r
            for r, _ in rows
            if (r["recipe"]["arch"], r["recipe"]["loss"]) == ("conv1d", "triplet")
        )
        lat = latency(champion.artifact(conv1d_triplet["model"], conv1d_triplet["version"]))
        print(
            f"\nConv1DNet + triplet artifact, 1 CPU thread: one window p50 {lat['p50_ms']:.3f} "
            f"ms, p99 {lat['p99_ms']:.3f} ms (10,000 calls); batches of 1,024: "
            f"{lat['batch_windows_s']:,.0f} windows/s"
        )
        first = np.array(conv1d_triplet["metrics"]["confusion_matrix"])
        print(
            "Conv1DNet + triplet confusion matrix (rows: true non-contact, intentional, "
            f"collision):\n{first}"
        )
    finally:
        ws.close()
        shutil.rmtree(root, ignore_errors=True)


if __name__ == "__main__":
    main()
