"""The paper's Tables I–III by the evaluation protocol, on the standard simulated campaigns.

Ingests a source campaign (10 × 120 s: at least 150 events per contact class) and an 8-run
target campaign (written with ``contactlab simulate-campaign`` if ``--campaigns`` lacks them),
labels them from their truth files, and runs, in this one run, the protocol of
``contactlab sweep --folds``: every network × objective and the two baselines (a fitted
threshold, gradient-boosted trees) on the same leave-runs-out folds and seeds; each cell's
mean and 95 % interval (bootstrap over test runs and seeds), each objective's paired
difference from the cross-entropy baseline of its network, confusion counts, and per event,
scored causally at stride 1: failures, false alarms and detection delay; every fold model is
also scored on the whole target campaign without retraining. The Conv1DNet row runs all
``--folds`` × ``--seeds``; the other networks only the first ``--grid-folds`` folds, one seed.

    python benchmarks/train.py [--campaigns DIR] [--folds 5] [--seeds 3] [--grid-folds 2]
                               [--epochs 30] [--finetune-epochs 10] [--threads N] [--out DIR]

``--throughput`` reports windows/s per epoch of ``contactlab train`` beside a bare loop of the
same network at the same batch size and threads, and the command's fixed cost
(``benchmarks/train_throughput.py``), on about 3,300 fit windows.

    python benchmarks/train.py --throughput [--epochs 4]

``--scoring`` times stride-1 scoring of the target campaign (8 × 120 s, written into
``--campaigns`` if missing) by one model of each of ``--archs`` (+ CE): the path before
(``evaluate.classify`` over each stream's windows) beside ``stride_one.stream_classes``, and
checks they agree window by window (``benchmarks/train_scoring.py``).

    python benchmarks/train.py --scoring [--campaigns DIR] [--epochs 3] [--archs conv1d,...]

``--ray`` runs one small grid of ``sweep --folds`` (Conv1DNet + CE and + triplet, the trees;
``--folds`` × ``--seeds`` at ``--epochs``, default 2, ``--threads`` 1) in this process and as
Ray tasks on a loopback head of ``--num-cpus`` CPUs, checks the tables agree, and projects
the wall time for N such nodes (``benchmarks/train_ray.py``).

    python benchmarks/train.py --ray --folds 2 --seeds 2 [--num-cpus 2]

``--latency`` instead times a Conv1DNet + triplet TorchScript artifact on one CPU thread. With
``--memory`` it reports the peak resident memory of ``contactlab train`` (a child process,
measured by /usr/bin/time) on datasets of 5,000, 20,000 and 80,000 labelled windows. Those
are cheap to make: a few simulated runs are ingested and labelled once, and each size is a
dataset version whose runs repeat those real windows under new run ids.

    python benchmarks/train.py --memory [--sizes 5000,20000,80000] [--epochs 1]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import torch  # noqa: E402

from api.services.datasets import build_dataset  # noqa: E402
from api.services.ingest import ingest_path  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.training import registry_for, run_protocol, train_model  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.versions import BuildRequest, get_manifest  # noqa: E402
from ingest.simulate import simulate_run, write_log  # noqa: E402
from labeling import import_labels  # noqa: E402
from trainer.export import load  # noqa: E402
from trainer.train import TrainConfig  # noqa: E402
from trainer.vocabulary import ARCHITECTURES, OBJECTIVES  # noqa: E402

ARCHS, LOSSES = ARCHITECTURES, OBJECTIVES  # the trainer's vocabulary, read once

# Paper Table III (Conv1DNet + triplet, real time): k/N per class, source and target robot.
PAPER_TABLE_III = {
    "source": {"failures": ("0/447", "6/19", "1/11"), "false_alarms": ("0/447", "1/19", "6/11")},
    "target": {
        "failures": ("0/612", "17/34", "13/30"),
        "false_alarms": ("0/612", "13/34", "17/30"),
    },
    "delay_ms": 50,
}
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

    from dataset.build import content_digest
    from dataset.commits import atomic_write
    from dataset.versions import MANIFEST_KEY, dataset_schema, read_version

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


def campaign_datasets(
    ws: Workspace, campaigns: Path, robots: tuple[str, ...] = ("source", "target")
) -> None:
    """Ingest the standard campaigns (writing any that is missing), label them from their
    truth files and build the datasets ``source`` and ``target`` (all runs, split by run)."""
    from ingest.simulate.campaign import DEFAULT_RUNS, CampaignSpec, read_manifest, write_campaign

    for robot in robots:
        folder = campaigns / robot
        if not (folder / "manifest.json").exists():
            for entry in write_campaign(folder, CampaignSpec(robot, DEFAULT_RUNS[robot])):
                print(f"wrote {folder / str(entry['path'])}", flush=True)
        manifest = read_manifest(folder)
        ids = []
        for log in manifest["logs"]:  # type: ignore[attr-defined]
            (outcome,) = ingest_path(ws, folder / log["path"], robot=robot)
            truth = json.loads((folder / log["truth"]).read_text())
            with ws.session() as session:
                import_labels(session, outcome.run.run_id, truth, "truth")
            ids.append(outcome.run.run_id)
        built, _ = build_dataset(ws, BuildRequest(robot, tuple(ids)))
        print(
            f"dataset {robot}: {len(ids)} runs, {built['windows']} windows {built['counts']}, "
            f"events {manifest['events']}",
            flush=True,
        )


def protocol(args: argparse.Namespace) -> None:
    from trainer.protocol import ProtocolSpec, Reduced
    from trainer.report import markdown_tables

    root = Path(tempfile.mkdtemp(prefix="contactlab-train-bench-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    started = time.perf_counter()
    try:
        campaign_datasets(ws, args.campaigns)
        prepared = time.perf_counter()
        print(f"campaigns ingested and labelled in {prepared - started:.0f} s", flush=True)
        archs = tuple(args.archs.split(","))
        recipes = [(a, loss) for a in archs for loss in LOSSES]
        recipes += [("baseline", "threshold"), ("baseline", "trees")]
        smaller = Reduced(args.grid_folds, 1, False)
        # Conv1DNet is the paper's best network: its row runs at full strength, the others
        # on fewer folds and one seed (a cost the 2-core machine cannot pay for all three).
        reduced = {(a, loss): smaller for a in archs if a != ARCHS[0] for loss in LOSSES}
        spec = ProtocolSpec(
            folds=args.folds,
            seeds=args.seeds,
            epochs=args.epochs,
            threads=args.threads,
            finetune_epochs=args.finetune_epochs,
            transfer_event_folds=args.transfer_event_folds,
        )
        print(f"protocol: {spec}; other networks {smaller}", flush=True)

        def show(result: Any) -> None:
            print(json.dumps(result.line()), flush=True)

        summary = run_protocol(ws, "source", None, recipes, spec, ("target", None), show, reduced)
        grid_seconds = time.perf_counter() - prepared
        rows = summary["table"]
        print(f"\nfolds (run: fold): {json.dumps(summary['folds'])}")
        for row in rows:
            seconds = row["train_seconds_mean"] + row["score_seconds_mean"]
            print(
                f"{row['arch']} + {row['loss']}: {row['models']} models, "
                f"{row['models'] * seconds:.0f} s fitting and scoring"
            )
        conv1d = sum(
            r["models"] * (r["train_seconds_mean"] + r["score_seconds_mean"])
            for r in rows if r["arch"] == "conv1d"
        )  # fmt: skip
        print(f"grid wall time {grid_seconds:.0f} s (Conv1DNet row {conv1d:.0f} s of it)\n")
        print(markdown_tables(rows, PAPER_TABLE_I, PAPER_TABLE_III))
        if args.out:
            args.out.mkdir(parents=True, exist_ok=True)
            (args.out / "protocol.json").write_text(json.dumps(summary, indent=1, default=str))
            plot_table(rows, args.out / "table1.png")
            print(f"\nwrote {args.out / 'protocol.json'} and {args.out / 'table1.png'}")
    finally:
        ws.close()
        shutil.rmtree(root, ignore_errors=True)


def plot_table(rows: list[dict[str, Any]], path: Path) -> None:
    """Table I as a plot: contact accuracy and accuracy per recipe with their intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5))
    names = [f"{r['arch']}+{r['loss']}" for r in rows]
    for offset, key, colour in ((-0.15, "accuracy", "C0"), (0.15, "contact_accuracy", "C1")):
        for i, row in enumerate(rows):
            value = row["test"][key]
            if value is None:
                continue
            err = [[value["mean"] - value["low"]], [value["high"] - value["mean"]]]
            ax.errorbar(i + offset, value["mean"], yerr=err, fmt="o", color=colour,
                        label=key if i == 0 else None)  # fmt: skip
    ax.set_xticks(range(len(rows)), names, rotation=45, ha="right")
    ax.set_ylabel("source test score, mean and 95 % interval")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def latency_only() -> None:
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-lat-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
        result = train_model(ws, "source", None, TrainConfig(epochs=5))
        lat = latency(registry_for(ws.settings).artifact(result["model"], result["version"]))
        print(
            f"Conv1DNet + triplet artifact, 1 CPU thread: one window p50 {lat['p50_ms']:.3f} "
            f"ms, p99 {lat['p99_ms']:.3f} ms (10,000 calls); batches of 1,024: "
            f"{lat['batch_windows_s']:,.0f} windows/s"
        )
    finally:
        ws.close()
        shutil.rmtree(root, ignore_errors=True)


def sibling(name: str) -> Any:
    """A module beside this file (this folder is off ``sys.path``: its api.py and ingest.py
    would hide the packages of those names)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name(f"{name}.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def scoring(campaigns: Path, epochs: int, archs: list[str]) -> None:
    """Stride-1 scoring of the target campaign by one fold-style model (+ CE) per network."""
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-score-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)  # "source": the model's training data (4 short runs)
        campaign_datasets(ws, campaigns, ("target",))  # replaces make_datasets' "target"
        for arch in archs:
            sibling("train_scoring").report(ws, "source", "target", epochs, arch)
    finally:
        ws.close()
        shutil.rmtree(root, ignore_errors=True)


def ray_grid(args: argparse.Namespace) -> None:
    """One small grid of ``sweep --folds``, in process and on a loopback Ray head."""
    from trainer.protocol import ProtocolSpec

    root = Path(tempfile.mkdtemp(prefix="contactlab-train-ray-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
    finally:
        ws.close()
    spec = ProtocolSpec(
        folds=args.folds,
        seeds=args.seeds,
        epochs=args.epochs or 2,
        threads=args.threads or 1,
        finetune_epochs=args.finetune_epochs,
    )
    recipes = [("conv1d", loss) for loss in ("ce", "triplet")] + [("baseline", "trees")]
    try:
        sibling("train_ray").report(root / "data", root, recipes, spec, args.num_cpus)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def throughput(epochs: int) -> None:
    root = Path(tempfile.mkdtemp(prefix="contactlab-train-tp-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    try:
        make_datasets(ws, root)
        tiled_dataset(ws, "source", "throughput", 4700)  # 4,380 train windows, 8 runs
    finally:
        ws.close()
    try:
        sibling("train_throughput").report(root / "data", "throughput", epochs)
    finally:
        shutil.rmtree(root, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--campaigns", type=Path, default=Path("benchmark-campaigns"))
    parser.add_argument("--folds", type=int, default=5)
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--grid-folds", type=int, default=2, help="folds for Conv2D/FaceNet")
    parser.add_argument("--archs", default=",".join(ARCHS), help="networks, comma-separated")
    parser.add_argument(
        "--epochs", type=int, help="default 30; --memory 1, --throughput 4, --scoring 3"
    )
    parser.add_argument("--finetune-epochs", type=int, default=None)
    parser.add_argument("--threads", type=int, default=None)
    parser.add_argument(
        "--transfer-event-folds",
        type=int,
        default=None,
        help="folds whose models are also "
        "scored per event (stride 1) on the target campaign; default: all",
    )
    parser.add_argument("--out", type=Path, default=None, help="folder for JSON and plot")
    parser.add_argument("--latency", action="store_true", help="time the artifact only")
    parser.add_argument("--memory", action="store_true", help="peak RSS of contactlab train")
    parser.add_argument("--throughput", action="store_true", help="train command vs bare loop")
    parser.add_argument("--scoring", action="store_true", help="stride-1 scoring, old vs new")
    parser.add_argument("--ray", action="store_true", help="a small grid in process and on Ray")
    parser.add_argument("--num-cpus", type=int, default=2, help="--ray: the loopback head's CPUs")
    parser.add_argument("--sizes", default="5000,20000,80000")
    args = parser.parse_args()
    if args.memory:
        memory([int(n) for n in args.sizes.split(",")], args.epochs or 1)
    elif args.ray:
        ray_grid(args)
    elif args.scoring:
        scoring(args.campaigns, args.epochs or 3, args.archs.split(","))
    elif args.throughput:
        throughput(args.epochs or 4)
    elif args.latency:
        latency_only()
    else:
        args.epochs = args.epochs or 30
        protocol(args)


if __name__ == "__main__":
    main()
