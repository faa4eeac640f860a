"""A model's predictions for a run, computed once per (run, model version), kept as segments.

A run of windows with the same predicted class is one segment: from the first window's start
to where the last one's successor starts (or the last one ends), with the mean of the
windows' top probability as its confidence. Segments are cached in a small Delta
table per run and model version, ``tables/predictions/<model>/v<version>/<run_id>`` (no
database table), so an hour
of windows is predicted once, and read back after that. A version's weights never change, so a
cached entry never goes stale; a new champion is a new version. The worker scores runs ahead of
their first request (``api.jobs.scoring``); ``champion_segments`` scores a run nobody has yet.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, TypedDict

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
from deltalake.exceptions import TableNotFoundError

from dataset.commits import atomic_write, write_lock
from dataset.storage import TableStore, reading
from dataset.windows import WindowsTable
from labeling import Run

from .training import registry_for
from .workspace import Workspace

TABLE = "predictions"
_NAME = re.compile(r"[A-Za-z0-9_.-]{1,128}")
CHUNK_NS = 5 * 60 * 1_000_000_000  # windows are read and scored five minutes at a time
BATCH = 1024  # windows per forward pass
Progress = Callable[[float], None]  # the fraction of a run's windows scored so far

SCHEMA = pa.schema(
    [
        pa.field("model", pa.string(), nullable=False),
        pa.field("version", pa.int32(), nullable=False),
        pa.field("run_id", pa.string(), nullable=False),
        pa.field("classes", pa.string(), nullable=False),  # JSON list, in the model's order
        pa.field("t_start_ns", pa.int64(), nullable=False),
        pa.field("t_end_ns", pa.int64(), nullable=False),
        pa.field("predicted", pa.string(), nullable=False),
        pa.field("confidence", pa.float64(), nullable=False),
        pa.field("windows", pa.int32(), nullable=False),
    ]
)


@dataclass
class Scored:
    """Every window of a run, scored: starts, ends, class index and top probability."""

    t_start_ns: np.ndarray
    t_end_ns: np.ndarray
    predicted: np.ndarray
    confidence: np.ndarray


class Segment(TypedDict):
    """A stretch of consecutive windows the champion gave one class."""

    t_start_ns: int
    t_end_ns: int
    predicted: str
    confidence: float  # mean top probability over the segment's windows


class RunSegments(TypedDict):
    model: str
    version: int
    classes: list[str]
    segments: list[Segment]


def run_predictions(ws: Workspace, run: Run, model: str, start_ns: int, end_ns: int) -> RunSegments:
    """The champion of ``model`` on ``run``, as segments clipped to [start_ns, end_ns)."""
    version, segments = champion_segments(ws, run, model)
    return clipped(segments, model, version, start_ns, end_ns)


def ready_predictions(
    ws: Workspace, run: Run, model: str, start_ns: int, end_ns: int
) -> tuple[int, RunSegments | None]:
    """The champion's version, and its segments clipped to [start_ns, end_ns) if it has scored
    the run; None if not yet (nothing is scored here: that is the worker's job)."""
    version = champion_version(ws, model)
    segments = cached_segments(ws.tables, model, version, run.run_id)
    if segments is None:
        return version, None
    return version, clipped(segments, model, version, start_ns, end_ns)


def champion_version(ws: Workspace, model: str) -> int:
    """The version number of ``model``'s champion; UnknownModelError if it has none."""
    from trainer.model_ref import ModelRef

    return registry_for(ws.settings).version(ModelRef(model, None, "champion"))[0]


def champion_segments(ws: Workspace, run: Run, model: str) -> tuple[int, pa.Table]:
    """The champion's version and its segments over the whole run: scored on first ask."""
    version = champion_version(ws, model)
    segments = cached_segments(ws.tables, model, version, run.run_id)
    if segments is None:
        segments = score_once(ws, run, model, version)
    return version, segments


def _parts(model: str, version: int, run_id: str) -> tuple[str, ...]:
    for name in (model, run_id):
        if not _NAME.fullmatch(name):
            raise ValueError(f"not a table name: {name[:64]!r}")  # registered names only
    return TABLE, model, f"v{version}", run_id


def cached_segments(store: TableStore, model: str, version: int, run_id: str) -> pa.Table | None:
    """The run's stored segments (none for a run without windows); None if it is not scored."""
    try:
        table = store.table(*_parts(model, version, run_id))
    except TableNotFoundError:
        return None
    with reading(TABLE):
        found = table.to_pyarrow_dataset().to_table()
    return found.sort_by("t_start_ns")


def scored_runs(store: TableStore, model: str, version: int) -> set[str]:
    """The runs whose predictions by this version are stored: one listing, no table opened."""
    _parts(model, version, "x")  # a registered name only
    return set(store.list_tables(TABLE, model, f"v{version}"))


def score_once(
    ws: Workspace, run: Run, model: str, version: int, progress: Progress | None = None
) -> pa.Table:
    """Score and store under a lock of its own, so that two at once (the worker and a request,
    two workers) score the run once: the second finds the first one's segments."""
    from trainer.export import load

    parts = _parts(model, version, run.run_id)
    with write_lock(ws.tables.lock_path(*parts, "build")):
        found = cached_segments(ws.tables, model, version, run.run_id)
        if found is not None:
            return found
        registry = registry_for(ws.settings)
        module, meta = load(registry.artifact(model, version))
        scored = score_run(ws.windows, run, module, progress)
        table = segments_table(scored, meta["classes"], model, version, run.run_id)
        atomic_write(ws.tables, parts, table.to_batches(), SCHEMA, mode="overwrite")
        return table


def score_run(
    windows: WindowsTable, run: Run, module: Any, progress: Progress | None = None
) -> Scored:
    """Every window of the run through the model, a few minutes of windows at a time."""
    starts, ends, predicted, confidence = [], [], [], []
    for table in _window_chunks(windows, run, progress):
        probs = _probabilities(module, table)
        starts.append(table.column("t_start_ns").to_numpy())
        ends.append(table.column("t_end_ns").to_numpy())
        predicted.append(probs.argmax(axis=1))
        confidence.append(probs.max(axis=1))
    if not starts:
        empty = np.empty(0, np.int64)
        return Scored(empty, empty, empty, np.empty(0))
    return Scored(*(np.concatenate(a) for a in (starts, ends, predicted, confidence)))


def _window_chunks(
    windows: WindowsTable, run: Run, progress: Progress | None = None
) -> Iterator[pa.Table]:
    chunks = range(run.t_start_ns, run.t_end_ns + 1, CHUNK_NS)
    for done, lo in enumerate(chunks, 1):
        table = windows.read_range(run.run_id, lo, lo + CHUNK_NS)
        starts = table.column("t_start_ns")
        mine = pc.and_(pc.greater_equal(starts, lo), pc.less(starts, lo + CHUNK_NS))
        table = table.filter(mine)  # a window across the chunk's edge is the next chunk's
        if table.num_rows:
            yield table.sort_by("t_start_ns")
        if progress is not None:  # once the chunk is scored: the caller resumes us after it
            progress(done / len(chunks))


def _probabilities(module: Any, table: pa.Table) -> np.ndarray:
    """Class probabilities only (``trainer.evaluate.predict`` also embeds: a third more work)."""
    import torch

    x = table.column("features").combine_chunks().flatten().to_numpy()
    x = x.reshape(table.num_rows, 28, 28)
    with torch.no_grad():
        parts = [
            module(torch.from_numpy(x[i : i + BATCH].copy())).numpy()
            for i in range(0, len(x), BATCH)
        ]
    return np.concatenate(parts)


def segments_table(
    scored: Scored, classes: list[str], model: str, version: int, run_id: str
) -> pa.Table:
    """Consecutive windows of one class (without a gap between them) as one segment."""
    starts, ends = scored.t_start_ns, scored.t_end_ns
    n = len(starts)
    if n == 0:
        return SCHEMA.empty_table()
    # Windows overlap: each one owns the time up to its successor's start.
    owned_end = ends.copy()
    owned_end[:-1] = np.minimum(ends[:-1], starts[1:])
    breaks = (scored.predicted[1:] != scored.predicted[:-1]) | (starts[1:] > ends[:-1])
    first = np.concatenate([[0], np.flatnonzero(breaks) + 1]).astype(np.int64)
    last = np.concatenate([first[1:] - 1, [n - 1]]).astype(np.int64)
    counts = last - first + 1
    m = len(first)
    return pa.table(
        {
            "model": pa.array([model] * m, pa.string()),
            "version": pa.array([version] * m, pa.int32()),
            "run_id": pa.array([run_id] * m, pa.string()),
            "classes": pa.array([json.dumps(list(classes))] * m, pa.string()),
            "t_start_ns": pa.array(starts[first], pa.int64()),
            "t_end_ns": pa.array(owned_end[last], pa.int64()),
            "predicted": pa.array([classes[i] for i in scored.predicted[first]], pa.string()),
            "confidence": pa.array(np.add.reduceat(scored.confidence, first) / counts),
            "windows": pa.array(counts, pa.int32()),
        },
        schema=SCHEMA,
    )


def clipped(
    segments: pa.Table, model: str, version: int, start_ns: int, end_ns: int
) -> RunSegments:
    starts = segments.column("t_start_ns").to_numpy()
    ends = segments.column("t_end_ns").to_numpy()
    keep = (ends > start_ns) & (starts < end_ns)
    classes = json.loads(segments.column("classes")[0].as_py()) if segments.num_rows else []
    predicted = segments.column("predicted").to_numpy(zero_copy_only=False)[keep]
    confidence = segments.column("confidence").to_numpy()[keep]
    return {
        "model": model,
        "version": version,
        "classes": classes,
        "segments": [
            {"t_start_ns": s, "t_end_ns": e, "predicted": p, "confidence": round(c, 6)}
            for s, e, p, c in zip(
                np.maximum(starts[keep], start_ns).tolist(),
                np.minimum(ends[keep], end_ns).tolist(),
                predicted.tolist(),
                confidence.tolist(),
                strict=True,
            )
        ],
    }
