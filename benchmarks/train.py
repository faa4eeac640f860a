"""The paper's grid on simulated data of the paper's size, and the artifact's inference speed.

Simulates source-robot runs (about 2,150 labelled windows, the size of the paper's dataset) and
a target-robot run, then, in this one run:
  * trains every network × objective (× seeds) on the source train split (split by run) and
    reports test accuracy next to the paper's Table I, CPU training time per model, and the
    source → target evaluation (accuracy and contact-vs-no-contact accuracy, no retraining);
  * times the Conv1DNet + triplet TorchScript artifact on one CPU thread: one window per call
    (p50, p99 over 10,000 calls) and batch throughput.

    python benchmarks/train.py [--seeds 1] [--epochs 30]
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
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
from dataset.versions import BuildRequest  # noqa: E402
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--epochs", type=int, default=30)
    args = parser.parse_args()
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-bench-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
        configs = grid(
            ["conv1d", "conv2d", "facenet"],
            ["triplet", "pairwise", "magnet", "ce"],
            args.seeds,
            "3class",
            args.epochs,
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
