"""The protocol's tables: per recipe the mean and 95 % interval (``stats``: bootstrap over
test runs and seeds), each network objective's paired difference from the cross-entropy
baseline of the same network, confusion counts (first seed, every window once) and the
event-level figures (summed over seeds: each event is scored once per seed)."""

from __future__ import annotations

import statistics
from typing import Any

import numpy as np

from .events import EventCounts, summary
from .protocol import ModelResult, Recipe, Scores
from .records import Estimate, EventSummary, ReportRow, Side
from .stats import bootstrap, paired

BASELINE_LOSS = "ce"


def _matrix(
    pairs: list[tuple[Any, Scores]], field: str, replicates: list[Any], runs: list[str]
) -> tuple[np.ndarray, np.ndarray]:
    """(values (replicates, runs), windows per run) from (replicate, scores) pairs."""
    values = np.full((len(replicates), len(runs)), np.nan)
    counts = np.zeros(len(runs))
    for rep, scores in pairs:
        if rep not in replicates:
            continue
        for run, value, n in zip(scores.runs, getattr(scores, field), scores.counts, strict=True):
            if run in runs:
                values[replicates.index(rep), runs.index(run)] = value
                counts[runs.index(run)] = n
    if np.isnan(values).any():
        raise ValueError("a replicate lacks a run: the protocol did not finish every fold")
    return values, counts


def _tested(pairs: list[tuple[Any, Scores]]) -> tuple[list[Any], list[str]]:
    """The replicates and the runs they scored."""
    return sorted({r for r, _ in pairs}), sorted({run for _, s in pairs for run in s.runs})


def _events(scored: list[Scores], classes: tuple[str, ...]) -> EventSummary | None:
    counted = [s.events for s in scored if s.events is not None]
    if not counted:
        return None
    total = EventCounts()
    for c in counted:
        total.add(c)
    events = summary(total, classes)
    events["models"] = len(counted)
    return events


def _side(scored: list[tuple[Any, Scores]], classes: tuple[str, ...]) -> Side:
    contact_only = scored[0][1].contact_only
    replicates, runs = _tested(scored)
    contact, counts = _matrix(scored, "contact_hits", replicates, runs)
    out: Side = {
        "accuracy": None,
        "contact_accuracy": bootstrap(contact, counts).as_dict(),
        "runs": len(runs),
        "replicates": len(replicates),
        "false_alarms": sum(s.false_alarms for _, s in scored),
        "quiet_windows": sum(s.quiet for _, s in scored),
        "events": _events([s for _, s in scored], classes),
    }
    if not contact_only:
        hits, _ = _matrix(scored, "hits", replicates, runs)
        out["accuracy"] = bootstrap(hits, counts).as_dict()
    return out


def table(results: list[ModelResult], classes: tuple[str, ...]) -> list[ReportRow]:
    """One row per recipe, in the order first fitted."""
    by_recipe: dict[Recipe, list[ModelResult]] = {}
    for r in results:
        by_recipe.setdefault(r.recipe, []).append(r)
    rows = []
    for recipe, models in by_recipe.items():
        test = [(m.seed, m.test) for m in models]
        first_seed = min(m.seed for m in models)
        confusion = sum(np.array(m.test.confusion) for m in models if m.seed == first_seed)
        row: ReportRow = {
            "arch": recipe[0],
            "loss": recipe[1],
            "models": len(models),
            "seeds": len({m.seed for m in models}),
            "folds": len({m.fold for m in models}),
            "train_seconds_mean": statistics.fmean(m.train_seconds for m in models),
            "score_seconds_mean": statistics.fmean(m.score_seconds for m in models),
            "confusion_first_seed": np.asarray(confusion).tolist(),
            "test": _side(test, classes),
            "vs_ce": None,
            "contact_vs_ce": None,
            "transfer": None,
        }
        baseline = by_recipe.get((recipe[0], BASELINE_LOSS))
        if recipe[0] != "baseline" and recipe[1] != BASELINE_LOSS and baseline:
            theirs = [(m.seed, m.test) for m in baseline]
            row["vs_ce"] = _versus(test, theirs, "hits")
            row["contact_vs_ce"] = _versus(test, theirs, "contact_hits")
        scored = [((m.fold, m.seed), m.transfer) for m in models if m.transfer is not None]
        row["transfer"] = _side(scored, classes) if scored else None
        rows.append(row)
    return rows


def _versus(
    ours: list[tuple[Any, Scores]], theirs: list[tuple[Any, Scores]], field: str
) -> Estimate:
    """The paired difference of ``field`` from ``theirs``, over the replicates and runs
    ``ours`` scored."""
    replicates, runs = _tested(ours)
    a, counts = _matrix(ours, field, replicates, runs)
    b, _ = _matrix(theirs, field, replicates, runs)
    return paired(a, b, counts).as_dict()


def _interval(value: Estimate | None) -> str:
    if value is None:
        return "—"
    return f"{value['mean']:.4f} [{value['low']:.4f}, {value['high']:.4f}]"


def format_table(rows: list[ReportRow]) -> str:
    """The table as text: per recipe accuracy and contact accuracy with 95 % intervals, the
    paired difference from cross-entropy, non-contact false alarms and detection delay."""
    lines = [
        f"{'recipe':18s} {'models':>6s}  {'accuracy [95 % CI]':26s} {'contact':26s} "
        f"{'vs ce (paired)':28s} {'FA windows':>11s} {'delay p50/p95 ms':>17s}"
    ]
    for row in rows:
        test = row["test"]
        delay = test["events"]["delay_ms"] if test["events"] else None
        p50, p95 = (delay["p50"], delay["p95"]) if delay else (None, None)
        lines.append(
            f"{row['arch'] + ' + ' + row['loss']:18s} {row['models']:6d}  "
            f"{_interval(test['accuracy']):26s} {_interval(test['contact_accuracy']):26s} "
            f"{_interval(row['vs_ce']):28s} "
            f"{test['false_alarms']:>5d}/{test['quiet_windows']:<5d} "
            f"{'—' if p50 is None else f'{p50:.0f}/{p95:.0f}':>17s}"
        )
    return "\n".join(lines)


NAMES = {"conv1d": "Conv1DNet", "conv2d": "Conv2DNet", "facenet": "FaceNet", "baseline": "—"}


def _ci(value: Estimate | None, digits: int = 3) -> str:
    if value is None:
        return "—"
    return f"{value['mean']:.{digits}f} [{value['low']:.{digits}f}, {value['high']:.{digits}f}]"


def _events_cells(side: Side | None) -> list[str]:
    events = None if side is None else side["events"]
    if side is None or events is None:
        return ["—"] * 5
    per = events["classes"]
    cells = [
        f"{per[c]['failures']}/{per[c]['events']}" if c in per else "—"
        for c in ("intentional", "collision")
    ]
    delay = events["delay_ms"]
    p = "—" if delay["p50"] is None else f"{delay['p50']:.0f} / {delay['p95']:.0f}"
    return [
        *cells,
        f"{side['false_alarms']}/{side['quiet_windows']}",
        f"{events['alarms_per_minute']:.2f}",
        p,
    ]


def markdown_tables(
    rows: list[ReportRow], paper_i: dict[tuple[str, str], float], paper_iii: dict[str, Any]
) -> str:
    """Tables I–III as Markdown, the paper's figures beside ours."""
    out = [
        "Table I (source test runs, leave-runs-out; mean [95 % bootstrap interval])",
        "",
        "| network | objective | folds × seeds | accuracy | paper | contact accuracy "
        "| Δ accuracy vs ce (paired) | target accuracy | target contact accuracy |",
        "| --- | --- | --- | --- | ---: | --- | --- | --- | --- |",
    ]
    for r in rows:
        paper = paper_i.get((r["arch"], r["loss"]))
        target = r["transfer"]
        out.append(
            f"| {NAMES.get(r['arch'], r['arch'])} | {r['loss']} | {r['folds']} × {r['seeds']} "
            f"| {_ci(r['test']['accuracy'])} | {'—' if paper is None else f'{paper:.4f}'} "
            f"| {_ci(r['test']['contact_accuracy'])} | {_ci(r['vs_ce'])} "
            f"| {_ci(target and target['accuracy'])} "
            f"| {_ci(target and target['contact_accuracy'])} |"
        )
    out += [
        "",
        "Table II (confusion counts, first seed, every test window once; rows: true "
        "non-contact, intentional, collision; columns: predicted in that order)",
        "",
        "| network | objective | true non-contact | true intentional | true collision |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        cells = " | ".join(" / ".join(str(v) for v in line) for line in r["confusion_first_seed"])
        out.append(f"| {NAMES.get(r['arch'], r['arch'])} | {r['loss']} | {cells} |")
    out += [
        "",
        "Table III (stride 1, causal; failures: events no touching window named right, summed "
        "over seeds; false alarms: labelled non-contact windows called contact, and alarm "
        "episodes per minute of non-contact time at stride 1; delay: onset to first right "
        "window, ms)",
        "",
        "| network | objective | robot | intentional failures | collision failures "
        "| non-contact false alarms | alarms / min | delay p50 / p95 |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for robot in ("source", "target"):
        paper = paper_iii[robot]
        out.append(
            f"| paper | Conv1DNet + triplet | {robot} | {paper['failures'][1]} "
            f"| {paper['failures'][2]} | {paper['false_alarms'][0]} | — "
            f"| ≤ {paper_iii['delay_ms']} (real-time) |"
        )
        for r in rows:
            side = r["test"] if robot == "source" else r["transfer"]
            if side is None or side.get("events") is None:
                continue
            out.append(
                f"| {NAMES.get(r['arch'], r['arch'])} | {r['loss']} | {robot} | "
                + " | ".join(_events_cells(side))
                + " |"
            )
    return "\n".join(out)
