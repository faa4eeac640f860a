"""Table IV (transfer): input representation × training simulation × calibration, in one run.

Simulates and ingests, into a fresh data dir: ``--source`` runs of the source robot, ``--random``
runs each of its own randomised arm (``--robot random``), ``--target`` runs of the target robot,
one short target run whose first 6 s the arm holds still and untouched (the calibration run),
and, when ``--real`` names it, the real sample's two CSV recordings. Then, per representation
(``--inputs``) and training simulation — the source robot's runs, or those plus the randomised
arms — it fits Conv1DNet + triplet on leave-runs-out folds of the source runs (one seed) and
scores every fold model on its held-out source runs, on every target window and on the real
sample; the calibrated rows score the same fold models once ``trainer.calibration`` has fitted
their offsets on the calibration run's first 5 s (no target label is used). Intervals: 95 %,
bootstrap over runs (``trainer.stats``). Nothing is registered.

    python benchmarks/transfer.py [--source 4] [--random 4] [--target 3] [--seconds 60]
        [--folds 2] [--epochs 4] [--finetune-epochs 2] [--inputs raw,delta]
        [--real ../shared/real-sample] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import numpy as np  # noqa: E402
import torch  # noqa: E402

from api.services.datasets import build_dataset  # noqa: E402
from api.services.ingest import ingest_path  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.schema import WindowSpec  # noqa: E402
from dataset.versions import BuildRequest  # noqa: E402
from ingest.simulate import simulate_run, write_log  # noqa: E402
from labeling import import_labels  # noqa: E402
from trainer.calibrated import run_samples  # noqa: E402
from trainer.calibration import choose_stretch, fit_offset, quiet_level  # noqa: E402
from trainer.data import Windows, classes_for, load_windows  # noqa: E402
from trainer.evaluate import classify  # noqa: E402
from trainer.folds import assign_folds, fold_runs  # noqa: E402
from trainer.stats import bootstrap  # noqa: E402
from trainer.train import TrainConfig, train  # noqa: E402

CALIBRATION_S = (0.0, 5.0)


def simulate(
    ws: Workspace, root: Path, robot: str, seeds: range, seconds: float, **kw: Any
) -> list[str]:
    ids = []
    for seed in seeds:
        sim = simulate_run(seconds, seed=seed, robot=robot, **kw)
        path = root / f"{robot}-{seed}.bag"
        write_log(sim, path, "rosbag1")
        (outcome,) = ingest_path(ws, path, robot=robot)
        with ws.session() as session:
            import_labels(session, outcome.run.run_id, sim.truth, "truth")
        ids.append(outcome.run.run_id)
        print(f"  {robot} seed {seed}: {outcome.run.windows} windows", file=sys.stderr, flush=True)
    return ids


def build(ws: Workspace, root: Path, args: argparse.Namespace) -> dict[str, Any]:
    runs = {
        "source": simulate(ws, root, "source", range(1, 1 + args.source), args.seconds),
        "random": simulate(ws, root, "random", range(500, 500 + args.random), args.seconds),
        "target": simulate(ws, root, "target", range(100, 100 + args.target), args.seconds),
    }
    (calibration,) = simulate(ws, root, "target", range(900, 901), 10.0, quiet_s=6.0)
    for name, ids in runs.items():
        build_dataset(ws, BuildRequest(name, tuple(ids)))
    real = None
    if args.real and Path(args.real).is_dir():
        ids = []
        for csv in sorted(Path(args.real).glob("*.csv")):
            link = "link5" if "link5" in csv.name else "link6"
            (outcome,) = ingest_path(ws, csv, robot="panda", contact_label=f"intentional_{link}")
            ids.append(outcome.run.run_id)
        build_dataset(ws, BuildRequest("real", tuple(ids)))
        real = load_windows(ws.tables, "real", None, None, "3class")
    return {"runs": runs, "calibration": calibration, "real": real}


def judged(predicted: np.ndarray, data: Windows) -> dict[str, Any]:
    """Per-run contact hits and non-contact false alarms: the counts the intervals draw from."""
    runs = sorted(set(data.run_ids.tolist()))
    at = np.array([runs.index(r) for r in data.run_ids.tolist()])
    contact_right = (predicted != 0) == (data.y != 0)
    quiet = data.y == 0
    return {
        "hits": np.bincount(at, contact_right, len(runs)),
        "counts": np.bincount(at, minlength=len(runs)).astype(float),
        "alarms": np.bincount(at, quiet & (predicted != 0), len(runs)),
        "quiet": np.bincount(at, quiet, len(runs)),
    }


def interval(parts: list[dict[str, Any]], hits: str, counts: str) -> dict[str, float] | None:
    h = np.concatenate([p[hits] for p in parts])[None, :]
    c = np.concatenate([p[counts] for p in parts])
    return None if c.sum() == 0 else bootstrap(h, c).as_dict()


def main() -> None:
    parser = argparse.ArgumentParser()
    for flag, default in (("--source", 4), ("--random", 4), ("--target", 3), ("--folds", 2),
                          ("--epochs", 4), ("--finetune-epochs", 2)):  # fmt: skip
        parser.add_argument(flag, type=int, default=default)
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--inputs", default="raw,delta")
    parser.add_argument("--real", default=str(Path(__file__).parents[2] / "shared/real-sample"))
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args()
    root = args.out or Path(tempfile.mkdtemp(prefix="contactlab-transfer-"))
    ws = Workspace(Settings(data_dir=root / "data"))
    started = time.perf_counter()
    data = build(ws, root, args)
    classes = classes_for("3class")
    source = load_windows(ws.tables, "source", None, None, "3class")
    randomised = load_windows(ws.tables, "random", None, None, "3class")
    target = load_windows(ws.tables, "target", None, None, "3class")
    t_s, samples = run_samples(ws.tables, data["calibration"], WindowSpec())
    stretch = choose_stretch(data["calibration"], t_s, samples, *CALIBRATION_S, 200.0)
    folds = assign_folds(sorted(set(source.run_ids.tolist())), args.folds)
    rows = []
    for inputs in args.inputs.split(","):
        for simulation in ("source", "randomised"):
            parts: dict[str, list[dict[str, Any]]] = {}
            for fold in range(args.folds):
                train_runs, test_runs = fold_runs(folds, fold)
                fit = source.subset(np.isin(source.run_ids.astype(str), train_runs))
                if simulation == "randomised":
                    fit = Windows(*(np.concatenate([a, b]) for a, b in (
                        (fit.x, randomised.x), (fit.y, randomised.y),
                        (fit.run_ids, randomised.run_ids))))  # fmt: skip
                config = TrainConfig(epochs=args.epochs, seed=0, inputs=inputs,
                                     finetune_epochs=args.finetune_epochs)  # fmt: skip
                t0 = time.perf_counter()
                model = train(config, fit, classes).model
                test = source.subset(np.isin(source.run_ids.astype(str), test_runs))
                scored = {"source": test, "target": target, "real": data["real"]}
                for name, windows in scored.items():
                    if windows is not None:
                        parts.setdefault(name, []).append(
                            judged(classify(model, windows.x), windows)
                        )
                try:
                    offset = fit_offset(inputs, stretch, quiet_level(fit.x, fit.y))
                except Exception as err:  # nothing to calibrate: no calibrated row
                    print(f"  {inputs}: {err}", file=sys.stderr)
                    offset = None
                if offset is not None:
                    with torch.no_grad():
                        model.inputs.offset.copy_(torch.from_numpy(offset))
                    parts.setdefault("target_cal", []).append(
                        judged(classify(model, target.x), target)
                    )
                print(f"  {inputs} {simulation} fold {fold}: {time.perf_counter() - t0:.0f} s",
                      file=sys.stderr, flush=True)  # fmt: skip
            for calibrated in (False, True):
                key = "target_cal" if calibrated else "target"
                if key not in parts:
                    continue
                rows.append({
                    "inputs": inputs, "simulation": simulation,
                    "calibration": "5 s" if calibrated else "none",
                    "source_contact": interval(parts["source"], "hits", "counts"),
                    "target_contact": interval(parts[key], "hits", "counts"),
                    "target_false_alarms": interval(parts[key], "alarms", "quiet"),
                    "real_contact": None if calibrated or "real" not in parts
                    else interval(parts["real"], "hits", "counts"),
                })  # fmt: skip
                print(json.dumps(rows[-1]), flush=True)
    print(markdown(rows, args, time.perf_counter() - started))


def _ci(v: dict[str, float] | None) -> str:
    return "—" if v is None else f"{v['mean']:.3f} [{v['low']:.3f}, {v['high']:.3f}]"


def markdown(rows: list[dict[str, Any]], args: argparse.Namespace, seconds: float) -> str:
    lines = [
        "| inputs | training simulation | calibration | source contact acc. | target contact acc. "
        "| target false alarms | real-sample contact acc. |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['inputs']} | {r['simulation']} | {r['calibration']} "
            f"| {_ci(r['source_contact'])} | {_ci(r['target_contact'])} "
            f"| {_ci(r['target_false_alarms'])} | {_ci(r['real_contact'])} |"
        )
    lines.append(
        f"\n{args.source} source, {args.random} randomised, {args.target} target runs of "
        f"{args.seconds:g} s; {args.folds} folds, 1 seed, {args.epochs} epochs "
        f"(fine-tuning {args.finetune_epochs}); {seconds:.0f} s in all"
    )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
