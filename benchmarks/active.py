"""Active learning, simulated: how many labelled seconds the champion needs, by how they are chosen.

A simulated labeller (the simulator's truth files) labels a pool of simulated runs in rounds of
``--round-s`` seconds, chosen by one of the ``STRATEGIES``: by the service's suggestions (its
ranking code, ``api.services.suggestions``, over the champion's segments as
``api.services.predictions`` makes them), half the round by the suggestions and half at random
(what a labeller can do by hand), at random (one-second pieces of unlabelled time), in order
(each run from its start, run after run), and, for comparison, by uncertainty alone (the
ranking before suggestions were spread over the predicted classes). The first round is the
same for all: the first seconds of every run, so that there is a champion to suggest with.
After each round a champion is trained on the labelled windows (the trainer's own ``train``,
small recipe) and scored on held-out test runs: window accuracy over the three classes, the
mean over ``--seeds`` training seeds (the seed-0 champion suggests). The all-labels accuracy
(every pool second labelled) is the line to reach.

A champion trained on a few labelled seconds swings from round to round and from pool to pool,
so the whole simulation is repeated for ``--draws`` independent draws of pool and test runs
(other simulator seeds) and the curves are their mean. Prints one row per round and draw and
writes ``active.json`` (every draw's curves too) and ``active.png`` (the mean accuracy against
labelled seconds) to ``--out``.

    python benchmarks/active.py [--runs 6] [--seconds 30] [--test-runs 4] [--round-s 9]
                                [--rounds 8] [--epochs 12] [--seeds 2] [--draws 3]
                                [--strategies NAME,...] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != Path(__file__).parent.resolve()]

import numpy as np  # noqa: E402
import pyarrow as pa  # noqa: E402

from api.services.ingest import ingest_path  # noqa: E402
from api.services.predictions import Scored, segments_table  # noqa: E402
from api.services.settings import Settings  # noqa: E402
from api.services.suggestions import Suggestion, ranked, unlabelled_stretches  # noqa: E402
from api.services.workspace import Workspace  # noqa: E402
from dataset.schema import CLASSES_3, LABEL_TO_CLASS_3, WindowSpec  # noqa: E402
from dataset.window_labels import LabelInterval, label_windows  # noqa: E402
from ingest.simulate import simulate_run, write_log  # noqa: E402
from labeling import Interval  # noqa: E402
from trainer.data import Windows  # noqa: E402
from trainer.evaluate import predict  # noqa: E402
from trainer.train import TrainConfig, train  # noqa: E402

S = 1_000_000_000


@dataclass
class PoolRun:
    run_id: str
    t0: int
    t1: int
    windows: pa.Table
    x: np.ndarray
    truth: list[LabelInterval]
    labelled: list[tuple[int, int]] = field(default_factory=list)


def ingested(ws: Workspace, folder: Path, seed: int, seconds: float) -> PoolRun:
    sim = simulate_run(seconds, seed=seed)
    path = folder / f"run{seed}.bag"
    write_log(sim, path, "rosbag1")
    (outcome,) = ingest_path(ws, path)
    run = outcome.run
    table = ws.windows.read_run(run.run_id)
    x = np.stack(table.column("features").to_numpy(zero_copy_only=False)).astype(np.float32)
    truth = [
        LabelInterval(run.run_id, int(t["start_ns"]), int(t["end_ns"]), str(t["label"]))
        for t in sim.truth
    ]
    return PoolRun(
        run.run_id, run.t_start_ns, run.t_end_ns + 1, table, x.reshape(-1, 28, 28), truth
    )


def window_classes(run: PoolRun, spans: list[tuple[int, int]]) -> np.ndarray:
    """Each window's class index where the labelled spans give it one, else -1."""
    clipped = [
        LabelInterval(t.run_id, max(t.start_ns, a), min(t.end_ns, b), t.label)
        for a, b in spans
        for t in run.truth
        if t.start_ns < b and a < t.end_ns
    ]
    labels, _ = label_windows(run.windows, clipped, "majority", WindowSpec())
    return np.array([CLASSES_3.index(LABEL_TO_CLASS_3[lab]) if lab else -1 for lab in labels])


def fit(pool: list[PoolRun], epochs: int, seed: int = 0, everything: bool = False) -> Any:
    xs, ys, ids = [], [], []
    for run in pool:
        y = window_classes(run, [(run.t0, run.t1)] if everything else run.labelled)
        keep = y >= 0
        xs.append(run.x[keep])
        ys.append(y[keep])
        ids += [run.run_id] * int(keep.sum())
    data = Windows(np.concatenate(xs), np.concatenate(ys).astype(np.int64), np.array(ids, object))
    config = TrainConfig(arch="conv1d", objective="ce", epochs=epochs, seed=seed, threads=1)
    return train(config, data, CLASSES_3).model


def accuracy(model: Any, tests: list[tuple[np.ndarray, np.ndarray]]) -> float:
    right = total = 0
    for x, y in tests:
        probs, _ = predict(model, x)
        right += int((probs.argmax(axis=1) == y).sum())
        total += len(y)
    return right / total


def unlabelled(run: PoolRun) -> list[Interval]:
    record = {"label_id": "l", "annotator": "sim", "revision": 0, "created_at": datetime.now(UTC)}
    return [Interval(run.run_id, a, b, "non_contact", **record) for a, b in run.labelled]


def stretches(pool: list[PoolRun], model: Any) -> list[Suggestion]:
    """The pool's unlabelled stretches, as the service finds them in the champion's segments."""
    found = []
    for run in pool:
        probs, _ = predict(model, run.x)
        starts = run.windows.column("t_start_ns").to_numpy()
        ends = run.windows.column("t_end_ns").to_numpy()
        scored = Scored(starts, ends, probs.argmax(axis=1), probs.max(axis=1))
        segments = segments_table(scored, list(CLASSES_3), "sim", 1, run.run_id)
        found += unlabelled_stretches(run.run_id, segments, unlabelled(run))
    return found


def label_in_order(pool: list[PoolRun], order: list[dict[str, Any]], budget: int) -> None:
    """Labels the stretches in the order given until the budget is spent (the last one cut)."""
    runs = {r.run_id: r for r in pool}
    for s in order:
        if budget <= 0:
            break
        end = min(s["end_ns"], s["start_ns"] + budget)
        runs[s["run_id"]].labelled.append((s["start_ns"], end))
        budget -= end - s["start_ns"]


def by_suggestions(pool: list[PoolRun], model: Any, budget: int, _rng: Any) -> None:
    found = stretches(pool, model)
    label_in_order(pool, ranked(found, len(found)), budget)


def by_uncertainty_alone(pool: list[PoolRun], model: Any, budget: int, _rng: Any) -> None:
    """The service's ranking before it was spread over the predicted classes: by score only."""
    order = sorted(
        stretches(pool, model),
        key=lambda s: (-s.score, s.start_ns - s.end_ns, s.run_id, s.start_ns),
    )
    label_in_order(pool, [asdict(s) for s in order], budget)


def half_suggested_half_random(pool: list[PoolRun], model: Any, budget: int, rng: Any) -> None:
    by_suggestions(pool, model, budget // 2, rng)
    at_random(pool, model, budget - budget // 2, rng)


def gaps(run: PoolRun) -> list[tuple[int, int]]:
    out, cursor = [], run.t0
    for a, b in sorted(run.labelled):
        if a > cursor:
            out.append((cursor, a))
        cursor = max(cursor, b)
    return out + ([(cursor, run.t1)] if cursor < run.t1 else [])


def at_random(pool: list[PoolRun], _model: Any, budget: int, rng: Any) -> None:
    while budget > 0:
        pieces = [(run, a, b) for run in pool for a, b in gaps(run)]
        if not pieces:
            return
        weights = np.array([b - a for _, a, b in pieces], float)
        run, a, b = pieces[rng.choice(len(pieces), p=weights / weights.sum())]
        start = int(rng.integers(a, max(a + 1, b - S)))
        end = min(b, start + S, start + budget)
        run.labelled.append((start, end))
        budget -= end - start


def in_order(pool: list[PoolRun], _model: Any, budget: int, _rng: Any) -> None:
    for run in pool:
        for a, b in gaps(run):
            if budget <= 0:
                return
            end = min(b, a + budget)
            run.labelled.append((a, end))
            budget -= end - a


STRATEGIES = {
    "suggestions": by_suggestions,
    "suggestions + random": half_suggested_half_random,
    "random": at_random,
    "in order": in_order,
    "uncertainty alone": by_uncertainty_alone,
}
Curve = list[tuple[float, float]]  # (labelled seconds, test accuracy) per round


@dataclass
class Draw:
    """One draw of pool and test runs: the runs, and the all-labels accuracy to reach."""

    pool: list[PoolRun]
    tests: list[tuple[np.ndarray, np.ndarray]]
    full: float


def simulated(args: argparse.Namespace, draw: int) -> Draw:
    first = 100 + 1000 * draw  # draw 0 is the pool and test runs of the runs before draws
    with tempfile.TemporaryDirectory() as tmp:
        ws = Workspace(Settings(data_dir=Path(tmp) / "data"))
        seeds = range(first, first + args.runs + args.test_runs)
        runs = [ingested(ws, Path(tmp), seed, args.seconds) for seed in seeds]
        ws.close()
    pool, test_runs = runs[: args.runs], runs[args.runs :]
    tests = []
    for run in test_runs:
        y = window_classes(run, [(run.t0, run.t1)])
        tests.append((run.x[y >= 0], y[y >= 0]))
    full = [accuracy(fit(pool, args.epochs, k, True), tests) for k in range(args.seeds)]
    return Draw(pool, tests, float(np.mean(full)))


def labelled_rounds(name: str, draw: Draw, args: argparse.Namespace) -> Curve:
    """Labels the pool round by round as ``name`` chooses; the accuracy after each round."""
    pool, budget = draw.pool, int(args.round_s * S)
    pool_s = sum(r.t1 - r.t0 for r in pool) / S
    rng = np.random.default_rng(0)
    for run in pool:  # the seed round, the same for every strategy
        run.labelled = [(run.t0, run.t0 + budget // len(pool))]
    curve = []
    for round_no in range(args.rounds):
        models = [fit(pool, args.epochs, k) for k in range(args.seeds)]
        seconds = sum(b - a for r in pool for a, b in r.labelled) / S
        curve.append((seconds, float(np.mean([accuracy(m, draw.tests) for m in models]))))
        print(
            f"{name:20s} round {round_no + 1}: {seconds:6.1f} s"
            f" ({100 * seconds / pool_s:4.1f} %) labelled, accuracy {curve[-1][1]:.3f}",
            flush=True,
        )
        STRATEGIES[name](pool, models[0], budget, rng)  # the seed-0 champion suggests
    return curve


def mean_curve(curves: list[Curve]) -> Curve:
    """Round by round, the mean over draws (every draw labels the same seconds per round)."""
    return [
        (float(np.mean([c[i][0] for c in curves])), float(np.mean([c[i][1] for c in curves])))
        for i in range(len(curves[0]))
    ]


def positive(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} is not at least 1")
    return value


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=6)
    parser.add_argument("--seconds", type=float, default=30.0)
    parser.add_argument("--test-runs", type=int, default=4)
    parser.add_argument("--round-s", type=float, default=9.0)
    parser.add_argument("--rounds", type=int, default=8)
    parser.add_argument("--epochs", type=int, default=12)
    parser.add_argument("--seeds", type=int, default=2, help="training seeds averaged per round")
    parser.add_argument("--draws", type=positive, default=3, help="pool and test draws averaged")
    parser.add_argument(
        "--strategies",
        default="suggestions,suggestions + random,random,in order",
        help=f"comma-separated, of: {', '.join(STRATEGIES)}",
    )
    parser.add_argument("--out", type=Path, default=Path("active-out"))
    args = parser.parse_args()
    names = [n.strip() for n in args.strategies.split(",")]
    if unknown := set(names) - set(STRATEGIES):
        parser.error(f"unknown strategies: {', '.join(sorted(unknown))}")
    args.out.mkdir(parents=True, exist_ok=True)
    fulls: list[float] = []
    per_draw: dict[str, list[Curve]] = {name: [] for name in names}
    for draw_no in range(args.draws):
        print(f"draw {draw_no}: {args.runs} pool, {args.test_runs} test runs of {args.seconds} s")
        draw = simulated(args, draw_no)
        fulls.append(draw.full)
        print(f"draw {draw_no}: all pool seconds labelled, accuracy {draw.full:.3f}")
        for name in names:
            per_draw[name].append(labelled_rounds(name, draw, args))
    pool_s = sum(r.t1 - r.t0 for r in draw.pool) / S  # the same in every draw
    full = float(np.mean(fulls))
    curves = {name: mean_curve(c) for name, c in per_draw.items()}
    report: dict[str, Any] = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "pool_s": pool_s,
        "all_labels_accuracy": full,
        "all_labels_per_draw": fulls,
        "curves": curves,
        "curves_per_draw": per_draw,
    }
    print(f"all {pool_s:.0f} s labelled, mean of {args.draws} draws: accuracy {full:.3f}")
    for name, curve in curves.items():
        print(f"{name:20s} " + " ".join(f"{acc:.3f}" for _, acc in curve))
        reached = next((s for s, acc in curve if acc >= full - 0.01), None)
        report[f"{name} reaches"] = reached
        print(
            f"{name}: within 0.01 of all-labels at "
            + (f"{reached:.1f} s ({100 * reached / pool_s:.0f} %)" if reached else "no round")
        )
    (args.out / "active.json").write_text(json.dumps(report, indent=2))
    plot(curves, full, pool_s, args.out / "active.png")


def plot(
    curves: dict[str, list[tuple[float, float]]], full: float, pool_s: float, path: Path
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    for name, curve in curves.items():
        ax.plot([s for s, _ in curve], [a for _, a in curve], marker="o", label=name)
    ax.axhline(full, color="k", ls="--", label="all labels")
    ax.axhline(full - 0.01, color="k", ls=":", lw=0.8)
    ax.axvline(0.3 * pool_s, color="grey", ls=":", lw=0.8, label="30 % of the pool")
    ax.set_xlabel("labelled seconds")
    ax.set_ylabel("test window accuracy (mean of draws)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


if __name__ == "__main__":
    main()
